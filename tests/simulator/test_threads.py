"""The kernel's thread plan (cortege.simulator.threads) and results that do not depend on it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cortege.design import TrackingSpec, certify_gain, gain_from_pair
from cortege.model import B
from cortege.signals.delay import SinusoidalDelay
from cortege.signals.formation import ConstantOffsets, column, predecessor_offsets
from cortege.signals.noise import NoiseStream, UniformNoise
from cortege.signals.references import Ramp
from cortege.simulator import PlatoonLoop, kernel, simulate
from cortege.simulator import threads
from cortege.simulator.threads import FIRST_INTERVAL, LONGEST_INTERVAL, PROBE_SHARE, PROBE_STEPS, ThreadPlan


def _drive(plan: ThreadPlan, cost: dict[int, float], blocks: int, block: int = 256) -> list[tuple[int, int]]:
    """Run ``blocks`` blocks through the plan with seconds per step ``cost[threads]``."""
    seen = []
    for _ in range(blocks):
        par, m = plan.choose(block, 10**9)
        plan.record(par, m, cost[par] * m)
        seen.append((par, m))
    return seen


def test_one_candidate_is_always_one_thread_and_full_blocks():
    plan = ThreadPlan(1)
    assert _drive(plan, {1: 1e-6}, 5) == [(1, 256)] * 5
    assert plan.choose(256, 10) == (1, 10)  # the last, shorter block


@pytest.mark.parametrize("fast", [1, 2])
def test_the_faster_candidate_runs_the_full_blocks(fast):
    slow = 3 - fast
    cost = {fast: 1e-6, slow: 18e-6}  # the collapse seen with more threads than cores
    plan = ThreadPlan(2)
    seen = _drive(plan, cost, 300)
    # the first two blocks are timed probes of each, then the faster one runs the full blocks
    assert [m for _, m in seen[:2]] == [PROBE_STEPS] * 2 and seen[2][1] == 256
    full = [par for par, m in seen[2:] if m == 256]
    assert set(full) == {fast}
    # the slower one is re-probed ever more rarely: the interval doubles from 4 up to 64 blocks, and
    # is never shorter than what keeps the probes' cost at PROBE_SHARE (18× slower: 57 blocks)
    affordable = math.ceil(18 * PROBE_STEPS / (PROBE_SHARE * 256))
    expected, gap = [], FIRST_INTERVAL
    for _ in range(5):
        expected.append(gap)
        gap = max(min(2 * gap, LONGEST_INTERVAL), affordable)
    probes = [k for k, (par, m) in enumerate(seen[2:]) if par == slow]
    gaps = np.diff([-1] + probes) - 1
    assert list(gaps[:5]) == expected == [4, 57, 64, 64, 64]
    # what the probes cost once the interval has grown: at most PROBE_SHARE of the time
    late = seen[2 + probes[2]:]
    wasted = sum(cost[slow] * m for par, m in late if par == slow)
    assert wasted / sum(cost[p] * m for p, m in late) <= PROBE_SHARE


def test_a_change_of_load_switches_the_choice_back():
    plan = ThreadPlan(2)
    first = _drive(plan, {1: 2e-6, 2: 1e-6}, 40)  # an idle machine: two threads pay
    assert plan.choose(256, 10**9) in ((2, 256), (1, PROBE_STEPS))
    seen = _drive(plan, {1: 2e-6, 2: 30e-6}, 200)  # another job took the second core
    assert seen[-1] == (1, 256) or seen[-1][1] == PROBE_STEPS
    assert sum(m for par, m in seen[-100:] if par == 2) < 3 * PROBE_STEPS
    assert sum(plan.steps_on.values()) == sum(m for _, m in first + seen)


def test_plans_persist_per_size_class_within_the_process():
    """Short simulations of one size share what they learnt: no fresh probes in each."""
    threads.forget()
    a = threads.plan_for(2, 1000)
    _drive(a, {1: 1e-6, 2: 18e-6}, 10)
    assert threads.plan_for(2, 1023) is a and threads.plan_for(2, 600) is a  # same power of two
    assert threads.plan_for(2, 1024) is not a and threads.plan_for(4, 1000) is not a
    assert a.choose(256, 10**9)[0] == 1  # trained: the next run starts on its choice
    assert threads.plan_for(1, 1000).most == 1
    threads.forget()
    assert threads.plan_for(2, 1000) is not a


def test_a_margin_keeps_the_choice_under_noise():
    """A candidate must be 10 % faster to take over: equal costs stay on one thread."""
    plan = ThreadPlan(2)
    seen = _drive(plan, {1: 1e-6, 2: 0.95e-6}, 100)
    assert {par for par, m in seen[2:] if m == 256} == {1}


# --------------------------------------------------------------------------- kernel: threads change nothing
def _platoon(n: int):
    K = gain_from_pair(-1.6724, -0.7615)
    BtP = B.T @ certify_gain(K, TrackingSpec(0.04)).P
    offsets = ConstantOffsets(predecessor_offsets(column(n, 0.5, math.pi)))
    loop = PlatoonLoop(reference=Ramp((0.4, 0.0)), offsets=offsets, K=np.stack([K] * n),
                       BtP=np.stack([np.zeros((2, 4))] + [BtP] * (n - 1)), rho=np.array([0.0] + [0.05] * (n - 1)),
                       layer=np.array([1.0] + [0.05] * (n - 1)), delay_mask=np.arange(n) > 0)
    pos = np.vstack((np.zeros(2), np.cumsum(offsets.offsets, axis=0)))
    return loop, np.column_stack((pos, np.zeros(n), np.full(n, 0.4)))


needs_threads = pytest.mark.skipif(not kernel.AVAILABLE or kernel.threads() < 2,
                                   reason="needs numba with at least two threads")


@needs_threads
@pytest.mark.parametrize("batch, n", [(3, 100), (1, 300)])  # whole members per thread; one chain with halos
def test_kernel_is_bit_identical_on_one_and_two_threads_and_matches_numpy(batch, n):
    loop, x = _platoon(n)
    rng = np.random.default_rng(7)
    x0 = np.repeat(x[None], batch, axis=0) + rng.normal(0, [0.05, 0.05, 0.02, 0.01], (batch, n, 4))
    nz = UniformNoise([-1e-3] * 4, [1e-3] * 4)
    delay = SinusoidalDelay(0.15, 0.1, 2.0)

    def go(engine, count=1):
        with threads.forced(count):
            return simulate(loop, x0, dt=0.01, t_final=3.0, record_interval=0.05, engine=engine, delay=delay,
                            noise=NoiseStream(nz, np.random.default_rng(3), (batch, n)))

    one, two, ref = go("numba", 1), go("numba", 2), go("numpy")
    assert set(one.threads) == {1} and set(two.threads) == {2}
    for name in one.outputs:
        assert np.array_equal(one.outputs[name], two.outputs[name]), name
        np.testing.assert_allclose(one.outputs[name], ref.outputs[name], rtol=1e-12, atol=1e-12)
    assert np.array_equal(one.state, two.state)
    for name in one.counts:
        assert np.array_equal(one.counts[name], two.counts[name]) and np.array_equal(one.counts[name],
                                                                                     ref.counts[name])
    np.testing.assert_allclose(one.variation["u"], ref.variation["u"], rtol=1e-10)


@needs_threads
def test_a_batch_diverging_on_threads_reports_the_earliest_member_like_numpy():
    """Whole members per thread: each thread runs its own steps, so the first divergence is the
    earliest over the threads' rows, at the same time as the numpy engine finds it."""
    from cortege.errors import SimulationDiverged

    loop, x = _platoon(100)  # the column's last robot is at x = 49.5 m, heading along +x
    x0 = np.repeat(x[None], 4, axis=0)
    # the last robots are fast, away from the column …
    x0[3, 99, 3] = 40.0  # … the last member's (the second thread's) fastest: it passes |x| = 60 m first
    x0[1, 99, 3] = 25.0
    messages = {}
    for engine in ("numpy", "numba"):
        with pytest.raises(SimulationDiverged) as err, threads.forced(2):
            simulate(loop, x0, dt=0.01, t_final=4.0, record_interval=0.01, engine=engine, divergence_bound=60.0)
        messages[engine] = str(err.value)
    assert messages["numpy"] == messages["numba"]  # the instant and the magnitude found there
    t = float(messages["numpy"].split("t = ")[1].split(" s")[0])
    assert 0.2 < t < 1.0, messages  # after 0.27 s at 40 m/s (decelerating), before member 1 at 25 m/s


