"""One verdict per run (cortege.analysis.verdict): one test per class of false verdict seen on the
earlier code (issue "One honest verdict per run"), each built to fail there.

The runs are shipped thesis scenarios changed in one place each, so that what makes a bound
not apply (saturation, noise, a spread batch, switching, a long delayed chain) is the only
change.  The console is the result's ``report_lines()``, what ``cortege run`` prints.
"""

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from cortege.analysis import verdict as V
from cortege import run as cortege_run
from cortege.scenario import parse_scenario
from cortege.sweep import evaluate_point

pytestmark = pytest.mark.slow  # end to end: whole scenarios, CLI processes (pytest -m "not slow" skips)

SCENARIOS = Path(__file__).parents[1] / "src" / "cortege" / "scenarios"


def shipped(name: str) -> dict:
    return tomllib.loads((SCENARIOS / f"{name}.toml").read_text(encoding="utf-8"))


def run(data: dict):
    return cortege_run(parse_scenario(data, "test"))


def run_and_write(data: dict, out: Path):
    """Run without figures and read back the summary.json it wrote."""
    r = run(data)
    r.write(out, figures=False)
    return r, json.loads((out / "summary.json").read_text())


def with_noise(data: dict, amplitude: float) -> dict:
    data["noise"] = {"kind": "uniform", "position": [-amplitude, amplitude], "velocity": [-amplitude, amplitude]}
    return data


def delayed_chain(followers: int) -> dict:
    """Example 4.1 with its formation repeated for ``followers`` followers."""
    data = shipped("example-4.1")
    data["followers"]["count"] = followers
    data["formation"]["start"] = data["formation"]["start"] * followers
    data["formation"]["end"] = data["formation"]["end"] * followers
    data["simulation"]["t_final"] = 40.0
    return data


def assert_rows_consistent(verdict):
    """A row's ratio and flag are one comparison: ratio ≤ 1 + rtol exactly when it holds."""
    for b in verdict.bounds:
        assert (b.comparison.ratio <= 1 + V.RTOL) == b.comparison.holds, b.to_dict()
        assert (b.comparison.violations == 0) == b.comparison.holds
        assert b.holds is (b.comparison.holds if b.applicable else None)


def rows(verdict, name_part: str, robot: int | None = None):
    return [b for b in verdict.bounds if name_part in b.name and (robot is None or b.robot == robot)]


# --------------------------------------------------------------------------- 1. console = summary
def test_a_thesis_rho_rule_that_fails_is_not_certified_in_console_and_summary(tmp_path):
    """Robot 3 starts 21 m off its offset: its sup W > 1, so the 'thesis' rule's ρ₄ = η + ρ₃ is
    not guaranteed. The old console printed 'followers: … CERTIFIED' and 'all certified
    envelopes respected: True' while summary.json had platoon.certified = false."""
    data = shipped("example-3.1")
    data["followers"]["count"] = 3
    data["formation"]["start"] = [[1.0, -1.0]] * 3
    data["formation"]["end"] = [[-1.0, 1.0]] * 3
    data["robots"] += [{"x": 25.0, "y": -1.8, "theta": 1.5707963267948966, "v": 0.05},
                       {"x": 26.0, "y": -2.8, "theta": 1.5707963267948966, "v": 0.05}]
    data["simulation"]["t_final"] = 100.0
    del data["string_stability"]
    r, summary = run_and_write(data, tmp_path)
    assert summary["platoon"]["certified"] is False
    assert summary["verdict"]["certified"] is False and summary["verdict"] == r.verdict.to_dict()
    first = r.report_lines()[0]
    assert first.startswith("NOT CERTIFIED: ") and "ρ chain" in first and "rho_rule" in first
    # robot 4's bounds rest on ρ₄, which is not guaranteed: they are not applicable, not "respected"
    for b in [b for b in r.verdict.bounds if b.robot == 4]:
        assert b.status == "not applicable" and "predecessor" in b.reason
    assert_rows_consistent(r.verdict)


# --------------------------------------------------------------------------- 2. sweeps
def test_a_sweep_without_simulation_certifies_every_certificate_not_the_leader_only():
    """followers.alpha = 0.2 makes Theorem 3.2 infeasible for the followers (η = 0.04, μ = 4, 0.3);
    the old simulate = false sweep reported certified = 1 there (the leader's certificate)."""
    base = shipped("example-3.1")
    del base["followers"]["gain"]
    good = evaluate_point(base, {"followers.alpha": 0.02}, simulate=False)
    bad = evaluate_point(base, {"followers.alpha": 0.2}, simulate=False)
    assert good["certified"] == 1.0
    assert bad["certified"] == 0.0 and bad["status"] == "ok"


