"""What a run looks like frame by frame: where to read it (a run's result, its Dataset, its folder),
which samples a frame needs, and the positions, headings and markers at the frames' times —
pure numpy over the recorded arrays, for :mod:`cortege.animation` to draw.

Frame k of an animation at ``fps`` frames per second and ``speed`` simulated seconds per second
shows time ``t₀ + k·speed/fps`` (:func:`frame_times`), linearly interpolated between the two
recorded samples around it, headings along the shorter arc (:func:`bracket`, :func:`interpolate`);
:func:`sample_frames` reads only those samples (and a thinned reference path), so a run folder's
``run.nc`` is never loaded whole.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from .analysis.verdict import status_of
from .errors import CortegeError

#: points of each static reference path at most
REFERENCE_POINTS = 3000


class AnimationError(CortegeError, ValueError):
    """An animation's argument or source is not usable; the message names it and the fix."""


def check_member(member, batch: int, name: str = "member") -> int:
    """``member`` as an int in [0, ``batch``); :class:`AnimationError` naming ``name`` otherwise."""
    if isinstance(member, bool) or not isinstance(member, (int, np.integer)) or not 0 <= member < batch:
        which = "0" if batch == 1 else f"0..{batch - 1}"
        raise AnimationError(f"`{name}` = {member!r}, but the run has {batch} batch member{'s' if batch > 1 else ''} "
                             f"({which})")
    return int(member)


def find_run_file(source, name: str = "source") -> Path:
    """The ``run.nc`` of a run folder (or ``source`` itself when it is a ``.nc`` file);
    :class:`AnimationError` naming ``name`` and the fix when there is none."""
    p = Path(source)
    nc = p if p.suffix == ".nc" and p.is_file() else p / "run.nc"
    if not nc.is_file():
        what = "does not exist" if not p.exists() else ("is not a run folder" if not p.is_dir() else "has no run.nc")
        raise AnimationError(f"`{name}` {p} {what}; write a run folder with `cortege run SCENARIO --out {p}`")
    return nc


@dataclass(frozen=True)
class Scene:
    """A run as an animation sees it.

    dataset       : the run's Dataset (``time × batch × robot``; lazily read from a file);
    name          : the scenario's name; headline : the verdict's headline (None if unknown);
    status        : the verdict's :attr:`~cortege.analysis.verdict.Verdict.status`, ok/warn/fail (None if unknown);
    obstacles     : :class:`cortege.safety.Circle` / :class:`cortege.safety.Wall` items;
    safety_radius : Dₛ [m] of the safety filter (None without one); notes : what could not be shown.
    """

    dataset: xr.Dataset
    name: str
    headline: str | None
    status: str | None
    obstacles: tuple = ()
    safety_radius: float | None = None
    notes: tuple[str, ...] = field(default=())


def _obstacles_from(items) -> tuple:
    from .safety import Circle, Wall

    built = []
    for d in items:
        if d.get("kind") == "circle":
            built.append(Circle(tuple(d["center"]), float(d["radius"])))
        elif d.get("kind") == "wall":
            built.append(Wall(tuple(d["point"]), tuple(d["normal"])))
    return tuple(built)


def _recorded_safety(attrs: dict, summary: dict | None = None) -> tuple[tuple, float | None, tuple[str, ...]]:
    """``(obstacles, Dₛ, notes)`` of a recorded run, from the first source that has them:

    1. the scenario the run recorded (``scenario_toml``, a global attribute of ``run.nc``), exact;
    2. a run folder's ``summary.json``: ``safety.radius``, and ``safety.obstacles`` if listed;
    3. a run that measured an obstacle clearance but lists no obstacles (a ``run.nc`` from before
       ``scenario_toml``): those of the shipped scenario of the same name, description and Dₛ, with
       a note; failing that, none, with a note."""
    notes: tuple[str, ...] = ()
    text = attrs.get("scenario_toml")
    if isinstance(text, str) and text.strip():
        from .scenario import load_scenario

        try:
            sc = load_scenario(text if "\n" in text else text + "\n")
        except (CortegeError, ValueError) as exc:
            notes += (f"the run's recorded scenario does not load here ({exc}); its obstacles are not drawn",)
        else:
            return tuple(o.build() for o in sc.obstacles), (sc.safety.radius if sc.safety else None), notes
    safety = (summary or {}).get("safety") or {}
    radius = safety.get("radius")
    if safety.get("obstacles") is not None:
        return _obstacles_from(safety["obstacles"]), radius, notes
    if safety.get("min_obstacle_clearance_m") is None:
        return (), radius, notes
    from .scenario import load_scenario, shipped_path

    name = str(summary.get("scenario", ""))
    shipped = shipped_path(name) if name else None
    if shipped is not None and shipped.is_file():
        sc = load_scenario(shipped)
        if (sc.description == summary.get("description") and sc.safety is not None
                and sc.safety.radius == radius and sc.obstacles):
            return (tuple(o.build() for o in sc.obstacles), radius,
                    notes + (f"obstacles drawn from the shipped scenario {name!r} (the run recorded none)",))
    return (), radius, notes + ("the run had obstacles, but neither run.nc nor summary.json lists them: none drawn",)


