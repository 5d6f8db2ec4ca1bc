"""Run datasets (xarray) and atomic writing of results: run.nc, sweep.nc, summary.json, figures.

``run.nc`` and ``sweep.nc`` are NetCDF-4 (HDF5) files written through h5netcdf, following the
CF conventions 1.10 (https://cfconventions.org/Data/cf-conventions/cf-conventions-1.10/cf-conventions.html):
global ``Conventions``, ``title``, ``history``, ``source`` and ``references``; ``units`` and
``long_name`` on every variable and coordinate (``"1"`` for dimensionless values and counts);
numeric variables deflate-compressed (level :data:`COMPRESSION_LEVEL`, with the shuffle filter)
in chunks of about :data:`CHUNK_BYTES` along time (those under :data:`MIN_DEFLATE_BYTES`
contiguous); text as variable-length UTF-8 strings.  The HDF5 objects are written in the
format HDF5 1.8 reads (h5py's default, as netCDF-C's own files), so every netCDF-4 reader opens them.
:func:`write_dataset` is the one door to those files: it applies :func:`cf_attributes` and
refuses a dataset :func:`cf_problems` finds fault with.

Data layout of ``run.nc``: dimensions ``time``, ``batch``, ``robot``; variables ``x, y, theta, v``
(state), ``ex, ey, evx, evy`` (tracking error (2.2)), ``ux, uy, u_norm`` (applied planar
acceleration u of (2.5) and its norm), ``u_fb_norm`` (‖Ke‖, the part Theorem 2.2 bounds),
``a, omega`` (actual inputs), ``e_norm`` and ``x_ref, y_ref`` (reference); the scenario as TOML
text in the global attribute ``scenario_toml``.
"""

from __future__ import annotations

import datetime
import importlib.util
import json
import math
import os
import shlex
import sys
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import xarray as xr

from ._version import __version__
from .errors import CortegeError
from .simulator import Trajectory

_UMASK = os.umask(0)
os.umask(_UMASK)


#: elements of one slab of :func:`norm_last` (512 KB: it reads its slab once per component, so the
#: slab stays in cache)
NORM_SLAB = 1 << 16

#: the CF version the files follow
CONVENTIONS = "CF-1.10"
#: what every file cites: the thesis whose laws and theorems cortege implements
THESIS_REFERENCE = ("M. Aliakbar Golkar, Trajectory Tracking and Formation Control of a Platoon of Mobile Robots, "
                    "M.A.Sc. thesis, Department of Electrical and Computer Engineering, Concordia University, "
                    "Montréal, 2010")
#: deflate (zlib) level of every numeric variable, with HDF5's byte shuffle before it: on 10⁶ × 4
#: samples of a noisy trajectory level 1 wrote in 0.85 s to 77.4 % of the raw size, level 4 in
#: 1.02 s to 76.8 % (this machine); the samples' low bits are noise, so higher levels buy little
COMPRESSION_LEVEL = 1
#: the size a chunk aims at (HDF5's default chunk cache is 1 MiB): whole robots and batch members,
#: as many time samples as fit
CHUNK_BYTES = 1 << 20
#: numeric variables smaller than this are stored contiguous and not deflated: in the netCDF-4
#: (HDF5 1.8) format a chunked variable's index costs ~3 KB, more than deflate saves on them
MIN_DEFLATE_BYTES = 1 << 14
#: the most :func:`write_netcdf4` converts to a contiguous block at once (a whole number of chunks)
WRITE_SLAB_BYTES = 1 << 23
#: the CF standard names cortege uses, each checked against the CF standard name table; a variable
#: without a standard name in that table (a position in a local frame, a tracking error) has none
STANDARD_NAMES = {"time": "s"}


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


#: the long names of the per-run counters ``clipped_<name>`` (steps of the whole run, not samples)
COUNT_MEANINGS = {
    "u_max": "integration steps with the limit ||u|| <= u_max active (u saturated)",
    "a_max": "integration steps with the limit |a| <= a_max active",
    "omega_max": "integration steps with the limit |omega| <= omega_max active",
    "outside_layer": "integration steps with ||B^T P e|| outside the robust term's boundary layer (Remark 3.1)",
    "filter_active": "integration steps at which the safety filter changed u",
    "filter_infeasible": "integration steps at which the safety filter's constraints could not all be met",
    "safe_stop": "integration steps at which the safety filter fell back to its safe stop",
}

