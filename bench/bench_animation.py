"""How long an animation takes: 1000 frames of a 50-robot run as a GIF and as an MP4, whole view and
``follow``, each the median of ``--repeats`` (the machine is shared: the load average is printed).

    .venv/bin/python bench/bench_animation.py [--run RUN_DIR] [--frames 1000] [--repeats 3]

Without ``--run`` it runs the shipped column-50 (50 robots, 60 s recorded every 0.1 s) first, into a
temporary folder, and animates that folder (run.nc read lazily, as ``cortege animate`` does).
A report, not a test.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=None, help="a run folder (default: column-50, run now)")
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    import xarray as xr

    import cortege
    from cortege.animation import animate

    with tempfile.TemporaryDirectory() as tmp:
        run = args.run
        if run is None:
            run = Path(tmp) / "column-50"
            cortege.run("column-50", out=run, figures=False)
        with xr.open_dataset(run / "run.nc", decode_times=False) as ds:
            t = ds["time"].values
            robots = ds.sizes["robot"]
        fps = 20
        speed = (t[-1] - t[0]) * fps / (args.frames - 1)  # frames = span·fps/speed + 1
        print(f"{run.name}: {robots} robots, {t.size} samples; {args.frames} frames at {fps} fps, speed {speed:.4g}; "
              f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
        for follow in (False, True):
            for suffix in ("gif", "mp4"):
                seconds, size, frames = [], 0, 0
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    a = animate(run, Path(tmp) / f"bench.{suffix}", fps=fps, speed=speed, follow=follow)
                    seconds.append(time.perf_counter() - t0)
                    size, frames = a.path.stat().st_size, a.frames
                median = statistics.median(seconds)
                print(f"  {suffix} {'follow' if follow else 'whole view'}: {frames} frames in {median:.1f} s "
                      f"({1e3 * median / frames:.1f} ms/frame; min {min(seconds):.1f} s), {size / 1e6:.1f} MB")
        print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
