"""Parameter sweeps and Monte Carlo over scenario parameters, resumable, local or on Dask.

A sweep spec (TOML) names a base scenario and the parameters to vary, each a dotted path
into the scenario file (``"delay.mean"``, ``"followers.alpha"``, ``"formation.dwell"``)::

    scenario = "example-4.1"          # a shipped scenario, or a path to a TOML file
    mode = "grid"                     # grid (every combination) | random (samples points)
    samples = 20                      # random mode only
    seed = 0
    simulate = true                   # false: certificates only

    [parameters]
    "delay.mean" = { start = 0.1, stop = 0.4, num = 7 }
    "delay.amplitude" = { values = [0.0, 0.05, 0.1] }

Each point is evaluated by :func:`evaluate_point` — the design the scenario names, its
certificate (certified or not, and the bound it gives), and unless ``simulate = false``
the simulation with the measured quantities — and written atomically to
``OUT/points/<key>.json`` as soon as it finishes.  A re-run skips points whose file exists,
so an interrupted sweep (Ctrl-C, a lost worker) resumes where it stopped.  When all points
are done they are collected into ``OUT/sweep.nc`` (an xarray Dataset: one dimension per
parameter in grid mode, ``sample`` in random mode; a compressed CF-1.10 NetCDF-4 file, see
:mod:`cortege.io`, with each parameter's units from :data:`PARAMETER_UNITS` or its own
``units = "..."`` key) and, for two-parameter grids, a heat map of the simulated quantity
with the certified region outlined (``OUT/sweep.png``).

Engines: ``processes`` (default; a local process pool) or a Dask distributed cluster
(``scheduler = "tcp://…"`` or ``--scheduler``; the ``distributed`` extra).  Both run the same
function on the same points, so they give the same Dataset.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import tomllib
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from . import plots
from . import errors
from .errors import CortegeError, InfeasibleDesign, ScenarioError, SolverFailure
from ._toml import dumps as toml_dumps
from .io import dumps, valid_units, write_atomic, write_dataset
from .runs import kind_of
from .scenario import parse_scenario, shipped_path

#: the scalar quantities every point reports (NaN when not applicable)
#: ``certified``: every certificate the run relies on holds (the run's verdict, as ``cortege run`` says);
#: ``envelope_respected``: every bound that applies held (``verdict.bounds_hold``);
#: ``bounds_applicable``: every bound the run reports applies (``verdict.bounds_applicable``)
QUANTITIES = ("certified", "bound", "simulated_error", "simulated_growth", "max_u_norm", "envelope_respected",
              "bounds_applicable", "min_separation", "intervention_rate")

#: the CF attributes of each quantity in ``sweep.nc`` (NaN, the ``_FillValue``: not applicable)
QUANTITY_ATTRS = {
    "certified": {"units": "1", "long_name": "1 if every certificate the run relies on holds (the run's verdict), "
                                             "else 0"},
    "bound": {"units": "m", "long_name": "the certified bound on the steady-state error the run reports",
              "comment": "Theorem 2.3's bound on ||e_p|| (m); Theorem 4.1's radius (4.14) bounds ||e||, positions (m) "
                         "and velocities (m s-1) together, so ||e_p|| in m; a delayed platoon's point solves Theorem "
                         "4.1 for feasibility only, so its radius is a feasible point's, not the tightest radius "
                         "cortege run reports (NaN when the offsets switch: (4.14) does not hold across switches); "
                         "with [design] target = \"velocity\" Remark 2.1's bound is on ||e_v|| (m s-1)"},
    "simulated_error": {"units": "m", "long_name": "worst steady-state position error ||e_p|| over robots and batch "
                                                   "members"},
    "simulated_growth": {"units": "1", "long_name": "ratio of the follower's largest ||e|| over the last third of a "
                                                    "short run to that over the first third (above 1: it grows)"},
    "max_u_norm": {"units": "m s-2", "long_name": "largest norm ||u|| of the applied planar acceleration"},
    "envelope_respected": {"units": "1", "long_name": "1 if every bound that applies held, 0 if one was violated"},
    "bounds_applicable": {"units": "1", "long_name": "1 if every bound the run reports applies, else 0"},
    "min_separation": {"units": "m", "long_name": "smallest distance between two robots minus the safety radius D_s"},
    "intervention_rate": {"units": "1", "long_name": "fraction of robot-steps at which the safety filter changed u"},
}
STATUS_ATTRS = {"long_name": "outcome of the point: ok, missing (not computed yet), or the type of the error that "
                             "ended it (its message in points/<key>.json)"}

#: the units of the scenario keys a sweep may vary without giving ``units`` (docs/scenarios.md),
#: by dotted path, a list index written ``*`` (``robots.*.x`` stands for ``robots.0.x``, ...)
PARAMETER_UNITS = {
    **dict.fromkeys(("simulation.dt", "simulation.t_final", "simulation.record_interval"), "s"),
    "simulation.initial_spread": "m", "simulation.v_min": "m s-1",
    **dict.fromkeys(("simulation.batch", "simulation.seed", "simulation.steady_state_fraction"), "1"),
    **dict.fromkeys(("design.alpha", "followers.alpha", "delay.alpha", "delay.xi", "formation.rate"), "s-1"),
    **dict.fromkeys(("design.eta", "followers.eta"), "m s-2"),
    **dict.fromkeys(("delay.tau", "delay.mean", "delay.amplitude", "delay.low", "delay.high", "delay.period",
                     "formation.dwell", "formation.average_dwell", "followers.spacing.headway",
                     "followers.spacing.comm_delay"), "s"),
    "delay.frequency": "rad s-1", "delay.phase": "rad", "delay.rate": "1", "delay.rise": "1",
    **dict.fromkeys(("saturation.u_max", "saturation.a_max", "safety.acceleration"), "m s-2"),
    "saturation.omega_max": "rad s-1",
    **dict.fromkeys(("safety.radius", "safety.cutoff", "safety.margin"), "m"),
    "safety.gain": "s-1", "safety.bias": "1",
    "reference.radius": "m", "reference.angular_rate": "rad s-1",
    **dict.fromkeys(("robots.*.x", "robots.*.y"), "m"), "robots.*.theta": "rad", "robots.*.v": "m s-1",
}


def parameter_units(name: str, param: "ParameterSpec | None" = None) -> str | None:
    """The units of the swept scenario key ``name``: the parameter's own ``units``, else
    :data:`PARAMETER_UNITS`'s, else None (unknown)."""
    if param is not None and param.units is not None:
        return param.units
    return PARAMETER_UNITS.get(".".join("*" if k.isdigit() else k for k in name.split(".")))


