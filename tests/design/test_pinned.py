"""Pinned certificate values, each derived in the test from a source independent of cortege's design
code: the problem re-posed from the theorem's statement in cvxpy written here (not cortege's
builders), the exact worst case of the certified closed loop, or the corrected formulas of
Theorems 4.2/4.3 evaluated in plain math (docs/thesis-notes.md, Chapter 4).

Where each value in tests/design is derived (issue 16):

- 5.836e-3, Theorem 2.3's well-posed bound (Example 2.2, b = 1.55), and K ≈ (−2.310, −1.550):
  ``test_theorem_2_3_well_posed_bound_from_its_statement`` (own cvxpy problem).
- 6.89e-3, the bound (2.33) Theorem 2.3 certifies for the printed K at b = 1.6:
  ``test_theorem_2_3_bound_of_the_printed_gain`` (own given-gain LMI in R).
- 6.98e-3, the thesis formulation at ε₀ = 2·10⁻⁹: a value of Clarabel's path on a badly scaled
  problem (docs/thesis-notes.md), not of the theorem; what is independent of it is bracketed in
  ``test_theorem_2_3_as_written_is_bracketed_by_independent_bounds``.
- 0.01528, the tightest Theorem 4.1 radius (Example 4.1): ``test_tightest_theorem_4_1_radius_by_bisection``.
- 0.268 s, the largest h with (4.12) feasible: ``test_lmi_delay_bound_by_bisection``.
- 34.5 m / 219 m, the corrected Theorem 4.2 radius of Example 4.2 at T_d = 20 s (thesis P / cortege's
  tightest P): ``test_example_4_2_corrected_constants``.
- 0.1350 and 0.3951: printed in the thesis (Example 4.2), reproduced from its printed σ and ς.
- 0.0286: printed in the thesis (Example 4.1), reproduced from its printed P, ς₁, δ₁ and ρ = 0.00125.
- 0.0469 = 2·min(−Re λ(A+BK)) for (2.34): the closed form −k₂ of a complex pair (tests/design/test_tracking.py).
"""

import math

import cvxpy as cp
import numpy as np
import pytest

from cortege.analysis.dwell import constants, level_envelope
from cortege.design import gain_from_pair
from cortege.design.delay import max_delay_bound
from cortege.design.noise import NoiseSpec, certify_noise_gain, design_noise
from cortege.signals.noise import UniformNoise

from . import theorems as T

NOISE = UniformNoise([0, 0, 0, 0], [2e-5, 2e-5, 1e-3, 1e-3])  # Example 2.2
DP, DV = NOISE.delta_p, NOISE.delta_v  # 8e-10 m², 2e-6 m²/s²
K_PRINTED = gain_from_pair(-1.6724, -0.7615)  # Example 2.2
K41 = gain_from_pair(-4.0, -3.0)  # (4.39b)
DELAY = dict(alpha=0.2, xi=0.1, h=0.25, b=0.2)  # Example 4.1
RHO = 0.00125  # 2·0.025², the leader's acceleration on the circle
P_THESIS = np.array([[227.3297, 0, 71.2285, 0], [0, 227.3297, 0, 71.2285],
                     [71.2285, 0, 78.0058, 0], [0, 71.2285, 0, 78.0058]])  # (4.40)
VARSIGMA1, DELTA1, DELTA2 = 1.7269e3, 3.4201e3, 9.0  # (4.40) and Example 4.2


