"""Theorem 2.3: the thesis's formulation, the well-posed one, certifying a K, the b search."""

import cvxpy as cp
import numpy as np
import pytest
from scipy.optimize import brentq

from cortege.design import gain_from_pair
from cortege.design.noise import (
    NoiseSpec, certify_noise_gain, design_noise, min_feasible_b, search_b, steady_offset, verify_noise,
)
from cortege.errors import InfeasibleDesign, SolverFailure
from cortege.model import A, B
from cortege.signals.noise import UniformNoise

from . import theorems as T

NOISE = UniformNoise([0, 0, 0, 0], [2e-5, 2e-5, 1e-3, 1e-3])  # Example 2.2
SPEC = NoiseSpec(0.04, 1.55, NOISE.delta_p, NOISE.delta_v)
K_THESIS = gain_from_pair(-1.6724, -0.7615)


@pytest.fixture(scope="module")
def well_posed():
    return design_noise(SPEC)


@pytest.fixture(scope="module")
def as_written():
    return design_noise(SPEC, formulation="thesis")


def _worst_constant_offset(K, block=slice(0, 2)):
    return max(np.linalg.norm(steady_offset(K, v)[block]) for v in NOISE.vertices())


def test_well_posed_reference_values(well_posed):
    c = well_posed
    assert c.certified and c.status == "optimal" and c.verification.passed
    # 5.836e-3 and K: Theorem 2.3 re-posed from its statement in test_pinned.py gives both
    assert c.bound == pytest.approx(5.836e-3, rel=2e-3)
    np.testing.assert_allclose(c.K[0, [0, 2]], [-2.310, -1.550], rtol=5e-3)
    assert c.gamma1 == pytest.approx(1.0, abs=1e-5)  # the normalisation
    # (2.33) recomputed by hand from the certificate's own numbers
    assert c.bound**2 == pytest.approx(1.55 * c.gamma1 / 0.04 * (NOISE.delta_p / c.beta1 + NOISE.delta_v / c.beta2))


def test_thesis_formulation_reproduces_the_printed_gain(as_written):
    c = as_written
    assert c.certified
    np.testing.assert_allclose(c.K[0, [0, 2]], [-1.6724, -0.7615], rtol=0.01)
    assert c.bound == pytest.approx(6.98e-3, rel=5e-3)  # a solver path's value: bracketed in test_pinned.py
    assert c.cap_ratio() > 0.9  # R sits on the ε₀ cap: the optimum is set by ε₀, not by the bound


def test_thesis_objective_is_homogeneous_so_its_optimum_follows_eps0():
    a = design_noise(SPEC, formulation="thesis", eps0=1e-5)
    b = design_noise(SPEC, formulation="thesis", eps0=1e-6)
    assert b.beta2 / a.beta2 == pytest.approx(10.0, rel=1e-3)  # the variables scale with 1/ε₀ ...
    assert b.bound == pytest.approx(a.bound, rel=1e-4)  # ... the bound (a ratio) does not
    np.testing.assert_allclose(b.K, a.K, atol=2e-3)
    # at these well-scaled ε₀ the solver reaches the optimum, within 2% of the well-posed bound
    assert design_noise(SPEC).bound <= a.bound < 1.02 * design_noise(SPEC).bound


@pytest.mark.parametrize("b", [0.8, 1.55, 3.0])
def test_well_posed_bound_is_never_above_the_thesis_formulation(b):
    spec = SPEC.with_b(b)
    assert design_noise(spec).bound <= design_noise(spec, formulation="thesis").bound * (1 + 1e-4)


@pytest.mark.parametrize("which", ["well_posed", "as_written"])
def test_bound_dominates_the_exact_worst_constant_noise_offset(which, request):
    # A constant δ at a vertex of the noise box is an admissible noise; its equilibrium
    # error −(A+BK)⁻¹BKδ is exact and must lie inside the certified bound.
    c = request.getfixturevalue(which)
    assert _worst_constant_offset(c.K) < c.bound_for(NOISE) <= c.bound * (1 + 1e-9)


def test_verification_is_independent_of_the_solver(well_posed):
    c = well_posed
    ok = verify_noise(c.K, c.R, c.spec, (c.beta1, c.beta2))
    assert ok.passed
    too_big = verify_noise(c.K, c.R, c.spec, (2 * np.linalg.eigvalsh(c.R)[-1], c.beta2))
    assert not too_big.passed and [k.name for k in too_big.checks if not k.passed] == ["noise weight"]
    faster = verify_noise(c.K, c.R, NoiseSpec(5.0, 1.55, NOISE.delta_p, NOISE.delta_v), (c.beta1, c.beta2))
    assert [k.name for k in faster.checks if not k.passed] == ["noise dissipation"]


