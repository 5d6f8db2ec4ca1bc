"""Issue 14's performance targets, each with its measured ratio and PASS/FAIL.

A report, not a test: it always exits 0.  The machine is shared and noisy, so every ratio is
measured against a baseline run at the same time — in one process with the calls interleaved
(ABBA order, a warm-up call first, the median of ``--repeats``), or in subprocesses launched
together — never against a number from another day.

    a. the kernel (default threads, the robust law of bench_simulation.platoon) against the plain
       fused numba loop of bench/plain_loop.py (1 thread): ≥ 0.5 at N = 2, 10; ≥ 1.0 at N ≥ 100
    b. the fixed cost per step (fit c0 + c1·N over small platoons) < 100 ns; a 1-robot 10⁷-step
       run end to end (``cortege run``: design, simulation, analysis, files) ≤ 3× its simulation
    c. threads under load: two concurrent processes, default threads vs NUMBA_NUM_THREADS=1: ≥ 0.8
    d. sweep workers get cores // workers numba threads (read from the points' ``threads``)
    e. the first run on a fresh install (empty NUMBA_CACHE_DIR) ≤ 2× a later run
    f. truncated-gaussian noise ≤ 1.3× uniform noise of the same box (kernel)
    g. batch memory: peak RSS ≤ 2× the recorded samples; progress lines on a non-terminal stderr
    h. spacing policies within 1.5× of constant spacing (kernel, 10³ robots); the safety filter in
       the kernel within 3× of the unfiltered kernel

    .venv/bin/python bench/bench_targets.py [--budget 1.0] [--quick] [--repeats 5] [--only a b ...]

``--budget`` is roughly the seconds per in-process measurement; ``--quick`` uses 10⁶ steps in
(b), skips N = 10⁴ in (c), skips (e) and uses 1000 members in (g).  Never run as a timed test.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import plain_loop  # noqa: E402
from bench_simulation import DT, POLICIES, platoon, run  # noqa: E402

from cortege.scenario import shipped_path  # noqa: E402
from cortege.signals.noise import NoiseStream, TruncatedGaussianNoise, UniformNoise  # noqa: E402
from cortege.simulator import TrackingLoop, kernel  # noqa: E402

PY = sys.executable
NOISE_LOW, NOISE_HIGH = np.zeros(4), np.array([2e-5, 2e-5, 1e-3, 1e-3])  # Example 2.2's box


# --------------------------------------------------------------------------- results
@dataclasses.dataclass
class Row:
    key: str  # the target's letter
    name: str
    measured: str
    ratio: float
    goal: str
    verdict: str  # PASS, FAIL, INFO, N/A, ERROR

    def line(self) -> str:
        r = "" if self.ratio is None or not math.isfinite(self.ratio) else f"{self.ratio:.3g}"
        return f"[{self.key}] {self.name:<44} {r:>8}  {self.goal:<10} {self.verdict:<5} {self.measured}"


ROWS: list[Row] = []


def report(key, name, measured, ratio=math.nan, goal="", verdict="INFO") -> Row:
    row = Row(key, name, measured, ratio, goal, verdict)
    ROWS.append(row)
    print(row.line(), flush=True)
    return row


def judge(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


# --------------------------------------------------------------------------- timing helpers
def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def calibrate(fn_of_steps, seconds: float, start: int = 8, cap: int = 10**9, least: int = 32) -> int:
    """Steps for which ``fn_of_steps(steps)`` takes about ``seconds`` (fn already warmed up), at least
    ``least`` (a loaded machine can make a threaded step take milliseconds)."""
    steps = start
    while True:
        el = timed(lambda: fn_of_steps(steps))
        if el > min(0.02, seconds / 4) or steps >= cap:
            break
        steps = min(4 * steps, cap)
    return int(max(least, min(cap, round(steps * seconds / max(el, 1e-9)))))


def interleave(thunks: dict, repeats: int) -> dict[str, float]:
    """Median seconds of each thunk over ``repeats`` rounds, in ABBA order, after one warm-up call each."""
    for f in thunks.values():
        f()
    times = {k: [] for k in thunks}
    items = list(thunks.items())
    for r in range(repeats):
        for k, f in (items if r % 2 == 0 else items[::-1]):
            times[k].append(timed(f))
    return {k: float(np.median(v)) for k, v in times.items()}


def kernel_thunk(loop, x0, steps, threads=None, **kw):
    """One kernel simulation of ``steps`` steps (nothing recorded but the ends); with ``threads``
    the numba thread count is set for the call and restored after."""
    import numba

    def go():
        if threads is None:
            return run(loop, x0, steps, "numba", **kw)
        old = numba.get_num_threads()
        numba.set_num_threads(threads)
        try:
            return run(loop, x0, steps, "numba", **kw)
        finally:
            numba.set_num_threads(old)
    return go


def plain_thunk(args, steps):
    X, rest = args[0], args[1:]
    return lambda: plain_loop.run(X.copy(), steps, DT, *rest)


# --------------------------------------------------------------------------- subprocess helpers
@dataclasses.dataclass
class Child:
    wall: float
    code: int
    out: str
    err: str
    maxrss: int  # bytes


def spawn(cmd, env=None, cwd=None):
    out, err = tempfile.TemporaryFile(), tempfile.TemporaryFile()
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=out, stderr=err, stdin=subprocess.DEVNULL, env=env, cwd=cwd)
    return p, out, err, t0


def reap(handle, timeout: float = 3600.0) -> Child:
    """Wait for a spawned child with os.wait4, so its own peak RSS is known (not the max over children)."""
    p, out, err, t0 = handle
    timer = threading.Timer(timeout, p.kill)
    timer.start()
    try:
        _, status, ru = os.wait4(p.pid, 0)
    finally:
        timer.cancel()
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    out.seek(0)
    err.seek(0)
    res = Child(wall, p.returncode, out.read().decode(errors="replace"), err.read().decode(errors="replace"),
                ru.ru_maxrss * 1024)
    out.close()
    err.close()
    return res


def run_child(cmd, env=None, cwd=None, timeout: float = 3600.0) -> Child:
    return reap(spawn(cmd, env, cwd), timeout)


def child_env(threads: int | None = None, **extra) -> dict:
    env = dict(os.environ)
    env.pop("NUMBA_NUM_THREADS", None)
    if threads is not None:
        env["NUMBA_NUM_THREADS"] = str(threads)
    env.update(extra)
    return env


def cli(*args) -> list[str]:
    return [PY, "-m", "cortege.cli", *args]


def edit_toml(text: str, section: str, key: str, value: str) -> str:
    """Set ``key = value`` in ``[section]`` of a TOML text (replacing the key's line, or appending it)."""
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.strip() == f"[{section}]")
    end = next((i for i in range(start + 1, len(lines)) if lines[i].lstrip().startswith("[")), len(lines))
    for i in range(start + 1, end):
        if re.match(rf"\s*{re.escape(key)}\s*=", lines[i]):
            lines[i] = f"{key} = {value}"
            break
    else:
        lines.insert(end, f"{key} = {value}")
    return "\n".join(lines) + "\n"


