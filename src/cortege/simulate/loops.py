"""Closed loops the simulator integrates: plant (2.1) + a control law, as pure functions.

A loop provides

``exogenous(times) -> tuple of arrays``
    every signal that depends on time only (reference position, velocity, acceleration,
    later formation offsets), evaluated for a whole block of times at once; each array
    has the time axis first.
``rhs(X, exo) -> (dX, outputs)``
    the state derivative for states ``X`` of shape (batch, robot, 4) and the exogenous
    values at one instant, plus the recorded outputs (each of shape (batch, robot, k))
    and the saturation masks under ``outputs["clipped"]``.

The simulator knows nothing else about a loop, so new laws (platoons, delay, noise)
plug in without touching the integrator.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..control import Saturation, feedback, saturate_abs, saturate_norm
from ..model import DEFAULT_V_MIN, effective_speed
from ..references import Reference

#: Names of the outputs a tracking loop records, each with its trailing size.
TRACKING_OUTPUTS = {"e": 4, "u": 2, "u_fb": 2, "inputs": 2}


@dataclass(frozen=True)
class TrackingLoop:
    """Chapter 2's closed loop: each robot tracks ``reference`` with (2.7), u = Ke + a_r.

    K : ndarray, shape (2, 4) shared, or (robot, 2, 4) per robot.
    The planar acceleration u is realised through the inverse of (2.5)
    (:func:`cortege.model.inputs_from_u`, finite at v = 0 through ``v_min``), then the
    limits of ``saturation`` are applied: ‖u‖ ≤ u_max first, then |a| ≤ a_max and
    |ω| ≤ ω_max on the actual inputs.
    """

    reference: Reference
    K: np.ndarray
    v_min: float = DEFAULT_V_MIN
    saturation: Saturation = field(default_factory=Saturation)

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=float)
        if K.shape[-2:] != (2, 4) or K.ndim not in (2, 3):
            raise ValueError(f"gain K must have shape (2, 4) or (robot, 2, 4); got {K.shape}.")
        if not np.all(np.isfinite(K)):
            raise ValueError("gain K must be finite.")
        if not (np.isfinite(self.v_min) and self.v_min > 0):
            raise ValueError(f"`v_min` must be positive; got {self.v_min!r}.")
        object.__setattr__(self, "K", K)

    output_sizes = TRACKING_OUTPUTS

    def exogenous(self, times: np.ndarray) -> tuple[np.ndarray, ...]:
        return self.reference.evaluate(times)

    def rhs(self, X: np.ndarray, exo: tuple[np.ndarray, ...]):
        ref_pos, ref_vel, ref_acc = exo
        c = np.cos(X[..., 2])
        s = np.sin(X[..., 2])
        v = X[..., 3]
        vel = np.stack((v * c, v * s), axis=-1)
        e = np.concatenate((X[..., :2] - ref_pos, vel - ref_vel), axis=-1)
        u_fb = feedback(self.K, e)
        u, clip_u = saturate_norm(u_fb + ref_acc, self.saturation.u_max)
        a = c * u[..., 0] + s * u[..., 1]
        w = (c * u[..., 1] - s * u[..., 0]) / effective_speed(v, self.v_min)
        a, clip_a = saturate_abs(a, self.saturation.a_max)
        w, clip_w = saturate_abs(w, self.saturation.omega_max)
        dX = np.concatenate((vel, w[..., None], a[..., None]), axis=-1)
        if self.saturation.active:
            u = np.stack((c * a - v * s * w, s * a + v * c * w), axis=-1)  # the u actually applied
        outputs = {
            "e": e,
            "u": u,
            "u_fb": u_fb,
            "inputs": np.stack((a, w), axis=-1),
            "clipped": {"u_max": clip_u, "a_max": clip_a, "omega_max": clip_w},
        }
        return dX, outputs


@dataclass(frozen=True)
class OpenLoop:
    """Constant inputs ``(a, ω)`` for every robot: the plant (2.1) alone (used to test the integrator)."""

    a: float
    omega: float

    output_sizes = {"inputs": 2}

    def exogenous(self, times: np.ndarray) -> tuple[np.ndarray, ...]:
        return (np.zeros(np.shape(times)),)

    def rhs(self, X: np.ndarray, exo):
        v = X[..., 3]
        th = X[..., 2]
        one = np.ones_like(v)
        dX = np.stack((v * np.cos(th), v * np.sin(th), self.omega * one, self.a * one), axis=-1)
        inputs = np.stack((self.a * one, self.omega * one), axis=-1)
        return dX, {"inputs": inputs, "clipped": {}}
