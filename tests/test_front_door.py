"""The Python front door, as a notebook uses it: docs/python.md runs as written, a thesis example
returns a DataFrame and writes exactly the files ``cortege run`` writes."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import cortege

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "python.md"

pytestmark = pytest.mark.slow


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.S)


def test_docs_python_md_runs_as_written(tmp_path, monkeypatch):
    """Every python block of docs/python.md, in order, in one namespace (as a notebook would)."""
    monkeypatch.chdir(tmp_path)
    blocks = _blocks()
    assert len(blocks) >= 8
    ns: dict = {}
    for i, code in enumerate(blocks):
        exec(compile(code, f"docs/python.md block {i + 1}", "exec"), ns)  # noqa: S102
    # what the walk-through claims, checked on what it built
    df, result = ns["df"], ns["result"]
    T, B, R = (result.dataset.sizes[d] for d in ("time", "batch", "robot"))
    assert len(df) == T * B * R and {"time", "batch", "robot", "x", "e_norm"} <= set(df.columns)
    np.testing.assert_allclose(df["e_norm"].to_numpy(), result.dataset["e_norm"].values.ravel())
    np.testing.assert_allclose(ns["worst"].to_numpy(), result.dataset["e_norm"].max(("time", "batch")).values)
    assert (tmp_path / "envelope.svg").stat().st_size > 1000
    assert {p.name for p in ns["paths"]} == {"run.nc", "summary.json", "report.html", *(f"{n}.png" for n in ns["figures"])}
    assert ns["platoon"].scenario.kind == "platoon" and len(ns["platoon"].checks.robots) == 2


def _strip_timings(obj):
    if isinstance(obj, dict):
        return {k: _strip_timings(v) for k, v in obj.items() if k not in ("timings_s", "solve_time_s", "wall_time_s")}
    if isinstance(obj, list):
        return [_strip_timings(v) for v in obj]
    return obj


def test_front_door_writes_the_same_files_as_the_cli(tmp_path):
    scenario = ROOT / "src" / "cortege" / "scenarios" / "example-3.1.toml"
    proc = subprocess.run([sys.executable, "-m", "cortege.cli", "run", str(scenario), "--out", str(tmp_path / "cli")],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    result = cortege.run(scenario, out=tmp_path / "py")
    cli_files = sorted(p.name for p in (tmp_path / "cli").iterdir())
    assert cli_files == sorted(p.name for p in (tmp_path / "py").iterdir())
    assert {"run.nc", "summary.json", "formation.png"} <= set(cli_files)
    a, b = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("cli", "py"))
    assert _strip_timings(a) == _strip_timings(b) == _strip_timings(json.loads(json.dumps(result.summary())))
    with xr.open_dataset(tmp_path / "cli" / "run.nc") as x, xr.open_dataset(tmp_path / "py" / "run.nc") as y:
        x, y = x.load(), y.load()
    # the same run.nc but for its history line: when, and the command (CLI) or the call (Python) that wrote it
    assert re.fullmatch(r"\S+Z cortege run \S*example-3\.1\.toml --out \S+", x.attrs["history"]), x.attrs["history"]
    assert y.attrs["history"].endswith("(cortege Python API)")
    xr.testing.assert_identical(x.assign_attrs(history=""), y.assign_attrs(history=""))
    # the console is the result's report lines, whatever the kind
    assert proc.stdout.splitlines()[: len(result.report_lines())] == result.report_lines()


def test_the_notebook_display_shows_the_verdict_numbers_and_every_figure():
    result = cortege.run(ROOT / "src" / "cortege" / "scenarios" / "example-2.1a.toml")
    page = result._repr_html_()
    assert result.verdict.headline() in page
    assert page.count("<img ") == len(result.figure_makers()) == 6
    assert "max_u_norm" in page
    with pytest.raises(ValueError, match="no figure 'paths'.*choose from x_tracking"):
        result.plot("paths")


@pytest.mark.parametrize("source, message", [
    (42, "a scenario is a file path, a shipped scenario's name, a TOML text, a dict or a Scenario; got int"),
    ("exampel-2.1a", r"exampel-2.1a: no such scenario file \(nor a shipped scenario: adaptive-noise, column-50, "
                     r"(.*, )?example-2.1a, "),
    ("name = 'x'\n[reference\n", "scenario text: not valid TOML"),
    ("not a toml = [", r"not a toml = \[: no such scenario file; read as a TOML text it is not valid TOML: "),
    ('name = "' + "0" * 300 + '"', r"scenario text: name: String should have at most 80 characters"),  # no file name
    ({"name": "x"}, "scenario: robots: required field is missing"),
])
def test_bad_sources_name_what_is_wrong(source, message):
    with pytest.raises(cortege.ScenarioError, match=message):
        cortege.load_scenario(source)


def test_an_unwritable_out_is_refused_before_the_run(tmp_path, monkeypatch):
    import dataclasses

    import cortege.runs as runs

    def never(scenario):
        raise AssertionError("the run started before its output folder was checked")

    monkeypatch.setitem(runs.KINDS, "tracking", dataclasses.replace(runs.KINDS["tracking"], run=never))
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(cortege.CortegeError, match=r"out = .*is a file, not a folder; choose another out ="):
        cortege.run("example-2.1a", out=blocker / "sub")


def test_the_namespace_is_curated_and_loads_lazily():
    code = ("import sys, cortege; assert 'cortege.runs' not in sys.modules and 'cvxpy' not in sys.modules; "
            "cortege.run; assert 'cortege.runs' in sys.modules; print(sorted(cortege.__all__))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    for name in ("run", "load_scenario", "simulate", "design_tracking", "certify_gain", "design_noise",
                 "certify_noise_gain", "design_platoon", "certify_platoon", "design_delay", "certify_delayed"):
        assert name in cortege.__all__ and callable(getattr(cortege, name)), name
    with pytest.raises(AttributeError, match="no attribute 'runx'"):
        cortege.runx  # noqa: B018


def test_a_shipped_name_is_found_beside_a_folder_of_that_name(tmp_path, monkeypatch):
    """A notebook's first run writes out="example-2.1a"; the name still means the shipped scenario."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "example-2.1a").mkdir()
    for name in ("example-2.1a", "example-2.1a.toml"):
        assert cortege.load_scenario(name).name == "example-2.1a"
    with pytest.raises(cortege.ScenarioError, match="empty string; give a file path, a shipped scenario's name"):
        cortege.load_scenario("  ")


def test_write_refuses_a_file_as_its_folder_naming_it(tmp_path):
    result = cortege.run({**__import__("tomllib").loads(
        (ROOT / "src/cortege/scenarios/example-2.1a.toml").read_text()), "simulation": {"dt": 0.5, "t_final": 10.0}})
    (tmp_path / "taken").write_text("x")
    with pytest.raises(cortege.CortegeError, match=r"out = .*taken.*is a file, not a folder"):
        result.write(tmp_path / "taken")
    assert (tmp_path / "taken").read_text() == "x"