def drop_section(text: str, section: str) -> str:
    lines = text.splitlines()
    try:
        start = next(i for i, ln in enumerate(lines) if ln.strip() == f"[{section}]")
    except StopIteration:
        return text
    end = next((i for i in range(start + 1, len(lines)) if lines[i].lstrip().startswith("[")), len(lines))
    return "\n".join(lines[:start] + lines[end:]) + "\n"


def summary_timings(folder: Path) -> dict:
    data = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    return data.get("timings_s") or data.get("timings") or {}


# --------------------------------------------------------------------------- a. kernel vs plain loop
def target_a(args) -> None:
    print(f"\n(a) kernel ({kernel.threads()} threads, robust law) vs the plain fused loop (1 thread, ρ = 0)")
    for n in (2, 10, 100, 1000):
        loop, x0 = platoon(n)
        pargs = plain_loop.args_for(loop, x0)
        kernel_thunk(loop, x0, 8)()
        plain_thunk(pargs, 8)()
        rargs = pargs + plain_loop.robust_args(loop)  # the same law as the kernel's: + the robust term
        plain_thunk(rargs, 8)()
        sk = calibrate(lambda s: kernel_thunk(loop, x0, s)(), args.call)
        s1 = calibrate(lambda s: kernel_thunk(loop, x0, s, threads=1)(), args.call)
        sp = calibrate(lambda s: plain_thunk(pargs, s)(), args.call)
        sr = calibrate(lambda s: plain_thunk(rargs, s)(), args.call)
        t = interleave({"kernel": kernel_thunk(loop, x0, sk), "kernel1": kernel_thunk(loop, x0, s1, threads=1),
                        "plain": plain_thunk(pargs, sp), "robust": plain_thunk(rargs, sr)}, args.repeats)
        rk, r1, rp, rr = n * sk / t["kernel"], n * s1 / t["kernel1"], n * sp / t["plain"], n * sr / t["robust"]
        goal = 0.5 if n < 100 else 1.0
        report("a", f"kernel/plain robot-steps/s, N = {n}",
               f"kernel {rk:.3g} rs/s ({1e9 / rk:.0f} ns/rs), plain {rp:.3g} rs/s ({1e9 / rp:.0f} ns/rs); "
               f"kernel on 1 thread {r1:.3g} rs/s (1-thread kernel/plain {r1 / rp:.2f})",
               rk / rp, f">= {goal:g}", judge(rk / rp >= goal))
        report("a", f"  1-thread kernel / plain loop with the robust term, N = {n}",
               f"the plain loop with the kernel's law (shared gain, no recording or counts) {rr:.3g} rs/s "
               f"({1e9 / rr:.0f} ns/rs)", r1 / rr, "", "INFO")


