"""The control-barrier-function safety filter of a swarm of feedback-linearised unicycles.

After the linearisation (2.5) every robot is a planar double integrator ``p̈ᵢ = uᵢ``
(:mod:`cortege.model`; pᵢ its position, vᵢ = ṗᵢ = ``planar_velocity(X)``).  The filter replaces
the nominal accelerations û by the closest u in the least-squares sense,

    min Σᵢ ‖uᵢ − ûᵢ‖²   s.t.   ḣₖ(u) ≥ −γ hₖ  for every barrier k,

the barriers being those of :mod:`cortege.safety.barriers` (Wang, Ames & Egerstedt, IEEE T-RO
33(3), 2017): one per pair of robots closer than the cutoff (``nᵀ(uᵢ − uⱼ) ≥ b``) and one per
robot and obstacle closer than the cutoff (``nᵀuᵢ ≥ b``).  Forward invariance of every hₖ ≥ 0
keeps the pairs at least Dₛ = ``radius`` apart and the robots' discs (radius Dₛ/2) off the
obstacles, as long as the problem is feasible and the cutoff is large enough (``cutoff``).

Two modes:

- ``centralised``: one QP per step over all robots (of all batch members: the problems of
  different members share no constraint), solved exactly by a working set.  W starts as the
  constraints û violates.  Repeat: the robots linked by W's constraints form connected
  components (``scipy.sparse.csgraph.connected_components``); a component with one constraint is
  solved in closed form (:func:`~cortege.safety.solvers.project_pair`,
  :func:`~cortege.safety.solvers.project_halfspace`, vectorised across components), the others by
  :func:`~cortege.safety.solvers.solve_dense_qp` (DAQP) on the component's robots, or
  :func:`~cortege.safety.solvers.solve_sparse_qp` (Clarabel) for components of more than
  ``DENSE_MAX_ROBOTS`` robots (a jam), where a dense active set costs seconds (a Python loop over
  those components only); every constraint is re-evaluated at the new u and the violated ones
  join W.  Each W-problem is a relaxation of the full problem (fewer constraints, same
  objective), so its optimum, once it satisfies every constraint, is the full optimum: the
  result is exact (to DAQP's active-set precision; to Clarabel's tolerances for jams), not an
  approximation.  W only grows, so this ends; after ``MAX_ITERATIONS``
  rounds the robots of the still violated constraints are treated as infeasible.
- ``decentralised``: each robot keeps its share of each pair constraint, weighted by the braking
  accelerations (Wang et al. 2017, §IV-B): robot i ``nᵀuᵢ ≥ (aᵢ/α) b``, robot j
  ``(−n)ᵀuⱼ ≥ (aⱼ/α) b`` (they add up to the pair constraint), plus its own obstacle
  constraints, over its ``max_neighbours`` nearest neighbours within the cutoff (the answer of
  :func:`~cortege.safety.neighbours.nearest`, taken from the same Verlet lists as the centralised
  mode, so no tree is built per call); every robot's
  2-variable problem is solved exactly by :func:`~cortege.safety.solvers.solve_2d`, all robots at
  once.  The pair guarantee needs both robots to see each other: a truncated neighbour list
  (counted in ``stats.truncated``) can break it.

Infeasible problems (a centralised component whose slack exceeds ``SLACK_RTOL`` times its
acceleration scale, a decentralised robot without a feasible u, or the iteration cap) are never
given û: their robots get the explicit safe stop ``u = −aᵢ vᵢ/max(‖vᵢ‖, stop_speed)`` — full
braking along the velocity, the braking the barrier assumes, linear below ``stop_speed`` — and
are counted (``stats.infeasible`` problems, ``stats.stopped`` robot-calls, ``FilterStep``).  In
the centralised mode an infeasible component first gives up only on its robots that are
infeasible on their own (their obstacle constraints alone, e.g. squeezed between two
obstacles), when there are such, and solves the rest again; a stopped robot's u is then a
constant in its remaining constraints, which the other robots satisfy.  The safe stop is not
certified: the barrier's α = aᵢ + aⱼ assumes braking along the line of centres.

Deadlock breaking (a symmetric head-on swap otherwise stops both robots for ever): before
solving, for each pair with ``h < h₀ = √(2αDₛ)`` whose barrier condition û violates (so a
formation that keeps its barriers is never perturbed), ûᵢ gets
``bias·aᵢ·min(1, 1 − h/h₀)·R(−90°)(−n)``, a push to the right of the direction towards j; j gets
the mirror ``bias·aⱼ·min(1, 1 − h/h₀)·R(−90°)(n)``, so both keep right (a deterministic
right-hand rule; ``bias = 0`` turns it off).  The push is a change of the nominal, not of the
constraints, so safety is untouched; the intervention mask compares u with the unperturbed û.
A robot whose nominal violates an obstacle's condition gets the same push, bias·aᵢ·R(−90°)(−n)
(n from the obstacle to the robot), so it goes round a circle in its way instead of stopping.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..checks import finite_number
from ..model import planar_velocity
from .barriers import R_COINCIDENT, circle_barrier, pair_barrier, wall_barrier
from .neighbours import NeighbourList, nearest_from_pairs
from .obstacles import check_obstacles, circle_gaps, pack, wall_gaps
from .solvers import project_halfspace, project_pair, solve_2d, solve_dense_qp, solve_sparse_qp

MODES = ("centralised", "decentralised")
#: the working set's rounds before the remaining violations are treated as infeasible
MAX_ITERATIONS = 50
#: a constraint is violated when ``b − nᵀΔu > VIOLATION_RTOL·(|b| + max aᵢ)``
VIOLATION_RTOL = 1e-9
#: components with more robots go to the sparse interior-point QP (Clarabel) instead of DAQP: on a
#: jammed lattice (bench/ scale, this machine) DAQP took 0.06 / 0.13 / 0.97 / 3.7 / 18 ms at 10 / 20 /
#: 40 / 60 / 100 robots, Clarabel 0.31 / 0.48 / 1.07 / 1.6 / 4.2 ms: they cross near 40
DENSE_MAX_ROBOTS = 40
#: a dense component is infeasible when its largest slack exceeds ``SLACK_RTOL·(max aᵢ + max|b|)``
SLACK_RTOL = 1e-5
#: a constraint is binding (active) when ``nᵀΔu − b ≤ ACTIVE_RTOL·(|b| + max aᵢ)``
ACTIVE_RTOL = 1e-6
#: the far-active diagnostic: an active constraint farther apart than this fraction of the cutoff
FAR_FRACTION = 0.8
#: the default cutoff, in units of Dₛ
DEFAULT_CUTOFF = 4.0
#: coincident robots i < j get n = (cos φ, sin φ), φ = GOLDEN_ANGLE·(i + 2j) (−n seen from j)
GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def _right(w: np.ndarray) -> np.ndarray:
    """R(−90°) w: w turned clockwise, (x, y) → (y, −x)."""
    return np.stack((w[..., 1], -w[..., 0]), axis=-1)


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def coincident_direction(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """The deterministic n of coincident robots i, j (local indices), shape (..., 2): for i < j
    ``(cos φ, sin φ)``, φ = golden angle·(i + 2j), and its opposite seen from j (n(j, i) = −n(i, j))."""
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    phi = GOLDEN_ANGLE * (lo + 2.0 * hi)
    sign = np.where(i < j, 1.0, -1.0)
    return sign[..., None] * np.stack((np.cos(phi), np.sin(phi)), axis=-1)


def safe_stop(v: np.ndarray, a: np.ndarray, stop_speed: float) -> np.ndarray:
    """``u = −a v/max(‖v‖, stop_speed)``: braking at a along the velocity, linear in v below
    ``stop_speed`` (so it is continuous and does not chatter at rest).  v (..., 2), a (...)."""
    speed = np.hypot(v[..., 0], v[..., 1])
    return -(a / np.maximum(speed, stop_speed))[..., None] * v


@dataclass(frozen=True, eq=False)
class FilterStep:
    """What one :meth:`SafetyFilter.apply` did, per robot, boolean masks (batch, n):

    active     : ``‖u − û‖ > epsilon`` (û the unperturbed nominal, before deadlock breaking);
    infeasible : the robot belonged to a problem with no feasible u and was given up on (in an
                 infeasible centralised component, the robots infeasible on their own when there
                 are such, else the whole component; the others are solved again);
    stopped    : it was given the safe stop — every infeasible robot is, so the two masks agree
                 (both kept: a caller may count stops and infeasibility separately)."""

    active: np.ndarray
    infeasible: np.ndarray
    stopped: np.ndarray

    def to_dict(self) -> dict:
        """The counts of robots in each mask and the shape."""
        return {"shape": list(self.active.shape), "active": int(np.sum(self.active)),
                "infeasible": int(np.sum(self.infeasible)), "stopped": int(np.sum(self.stopped))}


@dataclass(frozen=True)
class FilterStats:
    """The counters of a :class:`SafetyFilter` since construction or :meth:`~SafetyFilter.reset`.

    calls            : apply() calls;
    wall_times       : the wall time of each call [s] (derive per-step percentiles from it);
    rebuilds         : Verlet-list rebuilds (one list per batch member, both modes);
    constraints      : barrier constraints evaluated (pairs and obstacles, summed over calls);
    closed_form      : single-constraint problems solved in closed form;
    qp_solves        : QPs solved for components of several constraints (centralised);
    sparse_solves    : of these, the ones with more than DENSE_MAX_ROBOTS robots, solved by
                       Clarabel (sparse) rather than DAQP (dense);
    iterations       : working-set rounds (centralised);
    infeasible       : problems with no feasible u (a component, a robot, or the iteration cap);
    stopped          : robot-calls given the safe stop;
    filtered         : robot-calls with ‖u − û‖ > epsilon;
    truncated        : robot-calls whose neighbour list kept only max_neighbours (decentralised);
    far_active       : active constraints whose distance exceeded 0.8·cutoff (pairs: the centre
                       distance; obstacles: the gap) — a sign the cutoff is too small;
    min_pair_gap     : the smallest ‖pᵢ − pⱼ‖ − Dₛ over the evaluated pairs [m] (+inf: none);
    min_clearance    : the smallest obstacle clearance of any robot [m] (+inf: no obstacles).
    """

    calls: int = 0
    wall_times: tuple[float, ...] = ()
    rebuilds: int = 0
    constraints: int = 0
    closed_form: int = 0
    qp_solves: int = 0
    sparse_solves: int = 0
    iterations: int = 0
    infeasible: int = 0
    stopped: int = 0
    filtered: int = 0
    truncated: int = 0
    far_active: int = 0
    min_pair_gap: float = math.inf
    min_clearance: float = math.inf
    #: per call: the smallest ‖pᵢ − pⱼ‖ − Dₛ over the pairs within the cutoff (+inf: none) and the
    #: smallest obstacle clearance (+inf: none); the simulator's stage-1 calls are the states of its steps
    call_gaps: tuple[float, ...] = ()
    call_clearances: tuple[float, ...] = ()

    def wall_time_percentile(self, q: float) -> float:
        """The q-th percentile (0–100) of the per-call wall times [s]; nan before any call."""
        return float(np.percentile(self.wall_times, q)) if self.wall_times else math.nan

    def to_dict(self) -> dict:
        """JSON-ready: the counters, the wall times [s], and the minima (None when +inf)."""
        out = {name: getattr(self, name) for name in _COUNTERS}
        out["wall_times"] = list(self.wall_times)
        out["call_gaps"] = [_finite_or_none(x) for x in self.call_gaps]
        out["call_clearances"] = [_finite_or_none(x) for x in self.call_clearances]
        out["min_pair_gap"] = _finite_or_none(self.min_pair_gap)
        out["min_clearance"] = _finite_or_none(self.min_clearance)
        return out


#: the integer counters of FilterStats
_COUNTERS = ("calls", "rebuilds", "constraints", "closed_form", "qp_solves", "sparse_solves", "iterations",
             "infeasible", "stopped", "filtered", "truncated", "far_active")


class _Cache:
    """The mutable part of a frozen SafetyFilter: counters and neighbour lists."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.counts = dict.fromkeys(_COUNTERS, 0)
        self.wall_times: list[float] = []
        self.min_pair_gap = math.inf
        self.min_clearance = math.inf
        self.call_gaps: list[float] = []  # per call: min ‖pᵢ − pⱼ‖ − radius over the pairs within the cutoff
        self.call_clearances: list[float] = []  # per call: min obstacle clearance (of discs of radius/2)
        self.lists: list[NeighbourList] = []
        self.cutoff: float | None = None  # the grown cutoff when SafetyFilter.cutoff is None
        self.tiled: np.ndarray | None = None  # aᵢ of every (batch, robot), flattened
        self.tiled_n = 0
        self.arrays = None  # the obstacles as arrays, packed at the first call

    def add(self, name: str, value) -> None:
        self.counts[name] += int(value)


