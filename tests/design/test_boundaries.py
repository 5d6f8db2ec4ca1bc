"""A solution ON the boundary of its theorem's inequalities is refused, for every certificate family.

Each test builds matrices that satisfy a theorem's inequality only with equality — a P whose
(2.9) vanishes at α = 2·min(−Re λ(A+BK)), a P with a zero eigenvalue, the extreme α, b, β₁, γ₁,
η, μ or ς₁ that a returned solution still proves — and asserts that cortege's numpy re-verification
refuses them and that the independent re-build of the statement (tests/design/theorems.py) does
too.  A point just inside the boundary is accepted by both, so neither check passes by refusing
everything.  A verification that accepted a merely semidefinite matrix (its margin's sign
flipped) fails these tests; it passed the rest of the suite (issue 16).
"""

import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import eigh
from scipy.optimize import brentq

from cortege.analysis.dwell import constants
from cortege.design import (
    TrackingSpec, certify_gain, design_string, design_tracking, gain_from_pair, spectral_alpha, verify_string,
    verify_tracking,
)
from cortege.design.delay import DelaySpec, verify_delay
from cortege.design.noise import NoiseSpec, design_noise, verify_noise
from cortege.design.platoon import design_platoon
from cortege.errors import SolverFailure
from cortege.signals.formation import ConstantOffsets
from cortege.signals.noise import UniformNoise
from cortege.spacing import SpacingPolicy

from . import theorems as T

I2 = np.eye(2)
THM22 = TrackingSpec(0.04, 0.04, 4.0, 0.3)  # Example 2.1
NOISE = UniformNoise([0, 0, 0, 0], [2e-5, 2e-5, 1e-3, 1e-3])  # Example 2.2
NOISE_SPEC = NoiseSpec(0.04, 1.55, NOISE.delta_p, NOISE.delta_v)
K41 = gain_from_pair(-4.0, -3.0)  # (4.39b)
DELAY = dict(alpha=0.2, xi=0.1, h=0.25, b=0.2)  # Example 4.1
INSIDE = 1e-3  # relative step from a boundary into the feasible side


def failed(verification) -> set:
    return {c.name for c in verification.checks if not c.passed}


def generalized_min(F, P) -> float:
    """The largest α with F − αP ⪰ 0 (F, P symmetric, P ≻ 0): the smallest generalised eigenvalue."""
    return float(eigh(0.5 * (F + F.T), 0.5 * (P + P.T), eigvals_only=True)[0])


def with_zero_eigenvalue(P):
    """P minus its smallest eigenpair: positive semidefinite with λ_min = 0 (to round-off)."""
    w, V = np.linalg.eigh(P)
    return P - w[0] * np.outer(V[:, 0], V[:, 0])


# --------------------------------------------------------------------------- Theorem 2.1
def center_P(k1, k2):
    """For K = [k₁I, k₂I] with a complex pair, the P with (A+BK)ᵀP + P(A+BK) + αP = 0 at α = −k₂.

    Per axis the loop shifted by α/2 = −k₂/2 is M = [[m, 1], [k₁, −m]], m = −k₂/2, a centre;
    P₂ = [[−k₁, m], [m, 1]] gives MᵀP₂ + P₂M = 0 (multiply out), and P₂ ≻ 0 iff −k₁ > m²."""
    m = -k2 / 2
    assert -k1 > m * m
    return np.block([[-k1 * I2, m * I2], [m * I2, I2]])


