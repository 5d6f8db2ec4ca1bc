"""The bridge (cortege.bridge): cortege's designed law driving kinematic (v, ω) robots.

1. Unicycle kinematics stepped by forward Euler with the bridge's (v, ω) is forward Euler applied
   to cortege's closed loop, so it agrees with cortege's own RK4 run to first order in dt: the
   difference of the error norms halves with dt (a different law would not converge at all).
2. IR-SIM's differential-drive robots (headless), commanded by the bridge, move exactly as that
   Euler loop (IR-SIM's ``differential_kinematics`` is forward Euler) and their position errors,
   computed here from IR-SIM's poses, converge as in cortege's run of the same scenario.
3. One call at a time: the law against its closed form (2.7)/(2.5), the dynamic extension's v
   integrated over uneven intervals, ``speeds`` re-seeding, the limits, reset and snapshots, and
   bad input.
"""

from __future__ import annotations

import contextlib
import io
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cortege
from cortege.bridge import Controller, ControllerState, controller

ROOT = Path(__file__).resolve().parents[1]

#: A team of two trackers (Chapter 2, Theorem 2.1 with K = [−I, −2I]: a double pole at −1 s⁻¹):
#: robot 1 on a circle (radius 1.5 m, 0.3 m/s), robot 2 on a straight line, both starting off it.
TEAM = {
    "name": "bridge-team",
    "robots": [
        {"x": 1.2, "y": -0.3, "theta": 1.0, "v": 0.1,
         "reference": {"kind": "circle", "radius": 1.5, "angular_rate": 0.2}},
        {"x": -1.0, "y": 0.5, "theta": 0.0, "v": 0.15,
         "reference": {"kind": "ramp", "velocity": [0.2, 0.1], "start": [-1.5, 0.0]}},
    ],
    "design": {"theorem": "2.1", "alpha": 0.5, "gain": [-1.0, -2.0]},
    "simulation": {"dt": 0.05, "t_final": 20.0, "record_interval": 0.05},
}

#: A 3-robot platoon (Chapter 3, Theorem 3.1 with the robust term (3.8), ρ along the chain):
#: the leader on a circle (radius 2 m, 0.2 m/s); follower 2 starts in place, follower 3 off it.
PLATOON = {
    "name": "bridge-platoon",
    "reference": {"kind": "circle", "radius": 2.0, "angular_rate": 0.1},
    "robots": [{"x": 2.2, "y": -0.1}, {"x": 2.5, "y": -0.9}, {"x": 2.0, "y": -1.6}],
    "design": {"theorem": "2.1", "alpha": 0.5, "gain": [-1.0, -2.0]},
    "followers": {"theorem": "3.1", "alpha": 0.5, "gain": [-1.0, -2.0], "layer_gain": 2.0},
    "formation": {"start": [[0.3, -0.8], [-0.3, -0.8]]},
    "simulation": {"dt": 0.05, "t_final": 20.0, "record_interval": 0.05},
}

#: Robot + bridge is forward Euler, cortege's run RK4: their error norms differ by O(dt).  At the
#: scenarios' dt = 0.05 s the largest difference measured is 4.3 % of the largest initial ‖e‖
#: (platoon robot 3; team 0.8 %); the tolerance is about twice that.
EULER_TOLERANCE = 0.1
#: Halving dt divides the difference by 2 for a first-order method (measured 2.00–2.27 here); the
#: interval excludes 1 (no convergence: not the same law) and 4 (a second-order method).  (Robots
#: start moving: a start at rest runs on the speed floor v_min, whose kink max(|v|, v_min) spoils
#: the clean order of the maximum difference, though not the convergence.)
FIRST_ORDER = (1.7, 2.5)


@pytest.fixture(scope="module")
def runs():
    return {name: cortege.run(s, figures=False) for name, s in (("team", TEAM), ("platoon", PLATOON))}


def euler(ctrl: Controller, x0: np.ndarray, dt: float, t_final: float):
    """Unicycle kinematics ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω stepped by forward Euler with the
    bridge's commands; returns times (T,), poses (T, N, 3) and the law's ‖e‖ (T, N)."""
    x, times, poses, errors = x0.astype(float).copy(), [], [], []
    for k in range(int(round(t_final / dt)) + 1):
        v, w = ctrl.step(k * dt, x)
        times.append(k * dt)
        poses.append(x.copy())
        errors.append(np.linalg.norm(ctrl.state.e, axis=1))
        x = x + dt * np.column_stack((v * np.cos(x[:, 2]), v * np.sin(x[:, 2]), w))
    return np.array(times), np.array(poses), np.array(errors)


