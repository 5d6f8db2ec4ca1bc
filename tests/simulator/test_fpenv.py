"""The kernel flushes subnormals to zero inside its calls only (cortege.simulator.fpenv)."""

from __future__ import annotations

import numpy as np
import pytest

from cortege.design import gain_from_pair
from cortege.signals.references import Ramp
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
    from cortege.simulator import fpenv

    if not fpenv.FLUSHES:
        pytest.skip("no MXCSR on this machine: the kernel keeps gradual underflow")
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


def test_worker_threads_get_their_environment_back_after_a_threaded_run():
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one numba thread")
    loop, x0 = _case(batch=300)  # ≥ kernel.PARALLEL_FROM points: the threaded kernel
    before = _each_thread_mxcsr(2)
    with threads.forced(2):
        fast = _run(loop, x0, "numba")
    assert fast.threads == {2: 10}  # every step on two threads
    assert np.all(fast.outputs["e"][0, :, 0, 1] == 0.0)  # every member's thread flushed
    assert _each_thread_mxcsr(2) == before
    assert all(v & 0x8040 == 0 for v in before)
