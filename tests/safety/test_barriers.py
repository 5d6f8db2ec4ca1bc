"""The barrier functions of cortege.safety.barriers against finite differences and the geometry."""

import numpy as np
import pytest

from cortege.safety.barriers import circle_barrier, pair_barrier, wall_barrier

DS = 0.5
GAMMA = 1.3


def _random_pairs(rng, m, r_lo=0.05, r_hi=3.0):
    r = rng.uniform(r_lo, r_hi, m)
    phi = rng.uniform(0, 2 * np.pi, m)
    dp = r[:, None] * np.stack((np.cos(phi), np.sin(phi)), axis=-1)
    dv = rng.normal(0, 1.5, (m, 2))
    du = rng.normal(0, 2.0, (m, 2))
    alpha = rng.uniform(0.3, 4.0, m)
    return dp, dv, du, alpha


def test_pair_hdot_is_the_finite_difference_along_a_double_integrator_motion():
    """Along Δp(t) = Δp + Δv t + ½Δu t², the numerical ḣ equals nᵀΔu − γh − b (i.e. the
    formula α nᵀΔv/|s| + (‖Δv‖² − (nᵀΔv)²)/r + nᵀΔu), on both sides of r = Dₛ."""
    rng = np.random.default_rng(1)
    dp, dv, du, alpha = _random_pairs(rng, 4000)
    r = np.linalg.norm(dp, axis=1)
    keep = np.abs(r - DS) > 0.05 * DS  # away from the root's kink, where ḣ is smooth
    dp, dv, du, alpha, r = dp[keep], dv[keep], du[keep], alpha[keep], r[keep]
    assert np.sum(r < DS) > 100 and np.sum(r > DS) > 1000  # both branches are exercised
    eps = 1e-6

    def h_at(t):
        return pair_barrier(dp + dv * t + 0.5 * du * t * t, dv + du * t, alpha, DS, GAMMA)[0]

    numeric = (h_at(eps) - h_at(-eps)) / (2 * eps)
    h, n, b = pair_barrier(dp, dv, alpha, DS, GAMMA)
    formula = np.sum(n * du, axis=1) - GAMMA * h - b
    np.testing.assert_allclose(numeric, formula, rtol=1e-5, atol=1e-5)
    # and the closed forms of h and n themselves on the root's domain
    out = r > DS
    s = np.sqrt(2 * alpha[out] * (r[out] - DS))
    np.testing.assert_allclose(h[out], s + np.sum(dp[out] * dv[out], axis=1) / r[out], rtol=1e-12)
    np.testing.assert_allclose(n, dp / r[:, None], rtol=1e-12)


def test_h_nonnegative_keeps_the_pair_apart():
    """h ≥ 0 with the pair not separating (nᵀΔv ≤ 0) implies r ≥ Dₛ; inside the disc h ≥ 0 only
    when the pair already separates with ṙ ≥ √(2α(Dₛ − r)) (no continuous h can do better)."""
    rng = np.random.default_rng(2)
    dp, dv, _, alpha = _random_pairs(rng, 20000, r_lo=0.0, r_hi=1.5)
    h, n, _ = pair_barrier(dp, dv, alpha, DS, GAMMA)
    r = np.linalg.norm(dp, axis=1)
    rdot = np.sum(n * dv, axis=1)
    safe = h >= 0
    assert np.sum(safe & (rdot <= 0)) > 1000 and np.sum(~safe) > 1000  # not vacuous
    assert np.all(r[safe & (rdot <= 0)] >= DS)
    inside = safe & (r < DS)
    assert np.sum(inside) > 100
    assert np.all(rdot[inside] >= np.sqrt(2 * alpha[inside] * (DS - r[inside])) - 1e-12)


def test_near_the_boundary_the_braking_term_is_bounded_and_coincident_robots_are_finite():
    rng = np.random.default_rng(3)
    m = 5000
    alpha = rng.uniform(0.5, 3.0, m)
    r = DS * (1 + 10 ** rng.uniform(-14, -2, m))
    s = np.sqrt(2 * alpha * (r - DS))
    rdot = -rng.uniform(0, 1, m) * s  # closing with h = s + ṙ ≥ 0
    phi = rng.uniform(0, 2 * np.pi, m)
    n = np.stack((np.cos(phi), np.sin(phi)), axis=-1)
    h, _, b = pair_barrier(r[:, None] * n, rdot[:, None] * n, alpha, DS, GAMMA)  # radial motion
    assert np.all(h >= -1e-15)
    braking = -(b + GAMMA * h)  # = α ṙ/|s| for radial motion
    assert np.all(np.isfinite(b))
    assert np.all(np.abs(braking) <= alpha * (1 + 1e-9))
    # coincident robots: the fallback direction, finite numbers, a push apart
    fb = np.array([[0.6, 0.8]])
    h0, n0, b0 = pair_barrier(np.zeros((1, 2)), np.array([[0.3, -0.1]]), np.array([2.0]), DS, GAMMA, fb)
    np.testing.assert_allclose(n0, fb)
    assert np.isfinite(b0).all() and h0[0] < 0 and b0[0] > 0
    np.testing.assert_allclose(h0[0], -np.sqrt(2 * 2.0 * DS) + 0.6 * 0.3 - 0.8 * 0.1)


