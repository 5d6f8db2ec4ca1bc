"""A first run on a fresh install (an empty numba cache): it says that the kernel compiles, and —
through cortege.run / the CLI — runs numpy while the kernel compiles in a background process, so
the next run loads the compiled kernel.  Each case runs the CLI in a subprocess with its own
NUMBA_CACHE_DIR (the suite's own cache is untouched)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cortege.simulator import kernel

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba (the 'fast' extra) is not installed")


def _run(tmp: Path, out: str, background: bool) -> tuple[subprocess.CompletedProcess, dict]:
    env = os.environ | {"NUMBA_CACHE_DIR": str(tmp / "numba-cache"),
                        "CORTEGE_BACKGROUND_COMPILE": "1" if background else "0"}
    done = subprocess.run([sys.executable, "-m", "cortege.cli", "run", "example-2.1a", "--no-figures", "--out",
                           str(tmp / out)], env=env, capture_output=True, text=True, timeout=600, cwd=tmp)
    assert done.returncode == 0, done.stderr
    return done, json.loads((tmp / out / "summary.json").read_text())


def _wait_for_cache(folder: Path, timeout: float = 300.0) -> None:
    """Until the background process has written both kernels (the final outputs' is compiled last)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if list(folder.rglob("*final_outputs*.nbc")) and list(folder.rglob("*run_block*.nbc")):
            return
        time.sleep(0.5)
    raise AssertionError(f"no compiled kernel in {folder} after {timeout} s")


def _numbers(summary: dict) -> np.ndarray:
    """The run's measured numbers (what the engines must agree on to round-off)."""
    out = []

    def walk(x):
        if isinstance(x, dict):
            for v in x.values():
                walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)
        elif isinstance(x, float):
            out.append(x)

    walk(summary["measured"])
    return np.array(out)


def test_first_run_uses_numpy_while_the_kernel_compiles_in_the_background(tmp_path):
    first, s1 = _run(tmp_path, "one", background=True)
    assert kernel.COMPILING in first.stderr and "background" in first.stderr
    assert s1["simulation"]["engine"] == "numpy"
    _wait_for_cache(tmp_path / "numba-cache")
    later, s2 = _run(tmp_path, "two", background=True)
    assert kernel.COMPILING not in later.stderr  # loaded from the cache the background process wrote
    assert s2["simulation"]["engine"] == "numba"
    a, b = _numbers(s1), _numbers(s2)
    assert a.size > 5 and a.shape == b.shape
    np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)  # the engines agree (tests/simulator/test_kernel.py)


def test_in_process_compilation_is_announced(tmp_path):
    first, s1 = _run(tmp_path, "one", background=False)
    assert kernel.COMPILING in first.stderr and "background" not in first.stderr
    assert s1["simulation"]["engine"] == "numba"


def test_one_background_attempt_per_specialisation_then_in_process(tmp_path, monkeypatch):
    """Concurrent first runs start one compilation; an attempt that left no kernel after
    IN_PROGRESS_S means the next run compiles in-process rather than fall back to numpy again; a
    process that cannot start leaves no payload behind."""
    import subprocess as sp
    import tempfile

    from cortege.simulator import warmup

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    started = []
    monkeypatch.setattr(sp, "Popen", lambda cmd, **kw: started.append(cmd))
    args = ({"a": 1}, np.zeros((1, 2, 4)), 0.01, None, None)
    assert warmup.spawn(*args, key="sig-1") == "started" and len(started) == 1
    assert started[0][1:3] == ["-m", "cortege.simulator"] and Path(started[0][3]).exists()
    assert started[0][4] == str(warmup._marker("sig-1"))  # the child removes it when it succeeds
    assert warmup.spawn(*args, key="sig-1") == "running" and len(started) == 1  # in progress: not twice
    marker = warmup._marker("sig-1")
    old = time.time() - warmup.IN_PROGRESS_S - 1
    os.utime(marker, (old, old))
    assert warmup.spawn(*args, key="sig-1") == "" and len(started) == 1  # it failed: in-process now
    assert warmup.spawn(*args, key="sig-2") == "started" and len(started) == 2  # another specialisation

    def refuse(cmd, **kw):
        raise OSError("no interpreter")

    monkeypatch.setattr(sp, "Popen", refuse)
    before = set(tmp_path.glob("cortege-warmup-*.pickle"))
    assert warmup.spawn(*args, key="sig-3") == ""
    assert set(tmp_path.glob("cortege-warmup-*.pickle")) == before and not warmup._marker("sig-3").exists()