# --------------------------------------------------------------------------- Theorem 2.3
def theorem_2_3_bound(alpha, b, K=None, target="position", m=1e-7):
    """Theorem 2.3, well-posed, from its statement: minimise Δ_p/β₁ + Δ_v/β₂ over R, S (S = KR when K
    is given), β₁, β₂ subject to (2.28) ≺ 0, R ≻ diag(β₁I, β₂I) (2.23a) and E R Eᵀ ⪯ I (γ₁ = 1 fixes
    the scale of the homogeneous problem); the bound is √((b/α)λ_max(E R Eᵀ)(Δ_p/β₁ + Δ_v/β₂)).
    Returns (bound, K, R, β₁, β₂) after checking the solution against the statement in numpy."""
    R = cp.Variable((4, 4), symmetric=True)
    b1, b2 = cp.Variable(pos=True), cp.Variable(pos=True)
    S = cp.Variable((2, 4)) if K is None else K @ R
    top = R @ T.A.T + T.A @ R + S.T @ T.B.T + T.B @ S + alpha * R
    M = cp.bmat([[top, T.B @ S], [S.T @ T.B.T, -b * R]])
    E = T.E_POSITION if target == "position" else T.E_VELOCITY
    Z = np.zeros((2, 2))
    Rl = cp.bmat([[b1 * np.eye(2), Z], [Z, b2 * np.eye(2)]])
    cons = [0.5 * (M + M.T) << -m * np.eye(8), R - Rl >> m * np.eye(4), E @ R @ E.T << np.eye(2)]
    prob = cp.Problem(cp.Minimize((DP * cp.inv_pos(b1) + DV * cp.inv_pos(b2)) / (DP + DV)), cons)
    prob.solve(solver="CLARABEL")
    assert prob.status == "optimal"
    Rv = 0.5 * (R.value + R.value.T)
    Kv = S.value @ np.linalg.inv(Rv) if K is None else K
    beta1, beta2 = float(b1.value), float(b2.value)
    assert T.holds(T.theorem_2_3(Kv, Rv, alpha, b, beta1, beta2))
    gamma1 = float(np.linalg.eigvalsh(E @ Rv @ E.T)[-1])
    return T.bound_2_33(alpha, b, gamma1, beta1, beta2, DP, DV), Kv, Rv, beta1, beta2


@pytest.fixture(scope="module")
def well_posed():
    return design_noise(NoiseSpec(0.04, 1.55, DP, DV))


def test_theorem_2_3_well_posed_bound_from_its_statement(well_posed):
    bound, K, *_ = theorem_2_3_bound(0.04, 1.55)
    assert bound == pytest.approx(5.836e-3, rel=2e-3)
    np.testing.assert_allclose(K[0, [0, 2]], [-2.310, -1.550], rtol=5e-3)
    assert well_posed.bound == pytest.approx(bound, rel=1e-4)


def test_theorem_2_3_bound_of_the_printed_gain():
    bound, *_ = theorem_2_3_bound(0.04, 1.6, K=K_PRINTED)
    assert bound == pytest.approx(6.89e-3, rel=5e-3)
    assert certify_noise_gain(K_PRINTED, NoiseSpec(0.04, 1.6, DP, DV)).bound == pytest.approx(bound, rel=1e-4)


def test_theorem_2_3_as_written_is_bracketed_by_independent_bounds(well_posed):
    """The as-written optimum is set by ε₀, not by the bound; what holds independently: its K is
    within 1 % of the printed K, and the smallest bound (2.33) certifies for that K lies between the
    well-posed optimum and what the as-written certificate claims."""
    c = design_noise(NoiseSpec(0.04, 1.55, DP, DV), formulation="thesis")
    np.testing.assert_allclose(c.K[0, [0, 2]], [-1.6724, -0.7615], rtol=0.01)
    own, *_ = theorem_2_3_bound(0.04, 1.55, K=c.K)
    optimum, *_ = theorem_2_3_bound(0.04, 1.55)
    assert optimum <= own * (1 + 1e-4) and own <= c.bound * (1 + 1e-4)
    assert c.bound == pytest.approx(6.98e-3, rel=5e-3)


@pytest.mark.parametrize("target", ["position", "velocity"])
def test_theorem_2_3_bound_dominates_the_exact_worst_case_of_its_own_gain(target):
    """(2.33) bounds limsup ‖E e(t)‖ over every noise with ‖δ_p‖² ≤ Δ_p, ‖δ_v‖² ≤ Δ_v; the exact
    worst case is the L1 norm of the impulse response from δ to E e (theorems.noise_impulse_worst_case),
    attained by a bang-bang noise.  Measured: 1.337e-3 m against 5.836e-3 m (position, ratio 0.229)
    and 1.90e-3 m/s against 8.81e-3 m/s (Remark 2.1, ratio 0.216)."""
    c = design_noise(NoiseSpec(0.04, 1.55, DP, DV, target=target))
    worst = T.noise_impulse_worst_case(c.K, DP, DV, target=target)
    expected = {"position": (1.3367e-3, 0.229), "velocity": (1.9025e-3, 0.216)}[target]
    assert worst == pytest.approx(expected[0], rel=2e-3)
    assert worst < c.bound and worst / c.bound == pytest.approx(expected[1], abs=5e-3)