@pytest.mark.parametrize("k1, k2", [(-1.6724, -0.7615), (-0.0007, -0.0469), (-2.31, -1.55)])
def test_theorem_2_1_refuses_alpha_equal_to_the_spectral_supremum(k1, k2):
    """(2.9) is then zero in exact arithmetic: only semidefinite, and round-off in floating point.

    Gains: Example 2.2's printed K, (2.34), and the well-posed Example 2.2 design's K."""
    K = gain_from_pair(k1, k2)
    alpha = spectral_alpha(K)
    assert alpha == pytest.approx(-k2, rel=1e-13)  # Re λ = k₂/2 for a complex pair
    P = center_P(k1, k2)
    Acl = T.A + T.B @ K
    F = Acl.T @ P + P @ Acl + alpha * P
    assert np.abs(F).max() <= 1e-14 * (2 * T.norm(P @ Acl) + alpha * T.norm(P))  # zero but for round-off
    v = verify_tracking(K, P, TrackingSpec(alpha))
    assert not v.passed and failed(v) == {"decay rate"}, v.to_dict()
    assert T.failed(T.theorem_2_1(K, P, alpha)) == {"(2.8)"}
    # the same P just inside: accepted by both
    inside = (1 - INSIDE) * alpha
    assert verify_tracking(K, P, TrackingSpec(inside)).passed
    assert T.holds(T.theorem_2_1(K, P, inside))
    # and no certificate is issued at the supremum itself (a solver that gives up issues none either)
    try:
        assert not certify_gain(K, TrackingSpec(alpha)).certified
    except SolverFailure:
        pass


def test_theorem_2_1_refuses_a_decay_inequality_that_is_only_semidefinite():
    """K = (−3, −4): real modes −1 and −3, α_sup = 2; the modal P makes (2.9) singular, not ≺ 0."""
    K = gain_from_pair(-3.0, -4.0)
    assert spectral_alpha(K) == pytest.approx(2.0, rel=1e-14)
    V = np.array([[1.0, 1.0], [-1.0, -3.0]])  # eigenvectors [1; λ] of [[0, 1], [−3, −4]]
    Vi = np.linalg.inv(V)
    P2 = Vi.T @ Vi
    P = np.block([[P2[0, 0] * I2, P2[0, 1] * I2], [P2[1, 0] * I2, P2[1, 1] * I2]])
    Acl = T.A + T.B @ K
    F = Acl.T @ P + P @ Acl + 2.0 * P
    ev = np.linalg.eigvalsh(F)
    assert abs(ev[-1]) <= 1e-14 * T.norm(F) and ev[0] < -0.1 * T.norm(F)  # singular, negative semidefinite
    assert failed(verify_tracking(K, P, TrackingSpec(2.0))) == {"decay rate"}
    assert T.failed(T.theorem_2_1(K, P, 2.0)) == {"(2.8)"}
    assert verify_tracking(K, P, TrackingSpec(2.0 * (1 - INSIDE))).passed
    assert T.holds(T.theorem_2_1(K, P, 2.0 * (1 - INSIDE)))


@pytest.fixture(scope="module")
def design21():
    return design_tracking(TrackingSpec(0.5))


def test_theorem_2_1_refuses_the_largest_alpha_its_own_P_proves(design21):
    c = design21
    Acl = T.A + T.B @ c.K
    a_star = generalized_min(-(Acl.T @ c.P + c.P @ Acl), c.P)
    assert a_star > 0.5  # the design's α, with its margin
    assert failed(verify_tracking(c.K, c.P, TrackingSpec(a_star))) == {"decay rate"}
    assert not T.holds(T.theorem_2_1(c.K, c.P, a_star))
    assert verify_tracking(c.K, c.P, TrackingSpec(a_star * (1 - INSIDE))).passed
    assert T.holds(T.theorem_2_1(c.K, c.P, a_star * (1 - INSIDE)))


def test_theorem_2_1_refuses_a_P_with_a_zero_eigenvalue(design21):
    c = design21
    P0 = with_zero_eigenvalue(c.P)
    assert abs(np.linalg.eigvalsh(P0)[0]) <= 1e-14 * T.norm(P0)
    v = verify_tracking(c.K, P0, c.spec)
    assert "P positive definite" in failed(v) and "decay rate" in failed(v)  # Pv = 0 ⇒ vᵀ(2.9)v = 0
    assert "R ≻ 0" in T.failed(T.theorem_2_1(c.K, P0, 0.5))
    planted = dataclasses.replace(c, P=P0, verification=v)
    assert not planted.certified and planted.guarantees() == {}


# --------------------------------------------------------------------------- Theorem 2.2
@pytest.fixture(scope="module")
def design22():
    return design_tracking(THM22)