def test_a_circle_is_an_agent_that_never_moves_or_brakes():
    """circle_barrier = the pair barrier with a static partner at the centre (aⱼ = 0, vⱼ = 0),
    separation R + Dₛ/2; and its ḣ is the finite difference."""
    rng = np.random.default_rng(4)
    m = 3000
    p = rng.uniform(-3, 3, (m, 2))
    v = rng.normal(0, 1, (m, 2))
    u = rng.normal(0, 2, (m, 2))
    a = rng.uniform(0.5, 2.0, m)
    c = rng.uniform(-1, 1, (m, 2))
    R = rng.uniform(0.1, 1.0, m)
    h, n, b = circle_barrier(p, v, a, c, R, GAMMA, DS / 2)
    hp, n_p, bp = pair_barrier(p - c, v - np.zeros_like(v), a + 0.0, R + DS / 2, GAMMA)
    np.testing.assert_array_equal(h, hp)
    np.testing.assert_array_equal(b, bp)
    d = np.linalg.norm(p - c, axis=1)
    out = d > R + DS / 2
    np.testing.assert_allclose(h[out], np.sqrt(2 * a[out] * (d[out] - R[out] - DS / 2))
                               + np.sum((p - c)[out] * v[out], axis=1) / d[out], rtol=1e-12)
    keep = np.abs(d - R - DS / 2) > 0.05
    eps = 1e-6

    def h_at(t):
        return circle_barrier(p + v * t + 0.5 * u * t * t, v + u * t, a, c, R, GAMMA, DS / 2)[0]

    numeric = (h_at(eps) - h_at(-eps)) / (2 * eps)
    np.testing.assert_allclose(numeric[keep], (np.sum(n * u, axis=1) - GAMMA * h - b)[keep], rtol=1e-5, atol=1e-5)


def test_wall_barrier_against_its_formula_and_finite_differences():
    rng = np.random.default_rng(5)
    m = 3000
    p = rng.uniform(-2, 2, (m, 2))
    v = rng.normal(0, 1, (m, 2))
    u = rng.normal(0, 2, (m, 2))
    a = rng.uniform(0.5, 2.0, m)
    q = np.array([0.2, -0.4])
    normal = np.array([3.0, 4.0])  # normalised inside
    mhat = normal / 5.0
    h, n, b = wall_barrier(p, v, a, q, normal, DS / 2, GAMMA)
    d = (p - q) @ mhat - DS / 2
    np.testing.assert_allclose(n, np.broadcast_to(mhat, n.shape))
    out = d > 0
    assert np.sum(out) > 500 and np.sum(~out) > 500
    np.testing.assert_allclose(h[out], np.sqrt(2 * a[out] * d[out]) + v[out] @ mhat, rtol=1e-12)
    np.testing.assert_allclose(b[out], -GAMMA * h[out] - a[out] * (v[out] @ mhat) / np.sqrt(2 * a[out] * d[out]),
                               rtol=1e-10)
    assert np.all(h[(~out) & (v @ mhat <= 0)] < 0)  # behind the wall and not leaving: unsafe
    keep = np.abs(d) > 0.05
    eps = 1e-6

    def h_at(t):
        return wall_barrier(p + v * t + 0.5 * u * t * t, v + u * t, a, q, normal, DS / 2, GAMMA)[0]

    numeric = (h_at(eps) - h_at(-eps)) / (2 * eps)
    np.testing.assert_allclose(numeric[keep], (u @ mhat - GAMMA * h - b)[keep], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("shape", [(7,), (3, 5)])
def test_barriers_broadcast_over_leading_axes(shape):
    rng = np.random.default_rng(6)
    dp = rng.normal(0, 1, shape + (2,))
    dv = rng.normal(0, 1, shape + (2,))
    h, n, b = pair_barrier(dp, dv, 2.0, DS, GAMMA)
    assert h.shape == shape and n.shape == shape + (2,) and b.shape == shape
    flat = pair_barrier(dp.reshape(-1, 2), dv.reshape(-1, 2), 2.0, DS, GAMMA)
    np.testing.assert_array_equal(h.ravel(), flat[0])
