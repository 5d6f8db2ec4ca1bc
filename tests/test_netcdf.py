"""run.nc and sweep.nc: compressed NetCDF-4 (HDF5) files following CF-1.10, read back by xarray and
checked independently with h5py; values round-trip exactly, the scenario's TOML parses back to it."""

from __future__ import annotations

import json
import math
import re
import tomllib

import numpy as np
import pytest
import xarray as xr
from hypothesis import given, settings
from hypothesis import strategies as st

import cortege
from cortege import _toml
from cortege._version import __version__
from cortege.io import (CHUNK_BYTES, COMPRESSION_LEVEL, CONVENTIONS, MIN_DEFLATE_BYTES, cf_attributes, cf_problems, chunk_shape,
                        invocation, netcdf_attribute, scenario_toml, to_dataset, write_dataset)
from cortege.scenario import load_scenario, parse_scenario, shipped_path, shipped_scenarios

HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
ISO_UTC = r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ"


def _batch_dataset(T=400, B=7, R=3, S=6, seed=0):
    """A run dataset with every kind of variable to_dataset writes (CACC state, safety-filter
    outputs, every counter, a team reference) and a platoon's offsets, as run_dataset adds them."""
    from cortege.simulator import Trajectory

    rng = np.random.default_rng(seed)
    outs = {k: rng.standard_normal((T, B, R, n)) for k, n in
            (("e", 4), ("u", 2), ("u_fb", 2), ("inputs", 2), ("u_nominal", 2), ("u_correction", 2), ("w_norm", 1))}
    counts = {k: rng.integers(0, 9, (B, R)) for k in ("u_max", "a_max", "omega_max", "outside_layer",
                                                       "filter_active", "filter_infeasible", "safe_stop")}
    traj = Trajectory(np.arange(T) * 0.1, rng.standard_normal((T, B, R, S)), outs, counts, 0.01, 10 * (T - 1), 10)
    ds = to_dataset(traj, rng.standard_normal((T, R, 2)), attrs={"title": "a test run", "scenario": "tëst",
                                                                 "thesis": None})
    ds["dx"] = (("time", "robot"), rng.standard_normal((T, R)), {"units": "m", "long_name": "desired offset d_x"})
    return ds, traj


def _written(tmp_path, ds, **kw):
    path = write_dataset(tmp_path / "run.nc", ds, **kw)
    with xr.open_dataset(path) as f:
        return path, f.load()


def _assert_same_values(back: xr.Dataset, ds: xr.Dataset) -> None:
    assert set(back.variables) == set(ds.variables)
    for name, var in ds.variables.items():
        assert back[name].dims == var.dims, name
        if var.dtype.kind in "OU":  # text: str in memory, variable-length str in the file (numpy's U on reading)
            assert back[name].dtype.kind in "OU" and back[name].values.tolist() == var.values.tolist(), name
            continue
        assert back[name].dtype == var.dtype, name
        assert np.array_equal(back[name].values, var.values, equal_nan=var.dtype.kind == "f"), name


# --------------------------------------------------------------------------- a real run
@pytest.fixture(scope="module")
def noisy_run(tmp_path_factory):
    """Example 2.2 (Theorem 2.3, measurement noise) with 20 realisations, written as cortege run does."""
    text = shipped_path("example-2.2").read_text(encoding="utf-8").replace("batch = 1000", "batch = 20")
    result = cortege.run(text)
    out = tmp_path_factory.mktemp("run")
    result.write(out, figures=False)
    return result, out / "run.nc"


