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

from .. import plots
from ..analysis import verdict as V
from ..analysis.comparison import error_from_level, feedback_gain_bound, lyapunov_comparison, noise_terms
from ..design import TrackingCertificate, TrackingSpec, certify_gain, design_tracking
from ..design.noise import BSearch, NoiseCertificate, NoiseSpec, certify_noise_gain, design_noise, search_b
from ..results import noise_metrics, summary_header, to_dataset, tracking_metrics, write_run_files
from ..scenario import DesignSpec, Scenario
from ..simulate import TrackingLoop, Trajectory, simulate


def noise_certificate_for(design: DesignSpec, noise) -> tuple[NoiseCertificate, BSearch | None]:
    """Theorem 2.3: synthesise (or certify the given K) for the noise model's bounds.

    One b when the section gives ``b``; otherwise the line search over ``b_range``.
    """
    spec = NoiseSpec(design.alpha, design.b or 1.0, noise.delta_p, noise.delta_v, design.target)
    K = design.gain_matrix()
    common = {"solver": design.solver, "margin": design.margin}
    if design.search_range is None:
        if K is not None:
            return certify_noise_gain(K, spec, **common), None
        return design_noise(spec, formulation=design.formulation, eps0=design.eps0, weights=design.weights,
                            **common), None
    search = search_b(spec, b_range=design.search_range, formulation=design.formulation, K=K, eps0=design.eps0,
                      weights=design.weights, **common)
    return search.best, search


def certificates_for(design: DesignSpec, noise=None) -> tuple[TrackingCertificate, NoiseCertificate | None,
                                                               BSearch | None]:
    """Every certificate a design section asks for: the tracking certificate the laws use and,
    for Theorem 2.3, the noise certificate (whose P is the tracking one's) and its b search."""
    if design.theorem == "2.3":
        if noise is None:
            raise ValueError("theorem 2.3 needs the noise model; add a [noise] section")
        ncert, search = noise_certificate_for(design, noise)
        return ncert.tracking(), ncert, search
    return certificate_for(design), None, None


def certificate_for(design: DesignSpec, noise=None) -> TrackingCertificate:
    """Synthesise K (no ``gain`` in the design section) or certify the given one.

    For Theorem 2.3 (needs ``noise``) this is the Theorem 2.1 certificate the noise
    design implies; use :func:`certificates_for` for the noise bound itself.
    """
    if design.theorem == "2.3":
        return certificates_for(design, noise)[0]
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
        noise=scenario.noise_stream(),
        engine=sim.engine,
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
    noise_certificate: NoiseCertificate | None = None
    b_search: BSearch | None = None
    monte_carlo: dict | None = None
    verdict: V.Verdict | None = None

    def envelope(self) -> np.ndarray | None:
        """Theorem 2.1's bound on ‖e(t)‖ for the nominal robot 1, shape (T,), or None
        (also None with measurement noise, where Theorem 2.1's bound does not apply)."""
        if not self.certificate.certified or self.scenario.noise is not None:
            return None
        e0 = np.stack([self.dataset[n].values[0, 0, 0] for n in ("ex", "ey", "evx", "evy")])
        return self.certificate.error_envelope(e0, self.dataset["time"].values)

    def summary(self) -> dict:
        s = self.scenario
        return {
            **summary_header(s),
            "verdict": self.verdict.to_dict(),
            "certificate": self.certificate.to_dict(),
            "guaranteed": self.certificate.guarantees(),
            "bound_check": self.bound_check,
            "measured": self.metrics,
            "simulation": {
                "dt": s.simulation.dt,
                "t_final": s.simulation.t_final,
                "steps": self.trajectory.n_steps,
                "engine": self.trajectory.engine,
                "batch": self.trajectory.batch,
                "robots": self.trajectory.n_robots,
                "initial_state_nominal": self.trajectory.state[0, 0].tolist(),
                "v_min": s.simulation.v_min,
            },
            "timings_s": self.timings,
            **({"noise": self.noise_summary()} if self.scenario.noise is not None else {}),
        }

    def noise_summary(self) -> dict:
        model = self.scenario.noise.build()
        return {
            "model": model.to_dict(),
            "hold_steps": self.scenario.noise_hold_steps,
            "seed": self.scenario.noise_seed,
            "certificate": None if self.noise_certificate is None else self.noise_certificate.to_dict(),
            "b_search": None if self.b_search is None else self.b_search.to_dict(),
            "monte_carlo": self.monte_carlo,
        }