def recorded(run, times: np.ndarray, name: str = "e_norm") -> np.ndarray:
    """cortege's recorded ``name`` of batch member 0 at ``times`` (on its record grid), shape (T, N)."""
    ds = run.dataset
    idx = np.searchsorted(ds["time"].values, times - 1e-9)
    assert np.allclose(ds["time"].values[idx], times, atol=1e-9)
    return ds[name].values[idx, 0]


# --------------------------------------------------------------------------- 1. the Euler loop
@pytest.mark.slow
@pytest.mark.parametrize("name", ["team", "platoon"])
def test_kinematic_euler_loop_converges_to_cortege_run_at_first_order(runs, name):
    run = runs[name]
    sim = run.scenario.simulation
    x0 = run.scenario.initial_states()[0, :, :3]
    diffs = []
    for dt in (sim.dt, sim.dt / 2):
        t, _, e = euler(Controller.from_result(run), x0, dt, sim.t_final)
        keep = np.isclose(np.mod(t + 1e-9, sim.record_interval), 0.0, atol=1e-6)  # cortege's record grid
        ec = recorded(run, t[keep])
        diffs.append(np.abs(e[keep] - ec).max(axis=0))
        if dt == sim.dt:
            scale = float(ec[0].max())
            print(name, "max |‖e‖ − ‖e_cortege‖| / max‖e(0)‖ per robot:", diffs[0] / scale,
                  "final bridge", e[-1], "final cortege", ec[-1])
            assert np.all(diffs[0] <= EULER_TOLERANCE * scale), (diffs[0], scale)
    ratio = diffs[0] / diffs[1]
    print(name, "difference at dt over dt/2:", ratio)
    assert np.all((ratio > FIRST_ORDER[0]) & (ratio < FIRST_ORDER[1])), ratio


@pytest.mark.parametrize("spacing", [{"policy": "headway", "headway": 0.8},
                                     {"policy": "cacc", "headway": 0.8, "comm_delay": 0.0},
                                     {"policy": "leader-predecessor", "c1": 0.5}])
def test_every_spacing_policy_is_the_simulated_law(spacing):
    """A column on a line under each spacing policy (CACC: the filter states are the law's own),
    started off formation: the Euler loop follows cortege's simulation of the same loop (measured
    at most 1.0 % of the largest initial ‖e‖) and ends where it does (both below 10⁻⁴ m)."""
    from cortege.simulator import simulate

    column = {**PLATOON, "name": "bridge-column", "reference": {"kind": "ramp", "velocity": [0.3, 0.0]},
              "robots": [{"x": 0.1, "y": 0.1, "theta": 0.0, "v": 0.3}],
              "followers": {"theorem": "3.1", "alpha": 0.5, "gain": [-1.0, -2.0], "robust_term": False, "count": 2,
                            "spacing": spacing},
              "formation": {"start": {"shape": "column", "spacing": 1.0}}}
    ctrl = controller(column)
    x0 = ctrl.scenario.initial_states()[:1].copy()
    x0[0, 1:, :2] += [[0.1, -0.2], [-0.2, 0.1]]
    traj = simulate(ctrl.loop, x0, dt=0.05, t_final=20.0, record_interval=0.05, engine="numpy")
    ec = np.linalg.norm(traj.outputs["e"][:, 0], axis=-1)
    _, _, e = euler(ctrl, x0[0, :, :3], 0.05, 20.0)
    assert ctrl.state.law_state.shape == (3, 2 if spacing["policy"] == "cacc" else 0)
    diff = np.abs(e - ec).max(axis=0)
    print(spacing["policy"], diff / ec[0].max(), e[-1], ec[-1])
    assert np.all(diff <= EULER_TOLERANCE * ec[0].max()) and np.all(e[-1] < 1e-4) and np.all(ec[-1] < 1e-4)


@pytest.mark.slow
def test_from_result_and_controller_of_the_scenario_give_the_same_commands(runs):
    run = runs["platoon"]
    a, b = Controller.from_result(run), controller(PLATOON)
    assert a.certificates == tuple(run.verdict.certificates) == b.certificates and a.certified
    assert controller(run).certificates == a.certificates  # a result passed to controller()
    x0 = run.scenario.initial_states()[0, :, :3]
    _, pa, ea = euler(a, x0, 0.05, 2.0)
    _, pb, eb = euler(b, x0, 0.05, 2.0)
    assert np.array_equal(pa, pb) and np.array_equal(ea, eb)


