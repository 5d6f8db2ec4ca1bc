"""Control barrier functions of braking double integrators (Wang, Ames & Egerstedt, "Safety
barrier certificates for collisions-free multirobot systems", IEEE T-RO 33(3), 2017).

After the feedback linearisation (2.5) every robot is a planar double integrator ``p̈ = u``.
For robots i, j with braking accelerations aᵢ, aⱼ, ``α = aᵢ + aⱼ``, ``Δp = pᵢ − pⱼ``,
``Δv = vᵢ − vⱼ``, ``r = ‖Δp‖``, ``n = Δp/r`` (from j to i) and the separation Dₛ:

    s = √(2α(r − Dₛ)),        h = s + nᵀΔv,                                   (Wang (8))
    ḣ = nᵀΔu + α nᵀΔv/s + (‖Δv‖² − (nᵀΔv)²)/r,      Δu = uᵢ − uⱼ.

``h ≥ 0`` says the pair can still stop (both braking at their full aᵢ) before the distance
reaches Dₛ; on the root's domain r ≥ Dₛ the safe set ``{h ≥ 0}`` is that of Wang et al.  The
condition ``ḣ ≥ −γh`` (a linear class-K function, γ [1/s]) keeps ``h ≥ 0`` forward invariant;
a pair that starts with r ≥ Dₛ and h ≥ 0 then stays at least Dₛ apart, because at r = Dₛ the
root vanishes and h ≥ 0 reads ``nᵀΔv = ṙ ≥ 0``: the distance cannot cross Dₛ downwards.  The
condition is linear in u:

    nᵀ(uᵢ − uⱼ) ≥ b,   b = −γh − α nᵀΔv/s − (‖Δv‖² − (nᵀΔv)²)/r.

Every function here returns ``(h, n, b)`` with the constraint ``nᵀu ≥ b`` (for pairs, on
``uᵢ − uⱼ``).  The singular cases are guarded, each guard conservative or exact:

- r < Dₛ (already violated): s is continued through r = Dₛ as ``s = −√(2α(Dₛ − r))``, so
  h < 0 there unless the pair already separates with ṙ ≥ √(2α(Dₛ − r)), and the constraint
  pushes the pair apart.  (No continuous h can be negative on all of r < Dₛ: at r = Dₛ, h = ṙ.
  What holds is ``h ≥ 0 ∧ ṙ ≤ 0 ⇒ r ≥ Dₛ``, and inside the disc ``h ≥ 0 ⇒ ṙ ≥ √(2α(Dₛ − r))
  > 0``: such a pair leaves the disc, and stays in {h ≥ 0}.)  The continued s(r) is increasing with
  ``ds/dr = α/|s|`` on both sides, so the term of ḣ is ``α nᵀΔv/|s|`` (not ``/s``: that would
  pull a violated, closing pair together); the finite-difference tests check both branches.
- s → 0 (r → Dₛ): the divisor is ``max(|s|, s_floor)``, ``s_floor = 1e-6·√(2α Dₛ)``.  It binds
  only within 5·10⁻¹³ Dₛ of the boundary.  When h ≥ 0 and the pair closes (nᵀΔv < 0),
  s ≥ −nᵀΔv, so ``|α nᵀΔv/s| ≤ α``: the term stays bounded where it matters; for an opening
  pair the floor only makes b larger (more conservative).
- r → 0 (coincident robots): n is the caller's ``fallback`` direction (deterministic; the filter
  derives it from the robot indices) when ``r ≤ 1e-12·Dₛ``, held fixed there (ṅ = 0, no
  curvature term: the constraint is the one-dimensional one along n and pushes apart — the true
  term grows like ‖Δv‖²/r and would void the constraint).  Above that the curvature term divides
  by ``max(r, 1e-9·Dₛ)``: the term is ≥ 0 and enters b with a minus sign, so the floor only makes
  b larger (more conservative).

Obstacles are agents that never move and never brake (aⱼ = 0): a circle is the pair barrier
with a static partner at the centre and separation ``R + Dₛ/2``; a wall (point q, unit normal m
into the free side) uses the distance ``d = mᵀ(p − q) − Dₛ/2`` and ``h = √(2aᵢ d) + mᵀv``,
``b = −γh − aᵢ mᵀv/√(2aᵢ d)`` (n = m is constant, no curvature term; same guards, with d < 0
continued as for pairs).
"""

from __future__ import annotations

import numpy as np

#: ``s_floor = S_FLOOR · √(2α·separation)``: the smallest divisor of the ``α nᵀΔv/s`` term.
S_FLOOR = 1e-6
#: the absolute part of the floor [m/s], for a wall with a zero half-width
S_FLOOR_ABS = 1e-12
#: ``r ≤ R_COINCIDENT · Dₛ``: the robots coincide and n is the fallback direction.
R_COINCIDENT = 1e-12
#: the curvature term divides by ``max(r, R_FLOOR · Dₛ)``.
R_FLOOR = 1e-9


