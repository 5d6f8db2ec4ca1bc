"""How many threads each block of the compiled kernel runs on: measured, not assumed.

Threads pay only when the machine has idle cores.  When it does not — a second simulation, a
sweep's other workers, anyone else's job — a thread that the scheduler has descheduled makes the
others wait at the kernel's per-step barrier, and a 2-thread run can be many times slower than
one thread (18× was seen with more processes than cores).  :class:`ThreadPlan` therefore times
the blocks it hands out: it runs short probe blocks on both candidates (1 thread and the most the
step can use, :func:`cortege.simulator.kernel.plan_threads`), keeps a moving average of the time
per step of each, runs full blocks on the faster, and re-probes the other every few blocks (an
interval that doubles while the choice holds, so a losing candidate costs a bounded share of the
run).  :func:`plan_for` keeps one plan per thread count and size class for the process, so that
many short simulations (a notebook's loop, a sweep worker) learn once instead of probing afresh in
each.  The kernel's results do not depend on the thread count (every chunking computes each
point's operations in the same order), so switching between blocks changes nothing but time.
"""

from __future__ import annotations

import math
import contextlib
import threading
from dataclasses import dataclass, field

#: steps in a probe block (long enough to time, short enough that a collapsed candidate is cheap)
PROBE_STEPS = 16
#: re-probe interval bounds, in blocks
FIRST_INTERVAL, LONGEST_INTERVAL = 4, 64
#: at most this share of the time goes to probing a losing candidate (5 % left two concurrent runs at
#: 0.77–0.85 of single-threaded ones, 2 % at 0.91–0.95): a candidate that lost by far
#: (a collapsed barrier) is re-probed that much more rarely, beyond LONGEST_INTERVAL if need be
PROBE_SHARE = 0.02
#: the other candidate must be this much faster to take over (noise on a shared machine)
SWITCH_MARGIN = 0.9
#: the chosen candidate this much slower than when it was chosen: probe the other at once (a
#: collapse is 10–40×; two runs sharing the cores slow each other by up to 2×, which must not trigger it)
WORSE = 4.0


@dataclass
class ThreadPlan:
    """Per block: ``choose(block, left)`` → (threads, steps); ``record(threads, steps, seconds,
    timed)`` after the block ran — ``timed=False`` for a block whose time says nothing (the first
    call of a kernel variant in a run, which may load or compile it): its probe is repeated.  With
    ``most`` = 1 it always answers (1, block).  Safe to share between threads."""

    most: int
    probe_steps: int = PROBE_STEPS
    ema: dict[int, float] = field(default_factory=dict)  # seconds per step
    steps_on: dict[int, int] = field(default_factory=dict)  # steps run on each thread count
    _queue: list[int] = field(default_factory=list)
    _best: int = 1
    _interval: int = FIRST_INTERVAL
    _since: int = 0
    _block: int = 256  # the full block of the last choose()
    _ref: float = 0.0  # the chosen candidate's time per step when it was last confirmed
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.most > 1:  # one timed probe of each
            self._queue = [self.most, 1]

    def choose(self, block: int, left: int) -> tuple[int, int]:
        """Threads and steps for the next block (``left`` steps remain, ``block`` ≥ 1 is a full block)."""
        with self._lock:
            self._block = block
            if self.most <= 1:
                return 1, min(block, left)
            if self._queue:
                return self._queue[0], min(self.probe_steps, left)
            if self._since >= self._interval:
                return self._other(), min(self.probe_steps, left)
            return self._best, min(block, left)

    def record(self, threads: int, steps: int, seconds: float, timed: bool = True) -> None:
        """Account a block that ran ``steps`` steps on ``threads`` threads in ``seconds``."""
        with self._lock:
            self.steps_on[threads] = self.steps_on.get(threads, 0) + steps
            if self.most <= 1 or steps <= 0 or not timed:
                return
            self._update(threads, seconds / steps)
            if self._queue:
                if self._queue[0] == threads:
                    self._queue.pop(0)
                if not self._queue:
                    self._best = self._faster()
                    self._ref = self.ema[self._best]
                return
            if threads == self._best:
                self._since += 1
                if self._ref and self.ema[threads] > WORSE * self._ref:
                    self._since = self._interval  # the load changed: look at the other now
                return
            # a probe of the other candidate
            self._since = 0
            if self._faster() != self._best:
                self._best, self._interval = threads, FIRST_INTERVAL
            else:
                self._interval = max(min(2 * self._interval, LONGEST_INTERVAL), self._affordable())
            self._ref = self.ema[self._best]

    def _affordable(self) -> int:
        """The fewest blocks between probes for which probing the loser costs at most PROBE_SHARE
        of the time (its probe's time against the blocks' on the best), at most 4 × LONGEST_INTERVAL
        (one outlying probe must not silence the other candidate for good)."""
        loser, best = self.ema.get(self._other()), self.ema.get(self._best)
        if not loser or not best:
            return FIRST_INTERVAL
        need = math.ceil(loser * self.probe_steps / (PROBE_SHARE * best * max(1, self._block)))
        return min(need, 4 * LONGEST_INTERVAL)

    def _update(self, threads: int, per_step: float) -> None:
        old = self.ema.get(threads)
        self.ema[threads] = per_step if old is None else 0.5 * (old + per_step)

    def _other(self) -> int:
        return 1 if self._best != 1 else self.most

    def _faster(self) -> int:
        one, most = self.ema.get(1, float("inf")), self.ema.get(self.most, float("inf"))
        if self._best == 1:
            return self.most if most < SWITCH_MARGIN * one else 1
        return 1 if one < SWITCH_MARGIN * most else self.most


class FixedPlan(ThreadPlan):
    """Always ``threads`` threads, full blocks (:func:`forced`)."""

    def choose(self, block: int, left: int) -> tuple[int, int]:
        return self.most, min(block, left)

    def record(self, threads: int, steps: int, seconds: float, timed: bool = True) -> None:
        with self._lock:
            self.steps_on[threads] = self.steps_on.get(threads, 0) + steps


#: the process's plans, by (most threads, points rounded to a power of two, kernel variant)
_PLANS: dict[tuple, ThreadPlan] = {}
_PLANS_LOCK = threading.Lock()
_FORCED: int | None = None


def plan_for(most: int, points: int, variant=()) -> ThreadPlan:
    """The process's :class:`ThreadPlan` for steps of ``points`` points of one kernel ``variant``
    (what changes the cost per step: the policy, feed-forward, link delay, adaptive gain, noise,
    delay) on up to ``most`` threads: the one earlier simulations of that kind and size trained
    (its averages, choice and re-probe schedule carry over), or a new one."""
    if _FORCED is not None:
        return FixedPlan(max(1, min(int(most), _FORCED)))
    if most <= 1:
        return ThreadPlan(1)
    key = (int(most), int(points).bit_length(), tuple(variant))
    with _PLANS_LOCK:
        plan = _PLANS.get(key)
        if plan is None:
            plan = _PLANS[key] = ThreadPlan(int(most))
    return plan


def forget() -> None:
    """Drop the process's plans (the next simulations probe afresh)."""
    with _PLANS_LOCK:
        _PLANS.clear()


@contextlib.contextmanager
def forced(threads: int):
    """Within the block, every kernel run uses ``threads`` threads where the step can use them (at
    most the kernel's plan allows) — for tests that must exercise the threaded code, and for
    benchmarks that compare thread counts."""
    global _FORCED
    old, _FORCED = _FORCED, int(threads)
    try:
        yield
    finally:
        _FORCED = old