_E_NORM_COMMENT = ("e mixes positions (m) and velocities (m s-1), as the thesis's ||e|| does: the norm is taken "
                   "over the SI values and has no single physical unit")


def to_dataset(traj: Trajectory, ref_pos: np.ndarray | None = None, attrs: dict | None = None) -> xr.Dataset:
    """The recorded run as an ``xarray.Dataset`` with coordinates time, batch and robot, every
    variable and coordinate with CF ``units`` and ``long_name``.

    ref_pos : optional, shape (T, 2), or (T, robot, 2) for a team (one reference per robot): the
    reference position at the recorded times.
    A state with 6 components (a CACC platoon) adds ``u_filter_x, u_filter_y``, the filter states;
    with 5 (an adaptive robust gain) ``theta_hat``, the estimate Θ̂ᵢ.  A loop with a safety filter
    adds ``ux_nominal, uy_nominal`` (the laws' u) and ``u_correction_norm`` (‖u_filtered − u‖).
    Global attributes: ``dt``, ``n_steps``, ``record_every`` and ``attrs`` (None values left out).
    """
    dims = ("time", "batch", "robot")
    coords = {
        "time": ("time", traj.time, {"standard_name": "time", "long_name": "time since the start of the run",
                                     "units": "s", "axis": "T"}),
        "batch": ("batch", np.arange(traj.batch), {
            "long_name": "batch member (Monte-Carlo realisation); member 0 starts from the nominal initial state",
            "units": "1"}),
        "robot": ("robot", np.arange(1, traj.n_robots + 1), {
            "long_name": "robot number (in a platoon robot 1 leads and robot i follows robot i-1)", "units": "1"}),
    }
    s = traj.state
    data = {
        "x": (dims, s[..., 0], {"units": "m", "long_name": "robot position x in the plane's fixed frame"}),
        "y": (dims, s[..., 1], {"units": "m", "long_name": "robot position y in the plane's fixed frame"}),
        "theta": (dims, s[..., 2], {"units": "rad", "long_name": "robot heading theta, counter-clockwise from the "
                                                                 "x axis (integrated, not wrapped)"}),
        "v": (dims, s[..., 3], {"units": "m s-1", "long_name": "robot forward speed v (signed)"}),
    }
    if s.shape[-1] == 6:  # a CACC platoon: the filter state uᵢ (state components 4, 5)
        for k, axis in enumerate("xy"):
            data[f"u_filter_{axis}"] = (dims, s[..., 4 + k], {
                "units": "m s-2", "long_name": f"CACC filter state u_i, {axis} component (follower i commands u_i, "
                                               "plus the offset's second derivative with body-frame offsets, before "
                                               "saturation); robot 1, the leader: unused, 0"})
    if s.shape[-1] == 5:  # an adaptive robust gain: Θ̂ᵢ (state component 4)
        data["theta_hat"] = (dims, s[..., 4], {
            "units": "m s-2", "long_name": "adaptive robust gain estimate Theta_hat_i (Section 5.2); robot 1, the "
                                           "leader: unused"})
    out = traj.outputs
    if "e" in out:
        e = out["e"]
        what = ("e_px: x - x_r (2.2), for follower i x_i - x_(i-1) - d_x^i (3.4)",
                "e_py: y - y_r (2.2), for follower i y_i - y_(i-1) - d_y^i (3.4)",
                "e_vx: v cos(theta) - v_xr (2.3), for follower i relative to its predecessor (3.5)",
                "e_vy: v sin(theta) - v_yr (2.3), for follower i relative to its predecessor (3.5)")
        for i, name in enumerate(("ex", "ey", "evx", "evy")):
            data[name] = (dims, e[..., i], {"units": "m" if i < 2 else "m s-1",
                                            "long_name": f"tracking error the law measures, {what[i]}"})
        data["e_norm"] = (dims, norm_last(e), {"units": "1", "long_name": "norm ||e|| of the tracking error "
                                                                          "e = (e_px, e_py, e_vx, e_vy)",
                                               "comment": _E_NORM_COMMENT})
    if "u" in out:
        u = out["u"]
        for k, axis in enumerate("xy"):
            data[f"u{axis}"] = (dims, u[..., k], {"units": "m s-2", "long_name": f"applied planar acceleration u_{axis} "
                                                                                "(2.5), after filter and limits"})
        data["u_norm"] = (dims, norm_last(u), {"units": "m s-2", "long_name": "norm ||u|| of the applied planar "
                                                                              "acceleration"})
    if "u_fb" in out:
        data["u_fb_norm"] = (dims, norm_last(out["u_fb"]), {
            "units": "m s-2", "long_name": "norm ||K e|| of the feedback term (Theorem 2.2 bounds it by eta)"})
    if "w_norm" in out:  # an adaptive robust gain: what Θ̂ integrates
        data["w_norm"] = (dims, out["w_norm"][..., 0], {
            "units": "m s-2", "long_name": "norm of B^T P e as measured (the adaptive gain's rate input)"})
    if "u_nominal" in out:  # a safety filter: what the laws asked for, and how much the filter changed it
        for k, axis in enumerate("xy"):
            data[f"u{axis}_nominal"] = (dims, out["u_nominal"][..., k], {
                "units": "m s-2", "long_name": f"the control law's u_{axis}, before the safety filter"})
        data["u_correction_norm"] = (dims, norm_last(out["u_correction"]), {
            "units": "m s-2", "long_name": "norm of the safety filter's change of u (filtered - nominal)"})
    if "inputs" in out:
        data["a"] = (dims, out["inputs"][..., 0], {"units": "m s-2", "long_name": "unicycle input a, the forward "
                                                                                   "acceleration (2.1)"})
        data["omega"] = (dims, out["inputs"][..., 1], {"units": "rad s-1", "long_name": "unicycle input omega, the "
                                                                                         "turn rate (2.1)"})
    if ref_pos is not None:
        ref_dims = ("time",) if ref_pos.ndim == 2 else ("time", "robot")  # a team: one reference per robot
        whose = "each robot's own reference" if ref_pos.ndim == 3 else "the reference (a platoon's: the leader's)"
        for k, axis in enumerate("xy"):
            data[f"{axis}_ref"] = (ref_dims, ref_pos[..., k], {"units": "m", "long_name": f"position {axis}_r(t) of "
                                                                                           f"{whose}"})
    for name, counts in traj.counts.items():
        data[f"clipped_{name}"] = (("batch", "robot"), counts.astype(np.int32), {
            "units": "1", "long_name": COUNT_MEANINGS.get(name, f"integration steps with {name} active")})
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update({"dt": traj.dt, "n_steps": traj.n_steps, "record_every": traj.record_every})
    ds.attrs.update({k: v for k, v in (attrs or {}).items() if v is not None})
    return ds


