"""The safety-filtered kernel on threads (:func:`cortege.simulator.kernel.run_block_filtered_threaded`: per RK4
stage the laws' pass and :func:`cortege.safety.compiled.check_chunk` in one parallel region, ``check_combine``
serially, the robots' pass in another) against the same kernel on one thread, bit for bit — every recorded
state and output, count, variation, dated mask, the filter's counters and per-call series, which calls
``SafetyFilter.apply`` answered (row and stage) and each block's status — and against the numpy engine to
1e-12 (test_kernel_filter._agree).

The chunkings: 2 chunks (whole members, or one member's chain cut in two) and 4 chunks of points, which put
a chunk edge inside a member, chunks holding the end of one member and the start of the next, an empty
chunk (3 points) and, for CACC, chunks starting at robot 2 (their laws' pass starts at the leader).  Four
chunks run on the pool's threads however many there are (``prange`` over the chunks), so they need no
4-core machine.  Also: the statuses that end a run (divergence, a delay read too far back) on the same step
as one thread, a run whose thread plan mixes one-thread and threaded blocks, and the chunked check itself
on random configurations and random chunk edges."""

from __future__ import annotations

import dataclasses
import inspect
import math

import numpy as np
import pytest

from cortege.control import Saturation, gain_matrix
from cortege.errors import SimulationDiverged
from cortege.safety import Circle, Wall, compiled
from cortege.signals.delay import SinusoidalDelay
from cortege.signals.noise import NoiseStream
from cortege.signals.references import Ramp, Team
from cortege.simulator import TrackingLoop, filtered, integrate, kernel, simulate, threads
from cortege.simulator.history import TOO_FAR
from cortege.simulator.threads import PROBE_STEPS, ThreadPlan
from cortege.spacing import SpacingPolicy

from ._platoons import NOISE
from .test_kernel_adaptive import _chain, _perturbed
from .test_kernel_filter import STATS, _agree, _filter

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba (the 'fast' extra) is not installed")


def _accelerations(n):
    return tuple(1.0 + 0.25 * (i % 3) for i in range(n))


def _chunks(monkeypatch, par):
    """Runs under ``threads.forced(par)`` get ``par`` chunks whatever their size and the machine's cores."""
    monkeypatch.setattr(kernel, "PARALLEL_FROM", 1)
    most = kernel.threads()
    monkeypatch.setattr(kernel, "threads", lambda: max(most, par))


def _run(loop, x0, engine, par=1, seed=None, **kw):
    """One simulation with a fresh copy of the loop's filter and (seed) a fresh noise stream, on ``par`` chunks:
    its trajectory (None if it raised), the filter, the (row, stage) of every call apply answered, each block's
    (k0, steps, chunks, status, step) and the error raised."""
    f = dataclasses.replace(loop.safety)
    noise = None if seed is None else NoiseStream(NOISE, np.random.default_rng(seed), x0.shape[:2])
    answered, blocks = [], []
    apply, run_block = filtered.FilteredBlocks._apply, filtered.FilteredBlocks.run_block

    def spy_apply(self, X, sg, dt):
        answered.append((int(self.res[0]), sg))
        return apply(self, X, sg, dt)

    def spy_block(self, *a):
        run_block(self, *a)
        arg = inspect.signature(run_block).bind(self, *a).arguments
        status = arg["status"]
        blocks.append((int(arg["k0"]), int(arg["m"]), int(arg.get("par", 1)), int(status[0]), int(status[1])))

    filtered.FilteredBlocks._apply, filtered.FilteredBlocks.run_block = spy_apply, spy_block
    tr, error = None, None
    try:
        with threads.forced(par):
            tr = simulate(dataclasses.replace(loop, safety=f), x0, noise=noise, engine=engine, **kw)
    except (ValueError, SimulationDiverged) as e:  # a delay read too far back; divergence
        error = e
    finally:
        filtered.FilteredBlocks._apply, filtered.FilteredBlocks.run_block = apply, run_block
    return dict(tr=tr, f=f, answered=answered, blocks=blocks, error=error)