def test_noise_worst_case_integrator_against_a_closed_form():
    """theorems.noise_impulse_worst_case where the L1 norm is a DC gain: K = (−1, −2) gives per axis
    e_p = −(δ_p + 2δ_v)/(s + 1)², impulse responses −te^{−t} and −2te^{−t} of one sign, so the worst
    case is √Δ_p·1 + √Δ_v·2."""
    K = gain_from_pair(-1.0, -2.0)
    worst = T.noise_impulse_worst_case(K, 1e-6, 4e-6)
    assert worst == pytest.approx(1e-3 + 2 * 2e-3, rel=1e-6)


# --------------------------------------------------------------------------- Theorem 4.1
def delay_problem(K, *, alpha, xi, h, b, m=1e-7):
    """(4.12)–(4.13) from the statement, as a cvxpy feasibility problem with P ⪰ I (the LMI is
    homogeneous), Q, Z₁, Z₂ ⪰ 0, δ₁, δ₂, ς₁ ≥ m, −𝔼 ⪰ mI and the parameter cap ≥ ς₁ + hδ₁."""
    P, Q, Z1, Z2 = (cp.Variable((4, 4), symmetric=True) for _ in range(4))
    N = cp.Variable((8, 4))
    d1, d2, s1 = cp.Variable(), cp.Variable(), cp.Variable()
    cap = cp.Parameter(nonneg=True, value=1e12)
    g = math.exp(-xi * h)
    A, B = T.A, T.B
    BK = B @ K
    N1, N2 = N[:4], N[4:]
    z = np.zeros
    EN = cp.bmat([[P @ A + A.T @ P + Q + alpha * P + h * Z1 + N1 + N1.T, P @ BK - N1 + N2.T],
                  [BK.T @ P - N1.T + N2, -(1 - b) * g * Q + h * Z2 - N2 - N2.T]])  # ℰ + hZ + Ñ
    NA = h * N @ np.hstack((A, BK))
    PB0 = cp.vstack([P @ B, z((4, 2))])
    Zd = cp.bmat([[Z1, z((4, 4))], [z((4, 4)), Z2]])
    M = cp.bmat([[EN, NA, h * N @ B, h * N, PB0],
                 [NA.T, -h * g * Zd, z((8, 2)), z((8, 4)), z((8, 2))],
                 [(h * N @ B).T, z((2, 8)), -h * d1 * np.eye(2), z((2, 4)), z((2, 2))],
                 [h * N.T, z((4, 8)), z((4, 2)), -h * d2 * np.eye(4), z((4, 2))],
                 [PB0.T, z((2, 8)), z((2, 2)), z((2, 4)), -s1 * np.eye(2)]])
    cons = [0.5 * (M + M.T) << -m * np.eye(24), P >> np.eye(4), Q >> 0, Z1 >> 0, Z2 >> 0,
            d1 >= m, d2 >= m, s1 >= m, s1 + h * d1 <= cap]
    prob = cp.Problem(cp.Minimize(0), cons)

    def feasible():
        """The solution when the solver says optimal and it satisfies the statement in numpy, else None."""
        try:
            prob.solve(solver="CLARABEL")
        except cp.error.SolverError:
            return None
        if prob.status != "optimal":
            return None
        v = dict(K=K, P=P.value, Q=Q.value, Z1=Z1.value, Z2=Z2.value, N=N.value, delta1=float(d1.value),
                 delta2=float(d2.value), varsigma1=float(s1.value))
        return v if T.holds(T.theorem_4_1(**v, alpha=alpha, xi=xi, h=h, b=b)) else None

    return cap, feasible