def parameter_attrs(name: str, param: "ParameterSpec | None" = None) -> dict:
    """The CF attributes of a swept parameter's coordinate (or, in random mode, variable)."""
    return {"long_name": f"the scenario's {name}, as the sweep sets it", "units": parameter_units(name, param)}


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ParameterSpec(_Model):
    values: list[float] | None = None
    start: float | None = None
    stop: float | None = None
    num: int | None = Field(default=None, ge=1, le=10_000)
    low: float | None = None
    high: float | None = None
    log: bool = False
    #: the parameter's units in sweep.nc (a UDUNITS string, "1" if dimensionless), needed when
    #: :data:`PARAMETER_UNITS` does not know the key
    units: str | None = Field(default=None, min_length=1)

    @field_validator("units")
    @classmethod
    def _units(cls, units):
        if units is not None and not valid_units(units):
            raise ValueError("`units` must be a UDUNITS symbol such as \"s\" or \"m s-1\" (\"1\" if dimensionless); "
                             f"got {units!r}")
        return units

    @model_validator(mode="after")
    def _one_form(self):
        forms = [self.values is not None, self.start is not None or self.stop is not None or self.num is not None,
                 self.low is not None or self.high is not None]
        if sum(forms) != 1:
            raise ValueError("give `values`, or `start`/`stop`/`num` (a grid), or `low`/`high` (random sampling)")
        if forms[1] and None in (self.start, self.stop, self.num):
            raise ValueError("a grid needs all of `start`, `stop` and `num`")
        if forms[2] and None in (self.low, self.high):
            raise ValueError("random sampling needs both `low` and `high`")
        if self.log and any(x is not None and x <= 0 for x in (self.start, self.stop, self.low, self.high)):
            raise ValueError("`log = true` needs positive bounds")
        return self

    def grid(self) -> np.ndarray:
        if self.values is not None:
            return np.asarray(self.values, dtype=float)
        if self.start is not None:
            return (np.geomspace if self.log else np.linspace)(self.start, self.stop, self.num)
        raise ValueError("a `low`/`high` parameter can only be sampled (mode = \"random\")")

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        if self.low is None:
            return rng.choice(self.grid(), size=n)
        if self.log:
            return np.exp(rng.uniform(math.log(self.low), math.log(self.high), n))
        return rng.uniform(self.low, self.high, n)