@pytest.mark.slow
def test_run_nc_is_compressed_cf_netcdf4_that_round_trips_exactly(noisy_run):
    result, path = noisy_run
    ds = result.dataset
    assert path.read_bytes()[:8] == HDF5_MAGIC  # NetCDF-4 is HDF5 (NetCDF 3 files open with b"CDF")
    with xr.open_dataset(path) as back:
        back.load()
    assert cf_problems(back) == []
    for name, var in back.variables.items():  # the checker's rule, stated once more without it
        assert var.attrs["long_name"].strip() and var.attrs["units"].strip(), name
    assert back["time"].attrs["standard_name"] == "time" and back["time"].attrs["units"] == "s"
    assert back["batch"].sizes["batch"] == 20 and "realisation" in back["batch"].attrs["long_name"]
    assert back["e_norm"].attrs["units"] == "1"
    g = back.attrs
    assert g["Conventions"] == "CF-1.10" == CONVENTIONS and g["source"] == f"cortege {__version__}"
    assert re.fullmatch(ISO_UTC + r" python .*\(cortege Python API\)", g["history"]), g["history"]
    assert "example-2.2" in g["title"] and "Example 2.2" in g["title"]
    assert "Concordia University" in g["references"] and g["references"].endswith("; Example 2.2")
    # compression on every numeric array but the smallest (contiguous), chunked along time
    big = [n for n, v in back.variables.items() if v.dtype.kind in "fi" and v.nbytes >= MIN_DEFLATE_BYTES]
    assert len(big) >= 15 and {"x", "e_norm", "u_fb_norm", "a", "omega"} <= set(big)
    for name in big:
        enc = back[name].encoding
        assert enc["zlib"] and enc["shuffle"] and enc["complevel"] == COMPRESSION_LEVEL, name
        assert enc["chunksizes"][1:] == back[name].shape[1:] and enc["chunksizes"][0] <= back.sizes["time"], name
    for name in set(back.variables) - set(big):  # time, x_ref, the counters: one chunk's index would cost more
        assert back[name].encoding.get("contiguous", True) and not back[name].encoding.get("zlib"), name
    raw = sum(v.nbytes for v in ds.variables.values())
    assert path.stat().st_size < 0.85 * raw, (path.stat().st_size, raw)
    # exactly the values in memory, the in-memory dataset untouched by the writer
    _assert_same_values(back, ds)
    for name, var in ds.variables.items():
        assert back[name].attrs == var.attrs, name
    assert "Conventions" not in ds.attrs and "history" not in ds.attrs
    # the scenario, as TOML text, is the scenario that ran; text comes back as str
    text = g["scenario_toml"]
    assert isinstance(text, str) and isinstance(g["title"], str)
    assert parse_scenario(tomllib.loads(text)) == result.scenario
    assert load_scenario(text).simulation.batch == 20


@pytest.mark.slow
def test_h5py_sees_deflate_shuffle_and_chunks(noisy_run):
    """An independent reader of the same file: the HDF5 filters and chunks as h5py reports them."""
    h5py = pytest.importorskip("h5py")
    _, path = noisy_run
    with h5py.File(path, "r") as f:
        x = f["x"]
        assert x.compression == "gzip" and x.compression_opts == COMPRESSION_LEVEL and x.shuffle
        assert x.chunks == chunk_shape(x.shape, 8)
        assert "_FillValue" not in x.attrs  # only the "not applicable" quantities of a sweep carry one
        assert f.attrs["Conventions"] in ("CF-1.10", b"CF-1.10")


# --------------------------------------------------------------------------- every variable, in memory
def test_every_variable_of_a_run_dataset_has_cf_attributes(tmp_path):
    ds, traj = _batch_dataset()
    assert cf_problems(cf_attributes(ds)) == []
    assert {f"clipped_{k}" for k in traj.counts} <= set(ds) and {"u_filter_x", "ux_nominal", "w_norm"} <= set(ds)
    _, back = _written(tmp_path, ds)
    _assert_same_values(back, ds)
    assert back.attrs["scenario"] == "tëst" and "thesis" not in back.attrs  # None is left out


