"""Progress of a long computation, on a terminal and in a log.

:func:`progress` returns a reporter with ``update(n)`` and ``close()`` (also a context manager).
On a terminal it is a tqdm bar, as before; anywhere else (stderr redirected to a file, a batch
job, CI) it writes one plain line at most every ``interval`` seconds (default 5 s)::

    simulate: 41 % (4.1e6/1.0e7 steps, 12 s elapsed, ~17 s left)

and, if it wrote any, a last line when it closes.  A computation that ends before the first
interval writes nothing, so short runs stay quiet.  ``show=False`` reports nothing at all.
"""

from __future__ import annotations

import sys
import time

#: seconds between two plain lines off a terminal
INTERVAL = 5.0


def _count(n: float, total: float) -> str:
    """Counts as integers below 10⁴ (and any count below 10⁴ of a larger total), else as 4.1e6."""
    if total < 10_000 or n < 10_000:
        return f"{int(n)}"
    mantissa, exponent = f"{n:.1e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def _duration(s: float) -> str:
    s = float(round(max(0.0, s)))  # whole seconds first: 119.6 s is "2 min 00 s", not "1 min 60 s"
    if s < 100:
        return f"{s:.0f} s"
    if s < 6000:
        return f"{s // 60:.0f} min {s % 60:02.0f} s"
    return f"{s // 3600:.0f} h {s % 3600 // 60:02.0f} min"


class _Silent:
    """``show=False``: a reporter that reports nothing."""

    n = 0

    def update(self, n: int = 1) -> None:
        self.n += n

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class PlainProgress(_Silent):
    """Off a terminal: a line on ``stream`` at most every ``interval`` seconds (see the module)."""

    def __init__(self, total: int, desc: str, unit: str = "step", *, interval: float = INTERVAL,
                 stream=None, clock=time.monotonic, initial: int = 0) -> None:
        self.total, self.desc, self.unit = int(total), desc, unit
        self.interval, self.stream, self.clock = float(interval), stream, clock
        self.n = int(initial)
        self.start = self.clock()
        # the rate is measured from the first update on: what precedes it (a compilation, a first
        # slow call) would make the estimate of what is left absurd ("~78 h" for a 30-s run)
        self._t0: float | None = None
        self._n0 = self.n
        self._next = self.start + self.interval
        self.lines = 0  # lines written so far
        self._closed = False

    def _write(self, text: str) -> None:
        stream = self.stream if self.stream is not None else sys.stderr
        print(f"{self.desc}: {text}", file=stream, flush=True)
        self.lines += 1

    def update(self, n: int = 1) -> None:
        self.n += n
        now = self.clock()
        if self._t0 is None:
            self._t0, self._n0 = now, self.n
        if now < self._next or self._closed:
            return
        self._next = now + self.interval
        elapsed = now - self.start
        done = min(self.n, self.total)
        pct = 100 * done // self.total if self.total else 100  # floor: 100 % only when done
        text = f"{pct} % ({_count(done, self.total)}/{_count(self.total, self.total)} {self.unit}s, " \
               f"{_duration(elapsed)} elapsed"
        if done < self.total and self.n > self._n0 and now > self._t0:
            rate = (self.n - self._n0) / (now - self._t0)
            text += f", ~{_duration((self.total - done) / rate)} left"
        self._write(text + ")")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if not self.lines:  # finished before the first interval: stay quiet
            return
        elapsed = _duration(self.clock() - self.start)
        if self.n >= self.total:
            self._write(f"done ({_count(self.total, self.total)} {self.unit}s in {elapsed})")
        else:
            self._write(f"stopped at {100 * self.n // max(self.total, 1)} % ({_count(self.n, self.total)}/"
                        f"{_count(self.total, self.total)} {self.unit}s, {elapsed} elapsed)")


def progress(total: int, desc: str, unit: str = "step", show: bool = True, *, interval: float = INTERVAL,
             stream=None, clock=time.monotonic, tty: bool | None = None, initial: int = 0):
    """A progress reporter over ``total`` units: ``update(n)`` after n more, ``close()`` at the end.

    show     : False: report nothing.
    initial  : units already done (a resumed sweep's saved points).
    stream   : where to write (default: ``sys.stderr`` at the time of writing).
    tty      : whether ``stream`` is a terminal (default: ``stream.isatty()``); a terminal gets a
               tqdm bar (redrawn at most every 0.5 s), anything else :class:`PlainProgress` lines
               every ``interval`` seconds (``clock``: seconds, monotonic; tests pass a fake).
    """
    if not show:
        return _Silent()
    out = stream if stream is not None else sys.stderr
    if tty is None:
        try:
            tty = bool(out.isatty())
        except (AttributeError, ValueError):  # no isatty, or a closed stream
            tty = False
    if tty:
        from tqdm import tqdm

        return tqdm(total=total, unit=unit, desc=desc, mininterval=0.5, file=out, initial=initial)
    return PlainProgress(total, desc, unit, interval=interval, stream=stream, clock=clock, initial=initial)


__all__ = ["INTERVAL", "PlainProgress", "progress"]
