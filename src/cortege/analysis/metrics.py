"""Measured quantities of a run's dataset, per robot (worst case over the batch)."""

from __future__ import annotations

import numpy as np
import xarray as xr


def tracking_metrics(ds: xr.Dataset, steady_state_fraction: float) -> dict:
    """Measured quantities of a tracking run, per robot (worst case over the batch).

    ``steady_state_*`` is the largest error over the last ``steady_state_fraction`` of
    the horizon; ``final_*`` the error at the last recorded instant.
    """
    t = ds["time"].values
    window = t >= t[-1] * (1.0 - steady_state_fraction)
    ep = np.hypot(ds["ex"], ds["ey"])
    ev = np.hypot(ds["evx"], ds["evy"])
    per_robot = {
        "max_u_norm": ds["u_norm"].max(("time", "batch")).values,
        "max_feedback_norm": ds["u_fb_norm"].max(("time", "batch")).values,
        "initial_error_norm": ds["e_norm"].isel(time=0).max("batch").values,
        "final_error_norm": ds["e_norm"].isel(time=-1).max("batch").values,
        "final_position_error": ep.isel(time=-1).max("batch").values,
        "steady_state_position_error": ep.isel(time=window).max(("time", "batch")).values,
        "steady_state_velocity_error": ev.isel(time=window).max(("time", "batch")).values,
        "max_abs_position_error_component": np.maximum(abs(ds["ex"]), abs(ds["ey"])).max(("time", "batch")).values,
        "max_abs_velocity_error_component": np.maximum(abs(ds["evx"]), abs(ds["evy"])).max(("time", "batch")).values,
        "min_speed": ds["v"].min(("time", "batch")).values,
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
