import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from click.testing import CliRunner

from cortege.cli import main

pytestmark = pytest.mark.slow  # end to end: whole scenarios, CLI processes (pytest -m "not slow" skips)

ROOT = Path(__file__).parents[1]


def _run(*args):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def test_design_tracking_json_has_the_documented_keys():
    res = _run("design", "tracking", "--alpha", "0.04", "--eta", "0.04", "--mu1", "4", "--mu2", "0.3", "--json")
    assert res.exit_code == 0, res.output
    cert = json.loads(res.output)
    assert {"K", "P", "status", "guarantees", "verification"} <= set(cert)
    assert cert["status"] == "optimal" and cert["verification"]["passed"] and cert["certified"]
    assert cert["guarantees"]["feedback_input_bound"] == 0.04


def test_certify_thesis_gain():
    res = _run("certify", "tracking", "--gain", "-0.0007,-0.0469", "--alpha", "0.04", "--eta", "0.04",
               "--mu1", "4", "--mu2", "0.3")
    assert res.exit_code == 0, res.output
    assert "CERTIFIED" in res.output and "NOT CERTIFIED" not in res.output
    # 2·min(−Re λ(A+BK)) = −k₂ = 0.0469: k₂² < −4k₁, a complex pair with Re = k₂/2 (closed form,
    # also in tests/design/test_tracking.py::test_largest_certified_alpha_agrees_with_the_spectrum)
    assert "max_alpha_theorem_2_1: 0.0469" in res.output


def test_certify_an_unstable_gain_exits_one_and_says_so():
    res = _run("certify", "tracking", "--gain", "0.1,0.2", "--alpha", "0.04", "--json")
    assert res.exit_code == 1
    out = json.loads(res.output)
    assert out["certified"] is False and out["guarantees"] == {} and out["max_alpha_theorem_2_1"] is None


