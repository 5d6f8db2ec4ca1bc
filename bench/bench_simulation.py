"""Simulation throughput: cortege's fused kernel, cortege's numpy path and a naive per-robot loop.

Prints robot-steps per second for a closed-loop platoon (RK4, dt = 0.01, the robust law (3.8)
with its boundary layer, a leader on a straight line, constant column offsets, the robots
starting in formation) at N robots — so that a 10⁴-robot chain, which is string unstable
(cortege.analysis.string_stability), stays bounded over the benchmark's horizon; the cost per step
does not depend on the size of the errors — the
ratios between the engines measured in this same process (machines are shared and noisy:
compare ratios, not absolute numbers), and the peak memory of each run (tracemalloc: numpy
arrays, including the recorded samples).  Then the issue-6 targets: delay + noise on,
a 3-robot 10⁵-step thesis example, a 10⁴-robot 10⁴-step platoon, a 10³-realisation Monte
Carlo of Example 2.2, and the LMI solve times.  ``--policies`` adds the spacing policies
(issue 12): kernel and numpy rates of each at 10³ robots and 10⁴ robots in one chain, and
10 batch members × 10³ robots (leader-predecessor's kernel splits threads on members only).

    .venv/bin/python bench/bench_simulation.py [--sizes 10 100 1000 10000] [--budget 1.0] [--quick] [--policies]
    .venv/bin/python bench/bench_simulation.py --targets [--budget 1.0] [--quick]   # = bench/bench_targets.py

Never run as a timed test.
"""

from __future__ import annotations

import argparse
import math
import time
import tracemalloc

import numpy as np

from cortege.signals.delay import SinusoidalDelay
from cortege.design import TrackingSpec, certify_gain, design_tracking, gain_from_pair
from cortege.signals.formation import ConstantOffsets, column, predecessor_offsets
from cortege.model import B
from cortege.signals.noise import NoiseStream, UniformNoise
from cortege.signals.references import Ramp
from cortege.simulator import PlatoonLoop, kernel, simulate
from cortege.spacing import SpacingPolicy

DT = 0.01
K = gain_from_pair(-1.6724, -0.7615)
#: the policy cases' follower gain: kd² ≥ 4kp, as leader-predecessor needs
K_POLICY = gain_from_pair(-1.0, -2.5)
POLICIES = (SpacingPolicy(), SpacingPolicy("headway", headway=0.6), SpacingPolicy("cacc", headway=0.5),
            SpacingPolicy("cacc", headway=0.5, comm_delay=0.1), SpacingPolicy("leader-predecessor", c1=0.5))


def platoon(n: int, delay_mask=None, spacing: SpacingPolicy | None = None) -> tuple[PlatoonLoop, np.ndarray]:
    """The benchmark's column; with ``spacing`` the policy case (gain K_POLICY, robust term off for
    cacc) starting at the policy's equilibrium gap d + h·v."""
    gain = K if spacing is None else K_POLICY
    cert = certify_gain(gain, TrackingSpec(0.04))
    BtP = B.T @ cert.P
    offsets = ConstantOffsets(predecessor_offsets(column(n, 0.5, math.pi)))
    rho = 0.0 if spacing is not None and spacing.policy == "cacc" else 0.05
    loop = PlatoonLoop(reference=Ramp((0.4, 0.0)), offsets=offsets, K=np.stack([gain] * n),
                       BtP=np.stack([np.zeros((2, 4))] + [BtP] * (n - 1)), rho=np.array([0.0] + [rho] * (n - 1)),
                       layer=np.array([1.0] + [0.05] * (n - 1)), delay_mask=delay_mask,
                       spacing=spacing or SpacingPolicy())
    h = loop.spacing.headway
    pos = np.vstack((np.zeros(2), np.cumsum(offsets.offsets - [h * 0.4, 0.0], axis=0)))
    x0 = np.column_stack((pos, np.zeros(n), np.full(n, 0.4)))[None]
    return loop, x0


def policy_cases(budget: float) -> None:
    """Robot-steps/s of each spacing policy (kernel and numpy), in one process."""
    print(f"\nspacing policies (gain {K_POLICY[0, 0]:g}, {K_POLICY[0, 2]:g}; kernel threads {kernel.threads()}):")
    print(f"{'policy':>28} {'shape':>11} {'kernel rs/s':>12} {'numpy rs/s':>12} {'kernel/constant':>16}")
    for batch, n in ((1, 1000), (1, 10000), (10, 1000)):
        base = None
        for sp in POLICIES:
            loop, x0 = platoon(n, spacing=sp)
            x0 = np.repeat(x0, batch, axis=0)
            rk = measure(lambda s: run(loop, x0, s, "numba"), budget, 1024)[0] * n * batch if kernel.AVAILABLE \
                else math.nan
            rn = measure(lambda s: run(loop, x0, s, "numpy"), budget, 64)[0] * n * batch if n * batch <= 10000 \
                else math.nan
            base = rk if base is None else base
            name = sp.policy + (f" θ={sp.comm_delay:g}" if sp.comm_delay else "")
            print(f"{name:>28} {f'{batch}×{n}':>11} {rk:>12.3e} {rn:>12.3e} {rk / base:>16.2f}")


