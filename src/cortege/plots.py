"""Figures of a run, as pure functions of a run dataset (no simulation, no solving here).

Each function returns a ``matplotlib.figure.Figure`` made without pyplot (so figures live only
as long as they are referenced, and a notebook shows what it is given); :func:`save_figure` writes
it atomically.  The tracking figures are the equivalents of the thesis's Figs 2.3–2.12, the platoon
figures of Figs 3.2–3.9 and 4.1–4.6, with :func:`formation_frame` beyond them (the formation seen
from the leader, against its target shape).  Every legend names a robot as the dataset's ``robot``
coordinate numbers it (:func:`robot_label`: robot 1 is a platoon's leader), in one colour per
robot (:func:`robot_colour`), and every reference is drawn dashed above the paths
(:data:`REFERENCE_STYLE`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib import colormaps
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from .io import write_atomic


def _figure(title: str):
    fig = Figure(figsize=(6.4, 4.0), layout="constrained")  # no pyplot: no global state, no backend to choose
    ax = fig.subplots()
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    return fig, ax


def _nominal(ds: xr.Dataset, name: str) -> np.ndarray:
    return ds[name].isel(batch=0).values  # (time, robot)


# --------------------------------------------------------------------------- robots and the reference
#: how every figure draws a reference: dashed, black (no robot's colour), above the robots' paths
#: (matplotlib draws lines at zorder 2), so a robot tracking it closely does not hide it
REFERENCE_STYLE = {"color": "k", "linestyle": (0, (5, 3)), "linewidth": 1.1, "zorder": 3}
#: robots' paths are drawn at this zorder, below the reference and the snapshots
PATH_ZORDER = 2.0
#: formation snapshots (markers joined by links) are drawn above paths and reference
SNAPSHOT_ZORDER = 4.0


def robot_numbers(ds: xr.Dataset) -> np.ndarray:
    """The robots' numbers as the dataset's ``robot`` coordinate has them (1..N, robot 1 the
    leader of a platoon): every label of every figure uses these."""
    if "robot" in ds.coords:
        return np.asarray(ds["robot"].values).astype(int)
    return np.arange(1, ds.sizes["robot"] + 1)


def _has_leader(ds: xr.Dataset) -> bool:
    """A platoon's dataset (it records the desired offsets ``dx, dy``): its first robot leads."""
    return "dx" in ds and "dy" in ds


def robot_label(ds: xr.Dataset, i: int) -> str:
    """``"robot k"`` for the robot at index ``i`` of the ``robot`` axis (k its number in the
    dataset), ``"robot k (leader)"`` for a platoon's first robot."""
    k = int(robot_numbers(ds)[i])
    return f"robot {k} (leader)" if i == 0 and _has_leader(ds) else f"robot {k}"


def robot_colour(i: int) -> str:
    """The colour of the robot at index ``i`` in every figure (matplotlib's cycle, C0 for the first)."""
    return f"C{i % 10}"


def draw_reference(ax, ds: xr.Dataset, label: str = "reference", axis: str | None = None) -> list:
    """Draw the recorded reference on ``ax`` with :data:`REFERENCE_STYLE` (above the paths): the
    planar path (``axis`` None) or its ``axis`` component ('x' or 'y') over time.  A team's
    reference (one per robot: dims (time, robot)) is one line per robot with one legend entry.
    Returns the lines drawn (gid ``"reference"``)."""
    T = ds.sizes["time"]
    if axis is None:
        xs, ys = ds["x_ref"].values.reshape(T, -1), ds["y_ref"].values.reshape(T, -1)
    else:
        ys = ds[f"{axis}_ref"].values.reshape(T, -1)
        xs = np.broadcast_to(ds["time"].values[:, None], ys.shape)
    return [ax.plot(xs[:, r], ys[:, r], label=label if r == 0 else "_nolegend_", gid="reference",
                    **REFERENCE_STYLE)[0] for r in range(ys.shape[1])]


def axis_tracking(ds: xr.Dataset, axis: str, title: str):
    """Position along ``axis`` ('x' or 'y') against the reference (Figs 2.3/2.4, 2.8/2.9)."""
    fig, ax = _figure(title)
    t = ds["time"].values
    series = _nominal(ds, axis)
    named = _legend_indices(series.shape[1])
    for r in range(series.shape[1]):
        ax.plot(t, series[:, r], lw=1.4, color=robot_colour(r), zorder=PATH_ZORDER,
                label=f"{axis} ({robot_label(ds, r)})" if r in named else "_nolegend_")
    draw_reference(ax, ds, f"{axis}_r (reference)", axis=axis)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"{axis} [m]")
    ax.legend(fontsize=8)
    return fig


def position_error(ds: xr.Dataset, title: str, max_lines: int = 50):
    """e_px and e_py over time (Fig. 2.13); with a batch, up to ``max_lines`` runs, faint."""
    fig, ax = _figure(title)
    t = ds["time"].values
    for j, (name, colour) in enumerate((("ex", "C0"), ("ey", "C1"))):
        values = ds[name].values[:, :max_lines, 0]
        ax.plot(t, values[:, 0], color=colour, lw=1.2, label=f"e_p{'xy'[j]}")
        if values.shape[1] > 1:
            ax.plot(t, values[:, 1:], color=colour, lw=0.4, alpha=0.2)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("position error [m]")
    ax.legend(fontsize=8)
    return fig


def velocity_error(ds: xr.Dataset, title: str):
    """e_vx and e_vy over time (Figs 2.5, 2.10)."""
    fig, ax = _figure(title)
    t = ds["time"].values
    ax.plot(t, _nominal(ds, "evx")[:, 0], label="e_vx")
    ax.plot(t, _nominal(ds, "evy")[:, 0], label="e_vy")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("velocity error [m/s]")
    ax.legend(fontsize=8)
    return fig


