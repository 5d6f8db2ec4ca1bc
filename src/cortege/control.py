"""Control laws as pure functions of measured errors (thesis (2.7)) and input saturation.

Every function broadcasts over leading axes ``(batch, robot)``; gains may be shared,
shape (2, 4), or per robot, shape (robot, 2, 4).
"""

from __future__ import annotations

import math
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


# --------------------------------------------------------------------------- spacing policies
# The followers' laws beyond the thesis's constant spacing (cortege.spacing.SpacingPolicy;
# docs: the issue-12 conventions).  Per follower i, per axis: e_p = pᵢ − pᵢ₋₁ − dᵢ (+ h vᵢ),
# e_v = vᵢ − vᵢ₋₁ (− ḋᵢ with feed-forward offsets), uᵢ the applied planar acceleration.


def headway_error(e: np.ndarray, velocity: np.ndarray, h: float) -> np.ndarray:
    """The constant-time-headway error: ``[e_p + h vᵢ; e_v]`` (the gap grows with the follower's
    own speed).  e : shape (..., 4); velocity : shape (..., 2), the follower's planar velocity."""
    return np.concatenate((e[..., :2] + h * velocity, e[..., 2:]), axis=-1)


def cacc_rate(u: np.ndarray, K: np.ndarray, measured: np.ndarray, received: np.ndarray, h: float,
              d_rate: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The CACC filter (Ploeg et al., IEEE T-ITS 2014): ``u̇ᵢ = (−uᵢ + K[e_p; ė_p] + uᵢ₋₁(t − θ)) / h``.

    ``ė_p = e_v + h uᵢ − ḋᵢ`` is the headway error's rate written with the filter state uᵢ (the
    applied acceleration), so there is no algebraic loop.
    u : shape (..., 2), the filter states; K : (2, 4) or (robot, 2, 4); measured : (..., 4), the
    headway error ``[e_p; e_v]`` as the law measures it; received : (..., 2), the predecessor's
    communicated acceleration, θ late; d_rate : (..., 2), ḋᵢ when e_v does not already contain it
    (None with feed-forward offsets).  Returns ``(u̇, K[e_p; ė_p])``.
    """
    rate = measured[..., 2:] + h * u
    if d_rate is not None:
        rate = rate - d_rate
    fb = feedback(K, np.concatenate((measured[..., :2], rate), axis=-1))
    return (-u + fb + received) / h, fb


def scalar_gains(K: np.ndarray, name: str = "K") -> tuple[float, float]:
    """``(k1, k2)`` of a gain ``K = [k1 I, k2 I]``; a ValueError for any other 2×4 matrix."""
    K = np.asarray(K, dtype=float)
    k1, k2 = K[0, 0], K[0, 2]
    if not np.array_equal(K, np.hstack((k1 * np.eye(2), k2 * np.eye(2)))):
        raise ValueError(f"`{name}` must have the form [k1 I, k2 I] for this law; got {K.tolist()}.")
    return float(k1), float(k2)


def leader_predecessor_gains(K: np.ndarray, c1: float, name: str = "K") -> tuple[np.ndarray, float]:
    """The feedback of the leader–predecessor law (Swaroop & Hedrick 1996; Rajamani, *Vehicle
    Dynamics and Control*, §7.x):

        uᵢ = (1 − C1) uᵢ₋₁ + C1 u¹ + k1 e_p + (k2 + C1 q) e_v − C1 q (vᵢ − v¹),

    ω_n² = kp = −k1, 2ζω_n = kd = −k2, q = (ζ + √(ζ² − 1)) ω_n = (kd + √(kd² − 4kp)) / 2.
    Returns ``(K_lp, g)``: ``K_lp = [k1 I, (k2 + C1 q) I]`` acting on [e_p; e_v] and
    ``g = −C1 q``, the weight of vᵢ − v¹.  Needs K = [k1 I, k2 I] with kp > 0 and kd² ≥ 4kp
    (ζ ≥ 1); refuses any other K, naming it.  Its spacing-error transfer is
    G(s) = ((1 − C1)s² + (kd − C1 q)s + kp) / (s² + kd s + kp).
    """
    k1, k2 = scalar_gains(K, name)
    kp, kd = -k1, -k2
    if not kp > 0.0 or kd * kd < 4.0 * kp:
        raise ValueError(f"the leader-predecessor law needs kp = −k1 > 0 and kd² ≥ 4 kp (ζ ≥ 1, kd = −k2); "
                         f"`{name}` has kp = {kp:g}, kd = {kd:g} (kd² − 4kp = {kd * kd - 4 * kp:.3g}).")
    q = 0.5 * (kd + np.sqrt(kd * kd - 4.0 * kp))
    return np.hstack((k1 * np.eye(2), (k2 + c1 * q) * np.eye(2))), float(-c1 * q)


def leader_predecessor_chain(f: np.ndarray, c1: float) -> np.ndarray:
    """Solve the chain ``u¹ = f¹``, ``uᵢ = (1 − C1) uᵢ₋₁ + fᵢ`` in increasing robot order.

    f : shape (..., robot, 2), f¹ the leader's command and fᵢ everything else follower i adds
    (its feedback, C1 u¹, feed-forward).  A first-order recursive filter along the robot axis
    (scipy.signal.lfilter: ``yᵢ = fᵢ + (1 − C1) yᵢ₋₁`` exactly), vectorised over the batch.
    """
    from scipy.signal import lfilter

    return lfilter([1.0], [1.0, -(1.0 - c1)], f, axis=-2)


# --------------------------------------------------------------------------- adaptive robust gain
#: The update laws of :class:`AdaptiveGain`.
ADAPTIVE_LAWS = ("thesis", "sigma")


@dataclass(frozen=True)
class AdaptiveGain:
    """An adaptive robust gain Θ̂ᵢ(t) in place of the fixed ρᵢ of (3.8) (the thesis's future work,
    Section 5.2):

        uⁱ = Kⁱẽⁱ − Θ̂ᵢ wᵢ / max(‖wᵢ‖, ϑᵢ),   wᵢ = BᵀPⁱẽⁱ  (ẽ the measured error),

    with Θ̂ᵢ(0) = ``initial`` and the update :func:`adaptive_rate` of ``law``:

    - ``"thesis"`` (as Section 5.2 writes it): dΘ̂/dt = γₐ‖w‖.  Θ̂ never decreases; under
      measurement noise w never vanishes, so Θ̂ drifts up without bound (parameter drift).
    - ``"sigma"``, the σ-modification (Ioannou & Kokotović 1983; Ioannou & Sun, *Robust Adaptive
      Control*, 1996, §8.4): dΘ̂/dt = γₐ(‖w‖ − σΘ̂).  Bounded: Θ̂(t) ≤ max(Θ̂(0), sup‖w‖/σ)
      (:meth:`bound`).

    rate      : γₐ > 0, the adaptation gain (Θ̂ per unit ‖w‖ per second).
    sigma     : σ > 0 (units of ‖w‖ per unit Θ̂; the leakage rate is γₐσ [1/s]), required by
                ``"sigma"`` and refused by ``"thesis"``.
    initial   : Θ̂(0) ≥ 0 [m/s², the unit of ρ].
    theta_max : optional Θ_max > 0 ≥ ``initial``: a projection onto [0, Θ_max] for either law —
                the rate is set to 0 where Θ̂ ≥ Θ_max and the rate is positive (a decreasing rate is
                kept).  The lower end needs no projection: both rates are ≥ −γₐσΘ̂, so Θ̂ ≥ 0 stays.
                (Integrated, the step that reaches Θ_max may pass it by up to γₐ·sup‖w‖·dt.)
    """

    law: str
    rate: float = 1.0
    sigma: float | None = None
    initial: float = 0.0
    theta_max: float | None = None

    def __post_init__(self) -> None:
        if self.law not in ADAPTIVE_LAWS:
            raise ValueError(f"adaptive `law` must be 'thesis' (dΘ̂/dt = γₐ‖w‖) or 'sigma' (dΘ̂/dt = γₐ(‖w‖ − σΘ̂)); "
                             f"got {self.law!r}.")
        object.__setattr__(self, "rate", finite_number(self.rate, "rate", prefix="adaptive "))
        if self.law == "sigma":
            if self.sigma is None:
                raise ValueError("adaptive law 'sigma' needs `sigma` > 0 (dΘ̂/dt = γₐ(‖w‖ − σΘ̂)), e.g. sigma = 0.1; "
                                 "or use law 'thesis'.")
            object.__setattr__(self, "sigma", finite_number(self.sigma, "sigma", prefix="adaptive "))
        elif self.sigma is not None:
            raise ValueError("adaptive law 'thesis' (dΘ̂/dt = γₐ‖w‖) takes no `sigma`; remove sigma or use "
                             "law 'sigma' (the σ-modification).")
        object.__setattr__(self, "initial", finite_number(self.initial, "initial", strict=False, prefix="adaptive "))
        if self.theta_max is not None:
            tmax = finite_number(self.theta_max, "theta_max", prefix="adaptive ")
            if self.initial > tmax:
                raise ValueError(f"adaptive `initial` = {self.initial:g} is above `theta_max` = {tmax:g}: the "
                                 "projection keeps Θ̂ in [0, theta_max]; lower initial or raise theta_max.")
            object.__setattr__(self, "theta_max", tmax)

    def bound(self, sup_w: float | None = None) -> float:
        """The a-priori bound on Θ̂(t): law ``"sigma"`` max(Θ̂(0), sup‖w‖/σ) (needs ``sup_w``), law
        ``"thesis"`` none (inf); either capped by ``theta_max`` when it is set."""
        if self.law == "sigma":
            if sup_w is None:
                raise ValueError("the σ-law bound max(Θ̂(0), sup‖w‖/σ) needs `sup_w`, the largest ‖w‖ = ‖BᵀPẽ‖.")
            b = max(self.initial, float(sup_w) / self.sigma)
        else:
            b = math.inf
        return b if self.theta_max is None else min(b, self.theta_max)

    def to_dict(self) -> dict:
        return {"law": self.law, "rate": self.rate, "sigma": self.sigma, "initial": self.initial,
                "theta_max": self.theta_max}


def adaptive_rate(norm_w, theta_hat, gain: AdaptiveGain) -> np.ndarray:
    """dΘ̂/dt of :class:`AdaptiveGain` (vectorised; ``norm_w`` = ‖BᵀPẽ‖ and ``theta_hat`` broadcast):

    - law ``"thesis"`` (Section 5.2, as written): dΘ̂/dt = γₐ‖w‖;
    - law ``"sigma"`` (σ-modification, Ioannou & Kokotović 1983; Ioannou & Sun 1996, §8.4):
      dΘ̂/dt = γₐ(‖w‖ − σΘ̂);
    - with ``theta_max``: the rate is set to 0 where Θ̂ ≥ Θ_max and the rate is positive
      (projection onto [0, Θ_max]).
    """
    norm_w = np.asarray(norm_w, dtype=float)
    theta_hat = np.asarray(theta_hat, dtype=float)
    if gain.law == "sigma":
        r = gain.rate * (norm_w - gain.sigma * theta_hat)
    else:
        r = gain.rate * np.broadcast_to(norm_w, np.broadcast_shapes(norm_w.shape, theta_hat.shape))
    if gain.theta_max is not None:
        r = np.where((theta_hat >= gain.theta_max) & (r > 0.0), 0.0, r)
    return r
