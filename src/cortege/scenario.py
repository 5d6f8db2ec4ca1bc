"""Scenario files (TOML), validated with pydantic; every error names its field.

A scenario says what to design, what to simulate and how to record it.  The schema,
section by section (units SI, angles in radians)::

    name = "example-2.1a"            # required, used in file names
    description = "..."              # optional
    thesis = "Example 2.1(a)"        # optional: the thesis example it states

    [reference]                      # kind = circle | figure_eight | ramp | harmonic | waypoints
    kind = "circle"
    radius = 2.0
    angular_rate = 0.025

    [[robots]]                       # one table per robot; theta/v default to the
    x = 1.9                          # reference's heading and speed at t = 0
    y = 0.1

    [design]                         # theorem = "2.1" | "2.2"
    theorem = "2.2"
    alpha = 0.04
    eta = 0.04
    mu1 = 4.0
    mu2 = 0.3
    gain = [-0.0007, -0.0469]        # optional: certify this K = [k1 I, k2 I] (or a 2x4 K)
                                     # instead of synthesising one

    [simulation]
    dt = 0.05
    t_final = 500.0
    record_interval = 0.5

    [saturation]                     # optional: u_max, a_max, omega_max

    [noise]                          # optional: measurement noise (2.20)/(3.17)
    kind = "uniform"                 # uniform | gaussian | disc
    position = [0.0, 2e-5]           # interval of δ_px and δ_py [m]
    velocity = [0.0, 1e-3]           # interval of δ_vx and δ_vy [m/s]

With ``[design] theorem = "2.3"`` (``[followers] theorem = "3.3"``, Remark 3.3) the gain
minimises the steady-state bound for that noise; see docs/scenarios.md.

Unknown keys are rejected with the closest valid key suggested; :func:`load_scenario`
raises :class:`~cortege.errors.ScenarioError` with ``file: section.field: problem``.
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from .signals import references as refs
from .control import Saturation
from .errors import ScenarioError

#: Largest number of recorded floats a run may allocate (8 bytes each: 2 GiB).
MAX_RECORDED_VALUES = 2**28
#: Largest number of integration steps a scenario may ask for.
MAX_STEPS = 10**9

#: Error types of a number written as text or a boolean (reported without a "(got …)" suffix).
_NOT_A_NUMBER = ("number_is_string", "number_is_bool")


def _no_text(value: Any) -> Any:
    """Refuse strings, booleans and nan/inf where a number is due; pass everything else to pydantic.

    Ints stay valid for float fields and integral floats (3.0, as a sweep writes them) for
    int fields; pydantic's own checks then apply unchanged.  (Non-finite values are refused
    here because a field's bounds, applied after this validator, would otherwise report nan
    as "not greater than 0".)
    """
    if isinstance(value, float) and not math.isfinite(value):
        raise PydanticCustomError("finite_number", "Input should be a finite number")
    if isinstance(value, bool):
        raise PydanticCustomError("number_is_bool", "must be a number, not a boolean ({value})",
                                  {"value": str(value).lower()})
    if isinstance(value, str):
        try:
            float(value)
            fix = "; remove the quotes"
        except ValueError:
            fix = ""
        raise PydanticCustomError("number_is_string", "must be a number, not a string ({value})" + fix,
                                  {"value": repr(value)})
    return value


#: Every numeric field of a scenario is built on these two: a number, never its text.
Number = Annotated[float, BeforeValidator(_no_text)]
Integer = Annotated[int, BeforeValidator(_no_text)]
Finite = Annotated[Number, Field(allow_inf_nan=False)]
Positive = Annotated[Number, Field(gt=0, allow_inf_nan=False)]
Pair = tuple[Finite, Finite]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# --------------------------------------------------------------------------- references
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


ReferenceSpec = Annotated[
    Union[CircleRef, FigureEightRef, RampRef, HarmonicRef, WaypointsRef], Field(discriminator="kind")
]
_REFERENCE_KINDS = {
    "circle": CircleRef,
    "figure_eight": FigureEightRef,
    "ramp": RampRef,
    "harmonic": HarmonicRef,
    "waypoints": WaypointsRef,
}


# --------------------------------------------------------------------------- other sections
class RobotSpec(_Model):
    """Initial state of one robot; ``theta``/``v`` default to the reference's at t = 0."""

    x: Finite
    y: Finite
    theta: Finite | None = None
    v: Finite | None = None