def _signed_root(gap: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """``sign(gap)·√(2α|gap|)``: √(2α gap) continued through gap = 0 (sign(0) = +)."""
    root = np.sqrt(2.0 * alpha * np.abs(gap))
    return np.where(gap < 0.0, -root, root)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def pair_barrier(dp, dv, alpha, Ds, gamma, fallback=None, r=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pair barrier of Wang et al. (2017) and its constraint ``nᵀ(uᵢ − uⱼ) ≥ b``.

    Parameters
    ----------
    dp, dv : array (..., 2)
        ``pᵢ − pⱼ`` [m] and ``vᵢ − vⱼ`` [m/s] of each pair.
    alpha : array (...) or float
        ``aᵢ + aⱼ`` [m/s²], > 0.
    Ds : float or array (...)
        The separation kept [m], > 0.
    gamma : float
        γ of ``ḣ ≥ −γh`` [1/s].
    fallback : array (..., 2), optional
        The unit n used where the robots coincide (r ≤ 1e-12·Dₛ); default (1, 0).
    r : array (...), optional
        ``‖dp‖`` when the caller has it already (the filter does).

    Returns
    -------
    h : array (...) [m/s];  n : array (..., 2), unit, from j to i;  b : array (...) [m/s²].
    Guarantees ``ḣ = nᵀΔu − γh − b`` for every Δu wherever r > 0 and |s| ≥ s_floor (module
    docstring), hence ``nᵀΔu ≥ b ⇔ ḣ ≥ −γh`` there; finite everywhere.
    """
    dp = np.asarray(dp, dtype=float)
    dv = np.asarray(dv, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    Ds = np.asarray(Ds, dtype=float)
    r = np.hypot(dp[..., 0], dp[..., 1]) if r is None else np.asarray(r, dtype=float)
    coincident = r <= R_COINCIDENT * Ds
    touching = bool(np.any(coincident))
    n = dp / (np.where(coincident, 1.0, r) if touching else r)[..., None]
    if touching:
        fb = np.array([1.0, 0.0]) if fallback is None else np.asarray(fallback, dtype=float)
        n = np.where(coincident[..., None], np.broadcast_to(fb, n.shape), n)
    s = _signed_root(r - Ds, alpha)
    rdot = _dot(n, dv)
    h = s + rdot
    divisor = np.maximum(np.abs(s), S_FLOOR * np.sqrt(2.0 * alpha * Ds) + S_FLOOR_ABS)
    tangential = np.maximum(_dot(dv, dv) - rdot * rdot, 0.0) / np.maximum(r, R_FLOOR * Ds)
    if touching:
        tangential = np.where(coincident, 0.0, tangential)  # n is held at the fallback: ṅ = 0
    b = -gamma * h - alpha * rdot / divisor - tangential
    return h, n, b


def circle_barrier(p, v, a, center, R, gamma, half_width=0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The barrier of a robot against a static disc: the pair barrier with a partner at
    ``center`` that never moves and never brakes (aⱼ = 0, so α = aᵢ), separation
    ``R + half_width``.

    p, v : (..., 2) the robot's position [m] and velocity [m/s]; a : (...) its braking
    acceleration [m/s²]; center : (..., 2); R : (...) the disc's radius [m]; half_width: the
    robot's own radius Dₛ/2 (the filter passes it; with the default 0, R is the whole clearance
    radius).  Returns ``(h, n, b)`` with the constraint ``nᵀuᵢ ≥ b``, n pointing away from the
    centre.
    """
    p = np.asarray(p, dtype=float)
    return pair_barrier(p - np.asarray(center, dtype=float), v, a,
                        np.asarray(R, dtype=float) + half_width, gamma)


def wall_barrier(p, v, a, point, normal, half_width, gamma) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The barrier of a robot against a half-plane through ``point`` with ``normal`` m (into the
    free side; normalised here):

        d = mᵀ(p − q) − half_width,   h = √(2a d) + mᵀv,   ḣ = mᵀu + a mᵀv/√(2a d),

    i.e. the robot can still stop, braking at a, before its disc (radius ``half_width`` = Dₛ/2)
    touches the wall.  ``d < 0`` continues the root as ``−√(2a|d|)`` and the divisor is
    ``max(|s|, s_floor)`` (module docstring).  Shapes: p, v (..., 2); a (...); point, normal
    broadcastable to (..., 2).  Returns ``(h, n, b)``, n = m broadcast to p's shape, with the
    constraint ``mᵀuᵢ ≥ b``, ``b = −γh − a mᵀv/max(|s|, s_floor)``.
    """
    p = np.asarray(p, dtype=float)
    v = np.asarray(v, dtype=float)
    a = np.asarray(a, dtype=float)
    m = np.asarray(normal, dtype=float)
    m = m / np.hypot(m[..., 0], m[..., 1])[..., None]
    d = _dot(p - np.asarray(point, dtype=float), m) - half_width
    s = _signed_root(d, a)
    rdot = _dot(m, v)
    h = s + rdot
    divisor = np.maximum(np.abs(s), S_FLOOR * np.sqrt(2.0 * a * half_width) + S_FLOOR_ABS)
    b = -gamma * h - a * rdot / divisor
    return h, np.broadcast_to(m, np.broadcast_shapes(m.shape, p.shape)).copy(), b
