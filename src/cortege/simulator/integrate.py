"""Fixed-step RK4 integration of a closed loop, vectorised over ``(batch, robot)``.

The control law is evaluated at every RK4 stage (the thesis's laws are continuous in
time), so the method keeps its 4th order on smooth closed loops.  Signals that depend
on time only are evaluated for blocks of ``block`` steps at once on the half-step grid
``t = j·dt/2``.  Outputs are recorded every ``record_every`` steps at the start of the
step, from the stage-1 evaluation, so recording costs no extra evaluation; memory is
bounded by the recorded samples.  Saturation counts are the number of steps (stage 1)
at which each limit was active, per batch member and robot; a safety filter's counts, the steps
at which it acted at any of the four stages.

A run stops with :class:`~cortege.errors.SimulationDiverged` as soon as a recorded
sample is non-finite or leaves ``divergence_bound``; nothing non-finite is returned.
"""

from __future__ import annotations

import contextvars
import math
import time as _time
from dataclasses import dataclass, field

import numpy as np

from ..checks import MAX_RECORDED_VALUES, finite_array, finite_number
from ..errors import SimulationDiverged

from . import warmup
from .filtered import FilteredBlocks
from .history import TOO_FAR, DelayLine, line_size
from .loops import FILTER_MASKS
from .threads import plan_for

#: default of ``simulate(progress=None)``; a context variable so callers (the CLI) can set it
#: for everything a command runs without threading a flag through every function
SHOW_PROGRESS: contextvars.ContextVar[bool] = contextvars.ContextVar("cortege_show_progress", default=False)
#: set by :func:`cortege.run` (and so the CLI): with ``engine="auto"``, a run whose kernel is not
#: compiled yet and whose numpy run is expected to take less than :data:`COMPILE_SECONDS` runs numpy
#: while the kernel compiles in a background process (:mod:`.warmup`) for the runs after it
BACKGROUND_COMPILE: contextvars.ContextVar[bool] = contextvars.ContextVar("cortege_background_compile",
                                                                          default=False)
#: the kernel's longest block, and its robot-steps per block for small runs (_simulate_kernel)
KERNEL_BLOCK_STEPS, KERNEL_BLOCK_POINTS = 16384, 1 << 16
#: about what compiling the kernel takes on a fresh install (docs/performance.md)
COMPILE_SECONDS = 8.0


def numpy_seconds(steps: int, points: int, noise: bool, delay: bool) -> float:
    """A pessimistic estimate of the numpy engine's time for ``steps`` steps of ``points`` = batch ×
    robots (≈ 0.3 ms + 1.5 µs per point per step on a loaded 2-core machine; delay or noise 1.5×)."""
    return steps * (3e-4 + 1.5e-6 * points) * (1.5 if noise or delay else 1.0)


@dataclass(frozen=True)
class Trajectory:
    """A simulated run.

    time    : shape (T,), recorded instants [s].
    state   : shape (T, batch, robot, S), ``(x, y, θ, v)`` and, for a loop with ``state_size``
              S = 6 (a CACC platoon), its filter states uᵢ in components 4, 5.
    outputs : name → shape (T, batch, robot, k) (e.g. ``e``, ``u``, ``u_fb``, ``inputs``).
    counts  : name → shape (batch, robot), steps at which a mask of the loop was set
              (saturation limits ``u_max``/``a_max``/``omega_max``, ``outside_layer``).
    variation : name → shape (batch, robot), total variation ``Σ‖y_k − y_{k−1}‖`` of each
              output in ``loop.varying`` at step resolution (measures chattering).
    first_set, last_set : name → shape (batch, robot), the first and last step index at which a
              safety filter's mask (``filter_active``, ``filter_infeasible``, ``safe_stop``) was
              set (−1: never), both engines; empty without a filter (its interventions are dated
              from them at step resolution).
    engine  : the engine that ran ("numpy" or "numba").
    """

    time: np.ndarray
    state: np.ndarray
    outputs: dict[str, np.ndarray]
    counts: dict[str, np.ndarray]
    dt: float
    n_steps: int
    record_every: int
    variation: dict[str, np.ndarray] = field(default_factory=dict)
    first_set: dict[str, np.ndarray] = field(default_factory=dict)
    last_set: dict[str, np.ndarray] = field(default_factory=dict)
    wall_time: float = field(default=0.0, compare=False)
    #: which engine ran: "numpy" (the reference) or "numba" (the compiled kernel)
    engine: str = field(default="numpy", compare=False)
    #: the kernel's steps per thread count (:func:`~.threads.plan_for` chose each block's)
    threads: dict[int, int] = field(default_factory=dict, compare=False)

    @property
    def batch(self) -> int:
        return self.state.shape[1]

    @property
    def n_robots(self) -> int:
        return self.state.shape[2]