class DesignSpec(_Model):
    """Theorem 2.1 (alpha), 2.2 (alpha, eta, mu1, mu2) or 2.3 (alpha, b or b_range; needs [noise])."""

    theorem: Literal["2.1", "2.2", "2.3"]
    alpha: Positive
    eta: Positive | None = None
    mu1: Positive | None = None
    mu2: Positive | None = None
    gain: list[Finite] | list[list[Finite]] | None = None
    solver: Literal["CLARABEL", "SCS"] = "CLARABEL"
    margin: Annotated[Number, Field(gt=0, lt=0.1)] = 1e-6
    # Theorem 2.3 (noisy measurements)
    b: Positive | None = None
    b_range: tuple[Positive, Positive] | None = None
    formulation: Literal["well-posed", "thesis"] = "well-posed"
    eps0: Positive = 2e-9
    weights: tuple[Finite, Finite, Finite] = (-1.0, -2.0, 1.0)
    target: Literal["position", "velocity"] = "position"  # Theorem 2.3 or Remark 2.1

    @model_validator(mode="after")
    def _theorem_fields(self):
        extra = [n for n in ("eta", "mu1", "mu2") if getattr(self, n) is not None]
        noisy = [n for n in ("b", "b_range") if getattr(self, n) is not None]
        if self.theorem == "2.2" and len(extra) != 3:
            missing = [n for n in ("eta", "mu1", "mu2") if getattr(self, n) is None]
            raise ValueError(f"theorem 2.2 needs eta, mu1 and mu2; missing {', '.join(missing)}")
        if self.theorem in ("2.1", "2.3") and extra:
            raise ValueError(
                f"theorem {self.theorem} does not take {', '.join(extra)}; remove them or set theorem = \"2.2\""
            )
        if self.theorem != "2.3" and noisy:
            raise ValueError(f"{', '.join(noisy)} belong to theorem 2.3 (noisy measurements); remove them or set theorem = \"2.3\"")
        if self.theorem == "2.3":
            if len(noisy) == 2:
                raise ValueError("give b (one value) or b_range (a line search over b), not both")
            if self.b_range is not None and not self.b_range[0] < self.b_range[1]:
                raise ValueError(f"b_range must be [low, high] with low < high; got {list(self.b_range)}")
            w = self.weights
            if not (w[0] < 0 and w[1] < 0 and w[2] > 0):
                raise ValueError(f"weights are (Ω_β1, Ω_β2, Ω_γ1) with Ω_β1, Ω_β2 < 0 < Ω_γ1; got {list(w)}")
        if self.gain is not None:
            self.gain_matrix()  # raises on a bad shape
        return self

    @property
    def search_range(self) -> tuple[float, float] | None:
        """The b range to search, or None when one b is given (theorem 2.3 only)."""
        if self.theorem != "2.3" or self.b is not None:
            return None
        return self.b_range or (0.1, 10.0)

    def gain_matrix(self) -> np.ndarray | None:
        """The given K as a (2, 4) array, or None when K is to be synthesised."""
        if self.gain is None:
            return None
        g = np.asarray(self.gain, dtype=float)
        if g.shape == (2,):
            return np.hstack((g[0] * np.eye(2), g[1] * np.eye(2)))
        if g.shape == (2, 4):
            return g
        raise ValueError(f"gain must be [k1, k2] (K = [k1 I, k2 I]) or a 2x4 matrix; got shape {g.shape}")


class ShapeSpec(_Model):
    """A formation shape given as positions relative to the leader (see cortege.signals.formation)."""

    shape: Literal["column", "line_abreast", "wedge"]
    spacing: Positive
    heading: Finite = 0.0
    half_angle: Annotated[Number, Field(gt=0, lt=math.pi / 2)] = math.pi / 6

    def relative(self, n_robots: int) -> np.ndarray:
        from .signals import formation

        if self.shape == "wedge":
            return formation.wedge(n_robots, self.spacing, self.heading, self.half_angle)
        return formation.SHAPES[self.shape](n_robots, self.spacing, self.heading)


