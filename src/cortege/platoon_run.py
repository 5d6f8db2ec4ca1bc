"""A platoon run (Chapter 3): design the chain, simulate it, check every bound, diagnose
string stability.

Kept apart from :mod:`cortege.pipeline` (single-robot tracking) so that each reads top
to bottom; both share the certificate construction and the writers.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from . import plots
from .design import TrackingCertificate
from .design.platoon import PlatoonDesign, design_platoon
from .errors import SimulationDiverged
from .formation import ConstantOffsets, column
from .model import A, B, planar_velocity
from .references import Harmonic, Ramp, Sum
from .bounds import error_from_level, noise_terms
from .results import distribution, summary_header, to_dataset, tracking_metrics, write_run_files
from .scenario import Scenario
from .simulate import PlatoonLoop, Trajectory, simulate
from .string_stability import acceleration_gain, effective_gain, peak_gain

#: RK4's stability interval on the negative real axis: dt·λ must stay below it.
RK4_REAL_STABILITY = 2.785
#: Absolute allowance [m/s²] for round-off when a guaranteed bound is (nearly) zero, e.g. a
#: leader that starts exactly on its reference.
ROUND_OFF = 1e-9


def initial_errors(scenario: Scenario, x0: np.ndarray) -> np.ndarray:
    """e(0) of every robot for the nominal initial state x0 (robot, 4); shape (robot, 4)."""
    ref_pos, ref_vel, _ = scenario.build_reference().evaluate(0.0)
    d0 = scenario.build_offsets().evaluate(0.0)[0]
    vel = planar_velocity(x0)
    lead = np.concatenate((x0[:1, :2] - ref_pos, vel[:1] - ref_vel), axis=-1)
    foll = np.concatenate((x0[1:, :2] - x0[:-1, :2] - d0, vel[1:] - vel[:-1]), axis=-1)
    return np.vstack((lead, foll))


def design_for(scenario: Scenario, leader: TrackingCertificate, follower: TrackingCertificate,
               noise: list | None = None) -> PlatoonDesign:
    """Chain one follower certificate (shared by every follower) behind the leader.

    noise : per robot :class:`cortege.bounds.NoiseTerms` under measurement noise, or None.
    """
    x0 = scenario.initial_states()[0]
    sim = scenario.simulation
    t = np.arange(sim.n_records) * (sim.record_interval or sim.dt)
    layer, gain = scenario.followers.layer
    acc = scenario.build_reference().acceleration_bound()
    if acc is None:
        raise ValueError("the leader's reference has no known acceleration bound; ρ cannot be computed")
    return design_platoon(
        leader,
        [follower] * (scenario.n_robots - 1),
        reference_acceleration=acc,
        initial_errors=initial_errors(scenario, x0),
        offsets=scenario.build_offsets(),
        time=t,
        layer=layer,
        layer_gain=gain,
        rule=scenario.followers.rule,
        noise=noise,
    )


def loop_for(scenario: Scenario, design: PlatoonDesign, reference=None, offsets=None) -> PlatoonLoop:
    return PlatoonLoop(
        reference=reference or scenario.build_reference(),
        offsets=offsets or scenario.build_offsets(),
        K=design.K,
        BtP=design.BtP,
        rho=design.rho,
        layer=design.layer,
        v_min=scenario.simulation.v_min,
        saturation=scenario.saturation.build(),
    )


def layer_stiffness(design: PlatoonDesign, dt: float) -> np.ndarray:
    """``dt·λ_max(A + BK − (ρ/ϑ)BBᵀP)`` per robot in magnitude: RK4 resolves the boundary
    layer when this stays below 2.785; above it the fixed-step run chatters numerically."""
    out = []
    for lk in design.links:
        K_eff = effective_gain(lk.certificate.K, B.T @ lk.certificate.P, lk.rho, lk.layer if lk.layer > 0 else 1.0)
        out.append(dt * float(np.max(np.abs(np.linalg.eigvals(A + B @ K_eff)))))
    return np.array(out)


# --------------------------------------------------------------------------- checks
def bound_checks(ds: xr.Dataset, design: PlatoonDesign, trajectory: Trajectory) -> dict:
    """Measured against guaranteed, robot by robot."""
    env_e, env_p = design.envelopes()  # (T, n)
    e = ds["e_norm"].values  # (T, batch, n)
    ep = np.hypot(ds["ex"], ds["ey"]).values
    floor = 1e-12
    ratio_e = np.max(np.where(e > floor, e / np.maximum(env_e[:, None, :], floor), 0.0), axis=(0, 1))
    ratio_p = np.max(np.where(ep > floor, ep / np.maximum(env_p[:, None, :], floor), 0.0), axis=(0, 1))
    max_u = ds["u_norm"].max(("time", "batch")).values
    steps = trajectory.n_steps * trajectory.batch
    outside = trajectory.counts.get("outside_layer")
    robots = []
    for i, lk in enumerate(design.links):
        robots.append(
            {
                "robot": lk.robot,
                "rho": lk.rho,
                "guaranteed_max_u_norm": lk.input_bound,
                "thesis_bound_eta_plus_rho": lk.thesis_input_bound,
                "measured_max_u_norm": float(max_u[i]),
                "input_bound_respected": bool(max_u[i] <= lk.input_bound * (1 + 1e-9) + ROUND_OFF),
                "max_error_to_envelope_ratio": float(ratio_e[i]),
                "max_position_error_to_envelope_ratio": float(ratio_p[i]),
                "envelope_respected": bool(ratio_e[i] <= 1.0 + 1e-9),
                "fraction_of_steps_outside_layer": None if i == 0 or outside is None else float(outside[:, i].sum() / steps),
                "u_total_variation_per_s": float(trajectory.variation["u"][:, i].max() / (trajectory.n_steps * trajectory.dt)),
            }
        )
    return {
        "robots": robots,
        "all_input_bounds_respected": all(r["input_bound_respected"] for r in robots),
        "all_envelopes_respected": all(r["envelope_respected"] for r in robots),
        "min_speed": float(ds["v"].min()),
        "saturation_active": any(int(c.sum()) > 0 for k, c in trajectory.counts.items() if k != "outside_layer"),
    }


# --------------------------------------------------------------------------- string stability
def string_stability(scenario: Scenario, leader: TrackingCertificate, follower: TrackingCertificate,
                     design: PlatoonDesign) -> dict:
    """Frequency-domain peak per follower and, if asked, the simulated amplification."""
    lk = design.links[1]
    BtP = B.T @ follower.P
    own = peak_gain(effective_gain(follower.K, BtP, lk.rho, lk.layer or 1.0))
    bare = peak_gain(follower.K)
    # The followers share (K, P); a peak depends only on the ratio ρ/ϑ, so it is computed once
    # per distinct ratio (to 12 digits) — once in all (follower 2's) for a layer_gain chain.
    def ratio_of(link):
        return float(f"{link.rho / (link.layer or 1.0):.12g}")

    peaks = {ratio_of(lk): own.peak}
    per_follower = []
    for k in design.links[1:]:
        ratio = ratio_of(k)
        if ratio not in peaks:
            peaks[ratio] = peak_gain(effective_gain(follower.K, BtP, k.rho, k.layer or 1.0)).peak
        per_follower.append(peaks[ratio])
    result = {
        "analysis": {
            **own.to_dict(),
            "model": "follower 2 inside its boundary layer: u = (K − (ρ/ϑ)BᵀP)e",
            "without_robust_term": bare.to_dict(),
            "per_follower_peak": per_follower,
        }
    }
    verdict = "string stable" if own.string_stable else f"STRING UNSTABLE: disturbances can grow by up to {own.peak:.4g}× per follower"
    result["verdict"] = verdict
    if scenario.string_stability is not None:
        result["simulation"] = simulated_amplification(scenario, leader, follower, own, lk.rho, lk.layer)
    return result


def simulated_amplification(scenario: Scenario, leader: TrackingCertificate, follower: TrackingCertificate,
                            analysis, rho: float, layer: float) -> dict:
    """Leader disturbance ``A sin(ωt)`` along its direction of motion; amplitude of ‖uⁱ‖ at
    each follower over the last half of the run, relative to follower 2.

    The chain is homogeneous: every follower uses follower 2's (K, P, ρ, ϑ), so each is
    the linear system the analysis studies and the linear prediction is ``|G(jω)|^(n−2)``.
    (Along a real chain ρ grows — see the platoon design — which the main run reports.)
    One chain of ``max(robots)`` robots serves every n: with predecessor following a robot
    only sees the robots ahead of it, so follower n of a longer chain behaves as the last
    robot of a chain of n.
    """
    spec = scenario.string_stability
    n = max(spec.robots)
    omega = analysis.frequency if spec.frequency == "peak" else float(spec.frequency)
    if omega <= 0:
        return {"skipped": "the peak is at ω = 0 (DC); give string_stability.frequency"}
    _, v0, _ = scenario.build_reference().evaluate(0.0)
    speed = float(np.hypot(*v0)) or 0.5
    heading = math.atan2(v0[1], v0[0]) if np.hypot(*v0) > 0 else 0.0
    direction = np.array([math.cos(heading), math.sin(heading)])
    wobble = Harmonic(spec.amplitude * direction, (omega, omega), phase=(-math.pi / 2, -math.pi / 2))  # A sin ωt
    reference = Sum((Ramp(speed * direction), wobble))
    spacing = float(np.linalg.norm(scenario.build_offsets().final()[0])) or 1.0
    offsets = ConstantOffsets(np.diff(column(n, spacing, heading), axis=0))
    dt = spec.dt or scenario.simulation.dt
    period = 2 * math.pi / omega
    record = dt * max(1, int(round(period / 40 / dt)))
    t_final = math.ceil(spec.periods * period / record) * record
    positions = np.vstack((np.zeros(2), np.cumsum(offsets.offsets, axis=0)))
    x0 = np.column_stack((positions, np.full(n, heading), np.full(n, speed)))[None]
    BtP = B.T @ follower.P
    layer = layer if layer > 0 else 1.0
    loop = PlatoonLoop(
        reference=reference, offsets=offsets,
        K=np.stack([leader.K] + [follower.K] * (n - 1)),
        BtP=np.stack([np.zeros((2, 4))] + [BtP] * (n - 1)),
        rho=np.array([0.0] + [rho] * (n - 1)), layer=np.array([1.0] + [layer] * (n - 1)),
        v_min=scenario.simulation.v_min, saturation=scenario.saturation.build(),
    )
    K_eff = effective_gain(follower.K, BtP, rho, layer)
    stiffness = dt * float(np.max(np.abs(np.linalg.eigvals(A + B @ K_eff))))
    gain = float(acceleration_gain(K_eff, np.array(omega)))
    start = time.perf_counter()
    try:
        traj = simulate(loop, x0, dt=dt, t_final=t_final, record_interval=record,
                        divergence_bound=scenario.simulation.divergence_bound, engine=scenario.simulation.engine)
    except SimulationDiverged as exc:
        return {"robots": n, "frequency_rad_s": omega, "diverged": True, "message": str(exc)}
    u = np.linalg.norm(traj.outputs["u"][:, 0], axis=-1)  # (T, n)
    amp = u[traj.time >= traj.time[-1] / 2].max(axis=0)
    rows = [{"n": m, "simulated_amplification": float(amp[m - 1] / amp[1]), "linear_prediction": gain ** (m - 2)}
            for m in sorted(spec.robots)]
    # The linear model holds while the simulated growth follows it (within 25 %).
    ratio = amp[1:] / amp[1] / gain ** np.arange(n - 1)
    off = np.flatnonzero(np.abs(ratio - 1.0) > 0.25)
    linear_until = int(off[0] + 1) if off.size else n  # robot number of the last follower that still agrees
    return {
        "robots": n,
        "chain": "homogeneous: every follower uses follower 2's K, P, ρ and ϑ",
        "disturbance": f"leader reference + {spec.amplitude:g}·sin({omega:.4g} t) along its heading",
        "frequency_rad_s": omega,
        "gain_at_frequency": gain,
        "t_final": t_final,
        "diverged": False,
        "amplitude_follower_2": float(amp[1]),
        "amplification": rows,
        "linear_regime_until_robot": linear_until,
        "per_robot_amplitude": amp.tolist(),
        "boundary_layer_resolved_by_rk4": bool(stiffness < RK4_REAL_STABILITY),
        "max_dt_times_fastest_mode": stiffness,
        "wall_time_s": time.perf_counter() - start,
    }


# --------------------------------------------------------------------------- noise
def platoon_noise_metrics(ds: xr.Dataset, design: PlatoonDesign, steady_state_fraction: float,
                          claimed: float | None) -> dict:
    """Per robot: the steady-state ‖e_p‖ of every noise realisation against the certified bounds.

    ``certified_bound`` is the largest ‖e_p‖ bound of the design's envelope over the
    steady-state window (rigorous at every sample), ``ultimate_bound`` its limit for
    t → ∞; ``claimed`` is the bound the thesis's Remark 3.3 states for every follower
    ((2.33) of the follower's certificate), which omits the robust term's noise terms.
    """
    t = ds["time"].values
    window = t >= t[-1] * (1.0 - steady_state_fraction)
    _, env_p = design.envelopes()
    ep = np.hypot(ds["ex"].values, ds["ey"].values)  # (T, batch, n)
    steady = ep[window].max(axis=0)  # (batch, n)
    robots = []
    for i, lk in enumerate(design.links):
        bound = float(env_p[window, i].max())
        _, ult = error_from_level(np.array(lk.ultimate_level), lk.certificate.P)
        dist = distribution(steady[:, i])
        row = {"robot": lk.robot, "steady_state_error": dist, "certified_bound": bound, "ultimate_bound": float(ult),
               "runs_above_certified_bound": int(np.sum(steady[:, i] > bound)),
               "ratio_max_to_certified_bound": dist["max"] / bound if bound > 0 else None}
        if i > 0 and claimed is not None:
            row["thesis_remark_3_3_bound"] = claimed
            row["runs_above_thesis_bound"] = int(np.sum(steady[:, i] > claimed))
        robots.append(row)
    return {"steady_state_window_s": [float(t[window][0]), float(t[-1])], "robots": robots,
            "all_bounds_respected": all(r["runs_above_certified_bound"] == 0 for r in robots)}


# --------------------------------------------------------------------------- the run
@dataclass(frozen=True)
class PlatoonRunResult:
    scenario: Scenario
    leader: TrackingCertificate
    follower: TrackingCertificate
    design: PlatoonDesign
    trajectory: Trajectory = field(repr=False)
    dataset: xr.Dataset = field(repr=False)
    metrics: dict
    checks: dict
    stability: dict
    timings: dict
    noise_certificates: tuple | None = None  # (leader, follower) NoiseCertificate or None each
    noise_terms: tuple | None = None  # per robot NoiseTerms
    monte_carlo: dict | None = None

    @property
    def certificate(self) -> TrackingCertificate:
        return self.leader

    def summary(self) -> dict:
        s = self.scenario
        d = self.design.to_dict()
        for r in d["robots"][1:]:
            r["theorem"] = {"2.1": "3.1", "2.2": "3.2", "2.3": "3.3"}.get(r["theorem"], r["theorem"])
        stiff = layer_stiffness(self.design, s.simulation.dt)
        return {
            **summary_header(s),
            "leader_certificate": self.leader.to_dict(),
            "follower_certificate": self.follower.to_dict(),
            "platoon": d,
            "bound_check": self.checks,
            "measured": self.metrics,
            "string_stability": self.stability,
            "boundary_layer_resolution": {
                "dt_times_fastest_mode": stiff.tolist(),
                "resolved_by_rk4": bool(np.all(stiff < RK4_REAL_STABILITY)),
                "note": "above 2.785 the fixed-step RK4 run cannot resolve the layer and chatters numerically",
            },
            "simulation": {
                "dt": s.simulation.dt,
                "t_final": s.simulation.t_final,
                "steps": self.trajectory.n_steps,
                "engine": self.trajectory.engine,
                "batch": self.trajectory.batch,
                "robots": self.trajectory.n_robots,
                "v_min": s.simulation.v_min,
            },
            "timings_s": self.timings,
            **({"noise": self.noise_summary()} if s.noise is not None else {}),
        }

    def noise_summary(self) -> dict:
        lead, foll = self.noise_certificates or (None, None)
        return {
            "model": self.scenario.noise.build().to_dict(),
            "hold_steps": self.scenario.noise_hold_steps,
            "leader_certificate": None if lead is None else lead.to_dict(),
            "follower_certificate": None if foll is None else foll.to_dict(),
            "noise_terms": [t.to_dict() for t in self.noise_terms] if self.noise_terms else None,
            "monte_carlo": self.monte_carlo,
        }


def run_platoon(scenario: Scenario) -> PlatoonRunResult:
    t0 = time.perf_counter()
    noise = scenario.noise.build() if scenario.noise is not None else None
    from .pipeline import certificates_for

    leader, n_lead, _ = certificates_for(scenario.design, noise)
    follower, n_foll, _ = certificates_for(scenario.followers.as_design(), noise)
    terms = None
    if noise is not None:
        def term(cert, ncert):
            b = ncert.spec.b if ncert is not None and ncert.certified else None
            return noise_terms(cert.K, cert.P, noise, b) if cert.certified else None

        t_lead, t_foll = term(leader, n_lead), term(follower, n_foll)
        terms = [t_lead] + [t_foll] * (scenario.n_robots - 1)
    design = design_for(scenario, leader, follower, terms)
    t1 = time.perf_counter()
    sim = scenario.simulation
    traj = simulate(loop_for(scenario, design), scenario.initial_states(), dt=sim.dt, t_final=sim.t_final,
                    record_interval=sim.record_interval, divergence_bound=sim.divergence_bound,
                    noise=scenario.noise_stream(), engine=sim.engine)
    t2 = time.perf_counter()
    ref_pos, _, _ = scenario.build_reference().evaluate(traj.time)
    ds = to_dataset(traj, ref_pos, attrs={"scenario": scenario.name, "thesis": scenario.thesis})
    d, _ = scenario.build_offsets().evaluate(traj.time)
    d = np.concatenate((np.zeros((traj.time.size, 1, 2)), d), axis=1)  # the leader has no offset
    for k, axis in enumerate("xy"):
        ds[f"d{axis}"] = (("time", "robot"), d[..., k], {"long_name": f"desired offset d_{axis} to the predecessor", "units": "m"})
    metrics = tracking_metrics(ds, sim.steady_state_fraction)
    checks = bound_checks(ds, design, traj)
    t3 = time.perf_counter()
    stability = string_stability(scenario, leader, follower, design)
    t4 = time.perf_counter()
    mc = None
    if noise is not None:
        claimed = n_foll.bound if n_foll is not None and n_foll.certified else None
        mc = platoon_noise_metrics(ds, design, sim.steady_state_fraction, claimed)
    timings = {"design": t1 - t0, "lmi_solve": leader.solve_time + follower.solve_time, "simulate": t2 - t1,
               "analyse": t3 - t2, "string_stability": t4 - t3}
    return PlatoonRunResult(scenario, leader, follower, design, traj, ds, metrics, checks, stability, timings,
                            None if noise is None else (n_lead, n_foll), None if terms is None else tuple(terms), mc)


def write_platoon_figures(result: PlatoonRunResult, out: Path, label: str = "") -> dict[str, Path]:
    ds = result.dataset
    tag = f"{label}: " if label else ""
    env_e, env_p = result.design.envelopes()
    bounds = np.array([lk.input_bound for lk in result.design.links])
    figs = {
        "relative_x": plots.relative_position(ds, "x", f"{tag}relative position along x"),
        "relative_y": plots.relative_position(ds, "y", f"{tag}relative position along y"),
        "velocity_error": plots.follower_velocity_error(ds, f"{tag}follower velocity error"),
        "formation": plots.formation_motion(ds, f"{tag}planar motion of the formation"),
        "u_norms": plots.input_norms(ds, bounds, f"{tag}‖u‖ of leader and followers against their bounds"),
        "error_bounds": plots.follower_errors(ds, env_p, f"{tag}‖e_p‖ per robot against the certified bound"),
    }
    if result.monte_carlo is not None:
        foll = result.noise_certificates[1]
        claimed = foll.bound if foll is not None and foll.certified else None
        figs["noise_monte_carlo"] = plots.platoon_noise(
            ds, env_p, claimed, f"{tag}‖e_p(t)‖ under noise against the bounds")
    sim = result.stability.get("simulation")
    if sim and not sim.get("diverged") and "per_robot_amplitude" in sim:
        figs["amplification"] = plots.amplification(np.array(sim["per_robot_amplitude"]),
                                                    result.stability["analysis"]["peak_gain"],
                                                    f"{tag}disturbance amplitude along the chain")
    return {name: plots.save_figure(fig, out / f"{name}.png") for name, fig in figs.items()}


def write_platoon_run(result: PlatoonRunResult, out: str | Path, figures: bool = True) -> list[Path]:
    return write_run_files(out, result.dataset, result.summary(),
                           (lambda d: write_platoon_figures(result, d)) if figures else None)
