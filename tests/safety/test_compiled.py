"""The compiled safety-filter check (cortege.safety.compiled) against its references.

- :func:`compiled.build_pairs` must return exactly :func:`cortege.safety.neighbours.pairs_within`
  (the same pairs, i < j, sorted by (i, j), the predicate Δx² + Δy² < reach²), shifted by ``base`` and
  written at ``off``.
- :func:`compiled.check` must return True only when ``SafetyFilter.apply`` (centralised) returns
  û unchanged with no mask set, and then record that call's closest pair, obstacle clearance and
  constraint count.  Every case here mirrors a real call the way :mod:`cortege.simulator.filtered`
  sets one up: ``apply`` on a first state builds the filter's neighbour lists, the kernel's arrays
  are packed from them as ``FilteredBlocks._sync`` packs them, and ``check`` on a second state is
  compared with what a deep copy of the filter returns from ``apply`` on that state.

The property test is seeded; the cases it draws put pairs inside Dₛ, near the cutoff + skin, with
and without obstacles, and tune some nominal u to sit a given multiple of the working set's
tolerance (``VIOLATION_RTOL·(max|b| + max aᵢ)``) from a barrier condition, so the check is
exercised at its decision boundary, not only far from it.  Random cases rarely come near the
root-free bound's own boundary (a constant 1.5 instead of its 2 passes them all), so a second test
sweeps the configurations where that bound is tight, against the closed form of the barrier there:
it fails for any constant below 1.98.  Two tests record discrepancies this file found and that are
fixed: a pair missed at a cell boundary (cells were exactly ``reach`` wide), and √(Δx² + Δy²) one ulp
from np.hypot near r = Dₛ, where that moves b by more than the tolerance.
"""

import copy
import math

import numpy as np
import pytest

pytest.importorskip("numba")

from cortege.model import planar_velocity, state_from_planar  # noqa: E402
from cortege.safety import Circle, SafetyFilter, Wall  # noqa: E402
from cortege.safety import compiled  # noqa: E402
from cortege.safety.barriers import circle_barrier, pair_barrier, wall_barrier  # noqa: E402
from cortege.safety.filter import GOLDEN_ANGLE, VIOLATION_RTOL  # noqa: E402
from cortege.safety.neighbours import pairs_brute, pairs_within  # noqa: E402
from cortege.safety.obstacles import circle_gaps, pack, wall_gaps  # noqa: E402

#: FilteredBlocks' least room per batch member in the candidate arrays
MIN_CAPACITY = 64