def test_an_untimed_block_repeats_its_probe_and_counts_nothing():
    """The first call of a kernel variant may compile it: its time must not train the plan."""
    plan = ThreadPlan(2)
    par, m = plan.choose(256, 10**9)
    plan.record(par, m, 5.0, timed=False)  # 5 s of compilation
    assert plan.ema == {} and plan.choose(256, 10**9) == (par, m)  # the same probe again
    _drive(plan, {1: 1e-6, 2: 0.5e-6}, 20)
    assert plan.ema[2] < 1e-5 and plan.choose(256, 10**9)[0] == 2


def test_the_choice_is_reconsidered_when_it_gets_much_slower():
    plan = ThreadPlan(2)
    _drive(plan, {1: 2e-6, 2: 1e-6}, 10)  # two threads chosen
    plan._interval = 10**6  # as if the other had been silenced for long
    seen = _drive(plan, {1: 2e-6, 2: 30e-6}, 6)  # the machine filled up: two threads collapse (30×)
    assert seen[1] == (1, PROBE_STEPS)  # the other is probed at once, not after 10⁶ blocks
    assert [par for par, m in seen[2:] if m == 256] == [1] * 4 and plan._best == 1


def test_a_probe_interval_never_exceeds_four_times_the_longest():
    plan = ThreadPlan(2)
    _drive(plan, {1: 1e-6, 2: 1.0}, 50)  # two threads 10⁶× slower
    assert plan._interval <= 4 * LONGEST_INTERVAL


def test_forced_plans_and_a_bad_block_are_refused():
    loop, x = _platoon(5)
    with threads.forced(1):
        tr = simulate(loop, x[None], dt=0.01, t_final=0.5, engine="numpy")
    assert tr.threads == {}  # numpy has no thread plan
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="`block` must be a whole number"):
            simulate(loop, x[None], dt=0.01, t_final=0.5, block=bad)
    # a horizon whose recording would not fit: refused before anything is allocated
    with pytest.raises(ValueError, match=r"recorded samples would need 59.6 GiB \(the limit is 4 GiB\); raise `record_interval`"):
        simulate(loop, x[None], dt=0.01, t_final=1e6)