class FormationSpec(_Model):
    """Desired offsets dⁱ(t): constant (``start`` only) or ``start → end`` at ``rate`` λ.

    ``frame = "predecessor"``: rows are dⁱ = pᵢ − pᵢ₋₁ (the thesis's form);
    ``frame = "leader"``: rows are positions of robots 2..n relative to the leader.
    A shape table replaces the rows (``start = {shape = "column", spacing = 1.0}``).
    """

    frame: Literal["predecessor", "leader"] = "predecessor"
    start: list[Pair] | ShapeSpec
    end: list[Pair] | ShapeSpec | None = None
    rate: Positive | None = None
    # switching among known offsets (Section 4.3.2): targets and a schedule
    targets: list[list[Pair] | ShapeSpec] | None = None
    dwell: Positive | None = None
    times: list[Positive] | None = None
    order: list[Annotated[Integer, Field(ge=0)]] | None = None
    average_dwell: Positive | None = None
    chatter: Annotated[Integer, Field(ge=1)] | None = None
    seed: Annotated[Integer, Field(ge=0)] = 0

    @model_validator(mode="after")
    def _rate(self):
        if self.targets is not None:
            if self.end is not None:
                raise ValueError("give `end` (one formation change) or `targets` (switching), not both")
            if self.rate is None:
                raise ValueError("switching offsets need `rate` (λ of each transition)")
            if len(self.targets) < 2:
                raise ValueError("switching needs at least two `targets`")
            schedules = [name for name, on in (("dwell", self.dwell is not None), ("times", self.times is not None),
                                               ("average_dwell", self.average_dwell is not None)) if on]
            if len(schedules) != 1:
                raise ValueError("switching needs exactly one schedule: `dwell`, `times` (with `order`), or "
                                 f"`average_dwell` (with `chatter`); got {schedules or 'none'}")
            if self.times is not None:
                if self.order is None or len(self.order) != len(self.times) + 1:
                    raise ValueError("`times` needs `order`: one target index per piece (len(times) + 1)")
                if any(b <= a for a, b in zip(self.times, self.times[1:])):
                    raise ValueError("switching `times` must be strictly increasing")
                if max(self.order) >= len(self.targets):
                    raise ValueError(f"`order` indexes {len(self.targets)} targets; got index {max(self.order)}")
            if self.average_dwell is not None and self.chatter is None:
                raise ValueError("`average_dwell` needs `chatter` (N₀)")
            return self
        stray = [n for n in ("dwell", "times", "order", "average_dwell", "chatter") if getattr(self, n) is not None]
        if stray:
            raise ValueError(f"{', '.join(stray)} belong to switching offsets; add `targets` or remove them")
        if (self.end is None) != (self.rate is None):
            raise ValueError("a formation change needs both `end` and `rate` (λ); give neither for constant offsets")
        if isinstance(self.start, list) and isinstance(self.end, list) and len(self.start) != len(self.end):
            raise ValueError(f"start has {len(self.start)} offsets but end has {len(self.end)}")
        return self

    def schedule(self, t_end: float) -> tuple[np.ndarray, tuple]:
        """(switch times, target order) of a switching formation over [0, t_end]."""
        from .signals.switching import average_dwell_schedule, dwell_schedule

        if self.dwell is not None:
            return dwell_schedule(t_end, self.dwell, len(self.targets))
        if self.times is not None:
            return np.asarray(self.times, dtype=float), tuple(self.order)
        return average_dwell_schedule(t_end, self.average_dwell, self.chatter, len(self.targets), seed=self.seed)

    def _predecessor(self, rows, n_followers: int) -> np.ndarray:
        from .signals.formation import predecessor_offsets

        if isinstance(rows, ShapeSpec):
            return predecessor_offsets(rows.relative(n_followers + 1))
        arr = np.asarray(rows, dtype=float)
        if arr.shape[0] != n_followers:
            raise ValueError(f"formation has {arr.shape[0]} rows for {n_followers} followers")
        if self.frame == "leader":
            return predecessor_offsets(np.vstack((np.zeros(2), arr)))
        return arr

    def n_followers(self, default: int | None) -> int | None:
        for rows in (self.start, self.end, *(self.targets or [])):
            if isinstance(rows, list):
                return len(rows)
        return default

    def build(self, n_followers: int, t_end: float | None = None):
        from .signals.formation import ConstantOffsets, TransitionOffsets
        from .signals.switching import SwitchedOffsets

        start = self._predecessor(self.start, n_followers)
        if self.targets is not None:
            targets = np.stack([self._predecessor(t, n_followers) for t in self.targets])
            times, order = self.schedule(t_end if t_end is not None else 1e4)
            return SwitchedOffsets(start, targets, times, order, self.rate)
        if self.end is None:
            return ConstantOffsets(start)
        return TransitionOffsets(start, self._predecessor(self.end, n_followers), self.rate)


