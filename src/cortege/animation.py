"""Animations of a run: the robots moving, as a GIF or an MP4, from a run's result, its dataset or
its folder.

:func:`animate` draws each robot as a triangle pointing along its heading θ with a fading trail,
the reference path (the leader's, or each robot's in a team), the formation links of a platoon
(robot i to its predecessor i − 1, the pairs the laws (3.8)/(4.10) couple), the safety discs of
radius Dₛ/2 and the obstacles of a safety filter (as :func:`cortege.plots.safety_paths` does), a
time stamp and the run's verdict headline (:meth:`cortege.analysis.verdict.Verdict.headline`).
:func:`still` draws one such frame as a PNG.

Frames are drawn on one matplotlib Agg canvas by blitting: the static layer (title, legend, axes,
references, obstacles) is rendered once and restored for every frame, and only the moving
artists' data are updated and drawn (with ``follow=True`` the view moves: the scenery and a grid
are redrawn per frame, still without matplotlib's tick machinery).  Frame k shows time
``t₀ + k·speed/fps``, interpolated between the recorded samples around it, and only those
samples are read (:mod:`cortege.frames`).  Writers: :mod:`cortege.video`.
"""

from __future__ import annotations

import math
import textwrap
import time as _time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from . import video
from .plots import draw_obstacles
from .checks import finite_number
from .frames import (AnimationError, Frames, Scene, check_member, find_run_file, frame_times, open_scene,
                     sample_frames, trail_segments, triangles)
from .io import check_output_folder, write_atomic
from .report_html import STATUS_COLOURS

#: suffix → format
FORMATS = {".gif": "gif", ".mp4": "mp4"}
#: default frame size in pixels (multiples of 16, as an MP4 needs) and its resolution
SIZE = (768, 576)
DPI = 96
#: a default ``speed`` shows the whole run in at most this many seconds (in real time if shorter)
DEFAULT_DURATION = 20.0
#: no animation has more frames than this (raise ``speed`` or lower ``fps``)
MAX_FRAMES = 20_000
#: the highest frame rate of an MP4
MAX_MP4_FPS = 120.0
#: points of a trail per robot at most (a longer trail is drawn through every s-th frame), in bands of
#: fading opacity (one polyline per robot and band: matplotlib's cost is per polyline)
TRAIL_POINTS = 40
TRAIL_BANDS = 8
#: the headline's lines in the title at most (the whole of it is in summary.json)
HEADLINE_LINES = 3


@dataclass(frozen=True)
class Animation:
    """What :func:`animate` wrote.

    path, format : the file and ``"gif"`` or ``"mp4"``;
    frames, fps, speed : frame count, frames per second, simulated seconds per second shown;
    size : (width, height) in pixels; time_span : (first, last) frame's simulated time [s];
    member : the batch member shown; follow : whether the view followed the formation;
    render_seconds : wall time of drawing and encoding; notes : what the caller should know
    (e.g. obstacles the run folder did not list).
    """

    path: Path
    format: str
    frames: int
    fps: float
    speed: float
    size: tuple[int, int]
    time_span: tuple[float, float]
    member: int
    follow: bool
    render_seconds: float
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return {"path": str(self.path), "format": self.format, "frames": self.frames, "fps": self.fps,
                "speed": self.speed, "size": list(self.size), "time_span_s": list(self.time_span),
                "member": self.member, "follow": self.follow, "render_seconds": self.render_seconds,
                "notes": list(self.notes)}