def test_cf_problems_names_what_is_missing(tmp_path):
    ds, _ = _batch_dataset(T=20)
    bad = ds.copy()
    del bad["x"].attrs["units"]
    del bad["batch"].attrs["long_name"]
    bad["label"] = ("robot", np.array([b"a", b"b", b"c"]), {"long_name": "labels"})
    bad["time"].attrs["standard_name"] = "elapsed_time_of_the_run"
    problems = cf_problems(cf_attributes(bad))
    assert any("variable `x` has no `units`" in p for p in problems), problems
    assert any("coordinate `batch` has no `long_name`" in p for p in problems), problems
    assert any("`label` holds bytes" in p for p in problems), problems
    assert any("'elapsed_time_of_the_run'" in p for p in problems), problems
    assert 'coordinate `time` has no standard_name "time"' in problems and len(problems) == 5, problems
    assert cf_problems(cf_attributes(ds)) == []  # the copy's edits left the original as it was
    assert "no global attribute `title`" in " ".join(cf_problems(cf_attributes(ds.drop_attrs())))
    assert any("Conventions" in p for p in cf_problems(ds))  # before cf_attributes: not a CF file yet
    with pytest.raises(ValueError, match="not a CF-1.10 dataset: .*variable `x` has no `units`"):
        write_dataset(tmp_path / "bad.nc", bad)
    assert not list(tmp_path.iterdir())  # nothing written, no temporary left


def test_attributes_become_netcdf_types(tmp_path):
    ds, _ = _batch_dataset(T=10)
    ds.attrs |= {"flag": True, "nothing": None, "table": {"a": 1, "b": [1.5, None]}, "pair": [1, 2.5],
                 "names": ["a", "b"], "count": np.int64(3)}
    ds["x"].attrs["valid"] = False
    _, back = _written(tmp_path, ds)
    g = back.attrs
    assert g["flag"] == 1 and "nothing" not in g and g["count"] == 3
    assert json.loads(g["table"]) == {"a": 1, "b": [1.5, None]}
    np.testing.assert_array_equal(g["pair"], [1.0, 2.5])
    assert json.loads(g["names"]) == ["a", "b"]
    assert back["x"].attrs["valid"] == 0
    assert ds.attrs["flag"] is True  # the caller's dataset keeps its own values
    with pytest.raises(TypeError, match="global attribute 'odd': a object cannot be a netCDF attribute"):
        cf_attributes(ds.assign_attrs(odd=object()))
    assert netcdf_attribute(np.array([1, 2])).dtype.kind == "i"


def test_history_appends_a_line_per_write(tmp_path):
    ds, _ = _batch_dataset(T=10)
    first = write_dataset(tmp_path / "a.nc", ds, history="cortege run x --out y")
    with xr.open_dataset(first) as a:
        a.load()
    assert re.fullmatch(ISO_UTC + " cortege run x --out y", a.attrs["history"])
    with xr.open_dataset(write_dataset(tmp_path / "b.nc", a, history="again")) as b:
        lines = b.attrs["history"].splitlines()
    assert len(lines) == 2 and lines[0] == a.attrs["history"] and lines[1].endswith(" again")


def test_invocation_names_the_cortege_command():
    assert invocation(["/venv/bin/cortege", "run", "example-2.1a", "--out", "a b"]) == \
        "cortege run example-2.1a --out 'a b'"
    assert invocation(["/x/src/cortege/cli.py", "sweep", "s.toml"]) == "cortege sweep s.toml"
    assert invocation(["script.py", "-v"]) == "python script.py -v (cortege Python API)"
    assert invocation([""]).startswith("python, interactive")