class FollowersSpec(_Model):
    """Design of every follower: Theorem 3.1 (alpha) or 3.2 (alpha, eta, mu1, mu2)."""

    theorem: Literal["3.1", "3.2", "3.3"]
    alpha: Positive
    eta: Positive | None = None
    mu1: Positive | None = None
    mu2: Positive | None = None
    gain: list[Finite] | list[list[Finite]] | None = None
    solver: Literal["CLARABEL", "SCS"] = "CLARABEL"
    margin: Annotated[Number, Field(gt=0, lt=0.1)] = 1e-6
    b: Positive | None = None
    b_range: tuple[Positive, Positive] | None = None
    formulation: Literal["well-posed", "thesis"] = "well-posed"
    eps0: Positive = 2e-9
    weights: tuple[Finite, Finite, Finite] = (-1.0, -2.0, 1.0)
    count: Annotated[Integer, Field(ge=1, le=10**6)] | None = None
    robust_term: bool = True  # false: uⁱ = Kⁱeⁱ only, as in Chapter 4's (4.10)
    boundary_layer: Positive | None = None
    layer_gain: Positive | None = None
    rho_rule: Literal["thesis", "certified"] | None = None

    @model_validator(mode="after")
    def _check(self):
        self.as_design()  # the same checks as the single-robot theorem
        if self.boundary_layer is not None and self.layer_gain is not None:
            raise ValueError("give one of boundary_layer (ϑ) and layer_gain (ϑ = ρ/gain), not both")
        if self.rho_rule == "thesis" and self.theorem != "3.2":
            raise ValueError("rho_rule 'thesis' needs η (theorem 3.2); use rho_rule = \"certified\"")
        return self

    def as_design(self) -> "DesignSpec":
        """The single-robot design section each follower solves (3.1 → 2.1, 3.2 → 2.2, Remark 3.3 → 2.3)."""
        return DesignSpec(
            theorem={"3.1": "2.1", "3.2": "2.2", "3.3": "2.3"}[self.theorem], alpha=self.alpha, eta=self.eta,
            mu1=self.mu1, mu2=self.mu2, gain=self.gain, solver=self.solver, margin=self.margin, b=self.b,
            b_range=self.b_range, formulation=self.formulation, eps0=self.eps0, weights=self.weights,
        )

    @property
    def rule(self) -> str:
        return self.rho_rule or ("thesis" if self.theorem == "3.2" else "certified")

    @property
    def layer(self) -> tuple[float | None, float | None]:
        if self.boundary_layer is None and self.layer_gain is None:
            return 0.01, None
        return self.boundary_layer, self.layer_gain


class StringStabilitySpec(_Model):
    """Simulated amplification of a sinusoidal leader disturbance along a long chain."""

    robots: list[Annotated[Integer, Field(ge=3, le=5000)]] = [10, 50, 200]
    amplitude: Positive = 0.01
    frequency: Positive | Literal["peak"] = "peak"
    periods: Annotated[Number, Field(ge=2, le=200)] = 6.0
    dt: Positive | None = None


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

    def build(self):
        from .signals.noise import UniformNoise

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

    def build(self):
        from .signals.noise import TruncatedGaussianNoise

        return TruncatedGaussianNoise(self.mean, self.std, self.clip)


class DiscNoiseSpec(_Model):
    """A user-given bound: δ_p, δ_v uniform in discs of radii ``position_radius``, ``velocity_radius``."""

    kind: Literal["disc"]
    position_radius: Annotated[Number, Field(ge=0, allow_inf_nan=False)]
    velocity_radius: Annotated[Number, Field(ge=0, allow_inf_nan=False)]
    seed: Annotated[Integer, Field(ge=0)] | None = None
    hold: Positive | None = None

    def build(self):
        from .signals.noise import DiscNoise

        return DiscNoise(self.position_radius, self.velocity_radius)


