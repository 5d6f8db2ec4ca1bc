"""Unicycle with a dynamic extension and its feedback linearisation (thesis §2.2).

State of one robot ``s = (x, y, θ, v)``, inputs ``(a, ω)`` — equation (2.1)::

    ẋ = v cos θ,  ẏ = v sin θ,  θ̇ = ω,  v̇ = a.

The map (2.5)

    u = M(θ, v) [a, ω]ᵀ,   M = [[cos θ, −v sin θ], [sin θ, v cos θ]]

makes ``(ẍ, ÿ) = u``, so the tracking error ``e = [e_p; e_v]`` obeys the double
integrator (2.6) ``ė = A e + B u − B a_r``.

``det M = v``: the inverse does not exist at rest.  :func:`inputs_from_u` divides by
``v_eff = sign⁺(v)·max(|v|, v_min)`` (``sign⁺(0) = +1``), so it is exact whenever
``|v| ≥ v_min`` and, below, turns the robot with a finite rate ``|ω| ≤ ‖u‖ / v_min``
while the tangential part ``a`` stays exact.  Every function takes arrays whose last
axis is the state or input and broadcasts over any leading axes ``(batch, robot)``.
"""

from __future__ import annotations

import numpy as np

from .checks import finite_number

#: Error dynamics (2.6): A is the planar double integrator, B selects the velocity rows.
A = np.array(
    [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
)
B = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])

#: Default lower bound on |v| used by the inverse map [m/s].
DEFAULT_V_MIN = 1e-3


def _stack(*components: np.ndarray) -> np.ndarray:
    """``np.stack(components, axis=-1)`` for equal shapes, without its per-call overhead (the
    simulator calls these functions at every RK4 stage)."""
    return np.concatenate([c[..., None] for c in components], axis=-1)


def unicycle_rhs(state: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """Right-hand side of (2.1).

    Parameters
    ----------
    state : ndarray, shape (..., 4)
        ``(x, y, θ, v)``.
    inputs : ndarray, shape (..., 2)
        ``(a, ω)``.

    Returns
    -------
    ndarray, shape (..., 4)
        ``(v cos θ, v sin θ, ω, a)``.
    """
    return np.concatenate((planar_velocity(state), inputs[..., ::-1]), axis=-1)


def u_from_inputs(state: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """The linearising map (2.5): ``u = M(θ, v) [a, ω]ᵀ``, i.e. the planar acceleration.

    state : shape (..., 4); inputs : shape (..., 2); returns shape (..., 2).
    """
    c = np.cos(state[..., 2])
    s = np.sin(state[..., 2])
    v = state[..., 3]
    a = inputs[..., 0]
    w = inputs[..., 1]
    return _stack(c * a - v * s * w, s * a + v * c * w)


def effective_speed(v: np.ndarray, v_min: float) -> np.ndarray:
    """``sign⁺(v)·max(|v|, v_min)`` with ``sign⁺(0) = +1``: never zero, equal to v for |v| ≥ v_min."""
    return np.where(v < 0.0, np.minimum(v, -v_min), np.maximum(v, v_min))


def inputs_from_u(state: np.ndarray, u: np.ndarray, v_min: float = DEFAULT_V_MIN) -> np.ndarray:
    """Inverse of (2.5): the ``(a, ω)`` that realise the planar acceleration ``u``.

    ``a = cos θ u₁ + sin θ u₂`` (exact for every v) and
    ``ω = (−sin θ u₁ + cos θ u₂) / v_eff`` with ``v_eff`` from :func:`effective_speed`.
    Exact inverse of :func:`u_from_inputs` when ``|v| ≥ v_min``; finite for every v.

    state : shape (..., 4); u : shape (..., 2); returns shape (..., 2).
    """
    finite_number(v_min, "v_min")  # it bounds the turn rate at rest
    c = np.cos(state[..., 2])
    s = np.sin(state[..., 2])
    a = c * u[..., 0] + s * u[..., 1]
    w = (c * u[..., 1] - s * u[..., 0]) / effective_speed(state[..., 3], v_min)
    return _stack(a, w)


def planar_velocity(state: np.ndarray) -> np.ndarray:
    """``(v cos θ, v sin θ)``: the robot's velocity in the plane, shape (..., 2)."""
    theta = state[..., 2:3]
    return state[..., 3:4] * np.concatenate((np.cos(theta), np.sin(theta)), axis=-1)


def tracking_error(
    state: np.ndarray, ref_pos: np.ndarray, ref_vel: np.ndarray
) -> np.ndarray:
    """Error (2.2)–(2.4): ``e = (x − x_r, y − y_r, v cos θ − v_xr, v sin θ − v_yr)``.

    state : shape (..., 4); ref_pos, ref_vel : shape (..., 2) broadcastable; returns (..., 4).
    """
    return np.concatenate((state[..., :2] - ref_pos, planar_velocity(state) - ref_vel), axis=-1)


def state_from_planar(pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
    """The unicycle state with position ``pos`` moving with planar velocity ``vel``.

    The heading is ``atan2(v_y, v_x)`` (0 for zero velocity).  Shapes (..., 2) → (..., 4).
    """
    pos = np.asarray(pos, dtype=float)
    vel = np.asarray(vel, dtype=float)
    speed = np.hypot(vel[..., 0], vel[..., 1])
    theta = np.arctan2(vel[..., 1], vel[..., 0])
    return np.concatenate((pos, theta[..., None], speed[..., None]), axis=-1)