# --------------------------------------------------------------------------- writing in bounded memory
def test_chunks_hold_whole_rows_within_the_target():
    for shape, itemsize in (((601, 1000, 1), 8), ((5, 2), 8), ((0, 3), 8), ((3, 10**6, 6), 8), ((7,), 4), ((), 8)):
        c = chunk_shape(shape, itemsize)
        assert len(c) == len(shape) and all(1 <= ci <= max(1, n) for ci, n in zip(c, shape)), (shape, c)
        assert itemsize * math.prod(c) <= max(CHUNK_BYTES, itemsize), (shape, c)
        # whole trailing rows whenever one fits, and the largest number of them
        row = itemsize * math.prod(shape[1:]) if shape else itemsize
        if shape and row <= CHUNK_BYTES:
            assert c[1:] == tuple(max(1, n) for n in shape[1:]) and c[0] == min(max(1, shape[0]), CHUNK_BYTES // row)
    assert chunk_shape((601, 1000, 1), 8) == (131, 1000, 1)
    assert chunk_shape((3, 10**6, 6), 8) == (1, 21845, 6)


@pytest.mark.parametrize("unlimited", [False, True])
def test_slab_writes_round_trip_exactly(tmp_path, monkeypatch, unlimited):
    """Many chunks and slabs per variable, the last ones partial; with NaN where it means 'not
    applicable', and (unlimited) a record dimension."""
    import cortege.io as cio

    monkeypatch.setattr(cio, "CHUNK_BYTES", 1000)
    monkeypatch.setattr(cio, "WRITE_SLAB_BYTES", 5000)
    ds, _ = _batch_dataset(T=397)
    ds["status_value"] = ("batch", np.where(np.arange(ds.sizes["batch"]) % 2, np.nan, 1.0),
                          {"units": "1", "long_name": "a quantity that may not apply"})
    if unlimited:
        ds.encoding["unlimited_dims"] = {"time"}
    _, back = _written(tmp_path, ds, missing=("status_value",))
    _assert_same_values(back, ds)
    assert back["x"].encoding["chunksizes"] == chunk_shape(ds["x"].shape, 8, 1000) == (5, 7, 3)
    assert math.isnan(back["status_value"].encoding["_FillValue"])
    assert "not applicable" in back["status_value"].attrs["comment"]
    assert "comment" not in ds["status_value"].attrs  # said in the file, not added to the caller's dataset
    if unlimited:
        assert back.encoding["unlimited_dims"] == {"time"}


def test_run_nc_is_written_without_a_copy_of_the_dataset(tmp_path, monkeypatch):
    import tracemalloc

    import cortege.io as cio

    monkeypatch.setattr(cio, "CHUNK_BYTES", 1 << 17)
    monkeypatch.setattr(cio, "WRITE_SLAB_BYTES", 1 << 17)  # slabs of one chunk (≤ 128 KiB)
    ds, _ = _batch_dataset(T=1000, B=20, R=6, S=4)
    size = sum(v.nbytes for v in ds.variables.values())  # ≈ 18 MB
    one = ds["x"].nbytes  # 0.96 MB, a strided view of the state
    write_dataset(tmp_path / "warm.nc", ds.isel(time=slice(0, 2)))  # imports and HDF5's own set-up
    tracemalloc.start()
    try:
        write_dataset(tmp_path / "run.nc", ds)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # a chunk at a time: less than half of one variable (h5py converting a strided view whole would
    # copy all of it; scipy's NetCDF 3 writer kept the whole dataset, ≥ 1×)
    assert peak < 0.5 * one < 0.03 * size, (peak, one, size)


# --------------------------------------------------------------------------- the scenario as TOML
@pytest.mark.parametrize("name", shipped_scenarios())
def test_every_shipped_scenario_round_trips_through_its_toml(name):
    sc = load_scenario(name)
    text = scenario_toml(sc)
    assert parse_scenario(tomllib.loads(text)) == sc
    assert f'name = "{name}"' in text.splitlines()[0]


_scalars = (st.booleans() | st.integers(-2**63, 2**63 - 1) | st.floats(allow_nan=False)
            | st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=12))
_keys = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs",)), min_size=1, max_size=8)
_values = st.recursive(_scalars, lambda inner: st.lists(inner, max_size=3)
                       | st.dictionaries(_keys, inner, max_size=3), max_leaves=12)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(_keys, _values, max_size=5))
def test_toml_writer_is_the_inverse_of_tomllib(data):
    assert tomllib.loads(_toml.dumps(data)) == data


def test_toml_writer_refuses_what_toml_cannot_hold():
    with pytest.raises(TypeError, match="TOML has no null: design.gain is None"):
        _toml.dumps({"design": {"gain": None}})
    with pytest.raises(TypeError, match="cannot write a.b .*set.* as TOML"):
        _toml.dumps({"a": {"b": {1, 2}}})
    assert tomllib.loads(_toml.dumps({"x": [math.inf, -math.inf]})) == {"x": [math.inf, -math.inf]}
    assert math.isnan(tomllib.loads(_toml.dumps({"x": math.nan}))["x"])


# --------------------------------------------------------------------------- sweep.nc
SWEEP = """
scenario = "example-4.1"
simulate = false

[parameters]
"delay.mean" = { values = [0.1, 0.45] }
"delay.amplitude" = { values = [0.0, 0.5] }
"""