# --------------------------------------------------------------------------- argument checks
# Each check names the argument as the caller calls it (``name``: the CLI passes its option).
def check_path(path, name: str = "path") -> tuple[Path, str]:
    """``(Path(path), format)`` for a ``.gif`` or ``.mp4`` file name; :class:`AnimationError`
    naming ``name`` otherwise."""
    p = Path(path)
    fmt = FORMATS.get(p.suffix.lower())
    if fmt is None:
        got = f"the suffix {p.suffix!r}" if p.suffix else "no suffix"
        raise AnimationError(f"`{name}` {p}: an animation is a .gif (Pillow) or an .mp4 (pip install "
                             f"'cortege[video]'); got {got}")
    if p.is_dir():
        raise AnimationError(f"`{name}` {p} is a folder; give a file name ending in .gif or .mp4")
    check_output_folder(p.parent, name=f"`{name}`")  # before any drawing: a folder that cannot be written
    return p, fmt


def check_fps(fps, fmt: str, name: str = "fps") -> float:
    """``fps`` as a float: for a GIF one of :data:`cortege.video.GIF_FPS` (its delays are whole
    hundredths of a second), for an MP4 in (0, :data:`MAX_MP4_FPS`]; :class:`AnimationError`
    naming ``name`` otherwise."""
    try:
        f = finite_number(fps, name)
    except ValueError as exc:
        raise AnimationError(f"{str(exc).rstrip('.')} (frames per second, e.g. 20)") from None
    if fmt == "gif" and f not in video.GIF_FPS:
        raise AnimationError(f"`{name}` = {f:g}: a GIF cannot play that exactly (its frame delays are whole hundredths "
                             f"of a second, and browsers slow delays under 20 ms to 100 ms); choose `{name}` in "
                             f"{', '.join(map(str, video.GIF_FPS))}, or write an .mp4")
    if fmt == "mp4" and f > MAX_MP4_FPS:
        raise AnimationError(f"`{name}` = {f:g}: an MP4 here plays at most {MAX_MP4_FPS:g} frames per second")
    return f


def check_speed(speed, name: str = "speed") -> float | None:
    """``speed`` (simulated seconds per second shown) as a float > 0, or None (the default)."""
    return _optional_positive(speed, name, "simulated seconds per second of animation, e.g. 2")


def check_window(window, name: str = "window", follow: bool = True, follow_name: str = "follow") -> float | None:
    """``window`` (the follow view's width [m]) as a float > 0, or None (the default); refused
    without ``follow`` (the whole-path view sizes itself, so it would be ignored)."""
    if window is not None and not follow:
        raise AnimationError(f"`{name}` sets the width of the view that follows the formation; give `{follow_name}` "
                             f"with it, or leave `{name}` out for the whole path")
    return _optional_positive(window, name, "the width of the view in metres")


def _check_size(size) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in size)
        ok = (w, h) == tuple(size) and w >= 320 and h >= 240 and w % video.MACRO_BLOCK == 0 and h % video.MACRO_BLOCK == 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise AnimationError(f"`size` must be (width, height) in whole pixels, each a multiple of {video.MACRO_BLOCK}, "
                             f"at least 320×240 (e.g. {SIZE}); got {size!r}")
    return w, h


def _optional_positive(value, name: str, unit: str) -> float | None:
    if value is None:
        return None
    try:
        return finite_number(value, name)
    except ValueError as exc:
        raise AnimationError(f"{str(exc).rstrip('.')} ({unit})") from None


def _check_trail(trail) -> float | None:
    if trail is None:
        return None
    try:
        return finite_number(trail, "trail", minimum=0.0, strict=False)
    except ValueError as exc:
        raise AnimationError(f"{str(exc).rstrip('.')} (simulated seconds of trail; 0 for none)") from None


def _view(frames: Frames, obstacles, pad: float) -> tuple[float, float, float, float]:
    xs = [frames.x.ravel(), frames.path[..., 0].ravel() if frames.path is not None else np.empty(0)]
    ys = [frames.y.ravel(), frames.path[..., 1].ravel() if frames.path is not None else np.empty(0)]
    for ob in obstacles:
        d = ob.to_dict()
        if d["kind"] == "circle":
            xs.append(np.array([d["center"][0] - d["radius"], d["center"][0] + d["radius"]]))
            ys.append(np.array([d["center"][1] - d["radius"], d["center"][1] + d["radius"]]))
    x, y = np.concatenate(xs), np.concatenate(ys)
    return (float(np.nanmin(x)) - pad, float(np.nanmax(x)) + pad, float(np.nanmin(y)) - pad, float(np.nanmax(y)) + pad)