def test_theorem_2_2_refuses_eta_at_the_input_bound_boundary(design22):
    """η* = ‖KP^{−1/2}‖₂ is the smallest η with η²P − KᵀK ⪰ 0: (2.14) is singular there."""
    c = design22
    w, V = np.linalg.eigh(c.P)
    eta = T.norm(c.K @ V @ np.diag(w**-0.5) @ V.T)
    assert eta < 0.04
    at = TrackingSpec(0.04, eta, 4.0, 0.3)
    assert failed(verify_tracking(c.K, c.P, at)) == {"input bound"}
    assert T.failed(T.theorem_2_2(c.K, c.P, 0.04, eta, 4.0, 0.3)) == {"(2.12)"}
    assert verify_tracking(c.K, c.P, TrackingSpec(0.04, eta * (1 + INSIDE), 4.0, 0.3)).passed
    assert T.holds(T.theorem_2_2(c.K, c.P, 0.04, eta * (1 + INSIDE), 4.0, 0.3))


def test_theorem_2_2_refuses_the_error_envelope_at_its_boundary(design22):
    """The largest (μ₁, μ₂) = s·(4, 0.3) with P ⪯ ¼D⁻¹: s² = 1/λ_max(4 D₀^{1/2} P D₀^{1/2})."""
    c = design22
    d0 = np.sqrt(np.diag(THM22.envelope))
    s = 1.0 / math.sqrt(np.linalg.eigvalsh(4 * d0[:, None] * c.P * d0[None, :])[-1])
    assert s > 1.0
    mu1, mu2 = 4.0 * s, 0.3 * s
    assert failed(verify_tracking(c.K, c.P, TrackingSpec(0.04, 0.04, mu1, mu2))) == {"error envelope"}
    assert T.failed(T.theorem_2_2(c.K, c.P, 0.04, 0.04, mu1, mu2)) == {"(2.13)"}
    shrunk = TrackingSpec(0.04, 0.04, mu1 * (1 - INSIDE), mu2 * (1 - INSIDE))
    assert verify_tracking(c.K, c.P, shrunk).passed
    assert T.holds(T.theorem_2_2(c.K, c.P, 0.04, 0.04, mu1 * (1 - INSIDE), mu2 * (1 - INSIDE)))


# --------------------------------------------------------------------------- Theorem 2.3 / Remark 2.1
@pytest.fixture(scope="module")
def noise_cert():
    return design_noise(NOISE_SPEC)


def test_theorem_2_3_refuses_b_at_the_dissipation_boundary(noise_cert):
    """For fixed (K, P), (2.27) ≺ 0 ⇔ b > b* = λ_max(GᵀX⁻¹G, P) with X = −(A_clᵀP + PA_cl + αP),
    G = PBK (Schur complement of the −bP block); at b* it is singular."""
    c = noise_cert
    P = c.P
    Acl = T.A + T.B @ c.K
    X = -(Acl.T @ P + P @ Acl + 0.04 * P)
    G = P @ T.B @ c.K
    b_star = float(eigh(G.T @ np.linalg.solve(X, G), P, eigvals_only=True)[-1])
    assert b_star < 1.55
    at = NOISE_SPEC.with_b(b_star)
    assert failed(verify_noise(c.K, c.R, at, (c.beta1, c.beta2))) == {"noise dissipation"}
    assert T.failed(T.theorem_2_3(c.K, c.R, 0.04, b_star, c.beta1, c.beta2)) == {"(2.28)"}
    above = b_star * (1 + INSIDE)
    assert verify_noise(c.K, c.R, NOISE_SPEC.with_b(above), (c.beta1, c.beta2)).passed
    assert T.holds(T.theorem_2_3(c.K, c.R, 0.04, above, c.beta1, c.beta2))