def test_certificate_implies_theorem_2_1_with_the_same_P(well_posed):
    t = well_posed.tracking()
    assert t.certified and np.allclose(t.P, well_posed.P)
    Acl = A + B @ well_posed.K
    assert np.linalg.eigvalsh(Acl.T @ t.P + t.P @ Acl + 0.04 * t.P)[-1] < 0


def _dissipation_margin(K, b, alpha=0.04):
    """min over R ≻ 0, tr R = 1 of λ_max of (2.28) with S = KR, posed here from the statement in cvxpy
    (A, B from theorems.py, not cortege's builders): negative iff Theorem 2.3 holds for K at this b
    ((2.23a) only asks β₁, β₂ small enough; (2.28) is homogeneous in R, so tr R = 1 loses nothing)."""
    R, t = cp.Variable((4, 4), symmetric=True), cp.Variable()
    S = K @ R
    top = R @ T.A.T + T.A @ R + S.T @ T.B.T + T.B @ S + alpha * R
    M = cp.bmat([[top, T.B @ S], [S.T @ T.B.T, -b * R]])
    prob = cp.Problem(cp.Minimize(t), [0.5 * (M + M.T) << t * np.eye(8), R >> 0, cp.trace(R) == 1])
    prob.solve(solver="CLARABEL")
    assert prob.status == "optimal"
    return float(t.value)


def test_thesis_gain_sits_on_the_feasibility_boundary_at_b_155():
    b_min = min_feasible_b(SPEC, K=K_THESIS, b_range=(1.0, 3.0))
    # the thesis designed this K with b = 1.55 (Example 2.2): it sits on the boundary; the boundary is
    # the root of the dissipation margin of the own cvxpy problem above (measured 1.55002)
    own = brentq(lambda b: _dissipation_margin(K_THESIS, b), 1.50, 1.56, xtol=1e-5)
    assert 1.50 < b_min < 1.56 and own == pytest.approx(1.55, abs=2e-3)
    assert b_min == pytest.approx(own, rel=1e-3)
    c = certify_noise_gain(K_THESIS, SPEC.with_b(1.6))
    assert c.certified and c.bound == pytest.approx(6.89e-3, rel=5e-3)  # own given-gain LMI: test_pinned.py
    assert _worst_constant_offset(K_THESIS) < c.bound


def test_velocity_bound_remark_2_1():
    c = design_noise(NoiseSpec(0.04, 1.55, NOISE.delta_p, NOISE.delta_v, target="velocity"))
    assert c.certified and c.spec.target == "velocity"
    E = np.hstack((np.zeros((2, 2)), np.eye(2)))
    assert c.gamma1 == pytest.approx(np.linalg.eigvalsh(E @ c.R @ E.T)[-1])


def test_b_search_finds_a_bound_no_worse_than_its_grid():
    s = search_b(SPEC, b_range=(0.5, 3.0), points=7)
    finite = s.bound[np.isfinite(s.bound)]
    assert s.best.bound == pytest.approx(finite.min())
    assert s.best.bound <= design_noise(SPEC).bound
    assert s.best.certified and 0.5 <= s.best.spec.b <= 3.0


def test_too_small_b_is_a_clear_error():
    with pytest.raises((InfeasibleDesign, SolverFailure), match="raise b"):
        design_noise(SPEC.with_b(1e-3), fallback=False)


@pytest.mark.parametrize("kwargs, match", [
    ({"alpha": -1.0}, "alpha"),
    ({"b": 0.0}, "`b`"),
    ({"delta_p": 0.0, "delta_v": 0.0}, "cannot both be 0"),
    ({"target": "speed"}, "target"),
])
def test_bad_specs_are_named(kwargs, match):
    args = {"alpha": 0.04, "b": 1.55, "delta_p": 1e-9, "delta_v": 1e-6} | kwargs
    with pytest.raises(ValueError, match=match):
        NoiseSpec(**args)


def test_thesis_weights_must_have_the_thesis_signs():
    with pytest.raises(ValueError, match="Ω_β1 < 0"):
        design_noise(SPEC, formulation="thesis", weights=(1.0, -2.0, 1.0))
