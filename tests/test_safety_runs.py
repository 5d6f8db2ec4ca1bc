"""Runs with a safety filter: the shipped safety scenarios, the verdict's honesty about the
filter, and the [safety] / [[obstacles]] / per-robot reference keys."""

from __future__ import annotations

import json

import numpy as np
import pytest

import cortege
from cortege.errors import ScenarioError
from cortege.scenario import load_scenario

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def swap8():
    return cortege.run("swap-8", figures=False)


@pytest.fixture(scope="module")
def crossing():
    return cortege.run("columns-crossing", figures=False)


def test_swap_reaches_goals_without_collision_where_the_unfiltered_run_collides(swap8):
    r = swap8.safety
    assert r.min_separation >= 0.0  # no pair ever closer than Dₛ at a recorded sample
    # the filter's own gap is against Dₛ + margin (1 % of Dₛ = 4 mm), at every RK4 stage: it is crossed by the
    # integration error only (~1e-5 m at dt = 0.01 s), far less than the margin
    assert abs(min(r.filter_counters["min_pair_gap"], 0.0)) < 0.1 * 0.01 * swap8.scenario.safety.radius
    assert r.infeasible_steps == 0 and r.safe_stops == 0 and r.deadlocks == ()
    assert r.error_final < 0.01  # every robot at its antipode
    w = r.without_filter
    assert w["min_separation_m"] == pytest.approx(-0.4, abs=1e-6)  # all robots meet at the centre
    assert not w["collision_free"]
    assert 0.05 < r.intervention_rate < 0.5


def test_every_bound_is_not_applicable_while_the_filter_acts_and_console_agrees_with_summary(swap8):
    v = swap8.verdict
    assert v.certified and not v.bounds_applicable
    note = next(n for n in v.notes if n.startswith("the safety filter changed u"))
    assert "bounds apply only from each robot's last intervention" in note
    whole = [b for b in v.bounds if "after the filter" not in b.name and "barrier invariance" not in b.name]
    assert whole and all(b.status == "not applicable" and "safety filter" in b.reason for b in whole)
    # the filter's own guarantee needs the filtered u realised: at rest the speed floor shrinks its lateral part
    (sep,) = [b for b in v.bounds if "barrier invariance" in b.name]
    assert sep.status == "not applicable" and "did not realise the filtered u" in sep.reason
    assert sep.comparison.measured_max <= 1.0  # still, no pair closer than Dₛ
    summary = json.loads(json.dumps(swap8.summary()))
    assert summary["verdict"]["headline"] == swap8.report_lines()[0]
    assert summary["safety"]["collision_free"] is True
    robots = summary["safety"]["robots"]
    dt = swap8.scenario.simulation.dt
    for row in robots:
        assert row["intervention_steps"] > 0
        assert row["bounds_apply_from_s"] == pytest.approx(row["last_s"] + dt)
    # the counters are per step: the step counts agree with the trajectory's
    assert sum(row["intervention_steps"] for row in robots) == int(swap8.trajectory.counts["filter_active"].sum())


def test_restarted_envelope_holds_after_the_last_intervention(crossing):
    rows = [b for b in crossing.verdict.bounds if "after the filter" in b.name]
    assert len(rows) == crossing.scenario.n_robots  # every robot was deflected at the crossing
    assert all(b.status == "holds" for b in rows)
    (sep,) = [b for b in crossing.verdict.bounds if "barrier invariance" in b.name]
    assert sep.status == "holds"  # feasible throughout, realised exactly (at speed), every pair started safe
    assert sep.comparison.measured_max == pytest.approx(0.4 / (0.4 + crossing.safety.min_separation))
    assert crossing.verdict.bounds_hold is True
    assert "the applicable ones hold" in crossing.verdict.headline()
    r = crossing.safety
    assert r.min_separation >= 0 and r.without_filter["min_separation_m"] < 0


