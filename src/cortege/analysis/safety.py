"""What a safety filter did in a run: separation, clearance, interventions, deadlocks, cost.

:func:`safety_report` reads the run's dataset (positions at the recorded samples), the
trajectory's per-step counters (``filter_active``, ``filter_infeasible``, ``safe_stop``, dated by
their first and last step) and the filter's own counters, and returns one
:class:`SafetyReport` — the ``safety`` section of summary.json and the source of the verdict's
safety reason (:func:`intervention_reason`), so console, summary and sweeps say the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: the share of the run at its end over which a deadlocked robot moved less than Dₛ/2 while its
#: filter still acted
DEADLOCK_WINDOW = 0.1


def nearest_gaps(x: np.ndarray, y: np.ndarray, radius: float) -> np.ndarray:
    """Each robot's distance to its nearest other robot minus Dₛ, at each sample: shape of x
    (time, batch, robot); +inf for a lone robot.  Through scipy's cKDTree per sample (cost
    ∝ robots·log robots per sample, not robots²)."""
    from scipy.spatial import cKDTree

    T, B, n = x.shape
    out = np.full((T, B, n), math.inf)
    if n < 2:
        return out
    for t in range(T):
        for b in range(B):
            p = np.column_stack((x[t, b], y[t, b]))
            d, _ = cKDTree(p).query(p, k=2)
            out[t, b] = d[:, 1] - radius
    return out


def _goal_error(ds) -> np.ndarray:
    """‖e_p‖ per (time, batch, robot): the tracking or formation error each law measures."""
    return np.hypot(ds["ex"].values, ds["ey"].values)


@dataclass(frozen=True)
class RobotInterventions:
    """One robot's filter activity (at step resolution, worst batch member)."""

    robot: int
    steps: int
    first_s: float | None
    last_s: float | None
    bounds_apply_from_s: float | None  # None: the filter (on it or, in a platoon, ahead of it) acted to the end

    def to_dict(self) -> dict:
        return {"robot": self.robot, "intervention_steps": self.steps, "first_s": self.first_s,
                "last_s": self.last_s, "bounds_apply_from_s": self.bounds_apply_from_s}


@dataclass(frozen=True)
class SafetyReport:
    """The safety metrics of one run (issue 13's list), per run over every batch member.

    min_separation     : min over samples, batch and pairs of ‖pᵢ − pⱼ‖ − Dₛ [m] (≥ 0: no pair
                         closer than Dₛ at any recorded sample);
    min_clearance      : min obstacle clearance (robot disc to obstacle) [m], None without obstacles;
    infeasible_steps   : robot-steps on which the robot's filter problem had no feasible u;
    safe_stops         : robot-steps given the safe stop;
    intervention_rate  : share of robot-steps with ‖u − û‖ > ε;
    step_time_p50/p99  : the filter's wall time per simulation step (its four RK4-stage calls) [s];
    deadlocks          : robots (numbers) stopped away from their goals with the filter still acting;
    error_rms, error_final : RMS over the run and worst final ‖e_p‖ (tracking or formation error);
    without_filter     : the same run without the filter (min_separation, error_rms, error_final), or None.
    """

    radius: float
    mode: str
    cutoff: float
    min_separation: float
    min_clearance: float | None
    infeasible_steps: int
    safe_stops: int
    intervention_rate: float
    step_time_p50: float
    step_time_p99: float
    deadlocks: tuple[int, ...]
    error_rms: float
    error_final: float
    robots: tuple[RobotInterventions, ...]
    filter_counters: dict
    without_filter: dict | None = None
    recorded_every_step: bool = True

    @property
    def intervened(self) -> bool:
        return any(r.steps for r in self.robots)

    def to_dict(self) -> dict:
        return {
            "radius": self.radius, "mode": self.mode, "cutoff": self.cutoff,
            "min_separation_m": _finite(self.min_separation), "min_obstacle_clearance_m": self.min_clearance,
            "collision_free": bool(self.min_separation >= 0 and (self.min_clearance is None or self.min_clearance >= 0)),
            "infeasible_steps": self.infeasible_steps, "safe_stops": self.safe_stops,
            "intervention_rate": self.intervention_rate,
            "filter_time_per_step_s": {"p50": self.step_time_p50, "p99": self.step_time_p99},
            "deadlocks": list(self.deadlocks),
            "error": {"rms_position_error": self.error_rms, "final_position_error": self.error_final},
            "without_filter": None if self.without_filter is None else
            {k: v for k, v in self.without_filter.items() if k != "gap_series"},
            "separation_checked_every_step": self.recorded_every_step,
            "robots": [r.to_dict() for r in self.robots],
            "filter_counters": self.filter_counters,
        }


