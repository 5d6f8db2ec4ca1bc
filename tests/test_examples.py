"""Example 2.1 as the thesis states it: the numbers its figures claim, asserted."""

import json
import math
import re
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
import xarray as xr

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


def _number(text: str, label: str) -> float:
    """The number printed right after ``label`` in a report cell (4 significant digits)."""
    m = re.search(re.escape(label) + r"\s*([-+0-9.e]+)", text)
    assert m, (label, text)
    return float(m.group(1))


def _rows(report: dict) -> dict:
    return {r["quantity"]: r for r in report["rows"]}


def _assert_figures(out: Path, example: dict, text: str) -> None:
    """Every figure the report names is a PNG image of at least 600×400 pixels, linked from report.md."""
    for caption, name in example["figures"].items():
        path = out / example["id"] / name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", path
        height, width = plt.imread(path).shape[:2]
        assert width >= 600 and height >= 400, (path, width, height)
        assert f"![{caption}]({example['id']}/{name})" in text


def test_reproduce_2_1a_reports_the_thesis_numbers_recomputed_from_its_own_files(tmp_path):
    """report.json's numbers for Example 2.1(a) against values computed here from the thesis's
    data and the files the report wrote (summary.json's P, run.nc's states): the Theorem 2.1
    supremum −k₂ (for K = [k₁I, k₂I] with complex poles Re λ = k₂/2), e₀ᵀPe₀ for e₀ = (−0.1, 0.1,
    0, 0), max ‖u‖ = max ‖Ke + a_r‖ on the circle and the envelope ratio, each as printed."""
    reproduce(tmp_path, ["2.1a"])
    text = (tmp_path / "report.md").read_text()
    report = json.loads((tmp_path / "report.json").read_text())["examples"][0]
    assert "| quantity | thesis | cortege | verdict | reason |" in text
    for n in range(3, 8):
        assert f"Fig. 2.{n} equivalent" in text
    _assert_figures(tmp_path, report, text)
    rows = _rows(report)
    assert all(r["verdict"] in ("matched", "differs", "beyond") for r in rows.values())
    k1, k2 = -0.0007, -0.0469  # (2.34)
    assert k2**2 < -4 * k1  # complex poles: 2·min(−Re λ) = −k₂
    alpha = rows["decay rate α certified for the thesis K"]
    assert _number(alpha["cortege"], "2·min(−Re λ(A+BK)) =") == pytest.approx(-k2, rel=5e-4)
    assert alpha["verdict"] == "matched"
    summary = json.loads((tmp_path / "2.1a" / "summary.json").read_text())
    P, K = np.array(summary["certificate"]["P"]), np.array(summary["certificate"]["K"])
    np.testing.assert_array_equal(K, [[k1, 0, k2, 0], [0, k1, 0, k2]])
    e0 = np.array([-0.1, 0.1, 0.0, 0.0])  # (1.9, 0.1) against the circle's (2, 0), same velocity
    assert _number(rows["Thm 2.2 hypothesis e₀ᵀPe₀ < 1 (thesis K)"]["cortege"], "e₀ᵀPe₀ =") == \
        pytest.approx(e0 @ P @ e0, rel=5e-4)
    ds = xr.open_dataset(tmp_path / "2.1a" / "run.nc")
    t, x, y, th, v = (ds[n].values.reshape(ds.sizes["time"], -1)[:, 0] if n != "time" else ds[n].values
                      for n in ("time", "x", "y", "theta", "v"))
    c, s_ = np.cos(0.025 * t), np.sin(0.025 * t)
    e = np.stack([x - 2 * c, y - 2 * s_, v * np.cos(th) + 0.05 * s_, v * np.sin(th) - 0.05 * c], axis=-1)
    u = e @ K.T - 2 * 0.025**2 * np.stack([c, s_], axis=-1)
    u_row = rows["‖u‖ < η = 0.04 (Fig. 2.7)"]
    assert _number(u_row["cortege"], "max ‖u‖ =") == pytest.approx(np.linalg.norm(u, axis=1).max(), rel=5e-4)
    assert u_row["verdict"] == "matched" and np.linalg.norm(u, axis=1).max() < 0.04
    lam_min, alpha_c = float(np.linalg.eigvalsh(P)[0]), summary["certificate"]["spec"]["alpha"]
    env = np.sqrt(e0 @ P @ e0 / lam_min) * np.exp(-0.5 * alpha_c * t)
    ratio = float(np.max(np.linalg.norm(e, axis=1) / env))
    assert ratio <= 1.0
    assert _number(rows["‖e(t)‖ ≤ √(e₀ᵀPe₀/λ_min P)·e^{−αt/2} (thesis K)"]["cortege"], "max ratio simulated/bound =") \
        == pytest.approx(ratio, rel=5e-4)
    assert _number(rows["position tracking achieved (Figs 2.3, 2.4)"]["cortege"], "m at t = 0 →") == \
        pytest.approx(np.hypot(*e[-1, :2]), rel=5e-4)