# --------------------------------------------------------------------------- 2. IR-SIM
@pytest.fixture(scope="module")
def irsim():
    """IR-SIM, imported with matplotlib's backend put back: irsim switches it at import (TkAgg,
    Qt5Agg, then Agg) and prints each attempt."""
    import matplotlib

    backend = matplotlib.get_backend()
    with contextlib.redirect_stdout(io.StringIO()):
        module = pytest.importorskip("irsim", reason="IR-SIM is not installed (pip install 'cortege[irsim]' or ir-sim)")
    matplotlib.use(backend)
    return module


def irsim_world(path: Path, poses: np.ndarray, dt: float, lo, hi) -> Path:
    """An IR-SIM world as the example writes it (examples/irsim_platoon.py's ``world_yaml``: one
    differential-drive robot per pose, speed limits far above the scenario's, no collisions
    stopping anyone, the arena [lo, hi]); the test drives the example's own world."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("irsim_platoon_example", ROOT / "examples" / "irsim_platoon.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    return example.world_yaml(path, poses, dt, lo, hi)


def drive_irsim(irsim, ctrl: Controller, world: Path, dt: float, t_final: float):
    """Run IR-SIM headless with the bridge's commands; each call gets IR-SIM's poses and, after the
    first step, the speeds IR-SIM executed.  Returns times (T,) and IR-SIM's poses (T, N, 3)."""
    env = irsim.make(str(world), headless=True, log_level="WARNING")
    try:
        ids = list(range(ctrl.n_robots))
        times, poses = [], []
        for k in range(int(round(t_final / dt)) + 1):
            p = np.array([r.state[:3, 0] for r in env.robot_list])
            speeds = None if k == 0 else np.array([r.velocity[0, 0] for r in env.robot_list])
            v, w = ctrl.step(k * dt, p, speeds)
            times.append(k * dt)
            poses.append(p)
            env.step([np.array([[vi], [wi]]) for vi, wi in zip(v, w)], action_id=ids)
    finally:
        env.end(0)
    return np.array(times), np.array(poses)


