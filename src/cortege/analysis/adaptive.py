"""What a run with an adaptive robust gain did (:class:`cortege.control.AdaptiveGain`, the thesis's
Section 5.2 future work): the estimate Θ̂ᵢ at the end and at its largest, its drift, the σ-law
bound and whether Θ̂ᵢ reached the gain Theorem 3.1's fixed law asks for.

The drift is the slope (per second) of the least-squares line through Θ̂ᵢ(t) over the last
``tail`` (20 %) of the run: law "thesis" (dΘ̂/dt = γₐ‖w‖) keeps a positive slope under measurement
noise, ≈ γₐ·mean‖w‖; law "sigma" (dΘ̂/dt = γₐ(‖w‖ − σΘ̂)) levels off, slope ≈ 0.

The σ-law bound is Θ̂(t) ≤ max(Θ̂(0), sup‖w‖/σ) (Ioannou & Sun, *Robust Adaptive Control*, 1996,
§8.4), ‖w‖ = ‖BᵀPẽ‖ the run's output ``w_norm`` (the noise is not recorded, so it cannot be
rebuilt from e).  Its sup is taken over the recorded samples: a lower estimate of the true sup
when the run records less often than every step, so a bound reported as broken by a sparse
record may be the sampling.  With ``theta_max`` (the projection) the bound is capped by Θ_max,
and law "thesis" is bounded by Θ_max only; the projection acts on the rate, so one integration
step can carry Θ̂ past Θ_max by up to that step's increment (≤ γₐ·sup‖w‖·dt), and the check allows
the largest recorded increment of Θ̂ on top of Θ_max.

Theorem 3.1's fixed law needs ρᵢ ≥ sup‖u_{i−1}‖ (the predecessor's input); ``covers_predecessor``
says whether Θ̂ᵢ(end) ≥ the predecessor's largest measured ‖u‖.
"""

from __future__ import annotations

import math

import numpy as np

from ..control import AdaptiveGain

#: Relative slack of the bound check (round-off of the integration).
BOUND_RTOL = 1e-9


