"""The centralised safety filter inside the kernel (:mod:`cortege.simulator.filtered`) against the
numpy engine, the reference: the same run to round-off, and the filter's own record — every call's
closest pair and clearance, its counters, the dated masks — call for call, with the kernel's share
of the calls (kept at u = û by the compiled check, lists rebuilt there) and apply's share (the
working set, safe stops, list growth) both exercised."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cortege.control import AdaptiveGain, gain_matrix
from cortege.safety import Circle, SafetyFilter, Wall, compiled
from cortege.signals.noise import NoiseStream
from cortege.signals.references import Ramp
from cortege.simulator import TrackingLoop, filtered, integrate, kernel, simulate, threads
from cortege.spacing import SpacingPolicy

from ._platoons import NOISE
from .test_kernel_adaptive import _chain, _perturbed, _rel

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba (the 'fast' extra) is not installed")
#: 1: the filtered kernel on one thread; 2: on two (kernel.run_block_filtered_threaded), from any size
ON_THREADS = [1, pytest.param(2, marks=pytest.mark.skipif(not kernel.AVAILABLE or kernel.threads() < 2,
                                                          reason="needs numba with at least two threads"))]

STATS = ("calls", "rebuilds", "constraints", "closed_form", "qp_solves", "sparse_solves", "iterations", "infeasible",
         "stopped", "filtered", "far_active")


def _filter(**kw):
    base = dict(radius=0.7, acceleration=(1.0, 1.5, 1.0, 2.0), gain=2.0, skin=0.1,
                obstacles=(Circle((3.0, 0.9), 0.3), Wall((0.0, -0.9), (0.0, 1.0))))
    return SafetyFilter(**{**base, **kw})


def _threads(monkeypatch, par):
    """Filtered kernel runs on ``par`` threads whatever their size (the plan's threshold lifted), or on one."""
    if par > 1:
        monkeypatch.setattr(kernel, "PARALLEL_FROM", 1)
    return par


def _runs(loop, x0, seed=None, par=1, **kw):
    """(numpy run, its filter), (numba run, its filter, the calls apply answered, its FilteredBlocks), each
    with a fresh copy of the loop's filter and (seed) a fresh noise stream; the numba run on ``par`` threads
    (asserted: every step)."""
    out = []
    answered, blocks = [], []
    original = filtered.FilteredBlocks._apply

    def spy(self, X, sg, dt):
        answered.append(sg)
        blocks[:] = [self]
        return original(self, X, sg, dt)

    for e in ("numpy", "numba"):
        f = dataclasses.replace(loop.safety)
        noise = None if seed is None else NoiseStream(NOISE, np.random.default_rng(seed), x0.shape[:2])
        filtered.FilteredBlocks._apply = spy
        try:
            with threads.forced(par if e == "numba" else 1):
                tr = simulate(dataclasses.replace(loop, safety=f), x0, noise=noise, engine=e, **kw)
        finally:
            filtered.FilteredBlocks._apply = original
        out.append((tr, f))
    assert out[0][0].engine == "numpy" and out[1][0].engine == "numba"
    assert out[1][0].threads == {par: out[1][0].n_steps}
    return out[0], out[1] + (len(answered), blocks[0] if blocks else None)


def _agree(ref, fast):
    (a, fa), (b, fb) = ref, fast[:2]
    assert _rel(b.state, a.state) < 1e-12
    assert set(b.outputs) == set(a.outputs) >= {"u_nominal", "u_correction"}
    for name in a.outputs:
        assert _rel(b.outputs[name], a.outputs[name]) < 1e-12, name
    for name in a.counts:
        np.testing.assert_array_equal(b.counts[name], a.counts[name], err_msg=name)
    assert set(b.variation) == set(a.variation)
    for name in a.variation:
        assert _rel(b.variation[name], a.variation[name]) < 1e-12, name
    assert set(b.first_set) == set(a.first_set) == set(b.last_set) == {"filter_active", "filter_infeasible",
                                                                       "safe_stop"}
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


@pytest.mark.parametrize("par, batch", [(1, 3), pytest.param(2, 3, marks=ON_THREADS[1].marks),
                                         pytest.param(2, 1, marks=ON_THREADS[1].marks)])
def test_filtered_kernel_agrees_with_numpy_call_for_call(monkeypatch, par, batch):
    """A batch of perturbed columns squeezed between a wall and a circle, with noise: the filter acts
    (the working set, closed forms and QPs on apply's side), lists are rebuilt in the kernel, and most
    calls stay in the kernel.  On two threads: chunks of whole members (3), or one member's chain cut in
    two (1: the pairs across the cut are combined after the chunks)."""
    loop = dataclasses.replace(_chain(4, spacing=0.8), safety=_filter())
    x0 = _perturbed(loop, batch)
    ref, fast = _runs(loop, x0, seed=11, dt=0.01, t_final=6.0, par=_threads(monkeypatch, par))
    _agree(ref, fast)
    s, answered, blocks = ref[1].stats, fast[2], fast[3]
    assert s.filtered > 0 and s.closed_form + s.qp_solves > 0  # the filter acted
    assert int(ref[0].counts["filter_active"].sum()) > 0
    assert s.rebuilds > 20 and blocks.kernel_rebuilds > s.rebuilds // 2  # most lists rebuilt in the kernel
    assert answered < 0.5 * s.calls  # most calls were the kernel's
    assert blocks.kernel_calls + answered == s.calls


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


def _every_entry_to_apply(monkeypatch):
    """Every kernel entry's first check hands its call to apply (fp's LISTS slot cleared): with blocks of
    3 steps that is a NEED_FILTER at stage 0 of every block's first row, at every stage of the rows after
    a resume, at the last row, and at the final-outputs call. Returns the (row, stage, nst) answered."""
    answered = []
    sf, run, apply = filtered.FilteredBlocks._sf, filtered.FilteredBlocks._run, filtered.FilteredBlocks._apply

    def forced_sf(self, calls):
        out = sf(self, calls)
        fp = out[6].copy()
        fp[compiled.LISTS] = 0.0
        return out[:6] + (fp,) + out[7:]

    def spy_run(self, X, k0, m, nst, *a):
        self._nst = nst
        return run(self, X, k0, m, nst, *a)

    def spy_apply(self, X, sg, dt):
        answered.append((int(self.res[0]), sg, self._nst))
        return apply(self, X, sg, dt)

    monkeypatch.setattr(filtered.FilteredBlocks, "_sf", forced_sf)
    monkeypatch.setattr(filtered.FilteredBlocks, "_run", spy_run)
    monkeypatch.setattr(filtered.FilteredBlocks, "_apply", spy_apply)
    monkeypatch.setattr(integrate, "KERNEL_BLOCK_POINTS", 0)  # blocks of `block` steps, whatever the size
    return answered


@pytest.mark.parametrize("par", ON_THREADS)
@pytest.mark.parametrize("variant", ["thesis", "cacc-link", "adaptive-lp"])
def test_filtered_kernel_resumes_at_every_stage_row_and_block_edge(monkeypatch, variant, par):
    """Blocks of 3 steps and every kernel entry handed to apply at once: the resumed stages, the state
    buffer's parity after an odd row, the delay/link lines and the step's masks across re-entries all
    still give the numpy run, call for call — on one thread, and on two (one member's chain cut in two;
    leader-predecessor, a recurrence along the chain, in whole members)."""
    loop = _chain(4, spacing=0.8)
    if variant == "cacc-link":
        loop = dataclasses.replace(loop, rho=np.zeros(4), spacing=SpacingPolicy("cacc", headway=0.5, comm_delay=0.15))
    elif variant == "adaptive-lp":
        loop = dataclasses.replace(loop, spacing=SpacingPolicy("leader-predecessor", c1=0.4),
                                   adaptive=AdaptiveGain("sigma", rate=5.0, sigma=0.2, initial=0.02, theta_max=0.08))
    loop = dataclasses.replace(loop, safety=_filter())
    x0 = _perturbed(loop, 3 if par == 1 or variant == "adaptive-lp" else 1)
    answered = _every_entry_to_apply(monkeypatch)
    ref, fast = _runs(loop, x0, seed=11, dt=0.01, t_final=1.0, block=3, record_interval=0.02,
                      par=_threads(monkeypatch, par))
    _agree(ref, fast)
    assert set(ref[0].variation) == {"u"}  # compared in _agree
    assert ref[1].stats.filtered > 0  # the filter acted
    assert len(answered) == ref[1].stats.calls == 401  # every call was apply's …
    assert (0, 0, 4) in answered and (2, 3, 4) in answered and (0, 0, 1) in answered  # … block edges, final call
    assert {sg for _, sg, _ in answered} == {0, 1, 2, 3}


@pytest.mark.parametrize("first", [1, 4])
def test_a_filter_reused_for_another_robot_count(first):
    """A filter keeps its neighbour lists between runs; a run with another number of robots must not
    take the old ones (the kernel took a 1-robot list for 3 robots — no pair constraint at all — and
    failed to broadcast a 4-robot one): both engines rebuild, the filter acts, the runs agree."""
    K = gain_matrix([-2.0, -2.5])
    x_first = np.zeros((1, first, 4))
    x_first[0, :, 0] = 3.0 * np.arange(first)  # far apart: no pair acts
    x0 = np.array([[[-0.35, 0.0, 0.0, 0.5], [0.0, 0.0, 0.0, 0.0], [0.35, 0.0, np.pi, 0.5]]])  # closing at 1 m/s
    runs = []
    for engine in ("numpy", "numba"):
        f = SafetyFilter(radius=0.3, acceleration=1.0, gain=2.0, skin=1.0)
        loop = TrackingLoop(Ramp([0.0, 0.0]), K, safety=f)
        simulate(loop, x_first, dt=0.01, t_final=0.1, engine=engine)
        runs.append((simulate(loop, x0, dt=0.01, t_final=0.3, engine=engine), f))
    (a, fa), (b, fb) = runs
    assert b.engine == "numba"
    np.testing.assert_allclose(b.state, a.state, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(b.counts["filter_active"], a.counts["filter_active"])
    assert int(a.counts["filter_active"].sum()) > 0
    assert fb.stats.rebuilds == fa.stats.rebuilds and fb.stats.qp_solves == fa.stats.qp_solves


@pytest.mark.parametrize("par", ON_THREADS[1:])
def test_threaded_filtered_cacc_pair_split_at_robot_two(monkeypatch, par):
    """Two robots on two threads: the second chunk starts at robot 2, so its laws' pass starts at the
    leader (whose command is robot 2's broadcast), and the one candidate pair crosses the chunks' edge —
    combined after them.  A link delay, noise, and the pair squeezed below Dₛ + its margin: the filter
    acts, and the run is the numpy run, call for call."""
    loop = dataclasses.replace(_chain(2, spacing=0.75), rho=np.zeros(2),
                               spacing=SpacingPolicy("cacc", headway=0.5, comm_delay=0.1),
                               safety=_filter(obstacles=(), acceleration=(1.0, 1.5)))
    x0 = _perturbed(loop, 1, seed=8)
    x0[0, 1, 3] += 0.4  # the follower runs into its leader
    ref, fast = _runs(loop, x0, seed=4, dt=0.01, t_final=3.0, par=_threads(monkeypatch, par))
    _agree(ref, fast)
    assert ref[1].stats.filtered > 0 and fast[3].kernel_calls > 0