# --------------------------------------------------------------------------- b. fixed cost per step, end to end
def tracking_case():
    """Example 2.1(a)'s loop: one robot on the circle, the thesis gain (2.34), dt = 0.05."""
    from cortege.design import gain_from_pair
    from cortege.signals.references import circle

    loop = TrackingLoop(reference=circle(2.0, 0.025), K=gain_from_pair(-0.0007, -0.0469))
    return loop, np.array([[[1.9, 0.1, math.pi / 2, 0.05]]])


def target_b(args) -> None:
    print("\n(b) the fixed cost per step; a 1-robot run end to end")
    sizes = (2, 4, 8, 16)
    cases = {n: platoon(n) for n in sizes}
    thunks, steps = {}, {}
    for n, (loop, x0) in cases.items():
        pargs = plain_loop.args_for(loop, x0)
        kernel_thunk(loop, x0, 8)()
        steps[f"k{n}"] = calibrate(lambda s: kernel_thunk(loop, x0, s)(), args.call)
        steps[f"p{n}"] = calibrate(lambda s: plain_thunk(pargs, s)(), args.call)
        thunks[f"k{n}"] = kernel_thunk(loop, x0, steps[f"k{n}"])
        thunks[f"p{n}"] = plain_thunk(pargs, steps[f"p{n}"])
    tl, tx = tracking_case()
    run(tl, tx, 8, "numba")
    steps["track"] = calibrate(lambda s: run(tl, tx, s, "numba"), args.call)
    thunks["track"] = lambda: run(tl, tx, steps["track"], "numba")
    # the per-block cost: the same 2-robot run in blocks of 256 steps (the default) and of 32
    l2, x2 = cases[2]
    s_blk = steps["k2"] // 2
    thunks["k2_b32"] = lambda: run(l2, x2, s_blk, "numba", block=32)
    steps["k2_b32"] = s_blk
    t = interleave(thunks, args.repeats)
    per = {k: t[k] / steps[k] for k in t}
    A = np.column_stack((np.ones(len(sizes)), sizes))
    c0, c1 = np.linalg.lstsq(A, np.array([per[f"k{n}"] for n in sizes]), rcond=None)[0]
    p0, p1 = np.linalg.lstsq(A, np.array([per[f"p{n}"] for n in sizes]), rcond=None)[0]
    pts = ", ".join(f"{n}: {per[f'k{n}'] * 1e9:.0f}" for n in sizes)
    report("b", "per-step fixed cost c0 (kernel, fit c0 + c1·N)",
           f"c0 = {c0 * 1e9:.0f} ns, c1 = {c1 * 1e9:.0f} ns/robot (ns/step at N = {pts}); plain loop c0 = "
           f"{p0 * 1e9:.0f} ns, c1 = {p1 * 1e9:.0f} ns/robot", c0 / 100e-9, "c0 < 100 ns", judge(c0 < 100e-9))
    blk = (per["k2_b32"] - per["k2"]) / (1 / 32 - 1 / 256)
    report("b", "1-robot tracking loop per step (kernel)",
           f"{per['track'] * 1e9:.0f} ns/step; the cost per block of steps ≈ {blk * 1e6:.1f} µs, "
           f"{blk / 256 * 1e9:.0f} ns/step at the default 256 (2 robots: {per['k2'] * 1e9:.0f} ns/step in blocks "
           f"of 256, {per['k2_b32'] * 1e9:.0f} in blocks of 32)")
    # end to end: example-2.1a with the horizon stretched to 10⁷ (10⁶ with --quick) steps
    n_steps = 10**6 if args.quick else 10**7
    text = shipped_path("example-2.1a").read_text(encoding="utf-8")
    dt = 0.05
    text = edit_toml(text, "simulation", "t_final", repr(n_steps * dt))
    with tempfile.TemporaryDirectory(prefix="cortege-e2e-") as tmp:
        f = Path(tmp) / "e2e.toml"
        f.write_text(text, encoding="utf-8")
        c = run_child(cli("run", str(f), "--out", str(Path(tmp) / "out")), child_env(), cwd=tmp)
        if c.code != 0:
            report("b", f"end to end, 1 robot, {n_steps:.0e} steps", f"cortege run failed ({c.code}): "
                   f"{c.err.strip().splitlines()[-1:] if c.err.strip() else ''}", verdict="ERROR")
            return
        tm = summary_timings(Path(tmp) / "out")
    sim = tm.get("simulate", math.nan)
    m = re.search(r"wrote .* in ([\d.]+) s", c.out)
    command = float(m.group(1)) if m else math.nan  # the CLI's own clock, from after its imports
    files = command - sum(v for k, v in tm.items() if k != "lmi_solve")
    report("b", f"end to end / simulation, 1 robot, 10^{round(math.log10(n_steps))} steps",
           f"wall {c.wall:.1f} s = start-up/imports {c.wall - command:.1f} + design {tm.get('design', math.nan):.2f}"
           f" + simulation {sim:.1f} ({sim / n_steps * 1e9:.0f} ns/step) + analyse {tm.get('analyse', math.nan):.1f}"
           f" + files/figures {files:.1f} s; {n_steps // 10 + 1} samples recorded (record interval 0.5 s)",
           c.wall / sim, "<= 3", judge(c.wall / sim <= 3))