# --------------------------------------------------------------------------- 3. noise in a delay run
def test_noise_in_a_delay_run_is_in_the_certificate_and_every_bound_holds():
    """Example 4.1 with uniform noise of ±0.01: the leader's measured ‖u‖ is far above the
    noise-free ρ = 0.00125 the old certificate assumed. Now ρ₂ includes the leader's noise terms
    (Assumption 3.2 holds in the simulation), the envelopes include sup‖Kδ‖, and summary.json
    records the noise model."""
    r = run(with_noise(shipped("example-4.1"), 0.01))
    s = r.summary()
    assert s["noise"]["model"]["kind"] == "uniform" and s["noise"]["followers_sup_K_delta"] > 0
    lead_u = float(r.dataset["u_norm"].isel(robot=0).max())
    assert lead_u > 10 * 0.00125  # the noise-free ρ would be violated by far
    assert r.rho[1] >= lead_u  # the ρ certified now bounds the leader's measured input
    assert r.verdict.certified and r.verdict.bounds_applicable and r.verdict.bounds_hold
    assert_rows_consistent(r.verdict)


def test_a_four_robot_delayed_platoon_with_noise_holds_every_applicable_bound():
    """The old code reported 'envelope VIOLATED' on this run (noise left out of ρ)."""
    r = run(with_noise(delayed_chain(3), 0.005))
    assert r.verdict.certified and r.verdict.bounds_hold is True
    assert all(b.status in ("holds", "vacuous") for b in r.verdict.bounds)
    for i in range(1, 4):  # Assumption 3.2 on the simulation: each ρ bounds the predecessor's ‖u‖
        assert r.rho[i] >= float(r.dataset["u_norm"].isel(robot=i - 1).max())


# --------------------------------------------------------------------------- 4. spread batches
@pytest.mark.parametrize("name", ["example-3.1", "example-4.1"])
def test_a_batch_with_an_initial_spread_is_checked_member_by_member(name):
    """Example 3.1 with batch = 4, initial_spread = 0.1: the old code built e(0), ρ and the
    envelopes from member 0 and reported ratio 1.32 even for the leader's own envelope."""
    data = shipped(name)
    data["simulation"].update(batch=4, initial_spread=0.1, t_final=100.0)
    data.pop("string_stability", None)
    r = run(data)
    assert r.checks.per_batch_member is True
    env = rows(r.verdict, "envelope")
    assert env and all(b.applicable and b.comparison.holds for b in env), [b.line() for b in env]
    lead = [b for b in env if b.robot == 1][0]
    assert lead.comparison.ratio <= 1.0
    assert r.verdict.certified and r.verdict.bounds_hold


def test_the_spread_members_own_envelopes_are_tighter_than_the_worst_one():
    """Per member: the member closest to its target has a smaller envelope than the batch's worst,
    so a single worst-case envelope would not have been a per-member check."""
    from cortege.runs.platoon import certify_platoon

    data = shipped("example-3.1")
    data["simulation"].update(batch=3, initial_spread=0.3, t_final=50.0)
    pc = certify_platoon(parse_scenario(data, "test"))
    per, _ = pc.design.envelopes(per_member=True)  # (T, m, n)
    worst, _ = pc.design.envelopes()
    assert per.shape[1] == 3
    assert np.allclose(per.max(axis=1), worst)
    assert per[0, :, 0].min() < 0.9 * worst[0, 0]


# --------------------------------------------------------------------------- 5. consistent rows
def test_a_row_ratio_and_its_flag_are_one_comparison():
    """The old delay check gave ratio 0.0 beside envelope_respected = false: the ratio skipped
    samples whose envelope was below 1e-9, the flag did not."""
    zero_env = V.compare(np.array([0.0, 1e-6]), np.array([0.0, 0.0]))
    assert not zero_env.holds and zero_env.ratio > 1 and zero_env.violations == 1
    on_target = V.compare(np.zeros(3), np.zeros(3))
    assert on_target.holds and on_target.ratio == 0.0
    edge = V.compare(np.array([1.0]), np.array([1.0]))
    assert edge.holds and edge.ratio <= 1.0
    assert not V.compare(np.array([1.0 + 1e-6]), np.array([1.0])).holds