def _assert_bitwise(one, many):
    """The threaded run is the one-thread run, bit for bit."""
    assert [b[:2] + b[3:] for b in many["blocks"]] == [b[:2] + b[3:] for b in one["blocks"]]
    assert many["answered"] == one["answered"]
    assert repr(many["error"]) == repr(one["error"])
    if one["error"] is not None:
        return
    a, b = one["tr"], many["tr"]
    np.testing.assert_array_equal(b.state, a.state)
    assert set(b.outputs) == set(a.outputs)
    for name in a.outputs:
        np.testing.assert_array_equal(b.outputs[name], a.outputs[name], err_msg=name)
    for got, want in ((b.counts, a.counts), (b.variation, a.variation), (b.first_set, a.first_set),
                      (b.last_set, a.last_set)):
        assert set(got) == set(want)
        for name in want:
            np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    sa, sb = one["f"].stats, many["f"].stats
    for name in STATS:
        assert getattr(sb, name) == getattr(sa, name), name
    assert sb.call_gaps == sa.call_gaps and sb.call_clearances == sa.call_clearances
    assert (sb.min_pair_gap, sb.min_clearance) == (sa.min_pair_gap, sa.min_clearance)


def _compare(monkeypatch, loop, x0, chunkings=(2, 4), **kw):
    """The runs on one thread and on each chunking, asserted bitwise equal, and the numpy run, asserted to agree
    to 1e-12 call for call; returns (numpy run, one-thread run)."""
    one = _run(loop, x0, "numba", 1, **kw)
    assert {b[2] for b in one["blocks"]} == {1}
    for par in chunkings:
        _chunks(monkeypatch, par)
        many = _run(loop, x0, "numba", par, **kw)
        assert {b[2] for b in many["blocks"]} == {par}, "the threaded kernel ran every block"
        _assert_bitwise(one, many)
    ref = _run(loop, x0, "numpy", 1, **kw)
    if one["error"] is None:
        assert ref["error"] is None
        _agree((ref["tr"], ref["f"]), (one["tr"], one["f"]))
    return ref, one


def _team(n=5, closing=0.1):
    """n trackers side by side 1 m apart, each with its own ramp, drifting towards the one below at ``closing``
    m/s per row: the pairs close in and the filter acts on some calls; tight saturation."""
    refs = [Ramp([0.5, -closing * i], [0.0, 1.0 * i]) for i in range(n)]
    safety = _filter(radius=0.7, acceleration=_accelerations(n),
                     obstacles=(Circle((1.2, 4.6), 0.3), Wall((0.0, -0.5), (0.0, 1.0))))
    loop = TrackingLoop(Team(refs), gain_matrix([-2.0, -2.5]), saturation=Saturation(u_max=0.6, a_max=0.4,
                                                                                    omega_max=0.6), safety=safety)
    x0 = np.zeros((1, n, 4))
    for i, r in enumerate(refs):
        pos, vel, _ = r.evaluate(0.0)
        x0[0, i, :2] = pos + 0.05 * np.random.default_rng(i).normal(size=2)
        x0[0, i, 2], x0[0, i, 3] = math.atan2(vel[1], vel[0]), math.hypot(*vel)
    return loop, x0


def test_a_team_of_trackers_cut_mid_member(monkeypatch):
    """One member of 5 trackers (no predecessor: each tracks its own reference), noise, every saturation
    binding, a circle and a wall: 2 chunks (robots 0–1, 2–4) and 4 (0, 1, 2, 3–4), the pairs across each edge
    evaluated after the chunks."""
    loop, x0 = _team()
    ref, one = _compare(monkeypatch, loop, x0, seed=2, dt=0.01, t_final=3.0)
    s, tr = ref["f"].stats, ref["tr"]
    assert s.filtered > 0 and int(tr.counts["filter_active"].sum()) > 0  # the filter acted …
    assert 0 < len(one["answered"]) < 0.5 * s.calls  # … on apply's side, while most calls stayed in the kernel
    assert all(int(tr.counts[k].sum()) > 0 for k in ("u_max", "a_max", "omega_max"))