def _finite(x: float | None) -> float | None:
    """JSON has no infinity: a separation with no pair (a lone robot) is None."""
    return None if x is None or not math.isfinite(x) else float(x)


def _separation(ds, radius: float, obstacles) -> tuple[np.ndarray, float | None]:
    """The closest pair's distance minus Dₛ at each recorded sample (worst batch member), shape
    (time,), and the smallest obstacle clearance (None without obstacles)."""
    x, y = ds["x"].values, ds["y"].values
    series = nearest_gaps(x, y, radius).min(axis=(1, 2))
    clear = None
    if obstacles:
        from ..safety import clearance

        clear = float(np.min(clearance(np.stack((x, y), axis=-1), tuple(obstacles), radius / 2)))
    return series, clear


def error_summary(ds) -> tuple[float, float]:
    """(RMS over time, batch and robots, worst final) of ‖e_p‖."""
    ep = _goal_error(ds)
    return float(np.sqrt(np.mean(ep * ep))), float(np.max(ep[-1]))


def comparison(ds, radius: float, obstacles) -> dict:
    """The metrics of a run without the filter, for the report's with/without columns (at its
    recorded samples: every step unless ``every_step`` says otherwise), and its closest-pair
    series (``gap_series``, per recorded sample) for the separation figure."""
    series, clear = _separation(ds, radius, obstacles)
    gap = float(series.min())
    rms, final = error_summary(ds)
    return {"min_separation_m": _finite(gap), "min_obstacle_clearance_m": clear,
            "collision_free": bool(gap >= 0 and (clear is None or clear >= 0)),
            "rms_position_error": rms, "final_position_error": final,
            "every_step": int(ds.attrs.get("record_every", 1)) == 1,
            "gap_series": [_finite(x) for x in series]}


def _per_step(values, n_steps: int, shift: float) -> float:
    """The smallest of a filter's per-call values at the simulator's stage-1 calls (four RK4 calls
    a step, then one for the final sample: calls 0, 4, …, 4n), shifted from the filter's radius
    to Dₛ; +inf when the filter was not called that way (another integrator)."""
    v = np.asarray(values, dtype=float)
    if v.size != 4 * n_steps + 1:
        return math.inf
    return float(np.min(v[::4])) + shift


