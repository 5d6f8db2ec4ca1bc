"""Reference trajectories ``(x_r, y_r)`` with exact velocity and acceleration (thesis §2.4).

A reference is any object with ``evaluate(t) -> (pos, vel, acc)``, each of shape
``t.shape + (2,)``.  The thesis's references are closed forms:

* :func:`circle` — Example 2.1(a): ``x_r = 2 cos 0.025t, y_r = 2 sin 0.025t``;
* :func:`figure_eight` — Example 2.1(b): ``x_r = sin 0.1t, y_r = sin 0.2t``;
* :class:`Ramp` — Example 2.2 (2.35): ``x_r = y_r = 0.4t``.

Both sinusoidal ones are :class:`Harmonic` (per-axis ``c + A cos(ωt + φ)``).  Beyond the
thesis: :class:`Waypoints` (a cubic spline through timed points; its derivatives are the
spline's own, exact) and :class:`Custom` (a user's smooth position function; velocity
and acceleration by the user or by 4th-order central differences), and :class:`Sum`
of references (e.g. a ramp with a sinusoidal disturbance).  :class:`Move` is a
point-to-point minimum-jerk motion, at rest before and after it; :class:`Team` stacks one
reference per robot (arrays of shape ``t.shape + (n, 2)``).

Offsets that turn with the reference (:class:`cortege.signals.formation.BodyFrameOffsets`)
need its heading ψ_r = atan2(ẏ_r, ẋ_r) and two of its derivatives, so the references that
have a closed-form jerk give it too (``jerk(t)``: Harmonic, Ramp, Waypoints, Move and Sums of
them), and :func:`heading_bounds` bounds the speed from below and ``|ψ̇_r|``, ``|ψ̈_r|`` from
above over every t ≥ 0 where the reference is defined.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Protocol, runtime_checkable

import numpy as np
from scipy.interpolate import CubicSpline

from ..checks import finite_number
from ..errors import CortegeError


@runtime_checkable
class Reference(Protocol):
    """What the simulator and the designs need of a reference."""

    def evaluate(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration at times ``t``; each of shape ``t.shape + (2,)``."""
        ...

    def acceleration_bound(self) -> float | None:
        """An upper bound on ``‖a_r(t)‖`` over all t, or None when none is known."""
        ...


