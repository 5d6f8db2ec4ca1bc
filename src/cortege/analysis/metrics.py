"""Measured quantities of a run's dataset, per robot (worst case over the batch)."""

from __future__ import annotations

import numpy as np
import xarray as xr


#: samples (time × batch × robot) per slab of :func:`tracking_metrics`
SLAB = 1 << 19


def time_slabs(ds: xr.Dataset, size: int = SLAB):
    """Slices of the time axis with about ``size`` samples (time × batch × robot) each."""
    n = ds.sizes["time"]
    rows = max(1, size // max(1, ds.sizes.get("batch", 1) * ds.sizes.get("robot", 1)))
    return [slice(i, min(i + rows, n)) for i in range(0, n, rows)]


def min_abs(a) -> float:
    """``np.abs(a).min()`` (NaN if any is NaN), a slab of the first axis at a time."""
    a = np.asarray(a, dtype=float)
    if a.ndim == 0 or a.size == 0:
        return float(np.abs(a).min())
    rows = max(1, SLAB // max(1, a[0].size))
    return float(np.min([np.abs(a[i:i + rows]).min() for i in range(0, a.shape[0], rows)]))


def tracking_metrics(ds: xr.Dataset, steady_state_fraction: float) -> dict:
    """Measured quantities of a tracking run, per robot (worst case over the batch).

    ``steady_state_*`` is the largest error over the last ``steady_state_fraction`` of
    the horizon; ``final_*`` the error at the last recorded instant.  Maxima and minima skip NaN
    (as xarray's reductions do); they are taken slab by slab along time (the same numbers, no
    temporary of the recording's size).
    """
    t = ds["time"].values
    window = t >= t[-1] * (1.0 - steady_state_fraction)
    dims = ("time", "batch", "robot")
    ex, ey, evx, evy, v, u_norm, fb_norm, e_norm = (
        ds[n].transpose(*dims).values for n in ("ex", "ey", "evx", "evy", "v", "u_norm", "u_fb_norm", "e_norm"))
    acc: dict[str, np.ndarray] = {}

    def fold(name, values, reduce=np.fmax):  # running max (min) over time and batch, per robot
        r = reduce.reduce(values.reshape(-1, values.shape[-1]), axis=0)
        acc[name] = r if name not in acc else reduce(acc[name], r)

    for sl in time_slabs(ds):
        w = window[sl]
        fold("max_u_norm", u_norm[sl])
        fold("max_feedback_norm", fb_norm[sl])
        if w.any():
            fold("steady_state_position_error", np.hypot(ex[sl][w], ey[sl][w]))
            fold("steady_state_velocity_error", np.hypot(evx[sl][w], evy[sl][w]))
        fold("max_abs_position_error_component", np.maximum(abs(ex[sl]), abs(ey[sl])))
        fold("max_abs_velocity_error_component", np.maximum(abs(evx[sl]), abs(evy[sl])))
        fold("min_speed", v[sl], np.fmin)
    per_robot = {
        "max_u_norm": acc["max_u_norm"],
        "max_feedback_norm": acc["max_feedback_norm"],
        "initial_error_norm": np.fmax.reduce(e_norm[0], axis=0),
        "final_error_norm": np.fmax.reduce(e_norm[-1], axis=0),
        "final_position_error": np.fmax.reduce(np.hypot(ex[-1], ey[-1]), axis=0),
        "steady_state_position_error": acc["steady_state_position_error"],
        "steady_state_velocity_error": acc["steady_state_velocity_error"],
        "max_abs_position_error_component": acc["max_abs_position_error_component"],
        "max_abs_velocity_error_component": acc["max_abs_velocity_error_component"],
        "min_speed": acc["min_speed"],
    }
    metrics = {k: v.tolist() for k, v in per_robot.items()}
    n_steps = int(ds.attrs["n_steps"])
    metrics["saturation"] = {
        name.removeprefix("clipped_"): {
            "steps_active": ds[name].sum("batch").values.tolist(),
            "fraction_of_steps": (ds[name].sum("batch").values / (n_steps * ds.sizes["batch"])).tolist(),
        }
        for name in ds.data_vars
        if name.startswith("clipped_")
    }
    metrics["steady_state_window_s"] = [float(t[window][0]), float(t[-1])]
    return metrics


QUANTILES = (0.5, 0.9, 0.99)


def distribution(values: np.ndarray) -> dict:
    """Max, mean and quantiles of a sample (e.g. one steady-state error per noise realisation)."""
    v = np.asarray(values, dtype=float).ravel()
    return {
        "runs": int(v.size),
        "max": float(v.max()),
        "mean": float(v.mean()),
        "min": float(v.min()),
        "quantiles": {f"q{int(round(q * 100))}": float(np.quantile(v, q)) for q in QUANTILES},
    }