def scenario_toml(scenario) -> str:
    """The scenario as TOML text: the keys it was given (defaults left out), so that
    ``parse_scenario(tomllib.loads(scenario_toml(sc))) == sc`` (comments and key order of the
    original file are not kept): :meth:`cortege.scenario.Scenario.to_toml`."""
    return scenario.to_toml()


# --------------------------------------------------------------------------- CF attributes
def invocation(argv: list[str] | None = None) -> str:
    """The command writing this process's files, for ``history``: ``cortege <arguments>`` when
    the process is the cortege command (the ``cortege`` script or ``python -m cortege.cli``),
    else ``python <argv> (cortege Python API)``."""
    argv = list(sys.argv if argv is None else argv)
    if not argv or not argv[0]:
        return "python, interactive (cortege Python API)"
    prog = Path(argv[0])
    if prog.name in ("cortege", "cortege.exe") or (prog.name == "cli.py" and prog.parent.name == "cortege"):
        return shlex.join(["cortege", *argv[1:]])
    return shlex.join(["python", *argv]) + " (cortege Python API)"


def netcdf_attribute(value, name: str = "attribute"):
    """``value`` as a netCDF attribute value, or None when it is to be left out (a None).

    A str stays a str; a bool becomes the int8 0 or 1 (netCDF has no boolean); an integer or a
    float a numpy scalar; a sequence of numbers a 1-D array; a dict, or a sequence of anything
    else, its JSON text.  Raises TypeError, naming ``name``, for a value of another type."""
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)):
        return np.int8(bool(value))
    if isinstance(value, str):
        return value
    if isinstance(value, (int, np.integer)):
        return np.int64(value)
    if isinstance(value, (float, np.floating)):
        return np.float64(value)
    if isinstance(value, np.ndarray) and value.ndim == 1 and value.dtype.kind in "iuf":
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        items = value.tolist() if isinstance(value, np.ndarray) else list(value)
        if items and all(isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))
                         for x in items):
            return np.asarray(items, dtype=float if any(isinstance(x, (float, np.floating)) for x in items) else np.int64)
        return json.dumps(items, ensure_ascii=False, default=_json_default)
    if isinstance(value, Mapping):
        return json.dumps(value, ensure_ascii=False, default=_json_default)
    raise TypeError(f"{name}: a {type(value).__name__} cannot be a netCDF attribute; give a str, a number or a list")


