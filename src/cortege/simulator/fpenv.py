"""The compiled kernel's floating-point environment: subnormal numbers flushed to zero.

A perturbation that decays exponentially passes through the subnormal range (|x| < 2.2e-308) on its
way to zero, and x86 cores take a microcode assist of ~100 cycles for each operation that reads or
writes a subnormal.  The benchmark column of ``bench/bench_simulation.py`` started at its equilibrium
shows it: round-off in the robust term leaves lateral errors of 1e-150…1e-300 along a long chain, and
the kernel ran 10³ robots at 124 ns per robot-step against 78 with subnormals flushed (the same run;
``bench/bench_targets.py`` target a, docs/performance.md).

:func:`flush_subnormals` sets the calling thread's MXCSR to flush subnormal results to zero (FTZ, bit
15) and read subnormal inputs as zero (DAZ, bit 6), and returns the previous MXCSR, which
:func:`restore` puts back: every compiled entry point of :mod:`.kernel`, and every thread's share of
a parallel region, runs between the two, so the caller's numpy and the numba worker threads outside a
kernel call keep IEEE gradual underflow.  The kernel and the numpy engine therefore differ where a
value would be subnormal: the kernel's is 0, an absolute difference below 2.3e-308.

Where the flush sits: around the compiled work that computes (each ``_steps`` call, the driver's
combined filter check, each thread's share of a parallel region), after the allocations and never
around the launch of a parallel region — worker threads created by a region's launch inherit the
creating thread's MXCSR (POSIX), and would keep the flush for the rest of the process.  A kernel that
raises inside the window (a MemoryError in the filter check's allocations) would leave the caller's
thread flushed: the simulator calls the kernel through :func:`guarded`, which puts the caller's MXCSR
back when a call raises.

Only x86-64 (and 32-bit x86) have MXCSR; elsewhere both functions do nothing and the kernel keeps
gradual underflow (:data:`FLUSHES` says which).  The two LLVM intrinsics (``llvm.x86.sse.stmxcsr``,
``llvm.x86.sse.ldmxcsr``) are compiled into the caller, so the functions are cached with it — and
numba keys that cache on the caller's file: an edit of this file must change ``kernel.FPENV_DIGEST``
(a test asserts it).
"""

from __future__ import annotations

import numpy as np
from llvmlite import binding as _llvm
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

#: MXCSR's flush-to-zero (bit 15) and denormals-are-zero (bit 6)
FTZ_DAZ = np.uint32(0x8040)
#: whether this machine's kernel flushes subnormals: numba compiles for x86 (the target LLVM builds for, not
#: the OS's name for the machine — x64 Python emulated on an ARM machine compiles x86 code)
FLUSHES = _llvm.get_process_triple().split("-")[0] in {"x86_64", "i386", "i486", "i586", "i686"}


def _mxcsr_call(builder, name, slot):
    fnty = ir.FunctionType(ir.VoidType(), [ir.IntType(8).as_pointer()])
    fn = builder.module.declare_intrinsic(name, fnty=fnty)
    builder.call(fn, [builder.bitcast(slot, ir.IntType(8).as_pointer())])


@intrinsic
def _get_mxcsr(typingctx):
    """The calling thread's MXCSR (``stmxcsr``)."""
    def codegen(context, builder, sig, args):
        slot = builder.alloca(ir.IntType(32))
        _mxcsr_call(builder, "llvm.x86.sse.stmxcsr", slot)
        return builder.load(slot)
    return types.uint32(), codegen


@intrinsic
def _set_mxcsr(typingctx, value):
    """Load ``value`` into the calling thread's MXCSR (``ldmxcsr``)."""
    def codegen(context, builder, sig, args):
        slot = builder.alloca(ir.IntType(32))
        builder.store(args[0], slot)
        _mxcsr_call(builder, "llvm.x86.sse.ldmxcsr", slot)
        return context.get_dummy_value()
    return types.none(types.uint32), codegen


if FLUSHES:
    @njit(cache=True, inline="always")
    def flush_subnormals():
        """Flush subnormals to zero on the calling thread (FTZ and DAZ); returns the MXCSR to :func:`restore`."""
        old = _get_mxcsr()
        _set_mxcsr(old | FTZ_DAZ)
        return old

    @njit(cache=True, inline="always")
    def restore(old):
        """Put back the MXCSR :func:`flush_subnormals` (or :func:`mxcsr`) returned."""
        _set_mxcsr(np.uint32(old))

    @njit(cache=True)
    def mxcsr():
        """The calling thread's MXCSR (:func:`guarded`, the tests)."""
        return _get_mxcsr()
else:  # pragma: no cover - no MXCSR: the kernel keeps gradual underflow
    @njit(cache=True, inline="always")
    def flush_subnormals():
        return np.uint32(0)

    @njit(cache=True, inline="always")
    def restore(old):
        pass

    @njit(cache=True)
    def mxcsr():
        return np.uint32(0)


def guarded(fn, *args):
    """``fn(*args)`` for a compiled kernel entry that flushes (above): if it raises inside its flush (a
    MemoryError in an allocation there), the calling thread's MXCSR is put back before the error goes on."""
    old = mxcsr()
    try:
        return fn(*args)
    except BaseException:
        restore(old)
        raise
