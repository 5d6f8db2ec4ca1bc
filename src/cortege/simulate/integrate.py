"""Fixed-step RK4 integration of a closed loop, vectorised over ``(batch, robot)``.

The control law is evaluated at every RK4 stage (the thesis's laws are continuous in
time), so the method keeps its 4th order on smooth closed loops.  Signals that depend
on time only are evaluated for blocks of ``block`` steps at once on the half-step grid
``t = j·dt/2``.  Outputs are recorded every ``record_every`` steps at the start of the
step, from the stage-1 evaluation, so recording costs no extra evaluation; memory is
bounded by the recorded samples.  Saturation counts are the number of steps (stage 1)
at which each limit was active, per batch member and robot.

A run stops with :class:`~cortege.errors.SimulationDiverged` as soon as a recorded
sample is non-finite or leaves ``divergence_bound``; nothing non-finite is returned.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field

import numpy as np

from ..errors import SimulationDiverged


@dataclass(frozen=True)
class Trajectory:
    """A simulated run.

    time    : shape (T,), recorded instants [s].
    state   : shape (T, batch, robot, 4), ``(x, y, θ, v)``.
    outputs : name → shape (T, batch, robot, k) (e.g. ``e``, ``u``, ``u_fb``, ``inputs``).
    counts  : name → shape (batch, robot), steps at which a mask of the loop was set
              (saturation limits ``u_max``/``a_max``/``omega_max``, ``outside_layer``).
    variation : name → shape (batch, robot), total variation ``Σ‖y_k − y_{k−1}‖`` of each
              output in ``loop.varying`` at step resolution (measures chattering).
    """

    time: np.ndarray
    state: np.ndarray
    outputs: dict[str, np.ndarray]
    counts: dict[str, np.ndarray]
    dt: float
    n_steps: int
    record_every: int
    variation: dict[str, np.ndarray] = field(default_factory=dict)
    wall_time: float = field(default=0.0, compare=False)

    @property
    def batch(self) -> int:
        return self.state.shape[1]

    @property
    def n_robots(self) -> int:
        return self.state.shape[2]


def rk4_step(rhs, X: np.ndarray, dt: float, exo0, exoh, exo1, noise=None):
    """One classical RK4 step; returns ``(X_next, outputs at the start of the step)``.

    ``noise`` (shape (batch, robot, 4) or None) is the measurement noise held over the step.
    """
    k1, out = rhs(X, exo0, noise)
    k2, _ = rhs(X + (0.5 * dt) * k1, exoh, noise)
    k3, _ = rhs(X + (0.5 * dt) * k2, exoh, noise)
    k4, _ = rhs(X + dt * k3, exo1, noise)
    return X + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4), out


def _steps(duration: float, dt: float, name: str) -> int:
    n = duration / dt
    k = int(round(n))
    if k < 1 or abs(n - k) > 1e-9 * max(1.0, n):
        raise ValueError(f"`{name}` = {duration!r} must be a positive whole multiple of dt = {dt!r}.")
    return k


def simulate(
    loop,
    x0: np.ndarray,
    *,
    dt: float,
    t_final: float,
    record_interval: float | None = None,
    divergence_bound: float = 1e6,
    block: int = 256,
    noise=None,
) -> Trajectory:
    """Integrate ``loop`` from ``x0`` over ``[0, t_final]`` with RK4 step ``dt``.

    Parameters
    ----------
    loop : object with ``exogenous``, ``rhs`` and ``output_sizes`` (see :mod:`.loops`).
    x0 : ndarray, shape (batch, robot, 4)
        Initial states ``(x, y, θ, v)``; must be finite.
    dt : float
        Step size [s], positive.
    t_final : float
        Horizon [s], a whole multiple of ``dt``.
    record_interval : float, optional
        Sampling interval of the recorded data, a whole multiple of ``dt`` (default dt).
    divergence_bound : float
        A recorded state or output with magnitude above this stops the run.
    noise : :class:`cortege.noise.NoiseStream`, optional
        Measurement noise added to the error each law measures ((2.20), (3.17)); drawn per
        block of steps for the whole ``(batch, robot)`` array at once.
    """
    x0 = np.asarray(x0, dtype=float)
    if x0.ndim != 3 or x0.shape[-1] != 4:
        raise ValueError(f"`x0` must have shape (batch, robot, 4); got {x0.shape}.")
    if not np.all(np.isfinite(x0)):
        raise ValueError("All components of the initial state `x0` must be finite.")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"`dt` must be positive and finite; got {dt!r}.")
    n_steps = _steps(t_final, dt, "t_final")
    record_every = 1 if record_interval is None else _steps(record_interval, dt, "record_interval")
    if n_steps % record_every:
        raise ValueError(
            f"`t_final` = {t_final!r} must be a whole multiple of `record_interval` = {record_interval!r}."
        )
    n_rec = n_steps // record_every + 1

    batch, robots = x0.shape[:2]
    state_rec = np.empty((n_rec,) + x0.shape)
    out_rec = {k: np.empty((n_rec, batch, robots, m)) for k, m in loop.output_sizes.items()}
    counts: dict[str, np.ndarray] = {}
    varying = tuple(getattr(loop, "varying", ()))
    variation = {k: np.zeros((batch, robots)) for k in varying}
    previous: dict[str, np.ndarray] = {}

    def record(i: int, X: np.ndarray, out: dict, t: float) -> None:
        state_rec[i] = X
        for k in out_rec:
            out_rec[k][i] = out[k]
        worst = max(float(np.max(np.abs(X))), max(float(np.max(np.abs(out[k]))) for k in out_rec))
        if not math.isfinite(worst) or worst > divergence_bound:
            what = "non-finite values" if not math.isfinite(worst) else f"a magnitude {worst:.3g} > {divergence_bound:g}"
            raise SimulationDiverged(
                f"simulation diverged at t = {t:g} s ({what}); check the gain's certificate, "
                "reduce dt, or raise `divergence_bound` if the motion is meant to be this large."
            )

    start = _time.perf_counter()
    X = x0.copy()
    rhs = loop.rhs
    if noise is not None:
        # keep a block of noise below ~32 MB whatever the batch and robot counts
        block = max(1, min(block, (1 << 22) // max(1, batch * robots * 4)))
    for k0 in range(0, n_steps, block):
        m = min(block, n_steps - k0)
        exo = loop.exogenous((k0 + 0.5 * np.arange(2 * m + 1)) * dt)
        delta = None if noise is None else noise.block(k0, m)
        for j in range(m):
            k = k0 + j
            e0 = tuple(a[2 * j] for a in exo)
            eh = tuple(a[2 * j + 1] for a in exo)
            e1 = tuple(a[2 * j + 2] for a in exo)
            X_next, out = rk4_step(rhs, X, dt, e0, eh, e1, None if delta is None else delta[j])
            if k % record_every == 0:
                record(k // record_every, X, out, k * dt)
            for name, mask in out["counts"].items():
                if name in counts:
                    counts[name] += mask
                else:
                    counts[name] = mask.astype(np.int64)
            for name in varying:
                y = out[name]
                if name in previous:
                    d = y - previous[name]
                    variation[name] += np.sqrt(np.sum(d * d, axis=-1))
                previous[name] = y
            X = X_next
    last_noise = None if noise is None else noise.block(n_steps, 1)[0]
    _, out = rhs(X, tuple(a[-1] for a in loop.exogenous(np.array([n_steps * dt]))), last_noise)
    record(n_rec - 1, X, out, n_steps * dt)
    wall = _time.perf_counter() - start
    return Trajectory(
        time=np.arange(n_rec) * (record_every * dt),
        state=state_rec,
        outputs=out_rec,
        counts=counts,
        variation=variation,
        dt=dt,
        n_steps=n_steps,
        record_every=record_every,
        wall_time=wall,
    )