# --------------------------------------------------------------------------- c. threads under load
def child_kernel(argv) -> None:
    """Subprocess mode of (c): warm up, signal ready, wait for go, run the kernel for a fixed time."""
    n, duration, sync, ident = int(argv[0]), float(argv[1]), Path(argv[2]), argv[3]
    loop, x0 = platoon(n)
    run(loop, x0, 8, "numba")
    chunk = max(8, calibrate(lambda s: run(loop, x0, s, "numba"), 0.1))
    (sync / f"ready-{ident}").touch()
    while not (sync / "go").exists():
        time.sleep(0.002)
    t0 = time.perf_counter()
    done = 0
    while time.perf_counter() - t0 < duration:
        run(loop, x0, chunk, "numba")
        done += chunk
    el = time.perf_counter() - t0
    print(json.dumps({"rate": n * done / el, "threads": kernel.threads(), "seconds": el}))


def together(n: int, threads: int | None, copies: int, duration: float) -> list[dict]:
    """``copies`` concurrent kernel processes, released together once all are warm; their reports."""
    with tempfile.TemporaryDirectory(prefix="cortege-sync-") as sync:
        hs = [spawn([PY, __file__, "--child-kernel", str(n), str(duration), sync, str(k)], child_env(threads))
              for k in range(copies)]
        deadline = time.time() + 600
        while not all((Path(sync) / f"ready-{k}").exists() for k in range(copies)):
            if any(h[0].poll() is not None for h in hs) or time.time() > deadline:
                break
            time.sleep(0.01)
        (Path(sync) / "go").touch()
        kids = [reap(h) for h in hs]
    out = []
    for c in kids:
        if c.code != 0:
            raise RuntimeError(f"kernel child failed ({c.code}): {c.err.strip()[-300:]}")
        out.append(json.loads(c.out.strip().splitlines()[-1]))
    return out


def target_c(args) -> None:
    print("\n(c) threads under load: two concurrent kernel processes, default threads vs NUMBA_NUM_THREADS=1")
    duration = max(2.0, 8 * args.budget)
    for n in ((1000,) if args.quick else (1000, 10000)):
        res = {}
        for label, threads in (("default", None), ("one", 1), ("default2", None), ("one2", 1)):
            res[label] = together(n, threads, 2, duration / 2)  # ABBA: two half-length rounds each
        tot = {k: sum(r["rate"] for r in res[k] + res[k + "2"]) / 2 for k in ("default", "one")}
        th = res["default"][0]["threads"]
        ratio = tot["default"] / tot["one"]
        per = {k: " + ".join(f"{r['rate']:.3g}" for r in res[k]) for k in ("default", "one")}
        report("c", f"2 concurrent, default/1-thread, N = {n}",
               f"total {tot['default']:.3g} rs/s with {th} threads each, {tot['one']:.3g} with 1 thread each "
               f"(first round per process: {per['default']} vs {per['one']})", ratio, ">= 0.8",
               judge(ratio >= 0.8))
        alone = {label: together(n, threads, 1, duration)[0]["rate"] for label, threads in (("default", None),
                                                                                            ("one", 1))}
        report("c", f"alone, default/1-thread, N = {n}",
               f"{alone['default']:.3g} rs/s with {th} threads, {alone['one']:.3g} with 1 (what threads buy)",
               alone["default"] / alone["one"])