# --------------------------------------------------------------------------- 6. saturation
def test_active_saturation_makes_the_bounds_not_applicable_and_is_warned():
    """u_max below the circle's own acceleration: the old run said 'certified envelope
    VIOLATED' with applicable = true."""
    data = shipped("example-2.1a")
    data["saturation"] = {"u_max": 0.001}
    data["simulation"]["t_final"] = 100.0
    r = run(data)
    v = r.verdict
    assert v.certified and v.bounds_applicable is False and v.bounds_hold is None
    assert all(b.status == "not applicable" for b in v.bounds)
    assert any("saturation u_max active on" in n and "% of steps" in n for n in v.notes)
    assert any("below the reference's own acceleration" in n for n in v.notes)  # the advisory
    assert "do not apply" in r.report_lines()[0] and "VIOLATED" not in "\n".join(r.report_lines())


# --------------------------------------------------------------------------- 7. switching radius
def test_a_switching_run_shows_the_dwell_time_radius_not_4_14():
    """Example 4.2 switches every 20 s: (4.29) applies, (4.14) does not; the old console printed
    'radius (4.14) = 0.01231' beside a 0.44 m steady-state error."""
    data = shipped("example-4.2")
    data["simulation"]["t_final"] = 60.0
    r = run(data)
    row = r.checks.robots[1].to_dict()  # as summary.json writes it
    assert "radius_4_14" not in row and row["radius_4_14_without_switching"] > 0
    assert row["radius_4_29"] > row["radius_4_14_without_switching"]
    text = "\n".join(r.report_lines())
    assert "radius (4.29)" in text and "radius (4.14)" not in text


# --------------------------------------------------------------------------- 8. vacuous bounds
def test_a_bound_beyond_the_scenarios_scale_is_called_vacuous():
    """Along a delayed chain ρ grows ~25× per follower: robot 3's radius is thousands of metres
    against a 1.4 m spacing. True, but it says nothing, and the verdict says so."""
    data = delayed_chain(3)
    data["simulation"]["t_final"] = 100.0  # robot 2's envelope has settled near its 0.015 m radius
    r = run(data)
    status = {b.robot: b.status for b in rows(r.verdict, "envelope")}
    assert status[2] == "holds" and status[3] == "vacuous" and status[4] == "vacuous"
    assert r.checks.robots[2].radius_vacuous is True
    assert any("vacuous" in n and "scale" in n for n in r.verdict.notes)
    assert "(vacuous)" in "\n".join(r.report_lines())


# --------------------------------------------------------------------------- 9. the law that ran
def test_without_the_robust_term_the_string_stability_headline_is_the_bare_gain():
    """robust_term = false in a platoon: the law is u = Ke. The old headline described the
    boundary layer of a robust term the run did not use (peak 1.001 vs the law's 1.2475), and the
    simulation applied the robust term anyway."""
    data = shipped("example-3.1")
    data["followers"].update(robust_term=False, gain=[-4.0, -3.0], alpha=0.2, theorem="3.1")
    data["followers"].pop("eta"), data["followers"].pop("mu1"), data["followers"].pop("mu2")
    data["followers"]["rho_rule"] = "certified"
    data["followers"].pop("boundary_layer")
    data["simulation"]["t_final"] = 100.0
    del data["string_stability"]
    r = run(data)
    a = r.stability["analysis"]
    # the bare gain's peak |(k_d s + k_p)/(s² + k_d s + k_p)|, closed form at ω*² = k_p²(√(1 + 2k_d²/k_p) − 1)/k_d²
    kp, kd = 4.0, 3.0
    w = np.sqrt(kp**2 * (np.sqrt(1 + 2 * kd**2 / kp) - 1) / kd**2)
    peak = abs((kd * 1j * w + kp) / (kp - w**2 + kd * 1j * w))
    assert peak == pytest.approx(1.2475, abs=1e-4)
    assert a["peak_gain"] == pytest.approx(a["without_robust_term"]["peak_gain"]) == pytest.approx(peak, rel=1e-6)
    assert "without the robust term" in a["model"]
    assert float(np.abs(r.trajectory.outputs["u_robust"]).max()) == 0.0  # no robust term was applied
    assert r.verdict.certified and r.verdict.bounds_hold  # the route that holds without it


