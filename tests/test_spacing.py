"""The string-stability certifier of every spacing policy (cortege.analysis.spacing): closed forms,
independent engines (python-control, scipy, today's constant-spacing analysis) and a direct linear
simulation of a leader-predecessor chain."""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp, trapezoid

from cortege.analysis.spacing import (
    StringCertificate,
    certify_string,
    min_headway,
    scalar_transfer,
    string_transfer,
)
from cortege.analysis.string_stability import acceleration_transfer, peak_gain
from cortege.design import gain_from_pair
from cortege.model import A, B
from cortege.spacing import SpacingPolicy

THESIS = (-0.0007, -0.0469)
KS = [(-4.0, -3.0), THESIS, (-1.6724, -0.7615)]


def _headway_l1_closed_form(kp: float, kd: float, h: float) -> float:
    """‖g‖₁ of (kd s + kp)/((s + a)(s + b)) with real poles a < b: g = r_a e^{−at} + r_b e^{−bt}
    changes sign at most once, at t0 = ln(−r_b/r_a)/(b − a), and ∫ is exact on either side."""
    c = kd + h * kp
    disc = c * c - 4 * kp
    assert disc > 0, "this closed form needs real poles"
    a, b = (c - math.sqrt(disc)) / 2, (c + math.sqrt(disc)) / 2
    ra, rb = (kp - kd * a) / (b - a), (kp - kd * b) / (a - b)

    def integral(t0, t1):  # ∫_t0^t1 g
        f = lambda t: -ra / a * math.exp(-a * t) - rb / b * math.exp(-b * t) if math.isfinite(t) else 0.0
        return f(t1) - f(t0)

    if ra * rb < 0 and -rb / ra > 1:
        t0 = math.log(-rb / ra) / (b - a)
        return abs(integral(0, t0)) + abs(integral(t0, math.inf))
    return abs(integral(0, math.inf))


# --------------------------------------------------------------------------- headway
@pytest.mark.parametrize("k1, k2", [(-4.0, -3.0), THESIS])
def test_headway_minimum_is_the_closed_form_and_is_L2_but_not_Linf(k1, k2):
    kp, kd = -k1, -k2
    h = min_headway("headway", [k1, k2])
    assert h == pytest.approx((math.sqrt(kd * kd + 2 * kp) - kd) / kp, rel=1e-15)
    at = certify_string(SpacingPolicy("headway", headway=h), [k1, k2])
    below = certify_string(SpacingPolicy("headway", headway=0.99 * h), [k1, k2])
    assert at.peak_gain <= 1 + 1e-9 and at.string_stable, at.to_dict()
    assert below.peak_gain > 1 + 1e-6 and not below.string_stable, below.to_dict()
    assert at.min_headway == h and below.min_headway == h
    # at h_min the impulse response dips below zero: ‖g‖₁ slightly above 1 (L2, not L∞)
    assert 1 + 1e-3 < at.impulse_l1 < 1.1 and not at.linf_string_stable
    assert at.impulse_l1 == pytest.approx(_headway_l1_closed_form(kp, kd, h), rel=1e-9)
    assert below.impulse_l1 == pytest.approx(_headway_l1_closed_form(kp, kd, 0.99 * h), rel=1e-9)


def test_headway_peak_below_the_minimum_matches_a_polynomial_root():
    """Below h_min the peak is at x = ω*², the positive root of N'D − ND' (a quadratic in x) with
    |G|² = N/D, N = kp² + kd²x, D = x² + (c² − 2kp)x + kp², c = kd + h kp."""
    kp, kd = 4.0, 3.0
    h = 0.5 * min_headway("headway", [-kp, -kd])
    c = kd + h * kp
    poly = np.polysub(np.polymul([kd**2], [1.0, c * c - 2 * kp, kp * kp]),
                      np.polymul([kd**2, kp * kp], [2.0, c * c - 2 * kp]))
    x = max(r.real for r in np.roots(poly) if abs(r.imag) < 1e-12 and r.real > 0)
    w = math.sqrt(x)
    expected = abs(scalar_transfer(SpacingPolicy("headway", headway=h), [-kp, -kd], 1j * w))
    cert = certify_string(SpacingPolicy("headway", headway=h), [-kp, -kd])
    assert cert.peak_gain == pytest.approx(expected, rel=1e-12)
    assert cert.peak_frequency == pytest.approx(w, rel=1e-5)


