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

``fp`` (float parameters, :func:`parameters`): Dₛ, γ, the cutoff in use, the skin, 1.0 when the
cutoff grows with the speeds (``cutoff=None``), min aᵢ, Dₛ/2, max aᵢ.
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
DS, GAMMA, CUTOFF, SKIN, GROWN, A_MIN, HALF, A_SCALE = range(8)


def parameters(f, cutoff: float, acc: np.ndarray) -> np.ndarray:
    """The ``fp`` array of filter ``f`` with the cutoff in use and the tiled accelerations."""
    return np.array([f.radius, f.gain, cutoff, f.skin, 1.0 if f.cutoff is None else 0.0,
                     float(np.min(acc)), 0.5 * f.radius, float(np.max(acc))])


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
    def check(P, U, acc, fp, ci, cj, ref, centers, radii, wpts, wnorm, out_gap, out_clear, out_count, k):
        """Whether ``SafetyFilter.apply`` would return û = U unchanged for the stage state P (B, n, ≥ 4:
        x, y, v cos θ, v sin θ per point: finite exactly when x, y, θ, v are), and if so
        the call's record in slot k of ``out_gap`` (min ‖pᵢ − pⱼ‖ − Dₛ over the candidates, +inf: none),
        ``out_clear`` (min obstacle clearance, +inf: none) and ``out_count`` (constraints).  False —
        apply must answer the call — when a value is non-finite, the grown cutoff is too small for
        the speeds, a robot moved more than skin/2 since its member's list was built (``ref``, the
        positions then), two robots or a robot and a circle's centre coincide, or a barrier
        condition is violated beyond ``VIOLATION_RTOL·(max|b| + max aᵢ)``."""
        B, n = P.shape[0], P.shape[1]
        Ds, gamma, cut, skin, half = fp[DS], fp[GAMMA], fp[CUTOFF], fp[SKIN], fp[HALF]
        limit = 0.25 * skin * skin
        vmax2 = 0.0
        total = 0.0  # a sum is finite only when every term is (apply's test; the states stay far below overflow)
        for b in range(B):
            for i in range(n):
                total += ((P[b, i, 0] + P[b, i, 1]) + (P[b, i, 2] + P[b, i, 3])) + (U[b, i, 0] + U[b, i, 1])
                q = b * n + i
                d0 = P[b, i, 0] - ref[q, 0]
                d1 = P[b, i, 1] - ref[q, 1]
                if d0 * d0 + d1 * d1 > limit:
                    return False
                vv = P[b, i, 2] * P[b, i, 2] + P[b, i, 3] * P[b, i, 3]
                if vv > vmax2:
                    vmax2 = vv
        if not math.isfinite(total):
            return False
        if fp[GROWN] != 0.0:  # SafetyFilter.needed_cutoff
            closing = 2.0 * math.sqrt(vmax2)
            need = Ds + max(3.0 * Ds, closing * closing / (4.0 * fp[A_MIN]) + closing / gamma)
            if need > cut:
                return False
        rmin = math.inf
        worst, bmax = -math.inf, 0.0
        for k2 in range(ci.shape[0]):
            gi, gj = ci[k2], cj[k2]
            bi, ii = gi // n, gi % n
            bj, jj = gj // n, gj % n
            d0 = P[bi, ii, 0] - P[bj, jj, 0]
            d1 = P[bi, ii, 1] - P[bj, jj, 1]
            r = math.hypot(d0, d1)
            if r <= R_COINCIDENT * Ds:
                return False
            rmin = min(rmin, r)
            alpha = acc[gi] + acc[gj]
            n0, n1, bb = _barrier_b(r, d0, d1, P[bi, ii, 2] - P[bj, jj, 2], P[bi, ii, 3] - P[bj, jj, 3], alpha, Ds,
                                    gamma)
            worst = max(worst, bb - (n0 * (U[bi, ii, 0] - U[bj, jj, 0]) + n1 * (U[bi, ii, 1] - U[bj, jj, 1])))
            bmax = max(bmax, abs(bb))
        count = ci.shape[0]
        if count and worst > VIOLATION_RTOL * (bmax + fp[A_SCALE]):
            return False
        clear = math.inf
        oworst, obmax, ocount = -math.inf, 0.0, 0
        for b in range(B):
            for i in range(n):
                q = b * n + i
                x, y, vx, vy = P[b, i, 0], P[b, i, 1], P[b, i, 2], P[b, i, 3]
                for c in range(radii.shape[0]):
                    d0, d1 = x - centers[c, 0], y - centers[c, 1]
                    r = math.hypot(d0, d1)
                    gap = (r - radii[c]) - half
                    clear = min(clear, gap)
                    if gap < cut:
                        sep = radii[c] + half
                        if r <= R_COINCIDENT * sep:
                            return False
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
        if ocount and oworst > VIOLATION_RTOL * (obmax + fp[A_SCALE]):
            return False
        out_gap[k] = rmin - Ds
        out_clear[k] = clear
        out_count[k] = count + ocount
        return True
