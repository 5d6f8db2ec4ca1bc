"""The formation seen from the leader: every robot's position relative to robot 1, turned into
the heading frame of the reference (or of the leader), beside the target shape the desired
offsets define.  Pure numpy over a run's dataset; :func:`cortege.plots.formation_frame` draws it.

In a platoon (thesis §3.2) follower i keeps ``pᵢ − pᵢ₋₁ → dⁱ(t)`` (3.4), so the target position
of robot i relative to the leader is the chain ``qᵢ*(t) = Σ_{j=2..i} dʲ(t)`` (the dataset's
``dx, dy`` are each robot's offset to its predecessor, 0 for the leader).  Under a constant
time headway (``pᵢ − pᵢ₋₁ − dᵢ + h vᵢ → 0``, :func:`cortege.control.headway_error`) the gap
grows with the follower's velocity vᵢ and the target is ``Σ (dʲ − h vʲ)``
(:func:`formation_targets` with ``headway``).

The frame: x along the heading ψ, y to its left, ``q = R(−ψ)(p − p₁)``.  The same rotation
is applied to the target, so the distance between a robot and its target is the same in every
frame: under constant spacing it is ``‖Σ_{j=2..i} e_pʲ‖``, the chained position errors (3.4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr

#: below this fraction of its largest speed the reference's heading is not defined by its velocity,
#: and the leader's heading θ₁ is used at that sample
STOPPED_FRACTION = 1e-6


def formation_targets(ds: xr.Dataset, member: int = 0, headway: float = 0.0) -> np.ndarray:
    """Target positions of every robot relative to the leader, in the world frame.

    ``qᵢ*(t) = Σ_{j≤i} (dʲ(t) − h vʲ(t))`` (dʲ of the leader is 0), vʲ the planar velocity
    ``vⱼ(cos θⱼ, sin θⱼ)`` of batch member ``member``; ``headway`` h = 0 for constant spacing.
    Returns shape (time, robot, 2); raises ValueError for a dataset without offsets."""
    if "dx" not in ds or "dy" not in ds:
        raise ValueError("the dataset has no desired offsets `dx`, `dy` (a platoon's run.nc has them): a formation "
                         "target needs a platoon run")
    if not headway >= 0.0:
        raise ValueError(f"`headway` must be ≥ 0 s; got {headway!r}")
    d = np.stack((ds["dx"].values, ds["dy"].values), axis=-1).astype(float)  # (T, n, 2)
    if headway > 0.0:
        th = ds["theta"].isel(batch=member).values
        v = ds["v"].isel(batch=member).values
        vel = np.stack((v * np.cos(th), v * np.sin(th)), axis=-1)
        vel[:, 0] = 0.0  # the leader keeps no gap
        d = d - headway * vel
    return np.cumsum(d, axis=1)


def frame_heading(ds: xr.Dataset, member: int = 0, frame: str = "reference") -> np.ndarray:
    """ψ(t), shape (time,): the reference's heading atan2(ẏ_r, ẋ_r) from its recorded path
    (second-order differences, ``numpy.gradient``), or the leader's heading θ₁ (``frame = "leader"``,
    also at samples where the reference is stopped and for a team with one reference per robot)."""
    if frame not in ("reference", "leader"):
        raise ValueError(f"`frame` must be 'reference' or 'leader'; got {frame!r}")
    psi = np.asarray(ds["theta"].isel(batch=member, robot=0).values, dtype=float)
    ref = frame == "reference" and "x_ref" in ds and ds["x_ref"].dims == ("time",) and ds.sizes["time"] > 2
    if not ref:
        return psi
    t = ds["time"].values
    vx, vy = (np.gradient(ds[n].values, t, edge_order=2) for n in ("x_ref", "y_ref"))
    speed = np.hypot(vx, vy)
    moving = speed > STOPPED_FRACTION * speed.max() if speed.max() > 0 else np.zeros(speed.shape, bool)
    return np.where(moving, np.arctan2(vy, vx), psi)


@dataclass(frozen=True)
class FormationView:
    """Robots and their targets relative to the leader in the heading frame, over a window.

    time : (T,) the window's times; heading : (T,) ψ; actual, target : (T, robot, 2), x along
    ψ and y to its left (robot 1, the leader, is at the origin of both); robots : (robot,) the
    dataset's robot numbers."""

    time: np.ndarray
    heading: np.ndarray
    actual: np.ndarray
    target: np.ndarray
    robots: np.ndarray
    frame: str = "reference"

    def deviation(self) -> np.ndarray:
        """‖qᵢ − qᵢ*‖, shape (T, robot): each robot's distance from its place in the target shape."""
        return np.linalg.norm(self.actual - self.target, axis=-1)

    def to_dict(self) -> dict:
        dev = self.deviation()
        return {"frame": self.frame, "window_s": [float(self.time[0]), float(self.time[-1])],
                "robots": self.robots.tolist(), "max_deviation_m": dev.max(axis=0).tolist(),
                "final_deviation_m": dev[-1].tolist()}


def _rotate(v: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """R(−ψ) v for v of shape (T, n, 2), ψ of shape (T,)."""
    c, s = np.cos(psi)[:, None], np.sin(psi)[:, None]
    return np.stack((c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]), axis=-1)


def formation_view(ds: xr.Dataset, member: int = 0, target: np.ndarray | None = None, window: float = 0.5,
                   frame: str = "reference") -> FormationView:
    """The formation of batch member ``member`` over the last ``window`` of the run (0 < window ≤ 1;
    0.5: the second half) in the heading frame of :func:`frame_heading`.

    target : shape (time, robot, 2), target positions relative to the leader in the world frame
        (default :func:`formation_targets` with constant spacing)."""
    if ds.sizes.get("robot", 0) < 2:
        raise ValueError("a formation view needs at least two robots; this run has "
                         f"{ds.sizes.get('robot', 0)}")
    if not 0.0 < window <= 1.0:
        raise ValueError(f"`window` is the fraction of the run shown, 0 < window ≤ 1; got {window!r}")
    if not 0 <= member < ds.sizes["batch"]:
        raise ValueError(f"`member` must be in 0..{ds.sizes['batch'] - 1}; got {member!r}")
    t = ds["time"].values
    target = formation_targets(ds, member) if target is None else np.asarray(target, dtype=float)
    if target.shape != (t.size, ds.sizes["robot"], 2):
        raise ValueError(f"`target` must have shape (time, robot, 2) = {(t.size, ds.sizes['robot'], 2)}; "
                         f"got {target.shape}")
    keep = t >= t[0] + (1.0 - window) * (t[-1] - t[0]) - 1e-12 * max(1.0, abs(t[-1]))
    p = np.stack((ds["x"].isel(batch=member).values, ds["y"].isel(batch=member).values), axis=-1)[keep]
    psi = frame_heading(ds, member, frame)[keep]
    return FormationView(t[keep], psi, _rotate(p - p[:, :1], psi), _rotate(target[keep], psi),
                         np.asarray(ds["robot"].values).astype(int), frame)