class _DelayCommon(_Model):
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

    def build(self):
        from .signals.delay import ConstantDelay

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

    def build(self):
        from .signals.delay import SinusoidalDelay

        return SinusoidalDelay(self.mean, self.amplitude, self.frequency, self.phase)


class SawtoothDelaySpec(_DelayCommon):
    kind: Literal["sawtooth"]
    low: Annotated[Number, Field(ge=0, allow_inf_nan=False)]
    high: Positive
    period: Positive
    rise: Annotated[Number, Field(gt=0, lt=1)] = 0.9

    def build(self):
        from .signals.delay import SawtoothDelay

        return SawtoothDelay(self.low, self.high, self.period, self.rise)


class RandomDelaySpec(_DelayCommon):
    kind: Literal["random"]
    low: Annotated[Number, Field(ge=0, allow_inf_nan=False)]
    high: Positive
    rate: Annotated[Number, Field(gt=0, lt=1)]
    seed: Annotated[Integer, Field(ge=0)] = 0

    def build(self):
        from .signals.delay import RandomDelay

        return RandomDelay(self.low, self.high, self.rate, self.seed, horizon=1e5)


DelaySection = Annotated[Union[ConstantDelaySpec, SinusoidalDelaySpec, SawtoothDelaySpec, RandomDelaySpec],
                         Field(discriminator="kind")]
_DELAY_KINDS = {"constant": ConstantDelaySpec, "sinusoidal": SinusoidalDelaySpec, "sawtooth": SawtoothDelaySpec,
                "random": RandomDelaySpec}

NoiseSection = Annotated[Union[UniformNoiseSpec, GaussianNoiseSpec, DiscNoiseSpec], Field(discriminator="kind")]
_NOISE_KINDS = {"uniform": UniformNoiseSpec, "gaussian": GaussianNoiseSpec, "disc": DiscNoiseSpec}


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


