"""Every certificate family re-checked by an independent verifier: the theorem's inequalities
rebuilt from its statement in plain numpy (tests/design/theorems.py — R-forms where cortege
checks P-forms, Theorem 4.1's (4.12) assembled by index slices rather than by cortege's
``lmi_matrix``), with the explicit margin theorems.MARGIN, applied to the matrices each design
returns; and where a theorem's conclusion can be computed without an LMI (a closed-loop
trajectory, an H∞ norm), that too."""

import math

import numpy as np
import pytest
from scipy.linalg import expm

from cortege.design import (
    TrackingSpec, certify_gain, design_string, design_tracking, gain_from_pair, lmi_matrix,
)
from cortege.design.delay import DelaySpec, check_given, design_delay
from cortege.design.noise import NoiseSpec, certify_noise_gain, design_noise
from cortege.design.platoon import design_platoon
from cortege.signals.formation import TransitionOffsets
from cortege.signals.noise import UniformNoise
from cortege.spacing import SpacingPolicy

from . import theorems as T

THM22 = TrackingSpec(0.04, 0.04, 4.0, 0.3)  # Example 2.1
NOISE = UniformNoise([0, 0, 0, 0], [2e-5, 2e-5, 1e-3, 1e-3])  # Example 2.2
K41 = gain_from_pair(-4.0, -3.0)  # (4.39b)
DELAY = dict(alpha=0.2, xi=0.1, h=0.25, b=0.2)  # Example 4.1
CORNERS = np.array([[s1 * 4, s2 * 4, s3 * 0.3, s4 * 0.3]
                    for s1 in (-1, 1) for s2 in (-1, 1) for s3 in (-1, 1) for s4 in (-1, 1)])


def peak_feedback(K, e0, t_end, dt):
    """max over t ≤ t_end of ‖Ke(t)‖ for ė = (A+BK)e from each e0 (rows), by exact discretisation."""
    step = expm((T.A + T.B @ K) * dt)
    x, peak = np.asarray(e0, dtype=float).T.copy(), 0.0
    for _ in range(int(t_end / dt) + 1):
        peak = max(peak, float(np.linalg.norm(K @ x, axis=0).max()))
        x = step @ x
    return peak


# --------------------------------------------------------------------------- Theorems 2.1, 2.2
@pytest.mark.parametrize("alpha", [0.01, 0.04, 0.5, 2.0])
def test_theorem_2_1_designs_satisfy_2_8_and_their_envelope(alpha):
    c = design_tracking(TrackingSpec(alpha))
    assert c.certified and T.holds(T.theorem_2_1(c.K, c.P, alpha)), T.theorem_2_1(c.K, c.P, alpha)
    # the conclusion, ‖e(t)‖ ≤ √(e₀ᵀPe₀/λ_min(P))·e^{−αt/2}, on exact closed-loop trajectories
    e0 = np.random.default_rng(1).normal(size=(20, 4))
    for t in (0.5, 2.0 / alpha, 10.0 / alpha):
        e = e0 @ expm((T.A + T.B @ c.K) * t).T
        env = c.error_envelope(e0, np.array([t]))[0]
        assert np.all(np.linalg.norm(e, axis=1) <= env * (1 + 1e-12))


def test_theorem_2_2_design_satisfies_2_11_to_2_13_and_bounds_Ke_from_every_corner():
    c = design_tracking(THM22)
    assert c.certified and T.holds(T.theorem_2_2(c.K, c.P, 0.04, 0.04, 4.0, 0.3))
    assert peak_feedback(c.K, CORNERS, 600.0, 0.5) < 0.04  # (ii): ‖Ke(t)‖ < η for the box's corners


def test_theorem_2_1_and_2_2_certification_of_given_gains_satisfies_the_statement(thesis_K):
    for K, spec in ((thesis_K, THM22), (K41, TrackingSpec(0.2)), (gain_from_pair(-1.6724, -0.7615), TrackingSpec(0.5))):
        c = certify_gain(K, spec)
        slacks = (T.theorem_2_1(c.K, c.P, spec.alpha) if spec.eta is None
                  else T.theorem_2_2(c.K, c.P, spec.alpha, spec.eta, spec.mu1, spec.mu2))
        assert c.certified and T.holds(slacks), slacks