# --------------------------------------------------------------------------- cacc
@pytest.mark.parametrize("k1, k2", KS)
@pytest.mark.parametrize("h", [0.05, 0.5, 3.0])
def test_cacc_without_delay_is_a_first_order_lag(k1, k2, h):
    pol = SpacingPolicy("cacc", headway=h)
    w = np.logspace(-4, 4, 801)
    expected = (1 + h * h * w * w) ** -0.5
    np.testing.assert_allclose(np.abs(scalar_transfer(pol, [k1, k2], 1j * w)), expected, rtol=1e-9)
    G = string_transfer(pol, [k1, k2], 1j * w)  # the 6-state filter model, cancellation and all
    np.testing.assert_allclose(np.abs(G[:, 0, 0]), expected, rtol=1e-7)
    np.testing.assert_allclose(np.abs(G[:, 0, 1]), 0.0, atol=1e-12)
    cert = certify_string(pol, [k1, k2])
    assert cert.peak_gain == pytest.approx(1.0, abs=1e-12) and cert.peak_frequency == 0.0
    assert cert.impulse_l1 == pytest.approx(1.0, abs=1e-9) and cert.linf_string_stable
    assert cert.min_headway == 0.0


def test_cacc_minimum_headway_grows_with_the_delay():
    K = [-4.0, -3.0]
    hs = [min_headway("cacc", K, theta) for theta in (0.05, 0.1, 0.2)]
    assert hs[0] < hs[1] < hs[2], hs
    for theta, h in zip((0.05, 0.1, 0.2), hs):
        at = certify_string(SpacingPolicy("cacc", headway=h, comm_delay=theta), K)
        below = certify_string(SpacingPolicy("cacc", headway=0.98 * h, comm_delay=theta), K)
        assert at.peak_gain <= 1 + 1e-9 and at.string_stable, at.to_dict()
        assert below.peak_gain > 1 + 1e-6 and not below.string_stable, below.to_dict()
        assert at.min_headway == pytest.approx(h, rel=1e-12)
        # at the minimum |Γ| touches 1 at a finite frequency (a tangency near the peak below it),
        # besides its DC value 1
        assert at.peak_gain == pytest.approx(1.0, abs=1e-9) and below.peak_frequency > 0.1
        w = below.peak_frequency * np.linspace(0.8, 1.2, 40_001)
        touch = np.abs(scalar_transfer(at.policy, K, 1j * w)).max()
        assert touch == pytest.approx(1.0, abs=1e-8) and touch <= 1 + 1e-12


