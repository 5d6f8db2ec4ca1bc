"""The kernel flushes subnormals to zero inside its calls only (cortege.simulator.fpenv)."""

from __future__ import annotations

import numpy as np
import pytest

import dataclasses
import subprocess
import sys
import textwrap

from cortege.control import gain_matrix
from cortege.design import gain_from_pair
from cortege.safety import SafetyFilter
from cortege.signals.references import Ramp, Team
from cortege.simulator import TrackingLoop, kernel, simulate, threads

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba (the 'fast' extra) is not installed")

TINY = 1e-310  # subnormal: below np.finfo(float).smallest_normal ≈ 2.2e-308


def _mxcsr():
    from cortege.simulator import fpenv

    return int(fpenv.mxcsr())


def _each_thread_mxcsr(n_threads: int) -> set[int]:
    """The MXCSR of every numba worker thread (a parallel region of many iterations over all of them)."""
    from numba import njit, prange

    from cortege.simulator import fpenv

    @njit(parallel=True)
    def probe(out):
        for i in prange(out.shape[0]):
            out[i] = fpenv.mxcsr()

    import numba

    old = numba.get_num_threads()
    numba.set_num_threads(n_threads)
    try:
        out = np.zeros(256, dtype=np.uint32)
        probe(out)
    finally:
        numba.set_num_threads(old)
    return {int(v) for v in out}


def _case(batch: int = 1):
    """One robot on the straight line y = 0 whose start is a subnormal 1e-310 m off it."""
    loop = TrackingLoop(Ramp((0.4, 0.0)), gain_from_pair(-1.6724, -0.7615))
    x0 = np.tile(np.array([[[0.0, TINY, 0.0, 0.4]]]), (batch, 1, 1))
    return loop, x0


def _run(loop, x0, engine):
    return simulate(loop, x0, dt=0.01, t_final=0.1, record_interval=0.01, engine=engine)


def test_the_subnormal_error_is_ieee_in_numpy_and_zero_in_the_kernel():
    _flushes()
    loop, x0 = _case()
    ref, fast = _run(loop, x0, "numpy"), _run(loop, x0, "numba")
    assert fast.engine == "numba"
    # numpy: e_y = y − 0 = 1e-310 exactly (gradual underflow); the kernel reads the subnormal as 0 (DAZ)
    assert ref.outputs["e"][0, 0, 0, 1] == TINY
    assert fast.outputs["e"][0, 0, 0, 1] == 0.0
    # everything else agrees to round-off, and no recorded value of the kernel is subnormal
    small = np.finfo(float).smallest_normal
    for k, a in fast.outputs.items():
        b = ref.outputs[k]
        assert np.max(np.abs(a - b)) <= 1e-12 * max(np.max(np.abs(b)), 1.0) + 2 * small, k
        assert not np.any((a != 0.0) & (np.abs(a) < small)), k


def test_the_callers_floating_point_environment_is_restored():
    before = _mxcsr()
    loop, x0 = _case()
    _run(loop, x0, "numba")
    assert _mxcsr() == before
    assert before & 0x8040 == 0  # FTZ and DAZ off: numpy's arithmetic keeps gradual underflow
    assert np.float64(1e-160) * np.float64(1e-160) == pytest.approx(1e-320, rel=1e-3)


def _flushes():
    from cortege.simulator import fpenv

    if not fpenv.FLUSHES:
        pytest.skip("no MXCSR on this machine: the kernel keeps gradual underflow")


def _two_threads():
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one numba thread")


def test_worker_threads_get_their_environment_back_after_a_threaded_run():
    _flushes()
    _two_threads()
    loop, x0 = _case(batch=300)  # ≥ kernel.PARALLEL_FROM points: the threaded kernel
    before = _each_thread_mxcsr(2)
    with threads.forced(2):
        fast = _run(loop, x0, "numba")
    assert fast.threads == {2: 10}  # every step on two threads
    assert np.all(fast.outputs["e"][0, :, 0, 1] == 0.0)  # every member's thread flushed
    assert _each_thread_mxcsr(2) == before
    assert all(v & 0x8040 == 0 for v in before)