# --------------------------------------------------------------------------- Theorem 2.3, Remark 2.1
@pytest.mark.parametrize("make", [
    lambda: design_noise(NoiseSpec(0.04, 1.55, NOISE.delta_p, NOISE.delta_v)),
    lambda: design_noise(NoiseSpec(0.04, 1.55, NOISE.delta_p, NOISE.delta_v, target="velocity")),
    lambda: design_noise(NoiseSpec(0.04, 1.55, NOISE.delta_p, NOISE.delta_v), formulation="thesis"),
    lambda: certify_noise_gain(gain_from_pair(-1.6724, -0.7615), NoiseSpec(0.04, 1.6, NOISE.delta_p, NOISE.delta_v)),
], ids=["well-posed", "remark-2.1", "as-written", "given-gain"])
def test_theorem_2_3_certificates_satisfy_2_28_and_their_bound_is_2_33(make):
    c = make()
    s = c.spec
    slacks = T.theorem_2_3(c.K, c.R, s.alpha, s.b, c.beta1, c.beta2)
    assert c.certified and T.holds(slacks), slacks
    E = T.E_POSITION if s.target == "position" else T.E_VELOCITY
    # (2.31): ‖E e‖² ≤ γ₁·eᵀR⁻¹e needs E R Eᵀ ⪯ γ₁I
    assert np.linalg.eigvalsh(E @ c.R @ E.T)[-1] <= c.gamma1 * (1 + 1e-12)
    if c.formulation == "thesis":  # R ≺ R_r = diag(γ₁I, ε₀⁻¹I) as printed (2.23b)
        Rr = np.diag([c.gamma1] * 2 + [1 / c.eps0] * 2)
        assert T.slack(Rr - c.R, Rr, c.R) >= T.MARGIN
    assert c.bound == pytest.approx(T.bound_2_33(s.alpha, s.b, c.gamma1, c.beta1, c.beta2, s.delta_p, s.delta_v),
                                    rel=1e-12)
    # Theorem 2.3 (i): with δ = 0 the error decays at α/2, from the same P
    assert T.holds(T.theorem_2_1(c.K, c.P, s.alpha))


# --------------------------------------------------------------------------- Chapter 3
@pytest.fixture(scope="module")
def platoon_certs():
    return certify_gain(gain_from_pair(-0.0007, -0.0469), THM22), certify_gain(gain_from_pair(-0.0007, -0.042), THM22)


@pytest.mark.parametrize("rule", ["thesis", "certified"])
def test_platoon_links_satisfy_3_16_and_rho_follows_the_chain(platoon_certs, rule):
    """(3.16a–c) = (2.11)–(2.13) per robot, rebuilt; ρ along the chain recomputed from its definition:
    thesis ρ₂ = max‖a_r‖ + η₁, ρᵢ₊₁ = ηᵢ + ρᵢ; certified, for the leader (ρ = 0, constant level
    e₀ᵀPe₀·e^{−αt}): ρ₂ = max‖a_r‖ + ‖K¹P^{−1/2}‖₂·√(e₀ᵀPe₀)."""
    lead, fol = platoon_certs
    a_r = 0.00125
    e0 = np.zeros((4, 4))
    e0[0] = [0.1, -0.1, 0.0, 0.01]
    d = design_platoon(lead, [fol] * 3, reference_acceleration=a_r, initial_errors=e0,
                       offsets=TransitionOffsets([[1, -1]] * 3, [[-1, 1]] * 3, 1.0), time=np.linspace(0, 200, 401),
                       layer=0.01, rule=rule)
    for lk in d.links:
        c = lk.certificate
        assert T.holds(T.theorem_2_2(c.K, c.P, 0.04, 0.04, 4.0, 0.3))
    rho = [lk.rho for lk in d.links]
    V0 = float(e0[0] @ lead.P @ e0[0])
    assert d.links[0].level_sup == pytest.approx(V0, rel=1e-12)
    w, V = np.linalg.eigh(lead.P)
    gain = T.norm(lead.K @ V @ np.diag(w**-0.5) @ V.T)
    if rule == "thesis":
        expected = a_r + 0.04
    else:
        expected = a_r + gain * math.sqrt(V0)
        assert expected < a_r + 0.04  # never above the thesis rule where that applies
    assert rho[1] == pytest.approx(expected, rel=1e-9)
    for i in (1, 2):
        assert rho[i + 1] == pytest.approx(d.links[i].feedback_bound + rho[i], rel=1e-12)
        assert d.links[i].input_bound == pytest.approx(d.links[i].feedback_bound + rho[i], rel=1e-12)
    if rule == "thesis":
        assert all(lk.feedback_bound == 0.04 for lk in d.links)


# --------------------------------------------------------------------------- Theorem 4.1
@pytest.fixture(scope="module")
def delay_certs(example_4_1_tight):
    return example_4_1_tight, design_delay(K41, DelaySpec(**DELAY, rho=0.00125), tightest=False)


def _args(c):
    return dict(K=c.K, P=c.P, Q=c.Q, Z1=c.Z1, Z2=c.Z2, N=c.N, delta1=c.delta1, delta2=c.delta2, varsigma1=c.varsigma1)


