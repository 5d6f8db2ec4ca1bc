"""The safety filter's common case compiled (numba): the barrier conditions of one call checked.

:meth:`cortege.safety.SafetyFilter.apply` (the reference) returns û unchanged when û keeps every
barrier condition within the working set's tolerance — on most steps of most runs.  The simulation
kernel (:mod:`cortege.simulator.kernel`) evaluates that case here, in the same operations:
the pair barriers of the Verlet candidates (Wang, Ames & Egerstedt 2017; :func:`~.barriers.pair_barrier`),
the circle and wall barriers within the cutoff (:func:`~.barriers.circle_barrier`,
:func:`~.barriers.wall_barrier`), the call's closest pair and obstacle clearance, and the test of
``SafetyFilter._violated``.  Whatever else a call needs — a violated condition (the working set), a
neighbour list to rebuild, a cutoff to grow, coincident robots, a non-finite value — it leaves to
``apply`` itself: :func:`check` returns False and the kernel hands the call to Python, so a call
either keeps û exactly as ``apply`` would or is ``apply``'s own answer.

Most pairs are proven to keep their condition without the barrier's roots and divisions: with
g = r − Dₛ ≥ 0, s = √(2αg), |nᵀΔv| ≤ |Δv| and divisor ≥ s, (pair_barrier) gives
``b − nᵀΔu ≤ −γs + γ|Δv| + α|Δv|/s + |Δu|``, which is ≤ 0 when γs² ≥ As + C with A = γ‖Δv‖₁ + ‖Δu‖₁,
C = α‖Δv‖₁; both As ≤ γs²/2 and C ≤ γs²/2 hold once ``g ≥ max(2A²/(αγ²), ‖Δv‖₁/γ)``, i.e.
``r² ≥ (Dₛ + that)²``.  Such a pair's condition holds with room (0 ≤ the tolerance); the others
are evaluated exactly.  (The tolerance's max|b| is then over the evaluated pairs only: smaller,
so a call is handed to ``apply`` a little sooner, never later.)  An evaluated pair's r is
``math.hypot``, np.hypot's value bit for bit (both libm's): near r = Dₛ one ulp of r moves b by
more than the tolerance.  The call's closest pair is found on Δx² + Δy² and its gap is its hypot.

Not replicated: apply tests finiteness on the sum of (x, y, θ, v); this check on (x, y, v cos θ,
v sin θ) and û, which differ only for states near overflow (1e308), far beyond any divergence bound.

numba caches each file's functions on its own, and the kernel's cached code keeps the check it was
compiled with (seen with numba 0.68): an edit of this file must also set ``COMPILED_DIGEST`` in
:mod:`cortege.simulator.kernel` to this file's new digest (a test says which), which makes numba
rebuild the kernel.

``fp`` (float parameters, :func:`parameters`): Dₛ, γ, the cutoff in use, the skin, 1.0 when the
cutoff grows with the speeds (``cutoff=None``), min aᵢ, Dₛ/2, max aᵢ, 1.0 when every batch member
has its neighbour list.
"""

from __future__ import annotations

import math

import numpy as np

from .barriers import R_COINCIDENT, R_FLOOR, S_FLOOR, S_FLOOR_ABS
from .filter import VIOLATION_RTOL

try:  # optional extra
    from numba import njit

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only without numba
    AVAILABLE = False

#: fp's slots
DS, GAMMA, CUTOFF, SKIN, GROWN, A_MIN, HALF, A_SCALE, LISTS = range(9)
#: the slots of a chunk's row of ``parts`` (:func:`check_chunk` → :func:`check_combine`)
(PART_TOTAL, PART_VMAX2, PART_R2MIN, PART_KMIN, PART_WORST, PART_BMAX, PART_BAD, PART_CLEAR, PART_OWORST, PART_OBMAX,
 PART_OCOUNT, PART_OBAD, PART_DSTART, PART_NDEFER) = range(14)
PART_SLOTS = 14