class SweepSpec(_Model):
    scenario: str
    mode: str = Field(default="grid", pattern="^(grid|random)$")
    samples: int = Field(default=16, ge=1, le=10**6)
    seed: int = Field(default=0, ge=0)
    simulate: bool = True
    engine: str = Field(default="processes", pattern="^(processes|dask)$")
    workers: int | None = Field(default=None, ge=1, le=1024)
    scheduler: str | None = None
    parameters: dict[str, ParameterSpec] = Field(min_length=1)

    @model_validator(mode="after")
    def _grid_size(self):
        if self.mode == "grid":
            size = math.prod(p.grid().size for p in self.parameters.values())
            if size > 10**6:
                raise ValueError(f"the grid has {size} points; use mode = \"random\" or fewer values")
        return self


def load_spec(path: str | Path) -> SweepSpec:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such sweep spec") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    try:
        spec = SweepSpec.model_validate(data)
    except Exception as exc:  # pydantic ValidationError: first message, with the field
        errs = getattr(exc, "errors", lambda: [])()
        if errs:
            e = errs[0]
            loc = ".".join(str(x) for x in e["loc"])
            raise ScenarioError(f"{path}: {loc}: {e['msg'].removeprefix('Value error, ')}") from None
        raise
    base = _base_dict(spec.scenario, path.parent)
    for name, param in spec.parameters.items():
        first = param.values[0] if param.values is not None else (param.start if param.start is not None else param.low)
        data = _set(copy.deepcopy(base), name, float(first), check=True)
        try:  # a misspelt key fails every point the same way: say so now, not after the sweep
            parse_scenario(data)
        except ScenarioError as exc:
            if "unknown key" in str(exc):
                raise ScenarioError(f"{path}: parameter {name!r}: {exc}") from None
    check_units(spec, str(path))
    return spec


def check_units(spec: SweepSpec, source: str = "sweep") -> None:
    """Raise ScenarioError, before any point is evaluated, naming the first parameter whose units
    sweep.nc could not state (:func:`parameter_units`) and how to give them."""
    for name, param in spec.parameters.items():
        if parameter_units(name, param) is None:
            raise ScenarioError(f"{source}: parameters.{name}: cortege does not know its units (sweep.nc states "
                                f"them); add them to its table, e.g. \"{name}\" = {{ values = [...], units = \"s\" }} "
                                "(a UDUNITS string, \"1\" if dimensionless)")


def _base_dict(name: str, relative_to: Path | None = None) -> dict:
    candidates = [Path(name)]
    if relative_to is not None:
        candidates.insert(0, relative_to / name)
    candidates.append(shipped_path(name.removesuffix(".toml")))
    for c in candidates:
        if c.is_file():
            return tomllib.loads(c.read_text(encoding="utf-8"))
    raise ScenarioError(f"sweep: scenario {name!r} is neither a file nor a shipped scenario")


def _set(data: dict, dotted: str, value: float, check: bool = False) -> dict:
    keys = dotted.split(".")
    node = data
    for k in keys[:-1]:
        if isinstance(node, list):
            node = node[int(k)]
        elif k not in node:
            if check:
                raise ScenarioError(f"sweep: parameter {dotted!r}: the scenario has no [{k}] section")
            node[k] = {}
            node = node[k]
        else:
            node = node[k]
    last = keys[-1]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return data


def points(spec: SweepSpec) -> list[dict[str, float]]:
    """Every point of the sweep, as {parameter: value}, in a fixed order."""
    names = list(spec.parameters)
    if spec.mode == "grid":
        grids = [spec.parameters[n].grid() for n in names]
        return [dict(zip(names, map(float, combo))) for combo in itertools.product(*grids)]
    rng = np.random.default_rng(spec.seed)
    cols = [spec.parameters[n].sample(rng, spec.samples) for n in names]
    return [dict(zip(names, (float(c[i]) for c in cols))) for i in range(spec.samples)]