#: masks a step counts when they are set at any of its four RK4 stages (the others: at stage 1):
#: a safety filter that changes u only at a later stage still changes the step
STEP_MASKS = FILTER_MASKS


def rk4_step(rhs, X: np.ndarray, dt: float, exo0, exoh, exo1, noise=None, delayed=None, received=None):
    """One classical RK4 step; returns ``(X_next, outputs at the start of the step)``, whose
    ``counts`` of :data:`STEP_MASKS` are or-ed over the four stages.

    ``noise`` (shape (batch, robot, 4) or None) is the measurement noise held over the step;
    ``delayed`` (None, or the measured errors ``(start, middle, end)`` read from the delay
    line at ``t − τ(t)`` for the stage times) replaces the current measurement of the
    robots a loop delays; ``received`` (None, or the broadcasts ``(start, middle, end)`` read
    at ``t − θ``) is handed to a loop with a link delay.
    """
    d0, dh, d1 = delayed if delayed is not None else (None, None, None)
    if received is not None:
        r0, rh, r1 = received
        k1, out = rhs(X, exo0, noise, d0, r0)
        k2, o2 = rhs(X + (0.5 * dt) * k1, exoh, noise, dh, rh)
        k3, o3 = rhs(X + (0.5 * dt) * k2, exoh, noise, dh, rh)
        k4, o4 = rhs(X + dt * k3, exo1, noise, d1, r1)
    else:
        k1, out = rhs(X, exo0, noise, d0)
        k2, o2 = rhs(X + (0.5 * dt) * k1, exoh, noise, dh)
        k3, o3 = rhs(X + (0.5 * dt) * k2, exoh, noise, dh)
        k4, o4 = rhs(X + dt * k3, exo1, noise, d1)
    counts = out["counts"]
    for name in STEP_MASKS:  # a safety filter acts on the step if it acts at any of its stages
        if name in counts:
            counts[name] = counts[name] | o2["counts"][name] | o3["counts"][name] | o4["counts"][name]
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
    engine: str = "auto",
    progress: bool | None = None,
) -> Trajectory:
    """Integrate ``loop`` from ``x0`` over ``[0, t_final]`` with RK4 step ``dt``.

    Parameters
    ----------
    loop : object with ``exogenous``, ``rhs`` and ``output_sizes`` (see :mod:`.loops`).
    x0 : ndarray, shape (batch, robot, 4) or (batch, robot, S)
        Initial states ``(x, y, θ, v)``; must be finite.  For a loop with ``state_size`` S > 4
        either the full state or the first four components, completed by
        ``loop.initial_state`` (a CACC platoon: filter states at their equilibrium).
    dt : float
        Step size [s], positive.
    t_final : float
        Horizon [s], a whole multiple of ``dt``.
    record_interval : float, optional
        Sampling interval of the recorded data, a whole multiple of ``dt`` (default dt).
    divergence_bound : float
        A recorded state or output with magnitude above this stops the run.
    noise : :class:`cortege.signals.noise.NoiseStream`, optional
        Measurement noise added to the error each law measures ((2.20), (3.17)); drawn per
        block of steps for the whole ``(batch, robot)`` array at once.
    delay : a delay model of :mod:`cortege.signals.delay` (``evaluate(t)`` of shape () or
        (batch,), bound ``h``), optional
        The robots in ``loop.delay_mask`` use their measured error at ``t − τ(t)`` (4.10),
        read from a :class:`~.history.DelayLine` (memory ∝ h/dt).
    engine : ``"numpy"`` (the reference), ``"numba"`` (the fused kernel of :mod:`.kernel`;
        needs the ``fast`` extra), or ``"auto"`` (numba when installed and the loop is
        supported).  Both give the same result to round-off.
    progress : report progress over the steps (:mod:`cortege.progress`: a tqdm bar on a terminal,
        else a line on stderr every 5 s); None: the value of :data:`SHOW_PROGRESS` (the CLI turns it
        on for long runs).
    """
    x0 = np.asarray(x0, dtype=float)
    size = int(getattr(loop, "state_size", 4))
    if x0.ndim != 3 or x0.shape[-1] not in (4, size):
        full = "" if size == 4 else f" or (batch, robot, {size})"
        raise ValueError(f"`x0` must have shape (batch, robot, 4){full}; got {x0.shape}.")
    finite_array(x0, "x0", None)  # every component of the initial state
    if x0.shape[-1] != size:
        x0 = np.asarray(loop.initial_state(x0), dtype=float)
    finite_number(dt, "dt")
    n_steps = _steps(t_final, dt, "t_final")
    record_every = 1 if record_interval is None else _steps(record_interval, dt, "record_interval")
    if n_steps % record_every:
        raise ValueError(
            f"`t_final` = {t_final!r} must be a whole multiple of `record_interval` = {record_interval!r}."
        )
    n_rec = n_steps // record_every + 1
    values = n_rec * x0.shape[0] * x0.shape[1] * (x0.shape[2] + sum(getattr(loop, "output_sizes", {}).values()))
    # twice the scenario layer's limit: it counts 16-20 values per sample, a loop records at most 20,
    # so whatever a scenario may ask for (and the safety filter's every-step comparison run) fits
    if values > 2 * MAX_RECORDED_VALUES:
        raise ValueError(f"the recorded samples would need {values * 8 / 2**30:.1f} GiB (the limit is "
                         f"{2 * MAX_RECORDED_VALUES * 8 / 2**30:.0f} GiB); raise `record_interval`, or lower the batch "
                         "or the number of robots.")
    if isinstance(block, bool) or not isinstance(block, (int, np.integer)) or block < 1:
        raise ValueError(f"`block` must be a whole number of steps ≥ 1; got {block!r}.")
    if engine not in ("auto", "numpy", "numba"):
        raise ValueError(f"`engine` must be 'auto', 'numpy' or 'numba'; got {engine!r}.")
    from . import kernel

    if engine == "numba" and not kernel.supports(loop):
        raise ValueError("the numba engine needs numba installed (pip install 'cortege[fast]'), a tracking loop (one "
                         "reference, or a team's) or a platoon loop, and no safety filter or a centralised one; use "
                         "engine='numpy' (or 'auto').")
    from ..progress import progress as progress_reporter

    show = SHOW_PROGRESS.get() if progress is None else progress
    bar = progress_reporter(n_steps, "simulate", unit="step", show=show)
    try:
        if engine != "numpy" and kernel.supports(loop):
            background = engine == "auto" and BACKGROUND_COMPILE.get() and warmup.enabled()
            tr = _simulate_kernel(loop, x0, dt, n_steps, record_every, divergence_bound, block, noise, delay, bar,
                                  background)
            if tr is not None:
                return tr
            # the kernel compiles in a background process for later runs; this one runs numpy
        return _simulate_numpy(loop, x0, dt, n_steps, record_every, divergence_bound, block, noise, delay, bar,
                               record_interval)
    finally:
        bar.close()


