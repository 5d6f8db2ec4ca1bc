"""The centralised safety filter inside the kernel (:mod:`cortege.simulator.filtered`) against the
numpy engine, the reference: the same run to round-off, and the filter's own record — every call's
closest pair and clearance, its counters, the dated masks — call for call, with the kernel's share
of the calls (kept at u = û by the compiled check, lists rebuilt there) and apply's share (the
working set, safe stops, list growth) both exercised."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cortege.safety import Circle, SafetyFilter, Wall
from cortege.signals.noise import NoiseStream
from cortege.simulator import filtered, kernel, simulate

from ._platoons import NOISE
from .test_kernel_adaptive import _chain, _perturbed, _rel

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba (the 'fast' extra) is not installed")

STATS = ("calls", "rebuilds", "constraints", "closed_form", "qp_solves", "sparse_solves", "iterations", "infeasible",
         "stopped", "filtered", "far_active")


def _filter(**kw):
    base = dict(radius=0.7, acceleration=(1.0, 1.5, 1.0, 2.0), gain=2.0, skin=0.1,
                obstacles=(Circle((3.0, 0.9), 0.3), Wall((0.0, -0.9), (0.0, 1.0))))
    return SafetyFilter(**{**base, **kw})


def _runs(loop, x0, seed=None, **kw):
    """(numpy run, its filter), (numba run, its filter, the calls apply answered), each with a fresh copy of
    the loop's filter and (seed) a fresh noise stream."""
    out = []
    answered = []
    original = filtered.FilteredBlocks._apply

    def spy(self, X, sg, dt):
        answered.append(sg)
        return original(self, X, sg, dt)

    for e in ("numpy", "numba"):
        f = dataclasses.replace(loop.safety)
        noise = None if seed is None else NoiseStream(NOISE, np.random.default_rng(seed), x0.shape[:2])
        filtered.FilteredBlocks._apply = spy
        try:
            tr = simulate(dataclasses.replace(loop, safety=f), x0, noise=noise, engine=e, **kw)
        finally:
            filtered.FilteredBlocks._apply = original
        out.append((tr, f))
    assert out[0][0].engine == "numpy" and out[1][0].engine == "numba"
    return out[0], out[1] + (len(answered),)


def _agree(ref, fast):
    (a, fa), (b, fb, _) = ref, fast
    assert _rel(b.state, a.state) < 1e-12
    assert set(b.outputs) == set(a.outputs) >= {"u_nominal", "u_correction"}
    for name in a.outputs:
        assert _rel(b.outputs[name], a.outputs[name]) < 1e-12, name
    for name in a.counts:
        np.testing.assert_array_equal(b.counts[name], a.counts[name], err_msg=name)
    for name in ("filter_active", "filter_infeasible", "safe_stop"):
        np.testing.assert_array_equal(b.first_set[name], a.first_set[name], err_msg=name)
        np.testing.assert_array_equal(b.last_set[name], a.last_set[name], err_msg=name)
    sa, sb = fa.stats, fb.stats
    for name in STATS:
        assert getattr(sb, name) == getattr(sa, name), name
    assert sa.calls == 4 * a.n_steps + 1 == len(sb.wall_times)
    np.testing.assert_allclose(sb.call_gaps, sa.call_gaps, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(sb.call_clearances, sa.call_clearances, rtol=1e-12, atol=1e-13)
    assert sb.min_pair_gap == pytest.approx(sa.min_pair_gap, rel=1e-12, abs=1e-13)
    assert sb.min_clearance == pytest.approx(sa.min_clearance, rel=1e-12, abs=1e-13)


def test_filtered_kernel_agrees_with_numpy_call_for_call():
    """A batch of perturbed columns squeezed between a wall and a circle, with noise: the filter acts
    (the working set, closed forms and QPs on apply's side), lists are rebuilt in the kernel, and most
    calls stay in the kernel."""
    loop = dataclasses.replace(_chain(4, spacing=0.8), safety=_filter())
    x0 = _perturbed(loop, 3)
    ref, fast = _runs(loop, x0, seed=11, dt=0.01, t_final=6.0)
    _agree(ref, fast)
    s, answered = ref[1].stats, fast[2]
    assert s.filtered > 0 and s.closed_form + s.qp_solves > 0  # the filter acted
    assert int(ref[0].counts["filter_active"].sum()) > 0
    assert s.rebuilds > 20  # the kernel rebuilt lists (apply answered fewer calls than there were rebuilds)
    assert answered < s.rebuilds
    assert answered < 0.5 * s.calls  # most calls were the kernel's


def test_filtered_kernel_with_a_growing_cutoff_and_lists_that_outgrow_their_room(monkeypatch):
    """cutoff = None grows with the speeds (apply's part); with room for one pair per member, every
    rebuild in the kernel overflows and is handed to apply, which rebuilds and the arrays grow."""
    monkeypatch.setattr(filtered, "MIN_CAPACITY", 1)
    loop = dataclasses.replace(_chain(5, spacing=0.9), safety=_filter(acceleration=1.0, cutoff=None, obstacles=()))
    x0 = _perturbed(loop, 2, seed=3)
    ref, fast = _runs(loop, x0, dt=0.01, t_final=3.0)
    _agree(ref, fast)
    assert ref[1].stats.rebuilds > 0


def test_numba_engine_refuses_the_decentralised_filter():
    loop = dataclasses.replace(_chain(3), safety=_filter(mode="decentralised"))
    assert not kernel.supports(loop)
    with pytest.raises(ValueError, match="a centralised one"):
        simulate(loop, _perturbed(loop, 1), dt=0.01, t_final=0.1, engine="numba")


def test_the_kernel_names_the_compiled_check_it_was_written_against():
    """numba caches kernel.py's functions keyed on kernel.py alone, the check's machine code inside
    them: an edit of safety/compiled.py that left kernel.py untouched would keep running the old
    check from the cache.  Editing compiled.py means updating kernel.COMPILED_DIGEST."""
    import hashlib
    from pathlib import Path

    from cortege.safety import compiled

    digest = hashlib.sha256(Path(compiled.__file__).read_bytes()).hexdigest()[:16]
    assert kernel.COMPILED_DIGEST == digest, (
        f"safety/compiled.py changed: set COMPILED_DIGEST = {digest!r} in simulator/kernel.py (so that numba's "
        "cache of the kernel, keyed on kernel.py, is rebuilt with the new check)")
