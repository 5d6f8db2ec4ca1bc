"""The safety filter's cost: filtered against unfiltered runs of the same loop, in one process.

Two cases, each at N robots:

- **column**: the benchmark platoon of bench_simulation.py (RK4, dt = 0.01, leader on a line,
  0.5 m column offsets, starting in formation) with a filter of Dₛ = 0.3 m, a = 1 m/s²: every
  neighbour pair is evaluated at every RK4 stage, none binds — the filter's overhead when the
  platoon is safe, which is the common case;
- **crowd**: a team of N trackers on a square lattice (1 m spacing) each moving to the mirror
  image of its start through the centre (a `move` reference, 20 s), so that the filter binds on a
  large share of robot-steps — the cost when it works (at 10 and 100 robots over the whole
  crossing, 25 s; a 10³-robot lattice through its own centre jams into components of hundreds of
  robots and takes minutes).

For each: robot-steps per second of the filtered run on the numpy engine and (the centralised
mode, one shared reference: the column) on the compiled kernel (cortege.simulator.filtered), of the
same loop unfiltered on the numpy engine and on the kernel, the ratios (the issue-13 target: filtered
within 3× of unfiltered at 10³ robots, numpy against numpy and kernel against kernel), the filter's
share of the numpy filtered run's time and its p50/p99 per step.  Ratios measured in this process; absolute numbers
vary with the machine's load; each rate is the median of ``--repeats`` interleaved runs.

    .venv/bin/python bench/bench_safety.py [--sizes 10 100 1000 10000] [--budget 1.0] [--mode centralised]
                                           [--repeats 3] [--cases column crowd]

Never run as a timed test.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_simulation import DT, platoon  # noqa: E402  (the benchmark column, shared)

from cortege.design import gain_from_pair  # noqa: E402
from cortege.safety import SafetyFilter  # noqa: E402
from cortege.signals.references import Move, Team  # noqa: E402
from cortege.simulator import TrackingLoop, kernel, simulate  # noqa: E402

TARGET_RATIO = 3.0
CROWD_STEPS = 2500


def crowd(n: int):
    """N trackers on a lattice, each moving through the centre to the mirror point of its start."""
    side = math.ceil(math.sqrt(n))
    g = (np.arange(side) - (side - 1) / 2) * 1.0
    pts = np.array([(x, y) for x in g for y in g])[:n]
    loop = TrackingLoop(Team(tuple(Move(p, -p, 20.0) for p in pts)), gain_from_pair(-1.0, -2.0), v_min=0.05)
    heading = np.arctan2(-pts[:, 1], -pts[:, 0])
    x0 = np.column_stack((pts, heading, np.zeros(n)))[None]
    return loop, x0


def rate(loop, x0, steps: int, engine: str) -> tuple[float, float]:
    """(robot-steps/s, wall seconds) of one run of ``steps`` steps, nothing recorded but the end."""
    t0 = time.perf_counter()
    simulate(loop, x0, dt=DT, t_final=steps * DT, record_interval=steps * DT, engine=engine)
    wall = time.perf_counter() - t0
    return x0.shape[1] * steps / wall, wall


def medians(runs: dict, repeats: int) -> dict:
    """Each ``name: thunk`` run ``repeats`` times, interleaved (so a burst of load on the shared machine
    hits every engine alike); the median robot-steps/s of each."""
    out = {name: [] for name in runs}
    for _ in range(repeats):
        for name, thunk in runs.items():
            out[name].append(thunk())
    return {name: float(np.median(v)) for name, v in out.items()}


def steps_for(n: int, budget: float, per_robot_step: float) -> int:
    return max(20, int(budget / (per_robot_step * n)))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000, 10000])
    ap.add_argument("--budget", type=float, default=1.0, help="seconds per filtered run (roughly)")
    ap.add_argument("--mode", choices=("centralised", "decentralised"), default="centralised")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved repetitions; the median is printed")
    ap.add_argument("--cases", nargs="+", choices=("column", "crowd"), default=["column", "crowd"])
    args = ap.parse_args(argv)
    if kernel.AVAILABLE:  # compile before timing
        loop, x0 = platoon(4)
        simulate(loop, x0, dt=DT, t_final=10 * DT, engine="numba")
    print(f"safety filter ({args.mode}) cost, robot-steps/s; ratios in this process (target: filtered ≥ "
          f"1/{TARGET_RATIO:g} of unfiltered numpy at 10³ robots)")
    print(f"{'case':>6} {'N':>6} {'steps':>6} {'filtered':>10} {'filt kern':>10} {'numpy':>10} {'kernel':>10} "
          f"{'numpy/filt':>10} {'kern/filt':>10} {'k/filt k':>9} {'filter %':>8} {'p50 ms':>8} {'p99 ms':>8} "
          f"{'active %':>8}")
    verdicts = []
    for case in args.cases:
        for n in args.sizes:
            if case == "crowd" and n > 100:
                continue  # a 10³-robot lattice crossing its own centre jams: minutes per run of large QPs
            if case == "column":
                bare, x0 = platoon(n)
                safety = SafetyFilter(radius=0.3, acceleration=1.0, mode=args.mode)
            else:
                bare, x0 = crowd(n)
                safety = SafetyFilter(radius=0.4, acceleration=1.0, mode=args.mode, cutoff=2.0)
            filtered = dataclasses.replace(bare, safety=safety)
            steps = steps_for(n, args.budget, 2e-6)
            if case == "crowd":
                steps = CROWD_STEPS  # the whole crossing: the 20-s moves and 5 s after
            f_rate, f_wall = rate(filtered, x0, steps, "numpy")  # once for the filter's own numbers
            stats = safety.stats
            share = float(np.sum(stats.wall_times)) / f_wall
            wall = np.asarray(stats.wall_times)
            per_step = wall[: 4 * (wall.size // 4)].reshape(-1, 4).sum(axis=1)
            active = stats.filtered / max(1, stats.calls * n)
            thunks = {"filtered": lambda: rate(dataclasses.replace(bare, safety=dataclasses.replace(safety)), x0,
                                               steps, "numpy")[0],
                      "numpy": lambda: rate(bare, x0, steps, "numpy")[0]}
            if kernel.supports(bare):
                thunks["kernel"] = lambda: rate(bare, x0, steps, "numba")[0]
            if kernel.supports(filtered):
                rate(dataclasses.replace(bare, safety=dataclasses.replace(safety)), x0, 8, "numba")  # compile
                thunks["filtered kernel"] = lambda: rate(dataclasses.replace(bare, safety=dataclasses.replace(safety)),
                                                         x0, steps, "numba")[0]
            m = medians(thunks, 1 if case == "crowd" else args.repeats)
            f_rate, n_rate, k_rate = m["filtered"], m["numpy"], m.get("kernel", math.nan)
            fk_rate = m.get("filtered kernel", math.nan)
            print(f"{case:>6} {n:>6} {steps:>6} {f_rate:>10.3g} {fk_rate:>10.3g} {n_rate:>10.3g} {k_rate:>10.3g} "
                  f"{n_rate / f_rate:>10.3g} {k_rate / f_rate:>10.3g} {k_rate / fk_rate:>9.3g} {100 * share:>8.3g} "
                  f"{1e3 * np.percentile(per_step, 50):>8.3g} {1e3 * np.percentile(per_step, 99):>8.3g} "
                  f"{100 * active:>8.3g}")
            if n == 1000 and case == "column":
                verdicts.append((case, "unfiltered numpy / filtered numpy", n_rate / f_rate))
                verdicts.append((case, "unfiltered kernel / filtered kernel", k_rate / fk_rate))
    for case, what, ratio in verdicts:
        status = "PASS" if ratio <= TARGET_RATIO else ("FAIL" if math.isfinite(ratio) else "N/A")
        print(f"target {case} at 10³ robots: {what} = {ratio:.3g} (≤ {TARGET_RATIO:g}): {status}")


if __name__ == "__main__":
    main()
