"""Every run-time checker shown failing: a run built to break its bound is reported violated,
by the checker, in the verdict and in the summary (issue 16: "the checkers are never shown
failing").

Each run is a shipped thesis scenario with one thing changed on purpose: a gain scaled outside
its certificate, noise above the Δ its certificate was built for, a delay above the h its
certificate assumes.  The certificate is always the scenario's own; only the simulated run
leaves it.  A checker that cannot report a violation (a flag that never flips, a comparison
whose tolerance swallows a factor, a bound that ignores the run) fails here.
"""

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest

from cortege.analysis import verdict as V
from cortege.analysis.checks import delayed_checks, noise_check, platoon_checks, platoon_noise_check, tracking_checks
from cortege.runs.delayed import certify_delayed, delayed_loop
from cortege.runs.platoon import certify_platoon, loop_for as platoon_loop
from cortege.runs.protocol import run_dataset, simulate_loop
from cortege.runs.tracking import certificate_checks, certificates_for, loop_for, run_scenario
from cortege.scenario import parse_scenario
from cortege.signals.delay import ConstantDelay
from cortege.simulator import simulate

SCENARIOS = Path(__file__).parents[1] / "src" / "cortege" / "scenarios"


def shipped(name: str, **simulation) -> dict:
    data = tomllib.loads((SCENARIOS / f"{name}.toml").read_text(encoding="utf-8"))
    data["simulation"].update(simulation)
    data.pop("string_stability", None)
    return data


def scaled_noise(data: dict, factor: float) -> dict:
    noise = dict(data["noise"])
    noise["position"] = [factor * x for x in noise["position"]]
    noise["velocity"] = [factor * x for x in noise["velocity"]]
    return {**data, "noise": noise}


def assert_violated(verdict: V.Verdict, name_part: str, robot: int) -> V.BoundCheck:
    """The verdict holds a violated row ``name_part`` for ``robot``, says so first and in its dict."""
    assert verdict.certified and verdict.bounds_hold is False, verdict.headline()
    row = next(b for b in verdict.bounds if name_part in b.name and b.robot == robot)
    assert row.status == "violated" and not row.comparison.holds and row.comparison.violations > 0, row.to_dict()
    assert row.comparison.ratio > 1.0 + V.RTOL
    assert verdict.headline().startswith("CERTIFIED, but a certified bound was VIOLATED")
    assert any(n.startswith(f"robot {robot}: ") and "VIOLATED" in n for n in verdict.notes)
    d = verdict.to_dict()
    assert d["bounds_hold"] is False and any(b["status"] == "violated" and b["robot"] == robot for b in d["bounds"])
    return row


# --------------------------------------------------------------------------- the one comparison
def test_compare_flags_exactly_what_exceeds_its_allowance():
    """``measured ≤ bound·(1 + rtol) + atol`` is the only allowance: 2·rtol above is a violation,
    rtol/2 above is not, and equality holds (the steady-state row of (2.33) uses rtol = atol = 0)."""
    b = 1.0
    edge = (b + V.ATOL) * (1 + V.RTOL)
    assert not V.compare(np.array([0.5, (b + V.ATOL) * (1 + 2 * V.RTOL)]), b).holds
    assert V.compare(np.array([0.5, (b + V.ATOL) * (1 + 0.5 * V.RTOL)]), b).holds
    assert V.compare(edge * (1 - 1e-15), b).holds
    exact = V.compare(np.array([0.25, 1.0]), np.array([0.5, 1.0]), rtol=0.0, atol=0.0)
    assert exact.holds and exact.ratio == 1.0 and exact.violations == 0
    over = V.compare(np.array([0.25, 1.0 + 1e-15]), 1.0, rtol=0.0, atol=0.0)
    assert not over.holds and over.violations == 1 and over.measured_max == 1.0 + 1e-15
    # a bound that does not exist (infinite) bounds everything; a negative one nothing
    assert V.compare(1e300, np.inf).holds and not V.compare(1e-6, -1.0).holds


