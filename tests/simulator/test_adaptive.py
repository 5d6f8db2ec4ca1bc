"""The adaptive robust gain Θ̂ᵢ(t) of the thesis's Section 5.2 (future work) in place of ρᵢ in (3.8):
the update laws (thesis: dΘ̂/dt = γₐ‖w‖; σ-modification: γₐ(‖w‖ − σΘ̂)), the projection, the
platoon loop that carries Θ̂ as state component 4, and the run summary."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cortege.analysis.adaptive import adaptive_summary, tail_slope
from cortege.control import AdaptiveGain, adaptive_rate, gain_matrix
from cortege.signals.formation import ConstantOffsets, column, predecessor_offsets
from cortege.signals.noise import NoiseStream, UniformNoise
from cortege.signals.references import Ramp, circle
from cortege.simulator import PlatoonLoop, kernel, simulate
from cortege.spacing import SpacingPolicy

from ._platoons import BTP, K_FOLL, K_LEAD, LAYER, NOISE, P



def _chain(n=3, reference=None, adaptive=None, rho=0.05, spacing=0.8, policy=None):
    return PlatoonLoop(
        reference=reference or Ramp([0.5, 0.0]),
        offsets=ConstantOffsets(predecessor_offsets(column(n, spacing, 0.0))),
        K=np.stack([K_LEAD] + [K_FOLL] * (n - 1)), BtP=np.stack([np.zeros((2, 4))] + [BTP] * (n - 1)),
        rho=np.array([0.0] + [rho] * (n - 1)), layer=np.array([1.0] + [LAYER] * (n - 1)), adaptive=adaptive,
        spacing=policy or SpacingPolicy())


def _at_equilibrium(loop, batch=1):
    """Every robot on its place in the column, with the reference's heading and speed (zero error)."""
    n = loop.K.shape[0]
    pos, vel, _ = loop.reference.evaluate(0.0)
    d, _ = loop.offsets.evaluate(0.0)
    p = pos + np.vstack((np.zeros(2), np.cumsum(d, axis=0)))
    return np.concatenate((np.broadcast_to(p, (batch, n, 2)), np.full((batch, n, 1), math.atan2(vel[1], vel[0])),
                           np.full((batch, n, 1), np.hypot(*vel))), axis=-1).copy()


def _mean_w(samples=400_000):
    """E‖BᵀPδ‖ of the noise (Monte Carlo; the standard error is ~3e-5 of a value ~0.035)."""
    d = NOISE.sample(np.random.default_rng(123), (samples,))
    return float(np.mean(np.linalg.norm(d @ BTP.T, axis=-1)))


# --------------------------------------------------------------------------- the gain and its rate
def test_adaptive_rate_closed_forms():
    w = np.array([[0.0, 0.3, 2.0]])
    th = np.array([[5.0, 1.0, 4.0]])
    np.testing.assert_array_equal(adaptive_rate(w, th, AdaptiveGain("thesis", rate=2.5)), 2.5 * w)
    np.testing.assert_allclose(adaptive_rate(w, th, AdaptiveGain("sigma", rate=2.0, sigma=0.5)),
                               2.0 * (w - 0.5 * th), rtol=0, atol=1e-15)  # [[-5, -0.4, 0]]
    # projection onto [0, 3]: a positive rate at Θ̂ ≥ 3 is cut, a negative one kept
    proj = AdaptiveGain("sigma", rate=1.0, sigma=0.1, theta_max=3.0)
    np.testing.assert_allclose(adaptive_rate([1.0, 1.0, 0.1, 1.0], [2.0, 3.0, 4.0, 3.5], proj),
                               [0.8, 0.0, 0.1 - 0.4, 0.0], atol=1e-15)
    # broadcasting: one Θ̂ for many ‖w‖ and the converse
    assert adaptive_rate(np.ones((4, 3)), 0.0, AdaptiveGain("thesis")).shape == (4, 3)
    assert adaptive_rate(1.0, np.zeros((2, 5)), AdaptiveGain("thesis")).shape == (2, 5)


