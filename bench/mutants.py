"""Planted bugs, one at a time, in a copy of ``src/``: does the test suite catch each? (issue 16)

Each :class:`Mutant` is one edit (file, exact old text, new text) of the kind the issue's audit
planted: a certificate accepted on its boundary, a corrected constant reverted, a bound cut or
loosened, a checker's comparison or tolerance changed, the simulator's RK4 weights, error signs,
delay line and noise reads.  For each, this script copies ``src/`` once to a temporary directory
(modification times kept, so numba's on-disk kernel cache stays valid), applies the one edit,
runs the mutant's tests against the copy (``PYTHONPATH`` = the copy, ``pytest -x -q -p
no:cacheprovider``, a time limit per mutant), restores the file, and prints

    mutant → killed (by which test) / SURVIVED / stale (its old text is no longer in the file)
             / error (pytest did not run the tests: collection, usage or internal error)
             / timeout (no result within the mutant's time limit)

A mutant counts as killed only when pytest exits 1 (tests ran and some failed) and its summary
names a failing test (a ``FAILED``, or an ``ERROR`` in a test's setup or teardown, both with a
``::`` test id; a collection error names a file, not a test).  Any other exit code — 2
interrupted (e.g. a collection error), 3 internal error, 4 usage error (a mistyped test path),
5 no tests collected — says nothing about the mutant and is reported as error (5 as stale).

The exit code is 0 only when every mutant is killed; 1 when one survives; otherwise 2 when a
mutant is stale, errored or timed out, or the unmutated baseline does not pass (then nothing can
be concluded about those mutants).

Usage (from the repository root)::

    .venv/bin/python bench/mutants.py                 # baseline, then every mutant (~5 min on 2 cores)
    .venv/bin/python bench/mutants.py --only comparison-layer-residual-x0.9 rk4-weights
    .venv/bin/python bench/mutants.py --list          # the mutants and their tests
    .venv/bin/python bench/mutants.py --check         # is every old text still in its file, once?

Not collected by pytest (``bench/`` is outside ``testpaths``).  A mutant's tests are chosen to
be the ones that should catch it, fastest first (``-x`` stops at the first failure); when a
survivor appears, the right fix is a test that kills it, not a wider selection.

Time: a full run is about 5 minutes on 2 cores, the figure the Makefile's ``mutants`` target
quotes (the last full run, with 30 mutants: the baseline 59 s, then about 4 min; the 7 added
since have fast selections — a mutant tested by tests/design, tests/test_monte_carlo.py or
tests/test_checkers_fail.py takes 6–8 s — so the 37 now listed add well under a minute).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PACKAGE = "cortege"


@dataclass(frozen=True)
class Mutant:
    """One planted edit: ``old`` (exact, occurring once) → ``new`` in ``src/cortege/<file>``."""

    id: str
    file: str
    old: str
    new: str
    why: str
    tests: tuple[str, ...]
    timeout: float = 600.0


# the test selections (paths relative to the repository root, fastest first where it matters)
WORST = "tests/test_worst_case.py"
FAIL = "tests/test_checkers_fail.py"
DELAY_NOISE = "tests/test_delay_noise.py"
BOUNDS = "tests/test_bounds.py"
DESIGN = "tests/design"
SWITCHING = "tests/test_switching.py"
DELAY = "tests/test_delay.py"
INTEGRATE = "tests/simulator/test_integrate.py"
MODEL = "tests/test_model.py"
MONTE_CARLO = "tests/test_monte_carlo.py"
PLATOON = "tests/test_platoon.py"
EXAMPLES = "tests/test_examples.py"
VERDICT = "tests/test_verdict.py"

MUTANTS: tuple[Mutant, ...] = (
    # ----------------------------------------------------------------- certificates (part A's tests)
    Mutant("verification-margin-sign", "design/verification.py",
           "return InequalityCheck(name, equation, float(eig[0]), max(rtol * size, cancel))",
           "return InequalityCheck(name, equation, float(eig[0]), -max(rtol * size, cancel))",
           "re-verification accepts a matrix that is only semidefinite (the margin's sign flipped)",
           (DESIGN,)),
    Mutant("sigma-corrected-lambda-max-not-squared", "analysis/dwell.py",
           "return sigma1 / (lam_max**2 + h * delta2 * sigma1 * math.exp(2 * lam * h))",
           "return sigma1 / (lam_max + h * delta2 * sigma1 * math.exp(2 * lam * h))",
           "λ_max(P) for λ_max(P)² in the corrected (4.24a): Example 4.2's radius shrinks ~15×, unsound",
           (SWITCHING, DESIGN)),
    Mutant("radius-4-14-drops-h", "design/delay.py",
           "return math.sqrt(rho**2 * (varsigma1 + spec.h * delta1) / (spec.xi * lam))",
           "return math.sqrt(rho**2 * (varsigma1 + delta1) / (spec.xi * lam))",
           "(4.14) without the h in ς₁ + hδ₁: the radius for h < 1 shrinks",
           (DESIGN, WORST)),
    Mutant("spectral-alpha-without-2", "design/tracking.py",
           "sup = float(-2.0 * np.max(np.linalg.eigvals(A + B @ K).real))",
           "sup = float(-1.0 * np.max(np.linalg.eigvals(A + B @ K).real))",
           "Theorem 2.1's supremum min(−Re λ) instead of 2·min(−Re λ) (the boundary moves inside)",
           (DESIGN,)),
    Mutant("threshold-ignores-terms", "design/verification.py",
           "cancel = ROUNDOFF_FACTOR * len(F) * EPS * float(scale)",
           "cancel = 0.0",
           "the margin relative to ‖F‖ alone: an F whose terms cancel to round-off passes as definite",
           (DESIGN,)),
    Mutant("delay-lmi-1-plus-b", "design/delay.py",
           "-(1 - b) * (g * Q)",
           "-(1 + b) * (g * Q)",
           "(4.12)'s delayed block with −(1 + b) for −(1 − b): a looser delay-derivative bound",
           (DESIGN,)),
    Mutant("no-scs-fallback", "design/_lmi.py",
           'if fallback and result.status in ("failed", "inaccurate")',
           'if False and result.status in ("failed", "inaccurate")',
           "the documented SCS fallback never taken when Clarabel fails",
           (DESIGN,)),
    Mutant("thesis-rho-rule-le", "design/platoon.py",
           "cert.certified and sup < 1.0",
           "cert.certified and sup <= 1.0",
           "the thesis's ρ rule accepting a level of exactly one (the boundary)",
           (DESIGN, PLATOON)),
    Mutant("noise-verify-b-looser", "design/noise.py",
           "[PBK.T, -spec.b * P]]",
           "[PBK.T, -1.1 * spec.b * P]]",
           "Theorem 2.3's verification with a 10 % larger b than the design's",
           (DESIGN,)),
    Mutant("noise-bound-drops-b", "design/noise.py",
           "return self.spec.b * self.gamma1 / self.spec.alpha * self.noise_level",
           "return self.gamma1 / self.spec.alpha * self.noise_level",
           "(2.33) without its b: the certified steady-state bound shrinks by √b",
           (DESIGN, MONTE_CARLO)),
    Mutant("noise-bound-looser-25pc", "design/noise.py",
           "return self.spec.b * self.gamma1 / self.spec.alpha * self.noise_level",
           "return 1.5625 * self.spec.b * self.gamma1 / self.spec.alpha * self.noise_level",
           "(2.33) 25 % too loose (bound² × 1.25²): sound, but not the bound the theorem certifies",
           (MONTE_CARLO, DESIGN)),
    Mutant("noise-bound-tighter-20pc", "design/noise.py",
           "return self.spec.b * self.gamma1 / self.spec.alpha * self.noise_level",
           "return 0.64 * self.spec.b * self.gamma1 / self.spec.alpha * self.noise_level",
           "(2.33) 20 % too tight (bound² × 0.8²): still above every simulated run, but uncertified",
           (MONTE_CARLO, DESIGN)),
    Mutant("noise-level-drops-delta-v", "design/noise.py",
           "return self.spec.delta_p / self.beta1 + self.spec.delta_v / self.beta2",
           "return self.spec.delta_p / self.beta1",
           "the noise bound Δ_v dropped from (2.30)/(2.33)",
           (DESIGN, MONTE_CARLO)),
    # ----------------------------------------------------------------- comparison bounds (analysis/comparison.py)
    Mutant("comparison-layer-residual-x0.9", "analysis/comparison.py",
           "    c = 0.5 * rho * layer\n    b = rho * float(np.linalg.norm(np.linalg.cholesky(P)[2:, :], 2))  # ρ‖BᵀP^{1/2}‖",
           "    c = 0.45 * rho * layer\n    b = rho * float(np.linalg.norm(np.linalg.cholesky(P)[2:, :], 2))  # ρ‖BᵀP^{1/2}‖",
           "the boundary layer's residual ρϑ/2 cut by 10 % (the issue's example: passed every V ≤ W test)",
           (WORST, BOUNDS)),
    Mutant("comparison-layer-residual-x1.5", "analysis/comparison.py",
           "    c = 0.5 * rho * layer\n    b = rho * float(np.linalg.norm(np.linalg.cholesky(P)[2:, :], 2))  # ρ‖BᵀP^{1/2}‖",
           "    c = 0.75 * rho * layer\n    b = rho * float(np.linalg.norm(np.linalg.cholesky(P)[2:, :], 2))  # ρ‖BᵀP^{1/2}‖",
           "the residual 50 % too loose (sound, but a bound several times too loose must fail too)",
           (WORST, BOUNDS)),
    Mutant("comparison-route-3-rho-term-x0.9", "analysis/comparison.py",
           "b = rho * float(np.linalg.norm(np.linalg.cholesky(P)[2:, :], 2))  # ρ‖BᵀP^{1/2}‖ (P = LLᵀ)",
           "b = 0.9 * rho * float(np.linalg.norm(np.linalg.cholesky(P)[2:, :], 2))  # ρ‖BᵀP^{1/2}‖ (P = LLᵀ)",
           "route 3's ρ‖BᵀP^{1/2}‖ (the only route without the robust term) 10 % low",
           (WORST, BOUNDS)),
    Mutant("noise-terms-gain-halved", "analysis/comparison.py",
           "gain=noise.sup_norm(Lt @ BK),",
           "gain=0.5 * noise.sup_norm(Lt @ BK),",
           "the noise's share sup‖P^{1/2}BKδ‖ of V̇ halved in every noisy comparison bound",
           (WORST, FAIL)),
    Mutant("noise-route-2-gain-factor", "analysis/comparison.py",
           "route2 = (sq0 * half + (2 * nz.gain / alpha) * (1.0 - half) + math.sqrt(c_n / alpha)) ** 2",
           "route2 = (sq0 * half + (4 * nz.gain / alpha) * (1.0 - half) + math.sqrt(c_n / alpha)) ** 2",
           "route 2's noise term twice too loose (sound, but the worst sign pattern no longer approaches it)",
           (WORST,)),
    Mutant("error-from-level-lambda-max", "analysis/comparison.py",
           "    lam_min = float(np.linalg.eigvalsh(P)[0])\n    W = np.maximum(W, 0.0)",
           "    lam_min = float(np.linalg.eigvalsh(P)[-1])\n    W = np.maximum(W, 0.0)",
           "‖e‖ ≤ √(W/λ_max(P)) instead of √(W/λ_min(P)): every platoon/noise envelope too small",
           (WORST, PLATOON)),
    Mutant("position-factor-smallest-eigenvalue", "analysis/comparison.py",
           "return float(np.linalg.eigvalsh(np.linalg.inv(P)[:2, :2])[-1])",
           "return float(np.linalg.eigvalsh(np.linalg.inv(P)[:2, :2])[0])",
           "‖e_p‖² ≤ λ_min([P⁻¹]_pp)·V: the position envelope too small",
           (BOUNDS, WORST)),
    Mutant("theorem-2-1-envelope-rate", "design/tracking.py",
           "return np.exp(-0.5 * self.spec.alpha * np.asarray(t, dtype=float))",
           "return np.exp(-self.spec.alpha * np.asarray(t, dtype=float))",
           "Theorem 2.1's envelope decays at α instead of α/2",
           (WORST, EXAMPLES)),
    Mutant("delay-envelope-decay-twice", "analysis/dwell.py",
           "        a = np.exp(-xi * dt)\n",
           "        a = np.exp(-2 * xi * dt)\n",
           "Lemma 4.1's level envelope (4.3) forgets V(t_k) twice as fast",
           (SWITCHING, DESIGN, FAIL)),
    # ----------------------------------------------------------------- checkers (analysis/verdict.py, checks.py)
    Mutant("compare-strict-at-equality", "analysis/verdict.py",
           "above = ratio > 1.0 + rtol",
           "above = ratio >= 1.0 + rtol",
           "a checker's ≤ turned into <: a measured value equal to its bound is reported violated",
           (FAIL,)),
    Mutant("compare-tolerance-x10", "analysis/verdict.py",
           "above = ratio > 1.0 + rtol",
           "above = ratio > 1.0 + 10 * rtol",
           "every comparison's relative allowance ×10",
           (FAIL,)),
    Mutant("compare-never-violated", "analysis/verdict.py",
           "return Comparison(float(ratio.max()), not bool(above.any()), int(above.sum()), int(m.size), float(m.max()),",
           "return Comparison(float(ratio.max()), True, int(above.sum()), int(m.size), float(m.max()),",
           "a checker that cannot report a violation (its flag never flips)",
           (FAIL,)),
    Mutant("theorem-2-2-eta-doubled", "analysis/checks.py",
           "fb_bound, fb_why = cert.spec.eta, (",
           "fb_bound, fb_why = 2 * cert.spec.eta, (",
           "the feedback row compares ‖Ke‖ against 2η",
           (FAIL,)),
    Mutant("platoon-input-bound-doubled", "analysis/checks.py",
           "lk.robot, u[..., i], lk.input_bound,",
           "lk.robot, u[..., i], 2 * lk.input_bound,",
           "the platoon's input check against twice the guaranteed bound",
           (FAIL,)),
    Mutant("noise-check-steady-rtol", "analysis/checks.py",
           "tight, reasons=reasons, unit=unit, rtol=0.0, atol=0.0)",
           "10 * tight, reasons=reasons, unit=unit, rtol=0.0, atol=0.0)",
           "the Monte-Carlo steady-state row against 10× (2.33) on the support",
           (FAIL,)),
    Mutant("noise-check-envelope-x2", "analysis/checks.py",
           "env_row = V.check(LEMMA_2_1, robot + 1, err, env, reasons=reasons,",
           "env_row = V.check(LEMMA_2_1, robot + 1, err, 2 * env, reasons=reasons,",
           "the Monte Carlo's Lemma 2.1 row with a ×2 allowance (still 'violated' by a run 3× above it)",
           (FAIL,)),
    Mutant("platoon-envelope-x2", "analysis/checks.py",
           "lk.robot, e[..., i], env_ei, reasons=why,",
           "lk.robot, e[..., i], 2 * env_ei, reasons=why,",
           "the platoon's ‖e‖ envelope check with a ×2 allowance",
           (FAIL,)),
    Mutant("delayed-envelope-x10", "analysis/checks.py",
           "row = V.check(name, i + 1, e[..., i], env[..., i], reasons=why,",
           "row = V.check(name, i + 1, e[..., i], 10 * env[..., i], reasons=why,",
           "the delayed platoon's envelope check with a ×10 allowance",
           (FAIL,)),
    # ----------------------------------------------------------------- simulator (the audit found these caught)
    Mutant("rk4-weights", "simulator/integrate.py",
           "return X + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4), out",
           "return X + (dt / 6.0) * (2.0 * k1 + (k2 + k3) + 2.0 * k4), out",
           "RK4's weights (1, 2, 2, 1) → (2, 1, 1, 2): consistent but first order",
           (INTEGRATE,)),
    Mutant("tracking-error-sign", "model.py",
           "return np.concatenate((state[..., :2] - ref_pos, planar_velocity(state) - ref_vel), axis=-1)",
           "return np.concatenate((ref_pos - state[..., :2], planar_velocity(state) - ref_vel), axis=-1)",
           "the position error's sign flipped in (2.2)",
           (MODEL, INTEGRATE)),
    Mutant("delay-line-stencil-shift", "simulator/history.py",
           "u = x - start  # position within the 4-point stencil",
           "u = x - start - 1  # position within the 4-point stencil",
           "the delay line reads its cubic one sample off (e at t − τ − dt)",
           (DELAY,)),
    Mutant("delay-held-noise-one-late", "simulator/history.py",
           "j = np.clip(np.floor(x + 1e-9), 0, self.count - 1).astype(int)",
           "j = np.clip(np.floor(x + 1e-9) + 1, 0, self.count - 1).astype(int)",
           "the held noise read one sample late (the numpy engine)",
           (DELAY_NOISE, DELAY)),
    Mutant("delay-noise-read-now", "simulator/integrate.py",
           "return m_ if held is None else m_ + held.read_held(s_)",
           "return m_ if held is None else m_ + held.read_held(t)",
           "a delayed robot's noise read at t instead of t − τ(t) (the numpy engine)",
           (DELAY_NOISE, DELAY)),
    Mutant("kernel-held-noise-one-late", "simulator/kernel.py",
           "j = min(max(math.floor(s / dt + 1e-9), 0), count - 1)",
           "j = min(max(math.floor(s / dt + 1e-9) + 1, 0), count - 1)",
           "the compiled kernel reads the held noise one sample late (recompiles the kernel: slow)",
           (DELAY_NOISE,), timeout=1500.0),
)


@dataclass(frozen=True)
class Outcome:
    mutant: Mutant
    status: str  # "killed", "SURVIVED", "stale", "error", "timeout"
    by: str  # the first failing test, or why not
    seconds: float

    def to_dict(self) -> dict:
        return {"id": self.mutant.id, "file": self.mutant.file, "status": self.status, "by": self.by,
                "seconds": round(self.seconds, 1), "why": self.mutant.why, "tests": list(self.mutant.tests)}


def copy_tree(dest: Path) -> Path:
    """``src/`` copied to ``dest/src`` with modification times kept (numba's cache index and the
    .pyc files stay valid for the unmutated files); returns the copied package directory."""
    shutil.copytree(SRC, dest / "src", copy_function=shutil.copy2, symlinks=True)
    return dest / "src" / PACKAGE


def environment(copy_src: Path) -> dict:
    env = dict(os.environ)
    env.update({"PYTHONPATH": str(copy_src), "PYTHONDONTWRITEBYTECODE": "1", "CORTEGE_BACKGROUND_COMPILE": "0",
                "MPLBACKEND": "Agg"})
    return env


#: a failing test in pytest's ``-rfE`` summary: ``FAILED path::test[id] - why`` or ``ERROR
#: path::test`` (setup/teardown); a collection error is ``ERROR path`` (no ``::``), not a test
TEST_FAILED = re.compile(r"^(?:FAILED|ERROR) (\S+::.+?)(?: - .*)?$", re.MULTILINE)


def run_tests(tests: tuple[str, ...], env: dict, timeout: float) -> tuple[int | None, str]:
    """(pytest's exit code or None on timeout, its output)."""
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-rfE", "-p", "no:cacheprovider", *tests]
    try:
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        out = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        return None, out
    return proc.returncode, proc.stdout + proc.stderr


def failed_test(output: str) -> str | None:
    """The first failing test's id in pytest's summary, or None when no test failed."""
    m = TEST_FAILED.search(output)
    return m.group(1) if m else None


def last_line(output: str) -> str:
    tail = [ln for ln in output.strip().splitlines() if ln.strip()]
    return tail[-1][:160] if tail else "(no output)"


def first_failure(output: str) -> str:
    return failed_test(output) or last_line(output)


def apply(mutant: Mutant, package: Path, serial: int) -> str | None:
    """Write the mutated file into the copy; None, or why the mutant cannot be applied."""
    path = package / mutant.file
    text = path.read_text(encoding="utf-8")
    n = text.count(mutant.old)
    if n != 1:
        return f"old text found {n} times in {mutant.file}"
    path.write_text(text.replace(mutant.old, mutant.new), encoding="utf-8")
    st = (SRC / PACKAGE / mutant.file).stat()
    stamp = st.st_mtime_ns + (serial + 1) * 1_000_000_000  # never the original's stamp (stale caches)
    os.utime(path, ns=(stamp, stamp))
    return None


def restore(mutant: Mutant, package: Path) -> None:
    """Put the original file (and, for compiled modules, their numba cache) back into the copy."""
    shutil.copy2(SRC / PACKAGE / mutant.file, package / mutant.file)
    if mutant.file in ("simulator/kernel.py", "signals/_ppf.py"):
        cache = Path(mutant.file).parent / "__pycache__"
        shutil.rmtree(package / cache, ignore_errors=True)
        shutil.copytree(SRC / PACKAGE / cache, package / cache, copy_function=shutil.copy2)


def run_mutant(mutant: Mutant, package: Path, env: dict, serial: int) -> Outcome:
    start = time.perf_counter()
    why = apply(mutant, package, serial)
    if why is not None:
        return Outcome(mutant, "stale", why, 0.0)
    try:
        code, output = run_tests(mutant.tests, env, mutant.timeout)
    finally:
        restore(mutant, package)
    seconds = time.perf_counter() - start
    if code is None:
        return Outcome(mutant, "timeout", f"no result within {mutant.timeout:g} s", seconds)
    if code == 0:
        return Outcome(mutant, "SURVIVED", "every selected test passed", seconds)
    if code == 5:
        return Outcome(mutant, "stale", "no tests collected", seconds)
    test = failed_test(output)
    if code == 1 and test is not None:
        return Outcome(mutant, "killed", test, seconds)
    return Outcome(mutant, "error", f"pytest exit {code}: {last_line(output)}", seconds)


def table(outcomes: list[Outcome]) -> str:
    rows = [("mutant", "status", "killed by / note", "s")]
    rows += [(o.mutant.id, o.status, o.by, f"{o.seconds:.0f}") for o in outcomes]
    widths = [max(len(r[k]) for r in rows) for k in range(3)]
    lines = [" | ".join(r[k].ljust(widths[k]) for k in range(3)) + f" | {r[3]}" for r in rows]
    lines.insert(1, "-+-".join("-" * w for w in widths) + "-+-----")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="+", metavar="ID", help="run these mutants only")
    ap.add_argument("--list", action="store_true", help="list the mutants and their tests, run nothing")
    ap.add_argument("--check", action="store_true", help="check that every old text occurs once, run nothing")
    ap.add_argument("--no-baseline", action="store_true", help="skip the unmutated run of the selected tests")
    ap.add_argument("--timeout", type=float, help="override every mutant's time limit [s]")
    ap.add_argument("--json", type=Path, help="also write the outcomes here")
    args = ap.parse_args(argv)

    mutants = list(MUTANTS)
    ids = [m.id for m in mutants]
    assert len(set(ids)) == len(ids), "mutant ids must be unique"
    if args.only:
        unknown = sorted(set(args.only) - set(ids))
        if unknown:
            ap.error(f"unknown mutant {unknown[0]!r}; --list shows them")
        mutants = [m for m in mutants if m.id in args.only]
    if args.list:
        for m in mutants:
            print(f"{m.id}\n    {m.file}: {m.why}\n    tests: {' '.join(m.tests)}")
        return 0
    if args.check:
        bad = [(m.id, (SRC / PACKAGE / m.file).read_text(encoding="utf-8").count(m.old)) for m in mutants]
        bad = [(i, n) for i, n in bad if n != 1]
        for i, n in bad:
            print(f"{i}: old text found {n} times")
        print("every old text occurs once" if not bad else f"{len(bad)} stale mutant(s)")
        return 2 if bad else 0

    with tempfile.TemporaryDirectory(prefix="h5b-mutants-") as tmp:
        package = copy_tree(Path(tmp))
        env = environment(package.parent)
        where = subprocess.run([sys.executable, "-c", f"import {PACKAGE}; print({PACKAGE}.__file__)"], cwd=ROOT,
                               env=env, capture_output=True, text=True).stdout.strip()
        if not where.startswith(str(package)):
            print(f"the tests would import {where!r}, not the copy {package}", file=sys.stderr)
            return 2
        if not args.no_baseline:
            selection = tuple(dict.fromkeys(t for m in mutants for t in m.tests))
            t0 = time.perf_counter()
            code, output = run_tests(selection, env, 3600.0)
            print(f"baseline (unmutated copy, {len(selection)} selections): exit {code} in "
                  f"{time.perf_counter() - t0:.0f} s", flush=True)
            if code != 0:
                what = "time out (3600 s)" if code is None else f"do not pass (exit {code}: {first_failure(output)})"
                print(f"the unmutated tests {what}; fix that first", file=sys.stderr)
                return 2
        outcomes = []
        for serial, m in enumerate(mutants):
            if args.timeout is not None:
                m = Mutant(**{**m.__dict__, "timeout": args.timeout})
            o = run_mutant(m, package, env, serial)
            print(f"[{serial + 1}/{len(mutants)}] {m.id}: {o.status} ({o.by}) {o.seconds:.0f} s", flush=True)
            outcomes.append(o)
    print()
    print(table(outcomes))
    counts = {s: sum(o.status == s for o in outcomes) for s in ("killed", "SURVIVED", "stale", "error", "timeout")}
    print("\n" + ", ".join(f"{n} {s}" for s, n in counts.items()))
    if args.json:
        args.json.write_text(json.dumps([o.to_dict() for o in outcomes], indent=2) + "\n", encoding="utf-8")
    if counts["SURVIVED"]:
        return 1
    return 2 if counts["stale"] + counts["error"] + counts["timeout"] else 0


if __name__ == "__main__":
    sys.exit(main())
