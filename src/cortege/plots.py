"""Figures of a run, as pure functions of a run dataset (no simulation, no solving here).

Each function returns a ``matplotlib.figure.Figure``; :func:`save_figure` writes it
atomically.  The tracking figures are the equivalents of the thesis's Figs 2.3–2.12.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402

from .results import write_atomic  # noqa: E402


def _figure(title: str):
    fig, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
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


def error_envelope(ds: xr.Dataset, envelope: np.ndarray | None, title: str):
    """‖e(t)‖ of every batch member against the certified envelope (log scale).

    envelope : shape (T,) for the nominal robot, or None when nothing is certified.
    """
    fig, ax = _figure(title)
    t = ds["time"].values
    e = ds["e_norm"].values[:, :, 0]
    ax.semilogy(t, e[:, 0], lw=1.4, label="‖e(t)‖ simulated")
    if e.shape[1] > 1:
        ax.semilogy(t, e[:, 1:], lw=0.5, color="C0", alpha=0.3)
    if envelope is not None:
        ax.semilogy(t, envelope, "C3--", label=r"certified bound $\sqrt{e_0^T P e_0/\lambda_{min}(P)}\,e^{-\alpha t/2}$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖e‖")
    ax.legend(fontsize=8)
    return fig


def save_figure(fig, path: str | Path) -> Path:
    """Write ``fig`` as PNG atomically and close it."""
    try:
        return write_atomic(path, lambda p: fig.savefig(p, format="png", dpi=110))
    finally:
        plt.close(fig)