class Scenario(_Model):
    name: Annotated[str, Field(min_length=1, max_length=80, pattern=r"^[A-Za-z0-9_.\-]+$")]
    description: str = ""
    thesis: str | None = None
    reference: ReferenceSpec
    robots: list[RobotSpec] = Field(min_length=1)
    design: DesignSpec
    simulation: SimulationSpec
    saturation: SaturationSpec = SaturationSpec()
    followers: FollowersSpec | None = None
    formation: FormationSpec | None = None
    string_stability: StringStabilitySpec | None = None
    noise: NoiseSection | None = None
    delay: DelaySection | None = None

    @model_validator(mode="after")
    def _delayed(self):
        if self.delay is None:
            return self
        if self.followers is None:
            raise ValueError("[delay] is Chapter 4's delayed platoon; it needs [followers] and [formation]")
        if self.followers.gain is None:
            raise ValueError("Theorem 4.1 certifies a given gain: set followers.gain (e.g. [-4, -3])")
        if self.delay.build().h >= self.simulation.t_final:
            raise ValueError("the delay bound h must be shorter than simulation.t_final")
        return self

    @model_validator(mode="after")
    def _noise(self):
        noisy = [f"[{sec}] theorem {spec.theorem}" for sec, spec in (("design", self.design), ("followers", self.followers))
                 if spec is not None and spec.theorem in ("2.3", "3.3")]
        if noisy and self.noise is None:
            raise ValueError(f"{noisy[0]} designs for measurement noise; add a [noise] section (kind = \"uniform\", ...)")
        if self.noise is not None:
            built = self.noise.build()
            if built.delta_p + built.delta_v == 0 and noisy:
                raise ValueError("noise: the noise is identically zero; theorem 2.3 needs a nonzero bound")
            if self.noise.hold is not None:
                k = self.noise.hold / self.simulation.dt
                if abs(k - round(k)) > 1e-9 * max(1.0, k) or round(k) < 1:
                    raise ValueError(f"noise.hold ({self.noise.hold:g}) must be a whole multiple of simulation.dt "
                                     f"({self.simulation.dt:g})")
        return self

    @property
    def noise_hold_steps(self) -> int:
        if self.noise is None or self.noise.hold is None:
            return 1
        return int(round(self.noise.hold / self.simulation.dt))

    def noise_stream(self):
        """The simulator's noise (:class:`cortege.signals.noise.NoiseStream`), or None without [noise].

        Seeded by ``noise.seed`` (default ``simulation.seed + 1``, so it differs from the
        initial-state spread's stream).
        """
        if self.noise is None:
            return None
        from .signals.noise import NoiseStream

        return NoiseStream(self.noise.build(), np.random.default_rng(self.noise_seed),
                           (self.simulation.batch, self.n_robots), self.noise_hold_steps)

    @property
    def noise_seed(self) -> int | None:
        """``noise.seed``, or ``simulation.seed + 1`` when the noise section gives none."""
        if self.noise is None:
            return None
        return self.noise.seed if self.noise.seed is not None else self.simulation.seed + 1

    @model_validator(mode="after")
    def _platoon(self):
        if (self.followers is None) != (self.formation is None):
            raise ValueError("a platoon needs both [followers] and [formation]; give both or neither")
        if self.string_stability is not None and self.followers is None:
            raise ValueError("[string_stability] needs a platoon ([followers] and [formation])")
        if self.followers is None:
            return self
        n_f = self.formation.n_followers(self.followers.count)
        if n_f is None:
            if len(self.robots) == 1:
                raise ValueError("followers.count is needed when the formation is a shape and only the leader is listed")
            n_f = len(self.robots) - 1
        if self.followers.count is not None and self.followers.count != n_f:
            raise ValueError(f"followers.count = {self.followers.count} but the formation has {n_f} offsets")
        if len(self.robots) not in (1, n_f + 1):
            raise ValueError(f"list only the leader, or all {n_f + 1} robots, under [[robots]]; got {len(self.robots)}")
        self.formation.build(n_f, self.simulation.t_final)  # raises on inconsistent rows
        return self

    @property
    def n_robots(self) -> int:
        if self.followers is None:
            return len(self.robots)
        n_f = self.formation.n_followers(self.followers.count)
        return (n_f if n_f is not None else len(self.robots) - 1) + 1

    def build_offsets(self):
        if self.formation is None:
            return None
        return self.formation.build(self.n_robots - 1, self.simulation.t_final)

    @model_validator(mode="after")
    def _sizes(self):
        values = self.simulation.n_records * self.simulation.batch * self.n_robots * 16
        if values > MAX_RECORDED_VALUES:
            raise ValueError(
                f"the recorded samples would need {values * 8 / 2**30:.1f} GiB; raise simulation.record_interval, "
                "or lower simulation.batch or the number of robots"
            )
        if isinstance(self.reference, WaypointsRef) and self.simulation.t_final > self.reference.times[-1]:
            raise ValueError(
                f"simulation.t_final ({self.simulation.t_final:g}) is past the last waypoint time "
                f"({self.reference.times[-1]:g}); add waypoints or shorten t_final"
            )
        return self

    # -- advisories ------------------------------------------------------------------
    def advisories(self) -> tuple[str, ...]:
        """Warnings about a valid scenario that is likely not what its author meant; empty when none apply.

        Each is one self-contained line naming the field and what to change; nothing is
        printed (the caller renders them).  Given for: an angle (robot ``theta``, shape
        ``heading``/``half_angle``, reference or delay ``phase``) with ``|value| > 2π``, which
        looks like degrees; ``design.mu2`` or ``followers.mu2`` below the reference's largest
        speed on [0, t_final] (sampled); ``saturation.u_max`` below the reference's
        acceleration bound (skipped when the reference has none).
        """
        notes = [f"{name} = {value:g} rad looks like degrees (angles are in radians: {value:g}° = "
                 f"{math.radians(value):.4g})" for name, value in self._angles() if abs(value) > 2 * math.pi]
        ref, sim = self.build_reference(), self.simulation
        start = max(0.0, self.reference.times[0]) if isinstance(self.reference, WaypointsRef) else 0.0
        t = np.linspace(start, sim.t_final, min(sim.n_steps, 10_000) + 1)
        speed = float(np.max(np.linalg.norm(ref.evaluate(t)[1], axis=-1)))
        for section, spec in (("design", self.design), ("followers", self.followers)):
            if spec is not None and spec.mu2 is not None and speed > spec.mu2 * (1 + 1e-9):  # not on round-off
                notes.append(
                    f"{section}.mu2 = {spec.mu2:g} m/s is below the reference's top speed {speed:.4g} m/s on "
                    f"[0, {sim.t_final:g}] s: a robot at rest or given a different initial speed then starts outside "
                    f"Theorem {spec.theorem}'s velocity envelope (|e_v| ≤ μ₂); raise {section}.mu2 above {speed:.4g} "
                    "or slow the reference")
        bound, u_max = ref.acceleration_bound(), self.saturation.u_max
        if u_max is not None and bound is not None and u_max < bound * (1 - 1e-9):
            notes.append(
                f"saturation.u_max = {u_max:g} m/s² is below the reference's own acceleration (up to {bound:.4g} m/s²): "
                f"the limit will be active and the certified bounds will not apply; raise u_max above {bound:.4g} "
                "or remove it")
        return tuple(notes)

    def _angles(self) -> list[tuple[str, float]]:
        """(field, value) of every angle the file sets, in radians as the schema says."""
        out = [(f"robots[{i}].theta", r.theta) for i, r in enumerate(self.robots) if r.theta is not None]
        if isinstance(self.reference, CircleRef):
            out.append(("reference.phase", self.reference.phase))
        if isinstance(self.reference, HarmonicRef):
            out += [(f"reference.phase[{i}]", p) for i, p in enumerate(self.reference.phase)]
        if isinstance(self.delay, SinusoidalDelaySpec):
            out.append(("delay.phase", self.delay.phase))
        if self.formation is not None:
            f = self.formation
            shapes = [("start", f.start), ("end", f.end), *((f"targets[{i}]", t) for i, t in enumerate(f.targets or []))]
            for where, shape in shapes:
                if isinstance(shape, ShapeSpec):
                    out += [(f"formation.{where}.{name}", getattr(shape, name)) for name in ("heading", "half_angle")]
        return out

    # -- built objects ---------------------------------------------------------------
    def build_reference(self) -> refs.Reference:
        return self.reference.build()

    def initial_states(self) -> np.ndarray:
        """Initial states, shape (batch, robot, 4).

        Batch member 0 is the nominal state of the file; the others add Gaussian
        position noise of standard deviation ``simulation.initial_spread`` [m], drawn
        from ``numpy.random.default_rng(simulation.seed)``.
        """
        ref = self.build_reference()
        pos0, vel0, _ = ref.evaluate(0.0)
        heading = math.atan2(vel0[1], vel0[0]) if np.hypot(*vel0) > 0 else 0.0
        speed = float(np.hypot(*vel0))
        nominal = np.array(
            [[r.x, r.y, heading if r.theta is None else r.theta, speed if r.v is None else r.v] for r in self.robots]
        )
        if self.followers is not None and len(self.robots) == 1:
            # Followers start in formation (dⁱ(0)) with the leader's heading and speed: eⁱ(0) = 0.
            d0 = self.build_offsets().evaluate(0.0)[0]
            positions = nominal[0, :2] + np.vstack((np.zeros(2), np.cumsum(d0, axis=0)))
            nominal = np.column_stack(
                (positions, np.full(len(positions), nominal[0, 2]), np.full(len(positions), nominal[0, 3]))
            )
        sim = self.simulation
        x0 = np.broadcast_to(nominal, (sim.batch,) + nominal.shape).copy()
        if sim.batch > 1 and sim.initial_spread > 0:
            rng = np.random.default_rng(sim.seed)
            x0[1:, :, :2] += rng.normal(0.0, sim.initial_spread, size=x0[1:, :, :2].shape)
        return x0