def test_wedge_keeps_obstacle_clearance_and_regroups():
    res = cortege.run("wedge-obstacles", figures=False)
    r = res.safety
    assert r.min_clearance is not None and r.min_clearance >= 0.0
    assert r.without_filter["min_obstacle_clearance_m"] < 0  # the unfiltered wedge drives through obstacles
    assert r.min_separation >= 0
    assert r.error_final < 1e-3  # regrouped: every follower back at its offset
    assert all(row.steps > 0 for row in r.robots)


def test_a_filter_that_never_acts_changes_no_verdict():  # (a lone robot: no pair, so no separation row)
    base = load_scenario("columns-crossing").model_dump()
    base["robots"] = base["robots"][:1]  # one robot: nothing to avoid
    alone = cortege.run(base, figures=False)
    del base["safety"]
    bare = cortege.run(base, figures=False)
    assert alone.safety.intervention_rate == 0.0 and alone.safety.robots[0].last_s is None
    assert alone.verdict.to_dict() == bare.verdict.to_dict()
    np.testing.assert_allclose(alone.dataset["x"].values, bare.dataset["x"].values, rtol=0, atol=1e-9)


def _crossing(**changes):
    d = load_scenario("columns-crossing").model_dump()
    for key, value in changes.items():
        d[key] = value
    return d


@pytest.mark.parametrize("changes, message", [
    ({"safety": None, "obstacles": [{"kind": "circle", "center": [5, 5], "radius": 1}]}, "need a [safety] section"),
    ({"safety": {"radius": 0.4}}, "safety.acceleration is missing"),
    ({"safety": {"radius": 0.4, "acceleration": 2.0}, "saturation": {"u_max": 1.0}}, "exceeds saturation.u_max"),
    ({"safety": {"radius": 2.0, "acceleration": 1.0}}, "closer than safety.radius"),
    ({"obstacles": [{"kind": "circle", "center": [-6.0, 0.1], "radius": 0.3}]}, "starts inside an obstacle"),
    ({"obstacles": [{"kind": "wall", "point": [0, 5], "normal": [0, 0]}]}, "normal must be a nonzero vector"),
    ({"safety": {"radius": 0.4, "acceleration": 1.0, "cutoff": 0.3}}, "must exceed radius"),
    ({"safety": {"radius": 0.4, "acceleration": 1.0, "mode": "central"}}, "safety.mode"),
    ({"safety": {"radius": 0.4, "acceleration": 1.0, "mode": "decentralized"}},
     "safety.mode: Input should be 'centralised' or 'decentralised' (got 'decentralized'); did you mean 'decentralised'?"),
    ({"obstacles": [{"kind": "square", "center": [5, 5]}]}, "unknown kind 'square'; use one of circle, wall"),
])
def test_bad_safety_input_is_refused_naming_the_field(changes, message):
    with pytest.raises(ScenarioError, match=None) as exc:
        load_scenario(_crossing(**changes))
    assert message in str(exc.value)


def test_engine_numba_takes_a_centralised_filter_and_a_team_and_refuses_the_decentralised_mode():
    d = _crossing()
    d["simulation"]["engine"] = "numba"
    assert load_scenario(d).team
    w = load_scenario("wedge-obstacles").model_dump()
    w["simulation"]["engine"] = "numba"
    assert load_scenario(w).safety.mode == "centralised"
    w["safety"]["mode"] = "decentralised"
    with pytest.raises(ScenarioError, match="runs the centralised safety filter only"):
        load_scenario(w)


def test_team_needs_a_reference_per_robot_and_platoons_refuse_them():
    d = _crossing()
    d["robots"][3].pop("reference")
    with pytest.raises(ScenarioError, match=r"robots\[3\] has no reference"):
        load_scenario(d)
    w = load_scenario("wedge-obstacles").model_dump()
    w["robots"][0]["reference"] = {"kind": "ramp", "velocity": [0.5, 0.0]}
    with pytest.raises(ScenarioError, match="team of independent trackers"):
        load_scenario(w)
    d = _crossing()
    d["robots"][0]["reference"]["velocty"] = [1, 0]
    with pytest.raises(ScenarioError, match=r"robots\[0\]\.reference\.velocty: unknown key 'velocty'; did you mean 'velocity'"):
        load_scenario(d)