def run_any(scenario: Scenario):
    """Run a single-robot tracking scenario, a platoon ([followers]) or a delayed platoon ([delay])."""
    if scenario.delay is not None:
        from .delayed import run_delayed

        return run_delayed(scenario)
    if scenario.followers is not None:
        from .platoon import run_platoon

        return run_platoon(scenario)
    return run_scenario(scenario)


def write_any(result, out: str | Path, figures: bool = True) -> list[Path]:
    if isinstance(result, RunResult):
        return write_run(result, out, figures)
    from .delayed import DelayRunResult, write_delay_run

    if isinstance(result, DelayRunResult):
        return write_delay_run(result, out, figures)
    from .platoon import write_platoon_run

    return write_platoon_run(result, out, figures)


def tracking_checks(ds: xr.Dataset, scenario: Scenario, cert: TrackingCertificate, run: list[str],
                    noise=None, ncert: NoiseCertificate | None = None) -> tuple[dict, list]:
    """Measured against certified for a tracking run, per robot and batch member.

    Without noise: Theorem 2.1's envelope and, for Theorem 2.2, ‖Ke‖ < η where e₀ᵀPe₀ < 1.
    With noise: the comparison bound of :mod:`cortege.analysis.comparison` with the noise terms of (K, P)
    (route 4 when Theorem 2.3 certifies K), and the feedback bound ‖KP^{−1/2}‖√(sup W) + sup‖Kδ‖;
    (Theorem 2.3's Monte Carlo against (2.33) is :func:`cortege.results.noise_metrics`.)
    run : the run-wide reasons no bound applies (:func:`cortege.analysis.verdict.run_reasons`).
    Returns ``(bound_check table, rows)``.
    """
    t = ds["time"].values
    e = ds["e_norm"].values  # (T, batch, robot)
    e0 = np.stack([ds[n].isel(time=0).values for n in ("ex", "ey", "evx", "evy")], axis=-1)  # (batch, robot, 4)
    scale = V.formation_scale(None, scenario.design.mu1)
    if not cert.certified:
        return {"applicable": False, "reason": "the gain is not certified; there is no bound to check"}, []
    rows = []
    V0 = cert.lyapunov_level(e0)  # (batch, robot)
    fb = ds["u_fb_norm"].values
    if noise is None:
        env = cert.error_envelope(e0, t)  # (T, batch, robot)
        name = "‖e(t)‖ within Theorem 2.1's envelope"
        fb_bound, fb_why = cert.spec.eta, ([] if np.all(V0 < 1.0) else [
            f"the initial error is outside Theorem 2.2's admitted set (e₀ᵀPe₀ = {float(V0.max()):.3g} ≥ 1)"])
    else:
        b = ncert.spec.b if ncert is not None and ncert.certified else None
        terms = noise_terms(cert.K, cert.P, noise, b)
        W = lyapunov_comparison(t, V0.ravel(), cert.spec.alpha, cert.P, noise=terms).reshape(t.shape + V0.shape)
        env = error_from_level(W, cert.P)[0]
        name = "‖e(t)‖ within the comparison envelope with noise terms"
        fb_bound = feedback_gain_bound(cert.K, cert.P) * np.sqrt(W) + terms.input  # (T, batch, robot)
        fb_why = []
    window = t >= t[-1] * (1.0 - scenario.simulation.steady_state_fraction)
    table = {"applicable": not run, "robots": []}
    for r in range(e.shape[2]):
        steady = float(env[window, :, r].max())
        row = V.check(name, r + 1, e[..., r], env[..., r], reasons=run, scale=scale, shown=steady, unit=" m")
        rows.append(row)
        entry = {"robot": r + 1, "max_error_to_envelope_ratio": row.comparison.ratio,
                 "envelope_respected": row.comparison.holds, "envelope_status": row.status}
        if cert.theorem == "2.2":
            fbb = fb_bound if np.ndim(fb_bound) == 0 else fb_bound[..., r]
            frow = V.check("‖Ke(t)‖ within Theorem 2.2's η" if noise is None else
                           "‖Kẽ(t)‖ within the certified feedback bound", r + 1, fb[..., r], fbb,
                           reasons=run + fb_why, unit=" m/s²")
            rows.append(frow)
            entry.update({"max_feedback_norm": frow.comparison.measured_max, "feedback_bound": frow.comparison.bound_max,
                          "feedback_bound_respected": frow.comparison.holds, "feedback_bound_status": frow.status,
                          "initial_lyapunov_level_max": float(V0[:, r].max()),
                          "initial_error_admitted": bool(np.all(V0[:, r] < 1.0))})
        table["robots"].append(entry)
    # the first robot's row, flat, as before
    table.update({k: v for k, v in table["robots"][0].items() if k != "robot"})
    return table, rows