@pytest.mark.parametrize("batch, n", [(1, 5), (2, 3)])
def test_a_platoon_with_delay_noise_and_saturation_on_short_blocks(monkeypatch, batch, n):
    """The thesis's platoon with a time-varying delay, noise, saturation and records every 3 steps, in blocks of 7
    steps (odd rows: the state buffers' parity).  (1, 5): a chain cut at robot 3 (2 chunks) or at 1, 2, 3
    (4 chunks: the predecessor of each chunk's first robot evaluated there).  (2, 3): whole members (2 chunks)
    or chunks of 1, 2, 1, 2 points across the members' edge."""
    loop = dataclasses.replace(_chain(n, spacing=0.8), saturation=Saturation(u_max=0.4, omega_max=0.8),
                               safety=_filter(acceleration=_accelerations(n)))
    x0 = _perturbed(loop, batch)
    ref, one = _compare(monkeypatch, loop, x0, seed=11, dt=0.01, t_final=1.5, record_interval=0.03, block=7,
                        delay=SinusoidalDelay(0.15, 0.1, 2.0))
    s = ref["f"].stats
    assert s.filtered > 0 and 0 < len(one["answered"]) < s.calls and s.rebuilds > 0
    assert int(ref["tr"].counts["u_max"].sum()) > 0


def test_every_third_entry_handed_to_apply(monkeypatch):
    """Every third kernel entry's first check is apply's (fp's LISTS slot cleared): NEED_FILTER at every stage,
    at rows inside a block and at its edges, resumed on 4 chunks as on one thread."""
    sf = filtered.FilteredBlocks._sf
    entries = [0]

    def every_third(self, calls):
        out = sf(self, calls)
        if calls > 1:  # a block's entry (calls == 1: integrate.compiled_as asking the types)
            entries[0] += 1
            if entries[0] % 3 == 0:
                fp = out[6].copy()
                fp[compiled.LISTS] = 0.0
                out = out[:6] + (fp,) + out[7:]
        return out

    monkeypatch.setattr(filtered.FilteredBlocks, "_sf", every_third)
    monkeypatch.setattr(integrate, "KERNEL_BLOCK_POINTS", 0)  # blocks of `block` steps
    loop = dataclasses.replace(_chain(5, spacing=0.8), safety=_filter(acceleration=_accelerations(5)))
    x0 = _perturbed(loop, 1)
    runs = []
    for par in (1, 4):
        entries[0] = 0
        _chunks(monkeypatch, par)
        runs.append(_run(loop, x0, "numba", par, seed=11, dt=0.01, t_final=0.6, block=5, record_interval=0.02))
    _assert_bitwise(*runs)
    entries[0] = 0
    ref = _run(loop, x0, "numpy", 1, seed=11, dt=0.01, t_final=0.6, block=5, record_interval=0.02)
    _agree((ref["tr"], ref["f"]), (runs[0]["tr"], runs[0]["f"]))
    answered = runs[1]["answered"]
    assert {sg for _, sg in answered} == {0, 1, 2, 3} and 0 < len(answered) < ref["f"].stats.calls
    assert {row for row, _ in answered} == {0, 1, 2, 3, 4}  # a block's first row (its edge) and every row after


@pytest.mark.parametrize("n", [3, 5])
def test_cacc_with_a_link_delay_split_at_robot_two(monkeypatch, n):
    """CACC with a link delay, one member: with 3 robots the second of 2 chunks starts at robot 2 (its laws' pass
    starts at the leader, whose command is robot 2's broadcast); with 5 robots on 4 chunks (0, 1, 2, 3–4) chunk
    1 does, and chunks 2 and 3 evaluate their predecessor's filter state for its broadcast themselves."""
    loop = dataclasses.replace(_chain(n, spacing=0.8), rho=np.zeros(n),
                               spacing=SpacingPolicy("cacc", headway=0.5, comm_delay=0.15),
                               safety=_filter(acceleration=_accelerations(n)))
    x0 = _perturbed(loop, 1)
    ref, one = _compare(monkeypatch, loop, x0, chunkings=(2,) if n == 3 else (4,), seed=4, dt=0.01, t_final=1.5)
    s = ref["f"].stats
    assert s.filtered > 0 and 0 < len(one["answered"]) < s.calls


