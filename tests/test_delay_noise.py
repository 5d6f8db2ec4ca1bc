"""Delay and noise together: the law reads the noise sample in force at t − τ(t), not the current
one, nor its neighbour (issue 16: the earlier test used constant noise, which cannot tell).

(4.10) with (2.20): a robot measuring late sees ``ẽ(t − τ(t)) = e(t − τ(t)) + δ(t − τ(t))``, where
δ is the sampled sensor's sample held over its interval.  The test draws a random stream,
regenerates the same samples from the seed, and compares the recorded law input
``u_fb(t_k) = K ẽ(t_k − τ(t_k))`` at every step start with that formula evaluated here: e at
t − τ from the recorded errors (a cubic spline of scipy's, not the delay line's Lagrange
stencil) and δ the sample of step ⌊(t − τ)/dt⌋.  The same residual with the sample one step
earlier or later is ~10³ times larger (1.4 against 1.3e-3 of the typical ‖Kδ‖), so an off-by-one in the delay line's index, the held
noise read at t instead of t − τ, or the noise interpolated instead of held, all fail.
"""

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from cortege.design import gain_from_pair
from cortege.model import state_from_planar
from cortege.signals.delay import ConstantDelay, DelayBatch, SinusoidalDelay
from cortege.signals.noise import NoiseStream, UniformNoise
from cortege.signals.references import Ramp
from cortege.simulator import TrackingLoop, kernel, simulate

K = gain_from_pair(-4.0, -3.0)
DT = 0.01
STEPS = 400
NOISE = UniformNoise([-0.05, -0.03, -0.2, -0.1], [0.05, 0.04, 0.2, 0.15])


def _run(engine: str, delay, hold: int, seed: int = 7):
    batch, robots = 2, 2
    ref = Ramp(velocity=(0.6, 0.2))
    x0 = np.stack([state_from_planar(np.array([0.05, -0.02]), np.array([0.6, 0.2])),
                   state_from_planar(np.array([-0.03, 0.04]), np.array([0.55, 0.25]))])
    x0 = np.broadcast_to(x0, (batch, robots, 4)).copy()
    stream = NoiseStream(NOISE, np.random.default_rng(seed), (batch, robots), hold)
    traj = simulate(TrackingLoop(ref, K), x0, dt=DT, t_final=STEPS * DT, noise=stream, delay=delay, engine=engine)
    samples = NoiseStream(NOISE, np.random.default_rng(seed), (batch, robots), hold).block(0, STEPS + 1)
    return traj, samples  # samples: (steps + 1, batch, robot, 4), the noise of every step


def _predicted(traj, samples, taus: np.ndarray, shift: int) -> np.ndarray:
    """K(e(t − τ) + δ_{⌊(t − τ)/dt⌋ + shift}) at every recorded step start, shape (T, batch, robot, 2);
    before t = 0 the history is e(0) and the first sample."""
    t = traj.time
    e = traj.outputs["e"]  # (T, batch, robot, 4), e at every step start
    s = t[:, None] - taus  # (T, batch)
    out = np.empty(e.shape[:-1] + (2,))
    for b in range(e.shape[1]):
        spline = CubicSpline(t, e[:, b], axis=0)
        e_late = np.where((s[:, b] > 0)[:, None, None], spline(np.maximum(s[:, b], 0.0)), e[0, b])
        j = np.clip(np.floor(s[:, b] / DT + 1e-9).astype(int) + shift, 0, samples.shape[0] - 1)
        out[:, b] = np.einsum("ij,trj->tri", K, e_late + samples[j, b])
    return out


ENGINES = ["numpy"] + (["numba"] if kernel.AVAILABLE else [])


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("hold", [1, 3])
def test_the_law_reads_the_noise_sample_held_at_t_minus_tau(engine, hold):
    # per batch member a different delay: Example 4.1's sinusoid (off the grid) and a constant
    # 0.123 s (not a multiple of dt either)
    delay = DelayBatch((SinusoidalDelay(0.15, 0.1, 2.0), ConstantDelay(0.123)))
    traj, samples = _run(engine, delay, hold)
    assert traj.engine == engine
    taus = np.asarray(delay.evaluate(traj.time))  # (T, batch)
    u_fb = traj.outputs["u_fb"]
    scale = np.sqrt(np.mean(np.einsum("ij,tbrj->tbri", K, samples[:-1] - NOISE.mean) ** 2))  # typical ‖Kδ‖
    late = traj.time > 0.3  # past the initial history (τ ≤ 0.25)
    residual = {shift: np.sqrt(np.mean((u_fb - _predicted(traj, samples, taus, shift))[late] ** 2)) / scale
                for shift in (-1, 0, 1)}
    # the right sample leaves the spline's O(dt²) error at the kinks of ë (measured 1.3e-3); a
    # neighbour's leaves the noise itself (with a hold of 3 steps a neighbouring step carries the
    # same sample 2 times in 3)
    assert residual[0] < 1e-2, residual
    assert min(residual[-1], residual[1]) > (0.3 if hold == 1 else 0.1), residual
    # before the delay has elapsed the law sees the initial history e(0) and the first sample
    early = traj.time < 0.099
    np.testing.assert_allclose(u_fb[early], _predicted(traj, samples, taus, 0)[early], rtol=0, atol=1e-12)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_delay_that_is_a_multiple_of_dt_reads_the_stored_sample_exactly(engine):
    """τ = 0.2 = 20·dt: e(t − τ) is the recorded e 20 steps back and δ the sample of that step,
    to round-off (no interpolation is involved)."""
    traj, samples = _run(engine, ConstantDelay(0.2), hold=1, seed=11)
    e, u_fb = traj.outputs["e"], traj.outputs["u_fb"]
    k = np.arange(20, STEPS + 1)
    want = np.einsum("ij,tbrj->tbri", K, e[k - 20] + samples[k - 20])
    np.testing.assert_allclose(u_fb[k], want, rtol=0, atol=1e-12)
    wrong = np.einsum("ij,tbrj->tbri", K, e[k - 20] + samples[k - 19])
    assert np.abs(u_fb[k] - wrong).max() > 1e-2