def test_theorem_4_1_certificates_satisfy_4_12_rebuilt_from_the_statement(delay_certs):
    for c in delay_certs:
        slacks = T.theorem_4_1(**_args(c), **DELAY)
        assert c.certified and T.holds(slacks), slacks
        assert c.radius == pytest.approx(T.radius_4_14(c.P, c.varsigma1, c.delta1, h=0.25, xi=0.1, rho=0.00125),
                                         rel=1e-12)
        # Remark 4.1: K stabilises the undelayed loop
        assert np.linalg.eigvals(T.A + T.B @ K41).real.max() < 0


def test_the_solvers_lmi_builder_agrees_with_the_statement(delay_certs):
    """cortege's lmi_matrix (which the solver and verify_delay share) against the index-slice assembly,
    on the certificate and on random arguments (a sign error in either shows up here)."""
    c = delay_certs[0]
    ours = T.delay_lmi(**_args(c), **DELAY)
    assert np.abs(lmi_matrix(**_args(c), spec=c.spec) - ours).max() <= 1e-13 * np.abs(ours).max()
    rng = np.random.default_rng(7)
    for _ in range(5):
        sym = [(lambda X: X + X.T)(rng.normal(size=(4, 4))) for _ in range(4)]
        K = rng.normal(size=(2, 4))
        N = rng.normal(size=(8, 4))
        d1, d2, s1 = rng.uniform(0.5, 2.0, 3)
        spec = DelaySpec(alpha=0.7, xi=0.3, h=0.4, b=0.6)
        ours = T.delay_lmi(K, *sym, N, d1, d2, s1, alpha=0.7, xi=0.3, h=0.4, b=0.6)
        assert np.abs(lmi_matrix(K, *sym, N, d1, d2, s1, spec) - ours).max() <= 1e-12 * np.abs(ours).max()


def test_printed_tuple_with_delta2_free_satisfies_4_12_rebuilt():
    """check_given's completion of the printed (P, ς₁, δ₁) of (4.40) — and δ₂ = 9 cannot be completed."""
    P = np.array([[227.3297, 0, 71.2285, 0], [0, 227.3297, 0, 71.2285],
                  [71.2285, 0, 78.0058, 0], [0, 71.2285, 0, 78.0058]])
    spec = DelaySpec(**DELAY)
    out = check_given(K41, spec, P, 1.7269e3, 3.4201e3, None)
    assert out["satisfies_4_12"] and out["delta2"] > 9.0
    # with δ₂ = 9: the −hδ₂I block must dominate hN…: no completion exists
    assert not check_given(K41, spec, P, 1.7269e3, 3.4201e3, 9.0)["satisfies_4_12"]


# --------------------------------------------------------------------------- string stability
def test_headway_design_satisfies_decay_and_its_string_gain_by_the_hamiltonian_test():
    for policy, alpha in ((SpacingPolicy("headway", headway=1.0), 0.1), (SpacingPolicy("headway", headway=0.3), 0.5)):
        c = design_string(policy, alpha)
        Acl, Bw, C = T.headway_loop(policy.headway, c.K)
        assert c.certified and T.decay(Acl, c.P, alpha) >= T.MARGIN
        # ‖T‖∞ ≤ 1 + τ: below every γ > 1, never below 1 (T(0) = I)
        assert T.hinf_below(Acl, Bw, C, 1 + 1e-6) and not T.hinf_below(Acl, Bw, C, 1 - 1e-6)


def test_string_designs_with_the_input_bound_satisfy_2_14_and_2_13_rebuilt():
    for policy, loop in ((SpacingPolicy("headway", headway=1.0), T.headway_loop),
                         (SpacingPolicy("cacc", headway=0.5), T.cacc_loop)):
        c = design_string(policy, 0.1, eta=1.0, mu1=0.5, mu2=0.3)
        Acl, Bw, C = loop(policy.headway, c.K)
        P = c.P
        n = P.shape[0]
        assert c.certified and T.decay(Acl, P, 0.1) >= T.MARGIN
        assert T.slack(np.block([[P, C.T], [C, np.eye(2)]]), P, C, C, 1.0) >= T.MARGIN  # η = 1
        E = np.eye(n)[:, :4]
        quarter = 0.25 * np.diag([0.5**-2] * 2 + [0.3**-2] * 2)
        assert T.slack(quarter - E.T @ P @ E, quarter, P) >= T.MARGIN
        if policy.policy == "cacc":  # θ = 0: Γ(s) = 1/(hs + 1), so ‖T‖∞ = 1 exactly
            assert T.hinf_below(Acl, Bw, C, 1 + 1e-6) and not T.hinf_below(Acl, Bw, C, 1 - 1e-6)