def test_worker_threads_first_started_inside_a_threaded_run_are_left_unflushed():
    """POSIX threads inherit their creator's MXCSR: the kernel must not launch a parallel region while its own
    thread is flushed, or a process whose first parallel region is the kernel's keeps flushed workers (a user's
    prange of 1e-160 · 1e-160 then gave 0 on half of them).  A fresh process, the kernel's region first."""
    _flushes()
    _two_threads()
    code = textwrap.dedent("""
        import numpy as np
        from numba import njit, prange
        from cortege.design import gain_from_pair
        from cortege.signals.references import Ramp
        from cortege.simulator import TrackingLoop, fpenv, simulate, threads

        @njit(parallel=True)
        def probe(out, tiny):
            for i in prange(out.shape[0]):
                out[i] = tiny[i] * tiny[i]

        loop = TrackingLoop(Ramp((0.4, 0.0)), gain_from_pair(-1.6724, -0.7615))
        x0 = np.tile(np.array([[[0.0, 1e-310, 0.0, 0.4]]]), (300, 1, 1))
        with threads.forced(2):
            tr = simulate(loop, x0, dt=0.01, t_final=0.05, engine="numba")
        out = np.zeros(512)
        probe(out, np.full(512, 1e-160))
        print("THREADS", tr.threads, "ZEROS", int(np.sum(out == 0.0)), "MXCSR", int(fpenv.mxcsr()) & 0x8040)
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    line = res.stdout.strip().splitlines()[-1]
    assert "{2: 5}" in line and line.endswith("ZEROS 0 MXCSR 0"), line


def test_the_final_outputs_are_flushed_too():
    """The last record comes from kernel.final_outputs: with the reference 1e-310 m off the robot's line, e_y is
    subnormal in numpy at every record (−1e-310 at first, the robot answering it) and 0 in the kernel at every
    record, the last included."""
    _flushes()
    loop = TrackingLoop(Ramp((0.4, 0.0), (0.0, TINY)), gain_from_pair(-1.6724, -0.7615))
    x0 = np.array([[[0.0, 0.0, 0.0, 0.4]]])
    ref, fast = _run(loop, x0, "numpy"), _run(loop, x0, "numba")
    e_numpy = ref.outputs["e"][:, 0, 0, 1]
    assert e_numpy[0] == -TINY and np.all((e_numpy < 0) & (e_numpy > -np.finfo(float).smallest_normal))
    assert np.all(fast.outputs["e"][:, 0, 0, 1] == 0.0)


def _team(n=5, closing=0.1, heading=0.0):
    """n trackers 1 m apart side by side, each on its own ramp, drifting towards the one below at ``closing``
    m/s per row (the filter acts on some calls), starting at ``heading``."""
    refs = [Ramp([0.5, -closing * i], [0.0, 1.0 * i]) for i in range(n)]
    loop = TrackingLoop(Team(refs), gain_matrix([-2.0, -2.5]),
                        safety=SafetyFilter(radius=0.7, acceleration=1.0, gain=2.0, skin=0.1))
    x0 = np.zeros((1, n, 4))
    x0[0, :, 1], x0[0, :, 2], x0[0, :, 3] = np.arange(n), heading, 0.5
    return loop, x0


@pytest.mark.parametrize("par", [1, 2])
def test_the_thread_is_unflushed_whenever_python_answers_the_filter(monkeypatch, par):
    """A filtered run returns to Python (SafetyFilter.apply) in the middle of a block: every return path of the
    filtered kernels — one thread and two — gives the caller its MXCSR back first."""
    _flushes()
    from cortege.simulator import filtered, fpenv

    if par > 1:
        _two_threads()
        monkeypatch.setattr(kernel, "PARALLEL_FROM", 1)
    seen = []
    apply = filtered.FilteredBlocks._apply

    def spy(self, *args, **kwargs):
        seen.append(int(fpenv.mxcsr()) & 0x8040)
        return apply(self, *args, **kwargs)

    monkeypatch.setattr(filtered.FilteredBlocks, "_apply", spy)
    loop, x0 = _team()
    with threads.forced(par):
        tr = simulate(loop, x0, dt=0.01, t_final=3.0, engine="numba")
    assert set(tr.threads) == {par}
    assert len(seen) > 0 and set(seen) == {0}  # apply answered some calls, never on a flushed thread
    assert int(fpenv.mxcsr()) & 0x8040 == 0


def test_a_filtered_run_with_subnormals_is_the_same_on_one_and_two_threads(monkeypatch):
    """Heading 1e-308: v sin θ is subnormal at the start.  Every chunk of the two-thread filtered kernel flushes as
    the one-thread kernel does, so the runs agree bit for bit (without the flush in the parallel regions' bodies,
    60 of 420 values differed)."""
    _flushes()
    _two_threads()
    _each_thread_mxcsr(2)  # the worker threads started here, unflushed: the test sees what the kernel sets
    monkeypatch.setattr(kernel, "PARALLEL_FROM", 1)
    loop, x0 = _team(closing=0.0, heading=1e-308)
    runs = {}
    for par in (1, 2):
        with threads.forced(par):
            runs[par] = simulate(dataclasses.replace(loop, safety=dataclasses.replace(loop.safety)), x0, dt=0.01,
                                 t_final=0.2, record_interval=0.01, engine="numba")
        assert set(runs[par].threads) == {par}
    small = np.finfo(float).smallest_normal
    for k in runs[1].outputs:
        a = runs[1].outputs[k]
        assert not np.any((a != 0.0) & (np.abs(a) < small)), k
        np.testing.assert_array_equal(a, runs[2].outputs[k], err_msg=k)
    np.testing.assert_array_equal(runs[1].state, runs[2].state)


def test_a_kernel_that_raises_inside_its_flush_leaves_the_caller_unflushed(monkeypatch):
    """A MemoryError inside the kernel (the filter check allocates) never reaches its restore: fpenv.guarded,
    through which the simulator calls the kernel, puts back the MXCSR the thread had before the call."""
    _flushes()
    from numba import njit

    from cortege.simulator import fpenv

    @njit
    def flush_then_fail():
        fpenv.flush_subnormals()
        raise MemoryError("allocation failed")

    def failing(*args):
        flush_then_fail()

    monkeypatch.setattr(kernel, "run_block", failing)
    loop, x0 = _case()
    before = int(fpenv.mxcsr())
    with pytest.raises(MemoryError):
        _run(loop, x0, "numba")
    assert int(fpenv.mxcsr()) == before and before & 0x8040 == 0


def test_the_kernel_names_the_fpenv_it_was_written_against():
    """numba caches kernel.py's functions keyed on kernel.py alone, fpenv's intrinsics inlined into them: an edit
    of fpenv.py that left kernel.py untouched would keep running the old flush from the cache."""
    import hashlib
    from pathlib import Path

    from cortege.simulator import fpenv

    digest = hashlib.sha256(Path(fpenv.__file__).read_bytes()).hexdigest()[:16]
    assert kernel.FPENV_DIGEST == digest, (
        f"simulator/fpenv.py changed: set FPENV_DIGEST = {digest!r} in simulator/kernel.py (so that numba's cache "
        "of the kernel, keyed on kernel.py, is rebuilt with the new flush)")
