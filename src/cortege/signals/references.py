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
of references (e.g. a ramp with a sinusoidal disturbance).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from scipy.interpolate import CubicSpline

from ..checks import finite_number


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

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        lo, hi = self.times[0], self.times[-1]
        if np.any(t < lo - 1e-12) or np.any(t > hi + 1e-12):
            raise ValueError(f"waypoint reference is defined on [{lo}, {hi}] s; asked for t outside it.")
        s = self._spline
        return s(t), s(t, 1), s(t, 2)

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

    def acceleration_bound(self) -> float | None:
        bounds = [r.acceleration_bound() for r in self.terms]
        return None if any(b is None for b in bounds) else float(sum(bounds))