def _older_status(verdict: dict) -> str | None:
    """:attr:`Verdict.status` of a summary.json written before it was recorded, from the fields
    it is made of (None without a verdict)."""
    if "certified" not in verdict:
        return None
    return status_of(verdict["certified"], verdict.get("bounds_hold"), bool(verdict.get("alarms")),
                     bool(verdict.get("bounds")), verdict.get("bounds_applicable", True))


@contextmanager
def open_scene(source, headline: str | None = None, obstacles=None, safety_radius: float | None = None):
    """The :class:`Scene` of ``source`` (closed on exit when read from a file).

    source : a run's result (:class:`cortege.runs.protocol.RunResult`: its ``dataset``,
             ``verdict`` and ``scenario``); an ``xarray.Dataset`` as ``cortege run`` records it (no
             verdict; the obstacles and Dₛ from its ``scenario_toml``); or a run folder written by
             ``cortege run`` (``run.nc`` opened lazily, the verdict from ``summary.json``; a path
             to its ``run.nc`` does too).
    headline, obstacles, safety_radius : override what the source says.
    """
    notes: tuple[str, ...] = ()
    handle = None
    if isinstance(source, xr.Dataset):
        ds, name, head, status = source, str(source.attrs.get("scenario", "run")), None, None
        obs, radius, notes = _recorded_safety(ds.attrs)
    elif hasattr(source, "dataset") and hasattr(source, "verdict") and hasattr(source, "scenario"):
        sc, v = source.scenario, source.verdict
        ds, name, head = source.dataset, sc.name, v.headline()
        status = v.status
        obs = tuple(o.build() for o in sc.obstacles)
        radius = sc.safety.radius if sc.safety is not None else None
    elif isinstance(source, (str, Path)):
        nc = find_run_file(source)
        folder = nc.parent
        summary = {}
        if (folder / "summary.json").is_file():
            import json

            summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
        else:
            notes += (f"{folder} has no summary.json (an interrupted run?): no verdict shown",)
        handle = ds = xr.open_dataset(nc, decode_times=False, decode_timedelta=False)
        verdict = summary.get("verdict") or {}
        name = str(summary.get("scenario") or ds.attrs.get("scenario", folder.name))
        head = verdict.get("headline")
        status = verdict.get("status") or _older_status(verdict)
        obs, radius, more = _recorded_safety(ds.attrs, summary)
        notes += more
    else:
        raise AnimationError(f"animate takes a run's result (cortege.run(...)), an xarray.Dataset or a run folder; "
                             f"got {type(source).__name__}")
    try:
        for var in ("x", "y", "theta"):
            if var not in ds.variables:
                raise AnimationError(f"the run's dataset has no `{var}`; animate needs x, y, theta over time × batch × "
                                     "robot, as cortege run writes them to run.nc")
        yield Scene(ds, name, head if headline is None else headline, status,
                    obs if obstacles is None else tuple(obstacles),
                    radius if safety_radius is None else float(safety_radius), notes)
    finally:
        if handle is not None:
            handle.close()


def frame_times(t: np.ndarray, fps: float, speed: float) -> np.ndarray:
    """The simulated times of the frames: ``t[0] + k·speed/fps`` for k = 0, 1, … up to ``t[-1]``
    (shape (K,)); ``t`` the recorded times, ascending."""
    step = speed / fps
    count = int(math.floor((t[-1] - t[0]) / step * (1 + 1e-12))) + 1
    return t[0] + step * np.arange(count)


