"""Time-varying measurement delays τ(t) of (4.10)–(4.11): models with their bounds h and b.

Each model is a frozen dataclass with ``evaluate(t) -> τ`` (vectorised over t), ``h`` (a
bound on τ, (4.11a)) and ``b`` (a bound on |τ̇|, (4.11b)), both exact for the model.
Theorem 4.1 needs ``0 < b < 1``; :func:`check_bounds` raises a clear error otherwise.

Models: :class:`ConstantDelay`; :class:`SinusoidalDelay` ``τ = m + a·sin(ωt + φ)`` (Example
4.1's ``0.15 + 0.1 sin 2t``: h = 0.25, b = 0.2); :class:`SawtoothDelay`, a continuous
sawtooth that rises from ``low`` to ``high`` over a fraction ``rise`` of each period and
falls back over the rest (a drop in zero time would make |τ̇| unbounded); and
:class:`RandomDelay`, piecewise linear between random knots in ``[low, high]`` spaced so
that the slope never exceeds ``rate`` (a bounded random delay with a stated rate bound).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..checks import finite_number


def _num(x, name: str, minimum: float | None = 0.0, strict: bool = False) -> float:
    return finite_number(x, name, minimum, strict, prefix="delay ")


@dataclass(frozen=True)
class ConstantDelay:
    tau: float
    kind = "constant"

    def __post_init__(self) -> None:
        object.__setattr__(self, "tau", _num(self.tau, "tau"))

    def evaluate(self, t):
        return np.full(np.shape(t), self.tau)

    @property
    def h(self) -> float:
        return self.tau

    @property
    def b(self) -> float:
        return 0.0

    def to_dict(self) -> dict:
        return {"kind": self.kind, "tau": self.tau, "h": self.h, "b": self.b}


@dataclass(frozen=True)
class SinusoidalDelay:
    """``τ(t) = mean + amplitude·sin(frequency·t + phase)``; needs ``|amplitude| ≤ mean``."""

    mean: float
    amplitude: float
    frequency: float
    phase: float = 0.0
    kind = "sinusoidal"

    def __post_init__(self) -> None:
        m = _num(self.mean, "mean")
        a = abs(_num(self.amplitude, "amplitude", None))
        _num(self.frequency, "frequency")
        _num(self.phase, "phase", None)
        if a > m:
            raise ValueError(f"delay amplitude {a:g} exceeds its mean {m:g}: τ(t) would become negative.")

    def evaluate(self, t):
        return self.mean + self.amplitude * np.sin(self.frequency * np.asarray(t, dtype=float) + self.phase)

    @property
    def h(self) -> float:
        return self.mean + abs(self.amplitude)

    @property
    def b(self) -> float:
        return abs(self.amplitude) * self.frequency

    def to_dict(self) -> dict:
        return {"kind": self.kind, "mean": self.mean, "amplitude": self.amplitude, "frequency": self.frequency,
                "phase": self.phase, "h": self.h, "b": self.b}


@dataclass(frozen=True)
class SawtoothDelay:
    """Rises linearly ``low → high`` over ``rise·period``, falls back over ``(1 − rise)·period``."""

    low: float
    high: float
    period: float
    rise: float = 0.9
    kind = "sawtooth"

    def __post_init__(self) -> None:
        lo, hi = _num(self.low, "low"), _num(self.high, "high")
        _num(self.period, "period", strict=True)
        if hi < lo:
            raise ValueError(f"delay high {hi:g} is below low {lo:g}.")
        if not _num(self.rise, "rise", strict=True) < 1.0:
            raise ValueError(f"delay `rise` must be in (0, 1) (a drop in zero time has unbounded τ̇); got {self.rise!r}.")

    def evaluate(self, t):
        phase = np.mod(np.asarray(t, dtype=float), self.period) / self.period
        up = phase / self.rise
        down = (1.0 - phase) / (1.0 - self.rise)
        return self.low + (self.high - self.low) * np.where(phase < self.rise, up, down)

    @property
    def h(self) -> float:
        return self.high

    @property
    def b(self) -> float:
        span = self.high - self.low
        return span / (self.period * min(self.rise, 1.0 - self.rise))

    def to_dict(self) -> dict:
        return {"kind": self.kind, "low": self.low, "high": self.high, "period": self.period, "rise": self.rise,
                "h": self.h, "b": self.b}


@dataclass(frozen=True)
class RandomDelay:
    """Piecewise linear through random knots uniform in ``[low, high]``, spaced
    ``(high − low)/rate`` apart, so ``|τ̇| ≤ rate``; ``horizon`` covers the knots drawn."""

    low: float
    high: float
    rate: float
    seed: int = 0
    horizon: float = 1e4
    knots: np.ndarray = field(init=False, repr=False)
    spacing: float = field(init=False)
    kind = "random"

    def __post_init__(self) -> None:
        lo, hi = _num(self.low, "low"), _num(self.high, "high")
        _num(self.rate, "rate", strict=True)
        _num(self.horizon, "horizon", strict=True)
        if hi < lo:
            raise ValueError(f"delay high {hi:g} is below low {lo:g}.")
        spacing = (hi - lo) / self.rate if hi > lo else self.horizon
        n = int(math.ceil(self.horizon / spacing)) + 2
        if n > 10**7:
            raise ValueError(f"random delay needs {n} knots; raise `rate`'s spacing or shorten the horizon.")
        rng = np.random.default_rng(self.seed)
        object.__setattr__(self, "knots", rng.uniform(lo, hi, n))
        object.__setattr__(self, "spacing", spacing)

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        if np.any(t > self.horizon + self.spacing):
            raise ValueError(f"random delay asked at t = {float(np.max(t)):g} beyond its horizon {self.horizon:g}.")
        grid = np.arange(self.knots.size) * self.spacing
        return np.interp(t, grid, self.knots)

    @property
    def h(self) -> float:
        return self.high

    @property
    def b(self) -> float:
        return self.rate if self.high > self.low else 0.0

    def to_dict(self) -> dict:
        return {"kind": self.kind, "low": self.low, "high": self.high, "rate": self.rate, "seed": self.seed,
                "h": self.h, "b": self.b}


def check_bounds(delay, what: str = "delay") -> None:
    """Theorem 4.1's hypothesis (4.11b): ``b < 1``.  Raises ValueError naming the fix."""
    if delay.b >= 1.0:
        raise ValueError(
            f"{what}: |τ̇| reaches b = {delay.b:.4g} ≥ 1, outside Theorem 4.1's hypothesis 0 < b < 1 "
            "(4.11b); slow the delay's variation (lower its amplitude or frequency, or lengthen its period)."
        )


@dataclass(frozen=True)
class DelayBatch:
    """One delay model per batch member (e.g. a scan over constant delays in one simulation).

    ``evaluate(t)`` has shape ``t.shape + (batch,)``; ``h`` and ``b`` are the largest.
    """

    models: tuple
    kind = "batch"

    def __post_init__(self) -> None:
        if len(self.models) == 0:
            raise ValueError("a delay batch needs at least one model.")
        object.__setattr__(self, "models", tuple(self.models))

    def evaluate(self, t):
        return np.stack([np.asarray(m.evaluate(t), dtype=float) for m in self.models], axis=-1)

    @property
    def h(self) -> float:
        return max(m.h for m in self.models)

    @property
    def b(self) -> float:
        return max(m.b for m in self.models)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "models": [m.to_dict() for m in self.models], "h": self.h, "b": self.b}
