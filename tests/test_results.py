import json

import numpy as np
import pytest
import xarray as xr

from cortege.io import dumps, write_atomic, write_dataset, write_json


def test_atomic_write_leaves_nothing_when_interrupted(tmp_path):
    target = tmp_path / "out" / "file.txt"
    write_atomic(target, lambda p: p.write_text("old"))

    def broken(p):
        p.write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomic(target, broken)
    assert target.read_text() == "old"
    assert [p.name for p in target.parent.iterdir()] == ["file.txt"]  # no temporary left behind
    assert (target.stat().st_mode & 0o777) != 0o600


def test_non_finite_values_are_never_written(tmp_path):
    with pytest.raises(ValueError):
        dumps({"x": float("nan")})
    ds = xr.Dataset({"x": ("time", np.array([1.0, np.inf]))})
    with pytest.raises(ValueError, match="non-finite values of `x`"):
        write_dataset(tmp_path / "run.nc", ds)
    assert not (tmp_path / "run.nc").exists()


def test_json_and_netcdf_round_trip(tmp_path):
    write_json(tmp_path / "s.json", {"a": np.float64(1.5), "b": np.arange(3)})
    assert json.loads((tmp_path / "s.json").read_text()) == {"a": 1.5, "b": [0, 1, 2]}
    ds = xr.Dataset({"x": (("time", "robot"), np.ones((3, 2)))}, coords={"time": [0.0, 1.0, 2.0], "robot": [1, 2]})
    write_dataset(tmp_path / "run.nc", ds)
    back = xr.open_dataset(tmp_path / "run.nc", engine="scipy")
    xr.testing.assert_allclose(back.load(), ds)
    back.close()


def _batch_dataset(T=400, B=7, R=3, S=6, seed=0):
    """A run dataset with every kind of variable to_dataset writes (CACC state, safety-filter
    outputs, counts, a team reference, a platoon's offsets)."""
    from cortege.io import to_dataset
    from cortege.simulator import Trajectory

    rng = np.random.default_rng(seed)
    outs = {k: rng.standard_normal((T, B, R, n)) for k, n in
            (("e", 4), ("u", 2), ("u_fb", 2), ("inputs", 2), ("u_nominal", 2), ("u_correction", 2), ("w_norm", 1))}
    traj = Trajectory(np.arange(T) * 0.1, rng.standard_normal((T, B, R, S)), outs,
                      {"u_max": rng.integers(0, 9, (B, R))}, 0.01, 10 * (T - 1), 10)
    ds = to_dataset(traj, rng.standard_normal((T, R, 2)), attrs={"scenario": "tëst", "thesis": "Example 3.2"})
    ds["dx"] = (("time", "robot"), rng.standard_normal((T, R)), {"units": "m"})
    ds["scalar"] = ((), 2.5)
    return ds, traj


@pytest.mark.parametrize("unlimited", [False, True])
def test_run_nc_is_byte_for_byte_what_xarray_writes(tmp_path, monkeypatch, unlimited):
    import cortege.io as cio

    monkeypatch.setattr(cio, "SLAB", 1000)  # many slabs per variable
    ds, _ = _batch_dataset()
    ds["status_value"] = ("batch", np.where(np.arange(ds.sizes["batch"]) % 2, np.nan, 1.0))
    if unlimited:  # a record dimension: those variables take scipy's own path
        ds.encoding["unlimited_dims"] = {"time"}
    write_dataset(tmp_path / "run.nc", ds, missing=("status_value",))
    ds.to_netcdf(tmp_path / "xr.nc", engine="scipy", format="NETCDF3_64BIT")
    assert (tmp_path / "run.nc").read_bytes() == (tmp_path / "xr.nc").read_bytes()


def test_run_nc_is_written_without_a_copy_of_the_dataset(tmp_path):
    import tracemalloc

    ds, _ = _batch_dataset(T=2000, B=40, R=6, S=4)
    size = sum(v.nbytes for v in ds.variables.values())  # ≈ 70 MB
    tracemalloc.start()
    try:
        write_dataset(tmp_path / "run.nc", ds)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 0.3 * size  # slabs of ≤ 8 MB; scipy's writer holds the whole dataset (≥ 1×) until it closes


def test_norm_last_is_numpys_norm_bit_for_bit(monkeypatch):
    import cortege.io as cio
    from cortege.io import norm_last

    monkeypatch.setattr(cio, "NORM_SLAB", 64)
    rng = np.random.default_rng(3)
    for k in (1, 2, 3, 4):
        a = rng.standard_normal((50, 7, 5, k)) * np.exp(3 * rng.standard_normal((50, 7, 5, k)))
        for x in (a, a[:, ::2], a[::3, :, 1:]):  # views of a larger record, as the state's components are
            assert np.array_equal(norm_last(x), np.linalg.norm(x, axis=-1))