def bracket(t: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each of ``times`` (K,) the sample index i with t[i] ≤ time ≤ t[i+1] (clipped to
    [0, T − 2]) and the weight w ∈ [0, 1] of t[i+1]: value ≈ (1 − w)·v[i] + w·v[i+1]."""
    if t.size == 1:
        return np.zeros(times.size, dtype=np.int64), np.zeros(times.size)
    i = np.clip(np.searchsorted(t, times, side="right") - 1, 0, t.size - 2)
    w = np.clip((times - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
    return i, w


def interpolate(a: np.ndarray, b: np.ndarray, w: np.ndarray, angle: bool = False) -> np.ndarray:
    """``a + w·(b − a)`` row by row (w (K,), a and b (K, ...)); with ``angle`` along the shorter
    arc, the result wrapped to (−π, π]."""
    w = w.reshape((-1,) + (1,) * (a.ndim - 1))
    if not angle:
        return a + w * (b - a)
    d = np.angle(np.exp(1j * (b - a)))  # b − a wrapped to (−π, π]
    return np.angle(np.exp(1j * (a + w * d)))


def _load(ds: xr.Dataset, name: str, member: int, index: np.ndarray) -> np.ndarray:
    """``ds[name]`` at the time samples ``index`` (sorted, unique) of batch member ``member``: (len, ...)."""
    var = ds[name]
    if "batch" in var.dims:
        var = var.isel(batch=member)
    return np.asarray(var.isel(time=index).values, dtype=float)


@dataclass(frozen=True)
class Frames:
    """The interpolated samples of every frame: ``times`` (K,); ``x, y, theta`` (K, n);
    ``x_ref, y_ref`` (K,) or (K, n) for a team, or None; the static reference ``path`` (P, 2) or
    (n, P, 2) for a team, or None; ``chain``: a platoon (robot i follows i − 1)."""

    times: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    x_ref: np.ndarray | None
    y_ref: np.ndarray | None
    path: np.ndarray | None
    chain: bool


def sample_frames(ds: xr.Dataset, times: np.ndarray, member: int) -> Frames:
    """Read the samples around each frame time of batch member ``member`` and interpolate them
    (:func:`bracket`, :func:`interpolate`); only those samples and a thinned reference path are
    read from ``ds``."""
    t = np.asarray(ds["time"].values, dtype=float)
    i, w = bracket(t, times)
    need = np.unique(np.concatenate((i, np.minimum(i + 1, t.size - 1))))
    lo, hi = np.searchsorted(need, i), np.searchsorted(need, np.minimum(i + 1, t.size - 1))

    def at(name, angle=False):
        v = _load(ds, name, member, need)
        return interpolate(v[lo], v[hi], w, angle)

    x, y, theta = at("x"), at("y"), at("theta", angle=True)
    x_ref = y_ref = path = None
    if "x_ref" in ds.variables and "y_ref" in ds.variables:
        x_ref, y_ref = at("x_ref"), at("y_ref")
        step = max(1, -(-t.size // REFERENCE_POINTS))
        idx = np.unique(np.append(np.arange(0, t.size, step), t.size - 1))
        path = np.stack((_load(ds, "x_ref", member, idx), _load(ds, "y_ref", member, idx)), axis=-1)
        if path.ndim == 3:  # a team: (P, n, 2) → (n, P, 2)
            path = path.transpose(1, 0, 2)
    return Frames(times, x, y, theta, x_ref, y_ref, path, chain="dx" in ds.variables)


def triangles(x: np.ndarray, y: np.ndarray, theta: np.ndarray, length: float) -> np.ndarray:
    """Vertices (n, 3, 2) of isosceles triangles of ``length`` [m] centred on (x, y) and pointing
    along θ: the robots' markers."""
    tip = np.array([[0.6, 0.0], [-0.4, 0.3], [-0.4, -0.3]]) * length  # apex ahead, base behind
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    vx = x[:, None] + c * tip[:, 0] - s * tip[:, 1]
    vy = y[:, None] + s * tip[:, 0] + c * tip[:, 1]
    return np.stack((vx, vy), axis=-1)


def trail_segments(x: np.ndarray, y: np.ndarray, k: int, stride: int, points: int, bands: int) -> np.ndarray:
    """The trail of frame k as ``bands`` polylines per robot, shape (n·bands, points/bands + 1, 2),
    robot-major and newest band first: through frames k, k − s, k − 2s, … (s = ``stride``, clipped
    at frame 0, where a band shrinks to a point); ``points`` is a multiple of ``bands``."""
    per = points // bands
    idx = np.maximum(k - stride * np.arange(points + 1), 0)  # newest first
    p = np.stack((x[idx], y[idx]), axis=-1)  # (points + 1, n, 2)
    starts = per * np.arange(bands)
    rows = starts[:, None] + np.arange(per + 1)[None, :]  # (bands, per + 1): consecutive bands share a point
    return p[rows].transpose(2, 0, 1, 3).reshape(-1, per + 1, 2)


__all__ = ["AnimationError", "Frames", "REFERENCE_POINTS", "Scene", "bracket", "check_member", "find_run_file",
           "frame_times", "interpolate", "open_scene", "sample_frames", "trail_segments", "triangles"]
