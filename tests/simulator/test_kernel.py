"""The fused numba kernel against the numpy path (the reference): same results to round-off."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from cortege.runs.tracking import certificate_for
from cortege.scenario import load_scenario
from cortege.simulator import TrackingLoop, simulate
from cortege.simulator import kernel

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba (the 'fast' extra) is not installed")

SCENARIOS = sorted((Path(__file__).parents[2] / "scenarios").glob("*.toml"))


def _inputs(sc):
    """(loop, x0, kwargs) exactly as `cortege run` builds them."""
    sim = sc.simulation
    kw = {"dt": sim.dt, "record_interval": sim.record_interval, "divergence_bound": sim.divergence_bound}
    if sc.delay is not None:
        from cortege.runs.delayed import delayed_loop

        loop = delayed_loop(sc, certificate_for(sc.design).K, certificate_for(sc.followers.as_design()).K)
        kw["delay"] = sc.delay.build()
    elif sc.followers is not None:
        from cortege.runs.tracking import certificates_for
        from cortege.runs.platoon import design_for, loop_for

        noise = sc.noise.build() if sc.noise is not None else None
        leader = certificates_for(sc.design, noise)[0]
        follower = certificates_for(sc.followers.as_design(), noise)[0]
        loop = loop_for(sc, design_for(sc, leader, follower))
    else:
        noise = sc.noise.build() if sc.noise is not None else None
        cert = certificate_for(sc.design, noise)
        loop = TrackingLoop(sc.build_reference(), cert.K, v_min=sim.v_min, saturation=sc.saturation.build(),
                            safety=sc.build_safety())
    return loop, kw


def _rel(a, b):
    scale = max(float(np.max(np.abs(b))), 1e-300)
    return float(np.max(np.abs(a - b))) / scale


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_kernel_agrees_with_numpy_on_every_shipped_scenario(path):
    sc = load_scenario(path)
    # a shortened horizon and batch keep the numpy reference quick; everything else as shipped
    sim = sc.simulation
    every = sim.record_interval or sim.dt
    horizon = every * max(1, int(round(min(sim.t_final, 20.0) / every)))
    sc = sc.model_copy(update={"simulation": sim.model_copy(update={"t_final": horizon, "batch": min(sim.batch, 8)})})
    loop, kw = _inputs(sc)
    x0 = sc.initial_states()
    assert kernel.supports(loop)  # every shipped scenario: teams and the centralised filter included
    filters = []

    def fresh(loop):
        """The loop with a filter of its own (a filter keeps counters and neighbour lists)."""
        if loop.safety is None:
            return loop
        filters.append(dataclasses.replace(loop.safety))
        return dataclasses.replace(loop, safety=filters[-1])

    runs = [simulate(fresh(loop), x0, t_final=horizon, noise=sc.noise_stream(), engine=e, **kw)
            for e in ("numpy", "numba")]
    ref, fast = runs
    assert fast.engine == "numba"
    if filters:  # the same filter calls in the same order: counters and per-call series
        a, b = (f.stats for f in filters)
        assert a.calls == b.calls == 4 * ref.n_steps + 1
        for name in ("rebuilds", "constraints", "closed_form", "qp_solves", "iterations", "infeasible", "stopped",
                     "filtered", "far_active"):
            assert getattr(a, name) == getattr(b, name), name
        np.testing.assert_allclose(b.call_gaps, a.call_gaps, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(b.call_clearances, a.call_clearances, rtol=1e-12, atol=1e-12)
        for name in ("filter_active", "filter_infeasible", "safe_stop"):
            np.testing.assert_array_equal(fast.first_set[name], ref.first_set[name])
            np.testing.assert_array_equal(fast.last_set[name], ref.last_set[name])
    assert _rel(fast.state, ref.state) < 1e-12
    for name in ref.outputs:
        assert _rel(fast.outputs[name], ref.outputs[name]) < 1e-12, name
    for name in ref.counts:
        np.testing.assert_array_equal(fast.counts[name], ref.counts[name])
    for name in ref.variation:
        assert _rel(fast.variation[name], ref.variation[name]) < 1e-12


def test_kernel_with_saturation_noise_and_delay_together():
    from cortege.signals.delay import SinusoidalDelay
    from cortege.control import Saturation
    from cortege.signals.noise import NoiseStream, UniformNoise
    from cortege.signals.references import circle

    K = np.hstack((-4.0 * np.eye(2), -3.0 * np.eye(2)))
    loop = TrackingLoop(circle(2.0, 0.025), K, saturation=Saturation(u_max=0.3, a_max=0.2, omega_max=0.5))
    x0 = np.tile(np.array([1.5, 0.3, 1.0, 0.0]), (5, 2, 1))  # v = 0 at the start: the v_min floor is exercised
    noise = lambda: NoiseStream(UniformNoise([-1e-3] * 4, [1e-3] * 4), np.random.default_rng(3), (5, 2))  # noqa: E731
    runs = [simulate(loop, x0, dt=0.01, t_final=20.0, record_interval=0.1, noise=noise(),
                     delay=SinusoidalDelay(0.15, 0.1, 2.0), engine=e) for e in ("numpy", "numba")]
    assert _rel(runs[1].state, runs[0].state) < 1e-12
    for name in runs[0].counts:
        np.testing.assert_array_equal(runs[1].counts[name], runs[0].counts[name])
    assert runs[0].counts["u_max"].sum() > 0 and runs[0].counts["a_max"].sum() > 0


def test_kernel_reports_divergence_like_numpy():
    from cortege.errors import SimulationDiverged
    from cortege.signals.references import Ramp

    loop = TrackingLoop(Ramp((0.4, 0.4)), np.hstack((1.0 * np.eye(2), 0.5 * np.eye(2))))  # unstable gain
    x0 = np.array([[[0.1, 0.0, 0.7, 0.5]]])
    # every step recorded (the kernel flags the step inside a block), and only the two ends (its final check)
    for every, t_final, at in ((0.05, 200.0, None), (10.0, 10.0, "t = 10 s")):
        said = {}
        for engine in ("numpy", "numba"):
            with pytest.raises(SimulationDiverged, match="diverged") as err:
                simulate(loop, x0, dt=0.05, t_final=t_final, record_interval=every, divergence_bound=1e3,
                         engine=engine)
            said[engine] = str(err.value)
        assert said["numpy"] == said["numba"]  # the same instant, and the same magnitude to three digits
        assert "> 1000)" in said["numpy"] or "non-finite" in said["numpy"]
        assert at is None or at in said["numpy"]


def test_kernel_parallel_path_agrees_with_numpy_on_a_long_chain():
    # ≥ PARALLEL_FROM points: the stage is split into chunks over threads
    import sys

    sys.path.insert(0, str(Path(__file__).parents[2] / "bench"))
    from bench_simulation import platoon

    n = max(kernel.PARALLEL_FROM + 44, 300)
    loop, x0 = platoon(n)
    x0 = x0.copy()
    x0[0, 1:, 1] += 0.01 * np.sin(np.arange(1, n))  # off formation: every robot has work to do
    from cortege.simulator import threads

    with threads.forced(kernel.threads()):  # the threaded code (the plan would pick by timing)
        runs = [simulate(loop, x0, dt=0.01, t_final=5.0, record_interval=0.5, engine=e) for e in ("numpy", "numba")]
    if kernel.threads() > 1:
        assert set(runs[1].threads) == {kernel.threads()}
    assert _rel(runs[1].state, runs[0].state) < 1e-12
    for name in runs[0].outputs:
        assert _rel(runs[1].outputs[name], runs[0].outputs[name]) < 1e-12, name
    for name in runs[0].counts:
        np.testing.assert_array_equal(runs[1].counts[name], runs[0].counts[name])


def test_kernel_parallel_path_with_delay_and_noise():
    import sys

    from cortege.signals.delay import SinusoidalDelay
    from cortege.signals.noise import NoiseStream, UniformNoise

    sys.path.insert(0, str(Path(__file__).parents[2] / "bench"))
    from bench_simulation import platoon

    n = max(kernel.PARALLEL_FROM + 44, 300)
    loop, x0 = platoon(n, delay_mask=np.arange(n) > 0)
    x0 = x0.copy()
    x0[0, 1:, 1] += 0.01 * np.cos(np.arange(1, n))
    nz = UniformNoise([-1e-3] * 4, [1e-3] * 4)
    from cortege.simulator import threads

    with threads.forced(kernel.threads()):  # the threaded code (the plan would pick by timing)
        runs = [simulate(loop, x0, dt=0.01, t_final=4.0, record_interval=0.5, delay=SinusoidalDelay(0.15, 0.1, 2.0),
                         noise=NoiseStream(nz, np.random.default_rng(1), (1, n)), engine=e) for e in ("numpy", "numba")]
    if kernel.threads() > 1:
        assert set(runs[1].threads) == {kernel.threads()}
    assert _rel(runs[1].state, runs[0].state) < 1e-12
    for name in runs[0].outputs:
        assert _rel(runs[1].outputs[name], runs[0].outputs[name]) < 1e-12, name


def test_one_kernel_step_is_the_model_on_random_states():
    """The kernel keeps its own inlined copies of cortege.model's formulas; hold them to the
    numpy engine, whose loops call model.py (tracking_error, inputs_from_u, u_from_inputs,
    unicycle_rhs), for one RK4 step from random states: any heading, negative speeds, speeds
    below v_min and at rest, tracking and platoon loops, with and without saturation."""
    from cortege.control import Saturation
    from cortege.model import DEFAULT_V_MIN, inputs_from_u, tracking_error
    from cortege.signals.formation import ConstantOffsets
    from cortege.signals.references import circle
    from cortege.simulator import PlatoonLoop

    rng = np.random.default_rng(7)
    x0 = np.concatenate((rng.normal(size=(6, 3, 2)), rng.uniform(-np.pi, np.pi, (6, 3, 1)),
                         rng.uniform(-1.0, 1.0, (6, 3, 1))), axis=-1)
    x0[0, :, 3] = [0.0, -0.0, 0.5 * DEFAULT_V_MIN]
    x0[1, :, 3] = [-0.5 * DEFAULT_V_MIN, -2.0, DEFAULT_V_MIN]
    K = np.hstack((-4.0 * np.eye(2), -3.0 * np.eye(2))) + 0.1 * rng.normal(size=(2, 4))
    ref = circle(2.0, 0.25)
    platoon_gains = dict(K=np.stack([K] * 3), BtP=np.concatenate((np.zeros((1, 2, 4)), rng.normal(size=(2, 2, 4)))),
                         rho=np.array([0.0, 0.3, 0.2]), layer=np.array([1.0, 0.05, 0.5]))
    for sat in (Saturation(), Saturation(u_max=0.3, a_max=0.2, omega_max=0.5)):
        loops = (TrackingLoop(ref, K, saturation=sat),
                 PlatoonLoop(ref, ConstantOffsets(rng.normal(size=(2, 2))), saturation=sat, **platoon_gains))
        for loop in loops:
            ref_run, fast = (simulate(loop, x0, dt=0.01, t_final=0.01, engine=e) for e in ("numpy", "numba"))
            assert fast.engine == "numba"
            assert _rel(fast.state, ref_run.state) < 1e-12
            for name in ref_run.outputs:
                assert _rel(fast.outputs[name], ref_run.outputs[name]) < 1e-12, name
            for name in ref_run.counts:
                np.testing.assert_array_equal(fast.counts[name], ref_run.counts[name])
    # and directly: the kernel's recorded error and inputs at t = 0 are model.py's
    pos, vel, _ = ref.evaluate(0.0)
    fast = simulate(TrackingLoop(ref, K), x0, dt=0.01, t_final=0.01, engine="numba")
    assert _rel(fast.outputs["e"][0], tracking_error(x0, pos, vel)) < 1e-12
    assert _rel(fast.outputs["inputs"][0], inputs_from_u(x0, fast.outputs["u"][0], DEFAULT_V_MIN)) < 1e-12
