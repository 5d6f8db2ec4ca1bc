"""Closed loops the simulator integrates: plant (2.1) + a control law, as pure functions.

A loop provides

``exogenous(times) -> tuple of arrays``
    every signal that depends on time only (reference position, velocity, acceleration,
    later formation offsets), evaluated for a whole block of times at once; each array
    has the time axis first.
``rhs(X, exo, noise, delayed[, received]) -> (dX, outputs)``
    the state derivative for states ``X`` of shape (batch, robot, S), the exogenous
    values at one instant and the measurement noise δ (shape (batch, robot, 4), or None)
    that the law adds to the error it measures ((2.20), (3.17)), plus the recorded outputs (each of shape (batch, robot, k))
    and boolean masks under ``outputs["counts"]`` that the simulator counts per step
    (saturation limits active, the robust term outside its boundary layer).

Optionally a loop declares ``state_size`` S (default 4, ``(x, y, θ, v)``; a CACC platoon has
6, its filter states appended; a platoon with an adaptive robust gain 5, Θ̂ appended) with
``initial_state(x0)`` turning a (batch, robot, 4) start into a full one, and a link delay
``link_delay`` θ > 0 with ``communicated(X, exo, noise, delayed)`` (what every robot broadcasts,
shape (batch, robot, 2)): the simulator keeps it in a delay line and hands ``received`` (the
broadcasts at t − θ) to ``rhs``.

The simulator knows nothing else about a loop, so new laws (platoons, delay, noise)
plug in without touching the integrator.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..checks import finite_array, finite_number
from ..control import (AdaptiveGain, Saturation, adaptive_rate, cacc_rate, feedback, headway_error,
                       leader_predecessor_chain, leader_predecessor_gains, robust_term, saturate_abs,
                       saturate_norm)
from ..model import DEFAULT_V_MIN, inputs_from_u, planar_velocity, tracking_error, u_from_inputs, unicycle_rhs
from ..signals.references import Reference
from ..spacing import SpacingPolicy

#: Names of the outputs a tracking loop records, each with its trailing size.
TRACKING_OUTPUTS = {"e": 4, "u": 2, "u_fb": 2, "inputs": 2}
#: What a loop with a safety filter records besides: the laws' u and the filter's change of it.
SAFETY_OUTPUTS = {"u_nominal": 2, "u_correction": 2}
#: The masks a safety filter adds to a step's counts (:class:`cortege.safety.FilterStep`'s, in order).
FILTER_MASKS = ("filter_active", "filter_infeasible", "safe_stop")


def realise(X: np.ndarray, u: np.ndarray, v_min: float, saturation: Saturation, safety=None):
    """Turn demanded planar accelerations u into the state derivative of (2.1).

    With a safety filter (:class:`cortege.safety.SafetyFilter`), u is first replaced by the
    closest u that keeps every barrier condition (the filter acts on the linearised acceleration,
    the double integrator's input after (2.5)); then, as without one: ‖u‖ ≤ u_max, the inverse
    of (2.5) (:func:`~cortege.model.inputs_from_u`, finite at v = 0 through ``v_min``),
    |a| ≤ a_max and |ω| ≤ ω_max, and (2.1) (:func:`~cortege.model.unicycle_rhs`).  Returns
    ``(dX, u_applied, inputs, counts)``; ``u_applied`` is the planar acceleration the robot
    really gets (2.5) (equal to u without saturation and filter); ``counts`` holds the masks of
    the limits and, with a filter, ``filter_active``, ``filter_infeasible`` and ``safe_stop``;
    ``recorded`` is empty, or with a filter ``{"u_nominal": u, "u_correction": u_filtered − u}``
    (outputs the loop records).
    """
    counts, recorded = {}, {}
    if safety is not None:
        filtered, step = safety.apply(X, u)
        counts = dict(zip(FILTER_MASKS, (step.active, step.infeasible, step.stopped)))
        recorded = {"u_nominal": u, "u_correction": filtered - u}
        u = filtered
    u, clip_u = saturate_norm(u, saturation.u_max)
    inputs = inputs_from_u(X, u, v_min)
    a, clip_a = saturate_abs(inputs[..., 0], saturation.a_max)
    w, clip_w = saturate_abs(inputs[..., 1], saturation.omega_max)
    if saturation.active:
        inputs = np.stack((a, w), axis=-1)
        u = u_from_inputs(X, inputs)
    counts = {"u_max": clip_u, "a_max": clip_a, "omega_max": clip_w, **counts}
    return unicycle_rhs(X, inputs), u, inputs, counts, recorded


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
    #: a :class:`cortege.safety.SafetyFilter` between the law and the robot (None: none)
    safety: object | None = None

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=float)
        if K.shape[-2:] != (2, 4) or K.ndim not in (2, 3):
            raise ValueError(f"gain K must have shape (2, 4) or (robot, 2, 4); got {K.shape}.")
        finite_array(K, "K", None, prefix="gain ")
        finite_number(self.v_min, "v_min")
        object.__setattr__(self, "K", K)

    @property
    def output_sizes(self) -> dict[str, int]:
        """:data:`TRACKING_OUTPUTS`, and :data:`SAFETY_OUTPUTS` with a safety filter."""
        return TRACKING_OUTPUTS if self.safety is None else {**TRACKING_OUTPUTS, **SAFETY_OUTPUTS}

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
        nominal = u_fb + ref_acc
        dX, u, inputs, counts, recorded = realise(X, nominal, self.v_min, self.saturation, self.safety)
        return dX, {"e": e, "u": u, "u_fb": u_fb, "inputs": inputs, "counts": counts, **recorded}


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
    """Chapter 3's predecessor-following platoon, robot 1 the leader (index 0), with the
    followers' spacing policy ``spacing`` (:class:`cortege.spacing.SpacingPolicy`).

    Leader: the tracking law (2.7) ``u¹ = K¹e¹ + a_r`` on ``reference``.
    Follower i ≥ 2, per policy (the error e the law measures and the dataset records):

    - ``constant`` (the thesis): error (3.4)–(3.5) ``eⁱ = [pᵢ − pᵢ₋₁ − dⁱ(t); vᵢ − vᵢ₋₁]`` and the
      robust law (3.8) ``uⁱ = Kⁱeⁱ − ρᵢ BᵀPⁱeⁱ / max(‖BᵀPⁱeⁱ‖, ϑᵢ)`` (continuous boundary layer,
      :func:`cortege.control.robust_term`).
    - ``headway``: ``e_p = pᵢ − pᵢ₋₁ − dⁱ + h vᵢ`` (:func:`cortege.control.headway_error`), the same law.
    - ``cacc``: e as for ``headway``; the applied acceleration is the filter state uᵢ (state
      components 4, 5), ``h u̇ᵢ = −uᵢ + K[e_p; ė_p] + uᵢ₋₁(t − θ)``, ``ė_p = e_v + h uᵢ − ḋᵢ``
      (:func:`cortege.control.cacc_rate`), uᵢ₋₁ the predecessor's broadcast acceleration (the
      leader's command ``K¹e¹ + a_r``), θ = ``spacing.comm_delay`` late through a delay line.  No
      robust term (ρ must be 0).
    - ``leader-predecessor``: constant-spacing e plus the leader's broadcast u¹ and v¹,
      ``uᵢ = (1 − C1)uᵢ₋₁ + C1u¹ + K_lp eⁱ + g(vᵢ − v¹)`` (+ the robust term)
      (:func:`cortege.control.leader_predecessor_gains`), a recurrence along the chain solved in
      increasing robot order (:func:`cortege.control.leader_predecessor_chain`).

    Broadcast accelerations are commands (before saturation; equal to the realised u when no
    limit is active); the broadcast signals are exact (noise and the delay (4.10) act on e only).

    Offsets with ``feedforward = True`` (body-frame formations: ``evaluate(t) → (d, ḋ)`` and
    ``acceleration(t) → d̈``): the followers' velocity error is ``vᵢ − vᵢ₋₁ − ḋᵢ`` and d̈ᵢ is added
    to uᵢ, so the error dynamics are those of constant offsets.  For ``leader-predecessor`` the
    leader terms are taken relative to the formation too: ``vᵢ − v¹ − Vᵢ`` and ``(1 − C1)d̈ᵢ +
    C1 Dᵢ`` added, ``Vᵢ = Σ_{l=2..i} ḋ_l``, ``Dᵢ = Σ_{l=2..i} d̈_l`` (the desired velocity and
    acceleration relative to the leader) — with only d̈ᵢ the error dynamics would keep a forcing
    C1(Dᵢ₋₁, qVᵢ).  For ``cacc`` the broadcast is uᵢ + d̈ᵢ.  ``headway`` and ``cacc`` keep h·vᵢ in e_p
    as specified, which leaves the known forcing h·d̈ᵢ in ė_p (h(vᵢ − ḋᵢ) there would remove it).
    Offsets without the attribute: as the thesis (ḋ is the forcing φ of (3.7)).

    All robots are updated with array operations; there is no loop over robots.

    K : shape (n, 2, 4), row 0 the leader's gain.
    BtP : shape (n, 2, 4), ``BᵀPⁱ`` of each follower (row 0 unused, zero).
    rho, layer : shape (n,), ρᵢ and ϑᵢ (row 0 zero and one).
    offsets : object with ``evaluate(t) -> (d, ḋ)`` for the n−1 followers.

    Adaptive robust gain (``adaptive``, a :class:`cortege.control.AdaptiveGain`; Section 5.2's
    future work): the followers' fixed ρᵢ is replaced by the state Θ̂ᵢ (component 4, S = 5),
    ``uⁱ = Kⁱẽⁱ − Θ̂ᵢ wᵢ / max(‖wᵢ‖, ϑᵢ)``, ``wᵢ = BᵀPⁱẽⁱ`` (ẽ measured: noise and delay as for the
    fixed law), ``dΘ̂ᵢ/dt`` = :func:`cortege.control.adaptive_rate` of ‖wᵢ‖; ``rho[1:]`` is then
    unused (the leader keeps ``rho[0]``; its Θ̂ is unused and stays at 0).  Recorded as the outputs
    ``theta_hat`` and ``w_norm`` (‖wᵢ‖).  Not for ``cacc`` (no robust term there).  Both engines
    run it and agree to round-off (tests/simulator/test_kernel_adaptive.py).

    State: (batch, n, S), S = ``state_size``: 4 ``(x, y, θ, v)``, 5 with ``adaptive`` (component 4
    Θ̂ᵢ), or 6 for ``cacc``, the components 4, 5 the filter state uᵢ (the leader's unused,
    constant).  :meth:`initial_state` starts the filter states at the predecessor's broadcast
    acceleration at t = 0 (at rest when the leader starts unaccelerated), so a chain started at
    the policy's equilibrium on a straight reference starts, and stays, at zero error.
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
    spacing: SpacingPolicy = field(default_factory=SpacingPolicy)
    #: a :class:`cortege.safety.SafetyFilter` between the laws and the robots (None: none)
    safety: object | None = None
    #: an adaptive robust gain Θ̂ᵢ(t) in place of the followers' ρᵢ (None: the thesis's fixed ρ)
    adaptive: AdaptiveGain | None = None

    varying = ("u",)

    @property
    def output_sizes(self) -> dict[str, int]:
        """What the loop records; with ``adaptive`` also ``theta_hat`` (Θ̂ᵢ) and ``w_norm`` (‖wᵢ‖ =
        ‖BᵀPⁱẽⁱ‖, what drives Θ̂ and sets the σ-law bound; the noise is not recorded otherwise),
        size 1 each; with a safety filter also :data:`SAFETY_OUTPUTS`."""
        sizes = {"e": 4, "u": 2, "u_fb": 2, "u_robust": 2, "inputs": 2}
        if self.adaptive is not None:
            sizes = {**sizes, "theta_hat": 1, "w_norm": 1}
        return sizes if self.safety is None else {**sizes, **SAFETY_OUTPUTS}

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
        if not isinstance(self.spacing, SpacingPolicy):
            raise ValueError(f"`spacing` must be a cortege.spacing.SpacingPolicy; got {self.spacing!r}.")
        policy = self.spacing.policy
        if policy == "cacc" and np.any(rho != 0.0):
            raise ValueError("the robust term (3.8) is not defined for spacing policy 'cacc' (its applied "
                             "acceleration is the filter state); set rho to 0 (scenario: robust_term = false).")
        if self.adaptive is not None:
            if not isinstance(self.adaptive, AdaptiveGain):
                raise ValueError(f"`adaptive` must be a cortege.control.AdaptiveGain or None; got {self.adaptive!r}.")
            if policy == "cacc":
                raise ValueError("the adaptive robust gain replaces ρ of the robust term (3.8), which is not defined "
                                 "for spacing policy 'cacc'; set adaptive = None or use another spacing policy.")
        law_K, g = K, np.zeros(n)
        if policy == "leader-predecessor":
            law_K = K.copy()
            for i in range(1, n):
                law_K[i], g[i] = leader_predecessor_gains(K[i], self.spacing.c1, name=f"K of robot {i + 1}")
        ff = bool(getattr(self.offsets, "feedforward", False))
        if ff and not callable(getattr(self.offsets, "acceleration", None)):
            raise ValueError("offsets with feedforward = True must provide acceleration(t) -> d̈.")
        object.__setattr__(self, "delay_mask", mask)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "BtP", BtP)
        object.__setattr__(self, "rho", rho)
        object.__setattr__(self, "layer", layer)
        # derived (not fields): the law's gain (K_lp for leader-predecessor), the weight of vᵢ − v¹
        object.__setattr__(self, "law_K", law_K)
        object.__setattr__(self, "law_g", g)
        object.__setattr__(self, "feedforward", ff)
        # the thesis's loop, as it was (an adaptive loop takes the general path: Θ̂ is a state)
        object.__setattr__(self, "_plain", policy == "constant" and not ff and self.adaptive is None)

    @property
    def state_size(self) -> int:
        """Components per robot: 4, 5 with ``adaptive`` (Θ̂ᵢ appended), or 6 for ``cacc`` (its
        filter state uᵢ appended)."""
        if self.spacing.needs_filter_state:
            return 6
        return 4 if self.adaptive is None else 5

    @property
    def link_delay(self) -> float:
        """θ of the broadcast accelerations (``cacc``), 0 otherwise."""
        return self.spacing.comm_delay if self.spacing.policy == "cacc" else 0.0

    def exogenous(self, times: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(ref position, velocity, acceleration, d)`` and, unless the loop is the thesis's
        (constant spacing, offsets without feed-forward), ``extra`` of shape
        ``times.shape + (n−1, 8)``: ``[ḋ, d̈, V, F]`` per follower, ``V = cumsum ḋ`` and
        ``F = (1 − C1)d̈ + C1 cumsum d̈`` (leader-predecessor) along the chain; d̈, V, F are zero
        without feed-forward."""
        pos, vel, acc = self.reference.evaluate(times)
        d, dd = self.offsets.evaluate(times)
        if self._plain:
            return pos, vel, acc, d
        zero = np.zeros_like(dd)
        ddd = V = F = zero
        if self.feedforward:
            ddd = np.broadcast_to(np.asarray(self.offsets.acceleration(times), dtype=float), dd.shape)
            V = np.cumsum(dd, axis=-2)
            if self.spacing.uses_leader:
                c1 = self.spacing.c1
                F = (1.0 - c1) * ddd + c1 * np.cumsum(ddd, axis=-2)
        return pos, vel, acc, d, np.concatenate((dd, ddd, V, F), axis=-1)

    @staticmethod
    def errors(X: np.ndarray, ref_pos, ref_vel, d) -> np.ndarray:
        """Stacked errors of the leader (2.2) and the followers (3.4)–(3.5), shape (batch, n, 4)
        (constant spacing, offsets without feed-forward; :meth:`error` is the loop's own)."""
        lead = tracking_error(X[..., :1, :], ref_pos, ref_vel)
        p, vel = X[..., :2], planar_velocity(X)
        foll = np.concatenate((p[..., 1:, :] - p[..., :-1, :] - d, vel[..., 1:, :] - vel[..., :-1, :]), axis=-1)
        return np.concatenate((lead, foll), axis=-2)

    def _errors(self, X: np.ndarray, exo) -> tuple[np.ndarray, np.ndarray]:
        """The policy's errors (batch, n, 4) and the planar velocities (batch, n, 2)."""
        ref_pos, ref_vel, _, d, extra = exo
        lead = tracking_error(X[..., :1, :], ref_pos, ref_vel)
        p, vel = X[..., :2], planar_velocity(X)
        ev = vel[..., 1:, :] - vel[..., :-1, :]
        if self.feedforward:
            ev = ev - extra[..., 0:2]
        foll = np.concatenate((p[..., 1:, :] - p[..., :-1, :] - d, ev), axis=-1)
        if self.spacing.policy in ("headway", "cacc"):
            foll = headway_error(foll, vel[..., 1:, :], self.spacing.headway)
        return np.concatenate((lead, foll), axis=-2), vel

    def error(self, X: np.ndarray, exo: tuple[np.ndarray, ...]) -> np.ndarray:
        """The error every robot's law measures, shape (batch, n, 4) (recorded as ``e``)."""
        if self._plain:
            ref_pos, ref_vel, _, d = exo
            return self.errors(X, ref_pos, ref_vel, d)
        return self._errors(X, exo)[0]

    def _leader_command(self, X, exo, measured) -> np.ndarray:
        """u¹ = K¹m¹ + (robust term) + a_r from the leader's measured error m¹ (batch, 1, 4)."""
        u = feedback(self.K[:1], measured) + robust_term(feedback(self.BtP[:1], measured), self.rho[:1],
                                                          self.layer[:1])[0]
        return u + exo[2]

    def communicated(self, X: np.ndarray, exo, noise=None, delayed=None) -> np.ndarray:
        """What every robot broadcasts at this instant, shape (batch, n, 2): the leader's command
        u¹ and the followers' filter states (+ d̈ᵢ with feed-forward offsets) (``cacc``)."""
        m = tracking_error(X[..., :1, :], exo[0], exo[1])
        if noise is not None:
            m = m + noise[..., :1, :]
        if delayed is not None and self.delay_mask[0]:
            m = delayed[..., :1, :]
        foll = X[..., 1:, 4:6]
        if self.feedforward:
            foll = foll + exo[4][..., 2:4]
        return np.concatenate((self._leader_command(X, exo, m), foll), axis=-2)

    def initial_state(self, x0: np.ndarray) -> np.ndarray:
        """A full initial state (batch, n, S) from ``x0`` of shape (batch, n, 4): for ``cacc``
        the filter state of follower i starts at its predecessor's broadcast acceleration at
        t = 0 (noise-free): ``uᵢ(0) = u¹(0) + Σ_{l=2..i−1} d̈_l(0)`` (the d̈ only with feed-forward),
        so each filter starts at its equilibrium (at rest when the leader starts unaccelerated);
        the leader's components are 0 and stay so.  With ``adaptive``: Θ̂ᵢ(0) = ``adaptive.initial``
        for every follower, 0 for the leader (unused)."""
        x0 = np.asarray(x0, dtype=float)
        if self.state_size == 4:
            return x0
        if self.adaptive is not None:
            theta = np.full(x0.shape[:-1] + (1,), float(self.adaptive.initial))
            theta[..., 0, :] = 0.0
            return np.concatenate((x0, theta), axis=-1)
        exo = tuple(a[0] for a in self.exogenous(np.array([0.0])))
        u1 = self._leader_command(x0, exo, tracking_error(x0[..., :1, :], exo[0], exo[1]))
        n = x0.shape[-2]
        uf = np.broadcast_to(u1, x0.shape[:-2] + (n - 1, 2)).copy()
        if self.feedforward:
            D = np.cumsum(exo[4][..., 2:4], axis=-2)
            uf[..., 1:, :] += D[:-1]
        filt = np.concatenate((np.zeros(x0.shape[:-2] + (1, 2)), uf), axis=-2)
        return np.concatenate((x0, filt), axis=-1)

    def rhs(self, X: np.ndarray, exo: tuple[np.ndarray, ...], noise=None, delayed=None, received=None):
        if not self._plain:
            return self._policy_rhs(X, exo, noise, delayed, received)
        ref_pos, ref_vel, ref_acc, d = exo
        e = self.errors(X, ref_pos, ref_vel, d)
        measured = e if noise is None else e + noise  # (3.17): the law sees ẽ = e + δ
        if delayed is not None:  # (4.10): the delayed robots see ẽ(t − τ(t))
            measured = np.where(self.delay_mask[:, None], delayed, measured)
        u_fb = feedback(self.K, measured)
        u_rob, outside = robust_term(feedback(self.BtP, measured), self.rho, self.layer)
        u = u_fb + u_rob
        u[..., 0, :] += ref_acc
        return self._realised(X, u, e, u_fb, u_rob, outside)

    def _realised(self, X, u, e, u_fb, u_rob, outside, d_filter=None):
        """The laws' u through :func:`realise` (filter, limits, (2.1)) and the recorded outputs."""
        dX, applied, inputs, counts, recorded = realise(X, u, self.v_min, self.saturation, self.safety)
        counts["outside_layer"] = outside
        if d_filter is not None:
            dX = np.concatenate((dX, d_filter), axis=-1)
        return dX, {"e": e, "u": applied, "u_fb": u_fb, "u_robust": u_rob, "inputs": inputs, "counts": counts,
                    **recorded}

    def _policy_rhs(self, X, exo, noise, delayed, received):
        """:meth:`rhs` for every policy but the thesis's loop (same operations where they coincide)."""
        ref_acc, extra = exo[2], exo[4]
        e, vel = self._errors(X, exo)
        measured = e if noise is None else e + noise
        if delayed is not None:
            measured = np.where(self.delay_mask[:, None], delayed, measured)
        policy, ff = self.spacing.policy, self.feedforward
        d_filter = None
        if self.adaptive is None:
            u_rob, outside = robust_term(feedback(self.BtP, measured), self.rho, self.layer)
        else:  # ρᵢ → Θ̂ᵢ (state component 4) for the followers; the leader keeps rho[0]
            w = feedback(self.BtP, measured)
            theta = X[..., 4]
            gain = np.concatenate((np.broadcast_to(self.rho[:1], theta.shape[:-1] + (1,)), theta[..., 1:]), axis=-1)
            u_rob, outside = robust_term(w, gain, self.layer)
            w_norm = np.sqrt(np.sum(w * w, axis=-1))
            d_theta = adaptive_rate(w_norm, theta, self.adaptive)
            d_theta[..., 0] = 0.0  # the leader has no adaptive term
            d_filter = d_theta[..., None]
        if policy == "cacc":
            lead_fb = feedback(self.K[:1], measured[..., :1, :])
            lead = lead_fb + u_rob[..., :1, :]
            lead[..., 0, :] += ref_acc
            uf = X[..., 1:, 4:6]
            foll = uf + extra[..., 2:4] if ff else uf  # what follower i applies and broadcasts
            u = np.concatenate((lead, foll), axis=-2)
            got = (received if received is not None else u)[..., :-1, :]  # uᵢ₋₁(t − θ)
            du, fb = cacc_rate(uf, self.K[1:], measured[..., 1:, :], got, self.spacing.headway,
                               None if ff else extra[..., 0:2])
            u_fb = np.concatenate((lead_fb, fb), axis=-2)
            d_filter = np.concatenate((np.zeros_like(lead), du), axis=-2)
        elif policy == "leader-predecessor":
            c1 = self.spacing.c1
            u_fb = feedback(self.law_K, measured)
            rel = vel[..., 1:, :] - vel[..., :1, :]  # vᵢ − v¹
            if ff:
                rel = rel - extra[..., 4:6]
            u_fb[..., 1:, :] += self.law_g[1:, None] * rel
            f = u_fb + u_rob
            f[..., 0, :] += ref_acc
            f[..., 1:, :] += c1 * f[..., :1, :]
            if ff:
                f[..., 1:, :] += extra[..., 6:8]
            u = leader_predecessor_chain(f, c1)
        else:  # constant with feed-forward offsets, headway
            u_fb = feedback(self.K, measured)
            u = u_fb + u_rob
            u[..., 0, :] += ref_acc
            if ff:
                u[..., 1:, :] += extra[..., 2:4]
        dX, out = self._realised(X, u, e, u_fb, u_rob, outside, d_filter)
        if self.adaptive is not None:
            out["theta_hat"] = X[..., 4:5]
            out["w_norm"] = w_norm[..., None]
        return dX, out