def parameters(f, cutoff: float, acc: np.ndarray, lists: bool) -> np.ndarray:
    """The ``fp`` array of filter ``f`` with the cutoff in use, the tiled accelerations, and whether
    every batch member has its neighbour list (else the call goes to apply, which makes them)."""
    return np.array([f.radius, f.gain, cutoff, f.skin, 1.0 if f.cutoff is None else 0.0,
                     float(np.min(acc)), 0.5 * f.radius, float(np.max(acc)), 1.0 if lists else 0.0])


if AVAILABLE:
    @njit(cache=True, inline="always", error_model="numpy")
    def _barrier_b(r, d0, d1, dv0, dv1, alpha, sep, gamma):
        """(n0, n1, b) of :func:`~.barriers.pair_barrier` for one pair (r > R_COINCIDENT·sep)."""
        n0, n1 = d0 / r, d1 / r
        gap = r - sep
        root = math.sqrt(2.0 * alpha * abs(gap))
        s = -root if gap < 0.0 else root
        rdot = n0 * dv0 + n1 * dv1
        h = s + rdot
        divisor = max(abs(s), S_FLOOR * math.sqrt(2.0 * alpha * sep) + S_FLOOR_ABS)
        tangential = max((dv0 * dv0 + dv1 * dv1) - rdot * rdot, 0.0) / max(r, R_FLOOR * sep)
        return n0, n1, (-gamma * h - alpha * rdot / divisor) - tangential

    @njit(cache=True, error_model="numpy")
    def build_pairs(Q, base, n, reach, out_i, out_j, off, cap):
        """:func:`~.neighbours.pairs_within` of robots base … base + n − 1 of Q (rows x, y): every pair
        with Δx² + Δy² < reach² (its predicate, bit for bit), i < j, sorted by (i, j), as global
        indices into out_i, out_j[off:off + cap]; returns the count, −1 if more than cap, −2 if the
        positions span too many cells.  Cells of side ``reach``·(1 + 10⁻⁶) sorted by key, each robot's candidates
        from its 3 × 3 cells (O(n log n)), a robot's partners sorted by insertion."""
        if n < 2:
            return 0
        r2 = reach * reach
        # cells a little wider than reach: the rounding of (x − x0)/side (< 2.2e-7 cells below 1e9 cells)
        # cannot put a pair within reach two cells apart (tests/safety/test_compiled.py has one it did)
        side = reach * (1.0 + 1e-6)
        x0, y0 = Q[base, 0], Q[base, 1]
        for i in range(n):
            x0, y0 = min(x0, Q[base + i, 0]), min(y0, Q[base + i, 1])
        cx = np.empty(n, dtype=np.int64)
        cy = np.empty(n, dtype=np.int64)
        top_x, top_y = 0, 0
        for i in range(n):
            fx, fy = (Q[base + i, 0] - x0) / side, (Q[base + i, 1] - y0) / side
            if not (fx < 1e9 and fy < 1e9):
                return -2
            cx[i], cy[i] = int(fx), int(fy)
            top_x, top_y = max(top_x, cx[i]), max(top_y, cy[i])
        width = top_y + 3
        key = np.empty(n, dtype=np.int64)
        for i in range(n):
            key[i] = (cx[i] + 1) * width + (cy[i] + 1)
        order = np.argsort(key, kind="mergesort")
        sk = key[order]
        tmp = np.empty(n, dtype=np.int64)
        count = 0
        for i in range(n):
            m = 0
            xi, yi = Q[base + i, 0], Q[base + i, 1]
            for dx in range(-1, 2):
                for dy in range(-1, 2):
                    kk = (cx[i] + 1 + dx) * width + (cy[i] + 1 + dy)
                    lo = np.searchsorted(sk, kk, side="left")
                    hi = np.searchsorted(sk, kk, side="right")
                    for s in range(lo, hi):
                        j = order[s]
                        if j > i:
                            d0, d1 = xi - Q[base + j, 0], yi - Q[base + j, 1]
                            if d0 * d0 + d1 * d1 < r2:
                                tmp[m] = j
                                m += 1
            for a in range(1, m):  # insertion sort: a handful of partners
                v = tmp[a]
                b = a - 1
                while b >= 0 and tmp[b] > v:
                    tmp[b + 1] = tmp[b]
                    b -= 1
                tmp[b + 1] = v
            if count + m > cap:
                return -1
            for a in range(m):
                out_i[off + count + a] = base + i
                out_j[off + count + a] = base + tmp[a]
            count += m
        return count

    @njit(cache=True, inline="always", error_model="numpy")
    def _lists(P, fp, ci, cj, seg, rebuilt, ref, total, vmax2, moved):
        """:func:`check`'s tests before the barriers, from the reductions over the points — ``total`` (a
        sum finite only when every term is), the largest speed² ``vmax2``, each member's largest
        displacement² since its list was built ``moved[b]`` — in apply's order: finiteness, the grown
        cutoff, then each member's skin test and its list rebuilt here.  Returns (False: apply must
        answer the call, else True; whether a list was rebuilt)."""
        B, n = P.shape[0], P.shape[1]
        Ds, gamma, cut, skin = fp[DS], fp[GAMMA], fp[CUTOFF], fp[SKIN]
        if not math.isfinite(total):
            return False, False
        if fp[GROWN] != 0.0:  # SafetyFilter.needed_cutoff
            closing = 2.0 * math.sqrt(vmax2)
            need = Ds + max(3.0 * Ds, closing * closing / (4.0 * fp[A_MIN]) + closing / gamma)
            if need > cut:
                return False, False
        Q = P.reshape(B * n, P.shape[2])  # global indices b·n + i, without a division per pair
        cap = ci.shape[0] // B
        limit = 0.25 * skin * skin
        any_built = False
        for b in range(B):  # NeighbourList.needs_rebuild, per member
            if moved[b] > limit:
                got = build_pairs(Q, b * n, n, cut + skin, ci, cj, b * cap, cap)
                if got < 0:
                    return False, any_built  # apply rebuilds it; the caller makes room
                seg[b] = got
                rebuilt[b] += 1
                any_built = True
                for i in range(n):
                    ref[b * n + i, 0], ref[b * n + i, 1] = Q[b * n + i, 0], Q[b * n + i, 1]
        return True, any_built

    @njit(cache=True, inline="always", error_model="numpy")
    def _reduce(P, U, ref, lo, hi, moved):
        """The reductions :func:`_lists` reads, over points lo … hi − 1: (sum of x + y + v cos θ + v sin θ
        + û, largest speed²); each member's largest displacement² into ``moved[b]`` (max with what it holds)."""
        n = P.shape[1]
        total, vmax2 = 0.0, 0.0  # a sum is finite only when every term is (apply's test; the states stay far below overflow)
        b = lo // n
        i = lo - b * n
        for q in range(lo, hi):
            total += ((P[b, i, 0] + P[b, i, 1]) + (P[b, i, 2] + P[b, i, 3])) + (U[b, i, 0] + U[b, i, 1])
            vv = P[b, i, 2] * P[b, i, 2] + P[b, i, 3] * P[b, i, 3]
            if vv > vmax2:
                vmax2 = vv
            d0 = P[b, i, 0] - ref[q, 0]
            d1 = P[b, i, 1] - ref[q, 1]
            moved[b] = max(moved[b], d0 * d0 + d1 * d1)
            i += 1
            if i == n:
                i = 0
                b += 1
        return total, vmax2

    @njit(cache=True, inline="always", error_model="numpy")
    def _prepare(P, U, fp, ci, cj, seg, rebuilt, ref):
        """:func:`_lists` on the reductions over every point; False: apply must answer the call."""
        if fp[LISTS] == 0.0:
            return False
        moved = np.zeros(P.shape[0])
        total, vmax2 = _reduce(P, U, ref, 0, P.shape[0] * P.shape[1], moved)
        return _lists(P, fp, ci, cj, seg, rebuilt, ref, total, vmax2, moved)[0]

    @njit(cache=True, inline="always", error_model="numpy")
    def _pair(Q, V, acc, gi, gj, Ds, gamma, inv_g, inv_g2):
        """Candidate pair (gi, gj): (Δx² + Δy², 0 proven to keep its condition without roots (module
        docstring) / 1 evaluated / 2 coincident robots, b − nᵀΔu and |b| when evaluated)."""
        d0 = Q[gi, 0] - Q[gj, 0]
        d1 = Q[gi, 1] - Q[gj, 1]
        r2 = d0 * d0 + d1 * d1
        dv0, dv1 = Q[gi, 2] - Q[gj, 2], Q[gi, 3] - Q[gj, 3]
        du0, du1 = V[gi, 0] - V[gj, 0], V[gi, 1] - V[gj, 1]
        alpha = acc[gi] + acc[gj]
        l1v = abs(dv0) + abs(dv1)
        lead = gamma * l1v + (abs(du0) + abs(du1))
        reach = Ds + max(2.0 * lead * lead * inv_g2 / alpha, l1v * inv_g)
        if r2 >= reach * reach:
            return r2, 0, 0.0, 0.0
        r = math.hypot(d0, d1)  # np.hypot's value bit for bit (libm's hypot in both): near r = Dₛ an ulp matters
        if r <= R_COINCIDENT * Ds:
            return r2, 2, 0.0, 0.0
        n0, n1, bb = _barrier_b(r, d0, d1, dv0, dv1, alpha, Ds, gamma)
        return r2, 1, bb - (n0 * du0 + n1 * du1), abs(bb)

    @njit(cache=True, inline="always", error_model="numpy")
    def _slots(Q, V, acc, ci, cj, k_lo, k_hi, j_hi, Ds, gamma, inv_g, inv_g2, r2min, kmin, worst, bmax, deferred, dstart,
               nd):
        """The pair barriers of candidate slots k_lo … k_hi − 1, in order, folded into (least Δx² + Δy², its slot
        (the first), max(b − nᵀΔu), max|b|): returns those, 1.0 if two robots coincide (it stops there) else
        0.0, and ``nd``.  With ``deferred`` (not None), a slot whose j ≥ j_hi is not evaluated but noted in
        deferred[dstart + nd], nd counting them."""
        for k2 in range(k_lo, k_hi):
            if deferred is not None and cj[k2] >= j_hi:
                deferred[dstart + nd] = k2
                nd += 1
                continue
            r2, code, val, ab = _pair(Q, V, acc, ci[k2], cj[k2], Ds, gamma, inv_g, inv_g2)
            if r2 < r2min:
                r2min, kmin = r2, k2
            if code == 2:
                return r2min, kmin, worst, bmax, 1.0, nd
            if code == 1:
                worst = max(worst, val)
                bmax = max(bmax, ab)
        return r2min, kmin, worst, bmax, 0.0, nd

    @njit(cache=True, inline="always", error_model="numpy")
    def _pairs(P, U, acc, fp, ci, cj, seg):
        """The pair barriers of every member's candidates, in order: (least Δx² + Δy², its slot (the first),
        max(b − nᵀΔu), max|b|, 1.0 if two robots coincide else 0.0)."""
        B, n = P.shape[0], P.shape[1]
        Q = P.reshape(B * n, P.shape[2])
        V = U.reshape(B * n, 2)
        cap = ci.shape[0] // B
        Ds, gamma = fp[DS], fp[GAMMA]
        r2min, kmin = math.inf, -1
        worst, bmax = -math.inf, 0.0
        inv_g, inv_g2 = 1.0 / gamma, 1.0 / (gamma * gamma)
        for b in range(B):
            r2min, kmin, worst, bmax, bad, _ = _slots(Q, V, acc, ci, cj, b * cap, b * cap + seg[b], 0, Ds, gamma, inv_g,
                                                      inv_g2, r2min, kmin, worst, bmax, None, 0, 0)
            if bad != 0.0:
                return r2min, kmin, worst, bmax, 1.0
        return r2min, kmin, worst, bmax, 0.0

    @njit(cache=True, inline="always", error_model="numpy")
    def _obstacles(P, U, acc, fp, centers, radii, wpts, wnorm, lo, hi):
        """The circle and wall barriers of points lo … hi − 1 (q = b·n + i): (least clearance,
        max(b − nᵀu), max|b|, constraints, 1.0 if a robot sits on a circle's centre else 0.0)."""
        n = P.shape[1]
        gamma, cut, half = fp[GAMMA], fp[CUTOFF], fp[HALF]
        clear = math.inf
        oworst, obmax, ocount = -math.inf, 0.0, 0
        if radii.shape[0] == 0 and wpts.shape[0] == 0:
            return clear, oworst, obmax, ocount, 0.0
        b = lo // n
        i = lo - b * n
        for q in range(lo, hi):
            x, y, vx, vy = P[b, i, 0], P[b, i, 1], P[b, i, 2], P[b, i, 3]
            for c in range(radii.shape[0]):
                d0, d1 = x - centers[c, 0], y - centers[c, 1]
                r = math.hypot(d0, d1)
                gap = (r - radii[c]) - half
                clear = min(clear, gap)
                if gap < cut:
                    sep = radii[c] + half
                    if r <= R_COINCIDENT * sep:
                        return clear, oworst, obmax, ocount, 1.0
                    n0, n1, bb = _barrier_b(r, d0, d1, vx, vy, acc[q], sep, gamma)
                    oworst = max(oworst, bb - (n0 * U[b, i, 0] + n1 * U[b, i, 1]))
                    obmax = max(obmax, abs(bb))
                    ocount += 1
            for w in range(wpts.shape[0]):
                d0, d1 = x - wpts[w, 0], y - wpts[w, 1]
                gap = (d0 * wnorm[w, 0] + d1 * wnorm[w, 1]) - half  # wall_gaps, with the normal as packed
                clear = min(clear, gap)
                if gap < cut:  # wall_barrier normalises the normal
                    ln = math.hypot(wnorm[w, 0], wnorm[w, 1])
                    m0, m1 = wnorm[w, 0] / ln, wnorm[w, 1] / ln
                    dd = (d0 * m0 + d1 * m1) - half
                    root = math.sqrt(2.0 * acc[q] * abs(dd))
                    s = -root if dd < 0.0 else root
                    rdot = m0 * vx + m1 * vy
                    divisor = max(abs(s), S_FLOOR * math.sqrt(2.0 * acc[q] * half) + S_FLOOR_ABS)
                    bb = -gamma * (s + rdot) - acc[q] * rdot / divisor
                    oworst = max(oworst, bb - (m0 * U[b, i, 0] + m1 * U[b, i, 1]))
                    obmax = max(obmax, abs(bb))
                    ocount += 1
            i += 1
            if i == n:
                i = 0
                b += 1
        return clear, oworst, obmax, ocount, 0.0

    @njit(cache=True, inline="always", error_model="numpy")
    def _finish(P, fp, ci, cj, seg, r2min, kmin, worst, bmax, clear, oworst, obmax, ocount, out_gap, out_clear,
                out_count, k):
        """:func:`check`'s verdict from the parts' combined values, and on True the call's record."""
        B, n = P.shape[0], P.shape[1]
        Q = P.reshape(B * n, P.shape[2])
        count = 0
        for b in range(B):
            count += seg[b]
        rmin = math.inf  # the closest pair's np.hypot (apply's r), bit for bit
        if kmin >= 0:
            rmin = math.hypot(Q[ci[kmin], 0] - Q[cj[kmin], 0], Q[ci[kmin], 1] - Q[cj[kmin], 1])
        if count and worst > VIOLATION_RTOL * (bmax + fp[A_SCALE]):
            return False
        if ocount and oworst > VIOLATION_RTOL * (obmax + fp[A_SCALE]):
            return False
        out_gap[k] = rmin - fp[DS]
        out_clear[k] = clear
        out_count[k] = count + ocount
        return True

    @njit(cache=True, error_model="numpy")
    def check(P, U, acc, fp, ci, cj, seg, rebuilt, ref, centers, radii, wpts, wnorm, out_gap, out_clear, out_count,
              k):
        """Whether ``SafetyFilter.apply`` would return û = U unchanged for the stage state P (B, n, ≥ 4:
        x, y, v cos θ, v sin θ per point: finite exactly when x, y, θ, v are), and if so
        the call's record in slot k of ``out_gap`` (min ‖pᵢ − pⱼ‖ − Dₛ over the candidates, +inf: none),
        ``out_clear`` (min obstacle clearance, +inf: none) and ``out_count`` (constraints).  False —
        apply must answer the call — when a value is non-finite, the grown cutoff is too small for
        the speeds, a robot moved more than skin/2 since its member's list was built (``ref``, the
        positions then) and its list cannot be rebuilt here, two robots or a robot and a circle's
        centre coincide, or a barrier condition is violated beyond ``VIOLATION_RTOL·(max|b| + max aᵢ)``.

        Candidates: member b's list is ci, cj[b·cap : b·cap + seg[b]] (global indices; cap = len/B).
        A member whose robot moved more than skin/2 since its build gets its list rebuilt here
        (:func:`build_pairs` at cutoff + skin, ``NeighbourList.pairs``'s rule), ``ref`` its robots' rows
        updated and ``rebuilt[b]`` counted — after the finiteness and cutoff tests, as apply orders them."""
        if not _prepare(P, U, fp, ci, cj, seg, rebuilt, ref):
            return False
        r2min, kmin, worst, bmax, bad = _pairs(P, U, acc, fp, ci, cj, seg)
        if bad != 0.0:
            return False
        clear, oworst, obmax, ocount, bad = _obstacles(P, U, acc, fp, centers, radii, wpts, wnorm, 0,
                                                       P.shape[0] * P.shape[1])
        if bad != 0.0:
            return False
        return _finish(P, fp, ci, cj, seg, r2min, kmin, worst, bmax, clear, oworst, obmax, ocount, out_gap, out_clear,
                       out_count, k)

    @njit(cache=True, error_model="numpy")
    def check_chunk(P, U, acc, fp, ci, cj, seg, ref, centers, radii, wpts, wnorm, lo, hi, c, parts, moved, deferred):
        """The share of :func:`check` that points lo … hi − 1 (q = b·n + i) own, run by the thread that has just
        computed their laws (the threaded filtered kernel; :func:`check_combine` finishes the call): into
        ``parts[c]`` (slots ``PART_*``) the reductions over the points, the pair barriers of the candidates
        with both robots in [lo, hi), and the points' circle and wall barriers; into ``moved[c, b]`` each
        member's largest displacement² since its list was built; the slots of candidates (i, j) with
        j ≥ hi into ``deferred`` from ``parts[c, PART_DSTART]`` on (only the member holding point hi − 1 has
        them: every other member ends below hi).  The pairs use the lists as they are: a list that the
        call must rebuild makes :func:`check_combine` evaluate every pair again."""
        B, n = P.shape[0], P.shape[1]
        for b in range(B):
            moved[c, b] = 0.0
        total, vmax2 = _reduce(P, U, ref, lo, hi, moved[c])
        Q = P.reshape(B * n, P.shape[2])
        V = U.reshape(B * n, 2)
        cap = ci.shape[0] // B
        Ds, gamma = fp[DS], fp[GAMMA]
        inv_g, inv_g2 = 1.0 / gamma, 1.0 / (gamma * gamma)
        r2min, kmin, worst, bmax, bad = math.inf, -1, -math.inf, 0.0, 0.0
        dstart, nd = 0, 0
        if hi > lo and fp[LISTS] != 0.0:
            b_last = (hi - 1) // n
            for b in range(lo // n, b_last + 1):
                base = b * cap
                mine = ci[base:base + seg[b]]  # sorted by (i, j): the slots of i in [lo, hi) are one range
                k_lo = base + np.searchsorted(mine, lo)
                k_hi = base + np.searchsorted(mine, hi)
                if b == b_last:
                    dstart = k_lo
                r2min, kmin, worst, bmax, bad, nd = _slots(Q, V, acc, ci, cj, k_lo, k_hi, hi, Ds, gamma, inv_g, inv_g2,
                                                           r2min, kmin, worst, bmax, deferred, dstart, nd)
                if bad != 0.0:
                    break
        clear, oworst, obmax, ocount, obad = _obstacles(P, U, acc, fp, centers, radii, wpts, wnorm, lo, hi)
        row = parts[c]
        row[PART_TOTAL], row[PART_VMAX2], row[PART_R2MIN], row[PART_KMIN] = total, vmax2, r2min, kmin
        row[PART_WORST], row[PART_BMAX], row[PART_BAD] = worst, bmax, bad
        row[PART_CLEAR], row[PART_OWORST], row[PART_OBMAX], row[PART_OCOUNT] = clear, oworst, obmax, ocount
        row[PART_OBAD], row[PART_DSTART], row[PART_NDEFER] = obad, dstart, nd

    @njit(cache=True, error_model="numpy")
    def check_combine(P, U, acc, fp, ci, cj, seg, rebuilt, ref, centers, radii, wpts, wnorm, out_gap, out_clear,
                      out_count, k, parts, moved, deferred, par):
        """:func:`check` from the ``par`` chunks' shares (:func:`check_chunk`, chunks covering every point once):
        the same verdict, record and rebuilt lists, bit for bit — minima and maxima are exact, the closest
        pair is the least Δx² + Δy² at the lowest slot as the serial loop keeps it, and a rebuilt list has
        all its pairs evaluated again — except that the finiteness test sums the chunks' partial sums (it
        can differ only when a partial sum overflows: values near 1e308, far beyond any divergence bound)."""
        if fp[LISTS] == 0.0:
            return False
        B, n = P.shape[0], P.shape[1]
        total, vmax2 = 0.0, 0.0
        mv = np.zeros(B)
        for c in range(par):
            total += parts[c, PART_TOTAL]
            vmax2 = max(vmax2, parts[c, PART_VMAX2])
            for b in range(B):
                mv[b] = max(mv[b], moved[c, b])
        ok, built = _lists(P, fp, ci, cj, seg, rebuilt, ref, total, vmax2, mv)
        if not ok:
            return False
        if built:  # the chunks' pairs were the old lists'
            r2min, kmin, worst, bmax, bad = _pairs(P, U, acc, fp, ci, cj, seg)
            if bad != 0.0:
                return False
        else:
            Q = P.reshape(B * n, P.shape[2])
            V = U.reshape(B * n, 2)
            Ds, gamma = fp[DS], fp[GAMMA]
            inv_g, inv_g2 = 1.0 / gamma, 1.0 / (gamma * gamma)
            r2min, kmin, worst, bmax = math.inf, -1, -math.inf, 0.0
            for c in range(par):
                if parts[c, PART_BAD] != 0.0:
                    return False
                r2, k2 = parts[c, PART_R2MIN], int(parts[c, PART_KMIN])
                if r2 < r2min or (r2 == r2min and k2 < kmin):
                    r2min, kmin = r2, k2
                worst, bmax = max(worst, parts[c, PART_WORST]), max(bmax, parts[c, PART_BMAX])
            for c in range(par):  # the pairs across a chunk's upper edge
                ds = int(parts[c, PART_DSTART])
                for t in range(int(parts[c, PART_NDEFER])):
                    k2 = deferred[ds + t]
                    r2, code, val, ab = _pair(Q, V, acc, ci[k2], cj[k2], Ds, gamma, inv_g, inv_g2)
                    if r2 < r2min or (r2 == r2min and k2 < kmin):
                        r2min, kmin = r2, k2
                    if code == 2:
                        return False
                    if code == 1:
                        worst = max(worst, val)
                        bmax = max(bmax, ab)
        clear, oworst, obmax, ocount = math.inf, -math.inf, 0.0, 0
        for c in range(par):
            if parts[c, PART_OBAD] != 0.0:
                return False
            clear = min(clear, parts[c, PART_CLEAR])
            oworst, obmax = max(oworst, parts[c, PART_OWORST]), max(obmax, parts[c, PART_OBMAX])
            ocount += int(parts[c, PART_OCOUNT])
        return _finish(P, fp, ci, cj, seg, r2min, kmin, worst, bmax, clear, oworst, obmax, ocount, out_gap, out_clear,
                       out_count, k)
