"""Closed loops the simulator integrates: plant (2.1) + a control law, as pure functions.

A loop provides

``exogenous(times) -> tuple of arrays``
    every signal that depends on time only (reference position, velocity, acceleration,
    later formation offsets), evaluated for a whole block of times at once; each array
    has the time axis first.
``rhs(X, exo, noise) -> (dX, outputs)``
    the state derivative for states ``X`` of shape (batch, robot, 4), the exogenous
    values at one instant and the measurement noise δ (shape (batch, robot, 4), or None)
    that the law adds to the error it measures ((2.20), (3.17)), plus the recorded outputs (each of shape (batch, robot, k))
    and boolean masks under ``outputs["counts"]`` that the simulator counts per step
    (saturation limits active, the robust term outside its boundary layer).

The simulator knows nothing else about a loop, so new laws (platoons, delay, noise)
plug in without touching the integrator.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..checks import finite_array, finite_number
from ..control import Saturation, feedback, robust_term, saturate_abs, saturate_norm
from ..model import DEFAULT_V_MIN, inputs_from_u, planar_velocity, tracking_error, u_from_inputs, unicycle_rhs
from ..signals.references import Reference

#: Names of the outputs a tracking loop records, each with its trailing size.
TRACKING_OUTPUTS = {"e": 4, "u": 2, "u_fb": 2, "inputs": 2}


def realise(X: np.ndarray, u: np.ndarray, v_min: float, saturation: Saturation):
    """Turn demanded planar accelerations u into the state derivative of (2.1).

    Applies ‖u‖ ≤ u_max, the inverse of (2.5) (:func:`~cortege.model.inputs_from_u`, finite
    at v = 0 through ``v_min``), then |a| ≤ a_max and |ω| ≤ ω_max, and (2.1)
    (:func:`~cortege.model.unicycle_rhs`).  Returns ``(dX, u_applied, inputs, counts)``;
    ``u_applied`` is the planar acceleration the robot really gets (2.5) (equal to u without
    saturation).
    """
    u, clip_u = saturate_norm(u, saturation.u_max)
    inputs = inputs_from_u(X, u, v_min)
    a, clip_a = saturate_abs(inputs[..., 0], saturation.a_max)
    w, clip_w = saturate_abs(inputs[..., 1], saturation.omega_max)
    if saturation.active:
        inputs = np.stack((a, w), axis=-1)
        u = u_from_inputs(X, inputs)
    counts = {"u_max": clip_u, "a_max": clip_a, "omega_max": clip_w}
    return unicycle_rhs(X, inputs), u, inputs, counts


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
        finite_array(K, "K", None, prefix="gain ")
        finite_number(self.v_min, "v_min")
        object.__setattr__(self, "K", K)

    output_sizes = TRACKING_OUTPUTS

    def exogenous(self, times: np.ndarray) -> tuple[np.ndarray, ...]:
        return self.reference.evaluate(times)

    delay_mask = None  # a tracking loop delays every robot when the simulator is given a delay

    def error(self, X: np.ndarray, exo: tuple[np.ndarray, ...]) -> np.ndarray:
        """The tracking error (2.2) of every robot, shape (batch, robot, 4)."""
        ref_pos, ref_vel, _ = exo
        return tracking_error(X, ref_pos, ref_vel)

    def rhs(self, X: np.ndarray, exo: tuple[np.ndarray, ...], noise=None, delayed=None):
        ref_pos, ref_vel, ref_acc = exo
        e = tracking_error(X, ref_pos, ref_vel)
        if delayed is not None:
            measured = delayed  # (4.10): the law sees e(t − τ(t)) (+ the noise held then)
        else:
            measured = e if noise is None else e + noise  # (2.20): u = K(e + δ) + a_r
        u_fb = feedback(self.K, measured)
        dX, u, inputs, counts = realise(X, u_fb + ref_acc, self.v_min, self.saturation)
        return dX, {"e": e, "u": u, "u_fb": u_fb, "inputs": inputs, "counts": counts}


@dataclass(frozen=True)
class OpenLoop:
    """Constant inputs ``(a, ω)`` for every robot: the plant (2.1) alone (used to test the integrator)."""

    a: float
    omega: float

    output_sizes = {"inputs": 2}

    def exogenous(self, times: np.ndarray) -> tuple[np.ndarray, ...]:
        return (np.zeros(np.shape(times)),)

    def rhs(self, X: np.ndarray, exo, noise=None, delayed=None):
        one = np.ones_like(X[..., 3])
        inputs = np.stack((self.a * one, self.omega * one), axis=-1)
        return unicycle_rhs(X, inputs), {"inputs": inputs, "counts": {}}


@dataclass(frozen=True)
class PlatoonLoop:
    """Chapter 3's predecessor-following platoon, robot 1 the leader (index 0).

    Leader: the tracking law (2.7) ``u¹ = K¹e¹ + a_r`` on ``reference``.
    Follower i ≥ 2: error (3.4)–(3.5) ``eⁱ = [pᵢ − pᵢ₋₁ − dⁱ(t); vᵢ − vᵢ₋₁]`` and the robust
    law (3.8) ``uⁱ = Kⁱeⁱ − ρᵢ BᵀPⁱeⁱ / max(‖BᵀPⁱeⁱ‖, ϑᵢ)`` (continuous boundary layer,
    :func:`cortege.control.robust_term`).  All robots are updated with array operations;
    there is no loop over robots.

    K : shape (n, 2, 4), row 0 the leader's gain.
    BtP : shape (n, 2, 4), ``BᵀPⁱ`` of each follower (row 0 unused, zero).
    rho, layer : shape (n,), ρᵢ and ϑᵢ (row 0 zero and one).
    offsets : object with ``evaluate(t) -> (d, ḋ)`` for the n−1 followers.
    """

    reference: Reference
    offsets: object
    K: np.ndarray
    BtP: np.ndarray
    rho: np.ndarray
    layer: np.ndarray
    v_min: float = DEFAULT_V_MIN
    saturation: Saturation = field(default_factory=Saturation)
    #: which robots measure late when the simulator is given a delay (4.10); default: the followers
    delay_mask: np.ndarray | None = None

    output_sizes = {"e": 4, "u": 2, "u_fb": 2, "u_robust": 2, "inputs": 2}
    varying = ("u",)

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=float)
        n = K.shape[0]
        if K.shape != (n, 2, 4) or n < 2:
            raise ValueError(f"platoon gains K must have shape (robots ≥ 2, 2, 4); got {K.shape}.")
        finite_array(K, "K", None, prefix="platoon ")
        BtP = finite_array(self.BtP, "BtP", None, shape=(n, 2, 4), prefix="platoon ")  # BᵀPⁱ
        rho = finite_array(self.rho, "rho", strict=False, shape=(n,), prefix="platoon ")  # one per robot
        layer = finite_array(self.layer, "layer", shape=(n,), prefix="platoon ")
        if self.offsets.n_followers != n - 1:
            raise ValueError(f"the formation has {self.offsets.n_followers} offsets for {n - 1} followers.")
        mask = np.arange(n) > 0 if self.delay_mask is None else np.asarray(self.delay_mask, dtype=bool)
        if mask.shape != (n,):
            raise ValueError(f"delay_mask must have one entry per robot ({n}); got shape {mask.shape}.")
        object.__setattr__(self, "delay_mask", mask)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "BtP", BtP)
        object.__setattr__(self, "rho", rho)
        object.__setattr__(self, "layer", layer)

    def exogenous(self, times: np.ndarray) -> tuple[np.ndarray, ...]:
        pos, vel, acc = self.reference.evaluate(times)
        d, dd = self.offsets.evaluate(times)
        return pos, vel, acc, d

    @staticmethod
    def errors(X: np.ndarray, ref_pos, ref_vel, d) -> np.ndarray:
        """Stacked errors of the leader (2.2) and the followers (3.4)–(3.5), shape (batch, n, 4)."""
        lead = tracking_error(X[..., :1, :], ref_pos, ref_vel)
        p, vel = X[..., :2], planar_velocity(X)
        foll = np.concatenate((p[..., 1:, :] - p[..., :-1, :] - d, vel[..., 1:, :] - vel[..., :-1, :]), axis=-1)
        return np.concatenate((lead, foll), axis=-2)

    def error(self, X: np.ndarray, exo: tuple[np.ndarray, ...]) -> np.ndarray:
        ref_pos, ref_vel, _, d = exo
        return self.errors(X, ref_pos, ref_vel, d)

    def rhs(self, X: np.ndarray, exo: tuple[np.ndarray, ...], noise=None, delayed=None):
        ref_pos, ref_vel, ref_acc, d = exo
        e = self.errors(X, ref_pos, ref_vel, d)
        measured = e if noise is None else e + noise  # (3.17): the law sees ẽ = e + δ
        if delayed is not None:  # (4.10): the delayed robots see ẽ(t − τ(t))
            measured = np.where(self.delay_mask[:, None], delayed, measured)
        u_fb = feedback(self.K, measured)
        u_rob, outside = robust_term(feedback(self.BtP, measured), self.rho, self.layer)
        u = u_fb + u_rob
        u[..., 0, :] += ref_acc
        dX, u, inputs, counts = realise(X, u, self.v_min, self.saturation)
        counts["outside_layer"] = outside
        return dX, {"e": e, "u": u, "u_fb": u_fb, "u_robust": u_rob, "inputs": inputs, "counts": counts}
