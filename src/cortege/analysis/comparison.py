"""Closed-form and comparison-lemma bounds on the platoon's errors and inputs (Ch. 3).

For follower i with certificate (Kⁱ, Pⁱ, α) of Theorem 3.1/3.2 and the robust law (3.8)
with boundary layer ϑ, ``V = eᵀPe`` obeys (proof of Thm 3.1, (3.10)–(3.15), redone with
the layer):

    V̇ ≤ −αV + 2eᵀPφ + 2ρ‖w‖(1 − ‖w‖/ϑ)⁺,      w = BᵀPe,

because outside the layer ``−2ρ‖w‖ − 2eᵀPBs ≤ 0`` whenever ``‖s‖ ≤ ρ``, and inside it
``2ρ‖w‖(1 − ‖w‖/ϑ) ≤ ρϑ/2 =: c``.  Two comparison bounds ``V(t) ≤ W(t)`` follow; cortege
takes their pointwise minimum.

1. The thesis's route (Young's inequality, (3.12)–(3.13)): ``2eᵀPφ ≤ σ‖e‖² + ‖Pφ‖²/σ``
   gives ``V̇ ≤ −ξV + c + ‖Pφ‖²/σ`` with ``ξ = α − σ/λ_min(P) > 0``, minimised over a grid
   of σ.
2. Cauchy–Schwarz in the P-inner product, ``2eᵀPφ ≤ 2√V ‖P^{1/2}φ‖``, gives for
   ``y = √V``: ``ẏ ≤ −(α/2)y + g(t) + c/(2y)``, ``g = ‖P^{1/2}φ‖``.  Then
   ``y(t) ≤ y_lin(t) + √(c/α)`` with ``y_lin(t) = e^{−αt/2}√V(0) + ∫₀ᵗ e^{−α(t−s)/2} g(s) ds``
   (the right-hand side is a supersolution: ``c/(2z) ≤ (α/2)√(c/α)`` for ``z ≥ √(c/α)``).
   Usually far tighter than route 1 during formation changes.
3. As route 2, but bounding the layer's residual by ``2ρ‖w‖ ≤ 2ρ‖BᵀP^{1/2}‖√V`` instead of
   ``c``: ``y(t) ≤ e^{−αt/2}√V(0) + ∫₀ᵗ e^{−α(t−s)/2} (g(s) + ρ‖BᵀP^{1/2}‖) ds``.  Tighter
   than route 2 when the layer is wide (ρϑ large).  It is also the only route left for a
   follower *without* the robust term (``robust_term = false``): then
   ``V̇ ≤ −αV + 2eᵀPφ − 2eᵀPBs ≤ −αV + 2eᵀPφ + 2ρ‖BᵀP^{1/2}‖√V``, with no layer residual.

Consequences, each used by the platoon design:

- ``‖e(t)‖ ≤ √(W(t)/λ_min P)`` and ``‖e_p(t)‖ ≤ √(W(t)·λ_max([P⁻¹]_pp))``;
- ``‖Ke(t)‖ ≤ ‖KP^{−1/2}‖₂ √W(t)`` — with Theorem 3.2's ``KᵀK ≺ η²P`` this is ``≤ η√W``,
  so ``‖u(t)‖ < η + ρ`` (Theorem 3.2 (ii)) holds rigorously when ``sup W < 1``;
- with constant offsets the error ends in ``V ≤ ρϑ/(2α)`` (the layer's ultimate bound).

The bound needs ‖s‖ ≤ ρ (Assumption 3.2), no saturation and |v| ≥ v_min (so that the
linearisation is exact); the summaries say when a run left those conditions.

Measurement noise ((2.20), (3.17): the law sees ``ẽ = e + δ``).  Two terms appear in V̇
(:class:`NoiseTerms`, suprema over the noise's support):

- the linear part ``2eᵀPBKδ`` — by Cauchy–Schwarz ``≤ 2√V·g_K``, ``g_K = sup‖P^{1/2}BKδ‖``
  (added to g in routes 2–3; in route 1 ``‖P(φ + BKδ)‖ ≤ ‖Pφ‖ + sup‖PBKδ‖``), or, when the
  robot's (K, P) satisfy Theorem 2.3's (2.27) for some b, ``≤ −(α-part) + b·sup δᵀPδ``
  (route 4: ``V̇ ≤ −αV + 2eᵀPφ + bN + c'``);
- the robust term now acts on ``w̃ = BᵀP(e + δ)``, not on ``w = BᵀPe``: outside the
  layer ``2wᵀ(r − s) ≤ 4ρM`` and inside it ``≤ ρϑ/2 + 4ρM`` with ``M = sup‖BᵀPδ‖``
  (route 3's form: ``≤ 2ρ‖w‖ + 2ρM``).  So ``c' = ρϑ/2 + 4ρM``.

The thesis's Remark 3.3 states the single-robot bound (2.33) for followers; it omits this
robust-term/noise interaction, which the follower bounds here include.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model import B as B4

#: Fractions f of σ_max = α·λ_min(P) tried in the pointwise minimum (ξ = α(1 − f)).
SIGMA_FRACTIONS = np.linspace(0.05, 0.95, 19)


@dataclass(frozen=True)
class NoiseTerms:
    """Suprema over the noise's support that enter V̇ for one robot with gain K and matrix P."""

    gain: float  # g_K = sup ‖P^{1/2} B K δ‖
    young: float  # sup ‖P B K δ‖
    robust: float  # M = sup ‖Bᵀ P δ‖
    input: float  # sup ‖K δ‖: the noise's share of ‖u‖
    level: float  # N = sup δᵀ P δ
    b: float | None = None  # Theorem 2.3's b when (2.27) holds for (K, P), else None

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def noise_terms(K: np.ndarray, P: np.ndarray, noise, b: float | None = None) -> NoiseTerms:
    """The :class:`NoiseTerms` of (K, P) for a noise model of :mod:`cortege.signals.noise`.

    ``b`` only when (K, P) are certified by Theorem 2.3 at that b (enables route 4).
    """
    Lt = np.linalg.cholesky(P).T  # ‖P^{1/2}x‖ = ‖Lᵀx‖
    BK = B4 @ K
    return NoiseTerms(
        gain=noise.sup_norm(Lt @ BK),
        young=noise.sup_norm(P @ BK),
        robust=noise.sup_norm(B4.T @ P),
        input=noise.sup_norm(K),
        level=noise.sup_quadratic(P),
        b=b,
    )


