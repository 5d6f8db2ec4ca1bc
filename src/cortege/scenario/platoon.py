"""The platoon sections: [formation] (the desired offsets dⁱ(t), possibly a shape or a
switching schedule) and [string_stability] (the long-chain amplification check).

[followers], the followers' design, is in :mod:`cortege.scenario.design`.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from ..signals.formation import (
    SHAPES,
    BodyFrameOffsets,
    ConstantOffsets,
    TransitionOffsets,
    predecessor_offsets,
    wedge,
)
from ..signals.references import BodyFrameUnavailable
from ..signals.switching import SwitchedOffsets, average_dwell_schedule, dwell_schedule
from .numbers import Finite, Integer, Number, Pair, Positive, _Model


class ShapeSpec(_Model):
    """A formation shape given as positions relative to the leader (see cortege.signals.formation)."""

    shape: Literal["column", "line_abreast", "wedge"]
    spacing: Positive
    heading: Finite = 0.0
    half_angle: Annotated[Number, Field(gt=0, lt=math.pi / 2)] = math.pi / 6

    def relative(self, n_robots: int) -> np.ndarray:
        if self.shape == "wedge":
            return wedge(n_robots, self.spacing, self.heading, self.half_angle)
        return SHAPES[self.shape](n_robots, self.spacing, self.heading)


class FormationSpec(_Model):
    """Desired offsets dⁱ(t): constant (``start`` only) or ``start → end`` at ``rate`` λ.

    ``frame = "predecessor"``: rows are dⁱ = pᵢ − pᵢ₋₁ (the thesis's form);
    ``frame = "leader"``: rows are positions of robots 2..n relative to the leader.
    A shape table replaces the rows (``start = {shape = "column", spacing = 1.0}``).

    ``axes = "world"``: rows (and a shape's ``heading``) are along the world's x and y (the
    thesis's form); ``axes = "reference"``: along the reference's body axes (x along its velocity,
    y to its left), so the formation turns with it, ``d(t) = R(ψ_r(t)) d_b(t)``
    (:class:`cortege.signals.formation.BodyFrameOffsets`; not with switching ``targets``).
    (``frame`` already says which robot a row is measured from, hence a key of its own.)
    """

    frame: Literal["predecessor", "leader"] = "predecessor"
    axes: Literal["world", "reference"] = "world"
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

    @field_validator("frame", mode="before")
    @classmethod
    def _frame_is_not_axes(cls, value):
        if value in ("world", "reference", "body"):
            raise ValueError(f"`frame` says which robot a row is measured from (\"predecessor\" or \"leader\"); for "
                             f"offsets along the {'world' if value == 'world' else 'reference'}'s axes write "
                             f"axes = \"{'world' if value == 'world' else 'reference'}\"")
        return value

    @model_validator(mode="after")
    def _rate(self):
        if self.targets is not None:
            if self.axes == "reference":
                raise ValueError("axes = \"reference\" cannot turn switching `targets` with the reference: "
                                 "ḋ jumps at every switch, and the follower's velocity error with it; use one change "
                                 "(`end` and `rate`) or constant offsets, or keep axes = \"world\"")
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
        if self.dwell is not None:
            return dwell_schedule(t_end, self.dwell, len(self.targets))
        if self.times is not None:
            return np.asarray(self.times, dtype=float), tuple(self.order)
        return average_dwell_schedule(t_end, self.average_dwell, self.chatter, len(self.targets), seed=self.seed)

    def _predecessor(self, rows, n_followers: int) -> np.ndarray:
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

    def build(self, n_followers: int, t_end: float | None = None, reference=None, reference_kind: str = ""):
        """The offsets object; ``reference`` (the built [reference], of ``reference_kind``, named in a
        refusal) is needed with ``axes = "reference"``."""
        start = self._predecessor(self.start, n_followers)
        if self.targets is not None:
            targets = np.stack([self._predecessor(t, n_followers) for t in self.targets])
            times, order = self.schedule(t_end if t_end is not None else 1e4)
            return SwitchedOffsets(start, targets, times, order, self.rate)
        if self.end is None:
            offsets = ConstantOffsets(start)
        else:
            offsets = TransitionOffsets(start, self._predecessor(self.end, n_followers), self.rate)
        if self.axes == "world":
            return offsets
        if reference is None:
            raise ValueError("formation.axes = \"reference\" needs the reference to turn with; pass `reference`")
        try:
            return BodyFrameOffsets(offsets, reference)
        except BodyFrameUnavailable as exc:
            kind = f" (reference.kind = {reference_kind!r})" if reference_kind else ""
            raise ValueError(f"formation.axes = \"reference\"{kind}: {exc}; or keep axes = \"world\"") from None


class StringStabilitySpec(_Model):
    """Simulated amplification of a sinusoidal leader disturbance along a long chain."""

    robots: list[Annotated[Integer, Field(ge=3, le=5000)]] = [10, 50, 200]
    amplitude: Positive = 0.01
    frequency: Positive | Literal["peak"] = "peak"
    periods: Annotated[Number, Field(ge=2, le=200)] = 6.0
    dt: Positive | None = None