def _peak(kp: float, kd: float) -> float:
    """max_ω |(kd jω + kp)/((jω)² + kd jω + kp)| on a fine grid (the predecessor-following transfer)."""
    w = np.geomspace(1e-4, 10.0, 400001)
    s = 1j * w
    return float(np.max(np.abs((kd * s + kp) / (s**2 + kd * s + kp))))


def test_reproduce_chapter_3_reports_rho_the_input_bounds_and_string_instability_recomputed(tmp_path):
    """Examples 3.1/3.2 in report.json against values computed here: ρ₂ = max‖a_r‖ + η₁ =
    2·0.025² + 0.04 (the thesis rule on the circle), Theorem 3.2's η + ρ bounds against run.nc's
    ‖u‖, the string-stability peak of the follower's K alone (Seiler et al. 2004: always > 1 for
    a double integrator) from its transfer, and Example 3.2's final triangle from run.nc."""
    reports = reproduce(tmp_path, ["3.1", "3.2"])
    text = (tmp_path / "report.md").read_text()
    payload = json.loads((tmp_path / "report.json").read_text())["examples"]
    for n in range(2, 10):
        assert f"Fig. 3.{n} equivalent" in text
    for example in payload:
        _assert_figures(tmp_path, example, text)
        assert all(r["verdict"] in ("matched", "differs", "beyond") for r in example["rows"])
    assert [rep.example_id for rep in reports] == ["3.1", "3.2"]
    rows31 = _rows(payload[0])
    rho2 = 2 * 0.025**2 + 0.04
    assert _number(rows31["ρ of the followers (Assumption 3.2)"]["cortege"], "ρ2 =") == pytest.approx(rho2, rel=5e-4)
    s31 = json.loads((tmp_path / "3.1" / "summary.json").read_text())
    assert [r["rho"] for r in s31["platoon"]["robots"]] == pytest.approx([0.0, rho2], rel=1e-12)
    ds = xr.open_dataset(tmp_path / "3.1" / "run.nc")
    u_max = ds["u_norm"].max(dim=("time", "batch")).values  # per robot
    for robot, bound in ((1, 0.04 + 2 * 0.025**2), (2, 0.04 + rho2)):  # η + max‖a_r‖, η + ρ₂
        row = rows31[f"input bound, {'leader' if robot == 1 else f'follower {robot}'} (Fig. 3.6)"]
        assert _number(row["cortege"], "guaranteed") == pytest.approx(bound, rel=5e-4)
        assert _number(row["cortege"], "measured max ‖u‖ =") == pytest.approx(float(u_max[robot - 1]), rel=5e-4)
        assert row["verdict"] == "matched" and u_max[robot - 1] < bound
    k1, k2 = -0.0007, -0.042  # the printed follower gain
    peak = s31["string_stability"]["analysis"]["without_robust_term"]["peak_gain"]
    assert peak == pytest.approx(_peak(-k1, -k2), rel=1e-6) and peak > 1.0
    assert "STRING UNSTABLE" in s31["string_stability"]["verdict"]
    ds32 = xr.open_dataset(tmp_path / "3.2" / "run.nc")
    p = np.stack([ds32[a].isel(batch=0, time=-1).values for a in ("x", "y")], -1)
    sides = [np.linalg.norm(p[1] - p[0]), np.linalg.norm(p[2] - p[0]), np.linalg.norm(p[2] - p[1])]
    side_row = _rows(payload[1])["final triangle side"]["cortege"]
    assert [float(x) for x in re.search(r"sides ([-0-9.e]+), ([-0-9.e]+), ([-0-9.e]+) m", side_row).groups()] == \
        pytest.approx(sides, rel=5e-4)
    assert max(abs(x - 1.0) for x in sides) < 0.02  # the 1 m triangle, up to the noise offsets


