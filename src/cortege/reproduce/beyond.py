"""Beyond the thesis: platoons that do not amplify disturbances (spacing policies).

A column follows a leader whose reference runs faster than the column starts (a speed change at
t = 0): the leader's transient travels down the chain.  The thesis's law (constant spacing,
predecessor only) amplifies it from link to link; the constant time headway, CACC and
leader-predecessor policies (:mod:`cortege.spacing`) do not, as their certificates
(:func:`cortege.analysis.spacing.certify_string`) say.  A 10⁴-robot column shows it at scale.
"""

from __future__ import annotations

import copy
import math
import re
from pathlib import Path

import numpy as np

from .. import plots
from ..analysis.spacing import certify_string
from ..errors import SimulationDiverged
from ..scenario import parse_scenario
from ..simulator import PlatoonLoop, simulate
from ..spacing import SpacingPolicy
from .report import Comparison, ExampleReport, fmt

#: One gain for every policy (k_p = 4, k_d = 4.5: overdamped, as leader-predecessor needs).
GAIN = [-4.0, -4.5]
#: Horizon of the column runs [s].
HORIZON = 60.0
#: A state component beyond this (positions reach 10⁴ m along a 10⁴-robot column) is divergence.
DIVERGED = 1e6
#: The policies compared, as scenario tables.
POLICIES = {
    "constant (thesis)": {"policy": "constant"},
    "headway h = 0.3 s": {"policy": "headway", "headway": 0.3},
    "cacc h = 0.5 s, θ = 0.1 s": {"policy": "cacc", "headway": 0.5, "comm_delay": 0.1},
    "leader-predecessor C1 = 0.5": {"policy": "leader-predecessor", "c1": 0.5},
}


def column(n: int, spacing: dict, *, t_final: float = 60.0, record: float = 0.1) -> dict:
    """The scenario: n robots 1 m apart at 0.5 m/s, the leader's reference at 1 m/s along x."""
    return {
        "name": f"column-{n}-{spacing['policy']}",
        "description": "leader speed change 0.5 → 1 m/s at t = 0; followers keep their spacing policy",
        "reference": {"kind": "ramp", "velocity": [1.0, 0.0]},
        "robots": [{"x": 0.0, "y": 0.0, "theta": 0.0, "v": 0.5}],
        "design": {"theorem": "2.1", "alpha": 0.2, "gain": GAIN},
        "followers": {"theorem": "3.1", "alpha": 0.2, "gain": GAIN, "robust_term": False, "count": n - 1,
                      "spacing": copy.deepcopy(spacing)},
        "formation": {"start": {"shape": "column", "spacing": 1.0}},
        "simulation": {"dt": 0.02, "t_final": t_final, "record_interval": record},
    }


def simulate_column(n: int, spacing: dict, t_final: float, record: float = 0.1, divergence_bound: float = 1e6):
    """The column of :func:`column` simulated (both engines agree; the default one runs): the
    trajectory.  No certification: along 10²–10⁴ links the certified ρ of the thesis's chain
    overflows (its design refuses the chain), and each policy's certificate is one link's
    (:func:`cortege.analysis.spacing.certify_string`)."""
    sc = parse_scenario(column(n, spacing, t_final=t_final, record=record), "beyond")
    K = np.stack([np.array([[GAIN[0], 0, GAIN[1], 0], [0, GAIN[0], 0, GAIN[1]]])] * n)
    loop = PlatoonLoop(reference=sc.build_reference(), offsets=sc.build_offsets(), K=K, BtP=np.zeros((n, 2, 4)),
                       rho=np.zeros(n), layer=np.ones(n), v_min=sc.simulation.v_min,
                       spacing=sc.followers.spacing.build())
    return simulate(loop, sc.initial_states(), dt=sc.simulation.dt, t_final=t_final, record_interval=record,
                    divergence_bound=divergence_bound)