def feedback_gain_bound(K: np.ndarray, P: np.ndarray) -> float:
    """``‖K P^{−1/2}‖₂``: the smallest c with ‖Ke‖ ≤ c·√(eᵀPe) for all e."""
    L = np.linalg.cholesky(P)  # P = L Lᵀ, so e = L⁻ᵀ z gives eᵀPe = ‖z‖²
    return float(np.linalg.norm(np.linalg.solve(L, K.T).T, 2))


def position_factor(P: np.ndarray) -> float:
    """``λ_max([P⁻¹]_pp)``: ‖e_p‖² ≤ factor · eᵀPe."""
    return float(np.linalg.eigvalsh(np.linalg.inv(P)[:2, :2])[-1])


def lyapunov_comparison(
    t: np.ndarray,
    V0,
    alpha: float,
    P: np.ndarray,
    rho: float = 0.0,
    layer: float = 0.0,
    ddot_fn=None,
    refine: int = 8,
    noise: NoiseTerms | None = None,
    robust: bool = True,
) -> np.ndarray:
    """W(t) ≥ V(t) on the grid ``t`` (increasing, starting at 0): the minimum of the routes.

    V0 : the initial level, a scalar (returns shape (T,)) or one per batch member, shape (m,)
         (returns shape (T, m)); every route is increasing in V0, and the routes' linear parts
         are affine in V0 (route 1) or in √V0 (routes 2–4), so the members share one pass.
    noise : the robot's :class:`NoiseTerms` under measurement noise, or None.
    robust : False for a follower without the robust term (uⁱ = Kⁱẽⁱ, ``robust_term = false``):
         then only route 3 holds, with no layer residual (−2eᵀPBs ≤ 2ρ‖BᵀP^{1/2}‖√V).

    ddot_fn : callable ``t -> ḋ(t)`` of shape ``t.shape + (2,)`` for this follower, or None
              for constant offsets (φ = 0).
    The linear parts are integrated exactly; the forcing (``‖Pφ‖²`` or ``‖P^{1/2}φ‖``) is
    taken at the larger end of each of ``refine`` sub-intervals per grid interval: an upper
    bound whenever ‖ḋ‖ is monotone on each sub-interval (exactly so for exponential
    transitions), and within O(h) of one otherwise.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t[0] != 0.0 or np.any(np.diff(t) <= 0):
        raise ValueError("`t` must be an increasing grid starting at 0.")
    V0 = np.asarray(V0, dtype=float)
    scalar = V0.ndim == 0
    V0 = np.atleast_1d(V0)[None, :]  # (1, m)
    sq0 = np.sqrt(V0)
    c = 0.5 * rho * layer
    b = rho * float(np.linalg.norm(np.linalg.cholesky(P)[2:, :], 2))  # ρ‖BᵀP^{1/2}‖ (P = LLᵀ)
    nz = noise or NoiseTerms(0.0, 0.0, 0.0, 0.0, 0.0)
    c_n = c + 4.0 * rho * nz.robust  # layer residual with the robust term acting on ẽ
    c3 = 2.0 * rho * nz.robust if robust else 0.0  # route 3's residual (none without the robust term)
    c4 = None if nz.b is None or not robust else nz.b * nz.level + c_n  # route 4 (Theorem 2.3's (2.27))
    half = np.exp(-0.5 * alpha * t)[:, None]  # (T, 1)
    if ddot_fn is None:
        decay = half**2
        W = (sq0 * half + (2 * (b + nz.gain) / alpha) * (1.0 - half) + math.sqrt(c3 / alpha)) ** 2  # route 3
        if robust:
            if noise is None:
                route2 = V0 * decay + (c / alpha) * (1.0 - decay)
            else:
                route2 = (sq0 * half + (2 * nz.gain / alpha) * (1.0 - half) + math.sqrt(c_n / alpha)) ** 2
            W = np.minimum(route2, W)
        if c4 is not None:
            W = np.minimum(W, V0 * decay + (c4 / alpha) * (1.0 - decay))
        return W[:, 0] if scalar else W
    lam_min = float(np.linalg.eigvalsh(P)[0])
    fine = np.concatenate([np.linspace(a, b_, refine, endpoint=False) for a, b_ in zip(t[:-1], t[1:])] + [t[-1:]])
    phi_p = -np.asarray(ddot_fn(fine))  # position rows of φ = [−ḋ; 0]
    Pphi = phi_p @ P[:2, :]
    f_young = (np.sqrt(np.sum(Pphi * Pphi, axis=-1)) + nz.young) ** 2
    g_phi = np.sqrt(np.maximum(np.einsum("...i,ij,...j->...", phi_p, P[:2, :2], phi_p), 0.0))
    g_cs = g_phi + nz.gain
    h = np.diff(fine)

    # routes 2–4 from √V0 = 0; √V(0) enters as e^{−αt/2}√V0 (the recursions are linear)
    d2 = np.exp(-0.5 * alpha * h)
    f2 = np.maximum(g_cs[:-1], g_cs[1:]) * (1.0 - d2) / (0.5 * alpha)
    f3 = f2 + b * (1.0 - d2) / (0.5 * alpha)
    f4 = np.maximum(g_phi[:-1], g_phi[1:]) * (1.0 - d2) / (0.5 * alpha)
    y = np.zeros((fine.size, 3))
    for k in range(h.size):
        y[k + 1, 0] = d2[k] * y[k, 0] + f2[k]
        y[k + 1, 1] = d2[k] * y[k, 1] + f3[k]
        y[k + 1, 2] = d2[k] * y[k, 2] + f4[k]
    y = y[::refine]
    W = (y[:, 1:2] + half * sq0 + math.sqrt(c3 / alpha)) ** 2  # route 3
    if robust:
        # route 1, vectorised over σ, from V0 = 0; V(0) enters as e^{−ξt}V0
        sigma = SIGMA_FRACTIONS * alpha * lam_min
        xi = alpha - sigma / lam_min
        decay = np.exp(-np.outer(h, xi))
        forcing = (c_n + np.outer(np.maximum(f_young[:-1], f_young[1:]), 1.0 / sigma)) * (1.0 - decay) / xi
        W1 = np.zeros((fine.size, sigma.size))
        for k in range(h.size):
            W1[k + 1] = decay[k] * W1[k] + forcing[k]
        W1 = W1[::refine]
        growth = np.exp(-np.outer(t, xi))
        for j in range(sigma.size):  # running minimum: memory T·m, not T·σ·m
            W = np.minimum(W, W1[:, j:j + 1] + growth[:, j:j + 1] * V0)
        W = np.minimum(W, (y[:, 0:1] + half * sq0 + math.sqrt(c_n / alpha)) ** 2)  # route 2
    if c4 is not None:  # route 4: y' ≤ −(α/2)y + ‖P^{1/2}φ‖ + c4/(2y)
        W = np.minimum(W, (y[:, 2:3] + half * sq0 + math.sqrt(c4 / alpha)) ** 2)
    return W[:, 0] if scalar else W


def ultimate_level(alpha: float, rho: float, layer: float, P: np.ndarray | None = None,
                   noise: NoiseTerms | None = None, robust: bool = True) -> float:
    """The level V settles below with constant offsets: the smallest limit of the routes of
    :func:`lyapunov_comparison` (``ρϑ/(2α)`` without noise when P is not given)."""
    c = 0.5 * rho * layer
    if P is None:
        if noise is not None or not robust:
            raise ValueError("ultimate_level needs P with noise or without the robust term")
        return c / alpha
    b = rho * float(np.linalg.norm(np.linalg.cholesky(P)[2:, :], 2))
    nz = noise or NoiseTerms(0.0, 0.0, 0.0, 0.0, 0.0)
    c3 = 2.0 * rho * nz.robust if robust else 0.0
    def square(x: float) -> float:  # x·x is inf on overflow, where x**2 raises
        return x * x

    levels = [square(2 * (b + nz.gain) / alpha + math.sqrt(c3 / alpha))]
    if robust:
        c_n = c + 4.0 * rho * nz.robust
        levels.append(c / alpha if noise is None else square(2 * nz.gain / alpha + math.sqrt(c_n / alpha)))
        if nz.b is not None:
            levels.append((nz.b * nz.level + c_n) / alpha)
    return min(levels)


def error_from_level(W: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(‖e‖ bound, ‖e_p‖ bound) from a Lyapunov level bound W."""
    lam_min = float(np.linalg.eigvalsh(P)[0])
    W = np.maximum(W, 0.0)
    if not lam_min > 0:  # an uncertified P (not positive definite) bounds nothing
        return np.full(np.shape(W), np.inf), np.full(np.shape(W), np.inf)
    return np.sqrt(W / lam_min), np.sqrt(W * position_factor(P))


def finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None
