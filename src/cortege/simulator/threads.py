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
from dataclasses import dataclass, field

#: steps in a probe block (long enough to time, short enough that a collapsed candidate is cheap)
PROBE_STEPS = 16
#: re-probe interval bounds, in blocks
FIRST_INTERVAL, LONGEST_INTERVAL = 4, 64
#: at most this share of the time goes to probing a losing candidate: a candidate that lost by far
#: (a collapsed barrier) is re-probed that much more rarely, beyond LONGEST_INTERVAL if need be
PROBE_SHARE = 0.05
#: the other candidate must be this much faster to take over (noise on a shared machine)
SWITCH_MARGIN = 0.9


@dataclass
class ThreadPlan:
    """Per block: ``choose(block, left)`` → (threads, steps); ``record(threads, steps, seconds)``
    after the block ran.  With ``most`` = 1 it always answers (1, block).

    The first probe of each candidate is not timed (it may load or compile its kernel)."""

    most: int
    probe_steps: int = PROBE_STEPS
    ema: dict[int, float] = field(default_factory=dict)  # seconds per step
    steps_on: dict[int, int] = field(default_factory=dict)  # steps run on each thread count
    _warm: set[int] = field(default_factory=set)
    _queue: list[int] = field(default_factory=list)
    _best: int = 1
    _interval: int = FIRST_INTERVAL
    _since: int = 0
    _block: int = 256  # the full block of the last choose()

    def __post_init__(self) -> None:
        if self.most > 1:  # untimed warm-up of each, then one timed probe of each
            self._queue = [self.most, 1, self.most, 1]

    def choose(self, block: int, left: int) -> tuple[int, int]:
        """Threads and steps for the next block (``left`` steps remain, ``block`` is a full block)."""
        self._block = block
        if self.most <= 1:
            return 1, min(block, left)
        if self._queue:
            return self._queue[0], min(self.probe_steps, left)
        if self._since >= self._interval:
            return self._other(), min(self.probe_steps, left)
        return self._best, min(block, left)

    def record(self, threads: int, steps: int, seconds: float) -> None:
        """Account a block that ran ``steps`` steps on ``threads`` threads in ``seconds``."""
        self.steps_on[threads] = self.steps_on.get(threads, 0) + steps
        if self.most <= 1 or steps <= 0:
            return
        per_step = seconds / steps
        if self._queue:
            self._queue.pop(0)
            if threads not in self._warm:
                self._warm.add(threads)
                return
            self._update(threads, per_step)
            if not self._queue:
                self._best = self._faster()
            return
        self._update(threads, per_step)
        if threads == self._best:
            self._since += 1
            return
        # a probe of the other candidate
        self._since = 0
        if self._faster() != self._best:
            self._best, self._interval = threads, FIRST_INTERVAL
        else:
            self._interval = max(min(2 * self._interval, LONGEST_INTERVAL), self._affordable())

    def _affordable(self) -> int:
        """The fewest blocks between probes for which probing the loser costs at most PROBE_SHARE
        of the time (its probe's time against the blocks' on the best)."""
        loser, best = self.ema.get(self._other()), self.ema.get(self._best)
        if not loser or not best:
            return FIRST_INTERVAL
        return math.ceil(loser * self.probe_steps / (PROBE_SHARE * best * max(1, self._block)))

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


#: the process's plans, by (most threads, points rounded to a power of two)
_PLANS: dict[tuple[int, int], ThreadPlan] = {}


def plan_for(most: int, points: int) -> ThreadPlan:
    """The process's :class:`ThreadPlan` for steps of ``points`` points on up to ``most`` threads:
    the one earlier simulations of that size trained (its averages, choice and re-probe schedule
    carry over), or a new one."""
    if most <= 1:
        return ThreadPlan(1)
    key = (int(most), int(points).bit_length())
    plan = _PLANS.get(key)
    if plan is None:
        plan = _PLANS[key] = ThreadPlan(int(most))
    return plan


def forget() -> None:
    """Drop the process's plans (the next simulations probe afresh)."""
    _PLANS.clear()