def chain_peaks(trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Per robot: the largest ‖eⁱ(t)‖ and the largest ‖uⁱ(t) − uⁱ(∞)‖ (batch member 0)."""
    e = np.linalg.norm(trajectory.outputs["e"][:, 0], axis=-1)  # (T, n)
    u = trajectory.outputs["u"][:, 0]  # (T, n, 2)
    return e.max(axis=0), np.linalg.norm(u - u[-1], axis=-1).max(axis=0)


#: A follower whose peak ‖e‖ stays below this [m] has not been reached by the transient (yet).
REACHED = 1e-4


def link_growth(peaks: np.ndarray, first: int = 2) -> tuple[float, float]:
    """(largest, geometric-mean) ratio of consecutive followers' peaks from robot ``first + 1`` on,
    over the robots the transient has reached (peak ≥ :data:`REACHED`)."""
    p = np.asarray(peaks[first:], dtype=float)
    reached = int(np.argmax(p < REACHED)) if np.any(p < REACHED) else p.size
    p = p[:max(reached, 2)]
    ratios = p[1:] / np.maximum(p[:-1], 1e-300)
    return float(ratios.max()), float(np.exp(np.log(np.maximum(ratios, 1e-300)).mean()))


def large_column(n: int, spacing: dict, t_final: float) -> tuple[bool, float, float]:
    """(stayed bounded, the time it diverged or the horizon, the largest ‖e‖) of an n-robot column."""
    try:
        traj = simulate_column(n, spacing, t_final, record=1.0, divergence_bound=DIVERGED)
    except SimulationDiverged as exc:
        when = re.search(r"diverged at t = ([0-9.eE+-]+) s", str(exc))
        return False, float(when.group(1)) if when else math.nan, math.inf
    return True, t_final, float(np.linalg.norm(traj.outputs["e"][:, 0], axis=-1).max())


def example_string(out: Path, n: int = 100, n_large: int = 10_000, large_horizon: float = 40.0) -> ExampleReport:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows, e_series, u_series = [], {}, {}
    notes = (f"Every column: robots 1 m apart at 0.5 m/s, the leader's reference at 1 m/s from t = 0; one gain "
             f"K = ({GAIN[0]:g}, {GAIN[1]:g}) for every policy, no robust term; RK4 at dt = 0.02 s.",
             "The certified numbers are one link's (cortege.analysis.spacing.certify_string); the simulated "
             "growth is the ratio of consecutive followers' peak ‖eⁱ‖ in the nonlinear column, robots 3 on.")
    for label, spacing in POLICIES.items():
        cert = certify_string(SpacingPolicy(**spacing), GAIN)
        horizon, diverged = HORIZON, ""
        try:
            traj = simulate_column(n, spacing, t_final=horizon)
        except SimulationDiverged as exc:  # the thesis's column: measured up to shortly before
            when = float(re.search(r"diverged at t = ([0-9.eE+-]+) s", str(exc)).group(1))
            horizon, diverged = round(0.8 * when, 1), f"; diverged at t = {fmt(when)} s, measured over {fmt(round(0.8 * when, 1))} s"
            traj = simulate_column(n, spacing, t_final=horizon)
        e_peak, u_peak = chain_peaks(traj)
        e_series[label], u_series[label] = e_peak, u_peak
        stable = cert.string_stable
        if u_peak[2:].max() < REACHED:
            growth = "no transient reaches the followers (each replicates the leader's acceleration exactly)"
        else:
            worst, mean = link_growth(u_peak)
            growth = f"simulated growth of the peak ‖Δuⁱ‖ per link: largest {fmt(worst)}, geometric mean {fmt(mean)}"
        rows.append(Comparison(
            f"{n}-robot column, {label}: amplification down the column",
            "constant spacing: not studied" if spacing["policy"] == "constant" else "not in the thesis",
            f"certified peak gain {fmt(cert.peak_gain)} (‖g‖₁ {fmt(cert.impulse_l1)}; {cert.transfer}); {growth}; "
            f"peak ‖e‖ of robot 3 {fmt(e_peak[2])} m, of the last robot {fmt(e_peak[-1])} m{diverged}",
            "beyond",
            ("string stable: the transient does not grow down the column" if stable else
             "not string stable (Seiler, Pant & Hedrick 2004): the transient grows from link to link"),
        ))
    figs = {
        "peak ‖eⁱ‖ along the column, per spacing policy": plots.save_figure(
            plots.chain_peaks(e_series, "peak ‖eⁱ(t)‖ along the column after the leader's speed change",
                              "peak ‖eⁱ‖ [m]"), out / "column_error_peaks.png").name,
        "peak ‖uⁱ − u∞‖ along the column, per spacing policy": plots.save_figure(
            plots.chain_peaks(u_series, "peak ‖uⁱ(t) − uⁱ(∞)‖ along the column", "peak ‖Δuⁱ‖ [m/s²]"),
            out / "column_input_peaks.png").name,
    }
    for label in ("constant (thesis)", "headway h = 0.3 s"):
        bounded, when, worst = large_column(n_large, POLICIES[label], t_final=large_horizon)
        rows.append(Comparison(
            f"{n_large}-robot column, {label}",
            "not in the thesis",
            (f"bounded over {fmt(when)} s (largest ‖e‖ {fmt(worst)} m)" if bounded else
             f"diverged (a state component beyond {DIVERGED:g}) at t = {fmt(when)} s"),
            "beyond",
            "the same gain; only the spacing policy differs",
        ))
    return ExampleReport("string", "Beyond the thesis: string-stable spacing policies", tuple(rows), figs,
                         notes, verdict="")