@dataclass(frozen=True)
class SafetyFilter:
    """A CBF safety filter (module docstring): ``u, step = filter.apply(X, u_hat)``.

    radius         : Dₛ [m], the smallest centre-to-centre distance (each robot a disc of Dₛ/2).
    acceleration   : aᵢ [m/s²], the braking the barrier assumes; one float, or one per robot (n,)
                     (stored as a tuple).
    gain           : γ [1/s] of ``ḣ ≥ −γh``.
    mode           : ``"centralised"`` or ``"decentralised"``.
    cutoff         : the neighbour radius [m] (pairs: centre distance; obstacles: the gap of the
                     robot's disc).  Pairs and obstacles beyond it get no constraint, so set it
                     above ``Dₛ + v_close²/(2α) + v_close/γ`` for the largest closing speed
                     v_close you expect (a pair farther than that has ``h ≥ γ⁻¹·`` its slack and
                     an inactive constraint); ``stats.far_active`` says when active constraints
                     come near it.  Must exceed ``radius``.  None: from the speeds seen — at each
                     call ``Dₛ + max(3Dₛ, (2v̄)²/(2α_min) + 2v̄/γ)`` with v̄ the largest current
                     speed (two robots closing head-on at v̄), grown (never shrunk) with 25 %
                     headroom when a call needs more (:attr:`effective_cutoff`).
    obstacles      : a sequence of :class:`~cortege.safety.obstacles.Circle` /
                     :class:`~cortege.safety.obstacles.Wall` (stored as a tuple).
    bias           : deadlock breaking (right-hand rule), a fraction of aᵢ; 0 turns it off.
    epsilon        : ‖u − û‖ [m/s²] above which a robot counts as filtered.
    max_neighbours : decentralised: the nearest neighbours each robot considers.
    stop_speed     : the safe stop brakes linearly below this speed [m/s].
    skin           : the Verlet skin of the neighbour lists [m]; None → Dₛ.  A member's list is
                     rebuilt when one of its robots moved more than skin/2.
    """

    radius: float
    acceleration: float | tuple[float, ...]
    gain: float = 1.0
    mode: str = "centralised"
    cutoff: float | None = None
    obstacles: tuple = ()
    bias: float = 0.05
    epsilon: float = 1e-6
    max_neighbours: int = 16
    stop_speed: float = 0.05
    skin: float | None = None
    _cache: _Cache = field(default_factory=_Cache, init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        p = "safety "
        set_ = object.__setattr__
        set_(self, "radius", finite_number(self.radius, "radius", prefix=p))
        try:
            acc = None if isinstance(self.acceleration, str) else np.asarray(self.acceleration, dtype=float)
        except (TypeError, ValueError):
            acc = None
        if acc is None or acc.ndim > 1 or acc.size == 0:
            raise ValueError(f"{p}`acceleration` must be one number or one per robot, each > 0 [m/s²]; "
                             f"got {self.acceleration!r}.")
        if acc.ndim == 0:
            set_(self, "acceleration", finite_number(float(acc), "acceleration", prefix=p))
        else:
            set_(self, "acceleration", tuple(finite_number(float(x), f"acceleration[{k}]", prefix=p)
                                             for k, x in enumerate(acc)))
        set_(self, "gain", finite_number(self.gain, "gain", prefix=p))
        if self.mode not in MODES:
            raise ValueError(f"{p}`mode` must be one of {', '.join(repr(m) for m in MODES)}; got {self.mode!r}.")
        if self.cutoff is not None:
            cutoff = finite_number(self.cutoff, "cutoff", prefix=p)
            if not cutoff > self.radius:
                raise ValueError(f"{p}`cutoff` must exceed `radius` = {self.radius:g} m (pairs closer than the cutoff "
                                 f"get a constraint; a few Dₛ is usual); got {cutoff!r}.")
            set_(self, "cutoff", cutoff)
        set_(self, "obstacles", check_obstacles(self.obstacles, "obstacles"))
        set_(self, "bias", finite_number(self.bias, "bias", minimum=0.0, strict=False, prefix=p))
        set_(self, "epsilon", finite_number(self.epsilon, "epsilon", minimum=0.0, strict=False, prefix=p))
        k = self.max_neighbours
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise ValueError(f"{p}`max_neighbours` must be an integer ≥ 1; got {k!r}.")
        set_(self, "max_neighbours", int(k))
        set_(self, "stop_speed", finite_number(self.stop_speed, "stop_speed", prefix=p))
        skin = self.radius if self.skin is None else finite_number(self.skin, "skin", minimum=0.0, strict=False, prefix=p)
        set_(self, "skin", skin)

    # ------------------------------------------------------------------ public
    @property
    def stats(self) -> FilterStats:
        """A snapshot of the counters (:class:`FilterStats`)."""
        c = self._cache
        return FilterStats(wall_times=tuple(c.wall_times), min_pair_gap=c.min_pair_gap,
                           min_clearance=c.min_clearance, call_gaps=tuple(c.call_gaps),
                           call_clearances=tuple(c.call_clearances), **c.counts)

    def reset(self) -> None:
        """Zero the counters and drop the neighbour lists."""
        self._cache.reset()

    @property
    def effective_cutoff(self) -> float:
        """The cutoff in use: the given one, or (``cutoff = None``) the largest the speeds have
        needed so far (4·Dₛ before the first call)."""
        if self.cutoff is not None:
            return self.cutoff
        return self._cache.cutoff if self._cache.cutoff is not None else DEFAULT_CUTOFF * self.radius

    def needed_cutoff(self, v: np.ndarray, a: np.ndarray) -> float:
        """The cutoff the speeds ``v`` (N, 2) need: ``Dₛ + max(3Dₛ, (2v̄)²/(2α_min) + 2v̄/γ)``, v̄ the
        fastest robot, α_min = 2 min aᵢ — a pair farther apart than this has h > 0 with room
        even closing head-on at 2v̄."""
        closing = 2.0 * float(np.sqrt(np.max(np.sum(v * v, axis=-1)))) if len(v) else 0.0
        return self.radius + max(3.0 * self.radius, closing * closing / (4.0 * float(np.min(a))) + closing / self.gain)

    def _current_cutoff(self, v: np.ndarray, a: np.ndarray) -> float:
        """:attr:`effective_cutoff` after growing it, if ``cutoff`` is None, to the speeds of this call;
        the neighbour lists are rebuilt when it grows."""
        if self.cutoff is not None:
            return self.cutoff
        cache = self._cache
        need = self.needed_cutoff(v, a)
        if cache.cutoff is None or need > cache.cutoff:
            cache.cutoff = max(need * (1.25 if cache.cutoff is not None else 1.0), DEFAULT_CUTOFF * self.radius)
            cache.lists = []
        return cache.cutoff

    def to_dict(self) -> dict:
        acc = self.acceleration
        return {"radius": self.radius, "acceleration": acc if isinstance(acc, float) else list(acc),
                "gain": self.gain, "mode": self.mode, "cutoff": self.cutoff,
                "obstacles": [o.to_dict() for o in self.obstacles], "bias": self.bias, "epsilon": self.epsilon,
                "max_neighbours": self.max_neighbours, "stop_speed": self.stop_speed, "skin": self.skin}

    def apply(self, X, u_hat) -> tuple[np.ndarray, FilterStep]:
        """The filtered accelerations and what the filter did.

        X : (batch, n, S ≥ 4), the unicycle states ``(x, y, θ, v, …)``; u_hat : (batch, n, 2), the
        nominal planar accelerations û [m/s²].  Returns ``(u, step)``: u (batch, n, 2) the
        minimiser of ``Σ‖uᵢ − ûᵢ‖²`` over the barrier constraints (with û perturbed by the
        deadlock bias), the safe stop for the robots of infeasible problems; step a
        :class:`FilterStep`.  Python loops run over batch members (neighbour search) and over
        the centralised components that need a dense QP, nothing per robot.
        """
        t0 = time.perf_counter()
        X = np.asarray(X, dtype=float)
        u_hat = np.asarray(u_hat, dtype=float)
        if X.ndim != 3 or X.shape[-1] < 4:
            raise ValueError(f"`X` must have shape (batch, n, S ≥ 4) of (x, y, θ, v, …); got {X.shape}.")
        if u_hat.shape != X.shape[:2] + (2,):
            raise ValueError(f"`u_hat` must have shape {X.shape[:2] + (2,)} (batch, n, 2); got {u_hat.shape}.")
        # one reduction each: a sum is finite only when every term is (the states stay far below overflow)
        if not (math.isfinite(float(np.sum(X[..., :4]))) and math.isfinite(float(np.sum(u_hat)))):
            raise ValueError("`X` and `u_hat` must be finite; the simulation diverged or the nominal law "
                             "returned a non-finite value.")
        B, n = X.shape[:2]
        N = B * n
        cache = self._cache
        if cache.tiled is None or cache.tiled.shape != (N,) or cache.tiled_n != n:
            cache.tiled, cache.tiled_n = np.tile(self._accelerations(n), B), n
        a = cache.tiled
        p = X[..., :2].reshape(N, 2)
        v = planar_velocity(X[..., :4]).reshape(N, 2)
        u0 = u_hat.reshape(N, 2)
        Ds, gamma = self.radius, self.gain
        cut = self._current_cutoff(v, a)

        # the pairs: undirected i < j (centralised) or each robot's own list (decentralised)
        if self.mode == "centralised":
            pi, pj = self._pairs(p.reshape(B, n, 2), exact=False)
        else:
            pi, pj = self._nearest(p.reshape(B, n, 2))
        dp, dv = p[pi] - p[pj], v[pi] - v[pj]
        alpha = a[pi] + a[pj]
        r = np.hypot(dp[:, 0], dp[:, 1])
        rmin = float(r.min()) if len(r) else math.inf
        fallback = coincident_direction(pi % n, pj % n) if rmin <= R_COINCIDENT * Ds else None
        h, nv, bnd = pair_barrier(dp, dv, alpha, Ds, gamma, fallback, r)
        gap = rmin - Ds
        cache.min_pair_gap = min(cache.min_pair_gap, gap)
        cache.call_gaps.append(gap)
        before = cache.min_clearance
        cache.min_clearance = math.inf  # this call's, folded back below
        oi, on, ob, odist = self._obstacle_constraints(p, v, a)
        cache.call_clearances.append(cache.min_clearance)
        cache.min_clearance = min(before, cache.min_clearance)
        cache.add("constraints", len(bnd) + len(ob))
        if not self._violated(u0, pi, pj, nv, bnd, oi, on, ob, a):  # û keeps every barrier: u = û, no bias
            cache.add("calls", 1)
            none = np.zeros((B, n), dtype=bool)
            cache.wall_times.append(time.perf_counter() - t0)
            return u_hat.copy(), FilterStep(none, none.copy(), none.copy())
        u_nom = u0 + self._bias(N, pi, pj, h, nv, bnd, alpha, a, u0) + self._obstacle_bias(N, oi, on, ob, a, u0)
        u_stop = safe_stop(v, a, self.stop_speed)
        a_scale = float(np.max(a)) if N else 1.0

        if self.mode == "centralised":
            ci = np.concatenate((pi, oi))
            cj = np.concatenate((pj, np.full(len(oi), -1, dtype=np.intp)))
            cn = np.concatenate((nv, on))
            cb = np.concatenate((bnd, ob))
            dist = np.concatenate((r, odist))
            u, infeasible = _working_set(u_nom, ci, cj, cn, cb, u_stop, a_scale, cache)
            pair = cj >= 0
            du = u[ci] - np.where(pair[:, None], u[np.where(pair, cj, 0)], 0.0)
            binding = _dot(cn, du) - cb <= ACTIVE_RTOL * (np.abs(cb) + a_scale)
            binding &= ~(infeasible[ci] | (pair & infeasible[np.where(pair, cj, 0)]))
        else:
            share = a[pi] / alpha * bnd
            rows = np.concatenate((pi, oi))
            cn = np.concatenate((nv, on))
            cb = np.concatenate((share, ob))
            dist = np.concatenate((r, odist))
            A, b, mask, _ = _scatter(rows, cn, cb, N)
            u, feasible = solve_2d(u_nom, A, b, mask)
            infeasible = ~feasible
            cache.add("infeasible", np.sum(infeasible))
            binding = _dot(cn, u[rows]) - cb <= ACTIVE_RTOL * (np.abs(cb) + a_scale)
            binding &= ~infeasible[rows]
        cache.add("far_active", np.sum(binding & (dist > FAR_FRACTION * cut)))

        u = np.where(infeasible[:, None], u_stop, u)
        d = u - u0
        active = np.hypot(d[:, 0], d[:, 1]) > self.epsilon
        cache.add("stopped", np.sum(infeasible))
        cache.add("filtered", np.sum(active))
        cache.add("calls", 1)
        step = FilterStep(active.reshape(B, n), infeasible.reshape(B, n).copy(), infeasible.reshape(B, n).copy())
        cache.wall_times.append(time.perf_counter() - t0)
        return u.reshape(B, n, 2), step

    # ------------------------------------------------------------------ pieces
    def _accelerations(self, n: int) -> np.ndarray:
        acc = self.acceleration
        if isinstance(acc, float):
            return np.full(n, acc)
        if len(acc) != n:
            raise ValueError(f"safety `acceleration` has {len(acc)} values but the state has {n} robots; "
                             "give one number or one per robot.")
        return np.asarray(acc)

    def _pairs(self, p: np.ndarray, exact: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The pairs (global indices b·n + i, i < j) within the cutoff, through one Verlet list per
        batch member; ``exact = False``: the lists as cached (within the cutoff and some up to
        cutoff + skin: each a valid barrier constraint, so more of them only costs a little)."""
        B, n = p.shape[:2]
        cache = self._cache
        if len(cache.lists) != B:
            cache.lists = [NeighbourList(self.effective_cutoff, self.skin) for _ in range(B)]
        out_i, out_j = [], []
        for k, nl in enumerate(cache.lists):
            before = nl.rebuilds
            i, j = nl.pairs(p[k]) if exact else nl.candidates(p[k])
            cache.add("rebuilds", nl.rebuilds - before)
            out_i.append(i + k * n)
            out_j.append(j + k * n)
        return np.concatenate(out_i), np.concatenate(out_j)

    def _nearest(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The decentralised directed pairs (owner, neighbour), global indices: each robot's
        ``max_neighbours`` nearest within the cutoff — :func:`~cortege.safety.neighbours.nearest`'s
        answer, taken from the Verlet lists (no tree built per call)."""
        n = p.shape[1]
        i, j = self._pairs(p)
        d = p.reshape(-1, 2)[i] - p.reshape(-1, 2)[j]
        owner, other, truncated = nearest_from_pairs(i, j, np.hypot(d[:, 0], d[:, 1]), self.max_neighbours,
                                                     p.shape[0] * n)
        self._cache.add("truncated", truncated)
        return owner, other

    def _obstacle_constraints(self, p, v, a):
        """Every (robot, obstacle) closer than the cutoff: robot index, n, b, gap."""
        N = len(p)
        empty = (np.zeros(0, dtype=np.intp), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
        if not self.obstacles or N == 0:
            return empty
        arrays = self._cache.arrays
        if arrays is None:
            arrays = self._cache.arrays = pack(self.obstacles)
        half = 0.5 * self.radius
        parts = []
        if len(arrays.radii):
            gaps = circle_gaps(p, arrays, half)
            self._cache.min_clearance = min(self._cache.min_clearance, float(np.min(gaps)))
            ri, ki = np.nonzero(gaps < self.effective_cutoff)
            _, n_, b_ = circle_barrier(p[ri], v[ri], a[ri], arrays.centers[ki], arrays.radii[ki], self.gain, half)
            parts.append((ri, n_, b_, gaps[ri, ki]))
        if len(arrays.points):
            gaps = wall_gaps(p, arrays, half)
            self._cache.min_clearance = min(self._cache.min_clearance, float(np.min(gaps)))
            ri, ki = np.nonzero(gaps < self.effective_cutoff)
            _, n_, b_ = wall_barrier(p[ri], v[ri], a[ri], arrays.points[ki], arrays.normals[ki], half, self.gain)
            parts.append((ri, n_, b_, gaps[ri, ki]))
        return (np.concatenate([x[0] for x in parts]).astype(np.intp), np.concatenate([x[1] for x in parts]),
                np.concatenate([x[2] for x in parts]), np.concatenate([x[3] for x in parts]))

    def _violated(self, u0, pi, pj, nv, bnd, oi, on, ob, a) -> bool:
        """Whether û violates any barrier condition (the working set's tolerance; decentralised:
        each robot's share)."""
        # one scalar tolerance, the working set's largest: a call it lets through has no constraint the
        # working set would call violated either
        a_scale = float(np.max(a)) if len(a) else 1.0
        if len(bnd):
            if self.mode == "centralised":
                pair = bnd - _dot(nv, u0[pi] - u0[pj])
            else:
                pair = a[pi] / (a[pi] + a[pj]) * bnd - _dot(nv, u0[pi])
            if float(pair.max()) > VIOLATION_RTOL * (float(np.abs(bnd).max()) + a_scale):
                return True
        return bool(len(ob)) and float((ob - _dot(on, u0[oi])).max()) > VIOLATION_RTOL * (
            float(np.abs(ob).max()) + a_scale)

    def _bias(self, N, pi, pj, h, nv, bnd, alpha, a, u0) -> np.ndarray:
        """The deadlock-breaking push (module docstring), summed per robot, shape (N, 2): only for
        pairs whose barrier condition û violates (the filter has to act on them anyway), so a
        formation that keeps its barriers is never perturbed."""
        out = np.zeros((N, 2))
        if self.bias == 0.0 or len(h) == 0:
            return out
        h0 = np.sqrt(2.0 * alpha * self.radius)
        near = (h < h0) & (_dot(nv, u0[pi] - u0[pj]) < bnd)
        if not np.any(near):
            return out
        w = self.bias * np.minimum(1.0, 1.0 - h[near] / h0[near])
        push = w[:, None] * _right(-nv[near])  # to the right of the direction towards j
        i, j = pi[near], pj[near]
        out[:, 0] += np.bincount(i, weights=a[i] * push[:, 0], minlength=N)
        out[:, 1] += np.bincount(i, weights=a[i] * push[:, 1], minlength=N)
        if self.mode == "centralised":  # undirected pairs: j's mirror push w·R(−90°)(n) = −push
            out[:, 0] -= np.bincount(j, weights=a[j] * push[:, 0], minlength=N)
            out[:, 1] -= np.bincount(j, weights=a[j] * push[:, 1], minlength=N)
        return out


    def _obstacle_bias(self, N, oi, on, ob, a, u0) -> np.ndarray:
        """The keep-right push for obstacles, shape (N, 2): a robot whose nominal violates an
        obstacle's barrier condition gets bias·aᵢ·R(−90°)(−n), n pointing from the obstacle to
        the robot — so a robot driving straight at a circle goes round it on its left instead of
        stopping in front of it (a symmetric filter would only brake)."""
        out = np.zeros((N, 2))
        if self.bias == 0.0 or len(ob) == 0:
            return out
        hit = _dot(on, u0[oi]) < ob
        if not np.any(hit):
            return out
        i = oi[hit]
        push = self.bias * a[i, None] * _right(-on[hit])
        out[:, 0] += np.bincount(i, weights=push[:, 0], minlength=N)
        out[:, 1] += np.bincount(i, weights=push[:, 1], minlength=N)
        return out


def _scatter(rows: np.ndarray, cn: np.ndarray, cb: np.ndarray, N: int):
    """The constraints (row k belongs to robot rows[k]) as dense per-robot arrays for
    :func:`solve_2d`: A (N, K, 2), b (N, K), mask (N, K), and each constraint's slot."""
    if len(rows) == 0:
        return np.zeros((N, 0, 2)), np.zeros((N, 0)), np.zeros((N, 0), dtype=bool), np.zeros(0, dtype=np.intp)
    order = np.argsort(rows, kind="stable")
    counts = np.bincount(rows, minlength=N)
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    slot = np.empty(len(rows), dtype=np.intp)
    slot[order] = np.arange(len(rows)) - starts[rows[order]]
    K = int(counts.max())
    A = np.zeros((N, K, 2))
    b = np.zeros((N, K))
    mask = np.zeros((N, K), dtype=bool)
    A[rows, slot] = cn
    b[rows, slot] = cb
    mask[rows, slot] = True
    return A, b, mask, slot


def _working_set(u_nom, ci, cj, cn, cb, u_stop, a_scale, cache) -> tuple[np.ndarray, np.ndarray]:
    """The centralised QP ``min ‖u − û‖²`` s.t. ``cnₖᵀ(u[ciₖ] − u[cjₖ]) ≥ cbₖ`` (``cjₖ = −1``: an
    obstacle, no partner), exactly, by the working set of the module docstring.

    Returns ``(u, infeasible)``, u (N, 2) with the safe stop ``u_stop`` for the robots of
    infeasible components, infeasible (N,) bool.  When a component is infeasible, the robots that
    are infeasible on their own (their unary constraints alone, e.g. squeezed between obstacles)
    are frozen at their safe stop, and the rest of the component is solved again with their u as
    constants; a component infeasible without such a robot is frozen whole.  Later rounds treat a
    frozen robot's u as a constant in its constraints with free robots.
    """
    N = len(u_nom)
    u = u_nom.copy()
    frozen = np.zeros(N, dtype=bool)
    if len(cb) == 0:
        return u, frozen
    pair = cj >= 0
    cjs = np.where(pair, cj, 0)

    def values(x):
        return _dot(cn, x[ci] - np.where(pair[:, None], x[cjs], 0.0))

    tol = VIOLATION_RTOL * (np.abs(cb) + a_scale)
    W = cb - values(u) > tol
    changed = W.copy()
    newly = np.zeros(N, dtype=bool)  # stopped in this round
    rounds = 0
    while np.any(changed):
        if rounds == MAX_ITERATIONS:  # give up on what is still violated
            k = np.flatnonzero(changed)
            robots = np.unique(np.concatenate((ci[k], cj[k][pair[k]])))
            frozen[robots] = True
            u[robots] = u_stop[robots]
            cache.add("infeasible", 1)
            break
        rounds += 1
        k = np.flatnonzero(W)
        i, j, nn, bb, ch = ci[k], cj[k], cn[k], cb[k], changed[k]
        pj = j >= 0
        js = np.where(pj, j, 0)
        fi, fj = frozen[i], pj & frozen[js]
        # a frozen robot's u is a constant: nᵀuᵢ ≥ b + nᵀuⱼ, or (−n)ᵀuⱼ ≥ b − nᵀuᵢ
        swap = fi & pj & ~fj
        bb = np.where(fj & ~fi, bb + _dot(nn, u[js]), bb)
        bb = np.where(swap, bb - _dot(nn, u[i]), bb)
        i = np.where(swap, j, i)
        nn = np.where(swap[:, None], -nn, nn)
        j = np.where(fi | fj, -1, j)
        keep = ~(fi & ~swap)
        i, j, nn, bb, ch = i[keep], j[keep], nn[keep], bb[keep], ch[keep]
        pj = j >= 0
        if len(i) == 0:  # W holds only constraints among frozen robots
            changed = np.zeros_like(W)
            break
        # the components of the robots linked by W's pair constraints
        involved, inverse = np.unique(np.concatenate((i, j[pj])), return_inverse=True)
        M = len(involved)
        li = inverse[:len(i)]
        lj = np.full(len(i), -1, dtype=np.intp)
        lj[pj] = inverse[len(i):]
        graph = coo_matrix((np.ones(int(pj.sum())), (li[pj], lj[pj])), shape=(M, M))
        ncomp, labels = connected_components(graph, directed=False)
        comp = labels[li]
        ncons = np.bincount(comp, minlength=ncomp)
        dirty = np.bincount(comp, weights=ch.astype(float), minlength=ncomp) > 0
        # one constraint: closed form, all such components at once
        single = dirty[comp] & (ncons[comp] == 1)
        sp, su = single & pj, single & ~pj
        if np.any(sp):
            u[i[sp]], u[j[sp]] = project_pair(u_nom[i[sp]], u_nom[j[sp]], nn[sp], bb[sp])
        if np.any(su):
            u[i[su]] = project_halfspace(u_nom[i[su]], nn[su], bb[su])
        cache.add("closed_form", np.sum(single))
        # several: one dense QP per component
        multi = np.flatnonzero(dirty & (ncons >= 2))
        if len(multi):
            c_order = np.argsort(comp, kind="stable")
            c_start = np.concatenate(([0], np.cumsum(ncons)))
            r_order = np.argsort(labels, kind="stable")
            r_start = np.concatenate(([0], np.cumsum(np.bincount(labels, minlength=ncomp))))
            slot = np.empty(M, dtype=np.intp)
            for c in multi:
                ks = c_order[c_start[c]:c_start[c + 1]]
                local = r_order[r_start[c]:r_start[c + 1]]
                robots = involved[local]
                m = len(robots)
                slot[local] = np.arange(m)
                # G x ≤ h with x = (u of the component's robots): −nᵀuᵢ + nᵀuⱼ ≤ −b
                rows = np.arange(len(ks))
                kp = pj[ks]
                si = 2 * slot[li[ks]]
                sj = 2 * slot[lj[ks][kp]]
                r_ = np.concatenate((rows, rows, rows[kp], rows[kp]))
                c_ = np.concatenate((si, si + 1, sj, sj + 1))
                d_ = np.concatenate((-nn[ks, 0], -nn[ks, 1], nn[ks][kp, 0], nn[ks][kp, 1]))
                hb = -bb[ks]
                if m > DENSE_MAX_ROBOTS:
                    G = coo_matrix((d_, (r_, c_)), shape=(len(ks), 2 * m))
                    sol = solve_sparse_qp(u_nom[robots].ravel(), G, hb)
                    cache.add("sparse_solves", 1)
                else:
                    G = np.zeros((len(ks), 2 * m))
                    G[r_, c_] = d_
                    sol = solve_dense_qp(u_nom[robots].ravel(), G, hb)
                cache.add("qp_solves", 1)
                if sol.ok or sol.slack <= SLACK_RTOL * (a_scale + float(np.max(np.abs(hb)))):
                    u[robots] = sol.x.reshape(m, 2)
                    continue
                cache.add("infeasible", 1)
                # the robots infeasible on their own (their unary constraints alone) are stopped;
                # the rest of the component is solved again next round with them as constants
                # (and stopped too if it stays infeasible without any such robot)
                un = ks[~kp]
                alone = np.zeros(m, dtype=bool)
                if len(un):
                    A, b_, mask_, _ = _scatter(slot[li[un]], nn[un], bb[un], m)
                    alone = ~solve_2d(u_nom[robots], A, b_, mask_)[1]
                stop = robots[alone] if np.any(alone) and not np.all(alone) else robots
                frozen[stop] = True
                newly[stop] = True
                u[stop] = u_stop[stop]
        # every constraint at the new u; the violated ones join W, with W's constraints between
        # a robot stopped this round and a free one
        helpless = frozen[ci] & (~pair | frozen[cjs])
        touching = W & (newly[ci] | (pair & newly[cjs])) & ~helpless
        changed = (cb - values(u) > tol) & ~W & ~helpless
        W |= changed
        changed |= touching
        newly[:] = False
    cache.add("iterations", rounds)
    return u, frozen