def test_tightest_theorem_4_1_radius_by_bisection(example_4_1_tight):
    """(4.14) depends on (ς₁ + hδ₁)/λ_min(P) only; by homogeneity its infimum is min(ς₁ + hδ₁) over the
    solutions with P ⪰ I, found here by bisection on the cap.  Measured: r ∈ [0.015274, 0.015279]."""
    cap, feasible = delay_problem(K41, **DELAY)
    v = feasible()
    assert v is not None
    lo, hi = 0.0, v["varsigma1"] + 0.25 * v["delta1"]
    while hi - lo > 1e-3 * hi:
        cap.value = 0.5 * (lo + hi)
        v = feasible()
        if v is None:
            lo = cap.value
        else:
            hi = min(cap.value, v["varsigma1"] + 0.25 * v["delta1"])
    r_hi, r_lo = math.sqrt(RHO**2 * hi / 0.1), math.sqrt(RHO**2 * lo / 0.1)
    assert r_hi == pytest.approx(0.01528, rel=1e-3)
    tight = example_4_1_tight
    assert r_lo * (1 - 1e-3) <= tight.radius <= r_hi * (1 + 2.5e-3)  # cortege bisects to rel_tol 2e-3
    assert tight.radius == pytest.approx(0.01528, rel=5e-3)
    # and below the radius the printed numbers give (0.0286, Example 4.1)
    assert T.radius_4_14(P_THESIS, VARSIGMA1, DELTA1, h=0.25, xi=0.1, rho=RHO) == pytest.approx(0.0286, abs=1e-4)


def test_lmi_delay_bound_by_bisection():
    """The largest h with (4.12) feasible for K = (−4, −3), α = 0.2, ξ = 0.1, b = 0.2: feasible at
    h = 0.25 (Example 4.1), infeasible at the exact constant-delay margin 0.364 s (a sufficient
    condition cannot pass it); bisected on the statement.  Measured: 0.2677 s."""
    lo, hi = 0.25, 0.364

    def ok(h):
        return delay_problem(K41, alpha=0.2, xi=0.1, h=h, b=0.2)[1]() is not None

    assert ok(lo) and not ok(hi)
    while hi - lo > 1e-3 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    assert lo == pytest.approx(0.268, abs=1e-3)
    assert max_delay_bound(K41, 0.2, 0.1, 0.2) == pytest.approx(lo, rel=3e-3)


# --------------------------------------------------------------------------- Theorems 4.2 / 4.3
EX42 = dict(alpha=0.2, xi=0.1, h=0.25, rho=RHO, lam=1.0)


@pytest.mark.parametrize("which", ["thesis P", "tightest P"])
def test_example_4_2_corrected_constants(which, example_4_1_tight):
    """σ from the corrected (4.24a) (λ_max(P)², reversed, e^{2λh}), ς = 1/(ς₁ + hδ₁), C, and the
    radii (4.29) at T_d = 20 s and (4.34) at T_a = 20 s, N₀ = 2, from theorems.py's formulas.
    thesis P, δ₂ = 9, ε = 3 (the thesis's): σ = 7.556e-5, r = 34.48 m (docs: 34.5);
    cortege's tightest P, ε = λ·2√2 (the scenario's offsets): r = 218.6 m (docs: 219)."""
    if which == "thesis P":
        P, s1, d1, d2, eps = P_THESIS, VARSIGMA1, DELTA1, DELTA2, 3.0
        expected = dict(sigma=7.5563e-5, dwell=34.481, average=56.965)
    else:
        c = example_4_1_tight
        P, s1, d1, d2, eps = c.P, c.varsigma1, c.delta1, c.delta2, 2 * math.sqrt(2)
        expected = dict(sigma=8.267e-5, dwell=218.6, average=None)
    sigma = T.sigma_4_24a(P, alpha=0.2, xi=0.1, h=0.25, delta2=d2, lam=1.0)
    C = T.dwell_level(P, s1, d1, d2, **EX42, epsilon=eps)
    lam_min = float(np.linalg.eigvalsh(P)[0])
    dwell = T.radius_4_29(C, lam_min, 0.1, 20.0)
    average = T.radius_4_34(C, lam_min, 0.1, 20.0, 2.0)
    assert sigma == pytest.approx(expected["sigma"], rel=3e-3)
    assert dwell == pytest.approx(expected["dwell"], rel=3e-3)
    if expected["average"] is not None:
        assert average == pytest.approx(expected["average"], rel=1e-3)
    got = constants(P, s1, d1, d2, **EX42, epsilon=eps)
    assert got.sigma == pytest.approx(sigma, rel=1e-12)
    assert got.varsigma == pytest.approx(1.0 / (s1 + 0.25 * d1), rel=1e-15)
    assert got.level == pytest.approx(C, rel=1e-10)
    assert got.dwell_radius(20.0) == pytest.approx(dwell, rel=1e-10)
    assert got.average_dwell_radius(20.0, 2.0) == pytest.approx(average, rel=1e-10)


