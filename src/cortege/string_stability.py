"""String stability of predecessor following: frequency-domain peak and simulated amplification.

Small-signal model of follower i inside its boundary layer, where the robust law (3.8)
is linear, ``u = K_eff e`` with ``K_eff = K − (ρ/ϑ)BᵀP``:

    ė = (A + B K_eff) e − B s,     u = K_eff e,

so the transfer from the predecessor's acceleration s to the follower's acceleration u is
``G(s) = −K_eff (sI − A − BK_eff)⁻¹ B`` (2×2, ``G(0) = I``).  The chain is string stable
in this sense iff ``sup_ω σ_max(G(jω)) ≤ 1``; for double integrators following a
predecessor at constant spacing it never is (DESIGN.md), and the peak says how fast
disturbances grow: after m followers by up to ``peak^m``.  Outside the layer the law
saturates at ρ and the linear model overstates the growth; the simulated amplification
(:func:`simulated_amplification`) shows what the nonlinear platoon does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from .model import A, B


def effective_gain(K: np.ndarray, BtP: np.ndarray | None = None, rho: float = 0.0, layer: float = 1.0) -> np.ndarray:
    """``K − (ρ/ϑ)BᵀP``: the follower's linear gain inside the boundary layer."""
    K = np.asarray(K, dtype=float)
    if BtP is None or rho == 0.0:
        return K
    return K - (rho / layer) * np.asarray(BtP, dtype=float)


def acceleration_gain(K_eff: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``σ_max(G(jω))`` for each ω ≥ 0; shape of ``omega``."""
    omega = np.asarray(omega, dtype=float)
    Acl = A + B @ K_eff
    M = 1j * omega[..., None, None] * np.eye(4) - Acl
    G = -K_eff @ np.linalg.solve(M, np.broadcast_to(B, M.shape[:-2] + B.shape).astype(complex))
    return np.linalg.svd(G, compute_uv=False)[..., 0]


@dataclass(frozen=True)
class PeakGain:
    peak: float
    frequency: float  # rad/s at which the peak occurs

    @property
    def string_stable(self) -> bool:
        return self.peak <= 1.0 + 1e-9

    def to_dict(self) -> dict:
        return {"peak_gain": self.peak, "peak_frequency_rad_s": self.frequency, "string_stable": self.string_stable}


def peak_gain(K_eff: np.ndarray, n_grid: int = 4000) -> PeakGain:
    """``sup_ω σ_max(G(jω))``: a log grid over 10⁻⁶…10⁴ times the closed-loop scale, refined
    by bounded scalar optimisation around the best grid point."""
    eig = np.abs(np.linalg.eigvals(A + B @ K_eff))
    scale = max(float(eig.max()), 1e-12)
    grid = np.logspace(-6, 4, n_grid) * scale
    values = acceleration_gain(K_eff, grid)
    k = int(np.argmax(values))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    best_w, best = grid[k], float(values[k])
    if hi > lo:
        res = minimize_scalar(
            lambda w: -float(acceleration_gain(K_eff, np.array(w))), bounds=(lo, hi), method="bounded",
            options={"xatol": 1e-12 * hi},
        )
        if -res.fun > best:
            best_w, best = float(res.x), float(-res.fun)
    dc = float(acceleration_gain(K_eff, np.array(0.0)))
    if dc >= best:
        return PeakGain(dc, 0.0)
    return PeakGain(best, best_w)
