"""Static obstacles of the safety filter: discs and half-planes in the plane of the robots.

Every robot is a disc of radius Dₛ/2 (Dₛ the filter's ``radius``, the smallest centre-to-centre
distance between two robots).  An obstacle is an agent that never moves and never brakes
(Wang, Ames & Egerstedt, IEEE T-RO 33(3), 2017, §V): its barrier is the pair barrier with a
static partner (:func:`cortege.safety.barriers.circle_barrier`,
:func:`cortege.safety.barriers.wall_barrier`).

- :class:`Circle` ``(center c, radius R)``: the robot's disc stays outside, ‖p − c‖ ≥ R + Dₛ/2.
- :class:`Wall` ``(point q, normal m)``: the half-plane ``mᵀ(x − q) < 0`` is forbidden; ``m``
  points into the free side and the robot's disc stays in it, mᵀ(p − q) ≥ Dₛ/2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..checks import finite_array, finite_number


def _point(value, name: str, kind: str, meaning: str) -> tuple[float, float]:
    try:
        x = finite_array(value, name, None, shape=(2,))
    except ValueError:
        raise ValueError(f"{kind} `{name}` must be two finite numbers (x, y), {meaning}; got {value!r}.") from None
    return float(x[0]), float(x[1])


@dataclass(frozen=True)
class Circle:
    """A disc obstacle: centre ``center = (x, y)`` [m], radius ``radius`` > 0 [m].

    Stored as a tuple of floats, so the obstacle is hashable and compares by value."""

    center: tuple[float, float]
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point(self.center, "center", "circle", "the disc's centre [m]"))
        try:
            radius = finite_number(self.radius, "radius")
        except ValueError:
            raise ValueError(f"circle `radius` must be a finite number > 0 [m] (a point obstacle is a small "
                             f"disc; the robots' own size is the filter's `radius`); got {self.radius!r}.") from None
        object.__setattr__(self, "radius", radius)

    def distance(self, positions: np.ndarray, robot_radius: float) -> np.ndarray:
        """``‖p − c‖ − R − robot_radius``: the gap between a robot's disc and the circle,
        shape (...,) for positions (..., 2); negative when they overlap."""
        d = np.asarray(positions, dtype=float) - np.asarray(self.center)
        return np.hypot(d[..., 0], d[..., 1]) - self.radius - robot_radius

    def to_dict(self) -> dict:
        return {"kind": "circle", "center": list(self.center), "radius": self.radius}


@dataclass(frozen=True)
class Wall:
    """A half-plane obstacle through ``point = q`` [m] whose ``normal`` m points into the free side.

    The normal is normalised at construction (a zero normal is refused), so ``mᵀ(p − q)`` is the
    signed distance of p from the wall's line, positive on the free side."""

    point: tuple[float, float]
    normal: tuple[float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _point(self.point, "point", "wall", "a point of the wall's line [m]"))
        m = _point(self.normal, "normal", "wall", "pointing into the free side")
        length = math.hypot(*m)
        if not length > 0.0:
            raise ValueError("wall `normal` must be a non-zero vector pointing into the free side "
                             f"(e.g. (0, 1) for a floor at y = point[1]); got {list(m)}.")
        object.__setattr__(self, "normal", (m[0] / length, m[1] / length))

    def distance(self, positions: np.ndarray, robot_radius: float) -> np.ndarray:
        """``mᵀ(p − q) − robot_radius``: the gap between a robot's disc and the wall, shape (...,)
        for positions (..., 2); negative when the disc crosses the wall's line."""
        d = np.asarray(positions, dtype=float) - np.asarray(self.point)
        return d[..., 0] * self.normal[0] + d[..., 1] * self.normal[1] - robot_radius

    def to_dict(self) -> dict:
        return {"kind": "wall", "point": list(self.point), "normal": list(self.normal)}


Obstacle = Circle | Wall


def check_obstacles(obstacles, name: str = "obstacles") -> tuple[Obstacle, ...]:
    """``tuple(obstacles)``, or a ValueError naming the field when an item is not a Circle or Wall."""
    try:
        items = tuple(obstacles)
    except TypeError:
        raise ValueError(f"`{name}` must be a sequence of Circle and Wall; got {obstacles!r}.") from None
    for k, item in enumerate(items):
        if not isinstance(item, (Circle, Wall)):
            raise ValueError(f"`{name}`[{k}] must be a Circle(center, radius) or a Wall(point, normal) "
                             f"from cortege.safety; got {item!r}.")
    return items


class ObstacleArrays(NamedTuple):
    """The obstacles as arrays: circles ``centers`` (C, 2), ``radii`` (C,); walls ``points`` (W, 2),
    ``normals`` (W, 2) (unit)."""

    centers: np.ndarray
    radii: np.ndarray
    points: np.ndarray
    normals: np.ndarray


def pack(obstacles) -> ObstacleArrays:
    """Stack the circles and the walls of ``obstacles`` into arrays (:class:`ObstacleArrays`)."""
    circles = [o for o in obstacles if isinstance(o, Circle)]
    walls = [o for o in obstacles if isinstance(o, Wall)]
    return ObstacleArrays(
        np.array([c.center for c in circles], dtype=float).reshape(-1, 2),
        np.array([c.radius for c in circles], dtype=float),
        np.array([w.point for w in walls], dtype=float).reshape(-1, 2),
        np.array([w.normal for w in walls], dtype=float).reshape(-1, 2),
    )


def circle_gaps(positions: np.ndarray, arrays: ObstacleArrays, robot_radius: float) -> np.ndarray:
    """``‖p − c‖ − R − robot_radius`` for every robot and circle, shape (..., n, C)."""
    d = positions[..., None, :] - arrays.centers
    return np.hypot(d[..., 0], d[..., 1]) - arrays.radii - robot_radius


def wall_gaps(positions: np.ndarray, arrays: ObstacleArrays, robot_radius: float) -> np.ndarray:
    """``mᵀ(p − q) − robot_radius`` for every robot and wall, shape (..., n, W)."""
    d = positions[..., None, :] - arrays.points
    return np.sum(d * arrays.normals, axis=-1) - robot_radius


def clearance(positions, obstacles, robot_radius: float) -> np.ndarray:
    """The smallest gap between each robot's disc and any obstacle, shape (..., n).

    ``positions`` (..., n, 2) [m]; ``robot_radius`` is the radius of one robot's disc, Dₛ/2 for a
    filter of ``radius`` Dₛ.  Circle: ``‖p − c‖ − R − robot_radius``; wall:
    ``mᵀ(p − q) − robot_radius``; negative when the disc overlaps the obstacle, +inf with no
    obstacles."""
    p = np.asarray(positions, dtype=float)
    r = finite_number(robot_radius, "robot_radius", minimum=0.0, strict=False)
    arrays = pack(check_obstacles(obstacles))
    out = np.full(p.shape[:-1], np.inf)
    if len(arrays.radii):
        out = np.minimum(out, np.min(circle_gaps(p, arrays, r), axis=-1))
    if len(arrays.points):
        out = np.minimum(out, np.min(wall_gaps(p, arrays, r), axis=-1))
    return out
