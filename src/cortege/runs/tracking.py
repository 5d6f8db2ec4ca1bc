"""A tracking run (Chapter 2): scenario → certificate → simulation → dataset → checks → files.

Design and simulation stay separate: :func:`certificate_for` only solves LMIs,
:func:`simulate_scenario` only integrates, and :meth:`TrackingRunResult.write` only writes.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from .. import plots
from ..analysis import verdict as V
from ..analysis.checks import ENVELOPE_2_1, ETA_2_2, LEMMA_2_1, STEADY_2_33, NoiseCheck, TrackingChecks, noise_check, tracking_checks
from ..analysis.metrics import tracking_metrics
from ..analysis.checks import restarted_envelope_rows, separation_rows
from ..analysis.safety import SafetyReport, safety_alarms, intervention_reason
from ..design import TrackingCertificate, TrackingSpec, certify_gain, design_tracking
from ..design.noise import BSearch, NoiseCertificate, NoiseSpec, certify_noise_gain, design_noise, search_b
from ..io import summary_header
from ..scenario import DesignSpec, Scenario
from ..simulator import TrackingLoop, Trajectory
from .protocol import RunKind, RunResult, run_dataset, safety_report_for, simulate_loop, sweep_point_by_running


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


def loop_for(scenario: Scenario, K: np.ndarray) -> TrackingLoop:
    """The tracking loop of ``scenario`` with gain K: its (shared or per-robot) reference, limits
    and, with [safety], a new safety filter."""
    return TrackingLoop(scenario.build_reference(), K, v_min=scenario.simulation.v_min,
                        saturation=scenario.saturation.build(), safety=scenario.build_safety())


def simulate_scenario(scenario: Scenario, K: np.ndarray) -> Trajectory:
    return simulate_loop(scenario, loop_for(scenario, K))


@dataclass(frozen=True)
class TrackingRunResult(RunResult):
    """A single-robot (or independent robots') tracking run; see :class:`cortege.runs.protocol.RunResult`."""

    scenario: Scenario
    certificate: TrackingCertificate
    trajectory: Trajectory = field(repr=False)
    dataset: xr.Dataset = field(repr=False)
    metrics: dict
    checks: TrackingChecks
    timings: dict
    noise_certificate: NoiseCertificate | None = None
    b_search: BSearch | None = None
    monte_carlo: NoiseCheck | None = None
    verdict: V.Verdict | None = None
    safety: SafetyReport | None = None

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
            "bound_check": self.checks.to_dict(),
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
            **({"safety": self.safety.to_dict()} if self.safety is not None else {}),
        }

    def noise_summary(self) -> dict:
        model = self.scenario.noise.build()
        return {
            "model": model.to_dict(),
            "hold_steps": self.scenario.noise_hold_steps,
            "seed": self.scenario.noise_seed,
            "certificate": None if self.noise_certificate is None else self.noise_certificate.to_dict(),
            "b_search": None if self.b_search is None else self.b_search.to_dict(),
            "monte_carlo": None if self.monte_carlo is None else self.monte_carlo.to_dict(),
        }

    def figure_makers(self, label: str = "") -> dict:
        ds = self.dataset
        tag = f"{label}: " if label else ""
        makers = {
            "x_tracking": lambda: plots.axis_tracking(ds, "x", f"{tag}tracking along x"),
            "y_tracking": lambda: plots.axis_tracking(ds, "y", f"{tag}tracking along y"),
            "velocity_error": lambda: plots.velocity_error(ds, f"{tag}velocity error"),
            "path": lambda: plots.planar_path(ds, f"{tag}path in the plane"),
            "u_norm": lambda: plots.input_norm(ds, self.certificate.spec.eta if self.drawn_bounds(ETA_2_2)[0] else None,
                                               f"{tag}control input norm", bounded=self.certificate.theorem == "2.2"),
            "error_envelope": lambda: plots.error_envelope(
                ds, self.envelope() if self.drawn_bounds(ENVELOPE_2_1)[0] else None,
                f"{tag}‖e(t)‖ against the certified bound"),
        }
        if self.scenario.noise is not None:
            makers["position_error"] = lambda: plots.position_error(ds, f"{tag}position error")
        if self.noise_certificate is not None:
            makers["noise_monte_carlo"] = lambda: plots.noise_monte_carlo(
                ds, self.noise_certificate, self.scenario.noise.build(),
                f"{tag}‖e_p(t)‖ of {ds.sizes['batch']} noise realisations against the bound",
                steady=bool(self.drawn_bounds(STEADY_2_33.format("x"), STEADY_2_33.format("vx"))[0]),
                envelope=bool(self.drawn_bounds(LEMMA_2_1)[0]))
        return makers

    def detail_lines(self) -> list[str]:
        m = self.metrics
        lines = [self.certificate.summary_line(),
                 f"max ‖u‖ = {max(m['max_u_norm']):.4g}, max ‖Ke‖ = {max(m['max_feedback_norm']):.4g}, "
                 f"final ‖e‖ = {max(m['final_error_norm']):.3g}, steady-state ‖e_p‖ = "
                 f"{max(m['steady_state_position_error']):.3g}"]
        if self.noise_certificate is not None:
            lines.append(self.noise_certificate.summary_line())
            mc = self.monte_carlo
            if mc.steady is not None:
                d = mc.steady_state_error
                lines.append(f"steady-state ‖e_p‖ over {d['runs']} noise realisations: max {d['max']:.4g}, "
                             f"q99 {d['quantiles']['q99']:.4g}, median {d['quantiles']['q50']:.4g} — bound "
                             f"{mc.bound:.4g}: {mc.status} (max/bound = {mc.ratio_max_to_bound:.3g})")
        return lines

    def scalars(self) -> dict[str, float]:
        out = {"bound": math.nan, **self._verdict_scalars()}
        if self.monte_carlo is not None and self.monte_carlo.bound is not None:
            out["bound"] = float(self.monte_carlo.bound)
        return out