# --------------------------------------------------------------------------- loading
def _fields_at(loc: tuple, data: Any) -> list[str]:
    """Valid keys of the model reached by following ``loc`` through ``Scenario``."""
    model: Any = Scenario
    node = data
    for part in loc:
        if isinstance(part, int):
            node = node[part] if isinstance(node, list) and part < len(node) else None
            continue
        if model is None:
            return []
        field = model.model_fields.get(part)
        if field is None:
            if part in _REFERENCE_KINDS or part in _NOISE_KINDS or part in _DELAY_KINDS:
                model = _REFERENCE_KINDS.get(part) or _NOISE_KINDS.get(part) or _DELAY_KINDS[part]
                continue
            return []
        node = node.get(part) if isinstance(node, dict) else None
        ann = field.annotation
        model = None
        for cand in (ann, *getattr(ann, "__args__", ())):
            for sub in (cand, *getattr(cand, "__args__", ())):
                if isinstance(sub, type) and issubclass(sub, BaseModel):
                    model = sub
        if part == "reference" and isinstance(node, dict) and node.get("kind") in _REFERENCE_KINDS:
            model = _REFERENCE_KINDS[node["kind"]]
        if part == "noise" and isinstance(node, dict) and node.get("kind") in _NOISE_KINDS:
            model = _NOISE_KINDS[node["kind"]]
        if part == "delay" and isinstance(node, dict) and node.get("kind") in _DELAY_KINDS:
            model = _DELAY_KINDS[node["kind"]]
    return list(model.model_fields) if model is not None else []


