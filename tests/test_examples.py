"""Example 2.1 as the thesis states it: the numbers its figures claim, asserted."""

import numpy as np
import pytest

from cortege.runs.tracking import run_scenario
from cortege.reproduce import load_example_scenario, reproduce

pytestmark = pytest.mark.slow  # end to end: whole scenarios, CLI processes (pytest -m "not slow" skips)


@pytest.fixture(scope="module", params=["2.1a", "2.1b"])
def run(request):
    return run_scenario(load_example_scenario(request.param))


def test_thesis_gain_is_certified_and_feedback_stays_below_eta(run):
    assert run.certificate.certified
    check = run.checks.to_dict()  # robot 1's row, flat, as summary.json writes it
    assert check["initial_error_admitted"]  # e₀ᵀPe₀ < 1 (2.18)
    assert check["max_feedback_norm"] < 0.04  # ‖Ke(t)‖ < η, Theorem 2.2
    assert check["feedback_bound_respected"]


def test_tracking_error_decays_inside_the_certified_envelope(run):
    m = run.metrics
    assert m["final_error_norm"][0] < 1e-4 * m["initial_error_norm"][0]
    env = run.checks.robots[0].envelope
    assert env.status == "holds" and env.comparison.holds
    assert env.comparison.ratio <= 1.0
    # the error components stay inside Theorem 2.2's envelope μ₁, μ₂
    assert m["max_abs_position_error_component"][0] <= 4.0
    assert m["max_abs_velocity_error_component"][0] <= 0.3


def test_input_norm_against_eta(run):
    """‖u‖ < η holds on the circle; on the eight ‖a_r‖ alone exceeds η (docs/thesis-notes.md)."""
    max_u = run.metrics["max_u_norm"][0]
    if run.scenario.name.endswith("2.1a"):
        assert max_u < 0.04
    else:
        a_max = run.scenario.build_reference().acceleration_bound()
        assert max_u > 0.04
        ar = np.linalg.norm(run.scenario.build_reference().evaluate(run.dataset["time"].values)[2], axis=-1)
        assert ar.max() > 0.04 and ar.max() <= a_max
        assert max_u <= ar.max() + run.metrics["max_feedback_norm"][0] + 1e-12


def test_reproduce_writes_the_report_with_figures(tmp_path):
    reports = reproduce(tmp_path, ["2.1a"])
    text = (tmp_path / "report.md").read_text()
    assert "| quantity | thesis | cortege | verdict | reason |" in text
    for n in range(3, 8):
        assert f"Fig. 2.{n} equivalent" in text
    for path in reports[0].figures.values():
        assert (tmp_path / "2.1a" / path).stat().st_size > 10_000
    verdicts = {r.quantity: r.verdict for r in reports[0].rows}
    assert verdicts["‖u‖ < η = 0.04 (Fig. 2.7)"] == "matched"
    assert all(v in ("matched", "differs", "beyond") for v in verdicts.values())
    assert (tmp_path / "report.json").exists()


def test_reproduce_chapter_3_writes_figs_3_2_to_3_9(tmp_path):
    reports = reproduce(tmp_path, ["3.1", "3.2"])
    text = (tmp_path / "report.md").read_text()
    for n in range(2, 10):
        assert f"Fig. 3.{n} equivalent" in text
    for rep in reports:
        for path in rep.figures.values():
            assert (tmp_path / rep.example_id / path).stat().st_size > 10_000
        verdicts = {r.quantity: r.verdict for r in rep.rows}
        assert all(v in ("matched", "differs", "beyond") for v in verdicts.values())
        assert any(q.startswith("string stability") for q in verdicts)
        assert all(v == "matched" for q, v in verdicts.items() if q.startswith("input bound"))


def test_reproduce_chapter_4_writes_figs_4_1_to_4_6(tmp_path):
    reports = reproduce(tmp_path, ["4.1", "4.2"])
    text = (tmp_path / "report.md").read_text()
    for n in range(1, 7):
        assert f"Fig. 4.{n} equivalent" in text
    for rep in reports:
        for path in rep.figures.values():
            assert (tmp_path / rep.example_id / path).stat().st_size > 10_000
    rows = {r.quantity: r for rep in reports for r in rep.rows}
    assert rows["radius (4.14) from the printed P, ς1, δ1"].verdict == "matched"
    assert rows["radius (4.29) for T_d = 20 s, printed σ"].verdict == "matched"
    assert rows["printed (P, ς1, δ1, δ2 = 9) satisfy (4.12) for some Q, Z, N"].verdict == "differs"
    assert rows["'unstable for ‖τ(t)‖ > 0.3'"].verdict == "differs"
    assert rows["simulated ‖e‖ of the follower in steady state vs the radius"].verdict == "matched"


def test_scenario_engine_key_selects_the_engine_and_both_agree():
    """``[simulation] engine`` reaches the simulator (the summary says which ran) and the
    compiled kernel reproduces the numpy reference on a thesis example."""
    from cortege.simulator import kernel

    if not kernel.AVAILABLE:
        pytest.skip("numba not installed")
    sc = load_example_scenario("2.1a")
    runs = {}
    for engine in ("numpy", "numba"):
        scenario = sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"engine": engine})})
        runs[engine] = run_scenario(scenario)
        assert runs[engine].summary()["simulation"]["engine"] == engine
    a, b = runs["numpy"].trajectory, runs["numba"].trajectory
    assert np.max(np.abs(a.state - b.state)) <= 1e-12 * np.max(np.abs(a.state))