def planar_path(ds: xr.Dataset, title: str):
    """The path in the plane with the reference drawn above it (Figs 2.6, 2.11); a team of more
    than :data:`LEGEND_ROBOTS` names a few robots in the legend."""
    fig, ax = _figure(title)
    x, y = _nominal(ds, "x"), _nominal(ds, "y")
    named = _legend_indices(x.shape[1])
    for r in range(x.shape[1]):
        ax.plot(x[:, r], y[:, r], lw=1.4, color=robot_colour(r), zorder=PATH_ZORDER,
                label=robot_label(ds, r) if r in named else "_nolegend_")
        ax.plot(x[0, r], y[0, r], "o", ms=5, color=robot_colour(r), zorder=SNAPSHOT_ZORDER)
    draw_reference(ax, ds)
    ax.plot([], [], "o", ms=5, color="0.4", label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    return fig


def _applies(drawn, r: int) -> bool:
    """Whether robot index ``r``'s bound is drawn: ``drawn`` is None (every one) or a bool per robot
    (:meth:`cortege.runs.protocol.RunResult.drawn_bounds`: the bound applies in this run and is not
    vacuous)."""
    return drawn is None or bool(drawn[r])


def _note_not_drawn(ax, ds: xr.Dataset, drawn, shown) -> None:
    """Say on the figure which of the shown robots' bounds are left out because they do not apply
    in this run (or are vacuous), so a missing dashed line is never read as a bound."""
    left = [robot_label(ds, r) for r in shown if not _applies(drawn, r)]
    if left:
        ax.text(0.01, 0.01, "no bound drawn for " + ", ".join(left) + ": it does not apply in this run "
                "or is vacuous (see the verdict)", transform=ax.transAxes, fontsize=7, va="bottom", color="0.3")


def input_norm(ds: xr.Dataset, eta: float | None, title: str, bounded: bool = True):
    """‖u‖ and ‖Ke‖ with the η line of Theorem 2.2 (Figs 2.7, 2.12); ``eta`` None: no line, and,
    when the design has such a bound (``bounded``: Theorem 2.2) that does not apply in this run,
    the figure says so."""
    fig, ax = _figure(title)
    t = ds["time"].values
    ax.plot(t, _nominal(ds, "u_norm")[:, 0], label="‖u‖ = ‖Ke + a_r‖")
    ax.plot(t, _nominal(ds, "u_fb_norm")[:, 0], label="‖Ke‖ (bounded by Thm 2.2)")
    if eta is not None:
        ax.axhline(eta, color="C3", ls="--", label=f"η = {eta:g}")
    elif bounded:
        _note_not_drawn(ax, ds, [False], [0])
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[m/s²]")
    ax.legend(fontsize=8)
    return fig


def error_envelope(ds: xr.Dataset, envelope: np.ndarray | None, title: str, max_lines: int = 50):
    """‖e(t)‖ of up to ``max_lines`` batch members against the certified envelope (log scale).

    envelope : shape (T,) for the nominal robot, or None when nothing certified applies in this
    run (the figure then says so).
    """
    fig, ax = _figure(title)
    t = ds["time"].values
    e = ds["e_norm"].values[:, :max_lines, 0]
    ax.semilogy(t, e[:, 0], lw=1.4, label="‖e(t)‖ simulated")
    if e.shape[1] > 1:
        ax.semilogy(t, e[:, 1:], lw=0.5, color="C0", alpha=0.3)
    if envelope is not None:
        ax.semilogy(t, envelope, "C3--", label=r"certified bound $\sqrt{e_0^T P e_0/\lambda_{min}(P)}\,e^{-\alpha t/2}$")
    else:
        _note_not_drawn(ax, ds, [False], [0])
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖e‖")
    ax.legend(fontsize=8)
    return fig


def noise_monte_carlo(ds: xr.Dataset, certificate, noise, title: str, robot: int = 0, max_lines: int = 200,
                      steady: bool = True, envelope: bool = True):
    """‖e_p(t)‖ of every noise realisation against Theorem 2.3's bound (log scale).

    Draws up to ``max_lines`` runs, the pointwise maximum over all runs, and, where the
    certificate holds and the verdict says they apply in this run (``steady``, ``envelope``), the
    bound (2.33) with the same certificate on the noise's support, and Lemma 2.1's envelope over
    time; the figure says which it leaves out.
    """
    fig, ax = _figure(title)
    t = ds["time"].values
    names = ("ex", "ey") if certificate.spec.target == "position" else ("evx", "evy")
    err = np.hypot(ds[names[0]].values[:, :, robot], ds[names[1]].values[:, :, robot])
    floor = max(float(err[err > 0].min()) if np.any(err > 0) else 1e-12, 1e-12)
    ax.semilogy(t, np.maximum(err[:, :max_lines], floor), lw=0.4, color="C0", alpha=0.25)
    ax.semilogy(t, np.maximum(err.max(axis=1), floor), lw=1.4, color="C0",
                label=f"max over {err.shape[1]} realisations")
    if certificate.certified and steady:
        ax.axhline(certificate.bound, color="C3", ls="--", label=f"bound (2.33) = {certificate.bound:.3g}")
        tight = certificate.bound_for(noise)
        ax.axhline(tight, color="C1", ls=":", label=f"same certificate on the noise support = {tight:.3g}")
    if certificate.certified and envelope:
        e0 = np.stack([ds[n].isel(time=0, robot=robot).values for n in ("ex", "ey", "evx", "evy")], axis=-1)
        env = certificate.envelope(e0[0], t, noise)
        ax.semilogy(t, np.maximum(env, floor), color="C2", lw=1.0, label="Lemma 2.1 envelope over time")
    if not (steady and envelope):
        _note_not_drawn(ax, ds, [False], [robot])
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖e_p‖ [m]" if names[0] == "ex" else "‖e_v‖ [m/s]")
    ax.legend(fontsize=8)
    return fig


#: lines with more points than this are thinned before drawing (:func:`thin_lines`)
MAX_LINE_POINTS = 20_000


def thin_indices(x: np.ndarray, y: np.ndarray, buckets: int) -> np.ndarray:
    """Indices of a line's points that draw the same picture at ``buckets`` columns: in each of
    ``buckets`` consecutive runs of points the first, the last and those with the least and the
    largest x and y (the M4 aggregation of Jugel et al., VLDB 2014, with x kept too so that planar
    paths keep their extent), in their original order.  Every bucket's extremes survive, so no
    peak of a time series and no turn of a path is lost.  Non-finite values are kept as they are
    (matplotlib breaks the line there)."""
    n = x.size
    if n <= 4 * buckets:
        return np.arange(n)
    edges = np.linspace(0, n, buckets + 1).astype(np.int64)
    keep = [edges[:-1], edges[1:] - 1]
    for v in (x, y):
        finite = np.where(np.isfinite(v), v, np.nan)
        for pick in (np.fmin.reduceat, np.fmax.reduceat):
            ext = pick(np.nan_to_num(finite, nan=np.inf if pick is np.fmin.reduceat else -np.inf), edges[:-1])
            hit = np.flatnonzero(finite == np.repeat(ext, np.diff(edges)))
            first = np.unique(np.searchsorted(edges, hit, side="right") - 1, return_index=True)[1]
            keep.append(hit[first])
    gaps = np.flatnonzero(~(np.isfinite(x) & np.isfinite(y)))
    keep += [gaps, np.clip(gaps - 1, 0, n - 1), np.clip(gaps + 1, 0, n - 1)]  # a gap and the points around it
    return np.unique(np.concatenate(keep))


def thin_lines(fig, max_points: int = MAX_LINE_POINTS):
    """``fig`` with every line of more than ``max_points`` points thinned by :func:`thin_indices`
    to about that many: a figure is ~700 pixels wide, and matplotlib's ``loc="best"`` legend
    placement and drawing cost time in proportion to the points (a 10⁶-sample run spent 12 s of
    its 16 s of figures placing legends).  Marker-only lines are left whole.  A figure thinned so is
    exact at its size; zoomed in far, it shows the buckets' extremes joined (the data are in the
    run's dataset).  Returns ``fig``."""
    for ax in fig.axes:
        for line in ax.get_lines():
            if line.get_linestyle() in ("None", "", " ", "none"):
                continue  # markers only: every point is drawn on its own, none may go
            x, y = (np.asarray(a, dtype=float) for a in line.get_data())
            if x.size > max_points and x.shape == y.shape:
                idx = thin_indices(x, y, max(1, max_points // 6))
                line.set_data(x[idx], y[idx])
    return fig


def save_figure(fig, path: str | Path) -> Path:
    """Write ``fig`` as PNG atomically."""
    return write_atomic(path, lambda p: fig.savefig(p, format="png", dpi=110))


# --------------------------------------------------------------------------- platoons
#: a formation smaller than this fraction of its path's extent is drawn enlarged too, to scale,
#: in a row of snapshot panels under the path (a 2 m triangle on a 140 m ramp is a dot)
INSET_BELOW = 0.1
#: at most this many robots get a legend entry each; longer chains name a few (robot 1, 2, the
#: middle one and the last) and write every m-th robot's number beside its marker
LEGEND_ROBOTS = 8


def _legend_indices(n: int) -> list[int]:
    return list(range(n)) if n <= LEGEND_ROBOTS else sorted({0, 1, n // 2, n - 1})


def _thinned(x: np.ndarray, y: np.ndarray, max_points: int = MAX_LINE_POINTS) -> np.ndarray:
    """(points, 2) of one robot's line, thinned by :func:`thin_indices` when longer than
    ``max_points`` (line collections are not reached by :func:`thin_lines`)."""
    idx = thin_indices(x, y, max(1, max_points // 6)) if x.size > max_points else slice(None)
    return np.column_stack((x[idx], y[idx]))


def relative_position(ds: xr.Dataset, axis: str, title: str):
    """pᵢ − pᵢ₋₁ along ``axis`` for every follower against dⁱ (Figs 3.2/3.3, 3.7); robots 2–6."""
    fig, ax = _figure(title)
    t = ds["time"].values
    p = _nominal(ds, axis)
    d = ds[f"d{axis}"].values
    k = robot_numbers(ds)
    for i in range(1, min(p.shape[1], 6)):
        ax.plot(t, p[:, i] - p[:, i - 1], lw=1.4, color=robot_colour(i), label=f"{axis}{k[i]} − {axis}{k[i - 1]}")
        ax.plot(t, d[:, i], "--", color=robot_colour(i), lw=1.0, label=f"d{axis} of robot {k[i]}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"relative {axis} [m]")
    ax.legend(fontsize=7, ncol=2)
    return fig


def follower_velocity_error(ds: xr.Dataset, title: str):
    """e_v of each follower (Figs 3.4, 3.8); robots 2–6."""
    fig, ax = _figure(title)
    t = ds["time"].values
    for i in range(1, min(ds.sizes["robot"], 6)):
        who = robot_label(ds, i)
        ax.plot(t, _nominal(ds, "evx")[:, i], lw=1.2, color=robot_colour(i), label=f"e_vx {who}")
        ax.plot(t, _nominal(ds, "evy")[:, i], lw=1.2, ls=":", color=robot_colour(i), label=f"e_vy {who}")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("velocity error [m/s]")
    ax.legend(fontsize=7, ncol=2)
    return fig


def _draw_snapshot(ax, px, py, heading, arrow: float, gid: str, target=None, size: float = 18.0):
    """One formation at one instant on ``ax``: links joining each robot to its predecessor, a
    marker per robot in its colour (gid ``gid``), the target places as hollow circles joined by
    dotted links (``target`` (robot, 2) in the world frame, optional) and heading arrows of
    ``arrow`` data units (0: none)."""
    n = px.size
    colours = [robot_colour(r) for r in range(n)]
    if target is not None:
        ax.plot(target[:, 0], target[:, 1], ls=(0, (1.5, 1.5)), color="0.45", lw=0.8, zorder=SNAPSHOT_ZORDER,
                gid=f"{gid}-target-links")
        ax.scatter(target[:, 0], target[:, 1], s=3.2 * size, facecolors="none", edgecolors="0.35", linewidths=0.8,
                   zorder=SNAPSHOT_ZORDER, gid=f"{gid}-target")
    ax.plot(px, py, "-", color="0.2", lw=0.9, zorder=SNAPSHOT_ZORDER, gid=f"{gid}-links")
    ax.scatter(px, py, s=size, c=colours, edgecolors="k", linewidths=0.4, zorder=SNAPSHOT_ZORDER + 0.5, gid=gid)
    if arrow > 0:
        ax.quiver(px, py, np.cos(heading), np.sin(heading), angles="xy", scale_units="xy", scale=1.0 / arrow,
                  width=0.006, color=colours, zorder=SNAPSHOT_ZORDER + 0.6)


def formation_motion(ds: xr.Dataset, title: str, instants: int = 4, target: np.ndarray | None = None,
                     member: int = 0):
    """Paths of all robots, the reference above them, and the formation at ``instants`` instants
    (first and last included): markers in each robot's colour joined by links to their
    predecessors, drawn to scale on the path; when the formation is smaller than
    :data:`INSET_BELOW` of the path, also enlarged (one scale for all, so a shrinking shape shows)
    in a row of snapshot panels with the target places and headings (Figs 3.5, 3.9, 4.3, 4.6).

    target : shape (time, robot, 2), target positions relative to the leader in the world frame
        (default: the dataset's offsets chained, :func:`cortege.analysis.formation_view.formation_targets`;
        none for a dataset without offsets)."""
    from .analysis.formation_view import formation_targets

    if instants < 1:
        raise ValueError(f"`instants` must be at least 1; got {instants!r}")
    t = ds["time"].values
    x, y, th = (ds[n].isel(batch=member).values for n in ("x", "y", "theta"))
    T, n = x.shape
    if target is None and _has_leader(ds):
        target = formation_targets(ds, member)
    idx = np.unique(np.linspace(0, T - 1, instants).round().astype(int))
    places = [np.column_stack((x[k], y[k])) for k in idx]
    goals = [None if target is None else places[j][:1] + target[k] for j, k in enumerate(idx)]
    pts = [np.vstack([p] + ([] if g is None else [g])) for p, g in zip(places, goals)]
    shape = max(float(np.ptp(q, axis=0).max()) for q in pts)
    path = max(float(np.nanmax(np.ptp(np.column_stack((x.ravel(), y.ravel())), axis=0))), 1e-9)
    insets = n > 1 and shape < INSET_BELOW * path
    long_legend = n > 4 and n <= LEGEND_ROBOTS
    fig = Figure(figsize=(6.4, (6.4 if insets else 4.2) + (0.9 if long_legend else 0.0)), layout="constrained")
    if insets:
        grid = fig.add_gridspec(2, idx.size, height_ratios=[3.0, 1.3])
        ax = fig.add_subplot(grid[0, :])
        panels = [fig.add_subplot(grid[1, j]) for j in range(idx.size)]
    else:
        ax, panels = fig.subplots(), []
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    numbers = robot_numbers(ds)
    if n <= LEGEND_ROBOTS:
        for r in range(n):
            ax.plot(x[:, r], y[:, r], lw=1.3, color=robot_colour(r), zorder=PATH_ZORDER, label=robot_label(ds, r))
    else:  # one artist for the followers: a line per robot costs ≈ 1 ms each to build and draw
        ax.plot(x[:, 0], y[:, 0], lw=1.3, color=robot_colour(0), zorder=PATH_ZORDER, label=robot_label(ds, 0))
        ax.add_collection(LineCollection([_thinned(x[:, r], y[:, r]) for r in range(1, n)],
                                         colors=[robot_colour(r) for r in range(1, n)], zorder=PATH_ZORDER,
                                         linewidths=0.9 if n > 10 else 1.3, gid="paths",
                                         label=f"robots {numbers[1]}–{numbers[-1]}"))
        ax.autoscale_view()
    draw_reference(ax, ds, "reference (the leader's)")
    links = [np.hypot(*np.diff(p, axis=0).T) for p in places if p.shape[0] > 1]
    spacing = float(np.median(np.concatenate(links))) if links else 0.0
    arrow = 0.0 if insets or n > 12 else min(0.04 * path, 0.45 * spacing if spacing > 0 else 0.04 * path)
    on_path = target is not None and not insets and n <= 12  # hollow target circles would bury a long column
    for j, k in enumerate(idx):
        _draw_snapshot(ax, x[k], y[k], th[k], arrow, "snapshot", goals[j] if on_path else None)
        ax.annotate(f"t = {t[k]:.4g} s", (x[k, 0], y[k, 0]), xytext=(4, 4), textcoords="offset points", fontsize=7,
                    zorder=SNAPSHOT_ZORDER + 1)
    ax.plot([], [], "o-", color="0.2", ms=4, lw=0.9, label="formation at the marked instants")
    if on_path:
        ax.plot([], [], "o", ms=7, mfc="none", mec="0.35", label="target places")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    if long_legend:  # below the path, not over it
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3)
    else:
        ax.legend(fontsize=7)
    half = 0.5 * shape * 1.25 + 1e-9
    for j, (k, panel) in enumerate(zip(idx, panels)):
        c = 0.5 * (pts[j].min(axis=0) + pts[j].max(axis=0))
        _draw_snapshot(panel, x[k], y[k], th[k], 0.4 * spacing if n <= 12 else 0.0, "snapshot-panel", goals[j],
                       size=22.0)
        panel.set_xlim(c[0] - half, c[0] + half)
        panel.set_ylim(c[1] - half, c[1] + half)
        panel.set_aspect("equal", adjustable="box")
        panel.set_title(f"t = {t[k]:.4g} s", fontsize=8)
        panel.tick_params(labelsize=6)
        panel.grid(True, alpha=0.3)
        panel.set_gid("snapshot-panel")
    if panels:
        panels[0].set_ylabel("to scale [m]", fontsize=7)
    return fig


def formation_frame(ds: xr.Dataset, title: str, target: np.ndarray | None = None, member: int = 0,
                    window: float = 0.5, frame: str = "reference"):
    """The formation in the moving frame (:func:`cortege.analysis.formation_view.formation_view`):
    every robot's position relative to the leader, turned into the reference's heading frame
    (x ahead, y to the left), over the last ``window`` of the run (traces) and at its end
    (markers joined to their predecessors), with the target shape (the desired offsets chained,
    hollow circles); beside it, each follower's distance from its target place (max over the
    window and at the end, log scale).  A target shape that is a line (a column: 20 times longer
    than wide) is drawn with the cross axis stretched, which the axis label says; otherwise
    both axes have the same scale."""
    from matplotlib.ticker import MaxNLocator

    from .analysis.formation_view import formation_view

    view = formation_view(ds, member, target, window, frame)
    n = view.actual.shape[1]
    fig = Figure(figsize=(9.6, 4.2), layout="constrained")
    ax, dev_ax = fig.subplots(1, 2, width_ratios=[3, 2])
    fig.suptitle(title, fontsize=10)
    for a in (ax, dev_ax):
        a.grid(True, alpha=0.3)
    goal, here = view.target[-1], view.actual[-1]
    t0, t1 = view.time[0], view.time[-1]
    ax.plot(goal[:, 0], goal[:, 1], ls=(0, (3, 2)), color="0.45", lw=1.0, zorder=3, gid="target-links")
    ax.plot(goal[:, 0], goal[:, 1], "o", ls="none", ms=11 if n <= 12 else 6, mfc="none", mec="0.3", mew=1.0, zorder=3,
            gid="target", label="target shape (offsets dⁱ chained)")
    scale = max(float(np.ptp(np.vstack((view.target.reshape(-1, 2), view.actual.reshape(-1, 2))), axis=0).max()), 1e-9)
    if float(np.ptp(view.target, axis=0).max()) > 1e-6 * scale:  # the target itself moves in the window
        ax.add_collection(LineCollection([_thinned(view.target[:, r, 0], view.target[:, r, 1]) for r in range(n)],
                                         colors="0.6", linewidths=0.7, linestyles="dotted", zorder=2,
                                         gid="target-traces", label="target over the window"))
    ax.add_collection(LineCollection([_thinned(view.actual[:, r, 0], view.actual[:, r, 1]) for r in range(n)],
                                     colors=[robot_colour(r) for r in range(n)], linewidths=0.8, alpha=0.7, zorder=2,
                                     gid="traces", label=f"positions over t ∈ [{t0:.4g}, {t1:.4g}] s"))
    ax.plot(here[:, 0], here[:, 1], "-", color="0.2", lw=0.8, zorder=4, gid="links")
    named = _legend_indices(n)
    for r in range(n):
        ax.plot(here[r, 0], here[r, 1], "o", ms=6 if n <= 12 else 3.5, color=robot_colour(r), mec="k", mew=0.4,
                zorder=5, gid="robot", label=robot_label(ds, r) + f" at t = {t1:.4g} s" if r in named else "_nolegend_")
    if n > LEGEND_ROBOTS:
        every = int(np.ceil(n / LEGEND_ROBOTS))
        for r in range(0, n, every):
            ax.annotate(str(view.robots[r]), here[r], xytext=(0, 5), textcoords="offset points", fontsize=6,
                        ha="center", zorder=6)
    ax.autoscale_view()
    extent = np.ptp(np.vstack((goal, here)), axis=0)
    line_shape = extent[1] < extent[0] / 20 or extent[0] < extent[1] / 20
    heading = "the reference's heading" if view.frame == "reference" else "the leader's heading"
    ax.set_xlabel(f"ahead, along {heading} [m]")
    ax.set_ylabel("to the left [m]" + (" (stretched: not to scale)" if line_shape else ""))
    if not line_shape:
        ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"relative to robot {view.robots[0]}, in the frame of {heading}", fontsize=8)
    ax.legend(fontsize=7, loc="best")
    dev = view.deviation()[:, 1:]
    k = view.robots[1:]
    floor = max(1e-12, 1e-9 * scale)
    dev_ax.semilogy(k, np.maximum(dev.max(axis=0), floor), "o-", ms=3, lw=1.0, color="C3", gid="deviation-max",
                    label=f"max over t ∈ [{t0:.4g}, {t1:.4g}] s")
    dev_ax.semilogy(k, np.maximum(dev[-1], floor), "s--", ms=3, lw=0.9, color="0.3", gid="deviation-final",
                    label=f"at t = {t1:.4g} s")
    dev_ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    dev_ax.set_xlabel("robot k")
    dev_ax.set_ylabel("‖qₖ − qₖ*‖ [m]")
    dev_ax.set_title("distance from the target place", fontsize=8)
    dev_ax.legend(fontsize=7)
    return fig


def input_norms(ds: xr.Dataset, bounds: np.ndarray, title: str, drawn=None):
    """‖uⁱ‖ of the leader and the followers with their guaranteed bounds (Fig. 3.6), drawn only
    where ``drawn`` (a bool per robot; None: all) says the bound applies."""
    fig, ax = _figure(title)
    t = ds["time"].values
    u = _nominal(ds, "u_norm")
    n = u.shape[1]
    show = range(n) if n <= 6 else [0, 1, n // 2, n - 1]
    for r in show:
        ax.plot(t, u[:, r], lw=1.2, color=robot_colour(r), label=f"‖u‖ {robot_label(ds, r)}")
        if _applies(drawn, r):
            ax.axhline(bounds[r], color=robot_colour(r), ls="--", lw=0.8)
    _note_not_drawn(ax, ds, drawn, show)
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[m/s²] (dashed: guaranteed bound)")
    ax.legend(fontsize=7)
    return fig


def follower_errors(ds: xr.Dataset, envelope_p: np.ndarray, title: str, drawn=None):
    """‖e_pⁱ(t)‖ of every robot against its certified bound (log scale), drawn only where
    ``drawn`` (a bool per robot; None: all) says the bound applies."""
    fig, ax = _figure(title)
    t = ds["time"].values
    ep = np.hypot(_nominal(ds, "ex"), _nominal(ds, "ey"))
    n = ep.shape[1]
    show = range(n) if n <= 6 else [0, 1, n // 2, n - 1]
    for r in show:
        ax.semilogy(t, np.maximum(ep[:, r], 1e-16), lw=1.2, color=robot_colour(r), label=robot_label(ds, r))
        if _applies(drawn, r):
            ax.semilogy(t, np.maximum(envelope_p[:, r], 1e-16), "--", color=robot_colour(r), lw=0.9)
    _note_not_drawn(ax, ds, drawn, show)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖e_p‖ [m] (dashed: certified bound)")
    ax.legend(fontsize=7)
    return fig


def amplification(amplitudes: np.ndarray, peak: float, title: str):
    """Steady disturbance amplitude of ‖uⁱ‖ along the chain, with the linear growth peak^(i−2)."""
    fig, ax = _figure(title)
    i = np.arange(1, amplitudes.size + 1)
    ax.semilogy(i[1:], amplitudes[1:] / amplitudes[1], "o-", ms=2, label="simulated, relative to robot 2")
    ax.semilogy(i[1:], peak ** (i[1:] - 2.0), "--", label=f"linear worst case peak^(i−2), peak = {peak:.4g}")
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_xlabel("robot i")
    ax.set_ylabel("amplitude ratio")
    ax.legend(fontsize=8)
    return fig


def chain_peaks(series: dict, title: str, ylabel: str):
    """One curve per label: a per-robot peak (e.g. of ‖eⁱ(t)‖) against the robot's index along
    the chain, on a log scale (robots 2 on; the leader's own transient is robot 1)."""
    fig, ax = _figure(title)
    for label, peaks in series.items():
        peaks = np.asarray(peaks, dtype=float)
        i = np.arange(1, peaks.size + 1)
        ax.semilogy(i[1:], np.maximum(peaks[1:], 1e-16), lw=1.4, label=label)
    ax.set_xlabel("robot i (1 = leader)")
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    return fig


def platoon_noise(ds: xr.Dataset, envelope_p: np.ndarray, claimed: float | None, title: str, drawn=None):
    """Per robot: the largest ‖e_p(t)‖ over all noise realisations against its certified
    envelope, and the bound Remark 3.3 states for every follower (log scale)."""
    fig, ax = _figure(title)
    t = ds["time"].values
    ep = np.hypot(ds["ex"].values, ds["ey"].values).max(axis=1)  # (T, n)
    n = ep.shape[1]
    floor = 1e-9
    for i in (range(n) if n <= 6 else [0, 1, n // 2, n - 1]):
        who = robot_label(ds, i)
        ax.semilogy(t, np.maximum(ep[:, i], floor), color=robot_colour(i), lw=1.2,
                    label=f"{who}: max over {ds.sizes['batch']} runs")
        if _applies(drawn, i):
            ax.semilogy(t, np.maximum(envelope_p[:, i], floor), color=robot_colour(i), ls="--", lw=0.9,
                        label=f"{who}: certified")
    _note_not_drawn(ax, ds, drawn, range(n) if n <= 6 else [0, 1, n // 2, n - 1])
    if claimed is not None:
        ax.axhline(claimed, color="k", ls=":", label=f"Remark 3.3 as stated = {claimed:.3g}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖e_p‖ [m]")
    ax.legend(fontsize=7, ncol=2)
    return fig


def error_against_envelope(ds: xr.Dataset, envelope: np.ndarray, radii, title: str, drawn=None):
    """‖eⁱ(t)‖ of every robot (max over the batch) against its certified envelope and, for
    followers, the radius that applies (log scale): ``radii[i]`` is ``(equation, value)`` — (4.14),
    or (4.29)/(4.34) when the offsets switch — or None (none drawn: the leader, or vacuous)."""
    fig, ax = _figure(title)
    t = ds["time"].values
    e = ds["e_norm"].values.max(axis=1)
    floor = 1e-9
    for i in range(min(e.shape[1], 6)):
        who = robot_label(ds, i)
        ax.semilogy(t, np.maximum(e[:, i], floor), color=robot_colour(i), lw=1.2, label=f"{who}: ‖e‖ simulated")
        if not _applies(drawn, i):
            continue
        ax.semilogy(t, np.maximum(envelope[:, i], floor), color=robot_colour(i), ls="--", lw=0.9,
                    label=f"{who}: certified")
        if radii[i] is not None and radii[i][1] > 0:
            eq, value = radii[i]
            ax.axhline(value, color=robot_colour(i), ls=":", lw=0.9, label=f"{who}: radius {eq} = {value:.3g}")
    _note_not_drawn(ax, ds, drawn, range(min(e.shape[1], 6)))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖e‖")
    ax.legend(fontsize=7, ncol=2)
    return fig


def _cell_edges(values) -> tuple[np.ndarray, bool]:
    """Cell edges for grid values ``values`` (ascending), and whether the axis is logarithmic.

    Each cell is centred on its value with edges at the midpoints between neighbours —
    geometric midpoints (and a log axis) when the grid has a constant ratio — and the end
    cells extend by half their neighbouring gap.  A single value gets a cell of half its size
    either side (or ±½ at zero)."""
    v = np.asarray(values, dtype=float)
    if v.size == 1:
        half = 0.5 * abs(v[0]) if v[0] != 0 else 0.5
        return np.array([v[0] - half, v[0] + half]), False
    ratio = v[1:] / v[:-1] if np.all(v > 0) else None
    geometric = v.size >= 3 and ratio is not None and np.allclose(ratio, ratio[0], rtol=1e-6) and ratio[0] > 1
    w = np.log(v) if geometric else v
    mid = 0.5 * (w[1:] + w[:-1])
    edges = np.concatenate([[w[0] - (mid[0] - w[0])], mid, [w[-1] + (w[-1] - mid[-1])]])
    return (np.exp(edges) if geometric else edges), geometric


def _ok_status(status) -> np.ndarray:
    """True where a sweep point's status is ``ok`` (bytes from NetCDF or str)."""
    flat = [(s.decode(errors="replace") if isinstance(s, bytes) else str(s)).strip() == "ok"
            for s in np.asarray(status).ravel()]
    return np.array(flat, dtype=bool).reshape(np.shape(status))


def _certified_outline(cert: np.ndarray, xe: np.ndarray, ye: np.ndarray) -> list:
    """Segments along cell edges between certified and uncertified cells (grid border excluded)."""
    ny, nx = cert.shape
    segments = []
    for i in range(ny):
        for j in range(nx):
            if not cert[i, j]:
                continue
            if j + 1 < nx and not cert[i, j + 1]:
                segments.append([(xe[j + 1], ye[i]), (xe[j + 1], ye[i + 1])])
            if j > 0 and not cert[i, j - 1]:
                segments.append([(xe[j], ye[i]), (xe[j], ye[i + 1])])
            if i + 1 < ny and not cert[i + 1, j]:
                segments.append([(xe[j], ye[i + 1]), (xe[j + 1], ye[i + 1])])
            if i > 0 and not cert[i - 1, j]:
                segments.append([(xe[j], ye[i]), (xe[j + 1], ye[i])])
    return segments


def sweep_map(ds: xr.Dataset, quantity: str | None = None):
    """A two-parameter sweep: the simulated quantity as a heat map of cells centred on the grid
    values, the certified cells hatched (their region outlined along cell edges), invalid cells
    (status not ``ok``, or no value) grey."""
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Rectangle

    dims = list(ds["certified"].dims)
    if len(dims) != 2:
        raise ValueError("a sweep map needs a two-parameter grid")
    if quantity is None:
        quantity = next((q for q in ("simulated_growth", "simulated_error", "bound")
                         if q in ds and np.any(np.isfinite(ds[q].values))), "certified")
    y, x = dims
    ds = ds.sortby([d for d in (x, y) if d in ds.coords])  # cells need ascending grid values
    fig, ax = _figure(f"{ds.attrs.get('scenario', '')}: {quantity} over {ds.attrs.get('parameter_' + x, x)} × "
                      f"{ds.attrs.get('parameter_' + y, y)}")
    xv, yv = ds[x].values.astype(float), ds[y].values.astype(float)
    (xe, xlog), (ye, ylog) = _cell_edges(xv), _cell_edges(yv)
    Z = ds[quantity].transpose(y, x).values.astype(float)
    ok = _ok_status(ds["status"].transpose(y, x).values) if "status" in ds else np.ones(Z.shape, bool)
    valid = ok & np.isfinite(Z)
    positive = Z[valid & (Z > 0)]
    norm = LogNorm(vmin=max(positive.min(), 1e-6), vmax=positive.max()) if (
        quantity == "simulated_growth" and positive.size and positive.max() > 10 * positive.min()) else None
    if norm is not None:
        valid &= Z > 0
    cmap = colormaps["viridis"].with_extremes(bad="0.6")  # invalid cells: grey
    if xlog:
        ax.set_xscale("log")
    if ylog:
        ax.set_yscale("log")
    mesh = ax.pcolormesh(xe, ye, np.ma.masked_array(Z, mask=~valid), shading="flat", cmap=cmap, norm=norm)
    fig.colorbar(mesh, ax=ax, label=quantity)
    cert = ds["certified"].transpose(y, x).values == 1  # NaN and 0 are not certified
    for i, j in zip(*np.nonzero(cert)):
        ax.add_patch(Rectangle((xe[j], ye[i]), xe[j + 1] - xe[j], ye[i + 1] - ye[i], fill=False, hatch="//",
                               edgecolor="w", linewidth=0, gid="certified"))
    segments = _certified_outline(cert, xe, ye)
    if segments:
        ax.add_collection(LineCollection(segments, colors="w", linewidths=1.6, gid="certified-outline"))
    caption = [f"hatched: {ds.attrs.get('certified_meaning') or 'certified'}"]
    X, Y = np.meshgrid(xv, yv)
    Zc = np.where(valid, Z, np.nan)
    if (quantity == "simulated_growth" and min(Z.shape) > 1 and np.isfinite(Zc).any()
            and np.nanmin(Zc) < 1 < np.nanmax(Zc)):
        ax.contour(X, Y, np.ma.masked_invalid(Zc), levels=[1.0], colors="r", linewidths=1.2, linestyles="--")
        caption.append("red dashed: simulated growth = 1")
    if not valid.all():
        caption.append("grey: invalid (failed point or no value)")
    ax.set_xlim(xe[0], xe[-1])
    ax.set_ylim(ye[0], ye[-1])
    ax.set_xlabel(ds.attrs.get("parameter_" + x, x))
    ax.set_ylabel(ds.attrs.get("parameter_" + y, y))
    ax.grid(False)
    lines = [caption[0]]
    for item in caption[1:]:  # wrap between items, never inside one
        if len(lines[-1]) + 2 + len(item) > 80:
            lines.append(item)
        else:
            lines[-1] += "; " + item
    ax.set_title(ax.get_title() + "\n" + ";\n".join(lines), fontsize=8)
    return fig


# --------------------------------------------------------------------------- safety
def draw_obstacles(ax, obstacles, reach: float, zorder: float | None = None) -> list:
    """The obstacles on ``ax``: circles filled grey, walls as their boundary line, drawn ``reach``
    [m] beyond the farthest of the origin and their point each way (so across any view within
    ``reach`` of the origin).  Returns the artists (the animation's static layer keeps them)."""
    from matplotlib.patches import Circle as Disc

    style = {} if zorder is None else {"zorder": zorder}
    artists = []
    for ob in obstacles:
        d = ob.to_dict()
        if d["kind"] == "circle":
            artists.append(ax.add_patch(Disc(tuple(d["center"]), d["radius"], color="0.35", alpha=0.8, **style)))
        else:
            p, m = np.array(d["point"]), np.array(d["normal"])
            far = reach + float(np.linalg.norm(p))
            line = p[None] + np.array([-far, far])[:, None] * np.array([-m[1], m[0]])[None]
            artists += ax.plot(line[:, 0], line[:, 1], color="0.2", lw=2, **style)
    return artists


def safety_paths(ds: xr.Dataset, obstacles, radius: float, title: str, epsilon: float = 1e-6):
    """Every robot's path (batch member 0) with the obstacles (circles filled, walls as lines, each
    grown by nothing: the robot discs of radius Dₛ/2 are drawn at the start and the end), and
    the samples where the safety filter changed u marked."""
    from matplotlib.patches import Circle as Disc

    fig, ax = _figure(title)
    x, y = _nominal(ds, "x"), _nominal(ds, "y")
    changed = _nominal(ds, "u_correction_norm") > epsilon if "u_correction_norm" in ds else np.zeros_like(x, bool)
    cmap = colormaps["viridis"]
    n = x.shape[1]
    for r in range(n):
        colour = cmap(r / max(1, n - 1))
        ax.plot(x[:, r], y[:, r], lw=1.0, color=colour)
        for k in (0, -1):
            ax.add_patch(Disc((x[k, r], y[k, r]), radius / 2, fill=k == -1, alpha=0.5 if k == -1 else 0.9,
                              color=colour, lw=0.8))
        ax.plot(x[changed[:, r], r], y[changed[:, r], r], ".", ms=1.5, alpha=0.4, color="C3")
    ax.plot([], [], ".", color="C3", label="filter changed u")
    lo = np.array([np.nanmin(x), np.nanmin(y)]) - radius
    hi = np.array([np.nanmax(x), np.nanmax(y)]) + radius
    for ob in obstacles:
        d = ob.to_dict()
        if d["kind"] == "circle":
            lo = np.minimum(lo, np.array(d["center"]) - d["radius"])
            hi = np.maximum(hi, np.array(d["center"]) + d["radius"])
    draw_obstacles(ax, obstacles, float(np.linalg.norm(hi - lo) + np.linalg.norm((lo + hi) / 2)))
    ax.set_xlim(lo[0] - 0.5, hi[0] + 0.5)
    ax.set_ylim(lo[1] - 0.5, hi[1] + 0.5)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="box")  # keep the limits (the obstacles in view), shrink the box
    ax.legend(fontsize=8, loc="best")
    return fig


def separation(ds: xr.Dataset, radius: float, title: str, without: dict | None = None, obstacles=()):
    """The closest pair's distance minus Dₛ over time (worst batch member) and, with obstacles, the
    smallest obstacle clearance, with contact (0) marked; ``without``: the run without the filter
    (:func:`cortege.analysis.safety.comparison`), its closest pair drawn dashed."""
    from .analysis.safety import nearest_gaps

    fig, ax = _figure(title)
    t = ds["time"].values
    gaps = nearest_gaps(ds["x"].values, ds["y"].values, radius)
    if np.isfinite(gaps).any():
        ax.plot(t, gaps.min(axis=(1, 2)), lw=1.4, color="C0", label="closest pair ‖pᵢ − pⱼ‖ − Dₛ, with the filter")
    if without is not None and without.get("gap_series") and ds.attrs.get("record_every") is not None:
        series = np.array([np.nan if g is None else g for g in without["gap_series"]], dtype=float)
        tw = np.linspace(t[0], t[-1], series.size)
        ax.plot(tw, series, lw=1.0, ls="--", color="C1", label="closest pair without the filter")
    if obstacles:
        from .safety import clearance

        c = clearance(np.stack((ds["x"].values, ds["y"].values), axis=-1), tuple(obstacles), radius / 2)
        ax.plot(t, c.min(axis=(1, 2)), lw=1.4, color="C2", label="closest obstacle clearance, with the filter")
        if without is not None and without.get("min_obstacle_clearance_m") is not None:
            ax.axhline(without["min_obstacle_clearance_m"], color="C2", ls=":", lw=1.0,
                       label=f"obstacle clearance without the filter: min {without['min_obstacle_clearance_m']:.3g} m")
    ax.axhline(0.0, color="C3", lw=1.0, label="contact")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[m]")
    ax.legend(fontsize=7, loc="best")
    return fig


# --------------------------------------------------------------------------- adaptive robust gain
def adaptive_gain(ds: xr.Dataset, summary: dict, title: str):
    """Θ̂ᵢ(t) of every follower (batch member 0), with the σ-law bound where there is one and the
    predecessor's largest ‖u‖ (the ρ Theorem 3.1's fixed law needs) as dotted lines."""
    fig, ax = _figure(title)
    t = ds["time"].values
    th = _nominal(ds, "theta_hat")
    for i in range(1, th.shape[1]):
        ax.plot(t, th[:, i], lw=1.4, color=robot_colour(i), label=f"Θ̂ {robot_label(ds, i)}")
        if summary.get("bound") and summary["bound"][i] is not None:
            ax.axhline(summary["bound"][i], color=robot_colour(i), ls="--", lw=0.8)
        ax.axhline(summary["predecessor_u_max"][i], color=robot_colour(i), ls=":", lw=0.8)
    ax.plot([], [], "k--", lw=0.8, label="σ-law bound")
    ax.plot([], [], "k:", lw=0.8, label="predecessor's max ‖u‖")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("Θ̂ [m/s²]")
    ax.legend(fontsize=8)
    return fig