@pytest.mark.parametrize(
    "args, message",
    [
        (["design", "tracking", "--alpha", "0.1", "--eta", "0.04", "--mu1", "4", "--mu2", "0.3"], "Theorem 2.2 is infeasible"),
        (["design", "tracking", "--alpha", "-1"], "`alpha` must be finite and > 0"),
        (["design", "tracking", "--alpha", "0.1", "--eta", "1"], "needs all of"),
        (["run", "missing.toml"], "no such scenario file"),
        (["certify", "tracking", "--gain", "1,2,3", "--alpha", "0.1"], "give 2 numbers"),
        (["reproduce", "--only", "9.9"], "unknown example '9.9'"),
    ],
)
def test_user_errors_are_one_line_without_traceback(args, message):
    proc = subprocess.run([sys.executable, "-m", "cortege.cli", *args], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr
    if args[0] != "reproduce" and "give 2" not in message:
        assert len(proc.stderr.strip().splitlines()) == 1


def test_run_writes_summary_dataset_and_figures(tmp_path):
    text = (ROOT / "scenarios" / "example-2.1a.toml").read_text().replace("t_final = 500.0", "t_final = 50.0")
    sc = tmp_path / "short.toml"
    sc.write_text(text)
    out = tmp_path / "out"
    res = _run("run", str(sc), "--out", str(out))
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["certificate"]["certified"] and summary["bound_check"]["envelope_respected"]
    for key in ("max_u_norm", "saturation", "final_error_norm", "steady_state_position_error"):
        assert key in summary["measured"]
    ds = xr.open_dataset(out / "run.nc")
    for var in ("x", "y", "theta", "v", "ex", "ey", "evx", "evy", "u_norm"):
        assert var in ds and ds[var].dims == ("time", "batch", "robot")
    assert ds.sizes["time"] == 101
    ds.close()
    assert {p.name for p in out.glob("*.png")} >= {"x_tracking.png", "u_norm.png", "error_envelope.png"}
    assert not list(out.glob(".*part"))


def test_run_of_a_diverging_scenario_writes_nothing(tmp_path):
    text = (ROOT / "scenarios" / "example-2.1a.toml").read_text().replace(
        "gain = [-0.0007, -0.0469]", "gain = [0.5, 0.5]"
    ).replace("[simulation]", "[simulation]\ndivergence_bound = 100.0")
    sc = tmp_path / "bad.toml"
    sc.write_text(text)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "cortege.cli", "run", str(sc), "--out", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "simulation diverged" in proc.stderr
    assert not out.exists()


def test_validate():
    res = _run("validate", str(ROOT / "scenarios" / "example-2.1b.toml"))
    assert res.exit_code == 0 and "valid" in res.output


NOISE_ARGS = ["--alpha", "0.04", "--position-interval", "0,2e-5", "--velocity-interval", "0,1e-3"]


# 5.836e-3: Theorem 2.3 re-posed from its statement in cvxpy, tests/design/test_pinned.py::
# test_theorem_2_3_well_posed_bound_from_its_statement; 6.98e-3: the as-written formulation's value at
# ε₀ = 2·10⁻⁹, a solver path's (docs/thesis-notes.md), bracketed by independent bounds in
# tests/design/test_pinned.py::test_theorem_2_3_as_written_is_bracketed_by_independent_bounds.
@pytest.mark.parametrize("formulation, bound", [("well-posed", 5.836e-3), ("thesis", 6.98e-3)])
def test_design_noise_json_prints_the_certificate_and_its_bound(formulation, bound):
    res = _run("design", "noise", *NOISE_ARGS, "--b", "1.55", "--formulation", formulation, "--json")
    assert res.exit_code == 0, res.output
    cert = json.loads(res.output)
    assert {"K", "P", "status", "guarantees", "verification", "bound", "beta1", "beta2", "gamma1"} <= set(cert)
    assert cert["formulation"] == formulation and cert["certified"]
    assert cert["spec"]["delta_p"] == pytest.approx(8e-10) and cert["spec"]["delta_v"] == pytest.approx(2e-6)
    assert cert["bound"] == pytest.approx(bound, rel=5e-3)
    assert cert["guarantees"]["steady_state_bound"] == cert["bound"]


def test_certify_noise_with_a_b_search():
    res = _run("certify", "noise", "--gain", "-1.6724,-0.7615", *NOISE_ARGS, "--b-range", "1.5,3", "--json")
    assert res.exit_code == 0, res.output
    cert = json.loads(res.output)
    assert cert["certified"] and 1.55 <= cert["spec"]["b"] <= 3
    assert cert["b_search"]["best_bound"] == cert["bound"]


@pytest.mark.parametrize("args, message", [
    (["--b", "1.55", "--b-range", "1,2"], "one of --b"),
    (["--b", "1.55", "--delta-p", "1e-9"], "--delta-p or --position-interval"),
    (["--b", "1.55", "--position-interval", "1,0"], "low must be ≤ high"),
])
def test_design_noise_usage_errors(args, message):
    res = CliRunner().invoke(main, ["design", "noise", *NOISE_ARGS, *args])
    assert res.exit_code == 2 and message in res.output


def test_run_noisy_scenario_writes_the_monte_carlo_summary(tmp_path):
    sc = (ROOT / "scenarios" / "example-2.2.toml").read_text().replace("batch = 1000", "batch = 20")
    path = tmp_path / "noisy.toml"
    path.write_text(sc)
    res = _run("run", str(path), "--out", str(tmp_path / "out"))
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    mc = summary["noise"]["monte_carlo"]
    assert mc["steady_state_error"]["runs"] == 20 and mc["bound_respected"]
    assert summary["noise"]["certificate"]["formulation"] == "well-posed"
    assert (tmp_path / "out" / "noise_monte_carlo.png").stat().st_size > 10_000


def test_velocity_target_runs_remark_2_1(tmp_path):
    sc = (ROOT / "scenarios" / "example-2.2.toml").read_text().replace("batch = 1000", "batch = 10")
    sc = sc.replace('formulation = "well-posed"', 'formulation = "well-posed"\ntarget = "velocity"')
    path = tmp_path / "v.toml"
    path.write_text(sc)
    res = _run("run", str(path), "--out", str(tmp_path / "out"), "--no-figures")
    assert res.exit_code == 0, res.output
    mc = json.loads((tmp_path / "out" / "summary.json").read_text())["noise"]["monte_carlo"]
    assert mc["target"] == "velocity" and mc["bound_respected"]


DELAY_ARGS = ["--gain=-4,-3", "--alpha", "0.2", "--xi", "0.1", "--b", "0.2"]


def test_design_delay_json_has_the_documented_keys():
    res = _run("design", "delay", *DELAY_ARGS, "--h", "0.25", "--rho", "0.00125", "--json")
    assert res.exit_code == 0, res.output
    cert = json.loads(res.output)
    assert {"status", "radius", "rate", "verification"} <= set(cert)
    # rate ξ/2 (Theorem 4.1, ξ = 0.1); 0.0286: the thesis's radius, Example 4.1, redone from its printed P, ς₁, δ₁ in
    # tests/design/test_pinned.py; 0.01528: the tightest (4.14), bisected on the statement of Theorem 4.1
    # in tests/design/test_pinned.py::test_tightest_theorem_4_1_radius_by_bisection (--tightest is the default)
    assert cert["certified"] and cert["rate"] == pytest.approx(0.1 / 2) and cert["radius"] < 0.0286
    assert cert["radius"] == pytest.approx(0.01528, rel=5e-3)


def _constant_delay_margin(k1: float, k2: float) -> tuple[float, float]:
    """(τ*, ω*): the smallest τ > 0 at which the per-axis characteristic quasi-polynomial of ë = k₁e(t − τ)
    + k₂ė(t − τ), s² − (k₁ + k₂s)e^{−sτ}, has a root jω — computed here, not by cortege.  The modulus
    |jω|² = |k₁ + jk₂ω| gives ω⁴ − k₂²ω² − k₁² = 0 (one positive root ω*), the phase e^{−jω*τ} =
    −ω*²/(k₁ + jk₂ω*) the smallest τ; the root is checked on the quasi-polynomial itself."""
    roots = np.roots([1.0, 0.0, -k2**2, 0.0, -k1**2])
    w = max(r.real for r in roots if abs(r.imag) < 1e-9 and r.real > 0)
    tau = float(np.mod(-np.angle(-w**2 / (k1 + 1j * k2 * w)), 2 * np.pi)) / w
    assert abs((1j * w) ** 2 - (k1 + k2 * 1j * w) * np.exp(-1j * w * tau)) < 1e-12 * w**2
    return tau, w


def test_margin_delay_json_has_the_documented_keys():
    res = _run("margin", "delay", *DELAY_ARGS, "--json")
    assert res.exit_code == 0, res.output
    m = json.loads(res.output)
    assert {"lmi_h_max", "exact_constant_delay", "crossover_frequency"} <= set(m)
    tau, w = _constant_delay_margin(-4.0, -3.0)  # the gain of DELAY_ARGS
    assert tau == pytest.approx(0.36404, abs=1e-5)  # docs/theory.md: 0.364 s at 3.244 rad/s
    assert m["lmi_h_max"] < m["exact_constant_delay"] == pytest.approx(tau, rel=1e-9)
    assert m["crossover_frequency"] == pytest.approx(w, rel=1e-9)
    # 0.268 s: the largest h with (4.12) feasible, bisected on the statement in
    # tests/design/test_pinned.py::test_lmi_delay_bound_by_bisection
    assert m["lmi_h_max"] == pytest.approx(0.268, abs=2e-3)


def test_bounds_dwell_both_ways():
    common = [*DELAY_ARGS, "--h", "0.25", "--rho", "0.00125", "--epsilon", "3", "--lambda", "1", "--json"]
    r = json.loads(_run("bounds", "dwell", *common, "--dwell", "20").output)
    T = json.loads(_run("bounds", "dwell", *common, "--radius", str(r["radius_4_29"])).output)["smallest_dwell_time"]
    assert T == pytest.approx(20.0, rel=1e-6)
    none = json.loads(_run("bounds", "dwell", *common, "--radius", "1").output)
    assert none["smallest_dwell_time"] is None
    avg = json.loads(_run("bounds", "dwell", *common, "--average-dwell", "20", "--chatter", "2").output)
    assert avg["radius_4_34"] > r["radius_4_29"]


def test_design_delay_rejects_b_at_least_one():
    res = CliRunner().invoke(main, ["design", "delay", "--gain=-4,-3", "--alpha", "0.2", "--xi", "0.1", "--b", "1.0",
                                    "--h", "0.25"])
    assert res.exit_code == 2 and "b < 1" in res.output


def test_run_warns_of_an_earlier_runs_files_left_in_its_folder(tmp_path):
    """Re-using an output folder: this run's files replace the earlier ones, and any other figure or
    animation the earlier run left (nothing is removed: it may be the user's) is named on stderr."""
    import os

    out = tmp_path / "reuse"
    out.mkdir()
    stale = out / "formation_frame.png"
    stale.write_bytes(b"\x89PNG old")
    os.utime(stale, (1e9, 1e9))  # 2001
    res = CliRunner().invoke(main, ["run", "example-2.1a", "--out", str(out), "--no-figures"])
    assert res.exit_code == 0, res.output
    assert f"cortege: warning: {out} also holds files this run did not write (an earlier run's?): " \
           "formation_frame.png" in res.output
    assert stale.read_bytes() == b"\x89PNG old"
    again = CliRunner().invoke(main, ["run", "example-2.1a", "--out", str(tmp_path / "fresh"), "--no-figures"])
    assert again.exit_code == 0 and "also holds files" not in again.output


def test_an_interrupted_sweep_exits_130_with_one_line(monkeypatch, tmp_path):
    """The CLI catches the sweep's Ctrl-C (cortege.errors.SweepInterrupted) without importing cortege.sweep
    first; the message is the sweep's, on one line."""
    import cortege.sweep as sw
    from cortege.errors import SweepInterrupted

    def interrupted(*args, **kwargs):
        raise SweepInterrupted("sweep interrupted: 2 of 4 points saved in x; re-run to resume")

    monkeypatch.setattr(sw, "run_sweep", interrupted)
    spec = sorted((ROOT / "scenarios" / "sweeps").glob("*.toml"))[0]
    res = CliRunner().invoke(main, ["sweep", str(spec), "--out", str(tmp_path / "out")])
    assert res.exit_code == 130
    assert res.output.strip() == "cortege: sweep interrupted: 2 of 4 points saved in x; re-run to resume"
    assert sw.SweepInterrupted is SweepInterrupted  # the sweep raises the class the CLI catches


def test_a_design_command_does_not_import_the_sweep_or_the_simulator():
    """`cortege design string` needs neither matplotlib nor xarray nor the kernel (2 s of imports)."""
    code = ("import sys; from cortege.cli import main\n"
            "try:\n    main(['design', 'string', '--policy', 'constant', '--gain=-4,-4.5'])\n"
            "except SystemExit:\n    pass\n"
            "print('IMPORTED', sorted(m for m in ('cortege.sweep', 'matplotlib', 'xarray') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "IMPORTED []" in out, out
