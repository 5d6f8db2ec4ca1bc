"""Side by side with a peer simulator from the registry: IR-SIM (`pip install ir-sim`).

    .venv/bin/python bench/peers.py [--peer-python PATH] [--sizes 10 100 1000] [--steps 200]

IR-SIM runs in the interpreter given by ``--peer-python`` (default: this one), so it can live
in its own virtual environment; cortege runs here, right after it, on the same sizes.

The workloads are not identical, and the numbers say so: IR-SIM steps N kinematic unicycles
(``diff`` kinematics, commanded (v, ω), one Euler step, with its collision checks, no
plotting); cortege steps the thesis's closed-loop platoon (dynamic extension, feedback
linearisation, robust law, RK4 — four right-hand-side evaluations per step) with its fused
kernel and with its numpy path.  So the ratio is an upper bound on what IR-SIM would
achieve on cortege's workload.  VMAS (`vmas`) needs torch and is not run here.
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--peer-python", default=sys.executable)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000])
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_simulation import platoon, run  # noqa: E402

    print(f"{'N':>6} {'IR-SIM rs/s':>12} {'cortege kernel rs/s':>20} {'cortege numpy rs/s':>19} {'kernel/IR-SIM':>14}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            proc = subprocess.run([args.peer_python, "-c", PEER, str(n), str(args.steps), str(world(n, Path(tmp)))],
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                print(f"IR-SIM is not available in {args.peer_python} ({proc.stderr.strip().splitlines()[-1]}); "
                      "pip install ir-sim, or pass --peer-python")
                return
            peer = json.loads(proc.stdout.strip().splitlines()[-1])
            peer_rate = n * args.steps / peer["seconds"]
            loop, x0 = platoon(n)
            rates = []
            for engine in ("numba", "numpy"):
                run(loop, x0, 10, engine)
                t0 = time.perf_counter()
                run(loop, x0, args.steps * 5, engine)
                rates.append(n * args.steps * 5 / (time.perf_counter() - t0))
            print(f"{n:>6} {peer_rate:>12.3e} {rates[0]:>20.3e} {rates[1]:>19.3e} {rates[0] / peer_rate:>14.0f}")


if __name__ == "__main__":
    main()