# --------------------------------------------------------------------------- d. sweep workers' threads
def target_d(args) -> None:
    print("\n(d) sweep workers: numba threads = max(1, cores // workers)")
    import numba

    cores = int(numba.config.NUMBA_DEFAULT_NUM_THREADS)
    workers = 2
    expected = max(1, cores // workers)
    spec = ('scenario = "example-2.1a"\nmode = "grid"\nsimulate = true\n\n[parameters]\n'
            '"reference.radius" = { values = [2.0, 2.5] }\n')
    with tempfile.TemporaryDirectory(prefix="cortege-sweep-") as tmp:
        f = Path(tmp) / "tiny.toml"
        f.write_text(spec, encoding="utf-8")
        c = run_child(cli("sweep", str(f), "--out", str(Path(tmp) / "out"), "--workers", str(workers),
                          "--no-progress"), child_env(), cwd=tmp)
        if c.code != 0:
            report("d", "sweep worker threads", f"cortege sweep failed ({c.code}): {c.err.strip()[-300:]}",
                   verdict="ERROR")
            return
        found = []
        for p in sorted((Path(tmp) / "out" / "points").glob("*.json")):
            d = json.loads(p.read_text(encoding="utf-8"))
            t = d.get("threads", (d.get("result") or {}).get("threads"))
            if t is not None:
                found.append(int(t))
    where = f"{cores} cores, {workers} workers: expected {expected} thread(s) per worker; sweep {c.wall:.1f} s"
    if not found:
        report("d", "sweep worker threads", f"not measurable yet (no `threads` in points/*.json); {where}",
               goal=f"= {expected}", verdict="N/A")
    else:
        report("d", "sweep worker threads", f"points report threads {found}; {where}",
               max(found) / expected, f"= {expected}", judge(all(t == expected for t in found)))


# --------------------------------------------------------------------------- e. first run on a fresh install
def wait_for_background(timeout: float = 300.0) -> float:
    """Seconds until no background kernel compilation (python -m cortege.simulator, cortege.simulator.warmup) is running."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout:
        if subprocess.run(["pgrep", "-f", "--", "cortege.simulator /.*cortege-warmup"], capture_output=True).returncode != 0:
            break
        time.sleep(0.25)
    return time.perf_counter() - t0


def target_e(args) -> None:
    print("\n(e) first run with an empty numba cache vs a later run (cortege run example-2.1a)")
    notice = "compiling the simulation kernel"
    for mode, extra in (("numpy now, kernel compiled in the background", {}),
                        ("compiled in-process (CORTEGE_BACKGROUND_COMPILE=0)", {"CORTEGE_BACKGROUND_COMPILE": "0"})):
        with tempfile.TemporaryDirectory(prefix="cortege-cache-") as tmp:
            env = child_env(NUMBA_CACHE_DIR=str(Path(tmp) / "numba-cache"), **extra)
            first = run_child(cli("run", "example-2.1a", "--out", str(Path(tmp) / "one")), env, cwd=tmp)
            waited = wait_for_background()
            later = run_child(cli("run", "example-2.1a", "--out", str(Path(tmp) / "two")), env, cwd=tmp)
            sims = [summary_timings(Path(tmp) / d).get("simulate", math.nan) if c.code == 0 else math.nan
                    for d, c in (("one", first), ("two", later))]
            engines = []
            for d in ("one", "two"):
                try:
                    engines.append(json.loads((Path(tmp) / d / "summary.json").read_text())["simulation"]["engine"])
                except (OSError, KeyError, ValueError):
                    engines.append("?")
        if first.code or later.code:
            report("e", "first run / later run", f"cortege run failed: {first.err.strip()[-200:]} "
                   f"{later.err.strip()[-200:]}", verdict="ERROR")
            continue
        ratio = first.wall / later.wall
        report("e", f"first run / later run: {mode}",
               f"first {first.wall:.1f} s ({engines[0]}, simulation {sims[0]:.1f} s), later {later.wall:.1f} s "
               f"({engines[1]}, simulation {sims[1]:.1f} s); background compilation done {waited:.1f} s after "
               "the first run", ratio, "<= 2" if not extra else "",
               judge(ratio <= 2) if not extra else "INFO")  # the target is the default; in-process: what it saves
        on1, on2 = notice in first.err, notice in later.err
        report("e", f"stderr says '{notice}'",
               f"first run: {'yes' if on1 else 'no'}, later run: {'yes' if on2 else 'no'}", goal="first only",
               verdict=judge(on1 and not on2))


# --------------------------------------------------------------------------- f. gaussian vs uniform noise
def target_f(args) -> None:
    print("\n(f) truncated-gaussian vs uniform measurement noise of the same box (kernel)")
    models = {"uniform": UniformNoise(NOISE_LOW, NOISE_HIGH),
              "gaussian": TruncatedGaussianNoise(0.5 * (NOISE_LOW + NOISE_HIGH), (NOISE_HIGH - NOISE_LOW) / 6, 3.0)}
    for batch, n in ((1, 1000), (100, 6)):
        loop, x0 = platoon(n)
        x0 = np.repeat(x0, batch, axis=0)

        def thunk(model, steps, threads=None):
            return lambda: kernel_thunk(loop, x0, steps, threads,
                                        noise=NoiseStream(model, np.random.default_rng(0), (batch, n)))()

        thunk(models["uniform"], 8)()
        steps = calibrate(lambda s: thunk(models["gaussian"], s)(), args.call)
        thunks = {k: thunk(m, steps) for k, m in models.items()}
        thunks.update({f"{k}1": thunk(m, steps, 1) for k, m in models.items()})
        thunks["none"] = kernel_thunk(loop, x0, steps)
        for k, m in models.items():  # the draws alone, as the simulator asks for them (blocks of 256 steps)
            thunks[f"draw_{k}"] = (lambda m=m: [m.sample(np.random.default_rng(0), (min(256, steps - k0), batch, n))
                                                for k0 in range(0, steps, 256)])
        t = interleave(thunks, args.repeats)
        ratio = t["gaussian"] / t["uniform"]
        report("f", f"gaussian/uniform noise time, {batch}×{n}",
               f"uniform {t['uniform'] * 1e3:.0f} ms, gaussian {t['gaussian'] * 1e3:.0f} ms, no noise "
               f"{t['none'] * 1e3:.0f} ms for {steps} steps; the draws alone: uniform {t['draw_uniform'] * 1e3:.0f} "
               f"ms, gaussian {t['draw_gaussian'] * 1e3:.0f} ms; on 1 thread gaussian/uniform "
               f"{t['gaussian1'] / t['uniform1']:.2f} ({t['uniform1'] * 1e3:.0f}, {t['gaussian1'] * 1e3:.0f} ms)",
               ratio, "<= 1.3", judge(ratio <= 1.3))


# --------------------------------------------------------------------------- g. batch memory, progress
def target_g(args) -> None:
    members = 1000 if args.quick else 3000
    robots, t_final, interval = 6, 120.0, 1.0
    print(f"\n(g) batch memory and progress: Example 3.2 with {robots} robots × {members} members, {t_final:g} s "
          f"(dt 0.01, record interval {interval:g} s), cortege run --no-figures, stderr not a terminal")
    base = shipped_path("example-3.2").read_text(encoding="utf-8")
    base = drop_section(base, "string_stability")
    base = edit_toml(base, "followers", "count", str(robots - 1))
    base = edit_toml(base, "simulation", "t_final", repr(t_final))
    base = edit_toml(base, "simulation", "record_interval", repr(interval))
    loop, _ = platoon(robots)
    per_sample = 8 * (4 + sum(loop.output_sizes.values()))  # state + the platoon's recorded outputs
    n_rec = round(t_final / interval) + 1
    res = {}
    with tempfile.TemporaryDirectory(prefix="cortege-batch-") as tmp:
        for label, b in (("baseline", 1), ("batch", members)):
            f = Path(tmp) / f"{label}.toml"
            f.write_text(edit_toml(base, "simulation", "batch", str(b)), encoding="utf-8")
            c = run_child(cli("run", str(f), "--out", str(Path(tmp) / label), "--no-figures"), child_env(), cwd=tmp)
            if c.code != 0:
                report("g", "batch memory", f"cortege run ({label}) failed ({c.code}): {c.err.strip()[-300:]}",
                       verdict="ERROR")
                return
            res[label] = (c, summary_timings(Path(tmp) / label))
    c, tm = res["batch"]
    rec = n_rec * members * robots * per_sample
    base_rss = res["baseline"][0].maxrss
    net = (c.maxrss - base_rss) / rec
    mb = 2**20
    report("g", f"batch memory, {members}×{robots}: (peak − baseline)/recorded",
           f"peak RSS {c.maxrss / mb:.0f} MB, 1-member baseline {base_rss / mb:.0f} MB, recorded samples "
           f"{rec / mb:.0f} MB (peak/recorded {c.maxrss / rec:.2f}); wall {c.wall:.1f} s, simulation "
           f"{tm.get('simulate', math.nan):.1f} s, analyse {tm.get('analyse', math.nan):.1f} s",
           net, "<= 2", judge(net <= 2))
    pieces = [p.strip() for p in re.split(r"[\r\n]+", c.err) if p.strip()]
    progress = [p for p in pieces if re.search(r"\d+%\||it/s|step/s|steps?/s|simulat", p)]
    sim = tm.get("simulate", math.nan)
    long_enough = sim > 5.0
    report("g", "progress lines on a non-terminal stderr",
           f"{len(progress)} progress line(s) in {len(pieces)} stderr line(s) for a {sim:.1f} s simulation"
           + (f"; e.g. {progress[-1][:60]!r}" if progress else ""),
           len(progress), ">= 1", judge(len(progress) >= 1) if long_enough else "N/A")


# --------------------------------------------------------------------------- h. spacing policies, safety filter
def target_h(args) -> None:
    from cortege.safety import SafetyFilter

    n = 1000
    print(f"\n(h) spacing policies and the safety filter at {n} robots")
    thunks, steps_of = {}, {}
    for sp in POLICIES:
        name = sp.policy + (f" θ={sp.comm_delay:g}" if sp.comm_delay else "")
        loop, x0 = platoon(n, spacing=sp)
        kernel_thunk(loop, x0, 8)()
        s = calibrate(lambda s: kernel_thunk(loop, x0, s)(), args.call)
        thunks[name], steps_of[name] = kernel_thunk(loop, x0, s), s
        thunks[name + "/1"], steps_of[name + "/1"] = kernel_thunk(loop, x0, s, threads=1), s
    t = interleave(thunks, args.repeats)
    rate = {k: n * steps_of[k] / t[k] for k in t}
    const, const1 = rate["constant"], rate["constant/1"]
    for k, r in rate.items():
        if k.startswith("constant") or k.endswith("/1"):
            continue
        r1 = rate[k + "/1"]
        why = ("; a member's chain is a recurrence: one member runs on one thread (kernel.plan_threads)"
               if k.startswith("leader-predecessor") else "")
        report("h", f"{k} vs constant spacing (kernel)", f"{r:.3g} rs/s vs {const:.3g} ({kernel.threads()} threads); "
               f"on 1 thread {r1:.3g} vs {const1:.3g} (ratio {const1 / r1:.2f}){why}", const / r, "<= 1.5",
               judge(const / r <= 1.5))
    bare, x0 = platoon(n)
    safety = SafetyFilter(radius=0.3, acceleration=1.0)
    filtered = dataclasses.replace(bare, safety=safety)
    if not kernel.supports(filtered):
        report("h", "safety filter in the kernel", "not in the kernel (numpy engine only)", math.nan, "<= 3", "FAIL")
        return

    def filt(s, engine="numba", threads=None):
        if threads is None:
            return lambda: run(dataclasses.replace(bare, safety=dataclasses.replace(safety)), x0, s, engine)
        return kernel_thunk(dataclasses.replace(bare, safety=dataclasses.replace(safety)), x0, s, threads=threads)

    filt(4)()
    filt(4, threads=1)()
    sf = calibrate(lambda s: filt(s)(), args.call, start=4)
    sn = max(4, sf // 30)
    kernel_thunk(bare, x0, 8)()
    sk = calibrate(lambda s: kernel_thunk(bare, x0, s)(), args.call)
    def on_two(thunk):  # both thread counts' kernels at two threads, whatever the plan would choose
        from cortege.simulator import threads

        def go():
            with threads.forced(2):
                return thunk()
        return go

    t = interleave({"filtered": filt(sf), "filtered/1": filt(sf, threads=1), "kernel": kernel_thunk(bare, x0, sk),
                    "kernel/1": kernel_thunk(bare, x0, sk, threads=1), "numpy": filt(sn, "numpy"),
                    "filtered/2": on_two(filt(sf)), "kernel/2": on_two(kernel_thunk(bare, x0, sk))}, args.repeats)
    rf, rk, r1, rn = n * sf / t["filtered"], n * sk / t["kernel"], n * sk / t["kernel/1"], n * sn / t["numpy"]
    rf1, rf2, rk2 = n * sf / t["filtered/1"], n * sf / t["filtered/2"], n * sk / t["kernel/2"]
    report("h", "safety filter in the kernel: filtered/unfiltered", f"filtered kernel {rf:.3g} rs/s, unfiltered kernel "
           f"{rk:.3g} ({kernel.threads()} threads, both)", rk / rf, "<= 3", judge(rk / rf <= 3))
    report("h", "  the same, both on one thread", f"filtered {rf1:.3g} rs/s, unfiltered {r1:.3g}", r1 / rf1, "",
           "INFO")
    report("h", "  filtered: default threads / one thread (speed-up)", f"{rf:.3g} vs {rf1:.3g} rs/s", rf / rf1, "",
           "INFO")
    report("h", "  the same, both forced to two threads", f"filtered {rf2:.3g} rs/s, unfiltered {rk2:.3g} (the thread "
           "plan's probes left out)", rk2 / rf2, "", "INFO")
    report("h", "  numpy filtered / kernel filtered (speed-up)", f"numpy filtered {rn:.3g} rs/s", rf / rn, "", "INFO")
    # a run where the filter acts: most calls are still the kernel's, the working set's are apply's
    from cortege.scenario import load_scenario
    from cortege.runs.platoon import design_for, loop_for
    from cortege.runs.tracking import certificates_for

    sc = load_scenario(shipped_path("wedge-obstacles"))
    leader = certificates_for(sc.design, None)[0]
    follower = certificates_for(sc.followers.as_design(), None)[0]
    wedge = loop_for(sc, design_for(sc, leader, follower))
    x0w, sim = sc.initial_states(), sc.simulation
    horizon = 20.0

    def wedge_run(engine):
        f = dataclasses.replace(wedge.safety)
        from cortege.simulator import simulate

        return lambda: simulate(dataclasses.replace(wedge, safety=f), x0w, dt=sim.dt, t_final=horizon, engine=engine)

    wedge_run("numba")()
    t = interleave({"numba": wedge_run("numba"), "numpy": wedge_run("numpy")}, max(1, args.repeats // 2))
    report("h", "  wedge-obstacles (filter acting), numpy/kernel", f"{len(x0w[0])} robots, {horizon:g} s: kernel "
           f"{t['numba']:.2f} s, numpy {t['numpy']:.2f} s", t["numpy"] / t["numba"], "", "INFO")


# --------------------------------------------------------------------------- main
TARGETS = {"a": target_a, "b": target_b, "c": target_c, "d": target_d, "e": target_e, "f": target_f,
           "g": target_g, "h": target_h}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--child-kernel"]:
        child_kernel(argv[1:])
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=float, default=1.0, help="about the seconds per in-process measurement")
    ap.add_argument("--quick", action="store_true", help="smaller end-to-end runs; skip (e) and N = 10⁴ in (c)")
    ap.add_argument("--repeats", type=int, default=5, help="interleaved rounds per measurement (median)")
    ap.add_argument("--only", nargs="+", choices=sorted(TARGETS), help="run only these targets")
    args = ap.parse_args(argv)
    args.call = max(0.01, args.budget / args.repeats)  # seconds per timed call
    if not kernel.AVAILABLE:
        print("numba is not installed: no kernel, no targets to measure")
        return 0
    import numba

    load = os.getloadavg()
    print(f"cortege issue-14 targets — kernel threads {kernel.threads()} ({numba.threading_layer()}), cores "
          f"{numba.config.NUMBA_DEFAULT_NUM_THREADS}, load average {load[0]:.2f} {load[1]:.2f}; budget {args.budget:g} s, {args.repeats} interleaved rounds"
          f"{', quick' if args.quick else ''}")
    t0 = time.perf_counter()
    err = plain_loop.check()
    lp, x = platoon(3)
    run(lp, x, 10, "numba")
    print(f"plain loop = cortege's numpy engine (ρ = 0, 5 robots, 200 steps) to {err:.1e} relative; "
          f"warm-up {time.perf_counter() - t0:.1f} s")
    chosen = args.only or sorted(TARGETS)
    if args.quick and "e" in chosen and not args.only:
        chosen = [k for k in chosen if k != "e"]
        report("e", "first run / later run (fresh NUMBA_CACHE_DIR)", "skipped (--quick)", goal="<= 2",
               verdict="N/A")
    for key in chosen:
        t1 = time.perf_counter()
        try:
            TARGETS[key](args)
        except Exception as exc:  # a report: one broken section must not hide the others
            report(key, "section failed", f"{type(exc).__name__}: {str(exc).strip()[:300]}", verdict="ERROR")
        print(f"    ({key}: {time.perf_counter() - t1:.1f} s)", flush=True)
    order = {k: i for i, k in enumerate(sorted(TARGETS))}
    print("\nsummary (ratio: measured/baseline as each target states it)")
    print(f"    {'target':<44} {'ratio':>8}  {'goal':<10} verdict")
    for row in sorted(ROWS, key=lambda r: order[r.key]):
        if row.verdict == "INFO":
            continue
        r = "" if not math.isfinite(row.ratio) else f"{row.ratio:.3g}"
        print(f"[{row.key}] {row.name:<44} {r:>8}  {row.goal:<10} {row.verdict}")
    counts = {v: sum(r.verdict == v for r in ROWS) for v in ("PASS", "FAIL", "N/A", "ERROR")}
    print(", ".join(f"{v} {c}" for v, c in counts.items()) + f"; total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    main()
    sys.exit(0)