def safety_report(ds, trajectory, safety_filter, without=None, radius: float | None = None,
                  chained: bool = False) -> SafetyReport:
    """The :class:`SafetyReport` of a run with ``safety_filter`` (its counters as the run left
    them); ``without``: the dataset of the same run without the filter, or None; ``radius``: the
    Dₛ separation is measured against (default the filter's own, which may include a margin);
    ``chained``: a platoon, where a follower's error dynamics carry its predecessors' inputs, so
    its bounds apply only after the last intervention on it *or on any robot ahead of it*.

    The separation is the smaller of the recorded samples' and the filter's own at every step
    (its evaluation at the start of each step, over the pairs within its cutoff)."""
    f = safety_filter
    radius = float(f.radius if radius is None else radius)
    counts, last, first = trajectory.counts, trajectory.last_set, trajectory.first_set
    dt, n_steps = trajectory.dt, trajectory.n_steps
    steps = max(1, n_steps)
    active = counts["filter_active"]
    series, clear = _separation(ds, radius, f.obstacles)
    gap = float(series.min())
    stats = f.stats
    shift = float(f.radius) - radius  # the filter measures against Dₛ + margin
    gap = min(gap, _per_step(stats.call_gaps, n_steps, shift))
    if clear is not None:
        clear = min(clear, _per_step(stats.call_clearances, n_steps, shift / 2))
    robots = []
    ahead = -1  # the latest last-intervention step of the robots ahead (platoons)
    for r in range(active.shape[1]):
        lo, hi = first["filter_active"][:, r], last["filter_active"][:, r]
        ever = hi >= 0
        own = int(hi.max()) if ever.any() else -1
        ahead = max(ahead, own) if chained else own
        first_s = round(float(lo[ever].min()) * dt, 12) if ever.any() else None
        last_s = round(own * dt, 12) if own >= 0 else None
        # the law's hypotheses hold again from the step after the last intervention (u = û from then on);
        # None when that is the end of the run
        start = ahead + 1
        apply_from = None if start >= n_steps else round(start * dt, 12)
        robots.append(RobotInterventions(r + 1, int(active[:, r].max()), first_s, last_s, apply_from))
    wall = np.asarray(stats.wall_times, dtype=float)
    per_step = wall[: 4 * (wall.size // 4)].reshape(-1, 4).sum(axis=1) if wall.size >= 4 else wall
    p50, p99 = (float(np.percentile(per_step, q)) if per_step.size else math.nan for q in (50, 99))
    deadlocks = find_deadlocks(ds, last["filter_active"], n_steps, radius)
    rms, final = error_summary(ds)
    counters = stats.to_dict()
    for name in ("wall_times", "call_gaps", "call_clearances"):
        counters.pop(name, None)
    return SafetyReport(
        radius=radius, mode=f.mode, cutoff=float(f.effective_cutoff), min_separation=gap, min_clearance=clear,
        infeasible_steps=int(counts["filter_infeasible"].sum()), safe_stops=int(counts["safe_stop"].sum()),
        intervention_rate=float(active.sum()) / (steps * active.size), step_time_p50=p50, step_time_p99=p99,
        deadlocks=deadlocks, error_rms=rms, error_final=final, robots=tuple(robots), filter_counters=counters,
        without_filter=None if without is None else comparison(without, radius, f.obstacles),
        recorded_every_step=trajectory.record_every == 1 or math.isfinite(_per_step(stats.call_gaps, n_steps, 0.0)))


def find_deadlocks(ds, last_active: np.ndarray, n_steps: int, radius: float) -> tuple[int, ...]:
    """Robots (numbers) stuck away from their goals: at the end farther than Dₛ/2 from where their
    law wants them (‖e_p‖), having moved less than Dₛ/2 over the final :data:`DEADLOCK_WINDOW` of
    the run, with the filter still acting in that window (any batch member)."""
    t = ds["time"].values
    k0 = int(np.searchsorted(t, t[-1] - DEADLOCK_WINDOW * (t[-1] - t[0])))
    x, y = ds["x"].values, ds["y"].values
    moved = np.hypot(x[-1] - x[k0], y[-1] - y[k0])  # (batch, robot)
    far = _goal_error(ds)[-1] > radius / 2
    late = last_active >= (1 - DEADLOCK_WINDOW) * n_steps
    stuck = far & (moved < radius / 2) & late
    return tuple(int(r) + 1 for r in np.flatnonzero(stuck.any(axis=0)))


def intervention_reason(trajectory) -> str:
    """The verdict's reason when a safety filter changed u (empty when none did or there is no
    filter): the theorems assume the designed law, so no bound applies while it intervenes."""
    active = trajectory.counts.get("filter_active")
    if active is None or int(active.sum()) == 0:
        return ""
    share = float(active.sum()) / (max(1, trajectory.n_steps) * active.size)
    worst = int(active.max(axis=0).argmax())
    last = trajectory.last_set.get("filter_active")
    when = f", last at t = {float(last.max()) * trajectory.dt:g} s" if last is not None else ""
    return (f"the safety filter changed u on {100 * share:.3g} % of robot-steps (robot {worst + 1} most){when}; the "
            "theorems assume the designed law, so their bounds apply only from each robot's last intervention on "
            "(summary.safety.robots[].bounds_apply_from_s)")



def safety_alarms(report: SafetyReport | None) -> list[str]:
    """What the verdict's headline must say whatever the certificates do: a collision (a pair
    closer than Dₛ, a robot's disc on an obstacle) and robots deadlocked away from their goals."""
    if report is None:
        return []
    out = []
    if report.min_separation < 0:
        out.append(f"COLLISION: two robots came {-report.min_separation:.3g} m inside Dₛ = {report.radius:g} m")
    if report.min_clearance is not None and report.min_clearance < 0:
        out.append(f"COLLISION: a robot's disc overlapped an obstacle by {-report.min_clearance:.3g} m")
    if report.deadlocks:
        who = ", ".join(str(k) for k in report.deadlocks[:8]) + (" …" if len(report.deadlocks) > 8 else "")
        out.append(f"DEADLOCK: {len(report.deadlocks)} robot(s) stuck away from their goals with the filter acting "
                   f"(robots {who})")
    return out