def _equal_aspect(box, aspect: float) -> tuple[float, float, float, float]:
    """Grow ``box`` (x0, x1, y0, y1) about its centre so that height/width = ``aspect``."""
    x0, x1, y0, y1 = box
    w, h = max(x1 - x0, 1e-9), max(y1 - y0, 1e-9)
    if h / w < aspect:
        h = w * aspect
    else:
        w = h / aspect
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2


def _centres(frames: Frames) -> np.ndarray:
    """What ``follow`` keeps in the middle, (K, 2): the leader (robot 1) of a platoon or a single
    robot, the mean position of a team."""
    if frames.chain or frames.x.shape[1] == 1 or frames.x_ref is None or frames.x_ref.ndim == 1:
        return np.stack((frames.x[:, 0], frames.y[:, 0]), axis=-1)
    return np.stack((np.nanmean(frames.x, axis=1), np.nanmean(frames.y, axis=1)), axis=-1)


def _nearest_spacing(frames: Frames) -> float | None:
    n = frames.x.shape[1]
    if n < 2:
        return None
    p = np.stack((frames.x[0], frames.y[0]), axis=-1)
    d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
    d[np.arange(n), np.arange(n)] = np.inf
    near = d.min(axis=1)
    near = near[np.isfinite(near) & (near > 0)]
    return float(np.median(near)) if near.size else None


# --------------------------------------------------------------------------- drawing
def nice_step(span: float, target: int = 8) -> float:
    """A grid step of 1, 2, 2.5 or 5 × 10^k giving about ``target`` lines across ``span``."""
    raw = span / target
    base = 10.0 ** math.floor(math.log10(raw))
    return base * next(m for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * base >= raw)


def _tick_text(v: float) -> str:
    return f"{v:g}".replace("-", "\u2212")  # matplotlib's minus sign