@pytest.mark.slow
def test_sweep_nc_is_cf_netcdf4_with_status_as_str(tmp_path, monkeypatch):
    import cortege.io as cio
    from cortege.sweep import load_spec, run_sweep

    monkeypatch.setattr(cio, "MIN_DEFLATE_BYTES", 0)  # 4 points are too few to deflate otherwise

    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(SWEEP, encoding="utf-8")
    spec = load_spec(spec_path)
    res = run_sweep(spec, tmp_path / "out", workers=1, progress=False)
    path = tmp_path / "out" / "sweep.nc"
    assert path.read_bytes()[:8] == HDF5_MAGIC
    with xr.open_dataset(path) as back:
        back.load()
    assert cf_problems(back) == []
    status = back["status"].values
    assert status.dtype.kind in "OU" and all(isinstance(s, str) for s in status.flat)  # not bytes
    # amplitude 0.5 > mean makes τ negative: an invalid point, named by its error's type
    assert status.tolist() == [["ok", "ScenarioError"], ["ok", "ScenarioError"]]
    assert back["delay_mean"].attrs["units"] == "s" and "delay.mean" in back["delay_mean"].attrs["long_name"]
    assert back["certified"].attrs["units"] == "1" and back["bound"].attrs["units"] == "m"
    assert math.isnan(back["bound"].encoding["_FillValue"]) and back["certified"].encoding["zlib"]
    _assert_same_values(back, res.dataset)
    assert load_spec(spec_path) == spec.model_validate(tomllib.loads(back.attrs["sweep_toml"]))
    assert parse_scenario(tomllib.loads(back.attrs["scenario_toml"])) == load_scenario("example-4.1")
    assert back.attrs["title"].startswith("cortege sweep of example-4.1")


def test_a_sweep_parameter_needs_known_units(tmp_path):
    from cortege.errors import ScenarioError
    from cortege.sweep import load_spec, parameter_units

    path = tmp_path / "spec.toml"
    path.write_text(SWEEP.replace('"delay.amplitude" = { values = [0.0, 0.5] }',
                                  '"followers.boundary_layer" = { values = [0.01, 0.02] }'), encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"parameters.followers.boundary_layer: cortege does not know its units.*"
                                            r'units = "s"'):
        load_spec(path)
    path.write_text(SWEEP.replace('"delay.amplitude" = { values = [0.0, 0.5] }',
                                  '"followers.boundary_layer" = { values = [0.01, 0.02], units = "1" }'),
                    encoding="utf-8")
    spec = load_spec(path)
    assert parameter_units("followers.boundary_layer", spec.parameters["followers.boundary_layer"]) == "1"
    assert parameter_units("robots.1.x") == "m" and parameter_units("delay.mean") == "s"


def test_blank_sweep_units_are_refused_before_any_point_runs(tmp_path):
    from cortege.errors import ScenarioError
    from cortege.sweep import load_spec

    path = tmp_path / "spec.toml"
    path.write_text(SWEEP.replace('"delay.amplitude" = { values = [0.0, 0.5] }',
                                  '"followers.boundary_layer" = { values = [0.01, 0.02], units = " " }'),
                    encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"units.*UDUNITS"):
        load_spec(path)


def test_the_sweep_bound_has_the_units_of_what_it_bounds(tmp_path):
    """Theorem 2.3 bounds ||e_p|| (m), Remark 2.1 (``target = "velocity"``) ||e_v|| (m s-1)."""
    from cortege.sweep import collect, load_spec

    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(SWEEP, encoding="utf-8")
    spec = load_spec(spec_path)
    (tmp_path / "points").mkdir()  # no finished point: every quantity NaN, status "missing"
    position = collect(spec, tmp_path, {"design": {"target": "position"}})
    velocity = collect(spec, tmp_path, {"design": {"target": "velocity"}})
    assert position["bound"].attrs["units"] == "m" and velocity["bound"].attrs["units"] == "m s-1"
    assert set(position["status"].values.ravel()) == {"missing"}
