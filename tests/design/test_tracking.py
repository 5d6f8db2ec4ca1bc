import dataclasses

import control
import numpy as np
import pytest

from cortege.design import (
    TrackingSpec,
    certify_gain,
    design_tracking,
    gain_from_pair,
    max_certified_alpha,
    max_feasible_alpha,
    spectral_alpha,
    verify_tracking,
)
from cortege.errors import InfeasibleDesign
from cortege.model import A, B

THM22 = TrackingSpec(alpha=0.04, eta=0.04, mu1=4.0, mu2=0.3)


@pytest.mark.parametrize("alpha", [0.01, 0.04, 0.5, 2.0])
def test_theorem_2_1_closed_loop_eigenvalues_respect_alpha(alpha):
    cert = design_tracking(TrackingSpec(alpha))
    assert cert.status == "optimal" and cert.certified
    eig = np.linalg.eigvals(A + B @ cert.K)
    # V̇ ≤ −αV forces every mode to decay at least at α/2.
    assert eig.real.max() <= -alpha / 2
    # independent check with python-control
    poles = control.poles(control.ss(A + B @ cert.K, B, np.eye(4), 0))
    assert poles.real.max() <= -alpha / 2
    # and (2.8) rebuilt from the statement in R-form, not by the verify_tracking that issued it
    from . import theorems as T

    assert T.holds(T.theorem_2_1(cert.K, cert.P, alpha))


def test_theorem_2_2_design_certifies_every_inequality():
    cert = design_tracking(THM22)
    assert cert.certified, cert.verification.to_dict()
    K, P = cert.K, cert.P
    eta, D = THM22.eta, THM22.envelope
    # (2.15): KᵀK ≤ η²P, (2.13): P < ¼D⁻¹, (2.9) — rechecked here directly.
    assert np.linalg.eigvalsh(eta**2 * P - K.T @ K).min() > -1e-12
    assert np.linalg.eigvalsh(0.25 * np.linalg.inv(D) - P).min() > 0
    Acl = A + B @ K
    assert np.linalg.eigvalsh(Acl.T @ P + P @ Acl + THM22.alpha * P).max() < 0
    # every box-bounded initial error is admitted (2.19): the corners of the box are the worst case
    corners = np.array([[s1 * 4, s2 * 4, s3 * 0.3, s4 * 0.3] for s1 in (-1, 1) for s2 in (-1, 1) for s3 in (-1, 1) for s4 in (-1, 1)])
    assert np.all(cert.admits_initial_error(corners))
    g = cert.guarantees()
    assert g["feedback_input_bound"] == 0.04 and g["error_decay_rate"] == 0.02


def test_thesis_gain_2_34_is_certified_by_theorem_2_2(thesis_K):
    """The returned P proves (2.11)–(2.13) for the thesis's K, rebuilt from the statement in R-form,
    and what the theorem concludes holds on the exact closed loop: from every corner of the error
    box (|e_p| ≤ μ₁ = 4, |e_v| ≤ μ₂ = 0.3) ‖Ke(t)‖ stays below η = 0.04 and e decays."""
    from scipy.linalg import expm

    from . import theorems as T

    cert = certify_gain(thesis_K, THM22)
    assert cert.certified and cert.origin == "given"
    assert np.array_equal(cert.K, thesis_K)  # the certificate is about the K given, not a re-solved one
    slacks = T.theorem_2_2(thesis_K, cert.P, 0.04, 0.04, 4.0, 0.3)
    assert T.holds(slacks), slacks
    corners = np.array([[s1 * 4, s2 * 4, s3 * 0.3, s4 * 0.3]
                        for s1 in (-1, 1) for s2 in (-1, 1) for s3 in (-1, 1) for s4 in (-1, 1)])
    assert np.all(cert.admits_initial_error(corners))
    step = expm((A + B @ thesis_K) * 1.0)
    x, peak = corners.T.copy(), 0.0
    for _ in range(1500):  # 1500 s: the slow mode decays at 0.0234/s
        peak = max(peak, np.linalg.norm(thesis_K @ x, axis=0).max())
        x = step @ x
    assert peak < 0.04  # measured 0.0239: (2.12)–(2.13) are sufficient, not tight, for this K
    assert np.abs(x).max() < 1e-12 * 4  # and the error has decayed (rate 0.0234/s)