def _netcdf_attributes(attrs: Mapping, where: str) -> dict:
    out = {}
    for key, value in attrs.items():
        if key.startswith("_"):  # _FillValue and the like belong to the format layer
            out[key] = value
            continue
        converted = netcdf_attribute(value, f"{where} attribute {key!r}")
        if converted is not None:
            out[key] = converted
    return out


def cf_attributes(ds: xr.Dataset, *, missing: tuple[str, ...] = (), history: str | None = None,
                  title: str | None = None) -> xr.Dataset:
    """``ds`` (a shallow copy: the data are shared, ``ds`` itself is left as it is) with the CF
    global attributes and every attribute a valid netCDF attribute value (:func:`netcdf_attribute`).

    Sets ``Conventions`` (:data:`CONVENTIONS`), ``source`` ("cortege <version>") and ``references``
    (:data:`THESIS_REFERENCE`, unless ``ds`` has one); ``title`` when given (else ``ds``'s);
    appends the line "<ISO-8601 UTC time> <history or :func:`invocation`>" to ``history``.  The
    variables named in ``missing`` get a ``comment`` saying that NaN (their ``_FillValue``)
    means "not applicable"."""
    out = ds.copy(deep=False)
    for name in missing:
        if name in out.variables:
            var = out.variables[name]
            note = "NaN (the _FillValue): not applicable at this point (see `status`)"
            comment = var.attrs.get("comment") or ""
            if note not in comment:  # a dataset read back from such a file has it already
                var.attrs["comment"] = f"{comment}; {note}" if comment else note
    for name, var in out.variables.items():
        var.attrs = _netcdf_attributes(var.attrs, f"variable `{name}`")
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    line = f"{stamp} {history or invocation()}"
    attrs = _netcdf_attributes(out.attrs, "global")
    attrs["Conventions"] = CONVENTIONS
    if title is not None:
        attrs["title"] = title
    attrs["history"] = f"{attrs['history']}\n{line}" if attrs.get("history") else line
    attrs["source"] = f"cortege {__version__}"
    attrs.setdefault("references", THESIS_REFERENCE)
    out.attrs = attrs
    return out


def _valid_attribute(value) -> bool:
    if isinstance(value, (str, np.integer, np.floating)) and not isinstance(value, np.bool_):
        return True
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return True
    return isinstance(value, np.ndarray) and value.ndim == 1 and value.dtype.kind in "iuf"


def valid_units(units) -> bool:
    """Whether ``units`` can be a variable's CF ``units``: a non-blank string (a UDUNITS symbol,
    "1" when dimensionless or a count).  The one rule :func:`cf_problems` and sweep specs apply."""
    return isinstance(units, str) and bool(units.strip())


