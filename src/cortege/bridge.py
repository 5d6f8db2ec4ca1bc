"""Driving kinematic ``(v, ω)`` robots with cortege's designed laws: the bridge to other
simulators (IR-SIM, the Robotarium) and to real robots (a ROS ``cmd_vel``).

cortege's laws act on the unicycle's dynamic extension (2.1): state ``(x, y, θ, v)``, inputs
``(a, ω)``.  A kinematic robot takes ``(v, ω)`` and reports its pose ``(x, y, θ)``.  A
:class:`Controller` closes the gap: it keeps the dynamic extension's speed v itself and, at every
call of :meth:`Controller.step` (step k, time t_k):

1. advances its own states by the time since the last call, ``v_k = v̂_{k−1} + a_{k−1}·(t_k − t_{k−1})``
   (v̂_{k−1} = the ``speeds`` passed to this call, else its own v_{k−1}; the law's own states — an
   adaptive robust gain Θ̂ᵢ, a CACC filter — likewise), then clips |v_k| ≤ ``v_max`` (the robot's);
2. evaluates the scenario's law at ``(x_k, y_k, θ_k, v_k)`` and the reference and offsets at t_k by
   calling the loop's ``rhs`` — the function cortege's own integrator calls, so the error, gains,
   robust term (3.8), spacing policy, safety filter, the inverse of (2.5) with its speed floor
   ``v_min`` and the saturation (‖u‖ ≤ u_max, |a| ≤ a_max, |ω| ≤ ω_max) are the run's, from one place;
3. returns ``(v_k, ω_k)`` and keeps ``a_k`` for the next call.

On an ideal kinematic robot stepped by forward Euler with the same period (IR-SIM's
``differential_kinematics``, the Robotarium's ``step``) the robot and the bridge together *are*
forward Euler applied to cortege's closed loop (2.1) + law: x += v cos θ·dt, θ += ω·dt, v += a·dt.
They converge to cortege's RK4 run at first order in dt (tests/test_bridge.py measures the order).

What the bridge does not do: it applies no measurement noise (2.20)/(3.17), no measurement delay
(4.10) and no CACC link delay — those are the world's (the simulator's or the robot's), and a
scenario's [noise] and [delay] sections only shape the design here.  The law is centralised: every
robot's command is computed from every robot's measured pose at the same instant.
The certificates are the thesis's for the dynamic extension (docs/bridge.md says which still apply).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from .checks import finite_array, finite_number
from .errors import SimulationDiverged
from .runs import kind_of
from .runs.protocol import RunResult
from .scenario import Scenario, load_scenario

#: The counter the bridge adds to the law's own (``u_max``, ``a_max``, ``omega_max``, …): |v| clipped to v_max.
V_MAX = "v_max"


def _frozen(x) -> np.ndarray:
    a = np.array(x, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class ControllerState:
    """A :class:`Controller`'s whole state after a call (or before the first one, ``t = None``).

    t         : time of the last call [s], None before the first.
    v         : shape (N,), the dynamic extension's speed at t, i.e. the last v command [m/s]
                (before the first call: the speeds the first call starts from).
    a         : shape (N,), the law's tangential acceleration at t (after saturation) [m/s²]; it
                advances v to the next call.
    omega     : shape (N,), the last ω command [rad/s].
    e         : shape (N, 4), the error each robot's law measured at t ((2.2) for a tracker or the
                leader, the spacing policy's (3.4)–(3.5) for a follower), v_k in its velocity part;
                zeros before the first call.
    law_state : shape (N, S − 4), the law's own states at t (S = the loop's ``state_size``: Θ̂ᵢ of
                an adaptive robust gain, the CACC filter states); shape (N, 0) for most laws.
    law_rate  : shape (N, S − 4), their rates at t.
    steps     : calls since the last reset.
    counts    : ``{limit: shape (N,) int}``, per robot the calls at which a limit of the law was
                active (``u_max``, ``a_max``, ``omega_max``, the boundary layer ``outside_layer``, a
                safety filter's masks) or the speed was clipped to v_max (``v_max``).
    """

    t: float | None
    v: np.ndarray
    a: np.ndarray
    omega: np.ndarray
    e: np.ndarray
    law_state: np.ndarray
    law_rate: np.ndarray
    steps: int = 0
    counts: MappingProxyType = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = np.shape(self.v)[0] if np.ndim(self.v) == 1 else None
        if n is None:
            raise ValueError(f"ControllerState `v` must have shape (N,); got {np.shape(self.v)}.")
        for name, shape in (("v", (n,)), ("a", (n,)), ("omega", (n,)), ("e", (n, 4))):
            object.__setattr__(self, name, _frozen(finite_array(getattr(self, name), name, None, shape=shape,
                                                                prefix="ControllerState ")))
        extra = np.shape(self.law_state)[1] if np.ndim(self.law_state) == 2 else -1
        for name in ("law_state", "law_rate"):
            value = finite_array(getattr(self, name), name, None, prefix="ControllerState ")
            if value.shape != (n, extra):
                raise ValueError(f"ControllerState `{name}` must have shape (N, S − 4) = ({n}, {max(extra, 0)}); "
                                 f"got {value.shape}.")
            object.__setattr__(self, name, _frozen(value))
        if self.t is not None:
            object.__setattr__(self, "t", finite_number(self.t, "t", None, prefix="ControllerState "))
        counts = {}
        for k, c in dict(self.counts).items():
            c = np.array(c, dtype=np.int64)
            if c.shape != (n,):
                raise ValueError(f"ControllerState counts[{k!r}] must have shape ({n},); got {c.shape}.")
            c.flags.writeable = False
            counts[k] = c
        object.__setattr__(self, "counts", MappingProxyType(counts))

    @property
    def n_robots(self) -> int:
        return int(self.v.shape[0])

    def to_dict(self) -> dict:
        return {"t": self.t, "v": self.v.tolist(), "a": self.a.tolist(), "omega": self.omega.tolist(),
                "e": self.e.tolist(), "law_state": self.law_state.tolist(), "law_rate": self.law_rate.tolist(),
                "steps": self.steps, "counts": {k: c.tolist() for k, c in self.counts.items()}}


def start_state(n_robots: int, v0, extra: int) -> ControllerState:
    """The state before the first call: speeds ``v0`` (shape (N,)), everything else zero."""
    zeros = np.zeros(n_robots)
    return ControllerState(None, v0, zeros, zeros, np.zeros((n_robots, 4)), np.zeros((n_robots, extra)),
                           np.zeros((n_robots, extra)))


def _poses(poses, n: int) -> np.ndarray:
    try:
        p = np.asarray(poses, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"`poses` must be numbers, shape ({n}, 3) = (x, y, θ) per robot; got {poses!r}.") from None
    if p.shape != (n, 3):
        hint = (" (the Robotarium's get_poses() is (3, N): pass poses.T)" if p.shape == (3, n) else "")
        raise ValueError(f"`poses` must have shape ({n}, 3), one row (x, y, θ) per robot; got {p.shape}{hint}.")
    bad = ~np.isfinite(p)
    if bad.any():
        i = int(np.argwhere(bad)[0][0])
        raise ValueError(f"`poses` must be finite; robot {i + 1} (row {i}) has {p[i].tolist()}.")
    return p


def _speeds(speeds, n: int) -> np.ndarray:
    s = finite_array(speeds, "speeds", None)
    if s.shape != (n,):
        raise ValueError(f"`speeds` must have shape ({n},), one forward speed per robot [m/s]; got {s.shape}.")
    return s


def advance(loop, state: ControllerState, t, poses, speeds=None, v_max: float | None = None):
    """One call of the bridge: ``(new_state, v, omega)`` from ``state`` and the measurements at ``t``.

    loop   : a cortege loop (:class:`cortege.simulator.TrackingLoop` or
             :class:`cortege.simulator.PlatoonLoop`) whose ``rhs`` is the law.
    state  : the :class:`ControllerState` after the previous call (or before the first).
    t      : the time of the measurement [s], in the scenario's time (the reference is evaluated
             at t); must increase strictly from call to call.
    poses  : shape (N, 3), ``(x, y, θ)`` of every robot at t.
    speeds : shape (N,) or None, the forward speed each robot moved with since the previous call (its
             executed speed: IR-SIM's ``robot.velocity[0]``, odometry over the interval); on the first
             call its current speed.  None: the bridge's own v (the last command), exact for a robot
             that follows v.
    v_max  : the robot's speed limit [m/s] (None: none); v is clipped to [−v_max, v_max].

    Step 1–3 of the module docstring.  ``v`` and ``omega`` have shape (N,).  The law's own states
    are advanced by forward Euler with the actual Δt, like v.  Raises ValueError naming ``t``,
    ``poses`` or ``speeds`` for bad measurements, and :class:`cortege.errors.SimulationDiverged`
    when the law returns non-finite commands.
    """
    n = state.n_robots
    t = finite_number(t, "t", None)
    if state.t is not None and not t > state.t:
        raise ValueError(f"`t` must increase from one call to the next; got t = {t!r} after t = {state.t!r} "
                         "(call reset() to start again).")
    p = _poses(poses, n)
    base = state.v if speeds is None else _speeds(speeds, n)
    if state.t is None:
        v, extra = base.copy(), None
    else:
        dt = t - state.t
        v = base + state.a * dt
        extra = state.law_state + state.law_rate * dt
    clipped = np.zeros(n, dtype=bool)
    if v_max is not None:
        clipped = np.abs(v) > v_max
        v = np.clip(v, -v_max, v_max)
    X = np.concatenate((p, v[:, None]), axis=1)[None]  # (batch 1, N, 4)
    if extra is None:  # the first call: the law's own states start as cortege's run starts them
        full = np.asarray(loop.initial_state(X), dtype=float) if hasattr(loop, "initial_state") else X
    else:
        full = np.concatenate((X, extra[None]), axis=-1)
    exo = tuple(np.asarray(x)[0] for x in loop.exogenous(np.array([t])))
    dX, out = loop.rhs(full, exo)
    a, omega = out["inputs"][0, :, 0], out["inputs"][0, :, 1]
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(omega))):
        raise SimulationDiverged(f"the law returned non-finite commands at t = {t:g} (a = {a.tolist()}, "
                                 f"ω = {omega.tolist()}) for poses {p.tolist()}.")
    counts = {k: c.copy() for k, c in state.counts.items()}
    masks = {**{k: np.asarray(m)[0] for k, m in out["counts"].items()}, V_MAX: clipped}
    for k, m in masks.items():
        counts[k] = counts.get(k, np.zeros(n, dtype=np.int64)) + np.asarray(m, dtype=np.int64)
    new = ControllerState(t, v, a, omega, out["e"][0], full[0, :, 4:], dX[0, :, 4:], state.steps + 1, counts)
    return new, new.v.copy(), new.omega.copy()


def _robots(loop, n_robots: int | None) -> int:
    """The number of robots a loop drives: a platoon's or per-robot gain's, a team reference's, or ``n_robots``."""
    K = np.asarray(getattr(loop, "K", np.zeros((2, 4))))
    known = K.shape[0] if K.ndim == 3 else getattr(getattr(loop, "reference", None), "n_robots", None)
    if n_robots is None:
        if known is None:
            raise ValueError("`n_robots` is needed: the loop's gain and reference are shared by any number of robots.")
        return int(known)
    if not isinstance(n_robots, (int, np.integer)) or n_robots < 1:
        raise ValueError(f"`n_robots` must be a positive integer; got {n_robots!r}.")
    if known is not None and known != n_robots:
        raise ValueError(f"`n_robots` = {n_robots} but the loop drives {known} robots.")
    return int(n_robots)


class Controller:
    """cortege's law for kinematic ``(v, ω)`` robots, called once per control period.

    ``Controller(loop, ...)`` wraps any cortege loop; :func:`controller` builds one from a scenario
    (designing the gain as :func:`cortege.run` does) and :meth:`from_result` from a run's result
    (its designed gain, no new design).

    loop         : :class:`cortege.simulator.TrackingLoop` or :class:`cortege.simulator.PlatoonLoop`.
    n_robots     : N; needed only when the loop's gain and reference are shared (a tracking loop).
    v0           : the speeds the first call starts from when it gets no ``speeds``: a number or
                   shape (N,) [m/s]; default the scenario's nominal initial speeds (batch member 0),
                   else 0.
    v_max        : the robot's speed limit [m/s] (scenarios have none), or None.
    scenario     : the :class:`cortege.scenario.Scenario` the loop was built from (or None).
    certificates : the :class:`cortege.analysis.verdict.CertificateCheck` of every certificate the
                   design relies on (what a run's verdict starts from).

    :meth:`step` is the only call that changes the state; :attr:`state` is an immutable snapshot
    and :meth:`reset` starts again (or from a snapshot).  A safety filter in the loop keeps its own
    statistics; :meth:`reset` clears them.
    """

    def __init__(self, loop, *, n_robots: int | None = None, v0=None, v_max: float | None = None,
                 scenario: Scenario | None = None, certificates=()) -> None:
        if not (callable(getattr(loop, "rhs", None)) and callable(getattr(loop, "exogenous", None))):
            raise ValueError(f"`loop` must be a cortege loop (TrackingLoop or PlatoonLoop); got {type(loop).__name__}.")
        if scenario is not None and n_robots is None:
            n_robots = scenario.n_robots
        self._loop = loop
        self._n = _robots(loop, n_robots)
        self._scenario = scenario
        self._certificates = tuple(certificates)
        self._v_max = None if v_max is None else finite_number(v_max, "v_max")
        if v0 is None:
            v0 = scenario.initial_states()[0, :, 3] if scenario is not None else 0.0
        v0 = finite_array(v0, "v0", None)
        if v0.shape not in ((), (self._n,)):
            raise ValueError(f"`v0` must be a number or have shape ({self._n},); got {v0.shape}.")
        self._v0 = np.broadcast_to(v0, (self._n,)).copy()
        self._extra = int(getattr(loop, "state_size", 4)) - 4
        self._state = start_state(self._n, self._v0, self._extra)

    # ---- construction
    @classmethod
    def from_result(cls, result: RunResult, *, v0=None, v_max: float | None = None) -> Controller:
        """The controller of a finished run: the same loop the run simulated (built again from
        ``result.scenario`` with the run's designed gains, ρ and layers; no new design), and the
        run's certificates (``result.verdict.certificates``)."""
        scenario = getattr(result, "scenario", None)
        if not isinstance(scenario, Scenario):
            raise ValueError(f"`result` must be a cortege run result (cortege.run(...)); got {type(result).__name__}.")
        loop = kind_of(scenario).loop_of(result)
        return cls(loop, scenario=scenario, certificates=result.verdict.certificates, v0=v0, v_max=v_max)

    # ---- the loop
    def step(self, t, poses, speeds=None) -> tuple[np.ndarray, np.ndarray]:
        """The commands ``(v, omega)``, each shape (N,), for the robots measured at ``poses`` at ``t``.

        t      : the measurement's time [s] in the scenario's time (the reference starts at 0);
                 strictly increasing from call to call; the actual Δt between calls is used.
        poses  : shape (N, 3), ``(x, y, θ)`` per robot (θ may be wrapped to (−π, π]).
        speeds : shape (N,), optional: the forward speed each robot actually moved with since the
                 previous call (IR-SIM: ``robot.velocity[0, 0]``); it replaces the bridge's own v
                 before the a·Δt increment (so a robot that could not follow is not assumed to).

        Hold ``(v, ω)`` until the next call.  See :func:`advance` for the errors.
        """
        self._state, v, omega = advance(self._loop, self._state, t, poses, speeds, self._v_max)
        return v, omega

    def reset(self, state: ControllerState | None = None) -> None:
        """Start again (speeds ``v0``, no previous call), or continue from a snapshot ``state``
        taken from :attr:`state`; clears a safety filter's statistics either way."""
        if state is None:
            state = start_state(self._n, self._v0, self._extra)
        elif not isinstance(state, ControllerState):
            raise ValueError(f"`state` must be a ControllerState (controller.state) or None; got {type(state).__name__}.")
        elif state.n_robots != self._n or state.law_state.shape[1] != self._extra:
            raise ValueError(f"`state` is for {state.n_robots} robots with {state.law_state.shape[1]} law states; this "
                             f"controller has {self._n} robots with {self._extra}.")
        safety = getattr(self._loop, "safety", None)
        if safety is not None:
            safety.reset()
        self._state = state

    # ---- what it is
    @property
    def state(self) -> ControllerState:
        """The state after the last call (immutable)."""
        return self._state

    @property
    def n_robots(self) -> int:
        return self._n

    @property
    def loop(self):
        """The cortege loop whose law this controller evaluates."""
        return self._loop

    @property
    def scenario(self) -> Scenario | None:
        return self._scenario

    @property
    def certificates(self) -> tuple:
        """The certificates the design relies on (:class:`cortege.analysis.verdict.CertificateCheck`)."""
        return self._certificates

    @property
    def certified(self) -> bool:
        """Every certificate of the design holds (False with none) — for the dynamic extension
        (2.1); docs/bridge.md says what that means on a kinematic robot."""
        return bool(self._certificates) and all(c.certified for c in self._certificates)

    @property
    def v_max(self) -> float | None:
        return self._v_max

    def __repr__(self) -> str:
        name = self._scenario.name if self._scenario is not None else type(self._loop).__name__
        return (f"Controller({name!r}, {self._n} robots, {'certified' if self.certified else 'NOT certified'}, "
                f"steps={self._state.steps}, t={self._state.t})")


# --------------------------------------------------------------------------- the run kinds' design steps
def controller(source, *, v0=None, v_max: float | None = None) -> Controller:
    """The :class:`Controller` of a scenario, its gains designed exactly as :func:`cortege.run`
    designs them (the run kind's own design step: Theorems 2.1–2.3 for a tracker or a team,
    Chapter 3's chain with ρ along it for a platoon, Theorem 4.1 for a delayed platoon), without
    simulating.

    source : anything :func:`cortege.load_scenario` accepts (a shipped scenario's name, a path, a
             TOML text, a dict, a Scenario), or a run's result (then :meth:`Controller.from_result`).
    v0, v_max : see :class:`Controller`.

    Raises :class:`cortege.errors.ScenarioError`, :class:`cortege.errors.InfeasibleDesign` and
    :class:`cortege.errors.SolverFailure` as :func:`cortege.run` does.  An uncertified design is
    returned (``controller.certified`` is False, ``controller.certificates`` say why), as a run is.
    """
    if isinstance(source, RunResult):
        return Controller.from_result(source, v0=v0, v_max=v_max)
    scenario = load_scenario(source)
    loop, checks = kind_of(scenario).control(scenario)
    return Controller(loop, scenario=scenario, certificates=checks, v0=v0, v_max=v_max)


__all__ = ["Controller", "ControllerState", "advance", "controller", "start_state"]