def test_sigma_law_bound_and_its_invariance():
    g = AdaptiveGain("sigma", rate=3.0, sigma=0.2, initial=0.4)
    assert g.bound(sup_w=0.05) == pytest.approx(0.4)  # max(Θ̂(0), 0.05/0.2 = 0.25)
    assert g.bound(sup_w=0.2) == pytest.approx(1.0)
    assert AdaptiveGain("thesis").bound() == math.inf
    assert AdaptiveGain("thesis", theta_max=2.0).bound() == 2.0
    # the bound is invariant: at Θ̂ = sup‖w‖/σ the rate is ≤ 0 for every ‖w‖ ≤ sup‖w‖
    w = np.linspace(0.0, 0.2, 101)
    assert np.all(adaptive_rate(w, 1.0, g) <= 0.0)
    # the σ-law integrated exactly for constant ‖w‖: Θ̂(t) = ‖w‖/σ + (Θ̂(0) − ‖w‖/σ) e^{−γσt}
    dt, th = 1e-3, 0.4
    for _ in range(5000):  # RK4 of a linear ODE
        k1 = adaptive_rate(0.01, th, g)
        k2 = adaptive_rate(0.01, th + 0.5 * dt * k1, g)
        k3 = adaptive_rate(0.01, th + 0.5 * dt * k2, g)
        k4 = adaptive_rate(0.01, th + dt * k3, g)
        th = th + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert th == pytest.approx(0.05 + (0.4 - 0.05) * math.exp(-3.0 * 0.2 * 5.0), rel=1e-12)


@pytest.mark.parametrize("kwargs, message", [
    ({"law": "tesis"}, r"adaptive `law` must be 'thesis' .* or 'sigma'"),
    ({"law": "sigma"}, r"adaptive law 'sigma' needs `sigma` > 0 .* e\.g\. sigma = 0\.1"),
    ({"law": "thesis", "sigma": 0.1}, r"adaptive law 'thesis' .* takes no `sigma`; remove sigma"),
    ({"law": "sigma", "sigma": 0.0}, r"adaptive `sigma` must be finite and > 0; got 0\.0"),
    ({"law": "thesis", "rate": -1.0}, r"adaptive `rate` must be finite and > 0; got -1\.0"),
    ({"law": "thesis", "rate": math.inf}, r"adaptive `rate` must be finite and > 0"),
    ({"law": "thesis", "initial": -0.1}, r"adaptive `initial` must be finite and ≥ 0; got -0\.1"),
    ({"law": "thesis", "theta_max": 0.0}, r"adaptive `theta_max` must be finite and > 0"),
    ({"law": "thesis", "initial": 2.0, "theta_max": 1.0}, r"`initial` = 2 is above `theta_max` = 1.*lower initial"),
])
def test_adaptive_gain_refuses_bad_values_naming_the_field(kwargs, message):
    with pytest.raises(ValueError, match=message):
        AdaptiveGain(**kwargs)


def test_adaptive_gain_to_dict():
    assert AdaptiveGain("sigma", rate=2.0, sigma=0.1, initial=0.5, theta_max=3.0).to_dict() == {
        "law": "sigma", "rate": 2.0, "sigma": 0.1, "initial": 0.5, "theta_max": 3.0}
    assert AdaptiveGain("thesis").to_dict() == {"law": "thesis", "rate": 1.0, "sigma": None, "initial": 0.0,
                                                 "theta_max": None}


# --------------------------------------------------------------------------- the loop
def test_loop_shapes_initial_state_and_refusals():
    fixed = _chain()
    loop = _chain(adaptive=AdaptiveGain("sigma", sigma=0.2, initial=0.3))
    assert fixed.state_size == 4 and "theta_hat" not in fixed.output_sizes and fixed._plain
    assert loop.state_size == 5 and not loop._plain
    assert loop.output_sizes == {**fixed.output_sizes, "theta_hat": 1, "w_norm": 1}
    x0 = _at_equilibrium(loop, 2)
    full = loop.initial_state(x0)
    assert full.shape == (2, 3, 5)
    np.testing.assert_array_equal(full[..., :4], x0)
    np.testing.assert_array_equal(full[..., 4], [[0.0, 0.3, 0.3]] * 2)  # the leader's Θ̂ unused: 0
    with pytest.raises(ValueError, match=r"not defined for spacing policy 'cacc'; set adaptive = None"):
        _chain(adaptive=AdaptiveGain("thesis"), rho=0.0, policy=SpacingPolicy("cacc", headway=0.5))
    with pytest.raises(ValueError, match=r"`adaptive` must be a cortege\.control\.AdaptiveGain"):
        _chain(adaptive={"law": "thesis"})


