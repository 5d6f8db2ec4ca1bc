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


#: elements of one slab of the run.nc writer (8 MB of float64) and of :func:`norm_last` (512 KB: it
#: reads its slab once per component, so the slab stays in cache)
SLAB = 1 << 20
NORM_SLAB = 1 << 16


def norm_last(a: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(a, axis=-1)`` bit for bit — √(((a₀² + a₁²) + a₂²) + …), the order numpy's
    reduction adds in — in slabs along the first axis, so that no temporary of ``a``'s size is made
    (numpy squares the whole array first) and it runs ~10× faster on a short last axis."""
    a = np.asarray(a, dtype=float)
    if a.ndim < 2 or a.shape[-1] == 0 or a.size == 0:
        return np.linalg.norm(a, axis=-1)
    out = np.empty(a.shape[:-1])
    rows = max(1, NORM_SLAB // max(1, a[0].size))
    sq = np.empty((min(rows, a.shape[0]),) + a.shape[1:-1])
    for i in range(0, a.shape[0], rows):
        c, o = a[i:i + rows], out[i:i + rows]
        np.multiply(c[..., 0], c[..., 0], out=o)
        for k in range(1, a.shape[-1]):
            s = sq[:c.shape[0]]
            np.multiply(c[..., k], c[..., k], out=s)
            o += s
        np.sqrt(o, out=o)
    return out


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
        data["e_norm"] = (dims, norm_last(e), {"long_name": "norm of the tracking error e"})
    if "u" in out:
        u = out["u"]
        data["ux"] = (dims, u[..., 0], {"units": "m/s2"})
        data["uy"] = (dims, u[..., 1], {"units": "m/s2"})
        data["u_norm"] = (dims, norm_last(u), {"units": "m/s2", "long_name": "norm of u"})
    if "u_fb" in out:
        data["u_fb_norm"] = (dims, norm_last(out["u_fb"]), {"units": "m/s2", "long_name": "norm of Ke"})
    if "w_norm" in out:  # an adaptive robust gain: what Θ̂ integrates
        data["w_norm"] = (dims, out["w_norm"][..., 0], {
            "units": "m/s2", "long_name": "norm of B^T P e as measured (the adaptive gain's rate input)"})
    if "u_nominal" in out:  # a safety filter: what the laws asked for, and how much the filter changed it
        for k, axis in enumerate("xy"):
            data[f"u{axis}_nominal"] = (dims, out["u_nominal"][..., k], {
                "units": "m/s2", "long_name": f"the control law's u_{axis}, before the safety filter"})
        data["u_correction_norm"] = (dims, norm_last(out["u_correction"]), {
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
    return write_atomic(path, lambda p: write_netcdf3(ds, p))


def write_netcdf3(ds: xr.Dataset, path: str | Path) -> None:
    """``ds.to_netcdf(path, engine="scipy", format="NETCDF3_64BIT")``, the same bytes, in bounded memory.

    scipy's NetCDF 3 writer keeps a big-endian copy of every variable in memory until the file is
    closed (it writes the whole file at once), so ``to_netcdf`` holds the dataset twice — for a
    batch run, as much again as the recorded samples.  Here xarray encodes and lays out the file
    as usual (:class:`_StreamingStore`), but each variable's data is written from the dataset's
    own array, a slab at a time, when scipy reaches it.  That uses scipy's private writer methods;
    if a scipy release lacks them, the plain ``to_netcdf`` writes the file (same bytes, more memory)."""
    try:
        from scipy.io._netcdf import netcdf_file
    except ImportError:  # pragma: no cover - scipy moved it
        netcdf_file = None
    if netcdf_file is None or not all(hasattr(netcdf_file, m) for m in ("_write_var_data", "_pack_begin",
                                                                        "_write_var_padding")):
        ds.to_netcdf(path, engine="scipy", format="NETCDF3_64BIT")  # pragma: no cover - scipy changed
        return
    unlimited = ds.encoding.get("unlimited_dims")
    with open(path, "wb") as f:
        store = _StreamingStore(f, mode="w", format="NETCDF3_64BIT")
        try:
            ds.dump_to_store(store, unlimited_dims=unlimited)
        finally:
            store.close()  # scipy writes the header and (through _write_var_data) the data now


class _Deferred:
    """The write target of one variable: remembers the array xarray assigns instead of copying it."""

    def __init__(self, sources: dict, name: str) -> None:
        self.sources, self.name = sources, name

    def __setitem__(self, key, value) -> None:
        if key is not Ellipsis:
            raise NotImplementedError("run.nc variables are written whole")
        self.sources[self.name] = value


class _StreamingStore(xr.backends.ScipyDataStore):
    """A ScipyDataStore whose fixed-size variables hold no data: scipy's variable gets a zero-stride
    placeholder of the right shape and type (all its header needs), and the data is written from
    the source array, in slabs, converted to big-endian exactly as scipy's own assignment would."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.sources: dict = {}
        nc = self.ds
        fallback = nc._write_var_data

        def write_var_data(name: str) -> None:
            var = nc.variables[name]
            src = self.sources.get(name)
            if src is None:
                return fallback(name)
            here = nc.fp.tell()  # what scipy's _write_var_data does first: the variable's begin offset
            nc.fp.seek(var._begin)
            nc._pack_begin(here)
            nc.fp.seek(here)
            src = np.asarray(src)
            big = var.data.dtype
            if src.ndim == 0:
                nc.fp.write(np.asarray(src, dtype=big).tobytes())
            else:
                rows = max(1, SLAB // max(1, src[0].size))
                for i in range(0, src.shape[0], rows):
                    nc.fp.write(np.ascontiguousarray(src[i:i + rows], dtype=big).tobytes())
            nc._write_var_padding(var, var._vsize - src.size * var.itemsize())

        # an instance attribute (scipy calls self._write_var_data(name)); through __dict__, since
        # netcdf_file.__setattr__ would also make it a global attribute of the file
        nc.__dict__["_write_var_data"] = write_var_data

    def prepare_variable(self, name, variable, *args, **kwargs):
        target, data = super().prepare_variable(name, variable, *args, **kwargs)
        var = self.ds.variables[name]
        if var.isrec or getattr(data, "shape", None) != var.data.shape:
            return target, data  # a record variable (unlimited dimension): scipy's own, in-memory path
        var.__dict__["data"] = np.broadcast_to(np.zeros((), var.data.dtype), var.data.shape)  # frees scipy's copy
        return _Deferred(self.sources, name), data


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