def naive(loop: PlatoonLoop, x0: np.ndarray, steps: int) -> np.ndarray:
    """A plain Python loop over robots and RK4 stages, scalar math: the baseline a user writes first."""
    X = [list(r) for r in x0[0]]
    n = len(X)
    Kl, BtP, rho, layer = loop.K.tolist(), loop.BtP.tolist(), loop.rho.tolist(), loop.layer.tolist()
    d = loop.offsets.offsets.tolist()

    def f(S, t):
        (rx, ry), (rvx, rvy), (rax, ray) = (a.tolist() for a in loop.reference.evaluate(t))
        out = []
        for i in range(n):
            x, y, th, v = S[i]
            c, s = math.cos(th), math.sin(th)
            vx, vy = v * c, v * s
            if i == 0:
                e = (x - rx, y - ry, vx - rvx, vy - rvy)
            else:
                xp, yp, thp, vp = S[i - 1]
                e = (x - xp - d[i - 1][0], y - yp - d[i - 1][1], vx - vp * math.cos(thp), vy - vp * math.sin(thp))
            u = [sum(Kl[i][r][j] * e[j] for j in range(4)) for r in range(2)]
            if i > 0:
                w = [sum(BtP[i][r][j] * e[j] for j in range(4)) for r in range(2)]
                coef = -rho[i] / max(math.hypot(*w), layer[i])
                u = [u[0] + coef * w[0], u[1] + coef * w[1]]
            else:
                u = [u[0] + rax, u[1] + ray]
            a = c * u[0] + s * u[1]
            om = (c * u[1] - s * u[0]) / max(v, 1e-3)
            out.append((vx, vy, om, a))
        return out

    for k in range(steps):
        t = k * DT
        k1 = f(X, t)
        k2 = f([[X[i][c] + 0.5 * DT * k1[i][c] for c in range(4)] for i in range(n)], t + 0.5 * DT)
        k3 = f([[X[i][c] + 0.5 * DT * k2[i][c] for c in range(4)] for i in range(n)], t + 0.5 * DT)
        k4 = f([[X[i][c] + DT * k3[i][c] for c in range(4)] for i in range(n)], t + DT)
        X = [[X[i][c] + DT / 6 * (k1[i][c] + 2 * (k2[i][c] + k3[i][c]) + k4[i][c]) for c in range(4)] for i in range(n)]
    return np.array(X)[None]


def measure(fn, budget: float, max_steps: int = 4096):
    """Steps/s of fn(steps): the median over calls of at most ``max_steps`` steps repeated for
    about ``budget`` seconds (at least three; the median, because a shared machine's neighbours
    slow single calls down); also the peak traced memory [MB] of one call."""
    steps = 8
    while True:
        t0 = time.perf_counter()
        fn(steps)
        el = time.perf_counter() - t0
        if el > 0.05 * budget or steps >= max_steps:
            break
        steps = min(4 * steps, max_steps)
    tracemalloc.start()
    fn(steps)
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    rates, total = [], 0.0
    while total < budget or len(rates) < 3:
        t0 = time.perf_counter()
        fn(steps)
        el = time.perf_counter() - t0
        total += el
        rates.append(steps / el)
    return float(np.median(rates)), peak


