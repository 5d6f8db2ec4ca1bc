"""Figures of a run, as pure functions of a run dataset (no simulation, no solving here).

Each function returns a ``matplotlib.figure.Figure`` made without pyplot (so figures live only
as long as they are referenced, and a notebook shows what it is given); :func:`save_figure` writes
it atomically.  The tracking figures are the equivalents of the thesis's Figs 2.3–2.12.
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


def axis_tracking(ds: xr.Dataset, axis: str, title: str):
    """Position along ``axis`` ('x' or 'y') against the reference (Figs 2.3/2.4, 2.8/2.9)."""
    fig, ax = _figure(title)
    t = ds["time"].values
    ax.plot(t, ds[f"{axis}_ref"].values, "k--", lw=1.2, label=f"{axis}_r (reference)")
    for r, series in enumerate(_nominal(ds, axis).T, start=1):
        ax.plot(t, series, lw=1.4, label=f"{axis} (robot {r})" if series is not None else None)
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
    """The path in the plane with the reference (Figs 2.6, 2.11)."""
    fig, ax = _figure(title)
    ax.plot(ds["x_ref"].values, ds["y_ref"].values, "k--", lw=1.2, label="reference")
    x, y = _nominal(ds, "x"), _nominal(ds, "y")
    for r in range(x.shape[1]):
        ax.plot(x[:, r], y[:, r], lw=1.4, label=f"robot {r + 1}")
        ax.plot(x[0, r], y[0, r], "o", ms=5, color="C3")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    return fig


def input_norm(ds: xr.Dataset, eta: float | None, title: str):
    """‖u‖ and ‖Ke‖ with the η line of Theorem 2.2 (Figs 2.7, 2.12)."""
    fig, ax = _figure(title)
    t = ds["time"].values
    ax.plot(t, _nominal(ds, "u_norm")[:, 0], label="‖u‖ = ‖Ke + a_r‖")
    ax.plot(t, _nominal(ds, "u_fb_norm")[:, 0], label="‖Ke‖ (bounded by Thm 2.2)")
    if eta is not None:
        ax.axhline(eta, color="C3", ls="--", label=f"η = {eta:g}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[m/s²]")
    ax.legend(fontsize=8)
    return fig


def error_envelope(ds: xr.Dataset, envelope: np.ndarray | None, title: str, max_lines: int = 50):
    """‖e(t)‖ of up to ``max_lines`` batch members against the certified envelope (log scale).

    envelope : shape (T,) for the nominal robot, or None when nothing is certified.
    """
    fig, ax = _figure(title)
    t = ds["time"].values
    e = ds["e_norm"].values[:, :max_lines, 0]
    ax.semilogy(t, e[:, 0], lw=1.4, label="‖e(t)‖ simulated")
    if e.shape[1] > 1:
        ax.semilogy(t, e[:, 1:], lw=0.5, color="C0", alpha=0.3)
    if envelope is not None:
        ax.semilogy(t, envelope, "C3--", label=r"certified bound $\sqrt{e_0^T P e_0/\lambda_{min}(P)}\,e^{-\alpha t/2}$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖e‖")
    ax.legend(fontsize=8)
    return fig


def noise_monte_carlo(ds: xr.Dataset, certificate, noise, title: str, robot: int = 0, max_lines: int = 200):
    """‖e_p(t)‖ of every noise realisation against Theorem 2.3's bound (log scale).

    Draws up to ``max_lines`` runs, the pointwise maximum over all runs, the bound (2.33),
    the same certificate on the noise's support, and Lemma 2.1's envelope over time.
    """
    fig, ax = _figure(title)
    t = ds["time"].values
    names = ("ex", "ey") if certificate.spec.target == "position" else ("evx", "evy")
    err = np.hypot(ds[names[0]].values[:, :, robot], ds[names[1]].values[:, :, robot])
    floor = max(float(err[err > 0].min()) if np.any(err > 0) else 1e-12, 1e-12)
    ax.semilogy(t, np.maximum(err[:, :max_lines], floor), lw=0.4, color="C0", alpha=0.25)
    ax.semilogy(t, np.maximum(err.max(axis=1), floor), lw=1.4, color="C0",
                label=f"max over {err.shape[1]} realisations")
    if certificate.certified:
        ax.axhline(certificate.bound, color="C3", ls="--", label=f"bound (2.33) = {certificate.bound:.3g}")
        tight = certificate.bound_for(noise)
        ax.axhline(tight, color="C1", ls=":", label=f"same certificate on the noise support = {tight:.3g}")
        e0 = np.stack([ds[n].isel(time=0, robot=robot).values for n in ("ex", "ey", "evx", "evy")], axis=-1)
        env = certificate.envelope(e0[0], t, noise)
        ax.semilogy(t, np.maximum(env, floor), color="C2", lw=1.0, label="Lemma 2.1 envelope over time")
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
def relative_position(ds: xr.Dataset, axis: str, title: str):
    """pᵢ − pᵢ₋₁ along ``axis`` for every follower against dⁱ (Figs 3.2/3.3, 3.7)."""
    fig, ax = _figure(title)
    t = ds["time"].values
    p = _nominal(ds, axis)
    d = ds[f"d{axis}"].values
    for i in range(1, min(p.shape[1], 6)):
        (line,) = ax.plot(t, p[:, i] - p[:, i - 1], lw=1.4, label=f"{axis}{i + 1} − {axis}{i}")
        ax.plot(t, d[:, i], "--", color=line.get_color(), lw=1.0, label=f"d{axis} of robot {i + 1}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"relative {axis} [m]")
    ax.legend(fontsize=7, ncol=2)
    return fig


def follower_velocity_error(ds: xr.Dataset, title: str):
    """e_v of each follower (Figs 3.4, 3.8)."""
    fig, ax = _figure(title)
    t = ds["time"].values
    for i in range(1, min(ds.sizes["robot"], 6)):
        ax.plot(t, _nominal(ds, "evx")[:, i], lw=1.2, label=f"e_vx robot {i + 1}")
        ax.plot(t, _nominal(ds, "evy")[:, i], lw=1.2, ls=":", label=f"e_vy robot {i + 1}")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("velocity error [m/s]")
    ax.legend(fontsize=7, ncol=2)
    return fig


def formation_motion(ds: xr.Dataset, title: str, instants: int = 5):
    """Paths of all robots with markers and headings at a few instants (Figs 3.5, 3.9)."""
    fig, ax = _figure(title)
    x, y, th = _nominal(ds, "x"), _nominal(ds, "y"), _nominal(ds, "theta")
    n = x.shape[1]
    ax.plot(ds["x_ref"].values, ds["y_ref"].values, "k--", lw=1.0, label="leader reference")
    colours = ["C3"] + [f"C{r % 9 + (r % 9 >= 3)}" for r in range(1, n)]
    if n <= 6:
        for r in range(n):
            ax.plot(x[:, r], y[:, r], lw=1.3, color=colours[r], label="leader" if r == 0 else f"robot {r + 1}")
    else:  # one artist for the whole column: a line per robot costs ≈ 1 ms each to build and draw
        ax.add_collection(LineCollection(np.stack((x.T, y.T), axis=-1), colors=colours, linewidths=0.9 if n > 10 else 1.3))
        ax.autoscale_view()
    idx = np.linspace(0, x.shape[0] - 1, instants).astype(int)
    span = max(np.ptp(x), np.ptp(y), 1e-6)
    for k in idx:
        ax.plot(x[k], y[k], "-", color="0.5", lw=0.6)
        if n > 12:  # markers only: arrows of a long column hide each other
            ax.plot(x[k], y[k], ".", color="k", ms=2)
            continue
        ax.quiver(x[k], y[k], np.cos(th[k]), np.sin(th[k]), angles="xy", scale_units="xy", scale=25 / span,
                  width=0.004, color=["C3"] + ["k"] * (n - 1))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7)
    return fig


def input_norms(ds: xr.Dataset, bounds: np.ndarray, title: str):
    """‖uⁱ‖ of the leader and the followers with their guaranteed bounds (Fig. 3.6)."""
    fig, ax = _figure(title)
    t = ds["time"].values
    u = _nominal(ds, "u_norm")
    n = u.shape[1]
    show = range(n) if n <= 6 else [0, 1, n // 2, n - 1]
    for r in show:
        (line,) = ax.plot(t, u[:, r], lw=1.2, label=f"‖u‖ {'leader' if r == 0 else f'robot {r + 1}'}")
        ax.axhline(bounds[r], color=line.get_color(), ls="--", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[m/s²] (dashed: guaranteed bound)")
    ax.legend(fontsize=7)
    return fig


def follower_errors(ds: xr.Dataset, envelope_p: np.ndarray, title: str):
    """‖e_pⁱ(t)‖ of every robot against its certified bound (log scale)."""
    fig, ax = _figure(title)
    t = ds["time"].values
    ep = np.hypot(_nominal(ds, "ex"), _nominal(ds, "ey"))
    n = ep.shape[1]
    show = range(n) if n <= 6 else [0, 1, n // 2, n - 1]
    for r in show:
        (line,) = ax.semilogy(t, np.maximum(ep[:, r], 1e-16), lw=1.2, label=f"{'leader' if r == 0 else f'robot {r + 1}'}")
        ax.semilogy(t, np.maximum(envelope_p[:, r], 1e-16), "--", color=line.get_color(), lw=0.9)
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


def platoon_noise(ds: xr.Dataset, envelope_p: np.ndarray, claimed: float | None, title: str):
    """Per robot: the largest ‖e_p(t)‖ over all noise realisations against its certified
    envelope, and the bound Remark 3.3 states for every follower (log scale)."""
    fig, ax = _figure(title)
    t = ds["time"].values
    ep = np.hypot(ds["ex"].values, ds["ey"].values).max(axis=1)  # (T, n)
    n = ep.shape[1]
    floor = 1e-9
    for i in (range(n) if n <= 6 else [0, 1, n // 2, n - 1]):
        who = "leader" if i == 0 else f"follower {i}"
        ax.semilogy(t, np.maximum(ep[:, i], floor), color=f"C{i}", lw=1.2,
                    label=f"{who}: max over {ds.sizes['batch']} runs")
        ax.semilogy(t, np.maximum(envelope_p[:, i], floor), color=f"C{i}", ls="--", lw=0.9, label=f"{who}: certified")
    if claimed is not None:
        ax.axhline(claimed, color="k", ls=":", label=f"Remark 3.3 as stated = {claimed:.3g}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖e_p‖ [m]")
    ax.legend(fontsize=7, ncol=2)
    return fig


def error_against_envelope(ds: xr.Dataset, envelope: np.ndarray, radii: np.ndarray, title: str):
    """‖eⁱ(t)‖ of every robot (max over the batch) against its certified envelope and, for
    followers, Theorem 4.1's radius (4.14) (log scale)."""
    fig, ax = _figure(title)
    t = ds["time"].values
    e = ds["e_norm"].values.max(axis=1)
    floor = 1e-9
    for i in range(min(e.shape[1], 6)):
        who = "leader" if i == 0 else f"robot {i + 1}"
        ax.semilogy(t, np.maximum(e[:, i], floor), color=f"C{i}", lw=1.2, label=f"{who}: ‖e‖ simulated")
        ax.semilogy(t, np.maximum(envelope[:, i], floor), color=f"C{i}", ls="--", lw=0.9, label=f"{who}: certified")
        if i > 0 and radii[i] > 0:
            ax.axhline(radii[i], color=f"C{i}", ls=":", lw=0.9, label=f"{who}: radius (4.14) = {radii[i]:.3g}")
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
            ax.add_patch(Disc(tuple(d["center"]), d["radius"], color="0.35", alpha=0.8))
            lo = np.minimum(lo, np.array(d["center"]) - d["radius"])
            hi = np.maximum(hi, np.array(d["center"]) + d["radius"])
        else:  # a wall: the boundary line across the view, hatched on the blocked side
            p, m = np.array(d["point"]), np.array(d["normal"])
            t = np.array([-1.0, 1.0]) * float(np.linalg.norm(hi - lo) + np.linalg.norm(p - (lo + hi) / 2))
            line = p[None] + t[:, None] * np.array([-m[1], m[0]])[None]
            ax.plot(line[:, 0], line[:, 1], color="0.2", lw=2)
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
        line, = ax.plot(t, th[:, i], lw=1.4, label=f"Θ̂ robot {i + 1}")
        if summary.get("bound") and summary["bound"][i] is not None:
            ax.axhline(summary["bound"][i], color=line.get_color(), ls="--", lw=0.8)
        ax.axhline(summary["predecessor_u_max"][i], color=line.get_color(), ls=":", lw=0.8)
    ax.plot([], [], "k--", lw=0.8, label="σ-law bound")
    ax.plot([], [], "k:", lw=0.8, label="predecessor's max ‖u‖")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("Θ̂ [m/s²]")
    ax.legend(fontsize=8)
    return fig
