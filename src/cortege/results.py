"""Run datasets (xarray), measured metrics, and atomic writing of results.

Data layout of ``run.nc`` (NetCDF 3 through scipy, readable by every NetCDF tool):
dimensions ``time``, ``batch``, ``robot``; variables ``x, y, theta, v`` (state),
``ex, ey, evx, evy`` (tracking error (2.2)), ``ux, uy, u_norm`` (applied planar
acceleration u of (2.5) and its norm), ``u_fb_norm`` (‖Ke‖, the part Theorem 2.2
bounds), ``a, omega`` (actual inputs), ``e_norm`` and ``x_ref, y_ref`` (reference).
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import xarray as xr

from .analysis import verdict as V
from .simulate import Trajectory

_UMASK = os.umask(0)
os.umask(_UMASK)


def to_dataset(traj: Trajectory, ref_pos: np.ndarray | None = None, attrs: dict | None = None) -> xr.Dataset:
    """The recorded run as an ``xarray.Dataset`` with coordinates time, batch and robot.

    ref_pos : optional, shape (T, 2): the reference position at the recorded times.
    """
    dims = ("time", "batch", "robot")
    coords = {
        "time": ("time", traj.time, {"units": "s"}),
        "batch": ("batch", np.arange(traj.batch)),
        "robot": ("robot", np.arange(1, traj.n_robots + 1)),
    }
    s = traj.state
    data = {
        "x": (dims, s[..., 0], {"units": "m"}),
        "y": (dims, s[..., 1], {"units": "m"}),
        "theta": (dims, s[..., 2], {"units": "rad"}),
        "v": (dims, s[..., 3], {"units": "m/s"}),
    }
    out = traj.outputs
    if "e" in out:
        e = out["e"]
        for i, name in enumerate(("ex", "ey", "evx", "evy")):
            data[name] = (dims, e[..., i], {"units": "m" if i < 2 else "m/s"})
        data["e_norm"] = (dims, np.linalg.norm(e, axis=-1), {"long_name": "norm of the tracking error e"})
    if "u" in out:
        u = out["u"]
        data["ux"] = (dims, u[..., 0], {"units": "m/s2"})
        data["uy"] = (dims, u[..., 1], {"units": "m/s2"})
        data["u_norm"] = (dims, np.linalg.norm(u, axis=-1), {"units": "m/s2", "long_name": "norm of u"})
    if "u_fb" in out:
        data["u_fb_norm"] = (dims, np.linalg.norm(out["u_fb"], axis=-1), {"units": "m/s2", "long_name": "norm of Ke"})
    if "inputs" in out:
        data["a"] = (dims, out["inputs"][..., 0], {"units": "m/s2"})
        data["omega"] = (dims, out["inputs"][..., 1], {"units": "rad/s"})
    if ref_pos is not None:
        data["x_ref"] = (("time",), ref_pos[:, 0], {"units": "m"})
        data["y_ref"] = (("time",), ref_pos[:, 1], {"units": "m"})
    for name, counts in traj.counts.items():
        data[f"clipped_{name}"] = (("batch", "robot"), counts.astype(np.int32), {"long_name": f"steps with {name} active"})
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update({"dt": traj.dt, "n_steps": traj.n_steps, "record_every": traj.record_every})
    ds.attrs.update({k: v for k, v in (attrs or {}).items() if v is not None})
    return ds


# --------------------------------------------------------------------------- metrics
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


def noise_metrics(ds: xr.Dataset, certificate, noise, steady_state_fraction: float, robot: int = 0,
                  reasons=()) -> tuple[dict, list]:
    """Monte-Carlo check of a noisy run against a :class:`~cortege.design.noise.NoiseCertificate`.

    Per batch member (one noise realisation each) the largest ‖e_p‖ (‖e_v‖ for a
    velocity certificate) over the steady-state window; their distribution beside the
    certified bound (2.33), the same certificate evaluated on the noise's support
    (:meth:`~cortege.design.noise.NoiseCertificate.bound_for`), and their ratio.  Also
    checks every recorded sample against Lemma 2.1's envelope over time.

    Returns ``(metrics, rows)``: ``rows`` are the two :class:`cortege.analysis.verdict.BoundCheck` (the
    steady state against the bound on the noise's support, every sample against the envelope),
    not applicable for ``reasons``; the metrics' flags are those rows' comparisons.
    """
    t = ds["time"].values
    window = t >= t[-1] * (1.0 - steady_state_fraction)
    names = ("ex", "ey") if certificate.spec.target == "position" else ("evx", "evy")
    err = np.hypot(ds[names[0]].values[:, :, robot], ds[names[1]].values[:, :, robot])  # (T, batch)
    steady = err[window].max(axis=0)
    dist = distribution(steady)
    out = {"target": certificate.spec.target, "robot": robot + 1, "steady_state_window_s": [float(t[window][0]), float(t[-1])],
           "steady_state_error": dist, "certified": certificate.certified}
    if not certificate.certified:
        out["reason"] = "the gain is not certified for this noise; there is no bound to check"
        return out, []
    e0 = np.stack([ds[n].isel(time=0, robot=robot).values for n in ("ex", "ey", "evx", "evy")], axis=-1)
    env = certificate.envelope(e0, t, noise)  # (T, batch)
    tight = certificate.bound_for(noise)
    unit = " m" if certificate.spec.target == "position" else " m/s"
    steady_row = V.check(f"steady-state ‖e_{names[0][1:]}‖ within (2.33) on the noise's support", robot + 1, steady,
                         tight, reasons=reasons, unit=unit, rtol=0.0, atol=0.0)
    env_row = V.check("error within Lemma 2.1's envelope", robot + 1, err, env, reasons=reasons, unit=unit)
    out.update({
        "bound": certificate.bound,
        "bound_on_noise_support": tight,
        "ratio_max_to_bound": dist["max"] / certificate.bound,
        "ratio_max_to_bound_on_support": dist["max"] / tight,
        "runs_above_bound_in_steady_state": int(np.sum(steady >= certificate.bound)),
        "runs_above_support_bound_in_steady_state": steady_row.comparison.violations,
        "samples_above_envelope": env_row.comparison.violations,
        "max_error_to_envelope_ratio": env_row.comparison.ratio,
        "bound_respected": steady_row.comparison.holds and env_row.comparison.holds,
        "bound_status": "not applicable" if reasons else ("holds" if steady_row.comparison.holds and
                                                           env_row.comparison.holds else "violated"),
    })
    return out, [steady_row, env_row]


# --------------------------------------------------------------------------- writing
def write_atomic(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Write a file through ``write(tmp_path)`` and move it into place atomically.

    The temporary file sits in the destination's folder, so ``os.replace`` is atomic: an
    interrupted run leaves either the old file or the new one, never half of one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp creates 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"cannot write {type(obj).__name__} to JSON")


def dumps(obj) -> str:
    """JSON text of a summary; refuses NaN and infinity (nothing non-finite is written)."""
    return json.dumps(obj, indent=2, ensure_ascii=False, allow_nan=False, default=_json_default)


def write_json(path: str | Path, obj) -> Path:
    text = dumps(obj)
    return write_atomic(path, lambda p: p.write_text(text + "\n", encoding="utf-8"))


def write_dataset(path: str | Path, ds: xr.Dataset, missing: tuple[str, ...] = ()) -> Path:
    """Write ``ds`` as NetCDF atomically; non-finite values are refused, except NaN in the
    variables named in ``missing``, where it means "not applicable" (and says so in the
    variable's attributes)."""
    for name, var in ds.data_vars.items():
        if var.dtype.kind != "f":
            continue
        values = var.values
        if name in missing:
            if np.any(np.isinf(values)):
                raise ValueError(f"refusing to write infinite values of `{name}` to {path}")
            var.attrs["missing_value_meaning"] = "NaN: not applicable at this point (see `status`)"
        elif not np.all(np.isfinite(values)):
            raise ValueError(f"refusing to write non-finite values of `{name}` to {path}")
    return write_atomic(path, lambda p: ds.to_netcdf(p, engine="scipy", format="NETCDF3_64BIT"))


def summary_header(scenario) -> dict:
    """The fields every run's ``summary.json`` opens with."""
    from . import __version__

    return {"cortege_version": __version__, "scenario": scenario.name, "thesis": scenario.thesis,
            "description": scenario.description}


def write_run_files(out: str | Path, dataset: xr.Dataset, summary: dict, figures=None) -> list[Path]:
    """``run.nc``, the figures (``figures(out) -> {name: path}``, optional) and ``summary.json``,
    each written atomically, the summary last (its presence marks a complete run)."""
    out = Path(out)
    written = [write_dataset(out / "run.nc", dataset)]
    if figures is not None:
        written += list(figures(out).values())
    written.append(write_json(out / "summary.json", summary))
    return written
