"""Delay margins of the delayed loop ``ė = Ae + BK e(t − τ)`` (4.10 without disturbances).

Two answers to "how much delay is safe":

- :func:`exact_constant_delay_margin` — for a *constant* delay, the exact margin of the
  linear closed loop.  Its characteristic equation is ``det(sI − A − BK e^{−sτ}) = 0``; a
  root crosses the imaginary axis at ``s = jω`` when ``1/e^{−jωτ}`` is an eigenvalue μ of
  ``M(ω) = (jωI − A)⁻¹BK`` with ``|μ| = 1``.  The crossing frequencies are the roots of
  ``|μ_k(ω)| − 1`` (found on a log grid and refined with Brent's method); at each,
  ``τ = arg(μ)/ω`` modulo ``2π/ω`` (the smallest positive one), and the margin is the
  smallest such τ (A + BK must be Hurwitz: the loop is stable at τ = 0).  Returns the
  margin, its crossing frequency and every distinct crossing (ω, τ).
- :func:`cortege.design.delay.max_delay_bound` — the largest h for which Theorem 4.1's
  LMI (4.12) is feasible for a given rate bound b: a sufficient condition, smaller.

For K = [k₁I, k₂I] both axes share one characteristic equation,
``s² − k₂s e^{−sτ} − k₁e^{−sτ} = 0``, and the margin has a closed form (used as a
cross-check in the tests).  At ``s = jω``: ``−ω² = (k₁ + jk₂ω)e^{−jωτ}``.  Moduli give
``ω⁴ = k₁² + k₂²ω²``, so ``ω² = (k₂² + √(k₂⁴ + 4k₁²))/2``; phases give
``e^{−jωτ} = −ω²/(k₁ + jk₂ω)``, so ``ωτ = −arg(−ω²/(k₁ + jk₂ω)) mod 2π``, which for the
Hurwitz gains (k₁, k₂ < 0) is ``τ = atan2(−k₂ω, −k₁)/ω``, in ``(0, π/(2ω))``.  The axes'
crossings coincide and are listed once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from ..model import A, B


@dataclass(frozen=True)
class DelayMargin:
    tau: float | None  # None: stable for every constant delay
    frequency: float | None  # crossing frequency ω [rad/s]
    crossings: tuple[tuple[float, float], ...]  # every distinct (ω, smallest τ at ω) found, ascending ω

    def to_dict(self) -> dict:
        return {"exact_constant_delay": self.tau, "crossover_frequency": self.frequency,
                "crossings": [list(c) for c in self.crossings]}


def _moduli(K: np.ndarray, omega: float) -> np.ndarray:
    M = np.linalg.solve(1j * omega * np.eye(4) - A, B @ K)
    return np.sort(np.abs(np.linalg.eigvals(M)))[::-1]


def characteristic(K: np.ndarray, s: complex, tau: float) -> complex:
    """``det(sI − A − BK e^{−sτ})``: zero at the roots of the delayed loop."""
    return complex(np.linalg.det(s * np.eye(4) - A - B @ K * np.exp(-s * tau)))


def exact_constant_delay_margin(K: np.ndarray, omega_range: tuple[float, float] = (1e-4, 1e4),
                                points: int = 4000) -> DelayMargin:
    """The smallest constant delay at which ``ė = Ae + BKe(t − τ)`` loses stability (see module doc)."""
    K = np.asarray(K, dtype=float)
    if np.max(np.linalg.eigvals(A + B @ K).real) >= 0:
        raise ValueError("A + BK is not Hurwitz: the loop is unstable without delay, so it has no delay margin.")
    grid = np.geomspace(*omega_range, points)
    mods = np.array([_moduli(K, w) for w in grid])  # (points, 4), descending
    crossings = []
    for k in range(mods.shape[1]):
        g = mods[:, k] - 1.0
        for i in np.flatnonzero(np.sign(g[:-1]) * np.sign(g[1:]) < 0):
            w = brentq(lambda x: _moduli(K, x)[k] - 1.0, grid[i], grid[i + 1], xtol=1e-14, rtol=1e-14)
            M = np.linalg.solve(1j * w * np.eye(4) - A, B @ K)
            mu = np.linalg.eigvals(M)
            mu = mu[np.argmin(np.abs(np.abs(mu) - 1.0))]
            tau = math.fmod(math.atan2(mu.imag, mu.real), 2 * math.pi) / w
            if tau <= 0:
                tau += 2 * math.pi / w
            if not any(math.isclose(w, w0, rel_tol=1e-8) and math.isclose(tau, t0, rel_tol=1e-8) for w0, t0 in crossings):
                crossings.append((float(w), float(tau)))  # the same crossing is found once per equal eigenvalue
    if not crossings:
        return DelayMargin(None, None, ())
    w, tau = min(crossings, key=lambda c: c[1])
    return DelayMargin(tau, w, tuple(sorted(crossings)))


def closed_form_margin(k1: float, k2: float) -> tuple[float, float]:
    """(τ*, ω) for K = [k₁I, k₂I] (k₁, k₂ < 0): the per-axis closed form of the module doc."""
    w = math.sqrt((k2**2 + math.sqrt(k2**4 + 4 * k1**2)) / 2)
    # −ω² = (k₁ + jk₂ω)e^{−jωτ}  ⇒  e^{−jωτ} = −ω²/(k₁ + jk₂ω)
    z = -(w**2) / complex(k1, k2 * w)
    tau = -math.atan2(z.imag, z.real) / w
    if tau <= 0:
        tau += 2 * math.pi / w
    return tau, w
