"""The documented SCS fallback (cortege.design._lmi): when Clarabel fails or is inaccurate, the
problem is solved once more with SCS, the certificate says so, and it is re-verified in numpy like
any other — SCS's looser tolerance never becomes a guarantee by itself."""

import cvxpy as cp
import numpy as np
import pytest

from cortege.design import TrackingSpec, certify_gain, design_string, design_tracking, gain_from_pair
from cortege.design import _lmi
from cortege.design.delay import DelaySpec, design_delay
from cortege.design.noise import NoiseSpec, design_noise
from cortege.errors import SolverFailure
from cortege.signals.noise import UniformNoise
from cortege.spacing import SpacingPolicy

from . import theorems as T

NOISE = UniformNoise([0, 0, 0, 0], [2e-5, 2e-5, 1e-3, 1e-3])


@pytest.fixture
def clarabel_fails(monkeypatch):
    """Every Clarabel solve raises cvxpy's SolverError; the calls are counted per solver."""
    calls = {"CLARABEL": 0, "SCS": 0}
    solve = cp.Problem.solve

    def failing(self, *args, **kwargs):
        name = str(kwargs.get("solver", "")).upper()
        calls[name] = calls.get(name, 0) + 1
        if name == "CLARABEL":
            raise cp.error.SolverError("planted: Clarabel failed")
        return solve(self, *args, **kwargs)

    monkeypatch.setattr(cp.Problem, "solve", failing)
    return calls


def _independent(cert):
    if hasattr(cert, "delta1"):
        return T.theorem_4_1(cert.K, cert.P, cert.Q, cert.Z1, cert.Z2, cert.N, cert.delta1, cert.delta2,
                             cert.varsigma1, alpha=cert.spec.alpha, xi=cert.spec.xi, h=cert.spec.h, b=cert.spec.b)
    if hasattr(cert, "beta1"):
        return T.theorem_2_3(cert.K, cert.R, cert.spec.alpha, cert.spec.b, cert.beta1, cert.beta2)
    if hasattr(cert, "policy"):
        return {"decay": T.decay(T.headway_loop(cert.policy.headway, cert.K)[0], cert.P, cert.alpha)}
    s = cert.spec
    return (T.theorem_2_1(cert.K, cert.P, s.alpha) if s.eta is None
            else T.theorem_2_2(cert.K, cert.P, s.alpha, s.eta, s.mu1, s.mu2))


@pytest.mark.parametrize("make", [
    lambda: design_tracking(TrackingSpec(0.5)),
    lambda: design_tracking(TrackingSpec(0.04, 0.04, 4.0, 0.3)),
    lambda: certify_gain(gain_from_pair(-4.0, -3.0), TrackingSpec(0.2)),
    lambda: design_noise(NoiseSpec(0.04, 1.55, NOISE.delta_p, NOISE.delta_v)),
    lambda: design_delay(gain_from_pair(-4.0, -3.0), DelaySpec(0.2, 0.1, 0.25, 0.2, 0.00125), tightest=False),
    lambda: design_string(SpacingPolicy("headway", headway=1.0), 0.1),
], ids=["2.1", "2.2", "given-gain", "2.3", "4.1", "headway"])
def test_a_clarabel_failure_falls_back_to_scs_and_the_certificate_is_re_verified(clarabel_fails, make):
    cert = make()
    assert clarabel_fails["CLARABEL"] >= 1 and clarabel_fails["SCS"] >= 1
    assert cert.solver == "SCS" and cert.status == "optimal"
    assert cert.certified and cert.verification.passed
    slacks = _independent(cert)
    assert T.holds(slacks), slacks
    assert cert.to_dict()["solver"] == "SCS"


def test_an_inaccurate_clarabel_solve_falls_back_to_scs(monkeypatch):
    solve_with = _lmi.LMIProblem._solve_with

    def inaccurate(self, solver):
        result = solve_with(self, solver)
        if solver.upper() == "CLARABEL":
            return _lmi.SolveResult("inaccurate", result.solver, "planted: optimal_inaccurate", result.solve_time,
                                    result.values)
        return result

    monkeypatch.setattr(_lmi.LMIProblem, "_solve_with", inaccurate)
    cert = design_tracking(TrackingSpec(0.04, 0.04, 4.0, 0.3))
    assert cert.solver == "SCS" and cert.certified


def test_an_scs_solution_that_does_not_verify_is_not_a_certificate(clarabel_fails):
    """SCS's tolerance (~1e-5) is coarser than (2.9)'s slack for the thesis's K (2.34) under Theorem 2.2:
    its 'optimal' P fails the numpy re-check (measured λ_min ≈ −7.5e-6), and nothing is certified."""
    cert = certify_gain(np.array([[-0.0007, 0, -0.0469, 0], [0, -0.0007, 0, -0.0469]]),
                        TrackingSpec(0.04, 0.04, 4.0, 0.3))
    assert cert.solver == "SCS" and cert.status == "optimal"
    assert not cert.verification.passed and not cert.certified and cert.guarantees() == {}
    assert not T.holds(_independent(cert))


def test_without_the_fallback_a_clarabel_failure_is_a_named_error(clarabel_fails):
    with pytest.raises(SolverFailure, match=r"CLARABEL failed.*SCS"):
        design_noise(NoiseSpec(0.04, 1.55, NOISE.delta_p, NOISE.delta_v), fallback=False)
    with pytest.raises(SolverFailure, match="CLARABEL failed"):
        design_delay(gain_from_pair(-4.0, -3.0), DelaySpec(0.2, 0.1, 0.25, 0.2), tightest=False, fallback=False)
    assert clarabel_fails["SCS"] == 0