def position_errors(scenario, times: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """‖e_p‖ (T, N) computed here from positions alone: pᵢ − p_ref,i(t) for trackers and the
    leader (2.2), pᵢ − pᵢ₋₁ − dⁱ(t) for followers (3.4)."""
    ref = scenario.build_reference().evaluate(times)[0]  # (T, 2), or (T, N, 2) for a team
    p = poses[..., :2]
    lead = p - (ref if ref.ndim == 3 else ref[:, None, :])
    if scenario.followers is None:
        return np.linalg.norm(lead, axis=-1)
    d = scenario.build_offsets().evaluate(times)[0]  # (T, N − 1, 2)
    foll = p[:, 1:] - p[:, :-1] - d
    return np.linalg.norm(np.concatenate((lead[:, :1], foll), axis=1), axis=-1)


#: The IR-SIM runs' final position errors must be below this [m] (measured: 3.6e-3 at most) …
FINAL_ERROR = 0.01
#: … and within this factor of cortege's own, up to Euler's first-order offset: where cortege's
#: error tends to 0 (a tracker or leader on a circle) the Euler loop keeps an O(dt) offset (measured
#: 2.9e-3 m and 9.9e-4 m, 0.4 % of the largest initial ‖e_p‖); allowed: 2 % of it.  Where cortege's
#: error settles in the robust term's ball (the followers, 3.6e-3 m) IR-SIM's is within 0.1 % of it.
FACTOR, EULER_OFFSET = 2.0, 0.02
#: Decay: the largest error over the last quarter is below that over the first, and below this
#: fraction of it for a robot that starts off its place (‖e_p(0)‖ ≥ 0.05 m; one that starts in place
#: first takes up its predecessor's transient, then settles in the ball the robust term leaves).
DECAY = 0.1


@pytest.mark.slow
@pytest.mark.parametrize("name", ["team", "platoon"])
def test_irsim_robots_driven_by_the_bridge_converge_as_cortege_run(runs, irsim, name, tmp_path):
    run = runs[name]
    sc, sim = run.scenario, run.scenario.simulation
    x0 = sc.initial_states()[0, :, :3]
    ds = run.dataset
    lo = (float(ds["x"].min()) - 1.0, float(ds["y"].min()) - 1.0)
    hi = (float(ds["x"].max()) + 1.0, float(ds["y"].max()) + 1.0)
    world = irsim_world(tmp_path / f"{name}.yaml", x0, sim.dt, lo, hi)
    t, poses = drive_irsim(irsim, Controller.from_result(run), world, sim.dt, sim.t_final)

    # IR-SIM steps diff-drive robots by forward Euler: the same motion as the Euler loop of test 1
    _, euler_poses, _ = euler(Controller.from_result(run), x0, sim.dt, sim.t_final)
    wrap = np.angle(np.exp(1j * (poses[..., 2] - euler_poses[..., 2])))
    assert np.abs(poses[..., :2] - euler_poses[..., :2]).max() < 1e-9 and np.abs(wrap).max() < 1e-9

    e = position_errors(sc, t, poses)  # (T, N), from IR-SIM's poses
    ec = np.hypot(recorded(run, t, "ex"), recorded(run, t, "ey"))  # cortege's ‖e_p‖
    assert np.allclose(position_errors(sc, t, np.stack((recorded(run, t, "x"), recorded(run, t, "y")), -1)), ec,
                       atol=1e-12)  # the error computed here is cortege's own on cortege's run
    final, final_c, scale = e[-1], ec[-1], float(ec[0].max())
    q = len(t) // 4
    early, late = e[:q].max(axis=0), e[-q:].max(axis=0)
    print(name, "final ‖e_p‖ IR-SIM", final, "cortege", final_c, "late/early max", late / early)
    assert np.all(final < FINAL_ERROR), final
    assert np.all(final <= FACTOR * final_c + EULER_OFFSET * scale), (final, final_c)
    assert np.all(late < early), (late, early)
    off = e[0] >= 0.05
    assert off.sum() >= 2 and np.all(late[off] < DECAY * early[off]), (late, early, e[0])


@pytest.mark.slow
def test_the_irsim_example_runs_headless_and_reports_the_errors(irsim):
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "irsim_platoon.py"), "--t-final", "10"],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = [line.split() for line in proc.stdout.splitlines() if line.startswith("robot ")]
    assert len(rows) == 3, proc.stdout
    # columns: robot k  IR-SIM-‖e_p‖  cortege-‖e_p‖ (at t_final)
    irsim_e, cortege_e = np.array([[float(r[2]), float(r[3])] for r in rows]).T
    assert np.all(irsim_e < FINAL_ERROR * 5) and np.all(irsim_e <= FACTOR * cortege_e + 0.01), proc.stdout


# --------------------------------------------------------------------------- 3. one call at a time
@pytest.fixture(scope="module")
def team():
    return controller(TEAM)


def tracking_law(scenario, t, poses, v):
    """(a, ω) of (2.7) u = Ke + a_r through the inverse of (2.5), written out here: K = [−I, −2I]."""
    pos, vel, acc = scenario.build_reference().evaluate(t)
    th = poses[:, 2]
    e_p = poses[:, :2] - pos
    e_v = v[:, None] * np.column_stack((np.cos(th), np.sin(th))) - vel
    u = -1.0 * e_p - 2.0 * e_v + acc
    a = np.cos(th) * u[:, 0] + np.sin(th) * u[:, 1]
    w = (np.cos(th) * u[:, 1] - np.sin(th) * u[:, 0]) / v
    return a, w


def test_one_call_is_the_tracking_law_in_closed_form(team):
    team.reset()
    poses = np.array([[1.0, 0.4, 2.0], [-0.7, 0.3, -0.5]])
    speeds = np.array([0.25, 0.15])
    v, w = team.step(0.7, poses, speeds)
    a, w_ref = tracking_law(team.scenario, 0.7, poses, speeds)
    assert np.array_equal(v, speeds)  # the first call starts from the speeds it is given
    assert np.allclose(w, w_ref, rtol=1e-13, atol=0) and np.allclose(team.state.a, a, rtol=1e-13, atol=0)
    # the next call integrates a over the actual interval, then evaluates the law there
    v2, w2 = team.step(0.75, poses)
    assert np.allclose(v2, speeds + 0.05 * a, rtol=1e-14, atol=0)
    assert np.allclose(w2, tracking_law(team.scenario, 0.75, poses, v2)[1], rtol=1e-13, atol=0)