def _pair(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape == ():
        arr = np.array([arr, arr], dtype=float)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` must be a finite number or a pair (x, y); got {value!r}.")
    return arr


@dataclass(frozen=True)
class Harmonic:
    """Per-axis sinusoid ``p_k(t) = offset_k + amplitude_k · cos(frequency_k · t + phase_k)``.

    Velocity ``−Aω sin(ωt + φ)`` and acceleration ``−Aω² cos(ωt + φ)`` are exact.
    """

    amplitude: np.ndarray
    frequency: np.ndarray
    phase: np.ndarray = field(default_factory=lambda: np.zeros(2))
    offset: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self) -> None:
        for name in ("amplitude", "frequency", "phase", "offset"):
            object.__setattr__(self, name, _pair(getattr(self, name), name))

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)[..., None]
        arg = self.frequency * t + self.phase
        c, s = np.cos(arg), np.sin(arg)
        pos = self.offset + self.amplitude * c
        vel = -self.amplitude * self.frequency * s
        acc = -self.amplitude * self.frequency**2 * c
        return pos, vel, acc

    def jerk(self, t) -> np.ndarray:
        """``d³p/dt³ = Aω³ sin(ωt + φ)`` (exact), shape ``t.shape + (2,)``."""
        t = np.asarray(t, dtype=float)[..., None]
        return self.amplitude * self.frequency**3 * np.sin(self.frequency * t + self.phase)

    def acceleration_bound(self) -> float:
        """An upper bound on ``‖a_r(t)‖``; exact when both axes share one frequency.

        Equal frequencies ω: ``a_r(t) = −ω² M (cos ωt, sin ωt)`` traces an ellipse whose
        largest radius is ``ω² σ_max(M)``, ``M = [[A_x cos φ_x, −A_x sin φ_x], [A_y cos φ_y,
        −A_y sin φ_y]]`` (a circle gives ``rΩ²``).  Otherwise ``‖(A_x ω_x², A_y ω_y²)‖``.
        """
        Ax, Ay = self.amplitude
        wx, wy = self.frequency
        if wx == wy:
            px, py = self.phase
            M = np.array([[Ax * np.cos(px), -Ax * np.sin(px)], [Ay * np.cos(py), -Ay * np.sin(py)]])
            return float(wx**2 * np.linalg.norm(M, 2))
        return float(np.linalg.norm(self.amplitude * self.frequency**2))


def circle(radius: float = 2.0, angular_rate: float = 0.025, center=(0.0, 0.0), phase: float = 0.0) -> Harmonic:
    """``x_r = c_x + r cos(Ωt + φ), y_r = c_y + r sin(Ωt + φ)`` (Example 2.1(a): r = 2, Ω = 0.025)."""
    finite_number(radius, "radius", prefix="circle ")
    return Harmonic(
        amplitude=(radius, radius),
        frequency=(angular_rate, angular_rate),
        phase=(phase, phase - np.pi / 2),
        offset=center,
    )


def figure_eight(amplitude=(1.0, 1.0), frequency: float = 0.1, center=(0.0, 0.0)) -> Harmonic:
    """``x_r = A_x sin(ωt), y_r = A_y sin(2ωt)`` (Example 2.1(b): A = 1, ω = 0.1)."""
    return Harmonic(
        amplitude=amplitude,
        frequency=(frequency, 2.0 * frequency),
        phase=(-np.pi / 2, -np.pi / 2),
        offset=center,
    )


@dataclass(frozen=True)
class Ramp:
    """Straight line at constant velocity: ``p(t) = start + velocity · t`` (Example 2.2, (2.35))."""

    velocity: np.ndarray
    start: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self) -> None:
        object.__setattr__(self, "velocity", _pair(self.velocity, "velocity"))
        object.__setattr__(self, "start", _pair(self.start, "start"))

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)[..., None]
        pos = self.start + self.velocity * t
        vel = np.broadcast_to(self.velocity, pos.shape).copy()
        return pos, vel, np.zeros_like(pos)

    def jerk(self, t) -> np.ndarray:
        """Zero, shape ``t.shape + (2,)``."""
        return np.zeros(np.shape(t) + (2,))

    def acceleration_bound(self) -> float:
        return 0.0


@dataclass(frozen=True)
class Waypoints:
    """A C² cubic spline through ``points[k]`` at ``times[k]`` (scipy ``CubicSpline``).

    Velocity and acceleration are the spline's exact derivatives.  The reference is
    defined on ``[times[0], times[-1]]``; evaluating outside raises ``ValueError``.
    ``bc_type`` is passed to ``CubicSpline`` (``"natural"``, ``"clamped"``, ``"not-a-knot"``).
    """

    times: np.ndarray
    points: np.ndarray
    bc_type: str = "natural"
    _spline: CubicSpline = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        times = np.asarray(self.times, dtype=float)
        points = np.asarray(self.points, dtype=float)
        if times.ndim != 1 or times.size < 2:
            raise ValueError("waypoint `times` must be a list of at least two numbers.")
        if points.shape != (times.size, 2):
            raise ValueError(
                f"waypoint `points` must have shape ({times.size}, 2), one (x, y) per time; got {points.shape}."
            )
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(points))):
            raise ValueError("waypoint `times` and `points` must be finite.")
        if np.any(np.diff(times) <= 0):
            raise ValueError("waypoint `times` must be strictly increasing.")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "_spline", CubicSpline(times, points, axis=0, bc_type=self.bc_type))

    def _inside(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        lo, hi = self.times[0], self.times[-1]
        if np.any(t < lo - 1e-12) or np.any(t > hi + 1e-12):
            raise ValueError(f"waypoint reference is defined on [{lo}, {hi}] s; asked for t outside it.")
        return t

    def evaluate(self, t):
        t = self._inside(t)
        s = self._spline
        return s(t), s(t, 1), s(t, 2)

    def jerk(self, t) -> np.ndarray:
        """The spline's third derivative (exact; constant on each segment, so it jumps at the
        interior knots, where scipy takes the segment to the right), shape ``t.shape + (2,)``."""
        return self._spline(self._inside(t), 3)

    def acceleration_bound(self) -> float:
        """Max of ‖p̈‖ over the knots and the segment ends: p̈ is piecewise linear, so exact."""
        return float(np.max(np.linalg.norm(self._spline(self.times, 2), axis=-1)))


def _central_difference(f: Callable, t: np.ndarray, h: float, order: int) -> np.ndarray:
    """4th-order accurate central differences of f at t (first or second derivative)."""
    fm2, fm1, fp1, fp2 = (np.asarray(f(t + k * h), dtype=float) for k in (-2, -1, 1, 2))
    if order == 1:
        return (fm2 - 8 * fm1 + 8 * fp1 - fp2) / (12 * h)
    f0 = np.asarray(f(t), dtype=float)
    return (-fm2 + 16 * fm1 - 30 * f0 + 16 * fp1 - fp2) / (12 * h * h)


@dataclass(frozen=True)
class Custom:
    """A user-supplied smooth reference.

    ``position(t)`` maps an array of times, shape (...), to positions, shape (..., 2).
    ``velocity`` and ``acceleration`` may be given; if not, they are 4th-order central
    differences with steps ``h_vel`` and ``h_acc`` (errors O(h⁴) plus round-off
    O(ε/h) and O(ε/h²) respectively).
    """

    position: Callable[[np.ndarray], np.ndarray]
    velocity: Callable[[np.ndarray], np.ndarray] | None = None
    acceleration: Callable[[np.ndarray], np.ndarray] | None = None
    h_vel: float = 1e-3
    h_acc: float = 1e-2
    accel_bound: float | None = None

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        pos = np.asarray(self.position(t), dtype=float)
        if pos.shape != t.shape + (2,):
            raise ValueError(
                f"custom reference `position(t)` must return shape {t.shape + (2,)}; got {pos.shape}."
            )
        vel = (
            np.asarray(self.velocity(t), dtype=float)
            if self.velocity is not None
            else _central_difference(self.position, t, self.h_vel, 1)
        )
        acc = (
            np.asarray(self.acceleration(t), dtype=float)
            if self.acceleration is not None
            else _central_difference(self.position, t, self.h_acc, 2)
        )
        return pos, vel, acc

    def acceleration_bound(self) -> float | None:
        return self.accel_bound


@dataclass(frozen=True)
class Sum:
    """The superposition of references: positions, velocities and accelerations add."""

    terms: tuple

    def __post_init__(self) -> None:
        if len(self.terms) < 1:
            raise ValueError("a Sum reference needs at least one term.")
        object.__setattr__(self, "terms", tuple(self.terms))

    def evaluate(self, t):
        parts = [r.evaluate(t) for r in self.terms]
        return tuple(sum(p[k] for p in parts) for k in range(3))

    def jerk(self, t) -> np.ndarray:
        """The sum of the terms' jerks; ``TypeError`` naming the first term without one."""
        for r in self.terms:
            if not callable(getattr(r, "jerk", None)):
                raise TypeError(f"a Sum term of kind {type(r).__name__} has no closed-form jerk.")
        return sum(r.jerk(t) for r in self.terms)

    def acceleration_bound(self) -> float | None:
        bounds = [r.acceleration_bound() for r in self.terms]
        return None if any(b is None for b in bounds) else float(sum(bounds))


def _position_pair(value, name: str, kind: str) -> np.ndarray:
    """A finite (x, y) pair (no scalar broadcasting: a position is two numbers)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{kind} `{name}` must be a finite pair (x, y); got {value!r}.") from None
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{kind} `{name}` must be a finite pair (x, y); got {value!r}.")
    return arr


#: max over τ ∈ [0, 1] of the minimum-jerk profile's s'(τ) = 30τ²(1 − τ)², at τ = 1/2.
_MIN_JERK_PEAK_RATE = 1.875
#: max over τ ∈ [0, 1] of |s''(τ)| = |60τ(1 − τ)(1 − 2τ)|, at τ = (3 ∓ √3)/6 (where s''' = 0).
_MIN_JERK_PEAK_CURVATURE = 10.0 / math.sqrt(3.0)


@dataclass(frozen=True)
class Move:
    """A point-to-point move along the straight segment from ``start`` to ``goal`` with the
    minimum-jerk (quintic) profile, at rest before ``start_time`` and after ``start_time + duration``.

    ``p(t) = start + (goal − start) · s(τ)``, ``s(τ) = 10τ³ − 15τ⁴ + 6τ⁵``,
    ``τ = (t − t₀)/T`` clipped to [0, 1] (t₀ = ``start_time``, T = ``duration``).

    Guaranteed:

    * velocity ``d s'(τ)/T``, acceleration ``d s''(τ)/T²`` and jerk ``d s'''(τ)/T³`` are the exact
      closed forms (d = goal − start, s' = 30τ²(1−τ)², s'' = 60τ(1−τ)(1−2τ),
      s''' = 60(1 − 6τ + 6τ²)); velocity and acceleration are exactly zero outside the open
      interval (t₀, t₀ + T), the jerk outside [t₀, t₀ + T);
    * ``p(t) == start`` exactly for t ≤ t₀ and ``p(t) == goal`` exactly for t ≥ t₀ + T;
    * the reference is C²: velocity and acceleration are 0 at both ends.  The jerk jumps there
      (from 0 to 60d/T³ at t₀ and from 60d/T³ to 0 at t₀ + T); ``jerk(t)`` is right-continuous,
      i.e. it is the motion's value at t₀ and 0 at t₀ + T;
    * the speed is 0 at both ends (and before and after), so the heading atan2(ẏ_r, ẋ_r) is
      undefined there: robots start at rest with a heading given by the user, and
      :func:`heading_bounds` refuses a Move.  Between the ends the heading is constant
      (the direction of goal − start);
    * peak speed ``1.875 ‖d‖/T`` at t₀ + T/2 (:meth:`peak_speed`);
    * :meth:`acceleration_bound` is exact: ``‖d‖ · (10/√3)/T²``.

    ``goal == start`` is allowed: a robot that stays put (every derivative is 0).
    """

    start: np.ndarray
    goal: np.ndarray
    duration: float
    start_time: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _position_pair(self.start, "start", "Move"))
        object.__setattr__(self, "goal", _position_pair(self.goal, "goal", "Move"))
        object.__setattr__(self, "duration", finite_number(self.duration, "duration", prefix="Move "))
        object.__setattr__(self, "start_time", finite_number(self.start_time, "start_time", minimum=None,
                                                             prefix="Move "))

    @property
    def end_time(self) -> float:
        """``start_time + duration``: from here on the reference stays at ``goal``."""
        return self.start_time + self.duration

    def _phase(self, t):
        """(t as an array, τ and σ = 1 − τ each computed from its own end and clipped to [0, 1]).

        Computing σ = (t₀ + T − t)/T directly keeps full relative precision near the goal too."""
        t = np.asarray(t, dtype=float)
        tau = np.clip((t - self.start_time) / self.duration, 0.0, 1.0)
        sigma = np.clip((self.end_time - t) / self.duration, 0.0, 1.0)
        return t, tau, sigma

    @staticmethod
    def _s(x):
        return x**3 * (10.0 + x * (-15.0 + 6.0 * x))

    def evaluate(self, t):
        t, tau, sigma = self._phase(t)
        d, T = self.goal - self.start, self.duration
        inside = (t > self.start_time) & (t < self.end_time)
        # s(τ) = 1 − s(1 − τ): measure from the nearer end
        first_half = (tau <= 0.5)[..., None]
        pos = np.where(first_half, self.start + d * self._s(tau)[..., None], self.goal - d * self._s(sigma)[..., None])
        pos = np.where((t >= self.end_time)[..., None], self.goal, pos)
        pos = np.where((t <= self.start_time)[..., None], self.start, pos)
        ds = 30.0 * (tau * sigma) ** 2                   # 30τ²(1 − τ)²
        dds = 60.0 * tau * sigma * (sigma - tau)         # 60τ(1 − τ)(1 − 2τ)
        vel = d * np.where(inside, ds, 0.0)[..., None] / T
        acc = d * np.where(inside, dds, 0.0)[..., None] / T**2
        return pos, vel, acc

    def jerk(self, t) -> np.ndarray:
        """``d s'''(τ)/T³`` on [t₀, t₀ + T) and 0 elsewhere (exact, right-continuous), shape ``t.shape + (2,)``."""
        t, tau, sigma = self._phase(t)
        moving = (t >= self.start_time) & (t < self.end_time)
        ddds = 60.0 * (1.0 - 6.0 * tau * sigma)          # 60(1 − 6τ + 6τ²)
        return (self.goal - self.start) * np.where(moving, ddds, 0.0)[..., None] / self.duration**3

    def peak_speed(self) -> float:
        """``max ‖ṗ_r‖ = 1.875 ‖goal − start‖/T``, reached at t₀ + T/2."""
        return float(_MIN_JERK_PEAK_RATE * np.linalg.norm(self.goal - self.start) / self.duration)

    def acceleration_bound(self) -> float:
        """``max ‖p̈_r‖ = ‖goal − start‖ · (10/√3)/T²`` (exact; reached at τ = (3 ∓ √3)/6)."""
        return float(np.linalg.norm(self.goal - self.start) * _MIN_JERK_PEAK_CURVATURE / self.duration**2)


@dataclass(frozen=True)
class Team:
    """One reference per robot, stacked: robot i follows ``members[i]``.

    ``evaluate(t)`` returns position, velocity and acceleration each of shape
    ``t.shape + (n, 2)`` (the robot axis just before the coordinates), so that with a state of
    shape ``(batch, n, 4)`` and t of shape ``(batch,)`` the per-robot tracking error
    ``state[..., :2] − pos`` broadcasts.  Row i is exactly ``members[i].evaluate(t)``.
    A Team is not itself a single-robot reference (its arrays have the extra robot axis), and
    :func:`heading_bounds` refuses it: take the bounds of ``member(i)``.

    ``jerk(t)`` stacks the members' jerks the same way (``TypeError`` naming the first member
    without one); :meth:`acceleration_bound` is the largest of the members' bounds, or None
    when any member has none.
    """

    #: its arrays carry a robot axis (the compiled kernel takes one shared reference)
    per_robot = True

    members: tuple

    def __post_init__(self) -> None:
        try:
            members = tuple(self.members)
        except TypeError:
            raise TypeError(
                f"a Team needs a list of references, one per robot; got {type(self.members).__name__}.") from None
        if len(members) < 1:
            raise ValueError("a Team reference needs at least one member (one reference per robot).")
        for i, m in enumerate(members):
            if not callable(getattr(m, "evaluate", None)):
                raise TypeError(
                    f"Team member {i} ({type(m).__name__}) is not a reference: it has no `evaluate(t)` method.")
        object.__setattr__(self, "members", members)

    def __len__(self) -> int:
        return len(self.members)

    @property
    def n_robots(self) -> int:
        """The number of members (robots)."""
        return len(self.members)

    def member(self, i: int):
        """The reference of robot ``i`` (0-based; negative indices count from the end)."""
        n = len(self.members)
        if not isinstance(i, (int, np.integer)) or isinstance(i, bool) or not -n <= i < n:
            raise IndexError(f"a Team of {n} robots has members 0 … {n - 1}; got {i!r}.")
        return self.members[i]

    def _stack(self, parts, t, what: str) -> np.ndarray:
        want = np.shape(t) + (2,)
        for i, p in enumerate(parts):
            if np.shape(p) != want:
                raise ValueError(
                    f"Team member {i} ({type(self.members[i]).__name__}) returned {what} of shape "
                    f"{np.shape(p)}; a member must give shape t.shape + (2,) = {want}.")
        return np.stack([np.asarray(p, dtype=float) for p in parts], axis=-2)

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        parts = [m.evaluate(t) for m in self.members]
        return tuple(self._stack([p[k] for p in parts], t, name)
                     for k, name in enumerate(("a position", "a velocity", "an acceleration")))

    def jerk(self, t) -> np.ndarray:
        """The members' jerks, shape ``t.shape + (n, 2)``; ``TypeError`` naming the first member without one."""
        for i, m in enumerate(self.members):
            if not callable(getattr(m, "jerk", None)):
                raise TypeError(f"Team member {i} ({type(m).__name__}) has no closed-form jerk.")
        t = np.asarray(t, dtype=float)
        return self._stack([m.jerk(t) for m in self.members], t, "a jerk")

    def acceleration_bound(self) -> float | None:
        """``max_i`` of the members' bounds on ‖a_r‖ (None when any member has none)."""
        bounds = [m.acceleration_bound() if callable(getattr(m, "acceleration_bound", None)) else None
                  for m in self.members]
        return None if any(b is None for b in bounds) else float(max(bounds))


# --------------------------------------------------------------------------- heading bounds
class BodyFrameUnavailable(CortegeError, ValueError):
    """A reference whose heading cannot carry offsets in its body frame: it has no closed-form
    jerk (ψ̈_r needs one), it stops somewhere (no heading at zero speed), or no sound bound on
    its turning is known (a harmonic reference that is not periodic)."""


@dataclass(frozen=True)
class HeadingBounds:
    """Bounds on the heading ψ_r = atan2(ẏ_r, ẋ_r) of a reference, over every t ≥ 0 where it is defined.

    min_speed : a lower bound on ‖ṗ_r(t)‖, > 0 [m/s].
    rate : an upper bound on |ψ̇_r(t)| [rad/s].
    acceleration : an upper bound on |ψ̈_r(t)| [rad/s²].
    turn : an upper bound on √(ψ̈_r² + ψ̇_r⁴) [1/s²]: a constant offset d_b in the body frame has
        ``‖d̈‖ = √(ψ̈_r² + ψ̇_r⁴)‖d_b‖``, so this is the tight factor for it (≤ acceleration + rate²).
    method : how the bounds were obtained (a closed form, or the grid and its Lipschitz margin).
    """

    min_speed: float
    rate: float
    acceleration: float
    turn: float
    method: str

    def to_dict(self) -> dict:
        return {"min_speed": self.min_speed, "heading_rate": self.rate, "heading_acceleration": self.acceleration,
                "turn": self.turn, "method": self.method}


#: :func:`heading_bounds` refines its grid until each Lipschitz margin is at most this fraction
#: of the sampled maximum it is added to …
HEADING_RTOL = 1e-3
#: … or the grid over one period (one spline segment) has this many points.
HEADING_MAX_POINTS = 2**22
_SEGMENT_MAX_POINTS = 2**16
#: A harmonic reference's frequencies must be in a ratio p/q with q ≤ this (to 1e-12 relative) …
_MAX_DENOMINATOR = 64
#: … and its period at most this many periods of its fastest harmonic.
_MAX_CYCLES = 1000
#: Closed forms (circle, ramp) are widened by this relative amount: they hold exactly for the
#: exact circle, and the phases and amplitudes are accepted as a circle to 1e-12 relative.
_CLOSED_FORM_SLACK = 1e-9


def _cache_key(reference):
    """A hashable key of a Harmonic, Ramp, Waypoints or Sum of them (its defining numbers); None otherwise."""
    if isinstance(reference, (Harmonic, Ramp)):
        arrays = ((reference.amplitude, reference.frequency, reference.phase, reference.offset)
                  if isinstance(reference, Harmonic) else (reference.velocity, reference.start))
        return (type(reference).__name__,) + tuple(a.tobytes() for a in arrays)
    if isinstance(reference, Waypoints):
        return ("Waypoints", reference.times.tobytes(), reference.points.tobytes(), reference.bc_type)
    if isinstance(reference, Sum):
        keys = tuple(_cache_key(r) for r in reference.terms)
        return None if any(k is None for k in keys) else ("Sum",) + keys
    return None


_BOUNDS_CACHE: dict = {}
_BOUNDS_CACHE_SIZE = 64


def heading_bounds(reference, *, rtol: float = HEADING_RTOL) -> HeadingBounds:
    """Sound bounds on the speed, |ψ̇_r| and |ψ̈_r| of ``reference`` over every t ≥ 0 where it is defined.

    ψ̇ = (ẋÿ − ẏẍ)/‖v‖² and ψ̈ = (ẋy⃛ − ẏx⃛)/‖v‖² − 2ψ̇ (v·a)/‖v‖², so ψ̈ needs the jerk.

    * :class:`Ramp` (and a Sum of ramps): ψ̇ = ψ̈ = 0 exactly; the speed is ‖v‖.
    * A circle (one :class:`Harmonic` with equal frequencies ω, equal |amplitudes| r and phases a
      quarter turn apart): speed rω, |ψ̇| = ω, ψ̈ = 0, widened by 10⁻⁹ relative.
    * Any other :class:`Harmonic` or Sum of harmonics and ramps whose frequencies are in a
      small-integer ratio: periodic with period T (the figure-eight's is 2π/ω), so the suprema
      over t ≥ 0 are those over [0, T].  They are sampled on a uniform grid of spacing h and a
      Lipschitz margin is added: a function f with |ḟ| ≤ L on a cell of width h exceeds the
      larger of its two end values by at most Lh/2 on that cell.  The Lipschitz constants come
      from the next derivative bounded in closed form with s ≥ m (m the sampled minimum speed
      less Ah/2, as ‖v‖ changes at most at rate A = sup‖a‖), J = sup‖p⃛‖, S = sup‖p⁗‖ (per axis
      Σ|A|ωᵏ): |ψ̈| ≤ J/m + 2A²/m² and |ψ⃛| ≤ S/m + 7AJ/m² + 10A³/m³ (from ψ̇ = c/q with
      c = v×a, q = ‖v‖², ċ = v×p⃛, c̈ = a×p⃛ + v×p⁗, q̇ = 2v·a, q̈ = 2(‖a‖² + v·p⃛)); and
      |d/dt √(ψ̈² + ψ̇⁴)| ≤ |ψ⃛| + 2|ψ̇||ψ̈| (Cauchy–Schwarz).  The grid is refined until every
      margin is at most ``rtol`` of the sampled maximum (or :data:`HEADING_MAX_POINTS`).
    * :class:`Waypoints`: the same on each spline segment within [max(0, t₀), t_N], with the
      segment's own polynomial (its jerk is constant there, so S = 0 and A is the larger end
      value of the linear ‖p̈‖).

    Raises :class:`BodyFrameUnavailable` naming the reference kind when it has no closed-form
    jerk (:class:`Custom`), when its speed is zero (or, on the finest grid, too close to zero to
    bound the turn) anywhere, and for a harmonic reference that is not periodic.  The result is
    remembered for the last 64 references (by their defining numbers): a scenario builds its
    offsets several times per run, and the grid over a period can take a second.
    """
    finite_number(rtol, "rtol")
    key = _cache_key(reference)
    if key is None:
        return _heading_bounds(reference, rtol)
    key = key + (float(rtol),)
    if key not in _BOUNDS_CACHE:
        if len(_BOUNDS_CACHE) >= _BOUNDS_CACHE_SIZE:
            _BOUNDS_CACHE.pop(next(iter(_BOUNDS_CACHE)))
        _BOUNDS_CACHE[key] = _heading_bounds(reference, rtol)  # a refusal is raised again each time
    return _BOUNDS_CACHE[key]


def _heading_bounds(reference, rtol: float) -> HeadingBounds:
    """:func:`heading_bounds` without the cache."""
    kind = type(reference).__name__
    if not callable(getattr(reference, "jerk", None)):
        raise BodyFrameUnavailable(
            f"a {kind} reference has no closed-form jerk, which the heading's second derivative "
            "ψ̈_r = (ẋy⃛ − ẏx⃛)/‖v‖² − 2ψ̇_r(v·a)/‖v‖² needs; use a Harmonic, Ramp, Waypoints or a Sum of them")
    if isinstance(reference, Move):
        raise BodyFrameUnavailable(
            "a Move reference is at rest before its start_time and after start_time + duration (speed 0), where "
            "its heading atan2(ẏ_r, ẋ_r) is undefined; give a reference that keeps moving")
    if isinstance(reference, Team):
        raise BodyFrameUnavailable(
            "a Team holds one reference per robot, not one heading; take heading_bounds(team.member(i))")
    if isinstance(reference, Waypoints):
        return _waypoint_bounds(reference, rtol)
    flat = _harmonic_terms(reference)
    if flat is None:
        others = sorted({type(r).__name__ for r in _leaves(reference)} - {"Harmonic", "Ramp"})
        raise BodyFrameUnavailable(
            f"heading bounds of a Sum are known when its terms are Harmonic and Ramp references only; this one has "
            f"{', '.join(others)} terms")
    drift, harmonics = flat
    active = [(h, k) for h in harmonics for k in range(2) if h.amplitude[k] != 0 and h.frequency[k] != 0]
    if not active:  # a straight line at constant velocity
        speed = float(np.linalg.norm(drift))
        if speed == 0.0:
            raise BodyFrameUnavailable(
                f"the {kind} reference stands still (velocity 0), so it has no heading; give it a velocity")
        return HeadingBounds(speed, 0.0, 0.0, 0.0, "closed form: constant velocity, ψ̇ = ψ̈ = 0")
    if not drift.any() and len(harmonics) == 1 and _is_circle(harmonics[0]):
        h = harmonics[0]
        r, w = abs(float(h.amplitude[0])), abs(float(h.frequency[0]))
        up, down = 1 + _CLOSED_FORM_SLACK, 1 - _CLOSED_FORM_SLACK
        return HeadingBounds(r * w * down, w * up, _CLOSED_FORM_SLACK * w * w, w * w * up,
                             "closed form: circle, speed rω, |ψ̇| = ω, ψ̈ = 0 (widened by 1e-9)")
    period, cycles = _common_period(sorted({abs(float(h.frequency[k])) for h, k in active}), kind)

    def norm_of(order):
        per_axis = np.zeros(2)
        for h in harmonics:
            per_axis += np.abs(h.amplitude) * np.abs(h.frequency) ** order
        return float(np.linalg.norm(per_axis))

    def derivs(t):
        _, v, a = reference.evaluate(t)
        return v, a, reference.jerk(t)

    m, rate, acc, turn, n = _sampled(derivs, 0.0, period, norm_of(2), norm_of(3), norm_of(4), rtol,
                                     min(HEADING_MAX_POINTS, 4096 * cycles), HEADING_MAX_POINTS, kind, period)
    return HeadingBounds(m, rate, acc, turn, f"grid of {n + 1} points over one period T = {period:.6g} s "
                                             "plus a Lipschitz margin")


def _harmonic_terms(reference):
    """``(constant velocity (2,), [Harmonic, …])`` of a Ramp, Harmonic or (nested) Sum of them; else None."""
    if isinstance(reference, Ramp):
        return reference.velocity.copy(), []
    if isinstance(reference, Harmonic):
        return np.zeros(2), [reference]
    if isinstance(reference, Sum):
        drift, harmonics = np.zeros(2), []
        for term in reference.terms:
            sub = _harmonic_terms(term)
            if sub is None:
                return None
            drift, harmonics = drift + sub[0], harmonics + sub[1]
        return drift, harmonics
    return None


def _leaves(reference) -> list:
    """The non-Sum terms of a (nested) Sum."""
    if isinstance(reference, Sum):
        return [leaf for r in reference.terms for leaf in _leaves(r)]
    return [reference]


def _is_circle(h: Harmonic) -> bool:
    """Equal frequencies, equal |amplitudes| and phases a quarter turn apart (to 1e-12): ‖v‖ = rω."""
    (ax, ay), (wx, wy), (px, py) = np.abs(h.amplitude), h.frequency, h.phase
    return bool(wx == wy and abs(ax - ay) <= 1e-12 * max(ax, ay) and abs(math.cos(px - py)) <= 1e-12)


def _common_period(freqs: list[float], kind: str) -> tuple[float, int]:
    """(period, number of periods of the fastest harmonic in it) of harmonics with angular
    frequencies ``freqs`` (all > 0); :class:`BodyFrameUnavailable` when they are not in a
    small-integer ratio."""
    base = freqs[0]
    ratios = [Fraction(f / base).limit_denominator(_MAX_DENOMINATOR) for f in freqs]
    for f, r in zip(freqs, ratios):
        if abs(f / base - float(r)) > 1e-12 * (f / base):
            raise BodyFrameUnavailable(
                f"the {kind} reference's frequencies {', '.join(f'{x:g}' for x in freqs)} rad/s are not in a ratio "
                f"of small integers (denominator ≤ {_MAX_DENOMINATOR}), so it has no period over which its heading "
                "can be bounded; make each frequency a whole multiple of a common one")
    q = math.lcm(*(r.denominator for r in ratios))
    ints = [int(r * q) for r in ratios]
    g = math.gcd(*ints)
    cycles = max(ints) // g
    if cycles > _MAX_CYCLES:
        raise BodyFrameUnavailable(
            f"the {kind} reference's period is {cycles} periods of its fastest harmonic (more than {_MAX_CYCLES}); "
            "use frequencies in a simpler ratio")
    return 2.0 * math.pi * q / (base * g), cycles


def _sampled(derivs, lo: float, hi: float, A: float, J: float, S: float, rtol: float, n: int, n_max: int,
             kind: str, period: float | None = None) -> tuple[float, float, float, float, int]:
    """(min speed, sup|ψ̇|, sup|ψ̈|, sup √(ψ̈² + ψ̇⁴), grid cells) on [lo, hi] from a grid and
    Lipschitz margins (see :func:`heading_bounds`); ``A, J, S`` bound ‖p̈‖, ‖p⃛‖, ‖p⁗‖ on [lo, hi]."""
    again = f" (and every {period:.6g} s)" if period is not None else ""
    while True:
        t = np.linspace(lo, hi, n + 1)
        h = (hi - lo) / n
        v, a, j = derivs(t)
        s2 = np.sum(v * v, axis=-1)
        s = np.sqrt(s2)
        k = int(np.argmin(s))
        if s[k] <= 1e-9 * max(float(s.max()), 1e-300):
            raise BodyFrameUnavailable(
                f"the {kind} reference stops (speed {s[k]:.3g} m/s at t = {t[k]:.6g} s{again}), where its "
                "heading atan2(ẏ_r, ẋ_r) is undefined; give a reference that keeps moving")
        m = float(s[k]) - 0.5 * h * A
        if m <= 0.0:
            if n >= n_max:
                raise BodyFrameUnavailable(
                    f"the {kind} reference nearly stops (speed {s[k]:.3g} m/s near t = {t[k]:.6g} s{again}): too "
                    "close to zero to bound the turn rate of its heading; give a reference that keeps moving")
            n = min(n_max, 8 * n)
            continue
        rate = (v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / s2
        acc = (v[:, 0] * j[:, 1] - v[:, 1] * j[:, 0]) / s2 - 2.0 * rate * np.sum(v * a, axis=-1) / s2
        turn = np.sqrt(acc * acc + rate**4)
        r_max, a_max, t_max = float(np.abs(rate).max()), float(np.abs(acc).max()), float(turn.max())
        lip_acc = S / m + 7 * A * J / m**2 + 10 * A**3 / m**3  # ≥ sup|ψ⃛|
        margin_acc = 0.5 * h * lip_acc
        acc_b = a_max + margin_acc
        margin_rate = 0.5 * h * min(J / m + 2 * A * A / m**2, acc_b)  # sup|ψ̈| two ways
        rate_b = r_max + margin_rate
        margin_turn = 0.5 * h * (lip_acc + 2 * rate_b * acc_b)
        turn_b = t_max + margin_turn
        need = max(margin_acc / max(a_max, t_max, 1e-300), margin_rate / max(r_max, 1e-300),
                   margin_turn / max(t_max, 1e-300)) / rtol
        if need <= 1.0 or n >= n_max:
            return m, rate_b, acc_b, turn_b, n
        n = min(n_max, n * min(64, max(2, math.ceil(1.2 * need))))


def _waypoint_bounds(ref: Waypoints, rtol: float) -> HeadingBounds:
    """:func:`_sampled` on each cubic segment within [max(0, t₀), t_N], with the segment's polynomial."""
    knots, c = ref._spline.x, ref._spline.c  # c: (4, segments, 2), p = c0 τ³ + c1 τ² + c2 τ + c3
    lo_all, hi_all = max(0.0, float(knots[0])), float(knots[-1])
    if hi_all <= lo_all:
        raise BodyFrameUnavailable(f"the Waypoints reference ends at t = {hi_all:g} s, before t = 0")
    worst = [math.inf, 0.0, 0.0, 0.0]
    for i in range(knots.size - 1):
        lo, hi = max(lo_all, float(knots[i])), float(knots[i + 1])
        if hi <= lo:
            continue
        c0, c1, c2 = c[0, i], c[1, i], c[2, i]

        def derivs(t, x0=float(knots[i]), c0=c0, c1=c1, c2=c2):
            tau = (t - x0)[:, None]
            jerk = np.broadcast_to(6 * c0, tau.shape[:1] + (2,))
            return 3 * c0 * tau**2 + 2 * c1 * tau + c2, 6 * c0 * tau + 2 * c1, jerk

        ends = derivs(np.array([lo, hi]))[1]
        A, J = float(np.linalg.norm(ends, axis=-1).max()), float(np.linalg.norm(6 * c0))
        m, rate, acc, turn, _ = _sampled(derivs, lo, hi, A, J, 0.0, rtol, 512, _SEGMENT_MAX_POINTS, "Waypoints")
        worst = [min(worst[0], m), max(worst[1], rate), max(worst[2], acc), max(worst[3], turn)]
    return HeadingBounds(*worst, f"grid on each of {knots.size - 1} spline segments plus a Lipschitz margin")
