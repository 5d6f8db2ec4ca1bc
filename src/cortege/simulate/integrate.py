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
from .history import DelayLine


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


def rk4_step(rhs, X: np.ndarray, dt: float, exo0, exoh, exo1, noise=None, delayed=None):
    """One classical RK4 step; returns ``(X_next, outputs at the start of the step)``.

    ``noise`` (shape (batch, robot, 4) or None) is the measurement noise held over the step;
    ``delayed`` (None, or the measured errors ``(start, middle, end)`` read from the delay
    line at ``t − τ(t)`` for the stage times) replaces the current measurement of the
    robots a loop delays.
    """
    d0, dh, d1 = delayed if delayed is not None else (None, None, None)
    k1, out = rhs(X, exo0, noise, d0)
    k2, _ = rhs(X + (0.5 * dt) * k1, exoh, noise, dh)
    k3, _ = rhs(X + (0.5 * dt) * k2, exoh, noise, dh)
    k4, _ = rhs(X + dt * k3, exo1, noise, d1)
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
    delay=None,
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
    delay : a delay model of :mod:`cortege.delay` (``evaluate(t)`` of shape () or
        (batch,), bound ``h``), optional
        The robots in ``loop.delay_mask`` use their measured error at ``t − τ(t)`` (4.10),
        read from a :class:`~.history.DelayLine` (memory ∝ h/dt).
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
    line = held = None
    if delay is not None:
        first_exo = tuple(a[0] for a in loop.exogenous(np.array([0.0])))
        e_first = loop.error(X, first_exo)
        line = DelayLine(e_first, dt, float(delay.h))
        if noise is not None:
            held = DelayLine(np.zeros_like(e_first), dt, float(delay.h))

    def delayed_at(tau_s: np.ndarray, t: float) -> np.ndarray:
        s_ = t - tau_s
        m_ = line.read(s_)
        return m_ if held is None else m_ + held.read_held(s_)

    if noise is not None:
        # keep a block of noise below ~32 MB whatever the batch and robot counts
        block = max(1, min(block, (1 << 22) // max(1, batch * robots * 4)))
    for k0 in range(0, n_steps, block):
        m = min(block, n_steps - k0)
        exo = loop.exogenous((k0 + 0.5 * np.arange(2 * m + 1)) * dt)
        delta = None if noise is None else noise.block(k0, m)
        taus = None if delay is None else np.asarray(delay.evaluate((k0 + 0.5 * np.arange(2 * m + 1)) * dt))
        for j in range(m):
            k = k0 + j
            e0 = tuple(a[2 * j] for a in exo)
            eh = tuple(a[2 * j + 1] for a in exo)
            e1 = tuple(a[2 * j + 2] for a in exo)
            dl = None
            if line is not None:
                line.push(k, loop.error(X, e0))
                if held is not None:
                    held.push(k, delta[j])
                t_k = k * dt
                dl = (delayed_at(taus[2 * j], t_k), delayed_at(taus[2 * j + 1], t_k + 0.5 * dt),
                      delayed_at(taus[2 * j + 2], t_k + dt))
            X_next, out = rk4_step(rhs, X, dt, e0, eh, e1, None if delta is None else delta[j], dl)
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
    exo_end = tuple(a[-1] for a in loop.exogenous(np.array([n_steps * dt])))
    d_end = None
    if line is not None:
        line.push(n_steps, loop.error(X, exo_end))
        if held is not None:
            held.push(n_steps, last_noise)
        d_end = delayed_at(np.asarray(delay.evaluate(n_steps * dt)), n_steps * dt)
    _, out = rhs(X, exo_end, last_noise, d_end)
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