def test_v_integrates_a_over_uneven_intervals_and_the_state_says_so(team):
    team.reset()
    x = team.scenario.initial_states()[0, :, :3]
    v0 = team.scenario.initial_states()[0, :, 3]
    times = [0.0, 0.03, 0.1, 0.11, 0.4]
    prev = None
    for t in times:
        v, _ = team.step(t, x)
        if prev is None:
            assert np.array_equal(v, v0)  # default v0: the scenario's nominal initial speeds
        else:
            assert np.allclose(v, prev.v + prev.a * (t - prev.t), rtol=1e-15, atol=1e-17)
        prev = team.state
    s = team.state
    assert s.t == 0.4 and s.steps == len(times) and s.law_state.shape == (2, 0)
    assert set(s.to_dict()) == {"t", "v", "a", "omega", "e", "law_state", "law_rate", "steps", "counts"}
    with pytest.raises(ValueError):
        s.v[0] = 1.0  # a snapshot is immutable
    with pytest.raises(TypeError):
        s.counts["a_max"] = np.zeros(2)


def test_speeds_that_equal_the_commands_change_nothing_and_other_speeds_reseed_v(team):
    x = team.scenario.initial_states()[0, :, :3]
    times = np.arange(6) * 0.05
    team.reset()
    plain = [team.step(t, x) for t in times]
    team.reset()
    echoed, last = [], None
    for t in times:  # what an ideal simulator reports: the v it was just given
        echoed.append(team.step(t, x, None if last is None else last))
        last = echoed[-1][0]
    assert all(np.array_equal(p[0], q[0]) and np.array_equal(p[1], q[1]) for p, q in zip(plain, echoed))
    team.reset()
    team.step(0.0, x)
    before = team.state
    slow = 0.5 * before.v
    v, _ = team.step(0.05, x, slow)  # a robot that moved at half the command since the last call
    assert np.allclose(v, slow + 0.05 * before.a, rtol=1e-15, atol=1e-17)


def test_reset_replays_and_a_snapshot_continues_identically(team):
    x = team.scenario.initial_states()[0, :, :3] + np.array([0.1, -0.2, 0.3])
    team.reset()
    first = [team.step(t, x) for t in (0.0, 0.05, 0.1)]
    snap = team.state
    cont = [team.step(t, x) for t in (0.2, 0.3)]
    team.reset()
    assert team.state.t is None and team.state.steps == 0
    again = [team.step(t, x) for t in (0.0, 0.05, 0.1)]
    assert all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) for a, b in zip(first, again))
    team.reset(snap)
    resumed = [team.step(t, x) for t in (0.2, 0.3)]
    assert all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) for a, b in zip(cont, resumed))


def test_the_scenario_limits_and_v_max_apply_and_are_counted():
    limited = {**TEAM, "saturation": {"a_max": 0.05, "omega_max": 0.3}}
    ctrl = controller(limited, v_max=0.12)
    far = np.array([[-3.0, -3.0, 0.0], [-4.0, -3.0, 0.0]])  # far behind: the law accelerates (a > 0) and turns hard
    ctrl.step(0.0, far, np.array([0.1, 0.1]))
    v, w = ctrl.step(1.0, far)
    s = ctrl.state
    assert np.allclose(np.abs(w), 0.3) and np.allclose(np.abs(s.a), 0.05)
    assert np.all(np.abs(v) <= 0.12) and np.all(s.counts["v_max"] == 1)  # 0.1 + 0.05 > 0.12 at the second call
    assert np.all(s.counts["omega_max"] == 2) and np.all(s.counts["a_max"] == 2)
    assert np.all(s.counts["u_max"] == 0)  # the scenario sets none


def test_law_states_advance_by_euler_with_the_actual_interval():
    """An adaptive robust gain (Section 5.2's σ-law): Θ̂ᵢ is the law's own state, started as cortege's
    run starts it and advanced by its rate over the actual Δt (the leader has none)."""
    adaptive = {**PLATOON, "name": "bridge-adaptive",
                "followers": {**PLATOON["followers"],
                              "robust_gain": {"kind": "adaptive", "law": "sigma", "rate": 1.0, "sigma": 0.5,
                                              "initial": 0.2}}}
    ctrl = controller(adaptive)
    x = ctrl.scenario.initial_states()[0, :, :3]
    ctrl.step(0.0, x)
    s0 = ctrl.state
    assert s0.law_state.shape == (3, 1) and np.array_equal(s0.law_state[:, 0], [0.0, 0.2, 0.2])
    assert s0.law_rate[0, 0] == 0.0 and np.all(s0.law_rate[1:, 0] != 0.0)
    ctrl.step(0.07, x)
    assert np.allclose(ctrl.state.law_state, s0.law_state + 0.07 * s0.law_rate, rtol=1e-15, atol=1e-17)
    assert not ctrl.certified  # the adaptive gain has no certificate, as a run's verdict says


