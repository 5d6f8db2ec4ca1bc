"""The adaptive robust gain Θ̂ᵢ(t) (:class:`cortege.control.AdaptiveGain`, state component 4) in the
fused numba kernel, against the numpy engine (the reference): the same run to round-off — state,
every output (``theta_hat`` and ``w_norm`` included), counts and variation — with measurement
noise, a batch, saturation and the projection onto [0, Θ_max] binding."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cortege.control import AdaptiveGain, Saturation, gain_matrix
from cortege.signals.delay import SinusoidalDelay
from cortege.signals.formation import ConstantOffsets, column, predecessor_offsets
from cortege.signals.noise import NoiseStream, UniformNoise
from cortege.signals.references import Ramp, circle
from cortege.simulator import PlatoonLoop, kernel, simulate
from cortege.spacing import SpacingPolicy

from ._platoons import BTP, K_FOLL, K_LEAD, LAYER, NOISE, near_column

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba (the 'fast' extra) is not installed")

TMAX = 0.08
BATCH, N = 3, 4


def _chain(n=N, reference=None, adaptive=None, rho=0.05, spacing=0.8, policy=None, saturation=None):
    return PlatoonLoop(
        reference=reference or Ramp([0.5, 0.0]),
        offsets=ConstantOffsets(predecessor_offsets(column(n, spacing, 0.0))),
        K=np.stack([K_LEAD] + [K_FOLL] * (n - 1)), BtP=np.stack([np.zeros((2, 4))] + [BTP] * (n - 1)),
        rho=np.array([0.0] + [rho] * (n - 1)), layer=np.array([1.0] + [LAYER] * (n - 1)), adaptive=adaptive,
        spacing=policy or SpacingPolicy(), saturation=saturation or Saturation())


def _perturbed(loop, batch, seed=5):
    return near_column(loop, batch, np.random.default_rng(seed))


def _rel(a, b):
    scale = max(float(np.max(np.abs(b))), 1e-300)
    return float(np.max(np.abs(a - b))) / scale


def _both(loop, x0, seed=None, **kw):
    """(numpy run, numba run), each with a fresh NoiseStream of the same seed (None: no noise)."""
    from cortege.simulator import threads

    shape = x0.shape[:2]
    runs = []
    for e in ("numpy", "numba"):
        with threads.forced(kernel.threads()):  # the threaded code where the step can use it
            runs.append(simulate(loop, x0, noise=None if seed is None else NoiseStream(NOISE, np.random.default_rng(
                seed), shape), engine=e, **kw))
    assert runs[0].engine == "numpy" and runs[1].engine == "numba"
    if kernel.plan_threads(*shape, kernel.threads()) > 1:
        assert set(runs[1].threads) == {kernel.plan_threads(*shape, kernel.threads())}
    return runs


def _assert_agree(ref, fast, tol=1e-12):
    """Every state, output, count and variation of the kernel's run is the numpy run's to ``tol``
    relative; returns the worst relative difference (state and outputs)."""
    assert fast.state.shape == ref.state.shape
    assert set(fast.outputs) == set(ref.outputs)
    worst = _rel(fast.state, ref.state)
    assert worst < tol, ("state", worst)
    for name in ref.outputs:
        assert fast.outputs[name].shape == ref.outputs[name].shape, name
        r = _rel(fast.outputs[name], ref.outputs[name])
        assert r < tol, (name, r)
        worst = max(worst, r)
    assert set(fast.counts) == set(ref.counts)
    for name in ref.counts:
        np.testing.assert_array_equal(fast.counts[name], ref.counts[name], err_msg=name)
    assert set(fast.variation) == set(ref.variation)
    for name in ref.variation:
        assert _rel(fast.variation[name], ref.variation[name]) < tol, name
    return worst


def test_the_kernel_supports_adaptive_loops():
    loop = _chain(adaptive=AdaptiveGain("thesis"))
    assert kernel.supports(loop) is True
    assert kernel.supports(_chain()) is True  # and still the fixed-ρ loop
    x0 = _perturbed(loop, 2)
    tr = simulate(loop, x0, dt=0.01, t_final=1.0, engine="auto")  # auto: the kernel when installed
    assert tr.engine == "numba" and tr.state.shape == (101, 2, N, 5)
    assert tr.outputs["theta_hat"].shape == tr.outputs["w_norm"].shape == (101, 2, N, 1)
    np.testing.assert_array_equal(tr.outputs["theta_hat"][..., 0], tr.state[..., 4])
    np.testing.assert_array_equal(tr.state[:, :, 0, 4], 0.0)  # the leader's Θ̂ is unused: 0 throughout
    assert set(tr.outputs) == set(loop.output_sizes)


@pytest.mark.parametrize("noisy", [False, True], ids=["clean", "noise"])
@pytest.mark.parametrize("law, kw", [("thesis", {}), ("sigma", {"sigma": 0.2})], ids=["thesis", "sigma"])
def test_adaptive_kernel_agrees_with_numpy(law, kw, noisy):
    """A 4-robot platoon on a circle, batch 3, ‖u‖ ≤ u_max active, the projection Θ̂ ≤ Θ_max binding."""
    gain = AdaptiveGain(law, rate=5.0, initial=0.02, theta_max=TMAX, **kw)
    loop = _chain(reference=circle(3.0, 0.1), adaptive=gain, saturation=Saturation(u_max=0.3))
    x0 = _perturbed(loop, BATCH)
    ref, fast = _both(loop, x0, seed=11 if noisy else None, dt=0.01, t_final=20.0, record_interval=0.05)
    worst = _assert_agree(ref, fast)
    print(f"\n{law} {'noise' if noisy else 'clean'}: worst relative difference {worst:.2e}")
    th = ref.outputs["theta_hat"][..., 1:, 0]
    w = ref.outputs["w_norm"][..., 1:, 0]
    # Θ̂ really adapted, and the projection bound: Θ̂ ≥ Θ_max with a positive rate (set to 0)
    assert np.all(np.max(th, axis=0) > gain.initial + 0.05)
    binding = (th >= TMAX) & (gain.rate * (w - (gain.sigma or 0.0) * th) > 0.0)
    assert np.all(np.any(binding, axis=0))  # every follower of every batch member
    assert np.all(th <= TMAX + 0.01 * gain.rate * float(np.max(w)))  # held there (≤ one step past)
    assert ref.counts["u_max"].sum() > 0  # saturation active
    assert ref.counts["outside_layer"][:, 1:].sum() > 0  # the robust term saturated part used
    if law == "sigma":  # the leakage also pulled Θ̂ down somewhere
        assert np.any(np.diff(th, axis=0) < 0.0)


@pytest.mark.parametrize("policy", [SpacingPolicy("headway", headway=0.6), SpacingPolicy("leader-predecessor", c1=0.5)],
                         ids=lambda p: p.policy)
def test_adaptive_kernel_with_other_policies_delay_noise_and_limits(policy):
    gain = AdaptiveGain("sigma", rate=3.0, sigma=0.3, initial=0.01, theta_max=0.06)
    loop = _chain(adaptive=gain, policy=policy, saturation=Saturation(u_max=0.4, a_max=0.3, omega_max=0.8))
    x0 = _perturbed(loop, BATCH, seed=2)
    ref, fast = _both(loop, x0, seed=4, dt=0.01, t_final=10.0, record_interval=0.1,
                      delay=SinusoidalDelay(0.15, 0.1, 2.0))
    _assert_agree(ref, fast)
    assert np.max(ref.outputs["theta_hat"][..., 1:, 0]) >= 0.06
    assert ref.counts["u_max"].sum() > 0


def test_adaptive_kernel_parallel_path():
    # ≥ PARALLEL_FROM points: the stages are split into chunks over threads (with their halos)
    n = max(kernel.PARALLEL_FROM + 44, 300)
    gain = AdaptiveGain("thesis", rate=4.0, initial=0.0, theta_max=0.05)
    loop = _chain(n=n, adaptive=gain, saturation=Saturation(u_max=0.5))
    x0 = _perturbed(loop, 1, seed=8)
    ref, fast = _both(loop, x0, seed=3, dt=0.01, t_final=3.0, record_interval=0.1)
    _assert_agree(ref, fast)
    assert np.max(ref.outputs["theta_hat"][..., 1:, 0]) >= 0.05


def test_a_frozen_estimate_in_the_kernel_is_the_fixed_rho_kernel():
    """rate → 0: Θ̂ ≡ Θ̂(0), and the adaptive kernel (the policy path, Θ̂ a state) equals the fixed-ρ
    kernel (the thesis's path) with ρ = Θ̂(0) to round-off."""
    ref = circle(3.0, 0.1)
    fixed = _chain(reference=ref, rho=0.05, saturation=Saturation(u_max=0.3))
    frozen = _chain(reference=ref, rho=0.0, adaptive=AdaptiveGain("thesis", rate=1e-300, initial=0.05),
                    saturation=Saturation(u_max=0.3))
    x0 = _perturbed(fixed, BATCH)
    kw = dict(dt=0.01, t_final=10.0, record_interval=0.1, engine="numba")
    f = simulate(fixed, x0, noise=NoiseStream(NOISE, np.random.default_rng(7), (BATCH, N)), **kw)
    a = simulate(frozen, x0, noise=NoiseStream(NOISE, np.random.default_rng(7), (BATCH, N)), **kw)
    assert np.all(a.state[..., 4] == np.where(np.arange(N) > 0, 0.05, 0.0))
    assert _rel(a.state[..., :4], f.state) < 1e-13
    for name in f.outputs:
        assert _rel(a.outputs[name], f.outputs[name]) < 1e-13, name
    for name in f.counts:
        np.testing.assert_array_equal(a.counts[name], f.counts[name], err_msg=name)


def test_adaptive_kernel_keeps_the_other_paths_as_they_were():
    """With adaptive off nothing of the new slots leaks: the fixed-ρ loop records its five outputs
    and a 4-component state, bit for bit with and without an adaptive loop run in between."""
    loop = _chain(reference=circle(3.0, 0.1))
    x0 = _perturbed(loop, 2)
    kw = dict(dt=0.01, t_final=2.0, engine="numba")
    before = simulate(loop, x0, **kw)
    simulate(dataclasses.replace(loop, adaptive=AdaptiveGain("thesis")), x0, **kw)
    after = simulate(loop, x0, **kw)
    assert set(after.outputs) == {"e", "u", "u_fb", "u_robust", "inputs"} and after.state.shape[-1] == 4
    np.testing.assert_array_equal(after.state, before.state)
    for name in before.outputs:
        np.testing.assert_array_equal(after.outputs[name], before.outputs[name])
