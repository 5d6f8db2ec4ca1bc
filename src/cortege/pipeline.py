"""One run, end to end: scenario → certificate → simulation → dataset → metrics → files.

Design and simulation stay separate: :func:`certificate_for` only solves LMIs,
:func:`simulate_scenario` only integrates, and :func:`write_run` only writes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from . import __version__, plots
from .design import TrackingCertificate, TrackingSpec, certify_gain, design_tracking
from .results import envelope_check, to_dataset, tracking_metrics, write_dataset, write_json
from .scenario import DesignSpec, Scenario
from .simulate import TrackingLoop, Trajectory, simulate


def certificate_for(design: DesignSpec) -> TrackingCertificate:
    """Synthesise K (no ``gain`` in the design section) or certify the given one."""
    spec = TrackingSpec(design.alpha, design.eta, design.mu1, design.mu2)
    K = design.gain_matrix()
    if K is None:
        return design_tracking(spec, solver=design.solver, margin=design.margin)
    return certify_gain(K, spec, solver=design.solver, margin=design.margin)


def simulate_scenario(scenario: Scenario, K: np.ndarray) -> Trajectory:
    sim = scenario.simulation
    loop = TrackingLoop(scenario.build_reference(), K, v_min=sim.v_min, saturation=scenario.saturation.build())
    return simulate(
        loop,
        scenario.initial_states(),
        dt=sim.dt,
        t_final=sim.t_final,
        record_interval=sim.record_interval,
        divergence_bound=sim.divergence_bound,
    )


@dataclass(frozen=True)
class RunResult:
    scenario: Scenario
    certificate: TrackingCertificate
    trajectory: Trajectory = field(repr=False)
    dataset: xr.Dataset = field(repr=False)
    metrics: dict
    bound_check: dict
    timings: dict

    def envelope(self) -> np.ndarray | None:
        """Theorem 2.1's bound on ‖e(t)‖ for the nominal robot 1, shape (T,), or None."""
        if not self.certificate.certified:
            return None
        e0 = np.stack([self.dataset[n].values[0, 0, 0] for n in ("ex", "ey", "evx", "evy")])
        return self.certificate.error_envelope(e0, self.dataset["time"].values)

    def summary(self) -> dict:
        s = self.scenario
        return {
            "cortege_version": __version__,
            "scenario": s.name,
            "thesis": s.thesis,
            "description": s.description,
            "certificate": self.certificate.to_dict(),
            "guaranteed": self.certificate.guarantees(),
            "bound_check": self.bound_check,
            "measured": self.metrics,
            "simulation": {
                "dt": s.simulation.dt,
                "t_final": s.simulation.t_final,
                "steps": self.trajectory.n_steps,
                "batch": self.trajectory.batch,
                "robots": self.trajectory.n_robots,
                "initial_state_nominal": self.trajectory.state[0, 0].tolist(),
                "v_min": s.simulation.v_min,
            },
            "timings_s": self.timings,
        }


def run_any(scenario: Scenario):
    """Run a single-robot tracking scenario or a platoon scenario ([followers] present)."""
    if scenario.followers is not None:
        from .platoon_run import run_platoon

        return run_platoon(scenario)
    return run_scenario(scenario)


def write_any(result, out: str | Path, figures: bool = True) -> list[Path]:
    if isinstance(result, RunResult):
        return write_run(result, out, figures)
    from .platoon_run import write_platoon_run

    return write_platoon_run(result, out, figures)


def run_scenario(scenario: Scenario, certificate: TrackingCertificate | None = None) -> RunResult:
    """Design (or take ``certificate``), simulate and measure one single-robot scenario."""
    if scenario.followers is not None:
        raise ValueError(f"{scenario.name} is a platoon scenario; use cortege.platoon_run.run_platoon")
    t0 = time.perf_counter()
    cert = certificate if certificate is not None else certificate_for(scenario.design)
    t1 = time.perf_counter()
    traj = simulate_scenario(scenario, cert.K)
    t2 = time.perf_counter()
    ref_pos, _, _ = scenario.build_reference().evaluate(traj.time)
    ds = to_dataset(traj, ref_pos, attrs={"scenario": scenario.name, "thesis": scenario.thesis})
    metrics = tracking_metrics(ds, scenario.simulation.steady_state_fraction)
    check = envelope_check(ds, cert)
    t3 = time.perf_counter()
    timings = {"design": t1 - t0, "lmi_solve": cert.solve_time, "simulate": t2 - t1, "analyse": t3 - t2}
    return RunResult(scenario, cert, traj, ds, metrics, check, timings)


FIGURES = {
    "x_tracking": "x-axis tracking",
    "y_tracking": "y-axis tracking",
    "velocity_error": "velocity error",
    "path": "path in the plane",
    "u_norm": "input norm",
    "error_envelope": "error vs certified bound",
}


def write_figures(result: RunResult, out: Path, prefix: str = "", label: str = "") -> dict[str, Path]:
    ds = result.dataset
    eta = result.certificate.spec.eta
    tag = f"{label}: " if label else ""
    figs = {
        "x_tracking": plots.axis_tracking(ds, "x", f"{tag}tracking along x"),
        "y_tracking": plots.axis_tracking(ds, "y", f"{tag}tracking along y"),
        "velocity_error": plots.velocity_error(ds, f"{tag}velocity error"),
        "path": plots.planar_path(ds, f"{tag}path in the plane"),
        "u_norm": plots.input_norm(ds, eta, f"{tag}control input norm"),
        "error_envelope": plots.error_envelope(ds, result.envelope(), f"{tag}‖e(t)‖ against the certified bound"),
    }
    return {name: plots.save_figure(fig, out / f"{prefix}{name}.png") for name, fig in figs.items()}


def write_run(result: RunResult, out: str | Path, figures: bool = True) -> list[Path]:
    """Write ``summary.json``, ``run.nc`` and the figures into ``out``, each atomically."""
    out = Path(out)
    written = [write_dataset(out / "run.nc", result.dataset)]
    if figures:
        written += list(write_figures(result, out).values())
    written.append(write_json(out / "summary.json", result.summary()))
    return written