def test_cacc_with_delay_against_python_control():
    """Γ = Γ0 + e^{−θs}Γ1, Γ0 = (kd s + kp)/((hs+1)D), Γ1 = s²/((hs+1)D): frequency response and
    ‖g‖₁ of g(t) = g0(t) + g1(t − θ) from python-control's impulse responses of the two parts."""
    kp, kd, h, theta = 4.0, 3.0, 0.3, 0.1
    pol = SpacingPolicy("cacc", headway=h, comm_delay=theta)
    den = np.polymul([h, 1.0], [1.0, kd, kp])
    G0, G1 = control.tf([kd, kp], den), control.tf([1.0, 0.0, 0.0], den)
    w = np.logspace(-3, 3, 400)
    resp = (control.frequency_response(G0, w).complex.ravel()
            + np.exp(-1j * w * theta) * control.frequency_response(G1, w).complex.ravel())
    np.testing.assert_allclose(scalar_transfer(pol, [-kp, -kd], 1j * w), resp, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(string_transfer(pol, [-kp, -kd], 1j * w)[:, 1, 1], resp, rtol=1e-9, atol=1e-12)
    dt = 1e-4
    T = np.arange(0.0, 40.0 + dt / 2, dt)
    g0 = control.impulse_response(G0, T).outputs.ravel()
    g1 = control.impulse_response(G1, T).outputs.ravel()
    k = int(round(theta / dt))
    g = g0.copy()
    g[k:] += g1[: T.size - k]  # g1(t − θ) for t ≥ θ (the jump at t = θ sits on a grid point)
    l1 = trapezoid(np.abs(g0[: k + 1]), T[: k + 1]) + trapezoid(np.abs(g[k:]), T[k:])
    cert = certify_string(pol, [-kp, -kd])
    assert cert.impulse_l1 == pytest.approx(l1, rel=1e-6)
    assert cert.impulse_l1 > 1  # the delay makes the impulse response change sign
    # python-control's peak on a fine grid agrees with the certified one
    wf = np.linspace(0.0, 20.0, 200_001)
    mag = np.abs(control.frequency_response(G0, wf).complex.ravel()
                 + np.exp(-1j * wf * theta) * control.frequency_response(G1, wf).complex.ravel())
    assert cert.peak_gain >= mag.max() * (1 - 1e-12)
    assert cert.peak_gain == pytest.approx(mag.max(), rel=1e-8)


# --------------------------------------------------------------------------- constant spacing
def test_constant_spacing_with_random_stabilising_gains_always_peaks_above_one():
    """Seiler, Pant & Hedrick (2004): 200 seeded K = [k1 I, k2 I], kp ∈ [1e-3, 1e2], kd ∈ [1e-2, 10]
    (log-uniform).  The peak also matches its closed form at ω*² = kp²(√(1 + 2kd²/kp) − 1)/kd²."""
    rng = np.random.default_rng(20240612)
    kps = 10 ** rng.uniform(-3, 2, 200)
    kds = 10 ** rng.uniform(-2, 1, 200)
    for kp, kd in zip(kps, kds):
        cert = certify_string(SpacingPolicy("constant"), [-kp, -kd])
        w = math.sqrt(kp * kp * (math.sqrt(1 + 2 * kd * kd / kp) - 1) / (kd * kd))
        exact = abs((kd * 1j * w + kp) / (kp - w * w + kd * 1j * w))
        assert cert.peak_gain > 1 + 1e-9 and not cert.string_stable, (kp, kd, cert.to_dict())
        assert cert.peak_gain == pytest.approx(exact, rel=1e-10), (kp, kd)
        assert cert.impulse_l1 >= cert.peak_gain * (1 - 1e-9)  # ‖g‖₁ ≥ ‖G‖∞ always
        assert cert.min_headway is None


def test_constant_spacing_with_general_gains_peaks_above_one():
    """General 2×4 K with sym(−K₁) ≻ 0: at low frequency σ_max(G(jω))² ≈ 1 + ω²·λ_max(sym(−K₁)⁻¹-ish) > 1,
    so the MIMO peak exceeds 1 (20 seeded stabilising samples)."""
    rng = np.random.default_rng(7)
    n = 0
    while n < 20:
        K = rng.normal(size=(2, 4)) * 2
        M = -K[:, :2]
        if np.linalg.eigvals(A + B @ K).real.max() > -1e-3 or np.linalg.eigvalsh(M + M.T).min() <= 0:
            continue
        n += 1
        cert = certify_string(SpacingPolicy("constant"), K)
        assert cert.peak_gain > 1 + 1e-9, K
        assert cert.peak_gain == pytest.approx(peak_gain(K).peak, rel=1e-9)


@pytest.mark.parametrize("k1, k2", KS)
def test_constant_spacing_agrees_with_todays_acceleration_gain(k1, k2):
    K = gain_from_pair(k1, k2)
    cert = certify_string(SpacingPolicy("constant"), K)
    today = peak_gain(K)
    assert cert.peak_gain == pytest.approx(today.peak, rel=1e-9)
    assert cert.peak_frequency == pytest.approx(today.frequency, rel=1e-4)
    s = 1j * np.logspace(-4, 3, 300)
    np.testing.assert_allclose(string_transfer(SpacingPolicy("constant"), K, s), acceleration_transfer(K, s),
                               rtol=1e-12, atol=1e-15)


# --------------------------------------------------------------------------- independent engines
@pytest.mark.parametrize("k1, k2", KS)
@pytest.mark.parametrize("policy", [SpacingPolicy("constant"), SpacingPolicy("headway", headway=0.7),
                                    SpacingPolicy("cacc", headway=0.4, comm_delay=0.15)])
def test_the_mimo_model_and_the_scalar_closed_form_agree(k1, k2, policy):
    """For K = [k1 I, k2 I] the 2×2 state-space transfer is γ(s)·I, and the certificate of the MIMO
    path (a general-K matrix perturbed by 0 is still structured, so perturb it to force that path
    and compare with the limit) matches the scalar one."""
    s = 1j * np.logspace(-5, 4, 500)
    G = string_transfer(policy, [k1, k2], s)
    g = scalar_transfer(policy, [k1, k2], s)
    np.testing.assert_allclose(G[:, 0, 0], g, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(G[:, 1, 1], g, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(G[:, 0, 1], 0, atol=1e-12)
    scalar = certify_string(policy, [k1, k2])
    K = gain_from_pair(k1, k2)
    K[0, 1] = 1e-9 * abs(k1)  # no longer [k1 I, k2 I]: the MIMO model is certified
    mimo = certify_string(policy, K)
    assert mimo.min_headway is None
    assert mimo.peak_gain == pytest.approx(scalar.peak_gain, rel=1e-6)
    assert mimo.impulse_l1 == pytest.approx(scalar.impulse_l1, rel=1e-6)


@pytest.mark.parametrize("k1, k2", KS)
def test_headway_against_python_control_state_space(k1, k2):
    """Per axis ė_p = e_v + h u, ė_v = u − u_{i−1}, u = k1 e_p + k2 e_v: frequency response and ‖g‖₁
    from python-control's impulse response."""
    h = 1.2 * min_headway("headway", [k1, k2])
    pol = SpacingPolicy("headway", headway=h)
    sys = control.ss([[h * k1, 1 + h * k2], [k1, k2]], [[0.0], [-1.0]], [[k1, k2]], 0)
    cert = certify_string(pol, [k1, k2])
    w = cert.peak_frequency * np.logspace(-2, 2, 200) if cert.peak_frequency > 0 else np.logspace(-4, 3, 200)
    np.testing.assert_allclose(control.frequency_response(sys, w).magnitude.ravel(),
                               np.abs(scalar_transfer(pol, [k1, k2], 1j * w)), rtol=1e-10)
    slow = min(-np.linalg.eigvals(sys.A).real)
    T = np.linspace(0.0, 40.0 / slow, 400_001)
    y = control.impulse_response(sys, T).outputs.ravel()
    assert cert.impulse_l1 == pytest.approx(trapezoid(np.abs(y), T), rel=1e-6)


def test_leader_predecessor_against_python_control():
    kp, kd, c1 = 4.0, 5.0, 0.4
    q = (kd + math.sqrt(kd * kd - 4 * kp)) / 2
    sys = control.tf([1 - c1, kd - c1 * q, kp], [1.0, kd, kp])
    pol = SpacingPolicy("leader-predecessor", c1=c1)
    w = np.logspace(-3, 3, 200)
    np.testing.assert_allclose(scalar_transfer(pol, [-kp, -kd], 1j * w),
                               control.frequency_response(sys, w).complex.ravel(), rtol=1e-12)
    cert = certify_string(pol, [-kp, -kd])
    # the zero at −q cancels the pole at −q: G = ((1 − C1)s + q')/(s + q'), q' = kp/q, so
    # sup|G| = G(0) = 1 and g = (1 − C1)δ + C1 q' e^{−q't} ≥ 0, ‖g‖₁ = 1
    assert cert.peak_gain == pytest.approx(1.0, abs=1e-12) and cert.peak_frequency == 0.0
    assert cert.impulse_l1 == pytest.approx(1.0, abs=1e-9) and cert.string_stable and cert.linf_string_stable
    T = np.linspace(0, 20, 200_001)
    y = control.impulse_response(sys - (1 - c1), T).outputs.ravel()  # python-control drops the δ
    assert (1 - c1) + trapezoid(np.abs(y), T) == pytest.approx(cert.impulse_l1, rel=1e-7)


# --------------------------------------------------------------------------- leader-predecessor chain
def _simulate_lp_chain(kp, kd, c1, n_robots=7, t_end=30.0, dt=2e-3):
    """Per axis, robots 1 (leader) … n: p̈ᵢ = aᵢ.  The leader accelerates on its own (a speed change);
    robot 2 also receives a disturbance w(t) on its acceleration.  Followers apply the
    leader-predecessor law with constant spacing (d = 0), robot by robot in increasing order:
    uᵢ = (1 − C1) a_{i−1} + C1 a_1 + k1 e_p + (k2 + C1 q) e_v − C1 q (vᵢ − v_1), a_{i−1} the
    predecessor's acceleration.  Returns t, e (n_robots − 1, t.size) with e[j] = p_{j+2} − p_{j+1},
    and w(t)."""
    k1, k2 = -kp, -kd
    q = (kd + math.sqrt(kd * kd - 4 * kp)) / 2
    lead = lambda t: 0.8 * math.exp(-((t - 3.0) / 1.0) ** 2)
    w = lambda t: 0.5 * math.exp(-((t - 1.5) / 0.3) ** 2) - 0.3 * math.exp(-((t - 2.5) / 0.4) ** 2)

    def rhs(t, x):
        p, v = x[:n_robots], x[n_robots:]
        a = np.empty(n_robots)
        a[0] = lead(t)
        for i in range(1, n_robots):
            e_p, e_v = p[i] - p[i - 1], v[i] - v[i - 1]
            u = (1 - c1) * a[i - 1] + c1 * a[0] + k1 * e_p + (k2 + c1 * q) * e_v - c1 * q * (v[i] - v[0])
            a[i] = u + (w(t) if i == 1 else 0.0)
        return np.concatenate((v, a))

    t = np.arange(0.0, t_end + dt / 2, dt)
    x0 = np.concatenate((np.zeros(n_robots), np.full(n_robots, 1.0)))  # at speed 1, zero spacing errors
    sol = solve_ivp(rhs, (0.0, t_end), x0, method="DOP853", t_eval=t, rtol=1e-11, atol=1e-13)
    assert sol.success
    p = sol.y[:n_robots]
    return t, np.diff(p, axis=0), np.array([w(ti) for ti in t])


def test_leader_predecessor_transfer_matches_a_linear_chain_simulation():
    """e_{p,i} = G e_{p,i−1} for followers i ≥ 4, G the spec's ((1 − C1)s² + (kd − C1 q)s + kp)/D.
    The first two followers differ (docs/spacing.md): e_2 = W/D (robot 2 is forced only by its own
    disturbance: it feeds the leader's acceleration forward exactly) and e_3 = −C1 s/(s + q') e_2."""
    kp, kd, c1 = 4.0, 5.0, 0.6
    q = (kd + math.sqrt(kd * kd - 4 * kp)) / 2
    qq = kp / q
    t, e, w = _simulate_lp_chain(kp, kd, c1)
    pol = SpacingPolicy("leader-predecessor", c1=c1)
    Gnum, Gden = [1 - c1, kd - c1 * q, kp], [1.0, kd, kp]
    scale = np.abs(e[0]).max()

    def lsim(num, den, u):  # linear interpolation of u: O(dt²) ≈ 2e-6 of the scale at dt = 2 ms
        return signal.lsim((num, den), u, t)[1]

    np.testing.assert_allclose(e[0], lsim([1.0], Gden, w), atol=1e-5 * scale)  # e_2 (robot 2) = W/D
    np.testing.assert_allclose(e[1], lsim([-c1, 0.0], [1.0, qq], e[0]), atol=1e-5 * scale)  # e_3
    # the spec's formula is NOT the first link: it would give a different e_3
    assert np.abs(e[1] - lsim(Gnum, Gden, e[0])).max() > 0.1 * np.abs(e[1]).max()
    for i in range(2, e.shape[0]):  # e_4 … e_7
        np.testing.assert_allclose(e[i], lsim(Gnum, Gden, e[i - 1]), atol=1e-5 * scale)
        # ‖g‖₁ = 1: no link from the third follower on amplifies the peak error
        assert np.abs(e[i]).max() <= np.abs(e[i - 1]).max() * (1 + 1e-6)
    # and the certified transfer is the one the simulation follows
    s = 1j * np.logspace(-2, 2, 50)
    np.testing.assert_allclose(scalar_transfer(pol, [-kp, -kd], s), np.polyval(Gnum, s) / np.polyval(Gden, s),
                               rtol=1e-12)


# --------------------------------------------------------------------------- refusals and the record
@pytest.mark.parametrize("policy, K, words", [
    (SpacingPolicy("constant"), [1.0, -3.0], "does not stabilise"),
    (SpacingPolicy("headway", headway=0.5), [-4.0, 3.0], "does not stabilise"),
    (SpacingPolicy("cacc", headway=0.5), [-4.0, 0.5], "does not stabilise"),
    (SpacingPolicy("leader-predecessor", c1=0.5), [-4.0, -3.0], "kd^2 >= 4 kp"),
    (SpacingPolicy("leader-predecessor", c1=0.5), np.array([[-4, 0.1, -5, 0], [0, -4, 0, -5]]), "[k1 I, k2 I]"),
])
def test_meaningless_requests_are_refused_in_one_line(policy, K, words):
    with pytest.raises(ValueError, match=None) as info:
        certify_string(policy, K)
    msg = str(info.value)
    assert words in msg and "\n" not in msg, msg


def test_headway_stabilises_a_negative_kd_at_its_minimum():
    """kd < 0: s² + (kd + h kp)s + kp is Hurwitz for h > −kd/kp, and h_min lies above that."""
    h = min_headway("headway", [-4.0, 1.0])
    assert h > 0.25
    assert certify_string(SpacingPolicy("headway", headway=h), [-4.0, 1.0]).string_stable


def test_min_headway_refusals_and_policies_without_one():
    assert min_headway("constant", [-4, -3]) is None
    assert min_headway("leader-predecessor", [-4, -5]) is None
    with pytest.raises(ValueError, match="kp = -k1"):
        min_headway("headway", [1.0, -3.0])
    with pytest.raises(ValueError, match="no link delay"):
        min_headway("headway", [-4, -3], comm_delay=0.1)
    with pytest.raises(ValueError, match=r"\[k1 I, k2 I\]"):
        min_headway("cacc", np.array([[-4, 0.3, -3, 0], [0, -4, 0, -3]]), 0.1)
    with pytest.raises(ValueError, match="policy_kind"):
        min_headway("platoon", [-4, -3])
    with pytest.raises(ValueError, match="headway"):
        SpacingPolicy("headway", headway=0.0)
    with pytest.raises(ValueError, match="headway"):
        SpacingPolicy("cacc", headway=-1.0, comm_delay=0.1)
    with pytest.raises(ValueError, match="does not take `headway`"):
        SpacingPolicy("constant", headway=0.5)
    with pytest.raises(ValueError, match="c1"):
        SpacingPolicy("leader-predecessor", c1=1.0)


def test_the_certificate_record():
    cert = certify_string(SpacingPolicy("cacc", headway=0.5, comm_delay=0.1), [-4, -3])
    d = cert.to_dict()
    assert list(d) == ["policy", "K", "peak_gain", "peak_frequency", "impulse_l1", "string_stable",
                       "linf_string_stable", "min_headway", "transfer", "grid_check"]
    assert json.loads(json.dumps(d)) == d
    assert d["policy"] == {"policy": "cacc", "headway": 0.5, "comm_delay": 0.1}
    assert d["grid_check"]["consistent"] and d["grid_check"]["impulse_tail_bound"] <= 1e-10
    assert isinstance(cert, StringCertificate) and not cert.K.flags.writeable
    with pytest.raises(ValueError, match="string_stable"):
        StringCertificate(cert.policy, cert.K, 1.5, 1.0, 1.5, True, False, None, "x")
    assert cert.report_lines()[0].startswith("STRING STABLE")


@pytest.mark.parametrize("theta", [0.1, 0.2])
def test_cacc_min_headway_of_a_slow_gain_is_string_stable_by_an_independent_search(theta):
    """The thesis's K peaks a hair above its DC value near ω = √k_p; an independent bounded search
    on the closed form must not find a peak above 1 at the minimum headway the certifier returns."""
    from scipy.optimize import minimize_scalar

    from cortege.analysis.spacing import min_headway, scalar_transfer

    K = [-0.0007, -0.0469]
    h = min_headway("cacc", K, theta)
    policy = SpacingPolicy("cacc", h, theta)
    res = minimize_scalar(lambda w: -abs(scalar_transfer(policy, K, 1j * np.array(w))), bounds=(0.005, 0.1),
                          method="bounded", options={"xatol": 1e-14})
    assert -res.fun <= 1.0 + 1e-9
    below = SpacingPolicy("cacc", 0.999 * h, theta)
    res = minimize_scalar(lambda w: -abs(scalar_transfer(below, K, 1j * np.array(w))), bounds=(0.005, 0.1),
                          method="bounded", options={"xatol": 1e-14})
    assert -res.fun > 1.0 + 1e-9  # and the minimum is tight


def test_leader_predecessor_is_linf_string_stable_only_with_c1_at_most_a_half():
    """The link into robot 3 is −C1·s/(s + q′), ‖·‖₁ = 2C1: above 1 for C1 > 1/2."""
    K = [-4.0, -4.5]
    low = certify_string(SpacingPolicy("leader-predecessor", c1=0.4), K)
    high = certify_string(SpacingPolicy("leader-predecessor", c1=0.8), K)
    assert low.linf_string_stable and low.string_stable
    assert high.string_stable and not high.linf_string_stable and high.impulse_l1 == pytest.approx(1.6)
