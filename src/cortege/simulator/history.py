"""The delay line of (4.10): a ring buffer of recent errors read at ``t − τ(t)``.

The simulator stores the error at every step start ``t_k = k·dt`` and the law reads it at
``s = t − τ(t)`` for each RK4 stage.  Values between stored instants come from cubic
Lagrange interpolation on the four nearest stored samples: exact at stored instants, and
with error O(dt⁴) for a smooth error signal — the order of RK4's global error, so the delay
does not lower the method's order (tests/simulate check both).  When ``s`` falls inside the
step being taken (τ < dt), the same cubic through the last four samples extrapolates, also
O(dt⁴).  Before t = 0 the history is the constant initial function ``e(s) = e(0)``.

One caveat is the DDE's, not the interpolation's: with the constant initial history the
error's derivative jumps at s = 0 (ė(0−) = 0, ė(0+) ≠ 0), so the RK4 step in which
``t − τ(t)`` crosses 0 integrates a kink, and the run is only first-order accurate from
there on (tests/test_delay.py measures both: 4th order when the crossing is on the grid).

Memory is ``ceil(h/dt) + 6`` samples of shape (batch, robot, 4), whatever the horizon.
Piecewise-constant signals (sampled noise) are read with :meth:`DelayLine.read_held`
(the sample in force at s) instead of being interpolated.
"""

from __future__ import annotations

import math

import numpy as np

from ..checks import finite_number

#: the error raised when a read reaches past the buffer (shared with the compiled kernel)
TOO_FAR = "delay line read further back than its bound h; raise the model's h."


def line_size(h: float, dt: float) -> int:
    """Samples a delay line of bound ``h`` keeps at step ``dt``: ``ceil(h/dt) + 6`` (the numpy
    line and the compiled kernel's ring buffer alike)."""
    return int(math.ceil(finite_number(h, "h", strict=False, prefix="delay bound ") / dt)) + 6


class DelayLine:
    def __init__(self, first: np.ndarray, dt: float, h: float) -> None:
        self.dt = float(dt)
        self.size = line_size(h, dt)
        first = np.asarray(first, dtype=float)
        self.buffer = np.empty((self.size,) + first.shape)
        self.initial = first.copy()
        self.count = 0  # samples stored so far; sample k sits at k % size

    def push(self, k: int, value: np.ndarray) -> None:
        if k != self.count:
            raise ValueError(f"delay line expects sample {self.count}, got {k}.")
        self.buffer[k % self.size] = value
        self.count = k + 1

    def _gather(self, index: np.ndarray) -> np.ndarray:
        """Stored samples at integer ``index`` (shape () or (batch,)), shape (batch, robot, m)."""
        if index.ndim == 0:
            return self.buffer[int(index) % self.size]
        return self.buffer[index % self.size, np.arange(index.size)]

    def _check(self, x: np.ndarray) -> None:
        oldest = self.count - self.size
        if np.any(np.floor(x) - 2 < oldest):
            raise ValueError(TOO_FAR)

    def read(self, s) -> np.ndarray:
        """The signal at time(s) ``s`` (scalar, or one per batch member), shape (batch, robot, m)."""
        s = np.asarray(s, dtype=float)
        x = s / self.dt
        n = self.count
        if n == 0:
            raise ValueError("delay line is empty.")
        before = x <= 0.0
        if n < 4:  # the first steps: linear through what is there (exact at stored points)
            j = np.clip(np.floor(x), 0, max(n - 2, 0)).astype(int)
            if n == 1:
                out = self._gather(np.zeros_like(j))
            else:
                w = (x - j)[..., None, None] if x.ndim else (x - j)
                out = (1 - w) * self._gather(j) + w * self._gather(j + 1)
        else:
            self._check(np.maximum(x, 0.0))
            start = np.clip(np.floor(x).astype(int) - 1, 0, n - 4)
            u = x - start  # position within the 4-point stencil, nodes at 0, 1, 2, 3
            w = (
                -(u - 1) * (u - 2) * (u - 3) / 6.0,
                u * (u - 2) * (u - 3) / 2.0,
                -u * (u - 1) * (u - 3) / 2.0,
                u * (u - 1) * (u - 2) / 6.0,
            )
            out = 0.0
            for i in range(4):
                wi = w[i][..., None, None] if x.ndim else w[i]
                out = out + wi * self._gather(start + i)
        if np.any(before):
            mask = before[..., None, None] if x.ndim else before
            out = np.where(mask, self.initial, out)
        return out

    def read_held(self, s) -> np.ndarray:
        """The sample in force at ``s`` (zero-order hold): sample ``floor(s/dt)`` (0 before t = 0)."""
        x = np.asarray(s, dtype=float) / self.dt
        j = np.clip(np.floor(x + 1e-9), 0, self.count - 1).astype(int)
        self._check(j + 2.0)
        return self._gather(j)