def cf_problems(ds: xr.Dataset) -> list[str]:
    """Everything in ``ds`` that keeps it from being a CF-1.10 file as cortege writes them, one
    sentence each naming the variable or attribute and the fix; empty when there is nothing.

    Checks: the global ``Conventions`` (:data:`CONVENTIONS`), ``title``, ``history`` and ``source``;
    on every variable and coordinate a ``long_name`` and, if it holds numbers, ``units`` ("1" when
    dimensionless); a ``standard_name`` only from :data:`STANDARD_NAMES` (names checked against the
    CF table) with its units; the ``time`` coordinate's ``standard_name = "time"``; text stored as
    str, not bytes; attribute values of netCDF types (no None, bool or dict)."""
    problems = []
    if ds.attrs.get("Conventions") != CONVENTIONS:
        problems.append(f"global attribute `Conventions` is {ds.attrs.get('Conventions')!r}, not {CONVENTIONS!r}")
    for key in ("title", "history", "source"):
        if not isinstance(ds.attrs.get(key), str) or not ds.attrs[key].strip():
            problems.append(f"no global attribute `{key}` (a non-empty string)")
    for key, value in ds.attrs.items():
        if not _valid_attribute(value):
            problems.append(f"global attribute `{key}` is a {type(value).__name__}; netCDF attributes are strings, "
                            "numbers or 1-D arrays of numbers")
    for name, var in ds.variables.items():
        kind = "coordinate" if name in ds.coords else "variable"
        attrs = var.attrs
        if not isinstance(attrs.get("long_name"), str) or not attrs["long_name"].strip():
            problems.append(f"{kind} `{name}` has no `long_name`; say what it holds")
        if var.dtype.kind in "biufc" and not valid_units(attrs.get("units")):
            problems.append(f"{kind} `{name}` has no `units`; give its UDUNITS symbol (\"1\" if dimensionless or a count)")
        if var.dtype.kind == "S":
            problems.append(f"{kind} `{name}` holds bytes; store text as str")
        if var.dtype.kind == "O" and not all(isinstance(x, str) for x in np.asarray(var.values).flat):
            problems.append(f"{kind} `{name}` holds Python objects that are not str")
        std = attrs.get("standard_name")
        if std is not None and std not in STANDARD_NAMES:
            problems.append(f"{kind} `{name}` has standard_name {std!r}, not one of the CF table's names cortege "
                            f"checked ({', '.join(sorted(STANDARD_NAMES))}); leave it out or check the table")
        elif std is not None and attrs.get("units") != STANDARD_NAMES[std]:
            problems.append(f"{kind} `{name}` (standard_name {std!r}) has units {attrs.get('units')!r}, not "
                            f"{STANDARD_NAMES[std]!r}")
        for key, value in attrs.items():
            if not key.startswith("_") and not _valid_attribute(value):
                problems.append(f"attribute `{key}` of {kind} `{name}` is a {type(value).__name__}; netCDF "
                                "attributes are strings, numbers or 1-D arrays of numbers")
    if "time" in ds.coords and ds["time"].attrs.get("standard_name") != "time":
        problems.append("coordinate `time` has no standard_name \"time\"")
    return problems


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


def write_dataset(path: str | Path, ds: xr.Dataset, missing: tuple[str, ...] = (), *,
                  history: str | None = None) -> Path:
    """Write ``ds`` atomically as a compressed CF-1.10 NetCDF-4 file (:func:`cf_attributes`, then
    :func:`write_netcdf4`); ``ds`` itself is not changed.

    Non-finite values are refused, except NaN in the variables named in ``missing``, where it
    means "not applicable" (their ``_FillValue``, and a ``comment`` says so); so is a dataset that
    :func:`cf_problems` finds fault with (ValueError listing every problem).  ``history``: the
    command to record (default :func:`invocation`)."""
    for name, var in ds.data_vars.items():
        if var.dtype.kind != "f":
            continue
        values = var.values
        if name in missing:
            if np.any(np.isinf(values)):
                raise ValueError(f"refusing to write infinite values of `{name}` to {path}")
        elif not np.all(np.isfinite(values)):
            raise ValueError(f"refusing to write non-finite values of `{name}` to {path}")
    out = cf_attributes(ds, missing=missing, history=history)
    problems = cf_problems(out)
    if problems:
        raise ValueError(f"refusing to write {path}: not a CF-1.10 dataset: " + "; ".join(problems))
    return write_atomic(path, lambda p: write_netcdf4(out, p, missing))


