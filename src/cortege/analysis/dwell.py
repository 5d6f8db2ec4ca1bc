"""Theorems 4.2 and 4.3: the radius of the ball a switching, delayed follower converges to.

From a Theorem 4.1 certificate (P, ς₁, δ₁, δ₂ at h, α, ξ) and the trajectory constants
(ε, λ) of Assumption 3.1 ((4.4)–(4.5)):

- σ from (4.24a).  The thesis prints ``σ ≥ σ₁/(λ_min(P) + hδ₂σ₁)``.  What the proof needs
  is ``(1/σ₁)‖Pφ‖² + hδ₂‖φ‖² ≤ (1/σ)‖φ‖²``, and ``‖Pφ‖² ≤ λ_max(P)²‖φ‖²``, so the
  corrected condition is ``σ ≤ σ₁/(λ_max(P)² + hδ₂σ₁e^{2λh})`` (direction reversed,
  λ_max²; see DESIGN.md; the factor e^{2λh} is explained in :func:`sigma_corrected`).  A larger σ gives a smaller radius, so σ takes that value, with σ₁ at its
  limit ``(α − ξ)λ_min(P)`` (times 1 − 1e-9: the limit is strict).
- ς from (4.24b): the proof needs ``ρ²ς₁ + hρ²δ₁ ≤ ρ²/ς``, i.e. ``ς ≤ 1/(ς₁ + hδ₁)``;
  the thesis prints ≥ but uses the equality, which is the largest allowed value.
- γ = ε²/(σ(2λ − ξ)) (4.28), ζ_f = γ[(ξ/2λ)^{ξ/(2λ−ξ)} − (ξ/2λ)^{2λ/(2λ−ξ)}], and

      (4.29)  r² = (ζ_f + ρ²/(ςξ)) / (λ_min(P)(1 − e^{−ξT_d})),
      (4.34)  r² = (ζ_f + ρ²/(ςξ)) (1/(1 − e^{−ξT_a}) + N₀) / λ_min(P).

The inverse questions: the smallest T_d (or T_a) that guarantees a target radius r, or
None when r is below the limit ``√(C/λ_min(P))`` (T_d → ∞), ``√(C(1 + N₀)/λ_min(P))`` (T_a).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..checks import finite_number

SIGMA1_FRACTION = 1.0 - 1e-9
#: P ≻ 0 is accepted when λ_min(P) ≥ P_RTOL·λ_max(P) (as cortege.design.verification checks it): a P
#: that is singular but for round-off gives a radius ∝ λ_min(P)^{−1/2} with no correct digit
P_RTOL = 1e-9


def sigma_thesis(sigma1: float, lam_min: float, h: float, delta2: float) -> float:
    """(4.24a) as printed: ``σ₁/(λ_min(P) + hδ₂σ₁)``."""
    return sigma1 / (lam_min + h * delta2 * sigma1)


def sigma_corrected(sigma1: float, lam_max: float, h: float, delta2: float, lam: float = 0.0) -> float:
    """(4.24a) corrected: the largest σ with ``1/σ ≥ λ_max(P)²/σ₁ + hδ₂e^{2λh}``.

    The factor e^{2λh}: the proof bounds ``∫_{t−τ}^t δ₂‖φ(q)‖²dq`` by ``hδ₂‖φ(t)‖²``, but φ
    decays, so over the window it is up to e^{λh} larger than at t (also across a switch,
    with ε the largest gain); ``lam = 0`` drops the factor (the thesis's reading)."""
    return sigma1 / (lam_max**2 + h * delta2 * sigma1 * math.exp(2 * lam * h))


def zeta_f(gamma: float, xi: float, lam: float) -> float:
    """``γ·max_t(e^{−ξt} − e^{−2λt})`` in closed form (needs 2λ > ξ)."""
    if not 2 * lam > xi:
        raise ValueError(f"Theorems 4.2/4.3 need 2λ > ξ; got λ = {lam:g}, ξ = {xi:g}.")
    q = xi / (2 * lam)
    return gamma * (q ** (xi / (2 * lam - xi)) - q ** (2 * lam / (2 * lam - xi)))


@dataclass(frozen=True)
class DwellConstants:
    """Everything (4.29)/(4.34) need, with the σ that produced them."""

    lam_min: float
    lam_max: float
    sigma: float
    varsigma: float
    gamma: float
    zeta_f: float
    rho: float
    xi: float
    epsilon: float
    lam: float
    rule: str  # "corrected" or "thesis"

    @property
    def level(self) -> float:
        """C = ζ_f + ρ²/(ςξ)."""
        return self.zeta_f + self.rho**2 / (self.varsigma * self.xi)

    def dwell_radius(self, dwell: float) -> float:
        dwell = finite_number(dwell, "dwell")
        return math.sqrt(self.level / (self.lam_min * (1.0 - math.exp(-self.xi * dwell))))

    def average_dwell_radius(self, average_dwell: float, chatter: float) -> float:
        average_dwell, chatter = finite_number(average_dwell, "average_dwell"), finite_number(chatter, "chatter", strict=False)
        return math.sqrt(self.level * (1.0 / (1.0 - math.exp(-self.xi * average_dwell)) + chatter) / self.lam_min)

    def dwell_for_radius(self, r: float) -> float | None:
        x = self.level / (self.lam_min * finite_number(r, "radius") ** 2)
        return None if x >= 1.0 else -math.log(1.0 - x) / self.xi

    def average_dwell_for_radius(self, r: float, chatter: float) -> float | None:
        r, chatter = finite_number(r, "radius"), finite_number(chatter, "chatter", strict=False)
        y = self.lam_min * r**2 / self.level - chatter  # = 1/(1 − e^{−ξT_a})
        return None if y <= 1.0 else -math.log(1.0 - 1.0 / y) / self.xi

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["level_C"] = self.level
        d["radius_limit_dwell"] = math.sqrt(self.level / self.lam_min)
        return d


def constants(P: np.ndarray, varsigma1: float, delta1: float, delta2: float, *, h: float, alpha: float, xi: float,
              rho: float, epsilon: float, lam: float, rule: str = "corrected", sigma: float | None = None,
              varsigma: float | None = None) -> DwellConstants:
    """Build the constants of (4.29)/(4.34) from a Theorem 4.1 solution.

    ``rule``: ``"corrected"`` (default) or ``"thesis"`` for σ; or give ``sigma`` (and
    ``varsigma``) to redo someone's arithmetic with their values.
    """
    if rule not in ("corrected", "thesis"):
        raise ValueError(f"rule must be 'corrected' or 'thesis'; got {rule!r}.")
    eig = np.linalg.eigvalsh(0.5 * (P + P.T))
    lam_min, lam_max = float(eig[0]), float(eig[-1])
    if not lam_min >= P_RTOL * lam_max:  # P ≻ 0 with the margin of cortege.design.verification
        raise ValueError(f"P must be positive definite: λ_min(P) = {lam_min:.3g} is not above "
                         f"{P_RTOL:g}·λ_max(P) = {P_RTOL * lam_max:.3g}; pass a Theorem 4.1 certificate's P.")
    if not 0 < xi < alpha:
        raise ValueError(f"need 0 < ξ < α; got ξ = {xi:g}, α = {alpha:g}.")
    if not 2 * lam > xi:  # before γ = ε²/(σ(2λ − ξ)) (4.28) divides by it
        raise ValueError(f"Theorems 4.2/4.3 need 2λ > ξ; got λ = {lam:g}, ξ = {xi:g}: raise the offsets' rate λ "
                         "or lower ξ.")
    sigma1 = SIGMA1_FRACTION * (alpha - xi) * lam_min
    if sigma is None:
        sigma = (sigma_corrected(sigma1, lam_max, h, delta2, lam) if rule == "corrected"
                 else sigma_thesis(sigma1, lam_min, h, delta2))
        rule_used = rule
    else:
        rule_used = "given"
    if varsigma is None:
        varsigma = 1.0 / (varsigma1 + h * delta1)
    gamma = epsilon**2 / (sigma * (2 * lam - xi))
    return DwellConstants(lam_min, lam_max, sigma, varsigma, gamma, zeta_f(gamma, xi, lam), rho, xi, epsilon, lam,
                          rule_used)


def initial_functional(e0: np.ndarray, cert, tau0: float) -> float:
    """The Lyapunov–Krasovskii functional (4.15) at t = 0 for the constant initial history
    ``e(s) = e(0)``, s ≤ 0: ``e₀ᵀPe₀ + e₀ᵀQe₀(1 − e^{−ξτ(0)})/ξ + [e₀;e₀]ᵀZ[e₀;e₀](h − (1 − e^{−ξh})/ξ)/ξ``."""
    xi, h = cert.spec.xi, cert.spec.h
    e0 = np.asarray(e0, dtype=float)
    ee = np.concatenate((e0, e0))
    Z = np.block([[cert.Z1, np.zeros((4, 4))], [np.zeros((4, 4)), cert.Z2]])
    return float(e0 @ cert.P @ e0 + (e0 @ cert.Q @ e0) * (1 - math.exp(-xi * tau0)) / xi
                 + (ee @ Z @ ee) * (h - (1 - math.exp(-xi * h)) / xi) / xi)


def level_envelope(t: np.ndarray, V0: float, c: DwellConstants, switch_times: np.ndarray,
                   epsilons: np.ndarray) -> np.ndarray:
    """Lemma 4.1 (4.3) applied piece by piece over the actual switching schedule:

        V(t) ≤ e^{−ξ(t−t_k)}V(t_k) + γ_k(e^{−ξ(t−t_k)} − e^{−2λ(t−t_k)}) + ρ²/(ςξ)(1 − e^{−ξ(t−t_k)}),

    t ∈ [t_k, t_{k+1}], γ_k = ε_k²/(σ(2λ − ξ)) with ε_k the gain of piece k.  V is continuous
    at the switches (the offsets are), so the bound chains.  Theorem 4.2's radius is the
    schedule-free worst case of this recursion.  Returns W(t) ≥ V(t) on ``t``.
    """
    t = np.asarray(t, dtype=float)
    starts = np.concatenate(([0.0], np.asarray(switch_times, dtype=float)))
    eps = np.asarray(epsilons, dtype=float)
    if eps.shape != starts.shape:
        raise ValueError(f"need one ε per piece ({starts.size}); got {eps.size}.")
    xi, lam = c.xi, c.lam
    steady = c.rho**2 / (c.varsigma * xi)
    gam = eps**2 / (c.sigma * (2 * lam - xi))

    def piece(k: int, dt: np.ndarray, V: float) -> np.ndarray:
        a = np.exp(-xi * dt)
        return a * V + gam[k] * (a - np.exp(-2 * lam * dt)) + steady * (1 - a)

    W = np.empty_like(t)
    V = V0
    for k, t0 in enumerate(starts):
        t1 = starts[k + 1] if k + 1 < starts.size else math.inf
        sel = (t >= t0) & (t < t1) if k + 1 < starts.size else t >= t0
        W[sel] = piece(k, t[sel] - t0, V)
        if k + 1 < starts.size:
            V = float(piece(k, np.array(t1 - t0), V))
    return W