class _Stage:
    """The figure, its static layer and the moving artists of one animation; :meth:`render`
    draws frame k and returns the canvas's RGBA buffer (valid until the next render).

    Without ``follow`` the static layer (title, legend, axes, ticks, grid, references, obstacles) is
    drawn once and restored for every frame.  With ``follow`` the view moves: the figure without
    the axes' contents is restored, and the scenery, a grid at a fixed step and its labels (a fixed
    pool of texts, not matplotlib's tick machinery, which costs ~50 ms a frame) are drawn per frame."""

    def __init__(self, scene: Scene, frames: Frames, size, follow: bool, window, trail: float, member: int,
                 step: float):
        self.frames, self.follow = frames, follow
        w_px, h_px = size
        fig = self.fig = Figure(figsize=(w_px / DPI, h_px / DPI), dpi=DPI)
        self.canvas = FigureCanvasAgg(fig)
        lines = self._title(fig, scene, member, w_px)
        handles = self._legend(scene, frames, scene.safety_radius)
        columns = len(handles) if w_px >= 640 else 3
        rows = -(-len(handles) // columns) if handles else 0
        legend_top = 1.0 - (18 + 11 * lines + 4) / h_px
        top = legend_top - (12 * rows + 4) / h_px
        left, bottom, right = 58 / w_px, 36 / h_px, 1.0 - 14 / w_px
        if handles:  # a row above the axes, in the static layer: it never hides a robot
            fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, legend_top), ncol=columns,
                       fontsize=6.5, frameon=False, borderpad=0.0, handlelength=1.6, columnspacing=1.2,
                       labelspacing=0.2, handletextpad=0.4)
        ax = self.ax = fig.add_axes((left, bottom, right - left, top - bottom))
        ax.tick_params(labelsize=7)
        ax.set_xlabel("x [m]", fontsize=8, labelpad=1)
        ax.set_ylabel("y [m]", fontsize=8, labelpad=1)
        aspect = (top - bottom) * h_px / ((right - left) * w_px)  # equal scales: metres per pixel alike

        n, radius = frames.x.shape[1], scene.safety_radius
        span = _view(frames, scene.obstacles, 0.0)
        width = max(span[1] - span[0], (span[3] - span[2]) / aspect, 1e-6)
        self.centres = _centres(frames)
        if follow:
            if window is None:  # what holds the whole formation around its centre at every frame
                reach = np.nanmax(np.abs(np.stack((frames.x, frames.y), axis=-1) - self.centres[:, None, :]), axis=(0, 1))
                margin = 2 * (radius or 0.0) + 0.1 * float(reach.max())
                window = max(2 * (float(reach[0]) + margin), 2 * (float(reach[1]) + margin) / aspect,
                             4 * (radius or 0.0), 1.0)
            self.half = (window / 2, window * aspect / 2)
            width = window
        metres_per_px = width / ((right - left) * w_px)
        if radius:  # the triangle inside the robot's disc of diameter Dₛ (its tip at 0.48 Dₛ from the centre)
            length = 0.8 * radius
        else:
            spacing = _nearest_spacing(frames)
            length = 0.035 * width if spacing is None else min(0.035 * width, 0.7 * spacing)
        self.length = max(length, 6 * metres_per_px)  # never smaller than 6 pixels
        if follow:
            self._look_at(0)
        else:
            x0, x1, y0, y1 = _equal_aspect(_view(frames, scene.obstacles, self.length + (radius or 0.0)), aspect)
            ax.set_xlim(x0, x1)
            ax.set_ylim(y0, y1)
            ax.grid(True, alpha=0.3)

        colours = self._colours(n, frames.chain)
        self.scenery = self._static(ax, scene, frames)
        self.moving = self._moving(ax, frames, colours, radius, trail, step)
        if follow:
            ax.set_xticks([])
            ax.set_yticks([])
            ax.xaxis.labelpad, ax.yaxis.labelpad = 12, 27  # room for the grid's own labels
            self.grid_step = nice_step(2 * self.half[0])
            cols = int(2 * self.half[0] / self.grid_step) + 2
            rows = int(2 * self.half[1] / self.grid_step) + 2
            self.grid = LineCollection(np.zeros((cols + rows, 2, 2)), colors="#b0b0b0", alpha=0.3, linewidths=0.8,
                                       animated=True, zorder=0.5)
            ax.add_collection(self.grid)
            style = {"fontsize": 7, "animated": True, "clip_on": False}
            self.xlabels = [ax.text(0, -0.012, "", transform=ax.get_xaxis_transform(), ha="center", va="top", **style)
                            for _ in range(cols)]
            self.ylabels = [ax.text(-0.008, 0, "", transform=ax.get_yaxis_transform(), ha="right", va="center",
                                    **style) for _ in range(rows)]
            for artist in self.scenery:
                artist.set_animated(True)
        self.canvas.draw()  # every artist but the animated ones
        self.background = self.canvas.copy_from_bbox(fig.bbox)

    @staticmethod
    def _title(fig, scene: Scene, member: int, w_px: int) -> int:
        batch = scene.dataset.sizes.get("batch", 1)
        name = scene.name + (f" — batch member {member} of {batch}" if batch > 1 else "")
        fig.text(0.5, 1.0 - 5 / fig.bbox.height, name, ha="center", va="top", fontsize=10, weight="bold")
        if not scene.headline:
            return 0
        width = max(40, int(w_px / 6.2))  # characters of 7.5-pt text across the figure
        wrapped = textwrap.wrap(scene.headline, width)
        if len(wrapped) > HEADLINE_LINES:
            wrapped = wrapped[:HEADLINE_LINES]
            wrapped[-1] = wrapped[-1][: width - 1].rstrip() + "…"
        colour = STATUS_COLOURS.get(scene.status, "k")
        fig.text(0.5, 1.0 - 22 / fig.bbox.height, "\n".join(wrapped), ha="center", va="top", fontsize=7.5,
                 color=colour, linespacing=1.15)
        return len(wrapped)

    @staticmethod
    def _colours(n: int, chain: bool) -> np.ndarray:
        cmap = colormaps["viridis"]
        rgba = np.array([cmap(0.9 * r / max(1, n - 1)) for r in range(n)])
        if chain:  # the leader in red, as in cortege.plots.formation_motion
            rgba[0] = (0.84, 0.15, 0.16, 1.0)
        return rgba

    @staticmethod
    def _legend(scene: Scene, frames: Frames, radius) -> list:
        """The legend's entries for what this run shows."""
        handles = []
        if frames.path is not None:
            handles.append(Line2D([], [], color="k", ls="--", lw=0.9, alpha=0.55,
                                  label="references" if frames.path.ndim == 3 else "reference"))
        if scene.obstacles:
            handles.append(Line2D([], [], ls="", marker="o", ms=7, color="0.35", label="obstacle"))
        if frames.chain and frames.x.shape[1] > 1:
            handles.append(Line2D([], [], ls="", marker=">", ms=6, color=(0.84, 0.15, 0.16), mec="k", mew=0.4,
                                  label="leader"))
            handles.append(Line2D([], [], color="0.45", lw=0.8, label="formation link (robot i − 1 to i)"))
        if radius:
            handles.append(Line2D([], [], ls="", marker="o", ms=7, mfc=(0.3, 0.5, 0.6, 0.15), mec=(0.3, 0.5, 0.6, 0.6),
                                  label=f"safety disc (Dₛ = {radius:g} m)"))
        return handles

    @staticmethod
    def _static(ax, scene: Scene, frames: Frames) -> list:
        """The references and the obstacles (as :func:`cortege.plots.safety_paths` draws them):
        the scenery's artists."""
        scenery = []
        if frames.path is not None:
            paths = frames.path if frames.path.ndim == 3 else frames.path[None]
            scenery.append(ax.add_collection(LineCollection(paths, colors="k", linestyles="--", linewidths=0.9,
                                                            alpha=0.55, zorder=1)))
        # walls long enough for any view of the run
        reach = 10.0 * (1.0 + float(np.nanmax(np.abs(np.concatenate((frames.x.ravel(), frames.y.ravel()))))))
        return scenery + draw_obstacles(ax, scene.obstacles, reach, zorder=1.5)

    def _moving(self, ax, frames: Frames, colours: np.ndarray, radius, trail: float, step: float) -> list:
        """The animated artists (left out of the static layer), back to front: trails, links,
        discs, the references' current points, the robots, the time stamp."""
        n, moving = frames.x.shape[1], []
        self.trails = self.links = self.discs = self.refs = None
        self.stride, self.trail_points, self.bands = 1, 0, 1
        if trail > 0:
            back = max(1, int(round(trail / step)))  # frames
            self.stride = -(-back // TRAIL_POINTS)
            self.bands = min(TRAIL_BANDS, -(-back // self.stride))
            self.trail_points = self.bands * -(-back // (self.stride * self.bands))
            fade = np.linspace(0.75, 0.0, self.bands, endpoint=False)  # the newest band most opaque
            rgba = np.repeat(colours[:, None, :], self.bands, axis=1)
            rgba[..., 3] = fade[None, :]
            self.trails = LineCollection(trail_segments(frames.x, frames.y, 0, self.stride, self.trail_points,
                                                        self.bands), colors=rgba.reshape(-1, 4), linewidths=1.3,
                                         capstyle="round", joinstyle="round", animated=True, zorder=2)
            moving.append(ax.add_collection(self.trails))
        if frames.chain and n > 1:
            self.links = LineCollection(np.zeros((n - 1, 2, 2)), colors="0.45", linewidths=0.8, animated=True, zorder=3)
            moving.append(ax.add_collection(self.links))
        if radius:
            face, edge = colours.copy(), colours.copy()
            face[:, 3], edge[:, 3] = 0.12, 0.55
            self.discs = EllipseCollection(radius, radius, 0.0, units="xy", offsets=np.zeros((n, 2)),
                                           offset_transform=ax.transData, facecolors=face, edgecolors=edge,
                                           linewidths=0.6, animated=True, zorder=3)  # diameter Dₛ
            moving.append(ax.add_collection(self.discs))
        if frames.x_ref is not None:
            (self.refs,) = ax.plot([], [], "+", color="k", ms=5, mew=0.9, animated=True, zorder=4)
            moving.append(self.refs)
        self.robots = PolyCollection(np.zeros((n, 3, 2)), facecolors=colours, edgecolors="k", linewidths=0.4,
                                     animated=True, zorder=5)
        moving.append(ax.add_collection(self.robots))
        self.decimals = max(0, min(3, -int(math.floor(math.log10(step))))) if step > 0 else 0
        self.stamp = ax.text(0.012, 0.985, "", transform=ax.transAxes, ha="left", va="top", fontsize=8,
                             family="monospace", animated=True, zorder=6,
                             bbox={"boxstyle": "round,pad=0.25", "fc": "white", "ec": "0.7", "alpha": 0.85})
        moving.append(self.stamp)
        return moving

    def _look_at(self, k: int) -> None:
        cx, cy = self.centres[k]
        if np.isfinite(cx) and np.isfinite(cy):
            self.ax.set_xlim(cx - self.half[0], cx + self.half[0])
            self.ax.set_ylim(cy - self.half[1], cy + self.half[1])

    def _draw_grid(self) -> None:
        """The follow mode's grid lines at multiples of the step, and their labels."""
        (x0, x1), (y0, y1), s = self.ax.get_xlim(), self.ax.get_ylim(), self.grid_step
        xs = s * np.arange(math.ceil(x0 / s), math.floor(x1 / s) + 1)[: len(self.xlabels)]
        ys = s * np.arange(math.ceil(y0 / s), math.floor(y1 / s) + 1)[: len(self.ylabels)]
        segments = np.zeros((len(self.xlabels) + len(self.ylabels), 2, 2))
        segments[: xs.size] = np.stack((np.stack((xs, np.full_like(xs, y0)), -1), np.stack((xs, np.full_like(xs, y1)), -1)), 1)
        rows = slice(len(self.xlabels), len(self.xlabels) + ys.size)
        segments[rows] = np.stack((np.stack((np.full_like(ys, x0), ys), -1), np.stack((np.full_like(ys, x1), ys), -1)), 1)
        segments[xs.size: len(self.xlabels)] = np.nan
        segments[len(self.xlabels) + ys.size:] = np.nan
        self.grid.set_segments(segments)
        self.ax.draw_artist(self.grid)
        for labels, values, axis in ((self.xlabels, xs, 0), (self.ylabels, ys, 1)):
            for text, v in zip(labels, values):
                text.set_text(_tick_text(float(np.round(v / s) * s)))
                text.set_position((v, text.get_position()[1]) if axis == 0 else (text.get_position()[0], v))
                self.ax.draw_artist(text)

    def render(self, k: int) -> np.ndarray:
        f = self.frames
        x, y = f.x[k], f.y[k]
        self.canvas.restore_region(self.background)
        if self.follow:
            self._look_at(k)
            self._draw_grid()
            for artist in self.scenery:
                self.ax.draw_artist(artist)
        if self.trails is not None:
            self.trails.set_segments(trail_segments(f.x, f.y, k, self.stride, self.trail_points, self.bands))
        if self.links is not None:
            p = np.stack((x, y), axis=-1)
            self.links.set_segments(np.stack((p[:-1], p[1:]), axis=1))
        if self.discs is not None:
            self.discs.set_offsets(np.stack((x, y), axis=-1))
        if self.refs is not None:
            self.refs.set_data(np.atleast_1d(f.x_ref[k]), np.atleast_1d(f.y_ref[k]))
        self.robots.set_verts(triangles(x, y, f.theta[k], self.length))
        self.stamp.set_text(f"t = {f.times[k]:.{self.decimals}f} s")
        for artist in self.moving:
            self.ax.draw_artist(artist)
        return np.asarray(self.canvas.buffer_rgba())


def _round_up(x: float, digits: int = 3) -> float:
    """``x`` rounded up to ``digits`` significant digits."""
    scale = 10.0 ** (digits - 1 - math.floor(math.log10(x)))
    return math.ceil(x * scale) / scale


def _plan(scene: Scene, fps: float, speed: float | None, member, t_at: float | None = None):
    """``(frame times, speed, member, recorded span)``: the frames of the whole run, or with ``t_at``
    those up to ``t_at``, the last one moved to it (a still)."""
    ds = scene.dataset
    member = check_member(member, int(ds.sizes.get("batch", 1)))
    t = np.asarray(ds["time"].values, dtype=float)
    if t.size == 0 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise AnimationError("the run's `time` must be finite and increasing, with at least one sample")
    span = float(t[-1] - t[0])
    if speed is None:
        speed = max(1.0, span / DEFAULT_DURATION)
    times = frame_times(t, fps, speed)
    if t_at is not None:
        times = times[times <= t_at + 1e-12 * max(1.0, abs(t_at))]
        if times.size == 0 or t_at > t[-1] * (1 + 1e-12) + 1e-12:
            raise AnimationError(f"`t` = {t_at:g} s is outside the run's recorded times [{t[0]:g}, {t[-1]:g}] s")
        times = np.append(times[:-1], t_at)
    elif times.size > MAX_FRAMES:
        raise AnimationError(f"{times.size} frames ({span:g} s shown at `speed` = {speed:g} and `fps` = {fps:g}); at "
                             f"most {MAX_FRAMES}: raise `speed` (e.g. to {_round_up(span * fps / (MAX_FRAMES - 1)):g}) or "
                             "lower `fps`")
    return times, float(speed), member, span


def animate(source, path, *, fps: float = 20, speed: float | None = None, follow: bool = False, member: int = 0,
            window: float | None = None, trail: float | None = None, size: tuple[int, int] = SIZE,
            headline: str | None = None, obstacles=None, safety_radius: float | None = None) -> Animation:
    """Write an animation of a run to ``path`` (``.gif`` or ``.mp4``), atomically.

    source  : a run's result (``cortege.run(...)``), its ``xarray.Dataset`` or its folder (written
              by ``cortege run``: ``run.nc`` read lazily, the verdict and safety radius from
              ``summary.json``); see :func:`open_scene`.
    path    : the file; ``.gif`` through Pillow (:class:`cortege.video.GifWriter`), ``.mp4`` through
              imageio-ffmpeg (``pip install 'cortege[video]'``; :class:`cortege.video.VideoUnavailable`
              without it).
    fps     : frames per second; a GIF plays exactly only at 1, 2, 4, 5, 10, 20, 25 or 50.
    speed   : simulated seconds per second shown (default: the whole run in at most
              :data:`DEFAULT_DURATION` s, in real time if it is shorter); frame k shows
              ``t₀ + k·speed/fps``, interpolated between the recorded samples (:func:`frame_times`).
    follow  : keep the leader (a team: the robots' mean position) in the middle of a fixed window of
              ``window`` metres across (default: what holds the whole formation at every frame);
              otherwise the view holds the whole run (robots, references, obstacles).
    member  : the batch member shown (0, the nominal run, by default).
    trail   : the length of the fading trails in simulated seconds (default a tenth of the run; 0: none).
    size    : (width, height) in pixels, multiples of 16.
    headline, obstacles, safety_radius : override what the source says.

    Returns an :class:`Animation` (its ``frames``, ``fps``, ``speed``, ``render_seconds``, ``notes``).
    Raises :class:`AnimationError` (a ``ValueError``) naming the argument for bad input.
    """
    t0 = _time.perf_counter()
    path, fmt = check_path(path)
    fps = check_fps(fps, fmt)
    speed, window, trail_s = check_speed(speed), check_window(window, follow=follow), _check_trail(trail)
    size = _check_size(size)
    if fmt == "mp4":
        video.ffmpeg_exe()  # VideoUnavailable, with the fix, before any work
    with open_scene(source, headline, obstacles, safety_radius) as scene:
        times, speed, member, span = _plan(scene, fps, speed, member)
        frames = sample_frames(scene.dataset, times, member)
        notes = scene.notes
        stage = _Stage(scene, frames, size, bool(follow), window, 0.1 * span if trail_s is None else trail_s, member,
                       speed / fps)

    def write(tmp: Path) -> None:
        if fmt == "gif":
            picks = np.unique(np.linspace(0, times.size - 1, min(4, times.size)).round().astype(int))
            palette = video.palette_from([stage.render(int(k)).copy() for k in picks])
            writer = video.GifWriter(tmp, size, fps, palette)
        else:
            writer = video.Mp4Writer(tmp, size, fps)
        try:
            for k in range(times.size):
                writer.write(stage.render(k))
        except BaseException:
            writer.abort()
            raise
        writer.close()

    write_atomic(path, write)
    return Animation(path, fmt, int(times.size), fps, speed, size, (float(times[0]), float(times[-1])), member,
                     bool(follow), _time.perf_counter() - t0, notes)


def still(source, path, *, t: float | None = None, fps: float = 20, speed: float | None = None, follow: bool = False,
          member: int = 0, window: float | None = None, trail: float | None = None, size: tuple[int, int] = SIZE,
          headline: str | None = None, obstacles=None, safety_radius: float | None = None) -> Path:
    """Write one frame of :func:`animate`'s animation, the one at simulated time ``t`` (default: the
    last), as a PNG at ``path`` (a 256-colour palette image, atomically); the trail is the one the
    animation at ``fps`` and ``speed`` shows there.  Returns the path."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise AnimationError(f"`path` {path}: a still is a .png; for an animation use animate(source, 'x.gif' or "
                             "'x.mp4')")
    fps = check_fps(fps, "mp4")
    speed, window, trail_s = check_speed(speed), check_window(window), _check_trail(trail)
    size = _check_size(size)
    if t is not None:
        try:
            t = finite_number(t, "t", minimum=None)
        except ValueError as exc:
            raise AnimationError(f"{str(exc).rstrip('.')} (the simulated time of the frame, in seconds)") from None
    with open_scene(source, headline, obstacles, safety_radius) as scene:
        at = float(scene.dataset["time"].values[-1]) if t is None else t
        times, speed, member, span = _plan(scene, fps, speed, member, t_at=at)
        frames = sample_frames(scene.dataset, times, member)
        stage = _Stage(scene, frames, size, bool(follow), window, 0.1 * span if trail_s is None else trail_s, member,
                       speed / fps)
    png = video.palette_from([stage.render(times.size - 1)])  # the frame in 256 colours: a small file
    return write_atomic(path, lambda p: png.save(p, format="PNG", optimize=True))


__all__ = ["Animation", "AnimationError", "FORMATS", "animate", "check_fps", "check_member", "check_path",
           "check_speed", "check_window", "find_run_file", "nice_step", "open_scene", "still"]