def _simulate_numpy(loop, x0, dt, n_steps, record_every, divergence_bound, block, noise, delay, bar,
                    record_interval) -> Trajectory:
    """:func:`simulate` with numpy array operations (the reference path)."""
    n_rec = n_steps // record_every + 1

    batch, robots = x0.shape[:2]
    state_rec = np.empty((n_rec,) + x0.shape)
    out_rec = {k: np.empty((n_rec, batch, robots, m)) for k, m in loop.output_sizes.items()}
    counts: dict[str, np.ndarray] = {}
    first_set: dict[str, np.ndarray] = {}
    last_set: dict[str, np.ndarray] = {}
    dated = getattr(loop, "safety", None) is not None  # date the masks only where a run reads the dates
    varying = tuple(getattr(loop, "varying", ()))
    variation = {k: np.zeros((batch, robots)) for k in varying}
    previous: dict[str, np.ndarray] = {}

    def record(i: int, X: np.ndarray, out: dict, t: float) -> None:
        state_rec[i] = X
        for k in out_rec:
            out_rec[k][i] = out[k]
        failure = _divergence(t, [X] + [out[k] for k in out_rec], divergence_bound)
        if failure is not None:
            raise failure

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

    theta = float(getattr(loop, "link_delay", 0.0))  # broadcasts received θ late (a CACC platoon)
    link = None

    def received_at(k: int, exo_k, noise_k, delayed_k):
        """Push the broadcasts of step k into the link's delay line (its history before t = 0 is
        the first sample); return them read at the stage times minus θ."""
        nonlocal link
        c = loop.communicated(X, exo_k, noise_k, delayed_k)
        if link is None:
            link = DelayLine(c, dt, theta)
        link.push(k, c)
        t_k = k * dt
        return link.read(t_k - theta), link.read((t_k + 0.5 * dt) - theta), link.read((t_k + dt) - theta)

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
            nz = None if delta is None else delta[j]
            rl = None if theta <= 0.0 else received_at(k, e0, nz, None if dl is None else dl[0])
            X_next, out = rk4_step(rhs, X, dt, e0, eh, e1, nz, dl, rl)
            if k % record_every == 0:
                record(k // record_every, X, out, k * dt)
            for name, mask in out["counts"].items():
                if name in counts:
                    counts[name] += mask
                else:
                    counts[name] = mask.astype(np.int64)
                    first_set[name] = np.full(mask.shape, -1, dtype=np.int64)
                    last_set[name] = np.full(mask.shape, -1, dtype=np.int64)
                if dated:
                    first_set[name] = np.where(mask & (first_set[name] < 0), k, first_set[name])
                    last_set[name] = np.where(mask, k, last_set[name])
            for name in varying:
                y = out[name]
                if name in previous:
                    d = y - previous[name]
                    variation[name] += np.sqrt(np.sum(d * d, axis=-1))
                previous[name] = y
            X = X_next
        bar.update(m)
    last_noise = None if noise is None else noise.block(n_steps, 1)[0]
    exo_end = tuple(a[-1] for a in loop.exogenous(np.array([n_steps * dt])))
    d_end = None
    if line is not None:
        line.push(n_steps, loop.error(X, exo_end))
        if held is not None:
            held.push(n_steps, last_noise)
        d_end = delayed_at(np.asarray(delay.evaluate(n_steps * dt)), n_steps * dt)
    if theta > 0.0:
        _, out = rhs(X, exo_end, last_noise, d_end, received_at(n_steps, exo_end, last_noise, d_end)[0])
    else:
        _, out = rhs(X, exo_end, last_noise, d_end)
    record(n_rec - 1, X, out, n_steps * dt)
    wall = _time.perf_counter() - start
    return Trajectory(
        time=np.arange(n_rec) * (record_every * dt),
        state=state_rec,
        outputs=out_rec,
        counts=counts,
        variation=variation,
        first_set={k: first_set[k] for k in FILTER_MASKS if k in first_set} if dated else {},
        last_set={k: last_set[k] for k in FILTER_MASKS if k in last_set} if dated else {},
        dt=dt,
        n_steps=n_steps,
        record_every=record_every,
        wall_time=wall,
    )


def _diverged(t: float, what: str) -> SimulationDiverged:
    return SimulationDiverged(
        f"simulation diverged at t = {t:g} s ({what}); check the gain's certificate, "
        "reduce dt, or raise `divergence_bound` if the motion is meant to be this large."
    )


def _divergence(t: float, arrays, bound: float) -> SimulationDiverged | None:
    """The error for a recorded instant ``t`` whose values (``arrays``: the state and the recorded outputs)
    hold a non-finite value or a magnitude beyond ``bound``, else None — the one rule of both engines, so
    that both say the same (the kernel flags the step; the values are in its records)."""
    worst = 0.0
    for a in arrays:
        m = float(np.max(np.abs(a))) if np.size(a) else 0.0
        if not math.isfinite(m):  # np.max propagates a NaN (Python's max would not, in one order)
            return _diverged(t, "non-finite values")
        worst = max(worst, m)
    if not worst > bound:
        return None
    shown = f"{worst:.3g}"
    if float(shown) <= bound:  # rounded onto or below the bound: enough digits to show it is beyond
        shown = repr(worst)
    return _diverged(t, f"a magnitude {shown} > {bound:g}")


def _simulate_kernel(loop, x0, dt, n_steps, record_every, divergence_bound, block, noise, delay, bar,
                     background=False) -> Trajectory | None:
    """:func:`simulate` through the fused numba kernel (same inputs, same Trajectory).  With
    ``background``, None — having started nothing but the background compilation — when the kernel
    is not compiled yet and the numpy engine is expected to be done sooner (the caller runs it)."""
    from . import fpenv, kernel
    from .loops import PlatoonLoop

    platoon = isinstance(loop, PlatoonLoop)
    batch, n, size = x0.shape
    n_rec = n_steps // record_every + 1
    K = np.ascontiguousarray(np.broadcast_to(loop.law_K if platoon else loop.K, (n, 2, 4)), dtype=float)
    spacing = loop.spacing if platoon else None
    plain = not platoon or loop._plain
    ff = platoon and loop.feedforward
    theta = loop.link_delay if platoon else 0.0
    use_comm = theta > 0.0
    csize = line_size(theta, dt) if use_comm else 1
    cbuf = np.zeros((csize, batch, n, 2)) if use_comm else np.zeros((1, 1, 1, 2))  # the link's ring buffer
    ccount = np.zeros(1, dtype=np.int64)  # samples in it
    gain = getattr(loop, "adaptive", None) if platoon else None  # Θ̂ in state component 4
    ad = None if gain is None else (1.0 if gain.law == "sigma" else 0.0, float(gain.rate),
                                    float(gain.sigma or 0.0), 0.0 if gain.theta_max is None else 1.0,
                                    float(gain.theta_max or 0.0))

    def policy(x_all):
        """The kernel's ``(sp, ff, link, ad)`` with this block's feed-forward rows ``x_all``; None for
        what the loop does not use (the thesis's loop: all four, today's code)."""
        sp = None if plain else (kernel.POLICY_CODES[spacing.policy], float(spacing.headway), float(spacing.c1),
                                 np.ascontiguousarray(loop.law_g, dtype=float), x_all)
        return sp, (True if ff else None), ((cbuf, int(csize), float(theta), ccount) if use_comm else None), ad
    if platoon:
        pred = np.arange(n) - 1
        BtP, rho, layer = loop.BtP, loop.rho, loop.layer
        dmask = np.asarray(loop.delay_mask, dtype=bool)
    else:
        pred = np.full(n, -1)
        BtP, rho, layer = np.zeros((n, 2, 4)), np.zeros(n), np.ones(n)
        dmask = np.ones(n, dtype=bool)
    sat = loop.saturation
    lim = [float(x) if x is not None else 0.0 for x in (sat.u_max, sat.a_max, sat.omega_max)]
    names = list(loop.output_sizes)
    state_rec = np.empty((n_rec, batch, n, size))
    safety = getattr(loop, "safety", None)
    blocks = None if safety is None else FilteredBlocks(safety, batch, n, size, ad is not None)
    n_base = 12 if ad is None else 14  # e, u, u_fb, u_robust, inputs (+ theta_hat, w_norm)
    n_out = n_base + (0 if blocks is None else 4)  # (+ u_nominal, u_correction)
    rec_out = np.empty((n_rec, batch, n, n_out))
    counts = np.zeros((4, batch, n), dtype=np.int64)
    variation = np.zeros((batch, n))
    prev_u = np.zeros((batch, n, 2))
    has_prev = np.zeros(1, dtype=np.bool_)
    status = np.zeros(2, dtype=np.int64)
    use_delay = delay is not None
    X = np.ascontiguousarray(x0, dtype=float).copy()
    if use_delay:
        exo0 = tuple(a[0] for a in loop.exogenous(np.array([0.0])))
        first = loop.error(X, exo0)
        dsize = line_size(delay.h, dt)
        dbuf = np.empty((dsize, batch, n, 4))
        dinit = first.copy()
        nbuf = np.zeros((dsize, batch, n, 4))
    else:
        dsize, dbuf, dinit, nbuf = 1, np.zeros((1, 1, 1, 1)), np.zeros((1, 1, 1)), np.zeros((1, 1, 1, 1))
    dcount = np.zeros(1, dtype=np.int64)
    # small runs: longer blocks (each block costs ~10 µs of Python; the results do not depend on it),
    # at most KERNEL_BLOCK_POINTS robot-steps each so the block's exogenous arrays and noise stay small
    block = max(block, min(KERNEL_BLOCK_STEPS, KERNEL_BLOCK_POINTS // max(1, batch * n)))
    if noise is not None:
        block = max(1, min(block, (1 << 22) // max(1, batch * n * 4)))

    from ..signals.formation import ConstantOffsets

    constant_d = not platoon or isinstance(loop.offsets, ConstantOffsets)
    if constant_d:  # one row, whatever the block length (memory and time ∝ robots, not robots × steps)
        d_const = np.zeros((1, n, 2))
        if platoon:
            d_const[0, 1:] = loop.offsets.offsets
        x_const = None if plain else np.zeros((1, n, 8))  # [ḋ, d̈, V, F]: ḋ = 0, no feed-forward

    def exo_arrays(times):
        """The block's reference rows (T, 1, 6), or (T, n, 6) for a team; offsets; feed-forward rows."""
        if constant_d:
            pos, vel, acc = loop.reference.evaluate(times)
            ref = np.concatenate([pos, vel, acc], axis=-1)
            return np.ascontiguousarray(ref if ref.ndim == 3 else ref[:, None]), d_const, x_const
        exo = loop.exogenous(times)
        ref = np.concatenate([exo[0], exo[1], exo[2]], axis=-1)[:, None]  # (T, 1, 6)
        d = np.concatenate((np.zeros((times.size, 1, 2)), exo[3]), axis=1)
        if plain:
            return np.ascontiguousarray(ref), np.ascontiguousarray(d), None
        x_all = np.concatenate((np.zeros((times.size, 1, 8)), exo[4]), axis=1)  # [ḋ, d̈, V, F], leader row 0
        return np.ascontiguousarray(ref), np.ascontiguousarray(d), np.ascontiguousarray(x_all)

    def tau_arrays(times):
        if not use_delay:
            return np.zeros((times.size, batch))
        tau = np.asarray(delay.evaluate(times), dtype=float)
        # a writable copy: a read-only view (broadcast_to) is another numba type, another compilation
        return np.array(np.broadcast_to(tau.reshape(times.size, -1), (times.size, batch)), dtype=float, order="C")

    start = _time.perf_counter()
    empty_noise = np.zeros((1, batch, n, 4))
    sp_code = 0 if plain else kernel.POLICY_CODES[spacing.policy]
    variant = (sp_code, bool(ff), use_comm, ad is not None, noise is not None, use_delay, platoon, blocks is not None)
    plan = plan_for(kernel.plan_threads(batch, n, kernel.threads(), sp_code), batch * n, variant)
    used: dict[int, int] = {}  # this run's steps per thread count
    announced, checked = False, set()

    def compiled_as(fn, args):
        """(the numba dispatcher a block call runs, its argument types) for ``kernel.is_ready``/``is_loaded``."""
        if blocks is None:
            return fn, kernel.signature(fn, args)
        return blocks.compiled_as(args)

    def block_args(k0, m, ref, d, delta, times, par, x_all):
        """run_block's (or run_block_threaded's, with ``par``) arguments for steps k0 … k0+m−1."""
        return (X, k0, m, dt, ref, d, pred, K, BtP, rho, layer, platoon, lim[0], lim[1], lim[2], sat.active,
                float(loop.v_min), delta, noise is not None, tau_arrays(times), use_delay, dmask, dbuf, dcount,
                dsize, dinit, nbuf, record_every, state_rec, rec_out, counts, variation, prev_u, has_prev,
                platoon, float(divergence_bound), status) + ((par,) if par > 1 else ()) + policy(x_all)

    k0 = 0
    while k0 < n_steps:
        par, m = plan.choose(block, n_steps - k0)
        fn = kernel.run_block_threaded if par > 1 else kernel.run_block
        if blocks is not None:
            fn = blocks.run_block_threaded if par > 1 else blocks.run_block
        times = (k0 + 0.5 * np.arange(2 * m + 1)) * dt
        ref, d, x_all = exo_arrays(times)
        if k0 == 0 and background:  # before any noise is drawn: the numpy run must see the same stream
            dispatcher, sig = compiled_as(fn, block_args(k0, m, ref, d, empty_noise, times, par, x_all))
            # a filtered numpy run costs ≈ 3× an unfiltered one (docs/performance.md, bench_safety.py)
            slow = 1.0 if blocks is None else 3.0
            if (not kernel.is_ready(dispatcher, sig)
                    and slow * numpy_seconds(n_steps, batch * n, noise is not None, use_delay) < COMPILE_SECONDS):
                state = warmup.spawn(loop, x0, dt, noise, delay, key=repr(sig))
                if state:
                    kernel.announce_background(state)
                    return None
        delta = np.ascontiguousarray(noise.block(k0, m)) if noise is not None else empty_noise
        args = block_args(k0, m, ref, d, delta, times, par, x_all)
        timed = True
        if fn not in checked:  # once per variant and run
            checked.add(fn)
            dispatcher, sig = compiled_as(fn, args)
            timed = kernel.is_loaded(dispatcher, sig)  # else this call loads or compiles it: not a measurement
            if not announced and not kernel.is_ready(dispatcher, sig):
                announced = kernel.announce_compiling()
        t0 = _time.perf_counter()
        fpenv.guarded(fn, *args)  # a kernel raising inside its flush leaves this thread unflushed
        # a filtered block: the kernel's own seconds (apply's calls cost the same on any thread count)
        seconds = _time.perf_counter() - t0 if blocks is None else blocks.kernel_seconds
        plan.record(par, m, seconds, timed=timed)
        used[par] = used.get(par, 0) + m
        if status[0] == kernel.DIVERGED:  # at a recorded step (the kernel checks those): its values say what
            idx = int(status[1]) // record_every
            raise (_divergence(status[1] * dt, [state_rec[idx], rec_out[idx]], divergence_bound)
                   or _diverged(status[1] * dt, f"non-finite values or a magnitude > {divergence_bound:g}"))
        if status[0] == kernel.DELAY_TOO_FAR:
            raise ValueError(TOO_FAR)
        bar.update(m)
        k0 += m
    t_end = np.array([n_steps * dt])
    ref, d, x_all = exo_arrays(t_end)
    last = np.ascontiguousarray(noise.block(n_steps, 1)) if noise is not None else empty_noise
    rec = np.empty((batch, n, (17 if ad is None else 19) + (0 if blocks is None else 4)))
    fpenv.guarded(
        (kernel if blocks is None else blocks).final_outputs, X, dt, n_steps, ref, d, pred, K, BtP, rho, layer,
        platoon, lim[0], lim[1], lim[2], sat.active, float(loop.v_min), last, noise is not None, tau_arrays(t_end), use_delay, dmask, dbuf, dcount, dsize, dinit,
        nbuf, rec, *policy(x_all))
    if int(rec[..., 16].astype(np.int64).max()) & 16:
        raise ValueError(TOO_FAR)
    state_rec[-1] = X
    rec_out[-1, ..., :12] = rec[..., 4:16]
    if ad is not None:
        rec_out[-1, ..., 12:14] = rec[..., 17:19]
    if blocks is not None:  # u_nominal, u_correction
        rec_out[-1, ..., n_base:] = rec[..., blocks.base:blocks.base + 4]
    failure = _divergence(n_steps * dt, [X, rec_out[-1]], divergence_bound)
    if failure is not None:
        raise failure
    wall = _time.perf_counter() - start
    slices = {"e": slice(0, 4), "u": slice(4, 6), "u_fb": slice(6, 8), "u_robust": slice(8, 10), "inputs": slice(10, 12),
              "theta_hat": slice(12, 13), "w_norm": slice(13, 14), "u_nominal": slice(n_base, n_base + 2),
              "u_correction": slice(n_base + 2, n_base + 4)}
    outputs = {name: rec_out[..., slices[name]] for name in names}
    count_names = ["u_max", "a_max", "omega_max"] + (["outside_layer"] if platoon else [])
    count_dict = {name: counts[f] for f, name in enumerate(count_names)}
    first_set, last_set = {}, {}
    if blocks is not None:  # the filter's masks, dated (as the numpy engine dates them)
        for f, name in enumerate(FILTER_MASKS):
            count_dict[name] = blocks.counts[f]
            first_set[name], last_set[name] = blocks.first[f], blocks.last[f]
    return Trajectory(
        time=np.arange(n_rec) * (record_every * dt), state=state_rec, outputs=outputs, counts=count_dict,
        variation={"u": variation} if platoon else {}, dt=dt, n_steps=n_steps, record_every=record_every,
        first_set=first_set, last_set=last_set,
        wall_time=wall,
        engine="numba",
        threads=dict(sorted(used.items())),
    )