# --------------------------------------------------------------------------- tracking (Theorems 2.1/2.2)
@pytest.mark.slow
def test_a_gain_scaled_outside_its_certificate_violates_theorem_2_1s_envelope_and_2_2s_eta():
    """Example 2.1(a)'s certificate (P, α = 0.04, η = 0.04) handed a run whose gain is 50× the
    certified K (k₁ = −0.035, k₂ = −2.35: stable, but its slow pole −0.015 decays slower than α/2 =
    0.02) from a 2 m initial error (e₀ᵀPe₀ < 1: Theorem 2.2's hypothesis holds): ‖e‖ leaves
    the envelope and ‖Ke‖ passes η.  Both rows, the verdict and summary.json say VIOLATED."""
    data = shipped("example-2.1a", t_final=200.0)
    data["robots"][0].update({"x": 4.0, "y": 0.0})  # e₀ = (2, 0, 0, 0) off the circle's start (2, 0)
    sc = parse_scenario(data, "test")
    cert = certificates_for(sc.design)[0]
    assert cert.certified and float(cert.lyapunov_level(np.array([2.0, 0, 0, 0]))) < 1.0
    run = run_scenario(sc, certificate=dataclasses.replace(cert, K=50.0 * cert.K))
    env = assert_violated(run.verdict, "Theorem 2.1's envelope", 1)
    fb = assert_violated(run.verdict, "Theorem 2.2's η", 1)
    assert fb.comparison.measured_max > 0.04 == fb.comparison.bound_max
    table = run.summary()["bound_check"]
    assert table["envelope_respected"] is False and table["envelope_status"] == "violated"
    assert table["feedback_bound_respected"] is False and table["feedback_bound_status"] == "violated"
    assert table["max_error_to_envelope_ratio"] == env.comparison.ratio > 1.0


# --------------------------------------------------------------------------- noise (Theorem 2.3, Lemma 2.1)
@pytest.mark.slow
def test_noise_30x_above_its_delta_violates_2_33_and_lemma_2_1():
    """Example 2.2's certificate is for U(0, 2e-5) m × U(0, 1e-3) m/s; the run's noise is 30×
    that (its mean offset alone, 30·‖(A+BK)⁻¹BKδ̄‖_p ≈ 1.5e-2 m, is above (2.33) = 5.8e-3 m).  The
    Monte-Carlo check counts every run above, its status and rows say violated, and so does the
    tracking checker's comparison envelope built for the nominal noise."""
    nominal = parse_scenario(shipped("example-2.2", batch=8, t_final=40.0), "test")
    loud = parse_scenario(scaled_noise(shipped("example-2.2", batch=8, t_final=40.0), 30.0), "test")
    noise = nominal.noise.build()
    cert, ncert, _ = certificates_for(nominal.design, noise)
    assert ncert.certified
    traj = simulate_loop(loud, loop_for(loud, cert.K))
    ds = run_dataset(loud, traj)
    mc = noise_check(ds, ncert, noise, loud.simulation.steady_state_fraction)
    assert mc.status == "violated" and not mc.holds
    assert mc.runs_above_bound == 8 and mc.steady.comparison.violations == 8
    assert mc.ratio_max_to_bound > 2.0
    assert mc.to_dict()["bound_respected"] is False and mc.to_dict()["bound_status"] == "violated"
    # the rows compare against the certificate's own bounds, not a looser stand-in
    assert mc.steady.comparison.bound_max == ncert.bound_for(noise)
    e0 = np.stack([ds[n].values[0, :, 0] for n in ("ex", "ey", "evx", "evy")], axis=-1)
    lemma = ncert.envelope(e0, ds["time"].values, noise)
    assert mc.envelope.comparison.bound_max == pytest.approx(float(lemma.max()), rel=1e-12)
    assert mc.envelope.comparison.violations == int(np.sum(np.hypot(ds["ex"].values[..., 0], ds["ey"].values[..., 0])
                                                           > lemma * (1 + V.RTOL) + V.ATOL))
    rows = tracking_checks(ds, loud, cert, [], noise, ncert).rows + mc.rows
    verdict = V.Verdict.build(certificate_checks(cert, ncert), rows)
    assert_violated(verdict, "within (2.33) on the noise's support", 1)
    assert_violated(verdict, "Lemma 2.1's envelope", 1)
    assert_violated(verdict, "comparison envelope with noise terms", 1)


# --------------------------------------------------------------------------- platoon (Theorems 3.1/3.2)
def _platoon_run(sc, pc, gain: float, rho: float):
    """Example 3.1's design checked against a run whose follower applies ``gain``·K and
    ``rho``·ρ in its robust term (the leader as designed)."""
    loop = platoon_loop(sc, pc.design)
    K, r = loop.K.copy(), loop.rho.copy()
    K[1] *= gain
    r[1] *= rho
    traj = simulate_loop(sc, dataclasses.replace(loop, K=K, rho=r))
    ds = run_dataset(sc, traj, sc.build_offsets())
    reasons = V.run_reasons(traj, sc.simulation.v_min, ds["v"].values)
    assert not reasons  # no saturation, no speed floor: every bound applies
    checks = platoon_checks(ds, pc.design, traj, sc, pc.member_index, pc.noise_terms, reasons)
    return checks, V.Verdict.build(pc.checks(), checks.rows, reasons)