def run(loop, x0, steps, engine, **kw):
    return simulate(loop, x0, dt=DT, t_final=steps * DT, record_interval=steps * DT, engine=engine, **kw)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000, 10000])
    ap.add_argument("--budget", type=float, default=1.0, help="seconds per measurement")
    ap.add_argument("--quick", action="store_true", help="skip the large target runs")
    ap.add_argument("--policies", action="store_true", help="also time every spacing policy")
    ap.add_argument("--targets", action="store_true",
                    help="instead, print issue 14's targets with their ratios and PASS/FAIL (bench/bench_targets.py)")
    args = ap.parse_args()
    if args.targets:
        import sys
        from pathlib import Path

        sys.path.insert(0, str(Path(__file__).parent))
        import bench_targets

        bench_targets.main(["--budget", str(args.budget)] + (["--quick"] if args.quick else []))
        return
    print(f"cortege simulation benchmark — numba kernel available: {kernel.AVAILABLE}, threads: {kernel.threads()}")
    if kernel.AVAILABLE:
        lp, x = platoon(3)
        t0 = time.perf_counter()
        run(lp, x, 10, "numba")
        print(f"(compile or load from cache: {time.perf_counter() - t0:.2f} s)")
    print(f"\n{'N':>6} {'kernel rs/s':>12} {'numpy rs/s':>12} {'naive rs/s':>12} {'kernel/numpy':>13} "
          f"{'kernel/naive':>13} {'numpy/naive':>12}  peak MB (kernel, numpy)")
    for n in args.sizes:
        loop, x0 = platoon(n)
        rk = measure(lambda s: run(loop, x0, s, "numba"), args.budget) if kernel.AVAILABLE else (math.nan, 0)
        rn = measure(lambda s: run(loop, x0, s, "numpy"), args.budget)
        rv = measure(lambda s: naive(loop, x0, s), args.budget) if n <= 1000 else (math.nan, 0)
        print(f"{n:>6} {rk[0] * n:>12.3e} {rn[0] * n:>12.3e} {rv[0] * n:>12.3e} {rk[0] / rn[0]:>13.1f} "
              f"{rk[0] / rv[0]:>13.1f} {rn[0] / rv[0]:>12.1f}  ({rk[1]:.1f}, {rn[1]:.1f})")
    if args.policies:
        policy_cases(args.budget)
    if not kernel.AVAILABLE:
        return
    n = 1000
    loop, x0 = platoon(n, delay_mask=np.arange(n) > 0)
    off = measure(lambda s: run(loop, x0, s, "numba"), args.budget)[0] * n
    nz = UniformNoise([0, 0, 0, 0], [2e-5, 2e-5, 1e-3, 1e-3])
    on = measure(lambda s: run(loop, x0, s, "numba", delay=SinusoidalDelay(0.15, 0.1, 2.0),
                               noise=NoiseStream(nz, np.random.default_rng(0), (1, n))), args.budget)[0] * n
    print(f"\nN = 1000: kernel {off:.3e} robot-steps/s without delay and noise, {on:.3e} with both "
          f"(ratio {off / on:.2f})")
    lp, x = platoon(3)
    t0 = time.perf_counter()
    tr = run(lp, x, 100_000, "numba")
    print(f"3 robots, 10⁵ steps (kernel): {time.perf_counter() - t0:.2f} s (simulation {tr.wall_time:.2f} s)")
    if not args.quick:
        n = 10_000
        loop, x0 = platoon(n)
        tracemalloc.start()
        t0 = time.perf_counter()
        tr = simulate(loop, x0, dt=DT, t_final=100.0, record_interval=1.0, engine="numba")
        el = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
        rec = sum(a.nbytes for a in tr.outputs.values()) / 2**20 + tr.state.nbytes / 2**20
        print(f"10⁴ robots × 10⁴ steps (kernel): {el:.1f} s ({n * 1e4 / el:.3e} robot-steps/s); peak traced "
              f"{peak:.0f} MB, of which recorded samples {rec:.0f} MB")
        from cortege.runs.tracking import run_scenario
        from cortege.reproduce import load_example_scenario

        sc = load_example_scenario("2.2")
        for engine in ("numba", "numpy"):
            scenario = sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"engine": engine})})
            tracemalloc.start()
            t0 = time.perf_counter()
            r = run_scenario(scenario)
            el = time.perf_counter() - t0
            peak = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
            print(f"Example 2.2, 1000 noise realisations ({engine}): run {el:.2f} s, simulation "
                  f"{r.timings['simulate']:.2f} s, peak traced {peak:.0f} MB")
    print("\nLMI solves (Clarabel), each the median of 5:")
    from cortege.design.noise import NoiseSpec, design_noise

    cases = {
        "Theorem 2.1 synthesis": lambda: design_tracking(TrackingSpec(0.04)),
        "Theorem 2.2 synthesis": lambda: design_tracking(TrackingSpec(0.04, 0.04, 4.0, 0.3)),
        "Theorem 2.2 certify the thesis K": lambda: certify_gain(gain_from_pair(-0.0007, -0.0469),
                                                                 TrackingSpec(0.04, 0.04, 4.0, 0.3)),
        "Theorem 2.3 well-posed (b = 1.55)": lambda: design_noise(NoiseSpec(0.04, 1.55, 8e-10, 2e-6)),
    }
    for name, fn in cases.items():
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        print(f"  {name}: {np.median(times) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