def test_theorem_2_3_refuses_a_noise_weight_on_its_boundary(noise_cert):
    """β₁* with R − diag(β₁*I, β₂I) singular would certify a smaller bound (2.33) than R allows."""
    c = noise_cert
    R = c.R

    def lam(beta1):
        return np.linalg.eigvalsh(R - np.diag([beta1, beta1, c.beta2, c.beta2]))[0]

    beta1 = brentq(lam, c.beta1, np.linalg.eigvalsh(R)[-1], xtol=1e-300, rtol=1e-15)
    assert abs(lam(beta1)) <= 1e-13 * T.norm(R)
    assert failed(verify_noise(c.K, R, c.spec, (beta1, c.beta2))) == {"noise weight"}
    assert T.failed(T.theorem_2_3(c.K, R, 0.04, 1.55, beta1, c.beta2)) == {"(2.23a)"}
    assert verify_noise(c.K, R, c.spec, (0.5 * (c.beta1 + beta1), c.beta2)).passed


def test_theorem_2_3_as_written_refuses_gamma1_on_the_upper_bound():
    """The thesis formulation's R ≺ R_r = diag(γ₁I, ε₀⁻¹I) (2.23b) with γ₁ at its boundary."""
    c = design_noise(NoiseSpec(0.04, 1.55, NOISE.delta_p, NOISE.delta_v), formulation="thesis", eps0=1e-6)
    assert c.certified
    big = 1.0 / c.eps0

    def lam(g):
        return np.linalg.eigvalsh(np.diag([g, g, big, big]) - c.R)[0]

    g_star = brentq(lam, np.linalg.eigvalsh(c.R[:2, :2])[-1] * 0.5, c.gamma1, xtol=1e-300, rtol=1e-15)
    upper = np.diag([g_star, g_star, big, big])
    assert failed(verify_noise(c.K, c.R, c.spec, (c.beta1, c.beta2), upper)) == {"error weight"}
    upper_in = np.diag([g_star * (1 + INSIDE), g_star * (1 + INSIDE), big, big])
    assert verify_noise(c.K, c.R, c.spec, (c.beta1, c.beta2), upper_in).passed


# --------------------------------------------------------------------------- Chapter 3
def test_platoon_refuses_a_follower_whose_certificate_is_on_the_boundary():
    """Theorem 3.1/3.2 per follower: a follower certificate whose P proves (2.9) only with equality
    (solver status optimal, re-verification failed) gives no link, no ρ for the next robot."""
    leader = certify_gain(gain_from_pair(-0.0007, -0.0469), THM22)
    fol = certify_gain(gain_from_pair(-0.0007, -0.042), THM22)
    assert leader.certified and fol.certified
    k1, k2 = -0.0007, -0.042
    alpha = spectral_alpha(fol.K)
    spec = TrackingSpec(alpha)
    P = center_P(k1, k2)
    boundary = dataclasses.replace(fol, spec=spec, P=P, verification=verify_tracking(fol.K, P, spec))
    assert boundary.status == "optimal" and not boundary.certified
    d = design_platoon(leader, [boundary], reference_acceleration=0.00125, initial_errors=np.zeros((2, 4)),
                       offsets=ConstantOffsets([[1.0, -1.0]]), time=np.linspace(0, 50, 11), layer=0.01,
                       rule="certified")
    assert d.links[0].valid and not d.links[1].valid and not d.certified
    assert math.isinf(d.links[1].input_bound)


def _level_exactly_one(P):
    """An e₀ with e₀ᵀPe₀ == 1.0 exactly in floating point: along seeded directions, the float
    x at which the computed level crosses 1 (found ulp by ulp); kept when it lands on 1.0."""
    rng = np.random.default_rng(16)
    for _ in range(50):
        d = rng.normal(size=4)
        x = 1.0 / math.sqrt(d @ P @ d)
        for _ in range(20):
            v = float(np.einsum("i,ij,j->", x * d, P, x * d))
            if v == 1.0:
                return x * d
            x = np.nextafter(x, 0.0 if v > 1.0 else math.inf)
    raise AssertionError("no direction gives a level of exactly 1")