def run_scenario(scenario: Scenario, certificate: TrackingCertificate | None = None) -> TrackingRunResult:
    """Design (or take ``certificate``), simulate and measure one single-robot scenario."""
    if scenario.followers is not None:
        raise ValueError(f"{scenario.name} is a platoon scenario; use cortege.run (or cortege.runs.platoon.run_platoon)")
    t0 = time.perf_counter()
    noise = scenario.noise.build() if scenario.noise is not None else None
    if certificate is not None:
        cert, ncert, search = certificate, None, None
    else:
        cert, ncert, search = certificates_for(scenario.design, noise)
    t1 = time.perf_counter()
    loop = loop_for(scenario, cert.K)
    traj = simulate_loop(scenario, loop)
    t2 = time.perf_counter()
    ds = run_dataset(scenario, traj)
    safety = safety_report_for(scenario, loop, traj, ds)
    fraction = scenario.simulation.steady_state_fraction
    metrics = tracking_metrics(ds, fraction)
    reasons = V.run_reasons(traj, scenario.simulation.v_min, ds["v"].values)
    checks = tracking_checks(ds, scenario, cert, reasons, noise, ncert)
    rows = checks.rows
    if safety is not None:  # the filter's own guarantee
        rows += separation_rows(safety, traj, loop.safety, scenario.safety.radius)
    if safety is not None and safety.intervened and noise is None:  # each robot's bound from its last intervention
        filt = intervention_reason(traj)
        rows += restarted_envelope_rows(ds, cert, safety, scenario.simulation.v_min,
                                        [r for r in reasons if r != filt and not r.startswith("speed fell")])
    mc = None
    if ncert is not None:
        mc = noise_check(ds, ncert, noise, fraction, reasons=reasons)
        rows += mc.rows
    verdict = V.Verdict.build(certificate_checks(cert, ncert), rows, reasons, scenario.advisories(),
                              safety_alarms(safety))
    t3 = time.perf_counter()
    timings = {"design": t1 - t0, "lmi_solve": cert.solve_time, "simulate": t2 - t1, "analyse": t3 - t2}
    return TrackingRunResult(scenario, cert, traj, ds, metrics, checks, timings, ncert, search, mc, verdict, safety)


def certificate_checks(cert: TrackingCertificate, ncert: NoiseCertificate | None = None) -> list:
    """The certificates a tracking run relies on: its theorem's, and Theorem 2.3's noise bound."""
    out = [V.certificate_check(f"Theorem {cert.theorem}", cert)]
    if ncert is not None:
        out.append(V.certificate_check("Theorem 2.3 noise bound", ncert))
    return out


def certify(scenario: Scenario) -> list:
    """The certificates a tracking run of ``scenario`` relies on, without simulating it."""
    return control(scenario)[1]


def control(scenario: Scenario):
    """The loop with the gain :func:`run_scenario` designs, and its certificates, without simulating."""
    cert, ncert, _ = certificates_for(scenario.design, scenario.noise.build() if scenario.noise is not None else None)
    return loop_for(scenario, cert.K), certificate_checks(cert, ncert)


def loop_of(result: TrackingRunResult):
    """The loop ``result``'s run simulated, from its designed gain."""
    return loop_for(result.scenario, result.certificate.K)


#: Robots tracking a reference by (2.7) (Theorems 2.1–2.3).
KIND = RunKind("tracking", run_scenario, certify, sweep_point_by_running(certify, run_scenario), control, loop_of)