def test_move_robots_face_their_goal_at_rest():
    sc = load_scenario("swap-8")
    x0 = sc.initial_states()[0]
    goal = np.array([m.goal for m in sc.build_reference().members])
    heading = np.arctan2(goal[:, 1] - x0[:, 1], goal[:, 0] - x0[:, 0])
    np.testing.assert_allclose(np.cos(x0[:, 2] - heading), 1.0, atol=1e-12)
    assert np.all(x0[:, 3] == 0.0)


@pytest.mark.parametrize("name", ["swap-16", "swap-32"])
def test_larger_swaps_end_at_their_goals_without_deadlock(name):
    r = cortege.run(name, figures=False).safety
    assert r.min_separation >= 0.0
    assert r.deadlocks == () and r.infeasible_steps == 0
    assert r.error_final < 0.02


def test_without_the_bias_the_symmetric_swap_deadlocks_and_the_report_says_so():
    d = load_scenario("swap-8").model_dump()
    d["safety"]["bias"] = 0.0
    res = cortege.run(d, figures=False)
    r = res.safety
    assert r.deadlocks  # robots stopped away from their goals, the filter still acting at the end
    assert r.min_separation >= 0  # still safe: the filter holds them apart
    final = np.hypot(res.dataset["ex"].values[-1, 0], res.dataset["ey"].values[-1, 0])
    assert all(final[k - 1] > 0.2 for k in r.deadlocks)
    assert "deadlocks: robot" in res.safety_lines()[0]
    assert f"DEADLOCK: {len(r.deadlocks)} robot(s)" in res.verdict.headline()
    assert res.summary()["verdict"]["alarms"] == list(res.verdict.alarms)
    # every robot still far from its goal and hardly moving at the end is counted (not only the slowest)
    stuck = [k + 1 for k in range(8) if final[k] > 0.2]
    assert list(r.deadlocks) == stuck


def test_reproduce_reports_the_safety_examples(tmp_path):
    import re

    from cortege.reproduce import reproduce

    (report,) = reproduce(tmp_path, ["safety"])
    swap, stuck, adaptive = (r.cortege for r in report.rows)
    gap = float(re.search(r"with the filter ([-0-9.e]+) m", swap).group(1))
    assert gap >= 0 and "without it -0.4 m" in swap
    assert int(re.search(r"deadlocked robots (\d+) of 8", stuck).group(1)) > 0
    assert "within its bound: True" in adaptive
    for name in report.figures.values():
        assert (tmp_path / "safety" / name).stat().st_size > 10_000
    assert "safety filter changed u" in report.verdict


def test_a_collision_with_a_feasible_filter_would_be_reported_violated():
    # the check itself, on a report whose closest pair came inside Dₛ while nothing excused it
    import dataclasses

    from cortege.analysis.checks import separation_rows

    res = cortege.run("columns-crossing", figures=False)
    broken = dataclasses.replace(res.safety, min_separation=-0.05)
    (row,) = separation_rows(broken, res.trajectory, res.trajectory and res.scenario.build_safety(), 0.4)
    assert row.status == "violated" and row.comparison.measured_max == pytest.approx(0.4 / 0.35)
    d = load_scenario("swap-16").model_dump()
    d["safety"].update(mode="decentralised", compare=False)
    dec = cortege.run(d, figures=False)
    (row,) = [b for b in dec.verdict.bounds if "barrier invariance" in b.name]
    assert dec.safety.infeasible_steps > 0 and row.status == "not applicable"
    assert "no feasible u" in row.reason
    # the decentralised shares conflict in this crowd and the safe stops collide: the headline says so
    assert dec.safety.min_separation < 0
    assert f"COLLISION: two robots came {-dec.safety.min_separation:.3g} m inside" in dec.verdict.headline()