def test_thesis_rho_rule_refuses_a_level_of_exactly_one():
    """Theorem 3.2 (ii) needs e₀ᵀPe₀ < 1 (2.18): at exactly 1 the leader's ‖Ke‖ < η is not proved,
    so the 'thesis' ρ rule must not count the link as valid."""
    leader = certify_gain(gain_from_pair(-0.0007, -0.0469), THM22)
    fol = certify_gain(gain_from_pair(-0.0007, -0.042), THM22)
    e_one = _level_exactly_one(leader.P)
    kwargs = dict(reference_acceleration=0.00125, offsets=ConstantOffsets([[1.0, -1.0]]),
                  time=np.linspace(0, 50, 11), layer=0.01, rule="thesis")
    at = design_platoon(leader, [fol], initial_errors=np.stack([e_one, np.zeros(4)]), **kwargs)
    assert at.links[0].level_sup == 1.0 and not at.links[0].valid and not at.certified
    inside = design_platoon(leader, [fol], initial_errors=np.stack([(1 - INSIDE) * e_one, np.zeros(4)]), **kwargs)
    assert inside.links[0].valid and inside.certified
    assert inside.links[1].rho == pytest.approx(0.00125 + 0.04, rel=1e-15)  # ρ₂ = max‖a_r‖ + η₁


# --------------------------------------------------------------------------- Theorem 4.1
@pytest.fixture(scope="module")
def delay_cert(example_4_1_tight):
    assert example_4_1_tight.certified
    return example_4_1_tight


def _lmi_max(c, **change):
    p = {"P": c.P, "Q": c.Q, "Z1": c.Z1, "Z2": c.Z2, "N": c.N, "delta1": c.delta1, "delta2": c.delta2,
         "varsigma1": c.varsigma1} | {k: v for k, v in change.items() if k not in DELAY}
    args = DELAY | {k: v for k, v in change.items() if k in DELAY}
    return float(np.linalg.eigvalsh(T.delay_lmi(K41, **p, **args))[-1])


def _verify(c, **change):
    p = {"P": c.P, "Q": c.Q, "Z1": c.Z1, "Z2": c.Z2, "N": c.N, "delta1": c.delta1, "delta2": c.delta2,
         "varsigma1": c.varsigma1} | {k: v for k, v in change.items() if k not in DELAY}
    args = DELAY | {k: v for k, v in change.items() if k in DELAY}
    return (verify_delay(K41, **p, spec=DelaySpec(**args)), T.theorem_4_1(K41, **p, **args))


def test_theorem_4_1_refuses_varsigma1_at_the_lmi_boundary(delay_cert):
    """ς₁ enters (4.12) as −ς₁I and the radius (4.14) through ς₁ + hδ₁: the ς₁* where 𝔼 becomes
    singular would certify a smaller radius than (4.12) proves."""
    c = delay_cert
    s_star = brentq(lambda s: _lmi_max(c, varsigma1=s), 1e-12, c.varsigma1, xtol=1e-300, rtol=1e-15)
    assert s_star < c.varsigma1
    ours, theirs = _verify(c, varsigma1=s_star)
    assert failed(ours) == {"delay LMI"} and T.failed(theirs) == {"(4.12) 𝔼 ≺ 0"}
    mid = 0.5 * (s_star + c.varsigma1)
    ours, theirs = _verify(c, varsigma1=mid)
    assert ours.passed and T.holds(theirs)


def test_theorem_4_1_refuses_alpha_at_the_lmi_boundary(delay_cert):
    """𝔼 grows with α through αP ⪰ 0: the α* with λ_max(𝔼) = 0 is the boundary of this solution."""
    c = delay_cert
    a_star = brentq(lambda a: _lmi_max(c, alpha=a), 0.2, 0.3, xtol=1e-300, rtol=1e-15)
    ours, theirs = _verify(c, alpha=a_star)
    assert failed(ours) == {"delay LMI"} and T.failed(theirs) == {"(4.12) 𝔼 ≺ 0"}
    ours, theirs = _verify(c, alpha=0.5 * (0.2 + a_star))
    assert ours.passed and T.holds(theirs)