def test_a_delayed_scenario_gives_its_certified_gain_without_the_delay():
    """Example 4.1 (Theorem 4.1 for the follower's K = [−4I, −3I]): the bridge evaluates
    uⁱ = Kⁱeⁱ(t) on the measurements it is given — the delay (4.10) is the world's, not added."""
    import tomllib

    from cortege.scenario import shipped_path

    data = tomllib.loads(shipped_path("example-4.1").read_text(encoding="utf-8"))
    data["delay"]["tightest"] = False  # a feasible point of (4.12) is enough here
    ctrl = controller(data)
    assert ctrl.certified and any("Theorem 4.1" in c.name for c in ctrl.certificates)
    poses = np.array([[2.0, 0.1, 1.4], [2.9, -0.8, 1.9]])
    speeds = np.array([0.06, 0.09])
    t = 0.3
    _, w = ctrl.step(t, poses, speeds)
    d = ctrl.scenario.build_offsets().evaluate(t)[0][0]
    heading = np.column_stack((np.cos(poses[:, 2]), np.sin(poses[:, 2])))
    e = np.concatenate((poses[1, :2] - poses[0, :2] - d, speeds[1] * heading[1] - speeds[0] * heading[0]))
    u = -4.0 * e[:2] - 3.0 * e[2:]
    th = poses[1, 2]
    assert np.isclose(ctrl.state.a[1], np.cos(th) * u[0] + np.sin(th) * u[1], rtol=1e-13, atol=0)
    assert np.isclose(w[1], (np.cos(th) * u[1] - np.sin(th) * u[0]) / speeds[1], rtol=1e-13, atol=0)


@pytest.mark.parametrize("call, message", [
    (lambda c, x: c.step(0.0, x[:1]), r"`poses` must have shape \(2, 3\).*got \(1, 3\)"),
    (lambda c, x: c.step(0.0, np.zeros((3, 2))), r"`poses` must have shape \(2, 3\).*get_poses\(\) is \(3, N\): pass poses\.T"),
    (lambda c, x: c.step(0.0, np.where([[False] * 3, [False, True, False]], np.nan, x)),
     r"`poses` must be finite; robot 2 \(row 1\) has \[.*nan"),
    (lambda c, x: c.step(0.0, x, [0.1]), r"`speeds` must have shape \(2,\)"),
    (lambda c, x: c.step(0.0, x, [0.1, math.inf]), r"`speeds` must be finite"),
    (lambda c, x: c.step(math.nan, x), r"`t` must be finite; got nan"),
    (lambda c, x: (c.step(1.0, x), c.step(1.0, x)), r"`t` must increase .* got t = 1.0 after t = 1.0 .*reset\(\)"),
    (lambda c, x: (c.step(1.0, x), c.step(0.5, x)), r"got t = 0.5 after t = 1.0"),
])
def test_bad_measurements_name_the_argument(team, call, message):
    team.reset()
    x = team.scenario.initial_states()[0, :, :3]
    with pytest.raises(ValueError, match=message):
        call(team, x)


def test_bad_construction_names_the_field(team):
    with pytest.raises(ValueError, match=r"`v0` must be a number or have shape \(2,\)"):
        Controller(team.loop, scenario=team.scenario, v0=[0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match=r"`v_max` must be finite and > 0"):
        Controller(team.loop, scenario=team.scenario, v_max=-1.0)
    with pytest.raises(ValueError, match=r"`loop` must be a cortege loop"):
        Controller(object())
    with pytest.raises(ValueError, match=r"`state` is for 3 robots"):
        team.reset(ControllerState(None, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros((3, 4)), np.zeros((3, 0)),
                                   np.zeros((3, 0))))
    with pytest.raises(ValueError, match=r"`result` must be a cortege run result"):
        Controller.from_result(object())
    with pytest.raises(cortege.ScenarioError):
        controller({**TEAM, "design": {**TEAM["design"], "alpah": 1.0}})
