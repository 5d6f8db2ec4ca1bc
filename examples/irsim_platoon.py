"""Drive IR-SIM's differential-drive robots with cortege's designed platoon law (docs/bridge.md).

    python examples/irsim_platoon.py                       # headless: prints the errors
    python examples/irsim_platoon.py --show                # IR-SIM's window, the reference dashed
    python examples/irsim_platoon.py --scenario example-3.2 --t-final 60

1. cortege designs, certifies and simulates the scenario (``cortege.run``): the reference run.
2. The same designed law drives IR-SIM's robots through :class:`cortege.bridge.Controller`:
   every step it reads IR-SIM's poses (and the speeds IR-SIM executed), returns (v, ω) per
   robot, and IR-SIM moves its robots by them for one ``step_time`` = the scenario's dt.
3. Both runs' position errors at the end, per robot, computed from the positions: the leader's
   ‖p₁ − p_ref(t)‖ (2.2), a follower's ‖pᵢ − pᵢ₋₁ − dⁱ(t)‖ (3.4).

Needs IR-SIM: ``pip install 'cortege[irsim]'`` (or ``pip install ir-sim``).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

import cortege
from cortege.bridge import Controller

HERE = Path(__file__).resolve().parent
DEFAULT = HERE / "irsim-platoon.toml"


def scenario_source(name: str, t_final: float | None):
    """The scenario as cortege.run takes it: a path or a shipped name, its t_final overridden."""
    if t_final is None:
        return name
    from cortege.scenario import shipped_path

    path = Path(name) if Path(name).is_file() else shipped_path(name.removesuffix(".toml"))
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    data["simulation"]["t_final"] = t_final
    return data


def world_yaml(path: Path, poses: np.ndarray, dt: float, lo, hi) -> Path:
    """An IR-SIM world with one differential-drive robot per pose; its speed limits far above the
    scenario's (set them to your robot's, and pass the same v_max to the controller), and robots
    that pass through each other (cortege's law keeps no distance: see [safety] for that)."""
    robots = "".join(
        f"  - kinematics: {{name: diff}}\n"
        f"    shape: {{name: circle, radius: 0.1}}\n"
        f"    state: [{float(x)!r}, {float(y)!r}, {float(th)!r}]\n"
        f"    vel_min: [-10.0, -20.0]\n"
        f"    vel_max: [10.0, 20.0]\n"
        f"    goal: [1000.0, 1000.0, 0.0]\n" for x, y, th in poses)
    path.write_text(f"world:\n  height: {hi[1] - lo[1]!r}\n  width: {hi[0] - lo[0]!r}\n  step_time: {dt!r}\n"
                    f"  sample_time: {dt!r}\n  offset: [{lo[0]!r}, {lo[1]!r}]\n  collision_mode: unobstructed\n"
                    f"  control_mode: auto\nrobot:\n{robots}", encoding="utf-8")
    return path


def position_errors(scenario, times: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """‖e_p‖ of every robot, shape (T, N), from positions (T, N, 2) alone."""
    ref = scenario.build_reference().evaluate(times)[0]
    lead = positions - (ref if ref.ndim == 3 else ref[:, None, :])
    if scenario.followers is None:
        return np.linalg.norm(lead, axis=-1)
    d = scenario.build_offsets().evaluate(times)[0]
    foll = positions[:, 1:] - positions[:, :-1] - d
    return np.linalg.norm(np.concatenate((lead[:, :1], foll), axis=1), axis=-1)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default=str(DEFAULT), help="a scenario file or shipped name (default: %(default)s)")
    parser.add_argument("--t-final", type=float, default=None, help="override simulation.t_final [s]")
    parser.add_argument("--show", action="store_true", help="render IR-SIM's window (default: headless)")
    parser.add_argument("--v-max", type=float, default=None, help="the robots' speed limit [m/s] (default: none)")
    args = parser.parse_args(argv)

    with contextlib.redirect_stdout(io.StringIO()):  # irsim reports every matplotlib backend it tries
        try:
            import irsim
        except ImportError:
            print("this example needs IR-SIM: pip install 'cortege[irsim]'", file=sys.stderr)
            return 2

    result = cortege.run(scenario_source(args.scenario, args.t_final), figures=False)
    sc, sim = result.scenario, result.scenario.simulation
    print(f"scenario {sc.name}: {result.verdict.headline()}")
    for section in ("noise", "delay"):
        if getattr(sc, section) is not None:
            print(f"  note: cortege's run has the scenario's [{section}]; the bridge adds none (that is the world's)")
    ctrl = Controller.from_result(result, v_max=args.v_max)

    ds = result.dataset
    lo = (float(ds["x"].min()) - 1.0, float(ds["y"].min()) - 1.0)
    hi = (float(ds["x"].max()) + 1.0, float(ds["y"].max()) + 1.0)
    x0 = sc.initial_states()[0, :, :3]
    steps = int(round(sim.t_final / sim.dt))
    with tempfile.TemporaryDirectory() as tmp:
        world = world_yaml(Path(tmp) / f"{sc.name}.yaml", x0, sim.dt, lo, hi)
        env = irsim.make(str(world), headless=not args.show, log_level="WARNING")
    if args.show:
        env.draw_trajectory(np.stack((ds["x_ref"].values, ds["y_ref"].values)), traj_type="--")
    ids = list(range(ctrl.n_robots))
    times, positions = [], []
    start = time.perf_counter()
    for k in range(steps + 1):
        poses = np.array([r.state[:3, 0] for r in env.robot_list])
        speeds = None if k == 0 else np.array([r.velocity[0, 0] for r in env.robot_list])
        v, omega = ctrl.step(k * sim.dt, poses, speeds)
        times.append(k * sim.dt)
        positions.append(poses[:, :2])
        if k < steps:
            env.step([np.array([[vi], [wi]]) for vi, wi in zip(v, omega)], action_id=ids)
            env.render(0.001)
    wall = time.perf_counter() - start
    env.end(3 if args.show else 0)

    t = np.array(times)
    e = position_errors(sc, t, np.array(positions))
    sel = np.searchsorted(ds["time"].values, t[-1] - 1e-9)
    ec = np.hypot(ds["ex"].values[sel, 0], ds["ey"].values[sel, 0])
    print(f"IR-SIM: {ctrl.n_robots} robots, {steps} steps of {sim.dt:g} s in {wall:.2f} s; limits active "
          f"(robot-steps): " + ", ".join(f"{k} {int(c.sum())}" for k, c in ctrl.state.counts.items()))
    print(f"position error ‖e_p‖ at t = {t[-1]:g} s (initial {', '.join(f'{x:.3g}' for x in e[0])} m):")
    print("          IR-SIM        cortege")
    for i in range(ctrl.n_robots):
        print(f"robot {i + 1}  {e[-1, i]:.6g}  {ec[i]:.6g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