def test_theorem_4_1_refuses_a_negative_Q_a_zero_delta_and_a_singular_P(delay_cert):
    c = delay_cert
    w, V = np.linalg.eigh(c.Q)
    Qneg = c.Q - (w[0] + 1e-6 * w[-1]) * np.outer(V[:, 0], V[:, 0])  # λ_min = −1e-6·‖Q‖
    ours, theirs = _verify(c, Q=Qneg)
    assert "Q semidefinite" in failed(ours) and "Q ⪰ 0" in T.failed(theirs)
    Qzero = c.Q - w[0] * np.outer(V[:, 0], V[:, 0])  # λ_min = 0: Q ⪰ 0 allows it
    assert "Q semidefinite" not in failed(_verify(c, Q=Qzero)[0])
    ours, theirs = _verify(c, delta2=0.0)
    assert "δ2 positive" in failed(ours) and "δ2 > 0" in T.failed(theirs)
    ours, theirs = _verify(c, P=with_zero_eigenvalue(c.P))
    assert "P positive definite" in failed(ours) and "P ≻ 0" in T.failed(theirs)


# --------------------------------------------------------------------------- Theorems 4.2 / 4.3
P_THESIS = np.array([[227.3297, 0, 71.2285, 0], [0, 227.3297, 0, 71.2285],
                     [71.2285, 0, 78.0058, 0], [0, 71.2285, 0, 78.0058]])
EX42 = dict(h=0.25, alpha=0.2, xi=0.1, rho=0.00125, epsilon=3.0, lam=1.0)


def test_dwell_constants_refuse_the_boundaries_of_their_hypotheses():
    args = (1.7269e3, 3.4201e3, 9.0)
    with pytest.raises(ValueError, match="positive definite"):
        constants(with_zero_eigenvalue(P_THESIS), *args, **EX42)
    with pytest.raises(ValueError, match="ξ < α"):
        constants(P_THESIS, *args, **(EX42 | {"xi": 0.2}))
    with pytest.raises(ValueError, match="2λ > ξ"):
        constants(P_THESIS, *args, **(EX42 | {"lam": 0.05}))  # 2λ = ξ exactly: γ = ε²/(σ(2λ − ξ)) is infinite
    near = constants(P_THESIS, *args, **(EX42 | {"lam": 0.05 * (1 + INSIDE)}))
    assert math.isfinite(near.level)
    # σ₁ < (α − ξ)λ_min(P) is strict (3.13): σ sits below its value at σ₁ = (α − ξ)λ_min(P)
    c = constants(P_THESIS, *args, **EX42)
    assert c.sigma < T.sigma_4_24a(P_THESIS, alpha=0.2, xi=0.1, h=0.25, delta2=9.0, lam=1.0, fraction=1.0)
    assert c.sigma == pytest.approx(T.sigma_4_24a(P_THESIS, alpha=0.2, xi=0.1, h=0.25, delta2=9.0, lam=1.0), rel=1e-12)


def test_dwell_inverses_refuse_radii_at_their_limits():
    """(4.29): r ≥ √(C/λ_min(P)) for every T_d; (4.34): r ≥ √(C(1 + N₀)/λ_min(P)) for every T_a."""
    c = constants(P_THESIS, 1.7269e3, 3.4201e3, 9.0, **EX42)
    limit = math.sqrt(c.level / c.lam_min)
    assert c.dwell_for_radius(limit * (1 - 1e-12)) is None
    Td = c.dwell_for_radius(limit * (1 + INSIDE))
    assert Td is not None and c.dwell_radius(Td) == pytest.approx(limit * (1 + INSIDE), rel=1e-12)
    limit_a = math.sqrt(c.level * 3.0 / c.lam_min)  # N₀ = 2
    assert c.average_dwell_for_radius(limit_a * (1 - 1e-12), 2.0) is None
    assert c.average_dwell_for_radius(limit_a * (1 + INSIDE), 2.0) is not None


# --------------------------------------------------------------------------- string stability
HEADWAY = SpacingPolicy("headway", headway=1.0)
CACC = SpacingPolicy("cacc", headway=0.5)


@pytest.mark.parametrize("policy, loop", [(HEADWAY, lambda K: T.headway_loop(1.0, K)),
                                          (CACC, lambda K: T.cacc_loop(0.5, K))])