def test_largest_certified_alpha_agrees_with_the_spectrum(thesis_K):
    sup = spectral_alpha(thesis_K)
    assert sup == pytest.approx(0.0469, rel=1e-12)  # 2·(0.0469/2): complex pair, Re = −k2/2
    lmi = max_certified_alpha(thesis_K)
    assert lmi == pytest.approx(sup, rel=2e-3) and lmi < sup
    lmi22 = max_certified_alpha(thesis_K, THM22)
    assert 0.04 < lmi22 <= lmi * (1 + 1e-3)
    assert max_certified_alpha(gain_from_pair(0.1, 0.2)) is None  # not Hurwitz
    assert spectral_alpha(gain_from_pair(0.1, 0.2)) is None


def test_certification_agrees_with_python_control_lyapunov(thesis_K):
    """Independent P from control.lyap must pass cortege's verification below α_sup."""
    alpha = 0.04
    Ashift = A + B @ thesis_K + 0.5 * alpha * np.eye(4)
    P = control.lyap(Ashift.T, np.eye(4))  # Ashiftᵀ P + P Ashift + I = 0
    assert verify_tracking(thesis_K, P, TrackingSpec(alpha)).passed
    # and beyond the spectral supremum no P can exist: the LMI says infeasible
    assert not certify_gain(thesis_K, TrackingSpec(0.05)).certified


def test_verification_catches_a_tampered_certificate():
    cert = design_tracking(THM22)
    bad = dataclasses.replace(cert, K=cert.K * 40.0)  # violates ‖Ke‖ < η on the ellipsoid
    check = verify_tracking(bad.K, bad.P, bad.spec)
    assert not check.passed
    names = {c.name for c in check.checks if not c.passed}
    assert "input bound" in names


def test_inaccurate_status_is_never_a_guarantee():
    cert = design_tracking(THM22)
    inaccurate = dataclasses.replace(cert, status="inaccurate")
    assert inaccurate.verification.passed and not inaccurate.certified
    assert inaccurate.guarantees() == {}


def test_infeasible_theorem_2_2_names_theorem_and_relaxation():
    best = max_feasible_alpha(0.04, 4.0, 0.3)
    assert 0.04 < best < 0.1
    with pytest.raises(InfeasibleDesign, match=r"Theorem 2\.2 is infeasible.*Lower α.*raise η"):
        design_tracking(TrackingSpec(alpha=0.1, eta=0.04, mu1=4.0, mu2=0.3))
    # just below the bisection's answer the design is feasible
    assert design_tracking(TrackingSpec(alpha=best * 0.98, eta=0.04, mu1=4.0, mu2=0.3)).certified


def test_certifying_an_unstable_gain_claims_nothing():
    cert = certify_gain(gain_from_pair(0.1, 0.2), TrackingSpec(0.04))
    assert cert.status == "infeasible" and not cert.certified and cert.guarantees() == {}
    assert cert.condition_number is None


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"alpha": -1.0}, "alpha"),
        ({"alpha": float("nan")}, "alpha"),
        ({"alpha": 0.1, "eta": 0.1}, "needs all of"),
        ({"alpha": 0.1, "eta": 0.1, "mu1": 0.0, "mu2": 1.0}, "mu1"),
    ],
)
def test_bad_specs_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TrackingSpec(**kwargs)


def test_error_envelope_is_the_lyapunov_bound():
    cert = design_tracking(TrackingSpec(0.3))
    e0 = np.array([1.0, -0.5, 0.2, 0.0])
    t = np.array([0.0, 1.0, 10.0])
    env = cert.error_envelope(e0, t)
    lam_min = np.linalg.eigvalsh(cert.P)[0]
    np.testing.assert_allclose(env, np.sqrt(e0 @ cert.P @ e0 / lam_min) * np.exp(-0.15 * t))
    assert env[0] >= np.linalg.norm(e0)