def test_robots_far_faster_than_their_references_still_enter_the_cutoff_safely():
    # at rest 16 m apart, each tracking a point beyond the other: the law's catch-up runs them at
    # several m/s, far above the references' speed (0): a cutoff from the references would let the
    # pair enter it closing faster than it can brake; the filter's own grows with the speeds
    d = _crossing()
    d["robots"] = [{"x": -8.0, "y": 0.01, "theta": 0.0, "v": 0.0,
                    "reference": {"kind": "ramp", "velocity": [0.0, 0.0], "start": [2.0, 0.0]}},
                   {"x": 8.0, "y": 0.0, "theta": 3.141592653589793, "v": 0.0,
                    "reference": {"kind": "ramp", "velocity": [0.0, 0.0], "start": [-2.0, 0.0]}}]
    d["simulation"]["t_final"] = 20.0
    res = cortege.run(d, figures=False)
    assert float(np.abs(res.dataset["v"].values).max()) > 2.0
    assert res.safety.min_separation >= 0 and not res.verdict.alarms
    (row,) = [b for b in res.verdict.bounds if "barrier invariance" in b.name]
    assert row.status != "violated"
    assert res.safety.cutoff > 0.4 + (2 * 2.0) ** 2 / 4.0  # grown past what 2 m/s each needs


def test_a_lone_robot_with_a_filter_writes_a_valid_summary(tmp_path):
    d = _crossing()
    d["robots"] = d["robots"][:1]
    d["obstacles"] = [{"kind": "circle", "center": [0.0, 0.0], "radius": 0.5}]  # on its path
    res = cortege.run(d, out=tmp_path / "one")
    summary = json.loads((tmp_path / "one" / "summary.json").read_text())
    assert summary["safety"]["min_separation_m"] is None  # no pair: not +inf (JSON has none)
    assert summary["safety"]["min_obstacle_clearance_m"] >= 0
    assert res.safety.error_final < 0.01  # keep-right took it round the circle, and on along its path


def test_braking_above_a_max_is_refused():
    d = _crossing()
    d["saturation"] = {"a_max": 0.1}
    with pytest.raises(ScenarioError, match=r"exceeds saturation.a_max \(0.1\)"):
        load_scenario(d)


def test_a_follower_regains_its_bounds_only_after_the_robots_ahead_of_it():
    res = cortege.run("wedge-obstacles", figures=False)
    starts = [r.bounds_apply_from_s for r in res.safety.robots]
    lasts = [r.last_s for r in res.safety.robots]
    for i in range(1, len(starts)):
        assert starts[i] >= starts[i - 1]
        assert starts[i] == pytest.approx(max(lasts[: i + 1]) + res.scenario.simulation.dt)


def test_a_team_robot_the_filter_never_touched_keeps_its_bound_from_the_start():
    d = _crossing()
    d["robots"].append({"x": 0.0, "y": 30.0, "reference": {"kind": "ramp", "velocity": [0.5, 0.0],
                                                             "start": [0.0, 30.0]}})
    res = cortege.run(d, figures=False)
    far = res.safety.robots[-1]
    assert far.steps == 0 and far.bounds_apply_from_s == 0.0
    (row,) = [b for b in res.verdict.bounds if b.robot == len(d["robots"]) and "never changed" in b.name]
    assert row.status == "holds"


def test_the_cli_takes_a_shipped_name_even_beside_a_folder_of_that_name(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from cortege.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "columns-crossing").mkdir()  # an earlier --out
    out = CliRunner().invoke(main, ["validate", "columns-crossing"])
    assert out.exit_code == 0 and "columns-crossing: valid — 10 robot(s)" in out.output