@dataclasses.dataclass(frozen=True)
class _JumpDelay:
    """τ = 0.02 s, and for batch member ``who`` 0.3 s from ``t_jump`` on: further back than h = 0.05 s holds."""

    t_jump: float
    who: int
    batch: int
    h: float = 0.05

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        out = np.full(t.shape + (self.batch,), 0.02)
        out[..., self.who] = np.where(t >= self.t_jump, 0.3, 0.02)
        return out


def _fast_platoon(n, batch):
    """A platoon on a 3 m/s ramp (it passes the divergence bound 4 after ~1.3 s), its last member 0.5 m ahead."""
    loop = dataclasses.replace(_chain(n, spacing=0.8, reference=Ramp([3.0, 0.0])),
                               safety=_filter(acceleration=_accelerations(n), obstacles=()))
    x0 = _perturbed(loop, batch)
    x0[-1, :, 0] += 0.5
    return loop, x0


@pytest.mark.parametrize("batch, n", [(1, 4), (2, 3)])
def test_divergence_on_threads_is_reported_at_one_threads_step(monkeypatch, batch, n):
    """The last member passes the bound first (the last chunk's robots): the same step and message on one
    thread, 2 and 4 chunks, and the same time as the numpy engine."""
    loop, x0 = _fast_platoon(n, batch)
    ref, one = _compare(monkeypatch, loop, x0, seed=11, dt=0.01, t_final=2.0, divergence_bound=4.0)
    assert isinstance(one["error"], SimulationDiverged) and isinstance(ref["error"], SimulationDiverged)
    status, step = one["blocks"][-1][3:]
    assert status == kernel.DIVERGED and 100 < step < 200 and one["f"].stats.filtered > 0
    assert f"t = {step * 0.01:g} s" in str(one["error"]) and f"t = {step * 0.01:g} s" in str(ref["error"])


@pytest.mark.parametrize("who", [0, 1])
def test_a_delay_read_too_far_back_on_threads(monkeypatch, who):
    """Member ``who``'s delay jumps past the line's bound at t = 1.00 + 0.02·who s: DELAY_TOO_FAR at that step
    whichever chunk holds the member, as on one thread; numpy raises the same error."""
    loop, x0 = _fast_platoon(3, 2)
    ref, one = _compare(monkeypatch, loop, x0, dt=0.01, t_final=1.5, delay=_JumpDelay(1.0 + 0.02 * who, who, 2))
    assert str(one["error"]) == str(ref["error"]) == TOO_FAR and one["f"].stats.filtered > 0
    assert one["blocks"][-1][3:] == (kernel.DELAY_TOO_FAR, 100 + 2 * who)


@pytest.mark.skipif(not kernel.AVAILABLE or kernel.threads() < 2, reason="needs numba with at least two threads")
def test_a_thread_plan_mixing_one_thread_and_threaded_blocks(monkeypatch):
    """Without forcing, a fresh plan probes the threaded kernel and one thread: the run has blocks of both and is
    the one-thread run bit for bit.  A block whose kernel was compiled or loaded during the run is not timed (its
    probe is repeated); ``Trajectory.threads`` counts every step once."""
    loop, x0 = _team()
    one = _run(loop, x0, "numba", 1, seed=2, dt=0.01, t_final=3.0)
    monkeypatch.setattr(kernel, "PARALLEL_FROM", 1)
    monkeypatch.setattr(threads, "_PLANS", {})
    records, loaded = [], []
    record, is_loaded = ThreadPlan.record, kernel.is_loaded

    def spy_record(self, par, steps, seconds, timed=True):
        records.append((par, steps, timed))
        return record(self, par, steps, seconds, timed)

    def spy_loaded(dispatcher, sig):
        loaded.append((dispatcher, is_loaded(dispatcher, sig)))
        return loaded[-1][1]

    monkeypatch.setattr(ThreadPlan, "record", spy_record)
    monkeypatch.setattr(kernel, "is_loaded", spy_loaded)
    f = dataclasses.replace(loop.safety)
    tr = simulate(dataclasses.replace(loop, safety=f), x0, dt=0.01, t_final=3.0, engine="numba",
                  noise=NoiseStream(NOISE, np.random.default_rng(2), x0.shape[:2]))
    np.testing.assert_array_equal(tr.state, one["tr"].state)
    for name in tr.outputs:
        np.testing.assert_array_equal(tr.outputs[name], one["tr"].outputs[name], err_msg=name)
    assert f.stats.call_gaps == one["f"].stats.call_gaps
    most = kernel.plan_threads(1, 5, kernel.threads())
    assert set(tr.threads) == {1, most} and sum(tr.threads.values()) == tr.n_steps == 300
    assert {p: sum(m for q, m, _ in records if q == p) for p in tr.threads} == tr.threads
    assert [d.__name__ for d, _ in loaded] == ["run_block_filtered_threaded", "run_block_filtered"]  # probe order
    for (dispatcher, was_loaded), par in zip(loaded, (most, 1)):
        first = next(k for k, r in enumerate(records) if r[0] == par)
        assert records[first][2] == was_loaded  # a block that compiled or loaded its kernel is not a measurement
        if not was_loaded:
            assert records[first + 1][:2] == (par, PROBE_STEPS)  # … and its probe is repeated