def point_key(point: dict[str, float]) -> str:
    text = json.dumps(point, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------- evaluation
def evaluate_point(base: dict, point: dict[str, float], simulate: bool = True, threads: int | None = None) -> dict:
    """Design, certify and (optionally) simulate the base scenario at one point, through its
    run kind's ``sweep_point`` (:class:`cortege.runs.protocol.RunKind`); with ``threads``, the
    simulation kernel's thread count in the calling thread first (numba's is per thread).

    Never raises for a bad point: an invalid or infeasible point is a result
    (``status``) like any other, so a sweep maps the whole region.
    """
    from .simulator import kernel

    if threads is not None:
        kernel.set_threads(threads)
    data = copy.deepcopy(base)
    for name, value in point.items():
        _set(data, name, value)
    data["name"] = data.get("name", "sweep")
    out = {q: math.nan for q in QUANTITIES} | {"status": "ok", "message": ""}
    try:
        sc = parse_scenario(data, "sweep point")
        try:
            out |= kind_of(sc).sweep_point(sc, simulate)
        except (InfeasibleDesign, SolverFailure):
            if simulate:
                raise
            out["certified"] = 0.0  # without simulation an infeasible design is an uncertified point
    except (CortegeError, ValueError) as exc:
        out["status"], out["message"] = type(exc).__name__, str(exc).splitlines()[0][:300]
    out["threads"] = kernel.threads()  # what this worker's simulations could use (points/*.json)
    return out


# --------------------------------------------------------------------------- running
def cores() -> int:
    """The cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return max(1, os.cpu_count() or 1)


def worker_threads(workers: int) -> int:
    """Kernel threads for each of ``workers`` concurrent workers on this machine: cores // workers, at
    least 1 (more threads than cores make the kernel's threads wait for each other)."""
    return max(1, cores() // max(1, workers))


SweepInterrupted = errors.SweepInterrupted  # where the CLI catches it (cortege.errors)


@dataclass(frozen=True)
class SweepResult:
    dataset: xr.Dataset
    computed: int
    reused: int
    out: Path


def _progress(total: int, initial: int, enabled: bool):
    """The sweep's progress over points (:mod:`cortege.progress`: a bar on a terminal, else a line
    every few seconds)."""
    from .progress import progress

    return progress(total, "sweep", unit="point", show=enabled, initial=initial)


def run_sweep(spec: SweepSpec, out: str | Path, *, spec_dir: Path | None = None, scheduler: str | None = None,
              workers: int | None = None, progress: bool = True) -> SweepResult:
    """Evaluate every point not already on disk, then collect ``sweep.nc`` (and the heat map)."""
    out = Path(out)
    check_units(spec)
    (out / "points").mkdir(parents=True, exist_ok=True)
    base = _base_dict(spec.scenario, spec_dir)
    pts = points(spec)
    todo = [(i, p) for i, p in enumerate(pts) if not (out / "points" / f"{point_key(p)}.json").exists()]
    scheduler = scheduler or spec.scheduler
    bar = _progress(len(pts), len(pts) - len(todo), progress)

    def save(p, res):
        res = {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in res.items()}
        write_atomic(out / "points" / f"{point_key(p)}.json",
                     lambda path: path.write_text(dumps({"point": p, "result": res}), encoding="utf-8"))
        bar.update(1)

    try:
        if not todo:
            pass
        elif scheduler or spec.engine == "dask":
            from dask.distributed import Client, as_completed as dask_completed

            try:
                client = Client(scheduler) if scheduler else Client(processes=True, n_workers=workers or spec.workers)
            except OSError as exc:
                raise CortegeError(f"sweep: cannot reach the Dask scheduler {scheduler!r} ({exc}); start one "
                                   "(`dask scheduler`) or leave out --scheduler to run on local processes") from None
            try:
                # numba's thread count is per thread: each task sets its own (cores over the cluster's task
                # slots, as for a cluster on this machine)
                info = client.scheduler_info().get("workers", {})
                slots = sum(int(w.get("nthreads", 1)) for w in info.values()) or 1
                futures = {client.submit(evaluate_point, base, p, spec.simulate, worker_threads(slots), pure=False): p
                           for _, p in todo}
                for fut in dask_completed(futures):
                    save(futures[fut], fut.result())
            finally:
                client.close()
        else:
            n = workers or spec.workers or None
            if n == 1 or len(todo) == 1:
                for _, p in todo:
                    save(p, evaluate_point(base, p, spec.simulate))
            else:
                # spawn, not fork: forking after numba's thread pool has started can deadlock the child;
                # each task gets its worker's share of the cores (evaluate_point's `threads`)
                n = n or cores()
                pool = ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"))
                try:
                    futures = {pool.submit(evaluate_point, base, p, spec.simulate, worker_threads(n)): p
                               for _, p in todo}
                    for fut in as_completed(futures):
                        save(futures[fut], fut.result())
                except BaseException:  # Ctrl-C included: drop the queue, keep what is saved
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise
                pool.shutdown()
    except KeyboardInterrupt:
        done = sum(1 for p in pts if (out / "points" / f"{point_key(p)}.json").exists())
        raise SweepInterrupted(f"sweep interrupted: {done} of {len(pts)} points saved in {out / 'points'}; "
                               "run the same command again to resume") from None
    finally:
        bar.close()
    ds = collect(spec, out, base)
    write_dataset(out / "sweep.nc", ds, missing=QUANTITIES)
    if spec.mode == "grid" and len(spec.parameters) == 2:
        plots.save_figure(plots.sweep_map(ds), out / "sweep.png")
    return SweepResult(ds, len(todo), len(pts) - len(todo), out)


def collect(spec: SweepSpec, out: Path, base: dict | None = None) -> xr.Dataset:
    """The finished points as a Dataset (grid: one dimension per parameter; random: ``sample``),
    with CF ``units`` and ``long_name`` on every variable and coordinate (:data:`QUANTITY_ATTRS`,
    :func:`parameter_attrs`), ``status`` as str, and the sweep spec (``sweep_toml``) and, given
    ``base``, the base scenario (``scenario_toml``) as TOML text."""
    pts = points(spec)
    rows = []
    for p in pts:
        path = out / "points" / f"{point_key(p)}.json"
        rows.append(json.loads(path.read_text(encoding="utf-8"))["result"] if path.exists() else None)
    names = list(spec.parameters)
    attrs = {"title": f"cortege sweep of {spec.scenario} over {', '.join(names)}",
             "scenario": spec.scenario, "sweep_mode": spec.mode, "simulate": int(spec.simulate),
             "certified_meaning": "certified: every certificate the run relies on holds (the run's verdict)",
             "sweep_toml": toml_dumps(spec.model_dump(exclude_unset=True, exclude_none=True))}
    if base is not None:
        attrs["scenario_toml"] = toml_dumps(base)
    status = np.array([r["status"] if r else "missing" for r in rows], dtype=object)
    data = {q: np.array([float(r[q]) if r and r[q] is not None else math.nan for r in rows]) for q in QUANTITIES}
    quantity_attrs = dict(QUANTITY_ATTRS)
    if base is not None and (base.get("design") or {}).get("target") == "velocity":  # Remark 2.1 bounds ||e_v||
        quantity_attrs["bound"] = {**QUANTITY_ATTRS["bound"], "units": "m s-1"}
    if spec.mode == "grid":
        shape = tuple(spec.parameters[n].grid().size for n in names)
        coords = {n.replace(".", "_"): (n.replace(".", "_"), spec.parameters[n].grid(), parameter_attrs(n, spec.parameters[n]))
                  for n in names}
        dims = tuple(coords)
        ds = xr.Dataset({q: (dims, v.reshape(shape), quantity_attrs[q]) for q, v in data.items()}, coords=coords,
                        attrs=attrs)
        ds["status"] = (dims, status.reshape(shape), STATUS_ATTRS)
    else:
        ds = xr.Dataset({q: (("sample",), v, quantity_attrs[q]) for q, v in data.items()},
                        coords={"sample": ("sample", np.arange(len(pts)), {"long_name": "random sample number",
                                                                           "units": "1"})}, attrs=attrs)
        for n in names:
            ds[n.replace(".", "_")] = (("sample",), np.array([p[n] for p in pts]), parameter_attrs(n, spec.parameters[n]))
        ds["status"] = (("sample",), status, STATUS_ATTRS)
    for n in names:
        ds.attrs[f"parameter_{n.replace('.', '_')}"] = n
    return ds
