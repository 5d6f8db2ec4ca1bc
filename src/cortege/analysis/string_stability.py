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

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from ..model import A, B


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


# --------------------------------------------------------------------------- propagation along the chain
def acceleration_transfer(K_eff: np.ndarray, s) -> np.ndarray:
    """``G(s) = −K_eff (sI − A − BK_eff)⁻¹ B`` at complex ``s`` (any shape); shape ``s.shape + (2, 2)``."""
    s = np.asarray(s, dtype=complex)
    Acl = A + B @ K_eff
    M = s[..., None, None] * np.eye(4) - Acl
    return -K_eff @ np.linalg.solve(M, np.broadcast_to(B, M.shape[:-2] + B.shape).astype(complex))


def group_delay(K_eff: np.ndarray, omega, direction=(1.0, 0.0)) -> np.ndarray:
    """Group delay ``τ_g(ω) = −d arg g(jω)/dω`` [s] of one link, ``g = dᵀG d`` along the unit
    ``direction`` d (for the isotropic gains of the thesis, ``K_eff = [k1 I, k2 I]``, G = g·I and
    d does not matter); shape of ``omega``.

    Exact, no finite difference: with ``R = (jωI − A − BK_eff)⁻¹``, ``dG/dω = j K_eff R² B``, so
    ``τ_g = −Im(g′/g)``.  Per axis ``g(s) = (kd s + kp)/(s² + kd s + kp)`` (kp = −k1, kd = −k2), whose
    group delay is ``kd(kp + ω²)/((kp − ω²)² + kd²ω²) − kd·kp/(kp² + kd²ω²)``; it is 0 at ω = 0.
    """
    omega = np.asarray(omega, dtype=float)
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    Acl = A + B @ K_eff
    M = 1j * omega[..., None, None] * np.eye(4) - Acl
    RB = np.linalg.solve(M, np.broadcast_to(B, M.shape[:-2] + B.shape).astype(complex))
    g = d @ (-K_eff @ RB) @ d
    dg = d @ (1j * K_eff @ np.linalg.solve(M, RB)) @ d
    return -np.imag(dg / g)


def _sup_gain_on_line(K_eff: np.ndarray, shift: float, n_grid: int = 1000) -> float:
    """``sup_ν σ_max(G(shift + jν))``: the peak gain of the link along the vertical line
    ``Re s = shift`` (``shift = 0`` is :func:`peak_gain`'s peak); a log grid refined around its
    best point by bounded scalar optimisation."""
    scale = max(float(np.abs(np.linalg.eigvals(A + B @ K_eff)).max()), abs(shift), 1e-12)
    grid = np.concatenate(([0.0], np.logspace(-6, 4, n_grid) * scale))

    def gain(nu):
        return np.linalg.svd(acceleration_transfer(K_eff, shift + 1j * np.asarray(nu)), compute_uv=False)[..., 0]

    values = gain(grid)
    k = int(np.argmax(values))
    best = float(values[k])
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    if hi > lo:
        res = minimize_scalar(lambda nu: -float(gain(nu)), bounds=(lo, hi), method="bounded",
                              options={"xatol": 1e-10 * hi})
        best = max(best, float(-res.fun))
    return best


@dataclass(frozen=True)
class Arrival:
    """When a leader disturbance ``sin(ωt)``, switched on at t = 0, has reached the end of a chain of
    ``links`` identical links (arrays of the shape of ``links``)."""

    links: np.ndarray
    group_delay: float  # τ_g(ω) of one link [s]
    front: np.ndarray  # links·τ_g: when the envelope's front (its centre) arrives [s]
    settled: np.ndarray  # when the start-up transient is below `tolerance` of the steady amplitude [s]
    tolerance: float


def disturbance_arrival(K_eff: np.ndarray, omega: float, links, tolerance: float = 0.01,
                        direction=(1.0, 0.0), n_shift: int = 100) -> Arrival:
    """When the disturbance ``sin(ωt)`` entering a chain of N = ``links`` links has arrived and
    settled at its end.

    The envelope travels at the group delay: its front reaches link N at ``N·τ_g(ω)``.  Behind the
    front the start-up transient dies out; its size is bounded by moving the inverse-Laplace contour
    of ``G(s)^N U(s)`` (U the input's transform) from the imaginary axis to ``Re s = −x``, between the
    axis and the slowest closed-loop pole ``−λ_min``: the steady sinusoid is the residue at ``±jω``,
    and what is left is at most ``e^{−xt} M(−x)^N`` with ``M(−x) = sup_ν σ_max(G(−x + jν))``.  So the
    transient is below ``tolerance × g^N`` (g = σ_max(G(jω)), the steady amplitude) once

        t ≥ min over 0 < x < λ_min of  [N·ln(M(−x)/g) + ln(1/tolerance)] / x          (a Chernoff bound)

    (the O(1) factor from the input's transform is left out: compared with a linear simulation of
    the chain the bound is 1.2–2.7× the measured 1 % settling time at the worst frequency).  For
    small x, ``ln M(−x) ≈ ln g + x·τ_g + x²c/2`` at the peak, so the bound is
    ``N·τ_g + √(2cN·ln(1/tolerance))`` — the group delay plus a spread growing like √N — and it needs
    no rule of thumb for the transient: a slow pole that a zero nearly cancels (as in the thesis's
    layers, kd² ≫ kp) barely raises M and so barely delays the settling, whereas ``4/λ_min`` would.
    Away from the peak (g < sup M) the transient's content near the peak grows faster along the chain
    than the disturbance itself, and the bound grows like N, as it must.  ``settled`` is the larger of
    the bound and the front; an unstable link gives ``inf``.
    """
    links = np.asarray(links, dtype=float)
    tau = float(group_delay(K_eff, np.array(omega), direction))
    front = links * max(tau, 0.0)
    lam = float(np.min(-np.linalg.eigvals(A + B @ K_eff).real))
    g = float(acceleration_gain(K_eff, np.array(omega)))
    if lam <= 0 or g <= 0:
        return Arrival(links, tau, front, np.full(links.shape, np.inf), tolerance)
    # every x in (0, λ_min) gives a valid bound: the minimum over a fine grid is one, too
    x = lam * np.geomspace(1e-4, 1.0 - 1e-3, n_shift)
    log_ratio = np.array([math.log(max(_sup_gain_on_line(K_eff, -xi), g) / g) for xi in x])
    bound = (links[..., None] * log_ratio + math.log(1.0 / tolerance)) / x
    settled = np.maximum(np.nan_to_num(bound, nan=np.inf).min(axis=-1), front)
    return Arrival(links, tau, front, settled, tolerance)