def chunk_shape(shape: tuple[int, ...], itemsize: int, target: int = CHUNK_BYTES) -> tuple[int, ...]:
    """HDF5 chunk of an array of ``shape``: the trailing axes whole and as many entries of the
    leading axis as fit in ``target`` bytes (at least one); when one entry of it is larger, the
    next axis is split likewise.  Every chunk dimension is ≥ 1 and at most the array's."""
    chunks = [max(1, n) for n in shape]
    for k in range(len(chunks)):
        rest = itemsize * math.prod(chunks[k + 1:])
        if rest * chunks[k] <= target:
            break
        chunks[k] = max(1, min(chunks[k], target // rest))
        if rest <= target:
            break
    return tuple(chunks)


def netcdf_encoding(ds: xr.Dataset, missing: tuple[str, ...] = ()) -> dict[str, dict]:
    """The h5netcdf encoding of every variable of ``ds``: numeric arrays of at least
    :data:`MIN_DEFLATE_BYTES` chunked by :func:`chunk_shape` and deflated (level
    :data:`COMPRESSION_LEVEL`, shuffled), smaller ones contiguous; text as variable-length str,
    uncompressed; a ``_FillValue`` (NaN) only on the floats in ``missing``."""
    enc = {}
    for name, var in ds.variables.items():
        e: dict = {}
        if var.dtype.kind in "OUS":
            e["dtype"] = str
        elif var.ndim and var.nbytes >= MIN_DEFLATE_BYTES:
            e.update(zlib=True, complevel=COMPRESSION_LEVEL, shuffle=True,
                     chunksizes=chunk_shape(var.shape, var.dtype.itemsize, CHUNK_BYTES))
        if var.dtype.kind != "f" or name not in missing:
            e["_FillValue"] = None
        enc[name] = e
    return enc


def write_netcdf4(ds: xr.Dataset, path: str | Path, missing: tuple[str, ...] = ()) -> None:
    """``ds`` as a NetCDF-4 file through h5netcdf, encoded by :func:`netcdf_encoding`, in bounded
    memory: each numeric variable is written from the dataset's own array in whole chunks along
    its first axis (a contiguous copy of at most :data:`WRITE_SLAB_BYTES`, or of one chunk row if
    larger), not converted whole (h5py would copy a strided view, such as a state component)."""
    if importlib.util.find_spec("h5py") is None:  # h5netcdf writes through it, and does not install it
        raise CortegeError("writing NetCDF-4 needs h5py: pip install \"h5netcdf[h5py]\"")
    store = _SlabStore.open(str(path), mode="w", format="NETCDF4")
    try:
        ds.dump_to_store(store, encoding=netcdf_encoding(ds, missing),
                         unlimited_dims=ds.encoding.get("unlimited_dims"))
    finally:
        store.close()


class _SlabTarget:
    """The write target of one variable: ``target[...] = source`` becomes one write per slab."""

    def __init__(self, target, chunks: tuple[int, ...] | None) -> None:
        self.target, self.chunks = target, chunks

    def __setitem__(self, key, value) -> None:
        value = np.asarray(value)
        if key is not Ellipsis or value.ndim == 0 or self.chunks is None or value.dtype.kind in "OUS":
            self.target[key] = value
            return
        row = value.dtype.itemsize * math.prod(value.shape[1:])
        rows = self.chunks[0] * max(1, WRITE_SLAB_BYTES // max(1, row * self.chunks[0]))
        for i in range(0, value.shape[0], rows):
            self.target[i:i + rows] = np.ascontiguousarray(value[i:i + rows])


class _SlabStore(xr.backends.H5NetCDFStore):
    """xarray's h5netcdf store, whose variables are written a slab at a time (:class:`_SlabTarget`)."""

    def prepare_variable(self, name, variable, check_encoding=False, unlimited_dims=None):
        target, source = super().prepare_variable(name, variable, check_encoding, unlimited_dims)
        return _SlabTarget(target, self.ds.variables[name].chunks), source


def summary_header(scenario) -> dict:
    """The fields every run's ``summary.json`` opens with."""

    return {"cortege_version": __version__, "scenario": scenario.name, "thesis": scenario.thesis,
            "description": scenario.description}


def write_run_files(out: str | Path, dataset: xr.Dataset, summary: dict, figures=None, report=None) -> list[Path]:
    """``run.nc``, the figures (``figures(out) -> {name: path}``, optional), the report
    (``report(out, figures) -> path``, optional) and ``summary.json``, each written atomically,
    the summary last: its presence marks a complete run.  A previous run's ``summary.json`` and
    ``report.html`` in ``out`` are removed first, so a write that fails half-way never leaves
    them describing files they do not belong to."""
    out = Path(out)
    for stale in ("summary.json", "report.html"):
        (out / stale).unlink(missing_ok=True)
    written = [write_dataset(out / "run.nc", dataset)]
    drawn = figures(out) if figures is not None else {}
    written += list(drawn.values())
    if report is not None:
        written.append(report(out, drawn))
    written.append(write_json(out / "summary.json", summary))
    return written


#: the kinds of file a run folder holds (what cortege run, --animate and cortege animate write)
RUN_FILE_SUFFIXES = (".nc", ".json", ".png", ".html", ".gif", ".mp4", ".webm")


def untouched_files(out: str | Path, since: float) -> list[Path]:
    """The files of a run folder's kinds (:data:`RUN_FILE_SUFFIXES`) in ``out`` last modified
    before ``since`` (a ``time.time()``): an earlier run's figures or animation beside this run's
    files.  Nothing is removed (they may be the user's)."""
    out = Path(out)
    if not out.is_dir():
        return []
    return sorted(f for f in out.iterdir()
                  if f.is_file() and f.suffix.lower() in RUN_FILE_SUFFIXES and f.stat().st_mtime < since)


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
