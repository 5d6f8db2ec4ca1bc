"""The least-squares projections of the safety filter: ``min ‖u − û‖²`` subject to linear
inequalities, from closed forms for one constraint to a dense QP (DAQP) for many.

- :func:`project_halfspace`, :func:`project_pair`: one constraint, closed form, vectorised.
- :func:`solve_2d`: many independent 2-variable problems at once, exactly, by enumerating the
  candidate optima (the decentralised filter: one problem per robot).
- :func:`solve_dense_qp`: one dense QP through ``qpsolvers.solve_qp(..., solver="daqp")``
  (Arnström, Bemporad & Axehill, "A dual active-set solver for embedded quadratic programming
  using recursive LDLᵀ updates", IEEE TAC 67(8), 2022), with a slack fallback that measures by
  how much an infeasible problem is infeasible; :func:`solve_sparse_qp` the same with sparse
  matrices through Clarabel, for large problems.  qpsolvers is imported inside them.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: solve_2d: a candidate is feasible when ``aₖᵀu ≥ bₖ − tol`` for every constraint, with
#: ``tol = SOLVE_2D_RTOL · (max_k |bₖ| + ‖û‖)`` per problem, the constraints normalised to ‖aₖ‖ = 1.
SOLVE_2D_RTOL = 1e-9
#: solve_2d: two normalised constraint lines with ``|sin angle| ≤ PARALLEL`` are parallel (skipped).
PARALLEL = 1e-12
#: solve_2d: the candidate arrays of one chunk hold at most this many floats.
_CHUNK_FLOATS = 2_000_000
#: solve_dense_qp: the weight M of the slacks in the fallback problem.
SLACK_WEIGHT = 1e6


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def project_halfspace(u_hat, a, b) -> np.ndarray:
    """``argmin ‖u − û‖ s.t. aᵀu ≥ b`` = ``û + max(0, b − aᵀû)/‖a‖² · a`` (closed form).

    u_hat, a : (..., 2); b : (...).  Exact for a ≠ 0; where a = 0 the constraint is ``0 ≥ b``,
    which no u changes, and û is returned.
    """
    u_hat = np.asarray(u_hat, dtype=float)
    a = np.asarray(a, dtype=float)
    aa = _dot(a, a)
    step = np.maximum(0.0, np.asarray(b, dtype=float) - _dot(a, u_hat)) / np.where(aa > 0.0, aa, np.inf)
    return u_hat + step[..., None] * a


def project_pair(u_i, u_j, a, b) -> tuple[np.ndarray, np.ndarray]:
    """The minimum-norm correction of two robots for ``aᵀ(uᵢ − uⱼ) ≥ b``:
    ``δ = max(0, b − aᵀ(ûᵢ − ûⱼ))/(2‖a‖²)``, ``uᵢ = ûᵢ + δa``, ``uⱼ = ûⱼ − δa`` — the projection
    of (ûᵢ, ûⱼ) onto the half-space of R⁴ with normal (a, −a) of squared norm 2‖a‖².

    u_i, u_j, a : (..., 2); b : (...).  Returns ``(uᵢ, uⱼ)``; a = 0 leaves them unchanged.
    """
    u_i = np.asarray(u_i, dtype=float)
    u_j = np.asarray(u_j, dtype=float)
    a = np.asarray(a, dtype=float)
    aa = _dot(a, a)
    delta = np.maximum(0.0, np.asarray(b, dtype=float) - _dot(a, u_i - u_j)) / np.where(aa > 0.0, 2.0 * aa, np.inf)
    step = delta[..., None] * a
    return u_i + step, u_j - step


def solve_2d(u_hat, A, b, mask=None) -> tuple[np.ndarray, np.ndarray]:
    """Exactly ``min ‖u − û‖²`` s.t. ``A_k u ≥ b_k`` for the k where ``mask``, for m independent
    2-variable problems at once (no Python loop over problems).

    u_hat (m, 2); A (m, K, 2); b (m, K); mask (m, K) bool (None: all).  Returns ``(u, feasible)``:
    u (m, 2) the optimum, feasible (m,) bool; where no feasible u exists, feasible is False and u
    is û (the caller decides what to do).

    In 2-D the optimum is û (when feasible), the projection of û onto one constraint's line, or
    the intersection of two constraint lines (its active set, reduced by Carathéodory to at most
    two linearly independent constraints with positive multipliers), and one of these is
    violated at û (else ``‖u* − û‖² = Σλₖ(bₖ − aₖᵀû) ≤ 0``).  So for an infeasible û the
    candidates — the projections onto the violated lines and the intersections of a violated
    line with any other non-parallel one (``|sin angle| > 1e-12``) — contain the optimum of every
    feasible problem; the closest feasible candidate is it.  Feasible means ``aₖᵀu ≥ bₖ − tol`` for
    all k, the rows normalised to ‖aₖ‖ = 1 and ``tol = 1e-9·(max_k |bₖ| + ‖û‖)`` per problem
    (relative to the problem's acceleration scale).  A masked row with aₖ = 0 is ``0 ≥ bₖ``: it
    makes the problem infeasible when bₖ > tol.  Problems whose û is feasible are answered
    without enumerating; the others in chunks of bounded memory.
    """
    u_hat = np.asarray(u_hat, dtype=float)
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    m, K = b.shape
    mask = np.ones((m, K), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    u = u_hat.copy()
    feasible = np.ones(m, dtype=bool)
    if m == 0 or K == 0:
        return u, feasible
    norm = np.hypot(A[..., 0], A[..., 1])
    valid = mask & (norm > 0.0)
    safe = np.where(valid, norm, 1.0)
    An = np.where(valid[..., None], A / safe[..., None], 0.0)
    bn = np.where(valid, b / safe, -np.inf)
    scale = np.max(np.where(valid, np.abs(bn), 0.0), axis=1) + np.hypot(u_hat[:, 0], u_hat[:, 1])
    tol = SOLVE_2D_RTOL * scale
    degenerate = mask & ~(norm > 0.0) & (np.where(mask, b, 0.0) > tol[:, None])
    feasible &= ~np.any(degenerate, axis=1)
    violated = valid & (_dot(An, u_hat[:, None, :]) < bn - tol[:, None])
    todo = np.flatnonzero(np.any(violated, axis=1) & feasible)
    if len(todo) == 0:
        return u, feasible
    # compact: per problem the violated rows first, then the other valid ones; as many columns
    # as the most constrained problem, the first V of them (V the most violated rows) generating
    # candidates: the optimum lies on a constraint violated at û (Σλₖ(bₖ − aₖᵀû) = ‖u* − û‖² > 0)
    rank = np.where(violated[todo], 0, np.where(valid[todo], 1, 2))
    order = np.argsort(rank, axis=1, kind="stable")
    Kc = int(np.max(np.sum(valid[todo], axis=1)))
    V = int(np.max(np.sum(violated[todo], axis=1)))
    order = order[:, :Kc]
    An_c = np.take_along_axis(An[todo], order[..., None], axis=1)
    bn_c = np.take_along_axis(bn[todo], order, axis=1)
    valid_c = np.take_along_axis(valid[todo], order, axis=1)
    ki, kj = np.triu_indices(Kc, k=1)
    first = ki < V
    ki, kj = ki[first], kj[first]
    n_cand = V + len(ki)
    chunk = max(1, _CHUNK_FLOATS // (n_cand * (Kc + 2)))
    for start in range(0, len(todo), chunk):
        rows = todo[start:start + chunk]
        sl = slice(start, start + chunk)
        uh, a_, ok_ = u_hat[rows], An_c[sl], valid_c[sl]
        b_ = np.where(ok_, bn_c[sl], 0.0)
        # the projections onto the lines of the first V rows: û + (bₖ − aₖᵀû) aₖ (‖aₖ‖ = 1)
        av, bv = a_[:, :V], b_[:, :V]
        proj = uh[:, None, :] + (bv - _dot(av, uh[:, None, :]))[..., None] * av
        # the intersections [aₖ; aₗ] u = [bₖ; bₗ] (k among the first V) by Cramer's rule
        ak, al, bk, bl = a_[:, ki], a_[:, kj], b_[:, ki], b_[:, kj]
        det = ak[..., 0] * al[..., 1] - ak[..., 1] * al[..., 0]
        independent = ok_[:, ki] & ok_[:, kj] & (np.abs(det) > PARALLEL)
        sdet = np.where(independent, det, 1.0)
        cand = np.concatenate((proj, np.stack(((bk * al[..., 1] - bl * ak[..., 1]) / sdet,
                                               (ak[..., 0] * bl - al[..., 0] * bk) / sdet), axis=-1)), axis=1)
        cand_ok = np.concatenate((ok_[:, :V], independent), axis=1)
        # every row at every candidate: (m, C, Kc); invalid rows are never binding
        slack = np.matmul(cand, np.swapaxes(a_, 1, 2)) - b_[:, None, :]
        slack[np.broadcast_to(~ok_[:, None, :], slack.shape)] = np.inf
        feas = cand_ok & (np.min(slack, axis=2) >= -tol[rows][:, None])
        d = cand - uh[:, None, :]
        dist = np.where(feas, d[..., 0] ** 2 + d[..., 1] ** 2, np.inf)
        best = np.argmin(dist, axis=1)
        pick = np.arange(len(rows))
        found = np.isfinite(dist[pick, best])
        u[rows] = np.where(found[:, None], cand[pick, best], uh)
        feasible[rows] = found
    return u, feasible


class DenseQPSolution(NamedTuple):
    """The answer of :func:`solve_dense_qp`.

    x     : the minimiser (N,) — of the QP when ``ok``, else of the slack problem;
    ok    : DAQP solved the QP itself (x satisfies G x ≤ h to its tolerance);
    slack : 0 when ok, else the largest slack ``max sₖ`` of the slack problem [units of h] —
            a slack above the caller's tolerance means the QP is infeasible.
    """

    x: np.ndarray
    ok: bool
    slack: float


def solve_dense_qp(u_hat, G, h, **settings) -> DenseQPSolution:
    """``min ½‖x − x̂‖²`` s.t. ``G x ≤ h`` with DAQP: ``qpsolvers.solve_qp(P = I, q = −x̂, G, h,
    solver="daqp")``.

    u_hat = x̂ (N,); G (M, N); h (M,).  ``settings`` go to DAQP (default ``primal_tol=1e-10``).
    When DAQP reports the problem infeasible, fails, or returns a point violating ``G x ≤ h`` by
    more than ``1e-7·(1 + max|h|)``, the slack problem

        min ½‖x − x̂‖² + ½·M‖s‖²   s.t.   G x − s ≤ h,  s ≥ 0,   M = 1e6,

    (always feasible) is solved instead and its largest slack reported: ``ok = False`` and
    ``slack = max sₖ``, so the caller decides (a slack above a small tolerance = infeasible; a
    feasible QP that DAQP failed on gives slacks of order λ/M, λ its multipliers).
    """
    return _solve_qp(u_hat, G, h, "daqp", {"primal_tol": 1e-10, **settings})


def solve_sparse_qp(u_hat, G, h, **settings) -> DenseQPSolution:
    """:func:`solve_dense_qp` for large problems: the same QP and slack fallback with sparse
    matrices (G any scipy.sparse matrix or array) through ``qpsolvers.solve_qp(...,
    solver="clarabel")`` (Goulart & Chen, "Clarabel: an interior-point solver for conic programs
    with quadratic objectives", arXiv:2405.12762, 2024).  An interior-point answer, accurate to
    Clarabel's tolerances (``settings``; defaults ``tol_gap_abs = tol_gap_rel = tol_feas = 1e-10``)
    rather than exact like DAQP's active set; the filter uses it for components with more than
    ``filter.DENSE_MAX_ROBOTS`` robots, where a dense active-set solve grows like N³ (DAQP: 0.7 s
    on 800 variables, Clarabel 40 ms)."""
    return _solve_qp(u_hat, G, h, "clarabel",
                     {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, **settings})


def _solve_qp(u_hat, G, h, solver: str, settings: dict) -> DenseQPSolution:
    import warnings

    import scipy.sparse as sp
    from qpsolvers import solve_qp

    x_hat = np.asarray(u_hat, dtype=float).ravel()
    N = len(x_hat)
    h = np.asarray(h, dtype=float).ravel()
    M = len(h)
    sparse = solver != "daqp"
    G = sp.csc_matrix(G) if sparse else np.asarray(G, dtype=float).reshape(M, N)
    if M == 0:
        return DenseQPSolution(x_hat.copy(), True, 0.0)
    eye = (lambda k: sp.eye(k, format="csc")) if sparse else np.eye
    tol = 1e-7 * (1.0 + float(np.max(np.abs(h))))
    with warnings.catch_warnings():  # qpsolvers warns when a solver gives up; we report it
        warnings.simplefilter("ignore")
        x = solve_qp(eye(N), -x_hat, G, h, solver=solver, **settings)
        if x is not None and np.all(np.isfinite(x)) and float(np.max(G @ x - h)) <= tol:
            return DenseQPSolution(np.asarray(x, dtype=float), True, 0.0)
        if sparse:
            P = sp.diags(np.concatenate((np.ones(N), np.full(M, SLACK_WEIGHT))), format="csc")
            Gs = sp.bmat([[G, -eye(M)], [None, -eye(M)]], format="csc")
        else:
            P = np.diag(np.concatenate((np.ones(N), np.full(M, SLACK_WEIGHT))))
            Gs = np.block([[G, -np.eye(M)], [np.zeros((M, N)), -np.eye(M)]])
        q = np.concatenate((-x_hat, np.zeros(M)))
        z = solve_qp(P, q, Gs, np.concatenate((h, np.zeros(M))), solver=solver, **settings)
    if z is None or not np.all(np.isfinite(z)):
        return DenseQPSolution(x_hat.copy(), False, float("inf"))
    x, s = z[:N], z[N:]
    return DenseQPSolution(np.asarray(x, dtype=float), False, float(max(np.max(s), np.max(G @ x - h), 0.0)))
