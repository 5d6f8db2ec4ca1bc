"""Side by side with peer simulators from the registry: IR-SIM (`pip install ir-sim`) and
VMAS (`pip install torch==2.13.0 vmas`, CPU).

    .venv/bin/python bench/peers.py [--peer-python PATH] [--peers irsim vmas] [--sizes 10 100 1000]
                                    [--steps 200]

The peers run in the interpreter given by ``--peer-python`` (default: this one), so they
can live in their own virtual environment; cortege runs here, right after each, on the same
sizes.

The workloads are not identical, and the numbers say so.  IR-SIM steps N kinematic
unicycles (``diff`` kinematics, commanded (v, ω), one Euler step, with its collision checks,
no plotting).  VMAS steps N differential-drive agents (its ``DiffDrive`` dynamics: RK4 on
the kinematics, turned into forces, then its force-based physics step; collisions off) —
once as N agents in one environment, once as one agent in each of N vectorised
environments (VMAS's strength, like cortege's batch axis).  cortege steps the thesis's
closed-loop platoon (dynamic extension, feedback linearisation, robust law, RK4 — four
right-hand-side evaluations per step) with its fused kernel and its numpy path.  The peers
compute no control law, so each ratio is an upper bound on what the peer would achieve on
cortege's workload.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

PEER = textwrap.dedent('''
    import json, sys, time, numpy as np, irsim
    n, steps, path = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
    env = irsim.make(path, display=False, disable_all_plot=True, headless=True, log_level="ERROR")
    acts = [np.array([[0.4], [0.05]]) for _ in range(env.robot_number)]
    env.step(acts)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(acts)
    print(json.dumps({"robots": env.robot_number, "seconds": time.perf_counter() - t0}))
''')


VMAS = textwrap.dedent('''
    import json, sys, time, torch
    from vmas import make_env
    from vmas.simulator.core import Agent, World
    from vmas.simulator.dynamics.diff_drive import DiffDrive
    from vmas.simulator.scenario import BaseScenario
    agents, envs, steps = (int(a) for a in sys.argv[1:4])

    class Column(BaseScenario):
        def make_world(self, batch_dim, device, **kwargs):
            world = World(batch_dim, device, dt=0.01, substeps=1)
            for i in range(agents):
                world.add_agent(Agent(name=f"r{i}", collide=False, u_range=[1.0, 1.0],
                                      dynamics=DiffDrive(world, integration="rk4")))
            return world

        def reset_world_at(self, env_index=None):
            for i, a in enumerate(self.world.agents):
                pos = torch.tensor([0.5 * i, 0.0]).expand(self.world.batch_dim, 2).clone()
                a.set_pos(pos if env_index is None else pos[env_index], batch_index=env_index)

        def observation(self, agent):
            return agent.state.pos

        def reward(self, agent):
            return torch.zeros(self.world.batch_dim)

    env = make_env(Column(), num_envs=envs, device="cpu", continuous_actions=True)
    env.reset()
    act = [torch.tensor([[0.4, 0.05]]).expand(envs, 2) for _ in range(agents)]
    env.step(act)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(act)
    print(json.dumps({"robots": agents * envs, "seconds": time.perf_counter() - t0,
                      "torch_threads": torch.get_num_threads()}))
''')


def world(n: int, folder: Path) -> Path:
    states = [[1.0 + 0.5 * i, 1.0, 0.0] for i in range(n)]
    text = textwrap.dedent(f'''
        world:
          height: {max(100, n)}
          width: {max(100, n)}
          step_time: 0.01
          sample_time: 0.01
          collision_mode: 'unobstructed'
        robot:
          - number: {n}
            distribution: {{name: 'manual'}}
            kinematics: {{name: 'diff'}}
            shape: {{name: 'circle', radius: 0.1}}
            state: {json.dumps(states)}
            goal: {json.dumps([[s[0], 90.0, 0.0] for s in states])}
            vel_max: [10, 10]
    ''')
    path = folder / f"world-{n}.yaml"
    path.write_text(text)
    return path


def peer_rate(python: str, code: str, argv: list[str], n: int, steps: int) -> float | str:
    """Robot-steps/s of a peer script, or the reason it did not run."""
    try:
        proc = subprocess.run([python, "-c", code, *argv], capture_output=True, text=True)
    except OSError as exc:  # no such interpreter
        return str(exc)
    if proc.returncode != 0:
        return (proc.stderr.strip().splitlines() or ["no output"])[-1]
    return n * steps / json.loads(proc.stdout.strip().splitlines()[-1])["seconds"]


def cortege_rates(n: int, steps: int, batch: int = 1) -> list[float]:
    """Robot-steps/s of cortege's kernel and numpy path on the closed-loop platoon of
    ``n // batch`` robots in ``batch`` realisations."""
    from bench_simulation import platoon, run

    loop, x0 = platoon(n // batch)
    x0 = np.repeat(x0, batch, axis=0)
    rates = []
    for engine in ("numba", "numpy"):
        run(loop, x0, 10, engine)
        t0 = time.perf_counter()
        run(loop, x0, steps * 5, engine)
        rates.append(n * steps * 5 / (time.perf_counter() - t0))
    return rates


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--peer-python", default=sys.executable)
    ap.add_argument("--peers", nargs="+", choices=["irsim", "vmas"], default=["irsim", "vmas"])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000])
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).parent))
    head = f"{'N':>6} {'peer rs/s':>12} {'cortege kernel rs/s':>20} {'cortege numpy rs/s':>19} {'kernel/peer':>12}"
    with tempfile.TemporaryDirectory() as tmp:
        cases = []  # (title, cortege realisations for N robots, peer rate for N robots)
        if "irsim" in args.peers:
            cases.append(("IR-SIM: N robots in one world; cortege: one N-robot platoon", lambda n: 1,
                          lambda n: peer_rate(args.peer_python, PEER, [str(n), str(args.steps),
                                                                       str(world(n, Path(tmp)))], n, args.steps)))
        if "vmas" in args.peers:
            cases.append(("VMAS: N agents in one environment; cortege: one N-robot platoon", lambda n: 1,
                          lambda n: peer_rate(args.peer_python, VMAS, [str(n), "1", str(args.steps)], n, args.steps)))
            cases.append(("VMAS: one agent in each of N environments; cortege: N/2 realisations of a 2-robot "
                          "platoon", lambda n: n // 2,
                          lambda n: peer_rate(args.peer_python, VMAS, ["1", str(n), str(args.steps)], n, args.steps)))
        for title, batch, peer in cases:
            print(f"\n{title}\n{head}")
            for n in args.sizes:
                rate = peer(n)
                if isinstance(rate, str):
                    print(f"{n:>6} not available in {args.peer_python}: {rate}")
                    break
                kernel_rate, numpy_rate = cortege_rates(n, args.steps, batch(n))
                print(f"{n:>6} {rate:>12.3e} {kernel_rate:>20.3e} {numpy_rate:>19.3e} {kernel_rate / rate:>12.0f}")


if __name__ == "__main__":
    main()
