"""Run datasets (xarray) and atomic writing of results: run.nc, summary.json, figures.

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

from ._version import __version__
from .errors import CortegeError
from .simulator import Trajectory

_UMASK = os.umask(0)
os.umask(_UMASK)


def to_dataset(traj: Trajectory, ref_pos: np.ndarray | None = None, attrs: dict | None = None) -> xr.Dataset:
    """The recorded run as an ``xarray.Dataset`` with coordinates time, batch and robot.

    ref_pos : optional, shape (T, 2), or (T, robot, 2) for a team (one reference per robot): the
    reference position at the recorded times.
    A state with 6 components (a CACC platoon) adds ``u_filter_x, u_filter_y``, the filter states;
    with 5 (an adaptive robust gain) ``theta_hat``, the estimate Θ̂ᵢ.  A loop with a safety filter
    adds ``ux_nominal, uy_nominal`` (the laws' u) and ``u_correction_norm`` (‖u_filtered − u‖).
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
    if s.shape[-1] == 6:  # a CACC platoon: the filter state uᵢ (state components 4, 5)
        for k, axis in enumerate("xy"):
            data[f"u_filter_{axis}"] = (dims, s[..., 4 + k], {
                "units": "m/s2", "long_name": f"CACC filter state u_i, {axis} component (follower i commands u_i, "
                                             "plus the offset's second derivative with body-frame offsets, before "
                                             "saturation); robot 1, the leader: unused, 0"})
    if s.shape[-1] == 5:  # an adaptive robust gain: Θ̂ᵢ (state component 4)
        data["theta_hat"] = (dims, s[..., 4], {
            "units": "m/s2", "long_name": "adaptive robust gain estimate Theta_hat_i (Section 5.2); robot 1, the "
                                         "leader: unused"})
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
    if "w_norm" in out:  # an adaptive robust gain: what Θ̂ integrates
        data["w_norm"] = (dims, out["w_norm"][..., 0], {
            "units": "m/s2", "long_name": "norm of B^T P e as measured (the adaptive gain's rate input)"})
    if "u_nominal" in out:  # a safety filter: what the laws asked for, and how much the filter changed it
        for k, axis in enumerate("xy"):
            data[f"u{axis}_nominal"] = (dims, out["u_nominal"][..., k], {
                "units": "m/s2", "long_name": f"the control law's u_{axis}, before the safety filter"})
        data["u_correction_norm"] = (dims, np.linalg.norm(out["u_correction"], axis=-1), {
            "units": "m/s2", "long_name": "norm of the safety filter's change of u (filtered - nominal)"})
    if "inputs" in out:
        data["a"] = (dims, out["inputs"][..., 0], {"units": "m/s2"})
        data["omega"] = (dims, out["inputs"][..., 1], {"units": "rad/s"})
    if ref_pos is not None:
        ref_dims = ("time",) if ref_pos.ndim == 2 else ("time", "robot")  # a team: one reference per robot
        data["x_ref"] = (ref_dims, ref_pos[..., 0], {"units": "m"})
        data["y_ref"] = (ref_dims, ref_pos[..., 1], {"units": "m"})
    for name, counts in traj.counts.items():
        data[f"clipped_{name}"] = (("batch", "robot"), counts.astype(np.int32), {"long_name": f"steps with {name} active"})
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update({"dt": traj.dt, "n_steps": traj.n_steps, "record_every": traj.record_every})
    ds.attrs.update({k: v for k, v in (attrs or {}).items() if v is not None})
    return ds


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


def check_output_folder(out: str | Path, name: str = "--out") -> None:
    """Fail before any long work if the folder ``out`` cannot be written: one line naming the
    option or argument (``name``) and the folder.  Nothing is created."""
    out = Path(out)
    probe = out.absolute()
    while not probe.exists():  # the nearest folder that exists: nothing is created before the run ends
        probe = probe.parent
    if not probe.is_dir():
        raise CortegeError(f"{name} {out}: {probe} is a file, not a folder; choose another {name}")
    try:
        with tempfile.NamedTemporaryFile(dir=probe, prefix=".cortege-probe-"):
            pass
    except OSError as exc:
        raise CortegeError(f"{name} {out}: cannot write in {probe} ({exc.strerror or exc}); choose another {name}") from None
