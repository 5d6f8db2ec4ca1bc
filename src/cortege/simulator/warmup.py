"""Compile the simulation kernel in a background process, for the runs that come after this one.

A first run on a fresh install would spend ~7 s compiling the kernel (numba, cached on disk
afterwards) before simulating.  When the numpy engine is expected to finish sooner than that,
:func:`cortege.simulator.simulate` (``engine="auto"`` inside :func:`cortege.run` and the CLI)
runs numpy now and hands the loop to :func:`spawn`: a detached ``python -m cortege.simulator
FILE`` (:mod:`cortege.simulator.__main__`) that simulates a few steps of the same loop with the kernel, which
compiles exactly the specialisation the next run needs (the same argument types) and writes it to
numba's cache.  The process outlives the run (its own session: Ctrl-C in the terminal does not stop
it); it writes nothing else, and a failure there only means the next run compiles in-process.
Set ``CORTEGE_BACKGROUND_COMPILE=0`` to compile in-process instead (the test suite does).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: steps the background process simulates: the thread plan's probes of both thread counts
#: (:mod:`.threads`: 4 blocks of PROBE_STEPS), so both kernel variants a run may use compile
STEPS = 160


def enabled() -> bool:
    """False when ``CORTEGE_BACKGROUND_COMPILE=0``."""
    return os.environ.get("CORTEGE_BACKGROUND_COMPILE", "1").strip() not in ("0", "false", "no", "off")


#: a background attempt younger than this [s] is taken as still compiling; an older one that left
#: no compiled kernel behind has failed, and the next run compiles in-process
IN_PROGRESS_S = 120.0


def _marker(key: str) -> Path:
    """The file that records a background attempt for this kernel specialisation (its argument types,
    the kernel source's stamp, numba's cache folder), for every process on the machine."""
    from . import kernel

    stamp = os.stat(kernel.__file__).st_mtime_ns
    cache = os.environ.get("NUMBA_CACHE_DIR", "")
    digest = hashlib.sha1(f"{key}|{stamp}|{cache}|{sys.executable}".encode()).hexdigest()[:16]
    return Path(tempfile.gettempdir()) / f"cortege-warmup-{digest}.started"


def spawn(loop, x0, dt: float, noise, delay, key: str = "") -> str:
    """Start the background compilation for this loop (``"started"``), or find one started less
    than IN_PROGRESS_S ago for the same specialisation ``key`` by this or another process
    (``"running"``): the caller runs numpy now.  ``""`` — the caller compiles in-process — when an
    earlier attempt is older and has not produced the kernel (it failed), or nothing could be
    started."""
    marker = _marker(key)
    try:
        age = time.time() - marker.stat().st_mtime
    except OSError:
        age = None
    if age is not None:
        return "running" if age < IN_PROGRESS_S else ""
    path = None
    try:
        payload = pickle.dumps((loop, x0, float(dt), noise, delay))
        fd, path = tempfile.mkstemp(prefix="cortege-warmup-", suffix=".pickle")
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
        marker.touch()
        subprocess.Popen([sys.executable, "-m", "cortege.simulator", path, str(marker)], stdin=subprocess.DEVNULL,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                         env=os.environ | {"CORTEGE_BACKGROUND_COMPILE": "0"})
        return "started"
    except Exception:  # noqa: BLE001 - any failure means: compile in-process instead
        for leftover in (path, marker):
            if leftover is not None:
                with contextlib.suppress(OSError):
                    os.unlink(leftover)
        return ""


def load(path: str):
    """The background process's payload (loop, x0, dt, noise, delay); the file is removed."""
    try:
        with open(path, "rb") as fh:
            return pickle.load(fh)
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)