# --------------------------------------------------------------------------- the chunked check itself
def _random_case(rng):
    """A random call of the check as the kernel makes it: B members of n robots (a lattice of pitch 0.75 for some,
    exact equal distances), speeds and nominal u calm or not, two robots on one spot or a robot on a circle's
    centre now and then, candidate lists built (build_pairs) at a reference displaced by up to a few skins —
    rebuilds in the call, some overflowing a small capacity —, a non-finite value, lists missing, the grown
    cutoff test."""
    B, n = int(rng.integers(1, 5)), int(rng.integers(1, 10))
    Ds, skin = float(rng.choice([0.3, 0.5, 0.7])), float(rng.choice([0.0, 0.1, 0.4]))
    cut = float(rng.choice([1.0, 3.0]))
    P = np.full((B, n, 6), np.nan)  # slots 4, 5 (CACC's) never read
    if rng.random() < 0.3:
        for b in range(B):
            cells = rng.choice(16, n, replace=False)
            P[b, :, 0], P[b, :, 1] = (cells % 4) * 0.75, (cells // 4) * 0.75
    else:
        P[..., :2] = rng.uniform(-1, 1, size=(B, n, 2)) * float(rng.choice([1.5, 4.0, 12.0]))
    calm = rng.random() < 0.6
    P[..., 2:4] = rng.normal(size=(B, n, 2)) * (0.05 if calm else 1.0)
    U = rng.normal(size=(B, n, 2)) * (0.03 if calm else 2.0)
    if rng.random() < 0.1 and n >= 2:
        b, i, j = rng.integers(B), *rng.choice(n, 2, replace=False)
        P[b, j, :2] = P[b, i, :2]
    Q = P.reshape(B * n, 6)
    centers = rng.uniform(-3, 3, size=(int(rng.integers(0, 3)), 2))
    radii = rng.uniform(0.1, 0.5, size=len(centers))
    if len(centers) and rng.random() < 0.1:
        centers[0] = Q[rng.integers(B * n), :2]
    W = int(rng.integers(0, 3))
    wpts, wnorm = rng.uniform(-3, 3, size=(W, 2)), rng.normal(size=(W, 2))
    ref = Q[:, :2] + rng.normal(size=(B * n, 2)) * float(rng.choice([0.0, 0.05, 0.5])) * max(skin, 0.05)
    cap = int(rng.choice([1, 3, 64]))
    ci, cj, seg = np.zeros(B * cap, dtype=np.int64), np.zeros(B * cap, dtype=np.int64), np.zeros(B, dtype=np.int64)
    for b in range(B):
        seg[b] = max(compiled.build_pairs(np.ascontiguousarray(ref), b * n, n, cut + skin, ci, cj, b * cap, cap), 0)
    if rng.random() < 0.05:
        P[rng.integers(B), rng.integers(n), rng.integers(4)] = rng.choice([np.nan, np.inf])
    acc = rng.choice([1.0, 1.5, 2.0], size=B * n)
    fp = np.array([Ds, 2.0, cut, skin, float(rng.random() < 0.1), acc.min(), 0.5 * Ds, acc.max(),
                   0.0 if rng.random() < 0.05 else 1.0])
    return P, np.ascontiguousarray(U), acc, fp, ci, cj, seg, ref, centers, radii, wpts, wnorm


def _overflows(P, fp, ref, cap):
    """Whether a member of finite state P that check must rebuild (moved more than skin/2) has more candidate
    pairs than ``cap`` (build_pairs returns −1: the call is apply's)."""
    B, n = P.shape[:2]
    Q = np.ascontiguousarray(P.reshape(B * n, 6))
    if not (np.isfinite(Q[:, :4]).all() and fp[compiled.LISTS]):
        return False
    moved = ((Q[:, :2] - ref) ** 2).sum(axis=1).reshape(B, n).max(axis=1)
    room = np.zeros(cap, dtype=np.int64)
    return any(compiled.build_pairs(Q, b * n, n, fp[compiled.CUTOFF] + fp[compiled.SKIN], room, room.copy(), 0,
                                    cap) == -1 for b in range(B) if moved[b] > 0.25 * fp[compiled.SKIN] ** 2)


def _chunk_edges(rng, B, n):
    """The kernel's chunkings on 2 … 6 chunks (of points; of whole members when there are enough), and three
    chunkings at random edges (empty chunks included)."""
    total = B * n
    out = [[(total * c // p, total * (c + 1) // p) for c in range(p)] for p in range(2, 7)]
    out += [[(n * (B * c // p), n * (B * (c + 1) // p)) for c in range(p)] for p in range(2, B + 1)]
    for _ in range(3):
        edges = [0, *np.sort(rng.integers(0, total + 1, size=int(rng.integers(1, 6)))).tolist(), total]
        out.append(list(zip(edges[:-1], edges[1:])))
    return out


def test_the_chunked_check_is_check_on_random_calls_and_random_chunk_edges():
    """check_chunk on each chunk then check_combine: check's verdict, record and rebuilt lists bit for bit, on
    1500 random calls × ~12 chunkings; the calls cover kept ones with pairs across chunk edges, kept ones after
    a rebuild in the call, and every reason for handing the call to apply."""
    rng = np.random.default_rng(8)
    seen = dict(kept=0, kept_deferred=0, kept_rebuilt=0, handed=0, overflow=0)
    for t in range(1500):
        P, U, acc, fp, ci, cj, seg, ref, centers, radii, wpts, wnorm = _random_case(rng)
        B, n = P.shape[:2]
        lists = (ci, cj, seg, np.zeros(B, dtype=np.int64), ref)
        outs = (np.full(3, -9.0), np.full(3, -9.0), np.full(3, -9, dtype=np.int64))
        serial = [a.copy() for a in lists + outs]
        ok = compiled.check(P, U, acc, fp, *serial[:5], centers, radii, wpts, wnorm, *serial[5:], 1)
        seen["kept" if ok else "handed"] += 1
        seen["kept_rebuilt"] += bool(ok and serial[3].any())
        seen["overflow"] += bool(not ok and _overflows(P, fp, ref, len(ci) // B))
        for edges in _chunk_edges(rng, B, n):
            mine = [a.copy() for a in lists + outs]
            par = len(edges)
            parts = np.full((par, compiled.PART_SLOTS), np.nan)
            moved_c = np.full((par, B), np.nan)
            deferred = np.full(len(ci), -1, dtype=np.int64)
            for c, (lo, hi) in enumerate(edges):
                compiled.check_chunk(P, U, acc, fp, mine[0], mine[1], mine[2], mine[4], centers, radii, wpts, wnorm,
                                     lo, hi, c, parts, moved_c, deferred)
            got = compiled.check_combine(P, U, acc, fp, *mine[:5], centers, radii, wpts, wnorm, *mine[5:], 1, parts,
                                         moved_c, deferred, par)
            assert bool(got) == bool(ok), (t, edges)
            for x, y in zip(mine, serial):
                np.testing.assert_array_equal(x, y, err_msg=f"case {t}, chunks {edges}")
            seen["kept_deferred"] += bool(ok and parts[:, compiled.PART_NDEFER].sum() > 0)
    assert seen["kept"] > 200 and seen["kept_deferred"] > 400 and seen["kept_rebuilt"] > 50, seen
    assert seen["handed"] > 1000 and seen["overflow"] > 100, seen