def test_reproduce_chapter_4_reports_the_thesis_arithmetic_and_the_delay_margin_recomputed(tmp_path):
    """Examples 4.1/4.2 in report.json against the thesis's printed data redone here: (4.14) from
    the printed P, ς₁, δ₁ with ρ = 2·0.025² (r = 0.0286), ς = 1/(ς₁ + hδ₁), (4.29) with the printed
    σ = 0.5789, ε = 3, λ = 1 (r = 0.3951), the corrected (4.24a) σ = σ₁/(λ_max(P)² + hδ₂σ₁e^{2λh})
    (DESIGN.md), the exact constant-delay margin in closed form (delay_margin's module doc), the
    LMI's h_max between h and it, and the simulated bracket around the margin."""
    reports = reproduce(tmp_path, ["4.1", "4.2"])
    text = (tmp_path / "report.md").read_text()
    payload = json.loads((tmp_path / "report.json").read_text())["examples"]
    for n in range(1, 7):
        assert f"Fig. 4.{n} equivalent" in text
    for example in payload:
        _assert_figures(tmp_path, example, text)
    rows = {r.quantity: r for rep in reports for r in rep.rows}
    assert rows["printed (P, ς1, δ1, δ2 = 9) satisfy (4.12) for some Q, Z, N"].verdict == "differs"
    assert rows["'unstable for ‖τ(t)‖ > 0.3'"].verdict == "differs"
    assert rows["simulated ‖e‖ of the follower in steady state vs the radius"].verdict == "matched"
    r41, r42 = _rows(payload[0]), _rows(payload[1])
    P = np.array([[227.3297, 0, 71.2285, 0], [0, 227.3297, 0, 71.2285],
                  [71.2285, 0, 78.0058, 0], [0, 71.2285, 0, 78.0058]])  # (4.40)
    s1, d1, d2, h, xi, alpha, rho = 1.7269e3, 3.4201e3, 9.0, 0.25, 0.1, 0.2, 2 * 0.025**2
    lam = np.linalg.eigvalsh(P)
    r414 = math.sqrt(rho**2 * (s1 + h * d1) / (xi * lam[0]))
    assert r414 == pytest.approx(0.0286, abs=5e-4)  # printed in the thesis, Example 4.1
    row = r41["radius (4.14) from the printed P, ς1, δ1"]
    assert float(row["cortege"]) == pytest.approx(r414, rel=5e-4) and row["verdict"] == "matched"
    assert float(r42["ς = 1/(ς1 + hδ1)"]["cortege"]) == pytest.approx(1 / (s1 + h * d1), rel=5e-4)
    sigma, varsigma, eps, lam_f, Td = 0.5789, 3.8730e-4, 3.0, 1.0, 20.0
    gamma = eps**2 / (sigma * (2 * lam_f - xi))
    q = xi / (2 * lam_f)
    zeta = gamma * (q ** (xi / (2 * lam_f - xi)) - q ** (2 * lam_f / (2 * lam_f - xi)))
    r429 = math.sqrt((zeta + rho**2 / (varsigma * xi)) / (lam[0] * (1 - math.exp(-xi * Td))))
    assert r429 == pytest.approx(0.3951, abs=5e-4)  # printed in the thesis, Example 4.2 (T̄ = 20 s)
    assert float(r42["radius (4.29) for T_d = 20 s, printed σ"]["cortege"]) == pytest.approx(r429, rel=5e-4)
    sigma1 = (1 - 1e-9) * (alpha - xi) * lam[0]
    corrected = sigma1 / (lam[-1] ** 2 + h * d2 * sigma1 * math.exp(2 * lam_f * h))
    corr_row = r42["σ from the corrected (4.24a) (σ ≤ σ1/(λ_max² + hδ2σ1e^{2λh})), thesis P"]["cortege"]
    assert _number(corr_row, "σ =") == pytest.approx(corrected, rel=5e-4)
    k1, k2 = -4.0, -3.0  # (4.39b)
    w = math.sqrt((k2**2 + math.sqrt(k2**4 + 4 * k1**2)) / 2)
    tau = math.atan2(-k2 * w, -k1) / w
    margin = r41["delay margin: exact, constant delay"]["cortege"]
    assert _number(margin, "τ* =") == pytest.approx(tau, rel=5e-4)
    assert _number(margin, "at ω =") == pytest.approx(w, rel=5e-4)
    assert _number(margin, "decays at") <= tau * (1 + 5e-4) and _number(margin, "grows at") >= tau * (1 - 5e-4)
    s41 = json.loads((tmp_path / "4.1" / "summary.json").read_text())
    assert s41["margins"]["exact_constant_delay"] == pytest.approx(tau, rel=1e-9)
    assert h <= s41["margins"]["lmi_h_max"] < tau  # certified for this h, and only sufficient
    follower = s41["bound_check"]["robots"][1]
    assert follower["steady_state_error"] < follower["radius_4_14"]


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