def test_example_4_2_printed_arithmetic_is_the_thesis_not_the_theorem():
    """0.1350 and 0.3951 are printed in the thesis; they follow from its printed σ = 0.5789 and
    ς = 3.873e-4 — a σ that (4.24a) as printed cannot give (its supremum is 1/(hδ₂) = 0.444)."""
    C = T.dwell_level(P_THESIS, VARSIGMA1, DELTA1, DELTA2, **EX42, epsilon=3.0, sigma=0.5789, varsigma=3.8730e-4)
    lam_min = float(np.linalg.eigvalsh(P_THESIS)[0])
    assert C / lam_min == pytest.approx(0.1350, abs=2e-4)
    assert T.radius_4_29(C, lam_min, 0.1, 20.0) == pytest.approx(0.3951, abs=2e-4)
    assert 0.5789 > 1 / (0.25 * DELTA2)


def test_example_4_2_schedule_aware_envelope_chains_lemma_4_1():
    """level_envelope on Example 4.2's schedule (switch every 20 s among (−1, 1), (1, 1), (1, −1) from
    d(0) = (1, −1), λ = 1) against Lemma 4.1 (4.3) applied piece by piece here, with εₖ = λ‖d(t_k) − d̄ₖ‖,
    and at the switch instants against Theorem 4.2's chain (4.31): V(t_N) ≤ e^{−ξt_N}V₀ + CΣₖe^{−ξ(t_N − t_k)}."""
    c = constants(P_THESIS, VARSIGMA1, DELTA1, DELTA2, **EX42, epsilon=2 * math.sqrt(2))
    targets = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0]])
    times = np.arange(20.0, 120.0, 20.0)
    d, eps = np.array([1.0, -1.0]), []
    for k in range(times.size + 1):
        target = targets[k % 3]
        eps.append(1.0 * np.linalg.norm(d - target))
        d = target + (d - target) * math.exp(-1.0 * 20.0)  # d at the next switch
    eps = np.array(eps)
    V0 = 0.7
    t = np.linspace(0.0, 119.0, 2381)
    W = level_envelope(t, V0, c, times, eps)
    steady = RHO**2 / (c.varsigma * 0.1)
    starts = np.concatenate(([0.0], times))
    V, own = V0, np.empty_like(t)
    for k, t0 in enumerate(starts):
        gam = eps[k] ** 2 / (c.sigma * (2 * 1.0 - 0.1))
        sel = (t >= t0) & (t < (starts[k + 1] if k + 1 < starts.size else np.inf))
        s = t[sel] - t0
        own[sel] = np.exp(-0.1 * s) * V + gam * (np.exp(-0.1 * s) - np.exp(-2.0 * s)) + steady * (1 - np.exp(-0.1 * s))
        if k + 1 < starts.size:
            V = math.exp(-2.0) * V + gam * (math.exp(-2.0) - math.exp(-40.0)) + steady * (1 - math.exp(-2.0))
    np.testing.assert_allclose(W, own, rtol=1e-12)
    for N, tN in enumerate(times, start=1):
        chain = math.exp(-0.1 * tN) * V0 + c.level * sum(math.exp(-0.1 * (tN - tk)) for tk in times[:N])
        assert W[np.searchsorted(t, tN)] <= chain * (1 + 1e-12)