def test_both_engines_run_adaptive_loops():
    loop = _chain(adaptive=AdaptiveGain("thesis"))
    assert kernel.supports(loop) is kernel.AVAILABLE  # the compiled kernel implements the law too
    tr = simulate(loop, _at_equilibrium(loop), dt=0.01, t_final=1.0, engine="auto")
    assert tr.engine == ("numba" if kernel.AVAILABLE else "numpy") and tr.state.shape == (101, 1, 3, 5)
    ref = simulate(loop, _at_equilibrium(loop), dt=0.01, t_final=1.0, engine="numpy")
    np.testing.assert_allclose(tr.state, ref.state, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("law, kw", [("thesis", {}), ("sigma", {"sigma": 0.5})])
def test_at_equilibrium_without_noise_the_estimate_stays_exactly_zero(law, kw):
    # dyadic numbers (dt/6 = 2⁻⁸, spacing 0.75, speed 0.5, heading 0) make every sum exact, so the
    # chain stays at zero error to the last bit and w ≡ 0
    loop = _chain(spacing=0.75, adaptive=AdaptiveGain(law, **kw))
    dt = 3.0 / 128.0
    tr = simulate(loop, _at_equilibrium(loop, 2), dt=dt, t_final=dt * 2560, engine="auto")  # 60 s
    assert tr.time[-1] == 60.0
    assert np.all(tr.outputs["e"] == 0.0) and np.all(tr.outputs["w_norm"] == 0.0)
    assert np.all(tr.state[..., 4] == 0.0) and np.all(tr.outputs["theta_hat"] == 0.0)


def test_at_equilibrium_a_started_estimate_holds_or_leaks_by_its_closed_form():
    dt = 3.0 / 128.0
    hold = _chain(spacing=0.75, adaptive=AdaptiveGain("thesis", initial=0.2))
    leak = _chain(spacing=0.75, adaptive=AdaptiveGain("sigma", rate=2.0, sigma=0.25, initial=0.2))
    th_hold = simulate(hold, _at_equilibrium(hold), dt=dt, t_final=dt * 1280).state[..., 4]
    tr = simulate(leak, _at_equilibrium(leak), dt=dt, t_final=dt * 1280)  # 30 s
    np.testing.assert_array_equal(th_hold[:, 0, 1:], 0.2)  # ‖w‖ = 0: the thesis law holds Θ̂
    # the σ-law with w ≡ 0: Θ̂(t) = Θ̂(0) e^{−γσt}; RK4 gives exactly Θ̂(0) R(z)^k, z = −γσ dt,
    # R(z) = 1 + z + z²/2 + z³/6 + z⁴/24 (global relative error ≈ k z⁵/120 ≈ 2.4e-9 here)
    z = -2.0 * 0.25 * dt
    rk4 = 0.2 * (1 + z + z * z / 2 + z ** 3 / 6 + z ** 4 / 24) ** np.arange(len(tr.time))
    np.testing.assert_allclose(tr.state[:, 0, 1:, 4], np.repeat(rk4[:, None], 2, axis=1), rtol=1e-12)
    np.testing.assert_allclose(tr.state[:, 0, 1:, 4], np.repeat(0.2 * np.exp(-0.5 * tr.time)[:, None], 2, axis=1),
                               rtol=5e-9)
    assert np.all(tr.outputs["e"] == 0.0)  # the robust term acts on w = 0: the chain stays put


def test_a_frozen_estimate_is_the_fixed_rho_loop():
    """rate → 0: Θ̂ ≡ Θ̂(0), and the adaptive loop (numpy, general path) equals the fixed-ρ loop
    with ρ = Θ̂(0) (numpy plain path, and the compiled kernel) to round-off."""
    rng = np.random.default_rng(3)
    ref = circle(3.0, 0.1)
    fixed = _chain(reference=ref, rho=0.05)
    frozen = _chain(reference=ref, rho=0.0, adaptive=AdaptiveGain("thesis", rate=1e-300, initial=0.05))
    x0 = _at_equilibrium(fixed, 3)
    x0[..., :2] += 0.1 * rng.normal(size=(3, 3, 2))
    x0[..., 2] += 0.2 * rng.normal(size=(3, 3))
    kw = dict(dt=0.01, t_final=20.0, record_interval=0.1)
    runs = {name: simulate(lp, x0, noise=NoiseStream(NOISE, np.random.default_rng(7), (3, 3)), engine=e, **kw)
            for name, lp, e in (("fixed", fixed, "numpy"), ("frozen", frozen, "auto"))}
    a, f = runs["frozen"], runs["fixed"]
    assert np.all(a.state[..., 4] == np.where(np.arange(3) > 0, 0.05, 0.0))  # Θ̂ ≡ Θ̂(0)
    scale = float(np.max(np.abs(f.state)))
    assert float(np.max(np.abs(a.state[..., :4] - f.state))) <= 1e-13 * scale
    for name in f.outputs:
        assert float(np.max(np.abs(a.outputs[name] - f.outputs[name]))) <= 1e-13 * max(1.0, scale), name
    for name in f.counts:
        np.testing.assert_array_equal(a.counts[name], f.counts[name], err_msg=name)
    assert np.max(f.counts["outside_layer"][:, 1:]) > 0  # the robust term was really used (saturated part)
    assert np.max(np.linalg.norm(f.outputs["u_robust"][:, :, 1:], axis=-1)) == pytest.approx(0.05, rel=1e-12)  # = ρ
    if kernel.AVAILABLE:
        nb = simulate(fixed, x0, noise=NoiseStream(NOISE, np.random.default_rng(7), (3, 3)), engine="numba", **kw)
        assert float(np.max(np.abs(a.state[..., :4] - nb.state))) <= 1e-12 * scale


# --------------------------------------------------------------------------- drift under noise
T_FINAL, DT, BATCH = 60.0, 0.01, 2


@pytest.fixture(scope="module")
def noisy_runs():
    """Both laws on the ramp, the chain started at equilibrium, uniform symmetric noise (γₐ = 1)."""
    out = {}
    for law, kw in (("thesis", {}), ("sigma", {"sigma": 0.5})):
        loop = _chain(adaptive=AdaptiveGain(law, rate=1.0, **kw))
        out[law] = loop, simulate(loop, _at_equilibrium(loop, BATCH), dt=DT, t_final=T_FINAL, record_interval=DT,
                                  noise=NoiseStream(NOISE, np.random.default_rng(0), (BATCH, 3)))
    return out


def test_thesis_law_drifts_up_without_bound_under_noise(noisy_runs):
    loop, tr = noisy_runs["thesis"]
    th = tr.outputs["theta_hat"][..., 0][:, :, 1:]  # (time, batch, follower)
    gamma, mean_w = loop.adaptive.rate, _mean_w()  # E‖BᵀPδ‖ ≈ 0.0349
    assert np.all(np.diff(th, axis=0) >= 0.0)  # RK4 of a non-negative rate: never decreases
    half = len(tr.time) // 2
    assert tr.time[half] == pytest.approx(T_FINAL / 2)
    # E‖BᵀP(e + δ)‖ ≥ E‖BᵀPδ‖ when δ is symmetric and independent of e (‖a + x‖ + ‖a − x‖ ≥ 2‖x‖),
    # so Θ̂ gains ≈ γₐ E‖BᵀPδ‖ T/2 over the second half; half of that is the margin asserted (the
    # error's response to the noise held over a step lowers ‖w‖ at the later RK4 stages a little)
    gain_2nd_half = th[-1] - th[half]  # measured ≈ 0.96–0.99
    assert np.all(gain_2nd_half >= gamma * mean_w * T_FINAL / 4)
    slope = tail_slope(th, tr.time)  # measured ≈ 0.032 per s
    assert np.all(slope > 0.5 * gamma * mean_w)
    # and the rate never exceeds γₐ·sup‖w‖ (a crude upper check on the integration)
    w_sup = float(np.max(tr.outputs["w_norm"][..., 1:, 0]))
    assert np.all(th[-1] <= 1.01 * gamma * w_sup * T_FINAL)


def test_sigma_law_stays_below_its_bound_and_levels_off(noisy_runs):
    loop, tr = noisy_runs["sigma"]
    g = loop.adaptive
    th = tr.outputs["theta_hat"][..., 0][:, :, 1:]
    w = tr.outputs["w_norm"][..., 0][:, :, 1:]
    bound = np.maximum(g.initial, np.max(w, axis=0) / g.sigma)  # ≈ 0.16 (sup‖w‖ ≈ 0.08, σ = 0.5)
    assert np.all(np.max(th, axis=0) <= bound)
    assert np.all(np.max(th, axis=0) <= 0.7 * bound)  # measured ≤ 0.5: it tracks the mean ‖w‖/σ, not the sup
    late = tr.time >= 0.8 * T_FINAL
    # the averaged equilibrium Θ̂* = E‖w‖/σ, within 15 %
    np.testing.assert_allclose(th[-1], np.mean(w[late], axis=0) / g.sigma, rtol=0.15)
    slope = tail_slope(th, tr.time)  # measured |slope| ≈ 2.5e-4 per s
    assert np.all(np.abs(slope) < 0.02 * g.rate * _mean_w())  # ≈ 0, against the thesis law's ≈ 0.032
    # the same noise drives the thesis law far past the σ-law's bound
    th_thesis = noisy_runs["thesis"][1].outputs["theta_hat"][-1, :, 1:, 0]
    assert np.all(th_thesis > 5 * bound)


def test_adaptive_summary_reports_drift_bound_and_the_rho_of_theorem_3_1(noisy_runs):
    for law in ("thesis", "sigma"):
        loop, tr = noisy_runs[law]
        th = tr.outputs["theta_hat"][..., 0]
        u_norm = np.linalg.norm(tr.outputs["u"], axis=-1)
        s = adaptive_summary(th, tr.time, u_norm, loop.adaptive, w_norm=tr.outputs["w_norm"])
        json.dumps(s, allow_nan=False)  # plain JSON
        assert s["law"] == law and s["gain"] == loop.adaptive.to_dict()
        for key in ("theta_end", "theta_peak", "drift", "predecessor_u_max", "covers_predecessor"):
            assert len(s[key]) == 3 and s[key][0] is None, key
        late = tr.time >= 0.8 * T_FINAL
        for i in (1, 2):
            slopes = [np.polyfit(tr.time[late], th[late, b, i], 1)[0] for b in range(BATCH)]
            assert s["drift"][i] == pytest.approx(max(slopes), rel=1e-9)
            assert s["theta_end"][i] == float(np.max(th[-1, :, i]))
            assert s["theta_peak"][i] == float(np.max(th[:, :, i]))
            pred = np.max(u_norm[:, :, i - 1], axis=0)
            assert s["predecessor_u_max"][i] == float(np.max(pred))
            assert s["covers_predecessor"][i] == bool(np.all(th[-1, :, i] >= pred))
        if law == "sigma":
            assert s["bounded"] == [None, True, True]
            w = tr.outputs["w_norm"][..., 0]
            assert s["bound"][1] == pytest.approx(float(np.max(np.max(w[:, :, 1], axis=0) / 0.5)))
        else:
            assert s["bound"] is None and s["bounded"] is None  # the thesis law has no bound
            assert all(d > 0.01 for d in s["drift"][1:])
            # Θ̂₂ outgrows the leader's noisy ‖u¹‖ (Theorem 3.1's ρ₂), but Θ̂₃ ≈ Θ̂₂ does not cover
            # ‖u²‖, which carries the robust term Θ̂₂: the fixed law's chain ρᵢ₊₁ = ηᵢ + ρᵢ
            assert s["covers_predecessor"][1] is True and s["covers_predecessor"][2] is False
    no_w = adaptive_summary(th, tr.time, u_norm, loop.adaptive)
    assert no_w["bounded"] is None and "needs w_norm" in no_w["notes"][0]
    with pytest.raises(ValueError, match=r"`theta_hat` must have shape \(time, batch, robot\)"):
        adaptive_summary(th[0], tr.time, u_norm, loop.adaptive)


def test_projection_holds_the_estimate_below_theta_max_under_noise():
    loop = _chain(adaptive=AdaptiveGain("thesis", rate=1.0, theta_max=0.3))
    tr = simulate(loop, _at_equilibrium(loop), dt=DT, t_final=30.0, record_interval=0.1,
                  noise=NoiseStream(NOISE, np.random.default_rng(1), (1, 3)))
    th = tr.outputs["theta_hat"][..., 1:, 0]
    w_sup = float(np.max(tr.outputs["w_norm"][..., 1:, 0]))
    assert np.all(th <= 0.3 + DT * w_sup)  # the step that reaches Θ_max may pass it by ≤ γₐ·sup‖w‖·dt
    assert np.all(th[-1] >= 0.3 - 1e-12)  # it got there (≈ 10 s at γₐ E‖w‖ ≈ 0.03 per s) and stays
    s = adaptive_summary(tr.outputs["theta_hat"], tr.time, np.linalg.norm(tr.outputs["u"], axis=-1), loop.adaptive)
    assert s["bound"] == [None, 0.3, 0.3] and s["bounded"] == [None, True, True]
    assert abs(s["drift"][1]) < 1e-9