def _is_branch(part: Any) -> bool:
    """True for the tag pydantic puts in a location for one branch of a union (``list[...]``, ``ShapeSpec``)."""
    return isinstance(part, str) and re.fullmatch(r"[a-z][a-z0-9_]*", part) is None


def _drop_other_branches(errors: list[dict]) -> list[dict]:
    """``errors`` minus those from the other branches of a union where a number was written as text.

    ``gain = [1, "2"]`` fails ``list[float]`` at gain[1] (the quotes) and ``list[list[float]]`` at
    every item (not a list); only the first says what to fix.
    """
    text = [(tuple(e["loc"][:i]), part) for e in errors if e["type"] in _NOT_A_NUMBER
            for i, part in enumerate(e["loc"]) if _is_branch(part)]
    return [e for e in errors
            if not any(tuple(e["loc"][:len(pre)]) == pre and len(e["loc"]) > len(pre) and e["loc"][len(pre)] != tag
                       for pre, tag in text)]


def _format_error(err: dict, data: dict) -> str:
    loc = tuple(err["loc"])
    shown = ""
    for i, part in enumerate(loc):
        if isinstance(part, int):
            shown += f"[{part}]"
        elif _is_branch(part):
            continue
        elif not (i == 1 and ((loc[0] == "reference" and part in _REFERENCE_KINDS)
                              or (loc[0] == "noise" and part in _NOISE_KINDS)
                              or (loc[0] == "delay" and part in _DELAY_KINDS))):
            shown += ("." if shown else "") + str(part)
    if err["type"] == "extra_forbidden":
        key = str(loc[-1])
        valid = _fields_at(loc[:-1], data)
        near = difflib.get_close_matches(key, valid, n=1, cutoff=0.5)
        hint = f"; did you mean '{near[0]}'?" if near else (f"; valid keys: {', '.join(valid)}" if valid else "")
        return f"{shown}: unknown key '{key}'{hint}"
    if err["type"] == "missing":
        return f"{shown}: required field is missing"
    if err["type"] == "union_tag_invalid":
        kinds = {"noise": _NOISE_KINDS, "delay": _DELAY_KINDS}.get(loc[0] if loc else "", _REFERENCE_KINDS)
        return f"{shown}: unknown kind {err.get('input', {}).get('kind')!r}; use one of {', '.join(kinds)}"
    if err["type"] in _NOT_A_NUMBER:
        return f"{shown}: {err['msg']}"  # the message already quotes the value
    msg = err["msg"].removeprefix("Value error, ")
    got = err.get("input")
    suffix = f" (got {got!r})" if got is not None and not isinstance(got, (dict, list)) else ""
    return f"{shown}: {msg}{suffix}" if shown else f"{msg}{suffix}"


def parse_scenario(data: dict, source: str = "scenario") -> Scenario:
    """Validate a scenario given as a dict (e.g. parsed TOML)."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        errors = sorted(_drop_other_branches(exc.errors()),  # typos first, then numbers written as text
                        key=lambda e: (e["type"] != "extra_forbidden", e["type"] not in _NOT_A_NUMBER))
        messages = list(dict.fromkeys(_format_error(e, data) for e in errors))  # one union can repeat one message
        more = f" (and {len(messages) - 1} more: {'; '.join(messages[1:])})" if len(messages) > 1 else ""
        raise ScenarioError(f"{source}: {messages[0]}{more}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a TOML scenario file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read the scenario file ({exc.__class__.__name__})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    return parse_scenario(data, str(path))