def run_scenario(scenario: Scenario, certificate: TrackingCertificate | None = None) -> RunResult:
    """Design (or take ``certificate``), simulate and measure one single-robot scenario."""
    if scenario.followers is not None:
        raise ValueError(f"{scenario.name} is a platoon scenario; use cortege.runs.platoon.run_platoon")
    t0 = time.perf_counter()
    noise = scenario.noise.build() if scenario.noise is not None else None
    if certificate is not None:
        cert, ncert, search = certificate, None, None
    else:
        cert, ncert, search = certificates_for(scenario.design, noise)
    t1 = time.perf_counter()
    traj = simulate_scenario(scenario, cert.K)
    t2 = time.perf_counter()
    ref_pos, _, _ = scenario.build_reference().evaluate(traj.time)
    ds = to_dataset(traj, ref_pos, attrs={"scenario": scenario.name, "thesis": scenario.thesis})
    fraction = scenario.simulation.steady_state_fraction
    metrics = tracking_metrics(ds, fraction)
    reasons = V.run_reasons(traj, scenario.simulation.v_min, ds["v"].values)
    check, rows = tracking_checks(ds, scenario, cert, reasons, noise, ncert)
    mc = None
    if ncert is not None:
        mc, mc_rows = noise_metrics(ds, ncert, noise, fraction, reasons=reasons)
        rows += mc_rows
    verdict = V.Verdict.build(certificate_checks(cert, ncert), rows, reasons, scenario.advisories())
    t3 = time.perf_counter()
    timings = {"design": t1 - t0, "lmi_solve": cert.solve_time, "simulate": t2 - t1, "analyse": t3 - t2}
    return RunResult(scenario, cert, traj, ds, metrics, check, timings, ncert, search, mc, verdict)


def certificate_checks(cert: TrackingCertificate, ncert: NoiseCertificate | None = None) -> list:
    """The certificates a tracking run relies on: its theorem's, and Theorem 2.3's noise bound."""
    out = [V.certificate_check(f"Theorem {cert.theorem}", cert)]
    if ncert is not None:
        out.append(V.certificate_check("Theorem 2.3 noise bound", ncert))
    return out


FIGURES = {
    "x_tracking": "x-axis tracking",
    "y_tracking": "y-axis tracking",
    "velocity_error": "velocity error",
    "path": "path in the plane",
    "u_norm": "input norm",
    "error_envelope": "error vs certified bound",
}


def write_figures(result: RunResult, out: Path, prefix: str = "", label: str = "",
                  only: tuple[str, ...] | None = None) -> dict[str, Path]:
    """Draw and write the run's figures (``only``: just these names)."""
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
    if result.scenario.noise is not None:
        figs["position_error"] = plots.position_error(ds, f"{tag}position error")
    if result.noise_certificate is not None:
        figs["noise_monte_carlo"] = plots.noise_monte_carlo(
            ds, result.noise_certificate, result.scenario.noise.build(),
            f"{tag}‖e_p(t)‖ of {ds.sizes['batch']} noise realisations against the bound",
        )
    saved = {}
    for name, fig in figs.items():
        if only is None or name in only:
            saved[name] = plots.save_figure(fig, out / f"{prefix}{name}.png")
        else:
            plots.close(fig)
    return saved


def write_run(result: RunResult, out: str | Path, figures: bool = True) -> list[Path]:
    """Write ``summary.json``, ``run.nc`` and the figures into ``out``, each atomically."""
    return write_run_files(out, result.dataset, result.summary(), (lambda d: write_figures(result, d)) if figures else None)