@pytest.mark.slow
def test_a_follower_outside_its_certificate_violates_the_platoon_envelopes_and_input_bound():
    """Example 3.1's design (Theorem 3.2, thesis ρ rule).  Run 1: the follower applies 0.1·K and
    no robust term, so the leader's acceleration (0.00125) is left uncompensated by a gain whose
    poles decay at 0.002 s⁻¹ ≪ α/2 = 0.02: robot 2's ‖e‖ and ‖e_p‖ leave their envelopes.
    Run 2: the follower's robust term is 3ρ, so ‖u‖ reaches ≈ 3ρ > η + ρ: its input bound is
    violated.  The leader's rows hold in both, and the summary's table says which failed."""
    sc = parse_scenario(shipped("example-3.1", t_final=150.0), "test")
    pc = certify_platoon(sc)
    checks, verdict = _platoon_run(sc, pc, gain=0.1, rho=0.0)
    env = assert_violated(verdict, "‖e(t)‖ within the certified envelope", 2)
    pos = assert_violated(verdict, "‖e_p(t)‖ within the certified envelope", 2)
    env_e, env_p = pc.design.envelopes()
    assert (env.comparison.bound_max, pos.comparison.bound_max) == pytest.approx(
        (float(env_e[:, 1].max()), float(env_p[:, 1].max())), rel=1e-12)  # the design's own envelopes
    assert all(b.status == "holds" for b in verdict.bounds if b.robot == 1)
    table = checks.to_dict()
    assert table["all_envelopes_respected"] is False and table["robots"][1]["envelope_status"] == "violated"
    assert table["robots"][1]["max_error_to_envelope_ratio"] > 1.0
    checks, verdict = _platoon_run(sc, pc, gain=1.0, rho=3.0)
    inp = assert_violated(verdict, "guaranteed input bound", 2)
    assert inp.comparison.measured_max > pc.design.links[1].input_bound == inp.comparison.bound_max
    assert all(b.status == "holds" for b in verdict.bounds if b.robot == 1)
    table = checks.to_dict()
    assert table["all_input_bounds_respected"] is False and table["robots"][1]["input_bound_status"] == "violated"
    assert table["robots"][1]["input_bound_respected"] is False


@pytest.mark.slow
def test_noise_above_its_delta_makes_the_platoon_monte_carlo_report_runs_above_the_bound():
    """Example 3.2 designed for its noise, run with 300× that noise (Δ 9·10⁴ times its design's):
    cortege's certified steady-state bounds (6.9e-3 m for the leader, 0.083 and 0.66 m for the
    followers: 10–100× above the nominal errors) are exceeded by every run of every robot, and
    the table says the bounds are not respected."""
    data = shipped("example-3.2", batch=4)
    nominal, loud = parse_scenario(data, "test"), parse_scenario(scaled_noise(data, 300.0), "test")
    pc = certify_platoon(nominal)
    traj = simulate_loop(loud, platoon_loop(loud, pc.design))
    ds = run_dataset(loud, traj, loud.build_offsets())
    mc = platoon_noise_check(ds, pc.design, loud.simulation.steady_state_fraction, None)
    for robot in mc.robots:
        assert robot.runs_above_certified_bound == 4, robot.to_dict()
        assert robot.steady_state_error["min"] > robot.certified_bound
        assert robot.to_dict()["ratio_max_to_certified_bound"] > 1.0
    assert mc.all_bounds_respected is False and mc.to_dict()["all_bounds_respected"] is False


# --------------------------------------------------------------------------- delayed platoon (Theorem 4.1)
@pytest.mark.slow
def test_a_delay_above_h_and_past_the_margin_violates_theorem_4_1s_envelope():
    """Example 4.1's certificate is for τ ≤ h = 0.25; the run's follower measures 0.45 s late, past
    the exact constant-delay margin 0.364 s, so the formation change's error grows: the
    follower's envelope row is violated (by 1300×) in the checker, the verdict and the table."""
    sc = parse_scenario(shipped("example-4.1", t_final=25.0), "test")
    dc = certify_delayed(sc, tightest=False)
    assert dc.certificate.spec.h == 0.25
    loop = delayed_loop(sc, dc.leader.K, dc.follower.K)
    s = sc.simulation
    traj = simulate(loop, sc.initial_states(), dt=s.dt, t_final=s.t_final, record_interval=s.record_interval,
                    delay=ConstantDelay(0.45))
    ds = run_dataset(sc, traj, sc.build_offsets())
    reasons = V.run_reasons(traj, s.v_min, ds["v"].values)
    checks = delayed_checks(ds, dc, traj, sc, None, reasons)
    verdict = V.Verdict.build(dc.checks(), checks.rows, reasons)
    row = assert_violated(verdict, "Theorem 4.1's envelope", 2)
    assert row.comparison.bound_max == pytest.approx(float(dc.envelope[:, 1].max()), rel=1e-12)  # the certified one
    assert row.comparison.measured_max > 10 * checks.robots[1].steady_state_envelope
    assert checks.all_envelopes_respected is False and checks.to_dict()["robots"][1]["envelope_status"] == "violated"
    assert verdict.bounds[0].status == "holds"  # the undelayed leader is unaffected