def test_string_design_refuses_the_largest_alpha_its_own_P_proves(policy, loop):
    c = design_string(policy, 0.1)
    assert c.certified
    Acl, _, _ = loop(c.K)
    a_star = generalized_min(-(Acl.T @ c.P + c.P @ Acl), c.P)
    assert a_star > 0.1
    assert failed(verify_string(policy, c.K, c.P, TrackingSpec(a_star))) == {"decay rate"}
    assert T.decay(Acl, c.P, a_star) < T.MARGIN
    inside = a_star * (1 - INSIDE)
    assert verify_string(policy, c.K, c.P, TrackingSpec(inside)).passed
    assert T.decay(Acl, c.P, inside) >= T.MARGIN


def test_string_design_refuses_a_P_with_a_zero_eigenvalue_and_a_storage_on_the_brl_boundary():
    c = design_string(HEADWAY, 0.1)
    v = verify_string(HEADWAY, c.K, with_zero_eigenvalue(c.P), c.spec)
    assert {"P positive definite", "decay rate"} <= failed(v)
    # the BRL's state block −(A_clᵀS + SA_cl + KᵀK) ≻ 0 with S = sP: singular at the smallest s
    Acl, _, C = T.headway_loop(1.0, c.K)

    def lam(s):
        return np.linalg.eigvalsh(-(Acl.T @ (s * c.P) + s * c.P @ Acl + C.T @ C))[0]

    s_star = brentq(lam, 1e-6, 1.0, xtol=1e-300, rtol=1e-15)
    v = verify_string(HEADWAY, c.K, c.P, c.spec, storage_scale=s_star)
    assert "BRL state block" in failed(v) and not v.passed


def _exactly_positive_definite(M) -> bool:
    """Sylvester's criterion in exact rational arithmetic on the float entries of the symmetric M."""
    from fractions import Fraction

    n = len(M)
    F = [[Fraction(float(M[i][j])) for j in range(n)] for i in range(n)]
    for k in range(1, n + 1):  # the k-th leading principal minor by exact Gaussian elimination
        A_ = [row[:k] for row in F[:k]]
        det = Fraction(1)
        for c in range(k):
            pivot = next((r for r in range(c, k) if A_[r][c] != 0), None)
            if pivot is None:
                return False
            if pivot != c:
                A_[c], A_[pivot] = A_[pivot], A_[c]
                det = -det
            det *= A_[c][c]
            for r in range(c + 1, k):
                f = A_[r][c] / A_[c][c]
                A_[r] = [a - f * b for a, b in zip(A_[r], A_[c])]
        if det <= 0:
            return False
    return True


@pytest.mark.parametrize("k1, k2", [(-1.0, -2.0), (-25.0, -10.0), (-100.0, -20.0), (-0.04, -0.4)])
def test_theorem_2_1_accepts_a_double_pole_just_inside_its_supremum(k1, k2):
    """k₂² = 4k₁: a double closed-loop pole at k₂/2 (A + BK not diagonalisable), α = 0.999·α_sup.
    P is badly conditioned there (eig P spans up to 7 decades), so (2.9)'s terms are up to 10⁷
    times its slack, and a margin relative to the terms (1e-9 of them) refused these true
    certificates.  cortege must accept them, and (2.9) must hold exactly: −(A_clᵀP + PA_cl + αP)
    built from the returned floats in rational arithmetic is positive definite (Sylvester)."""
    K = gain_from_pair(k1, k2)
    alpha = 0.999 * spectral_alpha(K)
    cert = certify_gain(K, TrackingSpec(alpha))
    assert cert.certified, cert.verification.to_dict()
    assert np.linalg.cond(cert.P) > 1e3  # the hard case: a badly conditioned P
    from fractions import Fraction

    P = [[Fraction(float(x)) for x in row] for row in cert.P]
    P = [[(P[i][j] + P[j][i]) / 2 for j in range(len(P))] for i in range(len(P))]  # the P checked: sym P
    Acl = [[Fraction(float(x)) for x in row] for row in (T.A + T.B @ K)]
    a = Fraction(float(alpha))
    n = len(P)
    PA = [[sum(P[i][k] * Acl[k][j] for k in range(n)) for j in range(n)] for i in range(n)]
    F = [[-(PA[j][i] + PA[i][j] + a * P[i][j]) for j in range(n)] for i in range(n)]
    assert _exactly_positive_definite(F)
    assert _exactly_positive_definite(P)
