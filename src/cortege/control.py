"""Control laws as pure functions of measured errors (thesis (2.7)) and input saturation.

Every function broadcasts over leading axes ``(batch, robot)``; gains may be shared,
shape (2, 4), or per robot, shape (robot, 2, 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .checks import finite_array, finite_number


def gain_matrix(value, name: str = "gain") -> np.ndarray:
    """The one reading of a gain: ``[k1, k2]`` → ``K = [k₁ I₂, k₂ I₂]`` (the thesis's structure,
    (2.34)); a 2×4 matrix (nested lists or an array) as it is.  Returns a finite float (2, 4)
    array, or a ValueError naming the field ``name`` and the two accepted forms."""
    try:
        g = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"`{name}` must be numbers: [k1, k2] (K = [k1 I, k2 I]) or a 2x4 matrix; "
                         f"got {value!r}.") from None
    if g.shape == (2,):
        g = np.hstack((g[0] * np.eye(2), g[1] * np.eye(2)))
    elif g.shape != (2, 4):
        raise ValueError(f"`{name}` must be [k1, k2] (K = [k1 I, k2 I]) or a 2x4 matrix; got shape {g.shape}.")
    return finite_array(g, name, None)


def feedback(K: np.ndarray, e: np.ndarray) -> np.ndarray:
    """``K e`` for errors of shape (..., robot, 4) and K of shape (2, 4) or (robot, 2, 4)."""
    return np.matmul(K, e[..., None])[..., 0]


def tracking_law(K: np.ndarray, e: np.ndarray, a_ref: np.ndarray) -> np.ndarray:
    """The tracking law (2.7): ``u = K e + a_r``; returns shape (..., robot, 2)."""
    return feedback(K, e) + a_ref


@dataclass(frozen=True)
class Saturation:
    """Actuator limits, each optional (None: no limit).

    u_max     : bound on ‖u‖, the planar acceleration of (2.5) [m/s²]; u is scaled
                along its own direction when it exceeds the bound.
    a_max     : bound on |a|, the tangential acceleration of (2.1) [m/s²].
    omega_max : bound on |ω|, the turn rate [rad/s].
    """

    u_max: float | None = None
    a_max: float | None = None
    omega_max: float | None = None

    def __post_init__(self) -> None:
        for name in ("u_max", "a_max", "omega_max"):
            value = getattr(self, name)
            if value is not None:
                finite_number(value, name, prefix="saturation ")

    @property
    def active(self) -> bool:
        return any(x is not None for x in (self.u_max, self.a_max, self.omega_max))


def saturate_norm(u: np.ndarray, bound: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Scale each vector u[..., :] down to norm ``bound``; returns (u_sat, clipped mask)."""
    if bound is None:
        return u, np.zeros(u.shape[:-1], dtype=bool)
    norm = np.sqrt(np.sum(u * u, axis=-1))
    clipped = norm > bound
    scale = np.where(clipped, bound / np.where(clipped, norm, 1.0), 1.0)
    return u * scale[..., None], clipped


def saturate_abs(x: np.ndarray, bound: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Clip x to [−bound, bound]; returns (x_sat, clipped mask)."""
    if bound is None:
        return x, np.zeros(x.shape, dtype=bool)
    return np.clip(x, -bound, bound), np.abs(x) > bound


def robust_term(BtPe: np.ndarray, rho: np.ndarray, layer: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The switching part of (3.8), ``−ρ BᵀPe/‖BᵀPe‖``, with a continuous boundary layer.

    Remark 3.1 replaces the term near ``BᵀPe = 0`` by ``Ke + ϑ``, which is not
    dimensionally sensible (DESIGN.md); cortege uses the standard continuous layer

        −ρ · w / max(‖w‖, ϑ),   w = BᵀPe,

    i.e. ``−ρ w/‖w‖`` outside ``‖w‖ < ϑ`` and the linear ``−ρ w/ϑ`` inside; both agree
    on ``‖w‖ = ϑ`` and the norm never exceeds ρ.

    BtPe : shape (..., robot, 2); rho, layer : shape (robot,).
    Returns (term, outside) where ``outside`` marks ‖w‖ ≥ ϑ, shape (..., robot).
    """
    norm = np.sqrt(np.sum(BtPe * BtPe, axis=-1))
    outside = norm >= layer
    return -(rho / np.maximum(norm, layer))[..., None] * BtPe, outside