# ---------------------------------------------------------------------------------------------- helpers
def build(Q, reach, base=0, n=None, off=0, cap=None, size=None):
    """build_pairs on Q (m, 2): (count, out_i, out_j) with the output arrays pre-filled with −7."""
    n = len(Q) - base if n is None else n
    cap = max(n * (n - 1) // 2, 1) if cap is None else cap
    size = off + cap if size is None else size
    out_i = np.full(size, -7, dtype=np.int64)
    out_j = np.full(size, -7, dtype=np.int64)
    got = compiled.build_pairs(np.ascontiguousarray(Q, dtype=float), base, n, float(reach), out_i, out_j, off, cap)
    return got, out_i, out_j


def assert_pairs_within(Q, reach, base=0, n=None, off=0):
    """build_pairs of rows base … base + n − 1 equals pairs_within (and pairs_brute) of those rows."""
    n = len(Q) - base if n is None else n
    got, oi, oj = build(Q, reach, base, n, off)
    ri, rj = pairs_within(Q[base:base + n], reach)
    bi, bj = pairs_brute(Q[base:base + n], reach)
    np.testing.assert_array_equal(ri, bi)  # the two references agree first
    np.testing.assert_array_equal(rj, bj)
    assert got == len(ri), (got, len(ri), reach)
    np.testing.assert_array_equal(oi[off:off + got], ri + base)
    np.testing.assert_array_equal(oj[off:off + got], rj + base)
    assert np.all(oi[:off] == -7) and np.all(oi[off + got:] == -7)  # nothing outside the segment written
    assert np.all(oj[:off] == -7) and np.all(oj[off + got:] == -7)
    return got


def stage_state(X):
    """The kernel's stage array PP[sg] for the unicycle states X (B, n, ≥ 4): (x, y, v cos θ, v sin θ)
    and two further columns (the kernel's CACC slots; NaN here: check must not read them)."""
    B, n = X.shape[:2]
    P = np.full((B, n, 6), np.nan)
    P[..., :2] = X[..., :2]
    with np.errstate(invalid="ignore"):  # the non-finite cases
        P[..., 2:4] = planar_velocity(X[..., :4])
    return P


def kernel_lists(f, B, n, cap=None):
    """``(ci, cj, seg, rebuilt, ref)`` from the filter's neighbour lists, as FilteredBlocks._sync packs them."""
    lists = f._cache.lists
    assert len(lists) == B and all(nl._reference is not None for nl in lists)
    if cap is None:
        cap = max(MIN_CAPACITY, 2 * max(len(nl._i) for nl in lists))
    ci = np.zeros(B * cap, dtype=np.int64)
    cj = np.zeros(B * cap, dtype=np.int64)
    seg = np.zeros(B, dtype=np.int64)
    ref = np.full((B * n, 2), np.inf)
    for k, nl in enumerate(lists):
        m = len(nl._i)
        ci[k * cap:k * cap + m] = nl._i + k * n
        cj[k * cap:k * cap + m] = nl._j + k * n
        seg[k] = m
        ref[k * n:(k + 1) * n] = nl._reference
    return ci, cj, seg, np.zeros(B, dtype=np.int64), ref


def obstacle_arrays(f):
    a = pack(f.obstacles)
    return (np.ascontiguousarray(a.centers, dtype=float).reshape(-1, 2), np.ascontiguousarray(a.radii, dtype=float),
            np.ascontiguousarray(a.points, dtype=float).reshape(-1, 2),
            np.ascontiguousarray(a.normals, dtype=float).reshape(-1, 2))


class Kernel:
    """The kernel's view of filter f after its last apply: fp, acc, the candidate lists, the obstacles."""

    def __init__(self, f, B, n, cap=None, lists_flag=True):
        self.B, self.n = B, n
        self.acc = np.ascontiguousarray(f._cache.tiled, dtype=float)
        self.fp = compiled.parameters(f, f.effective_cutoff, self.acc, lists_flag)
        self.ci, self.cj, self.seg, self.rebuilt, self.ref = kernel_lists(f, B, n, cap)
        self.cap = len(self.ci) // B
        self.obstacles = obstacle_arrays(f)
        self.gap = np.full(3, -99.0)
        self.clear = np.full(3, -99.0)
        self.count = np.full(3, -99, dtype=np.int64)

    def _mutable(self):
        return [a.copy() for a in (self.ci, self.cj, self.seg, self.rebuilt, self.ref, self.gap, self.clear, self.count)]

    def check(self, X, U, k=1):
        """compiled.check's verdict — and the chunked check's (check_chunk per chunk, check_combine) from the same
        arrays on 2, 3 and 7 chunks of points and 2 of whole members, asserted identical: the verdict, the
        record and the lists it rebuilt, bit for bit."""
        P, U = stage_state(X), np.ascontiguousarray(U, dtype=float)
        before = self._mutable()
        ok = compiled.check(P, U, self.acc, self.fp, self.ci, self.cj, self.seg, self.rebuilt, self.ref, *self.obstacles,
                            self.gap, self.clear, self.count, k)
        after = self._mutable()
        total = self.B * self.n
        for par, whole in ((2, False), (3, False), (2, True), (7, False)):  # 7: chunks of one robot or none
            if whole and self.B < par:
                continue
            ci, cj, seg, rebuilt, ref, gap, clear, count = [a.copy() for a in before]
            parts = np.full((par, compiled.PART_SLOTS), np.nan)
            moved = np.full((par, self.B), np.nan)
            deferred = np.full(len(ci), -1, dtype=np.int64)
            for c in range(par):  # as the threaded kernel's chunks (kernel._filtered_parts)
                lo, hi = ((self.n * (self.B * c // par), self.n * (self.B * (c + 1) // par)) if whole
                          else (total * c // par, total * (c + 1) // par))
                compiled.check_chunk(P, U, self.acc, self.fp, ci, cj, seg, ref, *self.obstacles, lo, hi, c, parts,
                                     moved, deferred)
            got = compiled.check_combine(P, U, self.acc, self.fp, ci, cj, seg, rebuilt, ref, *self.obstacles, gap,
                                         clear, count, k, parts, moved, deferred, par)
            assert bool(got) == bool(ok), f"the chunked check on {par} chunks says {got}, check {ok}"
            for mine, theirs in zip((ci, cj, seg, rebuilt, ref, gap, clear, count), after):
                np.testing.assert_array_equal(mine, theirs)
        return bool(ok)

    def member_list(self, b):
        s = slice(b * self.cap, b * self.cap + int(self.seg[b]))
        return self.ci[s] - b * self.n, self.cj[s] - b * self.n


class Reference:
    """What ``apply`` on a deep copy of f does with (X, U): u, the step's masks, the call's record, the lists."""

    def __init__(self, f, X, U):
        g = copy.deepcopy(f)
        c = g._cache
        before = dict(c.counts)
        rebuilds = [nl.rebuilds for nl in c.lists]
        self.U = U
        self.u, self.step = g.apply(X, U)
        self.gap, self.clear = c.call_gaps[-1], c.call_clearances[-1]
        self.count = c.counts["constraints"] - before["constraints"]
        self.iterations = c.counts["iterations"] - before["iterations"]
        self.lists = [(nl._i, nl._j) for nl in c.lists]
        self.rebuilt = [nl.rebuilds - (rebuilds[k] if k < len(rebuilds) else 0) for k, nl in enumerate(c.lists)]
        self.filter = g

    @property
    def unchanged(self) -> bool:
        """u = û exactly and no mask set: apply's answer when û keeps every barrier condition."""
        s = self.step
        return bool(np.array_equal(self.u, self.U) and not (s.active.any() or s.infeasible.any() or s.stopped.any()))


def margins(g, X, U):
    """An independent evaluation (cortege.safety.barriers) of apply's violation test on the candidates g
    holds after its call at X: for the pairs and for the obstacle constraints, the constraint's robot(s),
    normal, margin b − nᵀΔu and the tolerance; apply changes û exactly when some margin exceeds its
    tolerance (``SafetyFilter._violated``)."""
    n = X.shape[1]
    p = X[..., :2].reshape(-1, 2)
    v = planar_velocity(X[..., :4]).reshape(-1, 2)
    u = U.reshape(-1, 2)
    a = g._cache.tiled
    a_scale = float(np.max(a))
    pi = np.concatenate([nl._i + k * n for k, nl in enumerate(g._cache.lists)]).astype(np.intp)
    pj = np.concatenate([nl._j + k * n for k, nl in enumerate(g._cache.lists)]).astype(np.intp)
    _, nv, b = pair_barrier(p[pi] - p[pj], v[pi] - v[pj], a[pi] + a[pj], g.radius, g.gain)
    pairs = dict(i=pi, j=pj, normal=nv, margin=b - np.sum(nv * (u[pi] - u[pj]), axis=-1),
                 tol=VIOLATION_RTOL * (float(np.max(np.abs(b), initial=0.0)) + a_scale))
    rows, normals, bs = [np.zeros(0, dtype=np.intp)], [np.zeros((0, 2))], [np.zeros(0)]
    arrays, half, cut = pack(g.obstacles), 0.5 * g.radius, g.effective_cutoff
    if len(arrays.radii):
        ri, ki = np.nonzero(circle_gaps(p, arrays, half) < cut)
        _, on, ob = circle_barrier(p[ri], v[ri], a[ri], arrays.centers[ki], arrays.radii[ki], g.gain, half)
        rows.append(ri)
        normals.append(on)
        bs.append(ob)
    if len(arrays.points):
        ri, ki = np.nonzero(wall_gaps(p, arrays, half) < cut)
        _, on, ob = wall_barrier(p[ri], v[ri], a[ri], arrays.points[ki], arrays.normals[ki], half, g.gain)
        rows.append(ri)
        normals.append(on)
        bs.append(ob)
    ri, on, ob = np.concatenate(rows), np.concatenate(normals), np.concatenate(bs)
    obstacles = dict(i=ri, normal=on, margin=ob - np.sum(on * u[ri], axis=-1),
                     tol=VIOLATION_RTOL * (float(np.max(np.abs(ob), initial=0.0)) + a_scale))
    return pairs, obstacles


def close(x, y, scale):
    """x == y to 1e-12 relative to |y| + scale (both +inf counts as equal)."""
    if math.isinf(y):
        return x == y
    return abs(x - y) <= 1e-12 * (abs(y) + scale)


# ---------------------------------------------------------------------------------------------- build_pairs
@pytest.mark.parametrize("n", [2, 3, 5, 8, 17, 60])
@pytest.mark.parametrize("spread", [0.1, 1.0, 10.0, 1e3, 1e5])
def test_build_pairs_is_pairs_within_on_random_positions(n, spread):
    rng = np.random.default_rng(int(n * 1000 + math.log10(spread) * 10 + 7))
    partial = 0
    for trial in range(24):
        reach = spread * rng.choice([0.03, 0.3, 1.0, 3.0])
        centre = rng.normal(0.0, spread * 10.0, 2)
        Q = centre + rng.uniform(-spread, spread, (n, 2))
        if trial % 3 == 1:  # clustered: most pairs within reach
            Q = centre + rng.normal(0.0, reach, (n, 2))
        got = assert_pairs_within(Q, reach)
        partial += 0 < got < n * (n - 1) // 2 or (n == 2 and got == 1)
    assert partial >= 3  # the comparison saw lists that kept some pairs and (n > 2) dropped others


def test_build_pairs_duplicates_and_exact_reach():
    # coincident points pair with each other; a pair at exactly `reach` is out (strict), one ulp inside is in
    reach = 0.7
    Q = np.array([[1.0, 2.0], [1.0, 2.0], [1.0, 2.0], [1.0 + reach, 2.0], [1.0, 2.0 - reach],
                  [np.nextafter(1.0 + reach, 0.0), 2.0 + 5.0], [1.0, 2.0 + 5.0]])
    got = assert_pairs_within(Q, reach)
    i, j = build(Q, reach)[1:]
    assert set(zip(i[:got].tolist(), j[:got].tolist())) == {(0, 1), (0, 2), (1, 2), (5, 6)}
    # exact distance reach on a lattice (integer coordinates, reach 1: every neighbour at distance 1 is out)
    L = np.array([[x, y] for x in range(6) for y in range(6)], dtype=float)
    assert assert_pairs_within(L, 1.0) == 0
    assert assert_pairs_within(L, np.nextafter(1.0, 2.0)) == 2 * 6 * 5
    assert assert_pairs_within(L, math.sqrt(2.0) + 1e-12) == 2 * 6 * 5 + 2 * 5 * 5
    # duplicates among points 1 m apart, at several multiplicities: exactly the pairs within each group
    rng = np.random.default_rng(3)
    base = np.array([[x, y] for x in range(3) for y in range(2)], dtype=float) + rng.uniform(-0.05, 0.05, (6, 2))
    group = rng.integers(0, 6, 25)
    sizes = np.bincount(group, minlength=6)
    assert sizes.max() >= 5
    assert assert_pairs_within(base[group], 0.4) == int(np.sum(sizes * (sizes - 1) // 2))


@pytest.mark.parametrize("n", [0, 1, 2])
def test_build_pairs_few_robots(n):
    # rows base = 1 … n of Q; row 0 is within reach of row 1 but not one of them
    Q = np.array([[0.0, 0.0], [0.3, 0.0], [0.9, 0.2]])
    got, oi, oj = build(Q, 1.0, base=1, n=n, off=2, cap=3)
    assert got == {0: 0, 1: 0, 2: 1}[n]
    if n == 2:
        assert (oi[2], oj[2]) == (1, 2)
    assert np.all(oi[:2] == -7) and np.all(oi[2 + got:] == -7)


def test_build_pairs_base_and_offset():
    rng = np.random.default_rng(11)
    B, n = 3, 9
    Q = rng.uniform(0, 2.0, (B * n, 2))
    cap = n * (n - 1) // 2
    out_i = np.full(B * cap, -7, dtype=np.int64)
    out_j = np.full(B * cap, -7, dtype=np.int64)
    for b in (2, 0, 1):  # out of order: a member's segment must not touch the others'
        got = compiled.build_pairs(Q, b * n, n, 0.8, out_i, out_j, b * cap, cap)
        ri, rj = pairs_within(Q[b * n:(b + 1) * n], 0.8)
        assert got == len(ri) > 0
        np.testing.assert_array_equal(out_i[b * cap:b * cap + got], ri + b * n)
        np.testing.assert_array_equal(out_j[b * cap:b * cap + got], rj + b * n)
        assert np.all(out_i[b * cap + got:(b + 1) * cap] == -7)
    for b in range(B):  # all three still intact after the others were written
        ri, rj = pairs_within(Q[b * n:(b + 1) * n], 0.8)
        np.testing.assert_array_equal(out_i[b * cap:b * cap + len(ri)], ri + b * n)


def test_build_pairs_cap_and_span():
    Q = np.random.default_rng(5).normal(0, 0.2, (10, 2))
    m = len(pairs_within(Q, 1.0)[0])
    assert m > 20
    assert build(Q, 1.0, cap=m)[0] == m  # exactly enough room
    assert build(Q, 1.0, cap=m - 1)[0] == -1  # one pair too many
    assert build(Q, 1.0, cap=0)[0] == -1
    # positions spanning ≥ 1e9 cells: −2 (apply's KD-tree answers those)
    far = np.array([[0.0, 0.0], [2e9, 0.0], [0.0, 0.5]])
    assert build(far, 1.0)[0] == -2
    assert build(np.array([[0.0, 0.0], [0.0, 2e9]]), 1.0)[0] == -2
    assert build(np.array([[0.0, 0.0], [0.5e9, 0.0], [0.5, 0.0]]), 1.0)[0] == 1


def test_build_pairs_pair_straddling_two_cell_boundaries():
    # found by a search over reach, x_min and a cell boundary: (x_j − x0)/reach rounds below 1 cell,
    # (x_i − x0)/reach to exactly 2 cells, yet x_i − x_j < reach
    reach = 2.4183251150609997
    Q = np.array([[-128.3109353038825, 0.0], [-14.649654896015527, 0.0], [-12.231329780954532, 0.0]])
    d = Q[2, 0] - Q[1, 0]
    assert d * d < reach * reach  # a pair of pairs_within's predicate
    assert_pairs_within(Q, reach)


# ---------------------------------------------------------------------------------------------- check: cases
def chain(rng, n, Ds, far, contact=False):
    """n positions, each at a random distance from an earlier one (1.02–3 Dₛ, or near ``far``, the cutoff
    + skin) and at least 1.02 Dₛ from all the others; with ``contact`` one pair inside Dₛ (0.9–1 Dₛ)."""
    p = np.zeros((n, 2))
    inside = int(rng.integers(1, n)) if contact else -1
    for k in range(1, n):
        for _ in range(100):
            if k == inside:
                r = Ds * rng.uniform(0.9, 1.0)
            else:
                r = Ds * rng.uniform(1.02, 3.0) if rng.random() < 0.6 else far * rng.uniform(0.85, 1.1)
            phi = rng.uniform(0, 2 * math.pi)
            near = int(rng.integers(0, k))
            p[k] = p[near] + r * np.array([math.cos(phi), math.sin(phi)])
            others = np.delete(p[:k], near, axis=0)
            if np.all(np.hypot(*(others - p[k]).T) >= 1.02 * Ds):
                break
    return p


def random_obstacles(rng, p, Ds, kind):
    """Circles and/or walls placed near the robots' positions p (N, 2): the nearest robot's disc clear by
    0–2.5 Dₛ, or (one in ten) overlapping it by up to 0.1 Dₛ."""
    out = []

    def gap():
        return Ds * (rng.uniform(-0.1, 0.0) if rng.random() < 0.1 else rng.uniform(0.0, 2.5))

    if kind in (1, 3):
        for _ in range(int(rng.integers(1, 3))):
            for _ in range(100):  # a circle near robot k and not nearer to any other
                R, g = Ds * rng.uniform(0.2, 1.5), gap()
                phi = rng.uniform(0, 2 * math.pi)
                c = p[int(rng.integers(0, len(p)))] + (R + 0.5 * Ds + g) * np.array([math.cos(phi), math.sin(phi)])
                if np.min(np.hypot(*(p - c).T)) - R - 0.5 * Ds >= g - 1e-9 * Ds:
                    break
            out.append(Circle(tuple(c), R))
    if kind in (2, 3):
        for _ in range(int(rng.integers(1, 3))):
            phi = rng.uniform(0, 2 * math.pi)
            m = np.array([math.cos(phi), math.sin(phi)])
            point = p[int(np.argmin(p @ m))] - (0.5 * Ds + gap()) * m
            out.append(Wall(tuple(point), tuple(m * rng.uniform(0.5, 2.0))))  # the normal's length is free
    return out


def random_case(rng):
    """(f after apply at X0, X1, U1, flags): a filter with its lists built at X0, and the call to compare."""
    n, B = int(rng.integers(2, 9)), int(rng.integers(1, 3))
    Ds, gamma = rng.uniform(0.3, 1.0), rng.uniform(0.5, 3.0)
    acc = rng.uniform(0.3, 2.0, n)
    fixed = rng.random() < 0.6
    cutoff = Ds * rng.uniform(2.0, 6.0) if fixed else None
    skin = 0.0 if rng.random() < 0.05 else Ds * rng.uniform(0.1, 1.0)  # skin 0: rebuilt whenever a robot moves
    far = (cutoff if fixed else 4.0 * Ds) + skin
    p0 = np.stack([chain(rng, n, Ds, far, contact=rng.random() < 0.15) for _ in range(B)])
    if rng.random() < 0.2:  # far from the origin: the positions' and the cells' rounding
        p0 += rng.uniform(-1e5, 1e5, 2)
    sv = rng.choice([0.0, 0.1, 0.3, 1.0]) * math.sqrt(float(np.mean(acc)) * Ds)
    v0 = rng.normal(0.0, 1.0, (B, n, 2)) * sv
    obstacles = random_obstacles(rng, p0.reshape(-1, 2), Ds, int(rng.integers(0, 4)))
    f = SafetyFilter(radius=Ds, acceleration=tuple(acc), gain=gamma, cutoff=cutoff, obstacles=obstacles, skin=skin)
    X0 = state_from_planar(p0, v0)
    f.apply(X0, np.zeros((B, n, 2)))
    # the second state: every robot moved by up to 0.49·skin (half the cases up to 0.02·skin, a stage's
    # step) or, in a quarter of the cases, one robot past skin/2 (its member's list is rebuilt)
    move = rng.normal(0.0, 1.0, (B, n, 2))
    reach = 0.49 * (skin or 0.02 * Ds) * (0.04 if rng.random() < 0.5 else 1.0)
    move *= (reach * rng.random((B, n)) / np.maximum(np.hypot(move[..., 0], move[..., 1]), 1e-300))[..., None]
    moved = rng.random() < 0.25
    if moved:
        b, i = int(rng.integers(0, B)), int(rng.integers(0, n))
        phi = rng.uniform(0, 2 * math.pi)
        move[b, i] = skin * rng.uniform(0.51, 2.0) * np.array([math.cos(phi), math.sin(phi)])
    v1 = v0 * (rng.uniform(1.5, 3.0) if (not fixed and rng.random() < 0.15) else 1.0)
    v1 = v1 + rng.normal(0.0, 0.05, v1.shape) * sv
    X1 = state_from_planar(p0 + move, v1)
    su = rng.choice([0.01, 0.1, 0.5, 3.0]) * float(np.mean(acc))
    U1 = rng.normal(0.0, 1.0, (B, n, 2)) * su
    return f, X1, U1, dict(moved=moved, fixed=fixed, obstacles=bool(obstacles))


def tune(f, X, U, rng, c):
    """U with the call's most violated (or least satisfied) barrier condition — among the pairs or, 40 % of
    the time when there are any, the obstacle constraints — moved to margin c·tolerance (b − nᵀΔu = c·tol)
    by changing one robot's u along that constraint's normal.  Returns (U, whether a constraint was tuned)."""
    g = copy.deepcopy(f)
    g.apply(X, U)  # its candidate lists at X
    pairs, obstacles = margins(g, X, U)
    use = obstacles if len(obstacles["margin"]) and (rng.random() < 0.4 or not len(pairs["margin"])) else pairs
    if not len(use["margin"]):
        return U, False
    k = int(np.argmax(use["margin"]))
    U = U.copy()
    # nᵀΔu grows by margin − c·tol (n unit; u of the constraint's first robot)
    U.reshape(-1, 2)[use["i"][k]] += (use["margin"][k] - c * use["tol"]) * use["normal"][k]
    return U, True


def compare(f, X, U):
    """check against apply for one call; returns (check's answer, reference, kernel view)."""
    B, n = X.shape[:2]
    K = Kernel(f, B, n)
    seg0, ref0 = K.seg.copy(), K.ref.copy()
    ok = K.check(X, U, k=1)
    r = Reference(f, X, U)
    ctx = dict(ok=ok, B=B, n=n, radius=f.radius, cutoff=f.cutoff, gap=(K.gap[1], r.gap),
               clear=(K.clear[1], r.clear), count=(K.count[1], r.count))
    if ok:
        assert r.unchanged, ctx  # u = û exactly, no mask
        assert r.iterations == 0, ctx  # apply took its û-keeps-every-barrier return
        assert close(K.gap[1], r.gap, f.radius), ctx
        assert close(K.clear[1], r.clear, f.radius), ctx
        assert K.count[1] == r.count, ctx
        assert K.gap[0] == K.gap[2] == -99.0 and K.count[0] == K.count[2] == -99  # only slot k written
    else:
        assert K.gap[1] == -99.0 and K.count[1] == -99, ctx  # no record of a call check did not keep
    # a member check rebuilt: the same list apply built at this state, at the same call; the others untouched
    for b in range(B):
        if K.rebuilt[b]:
            assert K.rebuilt[b] == 1 and r.rebuilt[b] == 1, ctx
            i, j = K.member_list(b)
            np.testing.assert_array_equal(i, r.lists[b][0])
            np.testing.assert_array_equal(j, r.lists[b][1])
            np.testing.assert_array_equal(K.ref[b * n:(b + 1) * n], X[b, :, :2])
        else:
            assert K.seg[b] == seg0[b]
            np.testing.assert_array_equal(K.ref[b * n:(b + 1) * n], ref0[b * n:(b + 1) * n])
            if ok:  # a list check kept is the one apply used (apply did not rebuild either)
                assert r.rebuilt[b] == 0, ctx
    return ok, r, K


# ---------------------------------------------------------------------------------------------- check: property
CASES = 2000


def proven(X, U, g, pairs):
    """Which candidate pairs the module docstring's root-free bound proves (g = r − Dₛ ≥ max(2A²/(αγ²),
    ‖Δv‖₁/γ), A = γ‖Δv‖₁ + ‖Δu‖₁): the pairs check does not evaluate (a diagnostic of the cases' reach)."""
    p, u = X[..., :2].reshape(-1, 2), U.reshape(-1, 2)
    v = planar_velocity(X[..., :4]).reshape(-1, 2)
    i, j = pairs["i"], pairs["j"]
    a = g._cache.tiled
    l1v = np.sum(np.abs(v[i] - v[j]), axis=-1)
    A = g.gain * l1v + np.sum(np.abs(u[i] - u[j]), axis=-1)
    need = np.maximum(2.0 * A * A / ((a[i] + a[j]) * g.gain ** 2), l1v / g.gain)
    return np.hypot(*(p[i] - p[j]).T) - g.radius >= need


def test_check_keeps_u_only_when_apply_does():
    rng = np.random.default_rng(20240611)
    keys = ("true", "false", "deferred", "close_moving", "fast_close", "exact_close", "rebuilt", "obstacles",
            "grown", "near_tol", "tuned_over")
    tally = dict.fromkeys(keys, 0)
    for case in range(CASES):
        f, X, U, flags = random_case(rng)
        tuned = rng.random() < 0.35
        c = float(rng.choice([-0.5, 0.5, 0.9, 1.1, 2.0, 10.0]))
        if tuned:  # from a small û, its closest condition put c tolerances from its boundary
            U, tuned = tune(f, X, 0.01 * U / np.maximum(np.std(U), 1e-300), rng, c)
        ok, r, K = compare(f, X, U)  # asserts check True ⇒ apply keeps û, and the records and lists agree
        pairs, obstacles = margins(r.filter, X, U)
        worst = max(float(np.max(m["margin"] / m["tol"], initial=-np.inf)) for m in (pairs, obstacles))
        assert (worst <= 1.0) == r.unchanged, case  # the independent evaluation agrees with apply
        if tuned and c > 1.0:  # a condition past apply's tolerance: apply acts, check must say False
            assert not ok and not r.unchanged, (case, c)
            tally["tuned_over"] += 1
        if not ok:
            tally["false"] += 1
            if r.unchanged:  # check deferred a call apply keeps: only for the reasons its docstring gives
                grown = r.filter.effective_cutoff > f.effective_cutoff
                assert grown or worst > 0.0, (case, worst)  # (its tolerance is over the evaluated pairs only)
                tally["deferred"] += 1
            continue
        tally["true"] += 1
        tally["rebuilt"] += bool(K.rebuilt.any())
        tally["obstacles"] += bool(K.count[1] > K.seg.sum())
        tally["grown"] += not flags["fixed"]
        tally["near_tol"] += worst > 0.0  # a condition within one tolerance of its boundary, kept
        # pairs of the call inside 2·Dₛ with a relative velocity; which of them the root-free bound proved
        p, v = X[..., :2].reshape(-1, 2), planar_velocity(X[..., :4]).reshape(-1, 2)
        i, j = pairs["i"], pairs["j"]
        close = (np.hypot(*(p[i] - p[j]).T) < 2.0 * f.radius) & (np.hypot(*(v[i] - v[j]).T) > 1e-3)
        fast = proven(X, U, r.filter, pairs)
        tally["close_moving"] += bool(np.any(close))
        tally["fast_close"] += bool(np.any(close & fast))
        tally["exact_close"] += bool(np.any(close & ~fast))
    print(tally)
    assert tally["true"] + tally["false"] == CASES
    # not vacuous: both answers common; the kept calls include close moving pairs (proven by the bound and
    # evaluated exactly), rebuilt lists, obstacle constraints, grown cutoffs and conditions within a tolerance
    # of their boundary; the deferred ones include conditions tuned just past it
    assert 0.25 * CASES < tally["true"] < 0.75 * CASES, tally
    assert tally["fast_close"] > 0.05 * CASES and tally["exact_close"] > 0.05 * CASES, tally
    assert tally["rebuilt"] > 0.03 * CASES and tally["obstacles"] > 0.05 * CASES, tally
    assert tally["grown"] > 0.05 * CASES and tally["near_tol"] > 0.02 * CASES, tally
    assert tally["tuned_over"] > 0.05 * CASES, tally


@pytest.mark.parametrize("alpha_half, gamma", [(1.0, 1.0), (0.3, 2.5), (2.0, 0.4)])
def test_the_root_free_bound_where_it_is_tight(alpha_half, gamma):
    # Robot 0 closes on robot 1 along x at ‖Δv‖ and û pushes them together by ‖Δu‖: Δv, Δu along −n on a
    # coordinate axis, so ‖·‖₁ = ‖·‖₂, |nᵀΔv| = ‖Δv‖ and no tangential term — the module docstring's bound
    # loses only its last step there.  b − nᵀΔu = −γs + γ‖Δv‖ + α‖Δv‖/s + ‖Δu‖ is decreasing in s, zero at
    # s* = (A + √(A² + 4γα‖Δv‖))/(2γ), A = γ‖Δv‖ + ‖Δu‖: apply acts below g* = s*²/(2α) and keeps û above.
    # The bound's threshold g_fast = max(2A²/(αγ²), ‖Δv‖/γ) must not lie below g*; with the two terms of
    # the max about equal (‖Δu‖ ≈ √(αγ‖Δv‖/2) − γ‖Δv‖) it is within 1.5 % of it, so a smaller constant
    # than 2 (or a missing term) makes check keep û where apply acts.
    alpha = 2.0 * alpha_half
    tightest = 0.0
    for dv in (1e-4, 0.3 * alpha / (2.0 * gamma)):
        for du_scale in (0.5, 1.0, 1.01, 1.1, 2.0):
            du = (math.sqrt(alpha * gamma * dv / 2.0) - gamma * dv) * du_scale
            A = gamma * dv + du
            s_root = (A + math.sqrt(A * A + 4.0 * gamma * alpha * dv)) / (2.0 * gamma)
            g_root = s_root * s_root / (2.0 * alpha)
            g_fast = max(2.0 * A * A / (alpha * gamma ** 2), dv / gamma)
            # the docstring's proof, at its tightest (equal at du_scale = 1: both halves of it bind)
            assert g_root <= g_fast * (1.0 + 1e-12), (dv, du_scale)
            tightest = max(tightest, g_root / g_fast)
            for g, acts in ((0.99 * g_root, True), ((1.0 - 1e-4) * g_root, True), ((1.0 + 1e-4) * g_root, False),
                            (g_fast * (1.0 + 1e-9), False), (2.0 * g_fast, False)):
                p = np.array([[[0.0, 0.0], [DS + g, 0.0]]])
                v = np.array([[[dv, 0.0], [0.0, 0.0]]])
                f = SafetyFilter(radius=DS, acceleration=alpha_half, gain=gamma, cutoff=DS + 10.0)
                X = state_from_planar(p, v)
                f.apply(X, np.zeros((1, 2, 2)))
                ok, ref, K = compare(f, X, np.array([[[du, 0.0], [0.0, 0.0]]]))
                assert ref.unchanged != acts, (dv, du_scale, g / g_root)  # the closed form is apply's answer
                assert ok == (not acts), (dv, du_scale, g / g_root)  # and check's
    assert tightest > 0.985


# ---------------------------------------------------------------------------------------------- check: must say False
DS, ACC, GAMMA = 0.5, 1.0, 1.0


def two_robots(dist=1.0, closing=1.0, cutoff=3.0, obstacles=(), skin=None, B=1):
    """Two robots dist apart on the x axis, closing head-on at ``closing`` each; the filter after apply."""
    p = np.tile(np.array([[0.0, 0.0], [dist, 0.0]]), (B, 1, 1))
    v = np.tile(np.array([[closing, 0.0], [-closing, 0.0]]), (B, 1, 1))
    f = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, cutoff=cutoff, obstacles=obstacles, skin=skin)
    X = state_from_planar(p, v)
    f.apply(X, np.zeros((B, 2, 2)))
    return f, X


def test_check_false_on_a_clear_violation():
    f, X = two_robots()
    # h = √(2·2·0.5) − 2 < 0 and b = −γh + α·2/s > 0: û = 0 violates by b ≈ 3.4 m/s²
    h, n, b = pair_barrier(X[0, 0, :2] - X[0, 1, :2], [2.0, 0.0], 2.0, DS, GAMMA)
    assert b > 3.0
    U = np.zeros((1, 2, 2))
    ok, r, K = compare(f, X, U)
    assert not ok and r.step.active.all()
    # the same pair kept by a û that separates them enough: u[0] − u[1] = (−b − 1, 0), n = (−1, 0)
    U[0, 0, 0] = -0.5 * (b + 1.0)
    U[0, 1, 0] = 0.5 * (b + 1.0)
    ok, r, K = compare(f, X, U)
    assert ok and K.count[1] == 1 and K.gap[1] == 0.5


@pytest.mark.parametrize("obstacle", [Wall((3.0, 0.0), (-1.0, 0.0)), Circle((3.5, 0.0), 0.5)])
def test_check_false_when_only_an_obstacle_condition_is_violated(obstacle):
    # robot 1 at x = 1 drives at 1 m/s towards the obstacle (its disc's gap 1.75 m); robot 0 far from both
    p = np.array([[[-10.0, 0.0], [1.0, 0.0]]])
    v = np.array([[[0.0, 0.0], [1.0, 0.0]]])
    f = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, cutoff=3.0, obstacles=[obstacle])
    X = state_from_planar(p, v)
    f.apply(X, np.zeros((1, 2, 2)))
    # n = (−1, 0), nᵀv = −1: b = −γ(√(2a·1.75) − 1) + a/√(2a·1.75) ≈ −0.336
    b = -GAMMA * (math.sqrt(2 * ACC * 1.75) - 1.0) + ACC / math.sqrt(2 * ACC * 1.75)
    U = np.zeros((1, 2, 2))
    U[0, 1, 0] = -b + 0.01  # accelerating into it: nᵀu = b − 0.01 < b
    ok, r, K = compare(f, X, U)
    assert not ok and r.step.active[0, 1] and not r.step.active[0, 0]
    U[0, 1, 0] = -b - 0.01  # just enough braking: kept
    ok, r, K = compare(f, X, U)
    assert ok and K.count[1] == 1 and K.clear[1] == pytest.approx(1.75, rel=1e-12)
    assert K.gap[1] == math.inf  # no pair within cutoff + skin (11 m apart)


def row_members(B=2):
    """B members of 4 robots on the x axis at 0, 1, 2.95, 5 (cutoff 1.5, skin 0.4: only (0, 1) within 1.9)."""
    p = np.tile(np.array([[0.0, 0.0], [1.0, 0.0], [2.95, 0.0], [5.0, 0.0]]), (B, 1, 1))
    f = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, cutoff=1.5, skin=0.4)
    f.apply(state_from_planar(p, np.zeros_like(p)), np.zeros(p.shape))
    return f, p


def test_check_rebuilds_a_members_list_when_a_robot_moved_past_half_the_skin():
    B, n = 2, 4
    f, p0 = row_members(B)
    K = Kernel(f, B, n)
    seg0, ref0, ci0, cj0 = K.seg.copy(), K.ref.copy(), K.ci.copy(), K.cj.copy()
    assert list(seg0) == [1, 1]
    p1 = p0.copy()
    p1[1, 2] -= [0.21, 0.0]  # > skin/2 = 0.2 in member 1: now 1.74 from robot 1
    p1[0, 2] += [0.0, 0.19]  # < skin/2 in member 0: its list stays
    X1 = state_from_planar(p1, np.zeros_like(p1))
    U = np.zeros((B, n, 2))
    assert K.check(X1, U)  # at rest, r > Dₛ: every b = −γ√(2α(r − Dₛ)) < 0
    assert list(K.rebuilt) == [0, 1]
    i, j = K.member_list(1)
    np.testing.assert_array_equal(i, [0, 1])
    np.testing.assert_array_equal(j, [1, 2])
    ri, rj = pairs_within(p1[1], 1.9)
    np.testing.assert_array_equal(i, ri)
    np.testing.assert_array_equal(j, rj)
    np.testing.assert_array_equal(K.ci[K.cap:K.cap + 2], [n, n + 1])  # global indices
    np.testing.assert_array_equal(K.ref[n:], p1[1])
    np.testing.assert_array_equal(K.ref[:n], ref0[:n])  # member 0 keeps its build positions
    np.testing.assert_array_equal(K.ci[:K.cap], ci0[:K.cap])
    np.testing.assert_array_equal(K.cj[:K.cap], cj0[:K.cap])
    assert K.seg[0] == 1 and K.count[1] == 3 and K.gap[1] == 0.5
    r = Reference(f, X1, U)
    assert r.unchanged and r.rebuilt == [0, 1] and K.count[1] == r.count and K.gap[1] == r.gap
    # a second call at the same state: nothing moved since the rebuild, nothing rebuilt again
    assert K.check(X1, U) and list(K.rebuilt) == [0, 1]
    # the same move with no room for the rebuilt list (cap 1): False, and member 1's arrays untouched
    K = Kernel(f, B, n, cap=1)
    assert not K.check(X1, U)
    assert list(K.rebuilt) == [0, 0] and list(K.seg) == [1, 1]
    np.testing.assert_array_equal(K.ref, ref0)


@pytest.mark.parametrize("where", ["x", "y", "theta", "v", "u"])
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_check_false_on_a_non_finite_value(where, value):
    f, X = two_robots(dist=2.5, closing=0.0)
    U = np.zeros((1, 2, 2))
    K = Kernel(f, 1, 2)
    assert K.check(X, U)  # the finite call is kept
    X = X.copy()
    if where == "u":
        U[0, 1, 1] = value
    else:
        X[0, 1, {"x": 0, "y": 1, "theta": 2, "v": 3}[where]] = value
    if where == "theta":
        X[0, 1, 3] = 0.0  # v = 0: v cos θ = 0·nan, still non-finite
    assert not K.check(X, U)
    with pytest.raises(ValueError, match="must be finite"):
        copy.deepcopy(f).apply(X, U)


def test_check_ignores_the_stage_arrays_further_columns():
    f, X = two_robots(dist=2.5, closing=0.0)
    K = Kernel(f, 1, 2)
    P = stage_state(X)
    assert np.isnan(P[..., 4:]).all()
    assert compiled.check(P, np.zeros((1, 2, 2)), K.acc, K.fp, K.ci, K.cj, K.seg, K.rebuilt, K.ref, *K.obstacles,
                          K.gap, K.clear, K.count, 0)
    assert K.gap[0] == 2.0 and K.count[0] == 1 and K.clear[0] == math.inf


def test_check_false_on_coincident_robots_and_a_robot_at_a_circles_centre():
    # coincident robots (r ≤ 1e-12·Dₛ) given a û that keeps apply's condition along its fallback direction:
    # apply keeps û, check leaves the call to apply
    for dist in (0.0, 1e-14):
        f, X = two_robots(dist=dist, closing=0.0)
        phi = GOLDEN_ANGLE * (0 + 2 * 1)
        n = np.array([math.cos(phi), math.sin(phi)])
        b = GAMMA * math.sqrt(2 * 2 * ACC * DS)  # −γh with h = s = −√(2αDₛ), at rest
        U = np.array([[0.5 * (b + 1.0) * n, -0.5 * (b + 1.0) * n]])
        ok, r, K = compare(f, X, U)
        assert not ok and r.unchanged, dist
    # a robot at a circle's centre, with a û that keeps apply's condition along its fallback (1, 0)
    f, X = two_robots(dist=2.5, closing=0.0, obstacles=[Circle((2.5, 0.0), 0.3)])
    b = GAMMA * math.sqrt(2 * ACC * (0.3 + 0.5 * DS))
    U = np.array([[[0.0, 0.0], [b + 1.0, 0.0]]])
    ok, r, K = compare(f, X, U)
    assert not ok and r.unchanged


def test_check_false_when_the_grown_cutoff_is_too_small_or_the_lists_are_missing():
    f, X = two_robots(dist=2.2, closing=0.5, cutoff=None)
    cut = f.effective_cutoff
    assert cut == 2.0  # Dₛ + max(3Dₛ, 1²/(4·1) + 1/1) = 2, and 4·Dₛ
    U = np.zeros((1, 2, 2))
    ok, r, K = compare(f, X, U)
    assert ok and K.count[1] == 1  # the speeds it grew for; the pair within cutoff + skin (2.5)
    X2 = X.copy()
    X2[..., 3] *= 1.6  # faster: needed_cutoff exceeds the cutoff in use
    assert f.needed_cutoff(planar_velocity(X2).reshape(-1, 2), np.ones(2)) > cut
    ok, r, K = compare(f, X2, U)
    assert not ok and r.filter.effective_cutoff > cut
    K = Kernel(f, 1, 2, lists_flag=False)
    assert not K.check(X, U)


def test_check_agrees_with_apply_at_a_pair_just_outside_ds():
    # a pair 1e-10 m outside Dₛ, robot 1 moving away at 1 m/s, where √(Δx² + Δy²) is an ulp below hypot;
    # û placed between the two evaluations of b: apply must act, check must not keep û
    d = np.array([0.06343423012218574, 0.4959597751318201])
    r_sqrt, r_hypot = math.sqrt(d[0] * d[0] + d[1] * d[1]), math.hypot(d[0], d[1])
    assert r_hypot - r_sqrt == pytest.approx(1.11e-16, rel=0.01) and r_hypot - DS == pytest.approx(1e-10, rel=1e-5)
    p = np.array([[[0.0, 0.0], d]])
    v = np.array([[[0.0, 0.0], d / r_hypot]])
    f = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, cutoff=3.0)
    X = state_from_planar(p, v)
    f.apply(X, np.zeros((1, 2, 2)))
    P = stage_state(X)
    dp, dv = P[0, 0, :2] - P[0, 1, :2], P[0, 0, 2:4] - P[0, 1, 2:4]
    _, nv, b_hypot = pair_barrier(dp, dv, 2 * ACC, DS, GAMMA)
    _, _, b_sqrt = pair_barrier(dp, dv, 2 * ACC, DS, GAMMA, r=r_sqrt)
    tol = VIOLATION_RTOL * (abs(b_hypot) + ACC)
    assert b_hypot - b_sqrt > 100 * tol  # 0.056 m/s² against a tolerance of 1e-4
    U = np.zeros((1, 2, 2))
    U[0, 0] = 0.5 * (b_hypot + b_sqrt) * nv  # nᵀ(u₀ − u₁) midway
    ok, r, K = compare(f, X, U)  # asserts: check True ⇒ apply returns û


def test_the_chunked_check_keeps_the_serial_loops_closest_pair_on_a_tie():
    """Pairs (1, 2) and (2, 3) with the same Δx² + Δy² but hypots an ulp apart: the serial loop keeps the lower
    slot, (1, 2); on 2 chunks (robots 0–1, 2–3) that pair crosses chunk 0's edge and is evaluated last, after
    chunk 1's (2, 3) — the combine must still keep it (a combine keeping the first least value records the
    other hypot)."""
    x2, y2 = 0.6, 0.6
    base = (0.0 - x2) * (0.0 - x2) + (0.0 - y2) * (0.0 - y2)  # pair (1, 2) as check computes it (Q[i] − Q[j])
    near = math.hypot(0.0 - x2, 0.0 - y2)
    found = None
    for m in range(2000):  # robot 3 at 30° from robot 2, nudged until its pair ties with (1, 2) and the hypots do not
        x3 = x2 + math.sqrt(base) * math.cos(math.pi / 6) + m * 1e-13
        a = x2 - x3
        y3c = y2 + math.sqrt(base - a * a)
        for step in range(-60, 61):
            y3 = y3c + step * np.spacing(y3c)
            if a * a + (y2 - y3) * (y2 - y3) == base and math.hypot(a, y2 - y3) != near:
                found = (x3, y3)
                break
        if found:
            break
    assert found, "no tie found"
    p = np.array([[[-3.0, 0.0], [0.0, 0.0], [x2, y2], found]])
    f = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, cutoff=1.5, skin=0.4)
    X = state_from_planar(p, np.zeros_like(p))
    f.apply(X, np.zeros((1, 4, 2)))
    K = Kernel(f, 1, 4)
    i, j = K.member_list(0)
    assert list(zip(i, j)) == [(1, 2), (1, 3), (2, 3)]
    assert K.check(X, np.zeros((1, 4, 2)))  # asserts the chunked check's record equals the serial one
    assert K.gap[1] == near - DS  # the serial loop's: pair (1, 2)