def _cube(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 4 and a.shape[-1] == 1:  # an output (time, batch, robot, 1)
        a = a[..., 0]
    if a.ndim != 3:
        raise ValueError(f"`{name}` must have shape (time, batch, robot) as in the run dataset; got {a.shape}.")
    return a


def tail_slope(values: np.ndarray, time: np.ndarray, tail: float = 0.2) -> np.ndarray:
    """Slope (per second) of the least-squares line through ``values`` (time first) over the
    samples with t ≥ t₀ + (1 − tail)(t_end − t₀); shape ``values.shape[1:]``."""
    t = np.asarray(time, dtype=float)
    last = t >= t[0] + (1.0 - tail) * (t[-1] - t[0])
    if np.count_nonzero(last) < 2:
        raise ValueError(f"the last {tail:.0%} of the run holds fewer than 2 recorded samples; record more often "
                         "(simulation.record_interval) or run longer.")
    tt = t[last] - np.mean(t[last])
    y = values[last]
    y = y - np.mean(y, axis=0)
    return np.tensordot(tt, y, axes=(0, 0)) / float(np.dot(tt, tt))


def adaptive_summary(theta_hat, time, u_norm, gain: AdaptiveGain, w_norm=None, *, tail: float = 0.2) -> dict:
    """The adaptive gain's behaviour in a run, per robot (the leader's entries None).

    theta_hat, u_norm, w_norm : shape (time, batch, robot) (or the outputs' (…, 1)), Θ̂ᵢ, the
    applied ‖u‖ and ‖w‖ = ‖BᵀPẽ‖; ``w_norm`` is needed for the σ-law bound only (None: the
    bound is not checked).  time : shape (time,) [s].

    Per robot, the batch reduced to its worst member: ``theta_end`` the largest Θ̂ᵢ(end),
    ``theta_peak`` the largest Θ̂ᵢ(t), ``drift`` the largest late slope [per s], ``bound`` the
    largest member bound and ``bounded`` whether every member stays below its own bound
    (relative slack :data:`BOUND_RTOL`), ``predecessor_u_max`` the largest ‖u_{i−1}‖, and
    ``covers_predecessor`` whether every member has Θ̂ᵢ(end) ≥ its predecessor's max ‖u‖.
    Returns a plain dict (lists per robot) ready for JSON.
    """
    if not isinstance(gain, AdaptiveGain):
        raise ValueError(f"`gain` must be a cortege.control.AdaptiveGain; got {gain!r}.")
    if not 0.0 < tail <= 1.0:
        raise ValueError(f"`tail` must be a fraction in (0, 1]; got {tail!r}.")
    th = _cube(theta_hat, "theta_hat")
    un = _cube(u_norm, "u_norm")
    t = np.asarray(time, dtype=float)
    if t.shape != (th.shape[0],) or un.shape != th.shape:
        raise ValueError(f"`time` must have shape ({th.shape[0]},) and `u_norm` the shape of `theta_hat` "
                         f"{th.shape}; got {t.shape} and {un.shape}.")
    wn = None if w_norm is None else _cube(w_norm, "w_norm")
    if wn is not None and wn.shape != th.shape:
        raise ValueError(f"`w_norm` must have the shape of `theta_hat` {th.shape}; got {wn.shape}.")
    n = th.shape[2]
    drift = tail_slope(th, t, tail)  # (batch, robot)
    peak = np.max(th, axis=0)
    notes = []

    bound = None  # (batch, robot) or None
    kind = None
    if gain.law == "sigma":
        if wn is None:
            notes.append("the σ-law bound max(Θ̂(0), sup‖w‖/σ) needs w_norm (the run's output); not checked")
        else:
            bound = np.maximum(th[0], np.max(wn, axis=0) / gain.sigma)
            kind = "sigma: max(theta_hat(0), sup ||w|| / sigma)"
    if gain.theta_max is not None:
        bound = np.full(peak.shape, gain.theta_max) if bound is None else np.minimum(bound, gain.theta_max)
        kind = "projection: theta_max" if kind is None else kind + ", capped by theta_max"
    slack = 0.0
    if gain.theta_max is not None and th.shape[0] > 1:  # the last step into Θ_max may overshoot it
        slack = np.maximum(np.max(np.diff(th, axis=0), axis=0), 0.0)
    bounded = None if bound is None else peak <= bound * (1.0 + BOUND_RTOL) + slack

    pred_max = np.max(un, axis=0)  # (batch, robot): each robot's largest ‖u‖
    covers = th[-1][:, 1:] >= pred_max[:, :-1]  # follower i against robot i − 1

    def per_robot(values, reduce):
        return [None] + [reduce(values[:, i]) for i in range(1, n)]

    fmax = lambda v: float(np.max(v))  # noqa: E731
    out = {
        "law": gain.law,
        "gain": gain.to_dict(),
        "tail_fraction": float(tail),
        "tail_start": float(t[0] + (1.0 - tail) * (t[-1] - t[0])),
        "batch_reduction": "worst member: largest theta_end, theta_peak, drift, bound, predecessor_u_max; "
                           "bounded and covers_predecessor hold for every member",
        "theta_end": per_robot(th[-1], fmax),
        "theta_peak": per_robot(peak, fmax),
        "drift": per_robot(drift, fmax),
        "drift_units": "theta_hat per second (least-squares slope over the tail)",
        "bound_kind": kind,
        "bound": None if bound is None else per_robot(bound, fmax),
        "bounded": None if bounded is None else per_robot(bounded, lambda v: bool(np.all(v))),
        "predecessor_u_max": [None] + [float(np.max(pred_max[:, i - 1])) for i in range(1, n)],
        "covers_predecessor": [None] + [bool(np.all(covers[:, i - 1])) for i in range(1, n)],
        "notes": notes,
    }
    for key in ("theta_end", "theta_peak", "drift", "bound", "predecessor_u_max"):
        vals = out[key] or []
        if any(v is not None and not math.isfinite(v) for v in vals):
            raise ValueError(f"`{key}` is not finite; the run's arrays hold non-finite values.")
    return out
