"""Sweeps: grid and random points, resumption, the Dask engine, the heat map."""


import numpy as np
import pytest
import xarray as xr

from cortege.errors import ScenarioError
from cortege.sweep import load_spec, point_key, points, run_sweep

pytestmark = pytest.mark.slow  # end to end: whole scenarios, CLI processes (pytest -m "not slow" skips)

SPEC = """
scenario = "example-4.1"
mode = "grid"
simulate = true

[parameters]
"delay.mean" = { values = [0.1, 0.45] }
"delay.amplitude" = { values = [0.0, 0.1] }
"""


def _spec(tmp_path, text=SPEC):
    path = tmp_path / "spec.toml"
    path.write_text(text)
    return load_spec(path), path


def test_grid_sweep_maps_certified_and_simulated_regions(tmp_path):
    spec, _ = _spec(tmp_path)
    res = run_sweep(spec, tmp_path / "out", workers=1, progress=False)
    ds = res.dataset
    assert ds["certified"].dims == ("delay_mean", "delay_amplitude") and res.computed == 4
    # τ ≤ 0.2 is certified by Theorem 4.1 (h_max ≈ 0.27 at b ≤ 0.2) and decays; τ ≥ 0.45 is neither
    assert ds["certified"].sel(delay_mean=0.1).values.tolist() == [1.0, 1.0]
    assert ds["certified"].sel(delay_mean=0.45).values.tolist() == [0.0, 0.0]
    assert np.all(ds["simulated_growth"].sel(delay_mean=0.1) < 1) and np.all(ds["simulated_growth"].sel(delay_mean=0.45) > 1)
    assert np.isfinite(ds["bound"].sel(delay_mean=0.1)).all() and np.isnan(ds["bound"].sel(delay_mean=0.45)).all()
    assert (tmp_path / "out" / "sweep.png").stat().st_size > 10_000
    assert xr.load_dataset(tmp_path / "out" / "sweep.nc")["certified"].equals(ds["certified"])


def test_a_second_run_resumes_instead_of_recomputing(tmp_path):
    spec, _ = _spec(tmp_path)
    out = tmp_path / "out"
    first = run_sweep(spec, out, workers=1, progress=False)
    # an interrupted sweep: one point lost; its file is the only thing recomputed
    lost = points(spec)[2]
    (out / "points" / f"{point_key(lost)}.json").unlink()
    stamp = {p.name: p.stat().st_mtime_ns for p in (out / "points").iterdir()}
    second = run_sweep(spec, out, workers=1, progress=False)
    assert (second.computed, second.reused) == (1, 3)
    assert {p.name: p.stat().st_mtime_ns for p in (out / "points").iterdir() if p.name in stamp} == stamp
    assert second.dataset["certified"].equals(first.dataset["certified"])
    assert np.allclose(second.dataset["simulated_growth"], first.dataset["simulated_growth"])


def test_dask_local_cluster_gives_the_same_dataset(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    spec, _ = _spec(tmp_path)
    local = run_sweep(spec, tmp_path / "local", workers=2, progress=False).dataset
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        remote = run_sweep(spec, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False).dataset
    for name in local.data_vars:
        np.testing.assert_array_equal(np.asarray(local[name]), np.asarray(remote[name]))


def test_random_sweep_and_invalid_points(tmp_path):
    spec, _ = _spec(tmp_path, """
scenario = "example-4.1"
mode = "random"
samples = 3
seed = 5
simulate = false
[parameters]
"delay.mean" = { low = 0.05, high = 0.3 }
"delay.amplitude" = { values = [0.0, 0.5] }
""")
    ds = run_sweep(spec, tmp_path / "out", workers=1, progress=False).dataset
    assert ds.sizes["sample"] == 3 and "delay_mean" in ds
    # amplitude 0.5 > mean makes τ negative: an invalid point is a result, not a crash
    bad = ds["delay_amplitude"].values == 0.5
    assert all(s != "ok" for s in ds["status"].values[bad]) and bad.any()
    assert all(s == "ok" for s in ds["status"].values[~bad])


@pytest.mark.parametrize("text, message", [
    (SPEC.replace('"delay.mean"', '"dely.mean"'), "the scenario has no \\[dely\\] section"),
    (SPEC.replace("{ values = [0.1, 0.45] }", "{ start = 0.1 }"), "a grid needs all of"),
    (SPEC.replace('mode = "grid"', 'mode = "gird"'), "mode"),
    (SPEC.replace('scenario = "example-4.1"', 'scenario = "nope"'), "neither a file nor a shipped scenario"),
    # a misspelt leaf key would fail every point alike: named before the sweep starts
    (SPEC.replace('"delay.mean"', '"delay.meen"'), "parameter 'delay.meen': .*unknown key 'meen'; did you mean 'mean'"),
])
def test_bad_sweep_specs_are_named(tmp_path, text, message):
    with pytest.raises(ScenarioError, match=message):
        _spec(tmp_path, text)


def test_ctrl_c_keeps_the_finished_points(tmp_path, monkeypatch):
    import cortege.sweep as sw

    spec, _ = _spec(tmp_path)
    real = sw.evaluate_point
    calls = []

    def interrupted(base, point, simulate=True):
        calls.append(point)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(base, point, simulate)

    monkeypatch.setattr(sw, "evaluate_point", interrupted)
    with pytest.raises(sw.SweepInterrupted, match="2 of 4 points saved"):
        run_sweep(spec, tmp_path / "out", workers=1, progress=False)
    monkeypatch.setattr(sw, "evaluate_point", real)
    again = run_sweep(spec, tmp_path / "out", workers=1, progress=False)
    assert (again.computed, again.reused) == (2, 2)


def test_cli_rejects_a_worker_count_below_one(tmp_path):
    from click.testing import CliRunner

    from cortege.cli import main

    path = tmp_path / "s.toml"
    path.write_text(SPEC)
    res = CliRunner().invoke(main, ["sweep", str(path), "--out", str(tmp_path / "o"), "--workers", "0"])
    assert res.exit_code == 2 and "--workers" in res.output and not (tmp_path / "o").exists()


@pytest.mark.slow
def test_cli_sweep_names_the_points_that_failed_and_why(tmp_path):
    """The count of invalid points comes with each one's parameters, status and message (they were
    only in points/<key>.json); status is text in sweep.nc, compared as str."""
    from click.testing import CliRunner

    from cortege.cli import main

    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "example-4.1"\nsimulate = false\n\n[parameters]\n'
                    '"delay.mean" = { values = [0.1, 0.45] }\n"delay.amplitude" = { values = [0.0, 0.5] }\n',
                    encoding="utf-8")
    res = CliRunner().invoke(main, ["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "1",
                                    "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "4 points (4 computed, 0 reused), 2 invalid or failed" in res.output
    failed = [line for line in res.output.splitlines() if line.startswith("  delay.mean")]
    assert len(failed) == 2 and all("delay.amplitude = 0.5: ScenarioError: " in line for line in failed), failed