# --------------------------------------------------------------------------- 10. smaller
def test_an_unwritable_out_is_one_line_before_the_run(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "cortege.cli", "run", str(SCENARIOS / "column-50.toml"),
                           "--out", "/proc/nope"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "--out /proc/nope" in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""


def test_run_json_prints_the_summary_with_its_verdict(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "cortege.cli", "run", str(SCENARIOS / "example-2.1b.toml"),
                           "--out", str(tmp_path), "--no-figures", "--json"], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    printed = json.loads(proc.stdout)
    assert printed == json.loads((tmp_path / "summary.json").read_text())
    assert set(printed["verdict"]) >= {"certified", "bounds_applicable", "bounds_hold", "notes"}


def test_a_violated_bound_is_reported_violated_and_leads_the_headline():
    ok = V.check("bound a", 1, np.array([0.5]), 1.0)
    bad = V.check("bound b", 2, np.array([1.5]), 1.0)
    v = V.Verdict.build([V.CertificateCheck("c", True)], [ok, bad])
    assert v.certified and v.bounds_applicable and v.bounds_hold is False
    assert v.headline().startswith("CERTIFIED, but a certified bound was VIOLATED") and "robot 2" in v.headline()
    assert bad.status == "violated" and any("VIOLATED" in n for n in v.notes)
    unc = V.Verdict.build([V.CertificateCheck("Theorem 2.1", False, "solver status infeasible")], [ok])
    assert unc.headline() == "NOT CERTIFIED: Theorem 2.1: not certified — solver status infeasible"


def test_an_uncertified_follower_gain_is_not_certified_and_the_run_is_written(tmp_path):
    """A destabilising follower gain: Theorem 3.2 fails, its P bounds nothing. The earlier code
    ended in 'Singular matrix'; now the verdict says why and the summary has no infinite number."""
    data = shipped("example-3.1")
    data["followers"]["gain"] = [-0.0007, 0.01]
    data["simulation"]["t_final"] = 50.0
    del data["string_stability"]
    r, summary = run_and_write(data, tmp_path)
    assert summary["verdict"]["certified"] is False
    assert r.report_lines()[0].startswith("NOT CERTIFIED: followers: Theorem 3.2")
    assert [b.status for b in r.verdict.bounds if b.robot == 2] == ["not applicable"] * 3


# --------------------------------------------------------------------------- Lemma 4.1's rate
def test_offsets_slower_than_xi_are_bounded_at_their_own_rate_never_a_faster_one():
    """‖φ‖ ≤ εe^{−λt} bounds the forcing at the offsets' own λ or slower, never faster: with
    ξ/2 < λ < ξ the envelope uses λ (it used ξ, claiming a decay the offsets do not have), and
    with 2λ ≤ ξ Lemma 4.1 gives nothing, which is said, not papered over."""
    from cortege.errors import InfeasibleDesign
    from cortege.runs.delayed import certify_delayed

    data = shipped("example-4.1")
    data["formation"]["rate"] = 0.08  # ξ = 0.1
    data["simulation"]["t_final"] = 60.0
    sc = parse_scenario(data, "test")
    assert certify_delayed(sc, tightest=False).constants[0].lam == 0.08
    r = run(data)
    follower = [b for b in r.verdict.bounds if b.robot == 2]
    assert follower and all(b.status == "holds" for b in follower), [b.to_dict() for b in follower]
    data["formation"]["rate"] = 0.04
    with pytest.raises(InfeasibleDesign, match=r"rate λ = 0.04, but Lemma 4.1 .* needs 2λ > ξ = 0.1"):
        certify_delayed(parse_scenario(data, "test"), tightest=False)
    point = evaluate_point(data, {"formation.rate": 0.04}, simulate=False)  # a sweep keeps the reason
    assert point["certified"] == 0.0 and "needs 2λ > ξ" in point["message"]


def test_an_uncertified_noise_bound_is_not_applicable_not_violated():
    data = shipped("example-2.2")
    data["design"].update({"gain": [-1.6724, -0.7615], "b": 1.0})  # Theorem 2.3 does not certify it at b = 1
    data["simulation"]["batch"] = 4
    r = run(data)
    assert not r.noise_certificate.certified
    assert r.monte_carlo.status == "not applicable" and not r.monte_carlo.rows
    assert r.monte_carlo.to_dict()["reason"].startswith("the gain is not certified for this noise")

