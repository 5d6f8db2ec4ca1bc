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
    ds = xr.Dataset({"x": (("time", "robot"), np.ones((3, 2)), {"units": "m", "long_name": "x"})},
                    coords={"time": ("time", [0.0, 1.0, 2.0], {"units": "s", "standard_name": "time", "long_name": "t"}),
                            "robot": ("robot", [1, 2], {"units": "1", "long_name": "robot"})},
                    attrs={"title": "a round trip"})
    write_dataset(tmp_path / "run.nc", ds)  # CF NetCDF-4 (tests/test_netcdf.py checks the format)
    back = xr.open_dataset(tmp_path / "run.nc")
    xr.testing.assert_allclose(back.load(), ds)
    back.close()


def test_norm_last_is_numpys_norm_bit_for_bit(monkeypatch):
    import cortege.io as cio
    from cortege.io import norm_last

    monkeypatch.setattr(cio, "NORM_SLAB", 64)
    rng = np.random.default_rng(3)
    for k in (1, 2, 3, 4):
        a = rng.standard_normal((50, 7, 5, k)) * np.exp(3 * rng.standard_normal((50, 7, 5, k)))
        for x in (a, a[:, ::2], a[::3, :, 1:]):  # views of a larger record, as the state's components are
            assert np.array_equal(norm_last(x), np.linalg.norm(x, axis=-1))
