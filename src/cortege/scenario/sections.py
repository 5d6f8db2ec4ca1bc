"""The plain sections of a scenario: [reference], [[robots]], [simulation], [saturation],
[noise] and [delay] ([safety] and [[obstacles]]: :mod:`.safety`).

Each section that stands for a signal has ``build()``, which returns the object of
:mod:`cortege.signals` (or :class:`cortege.control.Saturation`) the simulator uses.
[reference], [noise] and [delay] come in kinds chosen by their ``kind`` key; the
``_*_KINDS`` tables map each kind to its model (the error messages use them too).
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import Field, model_validator

from ..control import Saturation
from ..signals import references as refs
from ..signals.delay import ConstantDelay, RandomDelay, SawtoothDelay, SinusoidalDelay
from ..signals.noise import DiscNoise, TruncatedGaussianNoise, UniformNoise
from .numbers import MAX_STEPS, Finite, Integer, Number, Pair, Positive, _Model


# --------------------------------------------------------------------------- [reference]
class CircleRef(_Model):
    """``x = c_x + r cos(Ωt + φ), y = c_y + r sin(Ωt + φ)``."""

    kind: Literal["circle"]
    radius: Positive = 2.0
    angular_rate: Finite = 0.025
    center: Pair = (0.0, 0.0)
    phase: Finite = 0.0

    def build(self) -> refs.Reference:
        return refs.circle(self.radius, self.angular_rate, self.center, self.phase)


class FigureEightRef(_Model):
    """``x = A_x sin(ωt), y = A_y sin(2ωt)``."""

    kind: Literal["figure_eight"]
    amplitude: Pair = (1.0, 1.0)
    frequency: Positive = 0.1
    center: Pair = (0.0, 0.0)

    def build(self) -> refs.Reference:
        return refs.figure_eight(self.amplitude, self.frequency, self.center)


class RampRef(_Model):
    """``p = start + velocity · t``."""

    kind: Literal["ramp"]
    velocity: Pair
    start: Pair = (0.0, 0.0)

    def build(self) -> refs.Reference:
        return refs.Ramp(self.velocity, self.start)


class HarmonicRef(_Model):
    """Per-axis ``offset + amplitude · cos(frequency · t + phase)``."""

    kind: Literal["harmonic"]
    amplitude: Pair
    frequency: Pair
    phase: Pair = (0.0, 0.0)
    offset: Pair = (0.0, 0.0)

    def build(self) -> refs.Reference:
        return refs.Harmonic(self.amplitude, self.frequency, self.phase, self.offset)


class WaypointsRef(_Model):
    """Cubic spline through ``points`` at ``times``."""

    kind: Literal["waypoints"]
    times: list[Finite] = Field(min_length=2)
    points: list[Pair] = Field(min_length=2)
    bc_type: Literal["natural", "clamped", "not-a-knot"] = "natural"

    @model_validator(mode="after")
    def _consistent(self):
        if len(self.points) != len(self.times):
            raise ValueError(f"needs one point per time: {len(self.times)} times but {len(self.points)} points")
        if any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise ValueError("times must be strictly increasing")
        return self

    def build(self) -> refs.Reference:
        return refs.Waypoints(self.times, self.points, self.bc_type)


class MoveRef(_Model):
    """From ``start`` to ``goal`` in ``duration`` seconds from ``start_time`` (minimum-jerk profile),
    at rest before and after (:class:`cortege.signals.references.Move`)."""

    kind: Literal["move"]
    start: Pair
    goal: Pair
    duration: Positive
    start_time: Annotated[Number, Field(ge=0, allow_inf_nan=False)] = 0.0

    def build(self) -> refs.Reference:
        return refs.Move(self.start, self.goal, self.duration, self.start_time)


ReferenceSpec = Annotated[
    Union[CircleRef, FigureEightRef, RampRef, HarmonicRef, WaypointsRef, MoveRef], Field(discriminator="kind")
]
_REFERENCE_KINDS = {
    "circle": CircleRef,
    "figure_eight": FigureEightRef,
    "ramp": RampRef,
    "harmonic": HarmonicRef,
    "waypoints": WaypointsRef,
    "move": MoveRef,
}


# --------------------------------------------------------------------------- [[robots]]
class RobotSpec(_Model):
    """Initial state of one robot; ``theta``/``v`` default to its reference's at t = 0 (a reference
    at rest there, such as a ``move``: the direction it will move in, and v = 0).

    ``reference`` (optional, any reference kind, inline): the robot tracks its own reference — a
    team of independent trackers (Chapter 2's law each), coupled only through a [safety] filter.
    """

    x: Finite
    y: Finite
    theta: Finite | None = None
    v: Finite | None = None
    reference: ReferenceSpec | None = None


# --------------------------------------------------------------------------- [simulation], [saturation]
class SimulationSpec(_Model):
    dt: Positive = 0.01
    t_final: Positive
    record_interval: Positive | None = None
    batch: Annotated[Integer, Field(ge=1, le=10**6)] = 1
    seed: Annotated[Integer, Field(ge=0)] = 0
    initial_spread: Annotated[Number, Field(ge=0, allow_inf_nan=False)] = 0.0
    v_min: Positive = 1e-3
    divergence_bound: Positive = 1e6
    steady_state_fraction: Annotated[Number, Field(gt=0, le=1)] = 0.1
    #: "auto": the compiled kernel when numba is installed, else numpy; "numpy": the reference path
    engine: Literal["auto", "numpy", "numba"] = "auto"

    @model_validator(mode="after")
    def _grid(self):
        steps = self.t_final / self.dt
        if abs(steps - round(steps)) > 1e-9 * max(1.0, steps) or round(steps) < 1:
            raise ValueError(f"t_final ({self.t_final:g}) must be a whole multiple of dt ({self.dt:g})")
        if round(steps) > MAX_STEPS:
            raise ValueError(f"t_final/dt = {steps:.3g} steps exceeds the limit of {MAX_STEPS:.0e}; raise dt or shorten t_final")
        if self.record_interval is not None:
            k = self.record_interval / self.dt
            if abs(k - round(k)) > 1e-9 * max(1.0, k) or round(k) < 1:
                raise ValueError(f"record_interval ({self.record_interval:g}) must be a whole multiple of dt ({self.dt:g})")
            if round(steps) % round(k):
                raise ValueError(
                    f"t_final ({self.t_final:g}) must be a whole multiple of record_interval ({self.record_interval:g})"
                )
        return self

    @property
    def n_steps(self) -> int:
        return int(round(self.t_final / self.dt))

    @property
    def n_records(self) -> int:
        every = 1 if self.record_interval is None else int(round(self.record_interval / self.dt))
        return self.n_steps // every + 1


class SaturationSpec(_Model):
    u_max: Positive | None = None
    a_max: Positive | None = None
    omega_max: Positive | None = None

    def build(self) -> Saturation:
        return Saturation(self.u_max, self.a_max, self.omega_max)


# --------------------------------------------------------------------------- [noise]
class UniformNoiseSpec(_Model):
    """Independent uniform components: ``position = [lo, hi]`` for δ_px, δ_py, ``velocity`` for δ_vx, δ_vy."""

    kind: Literal["uniform"]
    position: tuple[Finite, Finite]
    velocity: tuple[Finite, Finite]
    seed: Annotated[Integer, Field(ge=0)] | None = None
    hold: Positive | None = None

    @model_validator(mode="after")
    def _ordered(self):
        for name in ("position", "velocity"):
            lo, hi = getattr(self, name)
            if hi < lo:
                raise ValueError(f"{name} must be an interval [low, high] with low ≤ high; got {[lo, hi]}")
        return self

    def build(self) -> UniformNoise:
        (pl, ph), (vl, vh) = self.position, self.velocity
        return UniformNoise([pl, pl, vl, vl], [ph, ph, vh, vh])


class GaussianNoiseSpec(_Model):
    """Normal components truncated at ``clip`` standard deviations (bounded Gaussian-like)."""

    kind: Literal["gaussian"]
    mean: tuple[Finite, Finite] = (0.0, 0.0)  # (position, velocity)
    std: tuple[Annotated[Number, Field(ge=0, allow_inf_nan=False)], Annotated[Number, Field(ge=0, allow_inf_nan=False)]]
    clip: Annotated[Number, Field(gt=0, le=10)] = 3.0
    seed: Annotated[Integer, Field(ge=0)] | None = None
    hold: Positive | None = None

    def build(self) -> TruncatedGaussianNoise:
        return TruncatedGaussianNoise(self.mean, self.std, self.clip)


class DiscNoiseSpec(_Model):
    """A user-given bound: δ_p, δ_v uniform in discs of radii ``position_radius``, ``velocity_radius``."""

    kind: Literal["disc"]
    position_radius: Annotated[Number, Field(ge=0, allow_inf_nan=False)]
    velocity_radius: Annotated[Number, Field(ge=0, allow_inf_nan=False)]
    seed: Annotated[Integer, Field(ge=0)] | None = None
    hold: Positive | None = None

    def build(self) -> DiscNoise:
        return DiscNoise(self.position_radius, self.velocity_radius)


NoiseSection = Annotated[Union[UniformNoiseSpec, GaussianNoiseSpec, DiscNoiseSpec], Field(discriminator="kind")]
_NOISE_KINDS = {"uniform": UniformNoiseSpec, "gaussian": GaussianNoiseSpec, "disc": DiscNoiseSpec}


# --------------------------------------------------------------------------- [delay]
class _DelayCommon(_Model):
    """Theorem 4.1's rates and where the delay acts, shared by every delay kind."""

    alpha: Positive = 0.2  # Theorem 4.1's α
    xi: Positive = 0.1  # Theorem 4.1's ξ (rate ξ/2), 0 < ξ < α
    robots: Literal["followers", "all"] = "followers"
    tightest: bool = True

    @model_validator(mode="after")
    def _rates(self):
        if not self.xi < self.alpha:
            raise ValueError(f"Theorem 4.1 needs 0 < xi < alpha; got xi = {self.xi:g}, alpha = {self.alpha:g}")
        delay = self.build()
        if delay.b >= 1.0:
            raise ValueError(
                f"the delay's rate |dτ/dt| reaches b = {delay.b:.4g} ≥ 1, outside Theorem 4.1's 0 < b < 1 (4.11b); "
                "lower its amplitude or frequency, or lengthen its period")
        return self


class ConstantDelaySpec(_DelayCommon):
    kind: Literal["constant"]
    tau: Annotated[Number, Field(gt=0, allow_inf_nan=False)]

    def build(self) -> ConstantDelay:
        return ConstantDelay(self.tau)


class SinusoidalDelaySpec(_DelayCommon):
    """``τ(t) = mean + amplitude·sin(frequency·t + phase)`` (Example 4.1: 0.15 + 0.1 sin 2t)."""

    kind: Literal["sinusoidal"]
    mean: Positive
    amplitude: Finite
    frequency: Positive
    phase: Finite = 0.0

    @model_validator(mode="before")
    @classmethod
    def _nonnegative(cls, data):
        if isinstance(data, dict) and isinstance(data.get("mean"), (int, float)) and isinstance(data.get("amplitude"), (int, float)):
            if abs(data["amplitude"]) > data["mean"]:
                raise ValueError(f"|amplitude| ({abs(data['amplitude']):g}) exceeds mean ({data['mean']:g}): τ would be negative")
        return data

    def build(self) -> SinusoidalDelay:
        return SinusoidalDelay(self.mean, self.amplitude, self.frequency, self.phase)


class SawtoothDelaySpec(_DelayCommon):
    kind: Literal["sawtooth"]
    low: Annotated[Number, Field(ge=0, allow_inf_nan=False)]
    high: Positive
    period: Positive
    rise: Annotated[Number, Field(gt=0, lt=1)] = 0.9

    def build(self) -> SawtoothDelay:
        return SawtoothDelay(self.low, self.high, self.period, self.rise)


class RandomDelaySpec(_DelayCommon):
    kind: Literal["random"]
    low: Annotated[Number, Field(ge=0, allow_inf_nan=False)]
    high: Positive
    rate: Annotated[Number, Field(gt=0, lt=1)]
    seed: Annotated[Integer, Field(ge=0)] = 0

    def build(self) -> RandomDelay:
        return RandomDelay(self.low, self.high, self.rate, self.seed, horizon=1e5)


DelaySection = Annotated[Union[ConstantDelaySpec, SinusoidalDelaySpec, SawtoothDelaySpec, RandomDelaySpec],
                         Field(discriminator="kind")]
_DELAY_KINDS = {"constant": ConstantDelaySpec, "sinusoidal": SinusoidalDelaySpec, "sawtooth": SawtoothDelaySpec,
                "random": RandomDelaySpec}
