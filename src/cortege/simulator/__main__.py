"""``python -m cortege.simulator FILE``: the background kernel compilation of :mod:`.warmup` — simulate
:data:`.warmup.STEPS` steps of the pickled loop with the kernel (which compiles and caches exactly the
specialisation the next run needs), then exit."""

from __future__ import annotations

import contextlib
import os
import sys

from .integrate import simulate
from .warmup import STEPS, load


def main(path: str, marker: str | None = None) -> int:
    """Compile; on success remove the attempt's ``marker`` (a failed attempt keeps it, so that
    later runs compile in-process: :func:`.warmup.spawn`)."""
    try:
        loop, x0, dt, noise, delay = load(path)
        simulate(loop, x0, dt=dt, t_final=STEPS * dt, record_interval=STEPS * dt, engine="numba", noise=noise,
                 delay=delay, progress=False)
    except Exception:  # noqa: BLE001 - any failure: the next run compiles in-process
        return 1
    if marker:
        with contextlib.suppress(OSError):
            os.unlink(marker)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
