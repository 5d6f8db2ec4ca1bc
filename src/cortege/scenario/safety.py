"""[safety] and [[obstacles]]: the safety filter between the laws and the robots.

``[safety] radius = Dₛ`` is the minimum centre-to-centre distance between robots (each robot a
disc of radius Dₛ/2); ``[[obstacles]]`` are circles (``center``, ``radius``: a robot's centre
keeps at least ``radius + Dₛ/2`` from the obstacle's centre) and walls (half-planes through
``point`` with ``normal`` pointing into the free side: a robot's centre keeps Dₛ/2 from the
boundary line).  ``build`` returns :class:`cortege.safety.SafetyFilter`; the mathematics is
there (Wang, Ames & Egerstedt 2017).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, Union

from pydantic import Field, model_validator

from .numbers import Number, Pair, Positive, _Model


class SafetySpec(_Model):
    """The filter: Dₛ (``radius``), the braking acceleration aᵢ each robot counts on
    (``acceleration``; default the saturation's ``u_max``), γ (``gain``) of ḣ ≥ −γh, the solving
    ``mode``, the neighbour ``cutoff`` (default: grown by the filter from the speeds it sees,
    :class:`cortege.safety.SafetyFilter`), the deadlock ``bias`` (0: off), whether the run is repeated without
    the filter for comparison (``compare``) and the ``margin`` the filter adds to Dₛ."""

    radius: Positive
    acceleration: Positive | None = None
    gain: Positive = 1.0
    mode: Literal["centralised", "decentralised"] = "centralised"
    cutoff: Positive | None = None
    bias: Annotated[Number, Field(ge=0, le=1, allow_inf_nan=False)] = 0.05
    compare: bool = True
    margin: Annotated[Number, Field(ge=0, allow_inf_nan=False)] | None = None

    @property
    def filter_radius(self) -> float:
        """The distance the filter keeps: Dₛ + ``margin`` (default 1 % of Dₛ).  The barrier keeps
        its set invariant in continuous time; the fixed-step RK4 run crosses the boundary by its
        integration error (about 1e-5 m at dt = 0.01 s in the swap scenarios), which the margin
        absorbs — separation is always measured against Dₛ itself."""
        return self.radius + (0.01 * self.radius if self.margin is None else self.margin)

    @model_validator(mode="after")
    def _cutoff(self):
        if self.cutoff is not None and self.cutoff <= self.radius:
            raise ValueError(f"cutoff ({self.cutoff:g} m) must exceed radius ({self.radius:g} m): pairs closer than the "
                             "cutoff are the only ones the filter sees")
        return self


class CircleObstacle(_Model):
    kind: Literal["circle"]
    center: Pair
    radius: Positive

    def build(self):
        from ..safety import Circle

        return Circle(self.center, self.radius)


class WallObstacle(_Model):
    """The half-plane ``normalᵀ(p − point) ≥ 0`` is free; the wall is its boundary line."""

    kind: Literal["wall"]
    point: Pair
    normal: Pair

    @model_validator(mode="after")
    def _normal(self):
        if math.hypot(*self.normal) == 0.0:
            raise ValueError("normal must be a nonzero vector pointing into the free side, e.g. [0, 1]")
        return self

    def build(self):
        from ..safety import Wall

        return Wall(self.point, self.normal)


ObstacleSpec = Annotated[Union[CircleObstacle, WallObstacle], Field(discriminator="kind")]
_OBSTACLE_KINDS = {"circle": CircleObstacle, "wall": WallObstacle}
