"""A platoon run (Chapter 3): design the chain, simulate it, check every bound, diagnose
string stability.

Kept apart from :mod:`cortege.runs.tracking` (single-robot tracking) so that each reads top
to bottom; both share the certificate construction and the writers.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from .. import plots
from ..design import TrackingCertificate
from ..design.platoon import PlatoonDesign, design_platoon
from ..errors import SimulationDiverged
from ..signals.formation import ConstantOffsets, column
from ..model import A, B, state_from_planar
from ..signals.references import Harmonic, Ramp, Sum
from ..analysis.checks import (CHAIN_INPUT, CHAIN_POSITION, PlatoonChecks, PlatoonNoiseCheck, platoon_checks, platoon_noise_check,
                               separation_rows)
from ..analysis.comparison import noise_terms
from ..analysis.spacing import StringCertificate, string_certificate
from ..design.string import StringDesignCertificate, certify_string_gain
from ..analysis.metrics import tracking_metrics
from ..analysis.adaptive import adaptive_summary
from ..analysis.formation_view import formation_targets
from ..analysis.safety import SafetyReport, safety_alarms
from ..io import summary_header
from ..scenario import Scenario
from ..scenario.design import SINGLE_ROBOT_THEOREM
from ..simulator import PlatoonLoop, Trajectory, simulate
from ..analysis.string_stability import acceleration_gain, effective_gain, peak_gain
from ..analysis import verdict as V
from .protocol import RunKind, RunResult, run_dataset, safety_report_for, simulate_loop, sweep_point_by_running
from .tracking import certificates_for

#: Theorem of the single-robot design → the Chapter 3 theorem a follower's design is.
CHAPTER_3_THEOREM = {single: chapter3 for chapter3, single in SINGLE_ROBOT_THEOREM.items()}

#: RK4's stability interval on the negative real axis: dt·λ must stay below it.
RK4_REAL_STABILITY = 2.785


def initial_errors(scenario: Scenario, x0: np.ndarray, K: np.ndarray | None = None) -> np.ndarray:
    """e(0) of every robot as its law measures it: (2.2) for the leader, (3.4)–(3.5) for the
    followers under constant spacing, the policy's error (headway: + h·vⁱ; offsets in the
    reference's axes: − ḋⁱ(0)) otherwise; K (2, 4): the followers' gain, which leader-predecessor
    needs to build its law.

    x0 : shape (..., robot, 4), e.g. (robot, 4) or (batch, robot, 4); returns the same shape.
    """
    x0 = np.asarray(x0, dtype=float)
    offsets = scenario.build_offsets()
    spacing = scenario.followers.spacing.build()
    if spacing.policy == "constant" and not getattr(offsets, "feedforward", False):
        ref_pos, ref_vel, _ = scenario.build_reference().evaluate(0.0)
        return PlatoonLoop.errors(x0, ref_pos, ref_vel, offsets.evaluate(0.0)[0])
    n = scenario.n_robots
    gain = np.zeros((2, 4)) if K is None else np.asarray(K, dtype=float)
    loop = PlatoonLoop(reference=scenario.build_reference(), offsets=offsets, K=np.stack([gain] * n),
                       BtP=np.zeros((n, 2, 4)), rho=np.zeros(n), layer=np.ones(n), spacing=spacing)
    exo = tuple(a[0] for a in loop.exogenous(np.array([0.0])))
    return loop.error(x0, exo)


def member_initial_errors(scenario: Scenario, x0: np.ndarray, K: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The distinct initial errors of a batch and which one each member has.

    x0 : shape (batch, robot, 4).  Returns ``(e0, index)``: e0 of shape (m, robot, 4) for the m
    distinct initial states (m = 1 when only the noise differs between members) and index of
    shape (batch,), ``e0[index[b]]`` being member b's.
    """
    e0 = initial_errors(scenario, np.asarray(x0, dtype=float), K)
    unique, index = np.unique(e0.reshape(e0.shape[0], -1), axis=0, return_inverse=True)
    return unique.reshape((-1,) + e0.shape[1:]), np.asarray(index).reshape(-1)


def design_for(scenario: Scenario, leader: TrackingCertificate, follower: TrackingCertificate,
               noise: list | None = None) -> PlatoonDesign:
    """Chain one follower certificate (shared by every follower) behind the leader.

    noise : per robot :class:`cortege.analysis.comparison.NoiseTerms` under measurement noise, or None.
    """
    e0, _ = member_initial_errors(scenario, scenario.initial_states(), follower.K)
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
        initial_errors=e0,
        offsets=scenario.build_offsets(),
        time=t,
        layer=layer,
        layer_gain=gain,
        rule=scenario.followers.rule,
        noise=noise,
        robust=scenario.followers.robust_term,
    )


def loop_for(scenario: Scenario, design: PlatoonDesign, reference=None, offsets=None) -> PlatoonLoop:
    return PlatoonLoop(
        reference=reference or scenario.build_reference(),
        offsets=offsets or scenario.build_offsets(),
        K=design.K,
        BtP=design.BtP,
        rho=design.rho if design.robust else np.zeros(design.n_robots),  # robust_term = false: uⁱ = Kⁱẽⁱ
        layer=design.layer,
        v_min=scenario.simulation.v_min,
        saturation=scenario.saturation.build(),
        spacing=scenario.followers.spacing.build(),
        safety=scenario.build_safety(),
        adaptive=None if scenario.followers.robust_gain is None else scenario.followers.robust_gain.build(),
    )


def layer_stiffness(design: PlatoonDesign, dt: float) -> np.ndarray:
    """``dt·λ_max(A + BK − (ρ/ϑ)BBᵀP)`` per robot in magnitude: RK4 resolves the boundary
    layer when this stays below 2.785; above it the fixed-step run chatters numerically."""
    out = []
    for lk in design.links:
        K_eff = effective_gain(lk.certificate.K, B.T @ lk.certificate.P, lk.rho, lk.layer if lk.layer > 0 else 1.0)
        out.append(dt * float(np.max(np.abs(np.linalg.eigvals(A + B @ K_eff)))))
    return np.array(out)


# --------------------------------------------------------------------------- string stability
def string_stability(scenario: Scenario, leader: TrackingCertificate, follower: TrackingCertificate,
                     design: PlatoonDesign) -> dict:
    """Frequency-domain peak per follower of the law that runs and, if asked, the simulated
    amplification.  With the robust term the model is follower 2 inside its boundary layer,
    u = (K − (ρ/ϑ)BᵀP)e; without it (``robust_term = false``) it is u = Ke.  Under a spacing policy
    other than constant it is that policy's certificate (:func:`cortege.analysis.spacing.string_certificate`)."""
    policy = scenario.followers.spacing.build()
    if policy.policy != "constant":
        return policy_string_stability(scenario, string_certificate(policy, follower.K))
    lk = design.links[1]
    BtP = B.T @ follower.P
    bare = peak_gain(follower.K)
    if not design.robust:
        own, per_follower = bare, [bare.peak] * (design.n_robots - 1)
        model = "follower 2 without the robust term (robust_term = false): u = Ke"
    else:
        own = peak_gain(effective_gain(follower.K, BtP, lk.rho, lk.layer or 1.0))
        model = "follower 2 inside its boundary layer: u = (K − (ρ/ϑ)BᵀP)e"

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
            "model": model,
            "without_robust_term": bare.to_dict(),
            "per_follower_peak": per_follower,
        }
    }
    verdict = "string stable" if own.string_stable else f"STRING UNSTABLE: disturbances can grow by up to {own.peak:.4g}× per follower"
    result["verdict"] = verdict
    if scenario.string_stability is not None:
        result["simulation"] = simulated_amplification(scenario, leader, follower, own,
                                                       lk.rho if design.robust else 0.0, lk.layer)
    return result


def policy_string_stability(scenario: Scenario, cert) -> dict:
    """The ``string_stability`` section of a run whose followers keep a spacing policy: the
    policy's certificate of one link (:class:`cortege.analysis.spacing.StringCertificate`: peak
    gain, ‖g‖₁, minimum headway) for the followers' K."""
    policy = cert.policy
    analysis = {"peak_gain": cert.peak_gain, "peak_frequency_rad_s": cert.peak_frequency,
                "string_stable": cert.string_stable, "impulse_l1": cert.impulse_l1,
                "linf_string_stable": cert.linf_string_stable, "min_headway": cert.min_headway,
                "model": f"spacing policy '{policy.policy}': {cert.transfer}", "policy": policy.to_dict(),
                "grid_check": cert.grid_check}
    if cert.string_stable:
        verdict = "string stable" + ("" if cert.linf_string_stable else
                                     f" (L2; not L∞: ‖g‖₁ = {cert.impulse_l1:.4g} > 1, a peak may grow slightly)")
    else:
        low = f" (minimum headway {cert.min_headway:.4g} s)" if cert.min_headway is not None else ""
        verdict = f"STRING UNSTABLE: disturbances can grow by up to {cert.peak_gain:.4g}× per follower{low}"
    out = {"analysis": analysis, "verdict": verdict}
    if scenario.string_stability is not None:
        out["simulation"] = {"skipped": "the simulated amplification experiment models constant spacing; "
                                        "`cortege reproduce --only string` simulates columns under every policy"}
    return out


#: The [string_stability] run lasts until the disturbance has arrived and settled at the farthest
#: robot asked for (twice that time: the last half is measured), but at most this many times the
#: base horizon of ``periods`` periods …
AMPLIFICATION_HORIZON_FACTOR = 20
#: … and at most this many RK4 steps (for 200 robots a few minutes of the numba engine; memory grows
#: with the recorded samples, 40 per period).
AMPLIFICATION_MAX_STEPS = 2_000_000


def _amplification_horizon(settled: float, base: float, dt: float, record: float) -> tuple[float, float]:
    """``(t_final, cap)``: the shortest whole number of records with ``t_final/2 ≥ settled``, never
    below ``base`` and never above ``cap = min(20·base, 2·10⁶·dt)`` (whole records; the cap is never
    below ``base``: a base horizon already longer than the step cap is run as before)."""
    cap = max(base, math.floor(min(AMPLIFICATION_HORIZON_FACTOR * base, AMPLIFICATION_MAX_STEPS * dt) / record
                               + 1e-9) * record)
    need = math.ceil(2.0 * settled / record - 1e-9) * record if math.isfinite(settled) else math.inf
    return min(max(base, need), cap), cap


def _amplification_chain(scenario: Scenario, leader: TrackingCertificate, follower: TrackingCertificate,
                         rho: float, layer: float, omega: float, n: int, settled: float, dt: float) -> tuple:
    """Simulate the disturbed homogeneous chain of ``n`` robots for
    :func:`simulated_amplification`; ``settled`` is when the disturbance has settled at robot n.
    Returns ``(amplitude of ‖uⁱ‖ over the last half, per robot; t_final; base; cap)``; raises
    :class:`SimulationDiverged`."""
    spec = scenario.string_stability
    _, v0, _ = scenario.build_reference().evaluate(0.0)
    _, _, heading, speed = state_from_planar(np.zeros(2), v0).tolist()
    speed = speed or 0.5
    direction = np.array([math.cos(heading), math.sin(heading)])
    wobble = Harmonic(spec.amplitude * direction, (omega, omega), phase=(-math.pi / 2, -math.pi / 2))  # A sin ωt
    reference = Sum((Ramp(speed * direction), wobble))
    spacing = float(np.linalg.norm(scenario.build_offsets().final()[0])) or 1.0
    offsets = ConstantOffsets(np.diff(column(n, spacing, heading), axis=0))
    period = 2 * math.pi / omega
    record = dt * max(1, int(round(period / 40 / dt)))
    base = math.ceil(spec.periods * period / record) * record
    t_final, cap = _amplification_horizon(settled, base, dt, record)
    positions = np.vstack((np.zeros(2), np.cumsum(offsets.offsets, axis=0)))
    # every robot starts with the reference's velocity at t = 0: the leader sits on its reference
    x0 = np.column_stack((positions, np.full(n, heading), np.full(n, speed + spec.amplitude * omega)))[None]
    BtP = B.T @ follower.P
    loop = PlatoonLoop(
        reference=reference, offsets=offsets,
        K=np.stack([leader.K] + [follower.K] * (n - 1)),
        BtP=np.stack([np.zeros((2, 4))] + [BtP] * (n - 1)),
        rho=np.array([0.0] + [rho] * (n - 1)), layer=np.array([1.0] + [layer] * (n - 1)),
        v_min=scenario.simulation.v_min, saturation=scenario.saturation.build(),
    )
    traj = simulate(loop, x0, dt=dt, t_final=t_final, record_interval=record,
                    divergence_bound=scenario.simulation.divergence_bound, engine=scenario.simulation.engine)
    u = np.linalg.norm(traj.outputs["u"][:, 0], axis=-1)  # (T, n)
    return u[traj.time >= traj.time[-1] / 2].max(axis=0), t_final, base, cap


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

    Every robot starts on its place in the column with the reference's velocity at t = 0
    (speed + Aω), so the leader sits exactly on its reference and the chain's input is the
    leader's acceleration ``−Aω² sin(ωt)`` from t = 0 on, with no start-up transient of the leader.

    Horizon: the disturbance needs time to travel down the chain — about ``(m−1)·τ_g(ω)`` to
    robot m (``front_arrival_s``), τ_g the group delay of one link — and its start-up transient
    needs time to die out behind it; :func:`cortege.analysis.string_stability.disturbance_arrival` bounds
    when it is below 1 % of the steady amplitude at robot m (``arrival_time_s``).  The run lasts
    the base horizon (``periods`` periods) or, if longer, until the measurement window
    ``[t_final/2, t_final]`` opens after the arrival time of the farthest robot asked for, capped
    at ``AMPLIFICATION_HORIZON_FACTOR`` (20) × the base horizon and ``AMPLIFICATION_MAX_STEPS``
    (2·10⁶) steps.  A robot that arrives after ``t_final/2`` is not measured: its row has
    ``reached = False``, ``simulated_amplification = None`` and a ``reason``; and
    ``linear_regime_until_robot`` only looks at the robots reached.

    A string-unstable chain run long enough may diverge.  Then the chain is cut at the next
    robot asked for and run again (its own, shorter horizon), so the nearer rows are still
    measured: the top level keeps ``diverged = True`` and the ``message``; the rows cut off have
    ``diverged = True``, ``reached = False`` and the divergence as their ``reason``;
    ``robots_simulated`` is the chain that was measured.
    """
    from ..analysis.string_stability import disturbance_arrival

    spec = scenario.string_stability
    n = max(spec.robots)
    omega = analysis.frequency if spec.frequency == "peak" else float(spec.frequency)
    if omega <= 0:
        return {"skipped": "the peak is at ω = 0 (DC); give string_stability.frequency"}
    start = time.perf_counter()
    dt = spec.dt or scenario.simulation.dt
    layer = layer if layer > 0 else 1.0
    K_eff = effective_gain(follower.K, B.T @ follower.P, rho, layer)
    stiffness = dt * float(np.max(np.abs(np.linalg.eigvals(A + B @ K_eff))))
    gain = float(acceleration_gain(K_eff, np.array(omega)))
    # arrival.*[m − 1] is for robot m, m − 1 links behind the leader (K_eff is isotropic for the
    # thesis's gains; otherwise the group delay is the one along the x axis)
    arrival = disturbance_arrival(K_eff, omega, np.arange(n))
    requested = sorted(set(spec.robots))
    diverged: dict[int, str] = {}  # chain length → message
    amp = None
    for end in reversed(requested):
        try:
            amp, t_final, base, cap = _amplification_chain(scenario, leader, follower, rho, layer, omega, end,
                                                           float(arrival.settled[end - 1]), dt)
            break
        except SimulationDiverged as exc:
            diverged[end] = str(exc)
    simulated = amp.size if amp is not None else 0
    if amp is None:  # report the horizon of the full chain
        t_final, base, cap = (None, None, None)
    window = t_final / 2 if t_final is not None else math.inf
    reached = (arrival.settled <= window * (1 + 1e-9)) & (np.arange(1, n + 1) <= simulated)
    reached[0] = simulated > 0  # the leader's acceleration is the disturbance itself
    reached_until = int(np.argmin(reached)) if not reached.all() else n  # arrival grows along the chain
    rows = []
    for m in requested:
        row = {"n": m, "reached": bool(reached[m - 1]), "simulated_amplification": None,
               "linear_prediction": gain ** (m - 2), "arrival_time_s": float(arrival.settled[m - 1]),
               "front_arrival_s": float(arrival.front[m - 1]), "diverged": m > simulated, "reason": None}
        if row["reached"]:
            row["simulated_amplification"] = float(amp[m - 1] / amp[1])
        elif row["diverged"]:
            chain = min(k for k in diverged if k >= m)
            row["reason"] = f"diverged: the chain of {chain} robots {diverged[chain].removeprefix('simulation ')}"
        else:
            row["reason"] = (f"not reached: the disturbance arrives at robot {m} at t ≈ {row['arrival_time_s']:.4g} s, "
                             f"after the horizon {t_final:.4g} s can measure it (its window opens at {window:.4g} s; "
                             f"the horizon is capped at {cap:.4g} s)")
        rows.append(row)
    horizon = {
        "t_final": t_final,
        "base_horizon_s": base,
        "horizon_cap_s": cap,
        "horizon_capped": bool(cap is not None and arrival.settled[simulated - 1] > cap / 2),
        "measurement_window_s": None if t_final is None else [window, t_final],
        "group_delay_s": arrival.group_delay,
        "arrival_tolerance": arrival.tolerance,
        "robots_simulated": simulated,
        "reached_until_robot": reached_until,
    }
    if amp is None:
        return {"robots": n, "frequency_rad_s": omega, "diverged": True, "message": diverged[n], **horizon,
                "amplification": rows}
    # The linear model holds while the simulated growth follows it (within 25 %); only robots reached count.
    linear_until = reached_until
    if reached_until >= 2:
        ratio = amp[1:reached_until] / amp[1] / gain ** np.arange(reached_until - 1)
        off = np.flatnonzero(np.abs(ratio - 1.0) > 0.25)
        linear_until = int(off[0] + 1) if off.size else reached_until  # robot number of the last follower that agrees
    out = {
        "robots": n,
        "chain": "homogeneous: every follower uses follower 2's K, P, ρ and ϑ",
        "disturbance": f"leader reference + {spec.amplitude:g}·sin({omega:.4g} t) along its heading",
        "frequency_rad_s": omega,
        "gain_at_frequency": gain,
        **horizon,
        "diverged": bool(diverged),
        "amplitude_follower_2": float(amp[1]),
        "amplification": rows,
        "linear_regime_until_robot": linear_until,
        "per_robot_amplitude": amp.tolist(),
        "boundary_layer_resolved_by_rk4": bool(stiffness < RK4_REAL_STABILITY),
        "max_dt_times_fastest_mode": stiffness,
        "wall_time_s": time.perf_counter() - start,
    }
    if diverged:
        out["message"] = diverged[n]
    return out


# --------------------------------------------------------------------------- the run
@dataclass(frozen=True)
class PlatoonRunResult(RunResult):
    """A platoon run (Chapter 3); see :class:`cortege.runs.protocol.RunResult`."""

    scenario: Scenario
    leader: TrackingCertificate
    follower: TrackingCertificate
    design: PlatoonDesign
    trajectory: Trajectory = field(repr=False)
    dataset: xr.Dataset = field(repr=False)
    metrics: dict
    checks: PlatoonChecks
    stability: dict
    timings: dict
    noise_certificates: tuple | None = None  # (leader, follower) NoiseCertificate or None each
    noise_terms: tuple | None = None  # per robot NoiseTerms
    monte_carlo: PlatoonNoiseCheck | None = None
    verdict: V.Verdict | None = None
    safety: SafetyReport | None = None
    adaptive: dict | None = None  # the adaptive robust gain's behaviour (analysis.adaptive.adaptive_summary)

    @property
    def certificate(self) -> TrackingCertificate:
        return self.leader

    def summary(self) -> dict:
        s = self.scenario
        d = self.design.to_dict()
        for r in d["robots"][1:]:
            r["theorem"] = CHAPTER_3_THEOREM.get(r["theorem"], r["theorem"])
        stiff = layer_stiffness(self.design, s.simulation.dt)
        return {
            **summary_header(s),
            "verdict": self.verdict.to_dict(),
            "leader_certificate": self.leader.to_dict(),
            "follower_certificate": self.follower.to_dict(),
            "platoon": d,
            "bound_check": self.checks.to_dict(),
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
            **({"safety": self.safety.to_dict()} if self.safety is not None else {}),
            **({"adaptive": self.adaptive} if self.adaptive is not None else {}),
        }

    def noise_summary(self) -> dict:
        lead, foll = self.noise_certificates or (None, None)
        return {
            "model": self.scenario.noise.build().to_dict(),
            "hold_steps": self.scenario.noise_hold_steps,
            "leader_certificate": None if lead is None else lead.to_dict(),
            "follower_certificate": None if foll is None else foll.to_dict(),
            "noise_terms": [t.to_dict() for t in self.noise_terms] if self.noise_terms else None,
            "monte_carlo": None if self.monte_carlo is None else self.monte_carlo.to_dict(),
        }


    def formation_targets(self) -> np.ndarray:
        """Where each robot should be relative to the leader, shape (time, robot, 2), world frame:
        the desired offsets chained, less the headway gap h·vⁱ under a headway or CACC policy
        (:func:`cortege.analysis.formation_view.formation_targets`, batch member 0)."""
        spacing = self.scenario.followers.spacing.build()
        h = spacing.headway if spacing.policy in ("headway", "cacc") else 0.0
        return formation_targets(self.dataset, 0, headway=h)

    def figure_makers(self, label: str = "") -> dict:
        ds = self.dataset
        tag = f"{label}: " if label else ""
        env_e, env_p = self.design.envelopes()
        bounds = np.array([lk.input_bound for lk in self.design.links])
        makers = {
            "relative_x": lambda: plots.relative_position(ds, "x", f"{tag}relative position along x"),
            "relative_y": lambda: plots.relative_position(ds, "y", f"{tag}relative position along y"),
            "velocity_error": lambda: plots.follower_velocity_error(ds, f"{tag}velocity error of the followers"),
            "formation": lambda: plots.formation_motion(ds, f"{tag}planar motion of the formation",
                                                        target=self.formation_targets()),
            "formation_frame": lambda: plots.formation_frame(
                ds, f"{tag}the formation seen from the leader over the second half of the run",
                target=self.formation_targets()),
            "u_norms": lambda: plots.input_norms(ds, bounds, f"{tag}‖u‖ of leader and followers against their bounds",
                                                 drawn=self.drawn_bounds(CHAIN_INPUT)),
            "error_bounds": lambda: plots.follower_errors(ds, env_p,
                                                          f"{tag}‖e_p‖ per robot against the certified bound",
                                                          drawn=self.drawn_bounds(CHAIN_POSITION)),
        }
        if self.adaptive is not None:
            makers["adaptive_gain"] = lambda: plots.adaptive_gain(
                ds, self.adaptive, f"{tag}adaptive robust gain Θ̂ (law '{self.adaptive['law']}')")
        if self.monte_carlo is not None:
            foll = self.noise_certificates[1]
            claimed = foll.bound if foll is not None and foll.certified else None
            makers["noise_monte_carlo"] = lambda: plots.platoon_noise(
                ds, env_p, claimed, f"{tag}‖e_p(t)‖ under noise against the bounds",
                drawn=self.drawn_bounds(CHAIN_POSITION))
        sim = self.stability.get("simulation")
        if sim and not sim.get("diverged") and "per_robot_amplitude" in sim:
            reached = sim.get("reached_until_robot") or len(sim["per_robot_amplitude"])  # beyond it: not yet reached
            makers["amplification"] = lambda: plots.amplification(
                np.array(sim["per_robot_amplitude"][:reached]), self.stability["analysis"]["peak_gain"],
                f"{tag}disturbance amplitude along the chain")
        return makers

    def detail_lines(self) -> list[str]:
        lines = ["leader: " + self.leader.summary_line()]
        policy = self.scenario.followers.spacing.policy
        if policy != "constant":  # the verdict's follower certificates are the policy's, not Theorem 3.x's
            lines += [f"followers: {c.name.removeprefix('followers: ')}: {'CERTIFIED' if c.certified else 'NOT CERTIFIED'}"
                      + (f" — {c.reason}" if c.reason else "")
                      for c in self.verdict.certificates if c.name.startswith("followers: ")]
        elif self.adaptive is not None:  # ρ is the estimate Θ̂: the fixed-ρ table would show what does not run
            lines.append("followers: " + self.follower.summary_line().replace("Theorem 2.", "Theorem 3.")
                         + "; ρ replaced by the adaptive estimate Θ̂ (below)")
        else:
            lines.append("followers: " + self.follower.summary_line().replace("Theorem 2.", "Theorem 3."))
            rows = self.checks.robots
            n = len(rows)
            show = rows if n <= 8 else rows[:4] + rows[-2:]
            lines.append(f"ρ rule: {self.design.rule}; robot  ρ  guaranteed‖u‖  measured‖u‖  input bound")
            for r in show:
                rho = "—" if not math.isfinite(r.rho) else f"{r.rho:.4g}"
                bound = "—" if not math.isfinite(r.input_bound) else f"{r.input_bound:.4g}"
                lines.append(f"  {r.robot:>4}  {rho}  {bound}  {r.input.comparison.measured_max:.4g}  {r.input.status}")
            if n > len(show):
                lines.append(f"  … {n - len(show)} more in summary.json")
        if self.adaptive is not None:
            a = self.adaptive

            def row(key, fmt):
                return ", ".join(fmt(x) for x in a[key][1:])
            lines.append(f"adaptive robust gain (law '{a['law']}'): Θ̂ at the end {row('theta_end', lambda x: f'{x:.4g}')}; "
                         f"drift {row('drift', lambda x: f'{x:.3g}')} /s over the last {a['tail_fraction']:.0%}"
                         + (f"; bounded ({a['bound_kind']}): {row('bounded', str)}" if a["bounded"] else "")
                         + f"; ≥ predecessor's max ‖u‖: {row('covers_predecessor', str)}")
        st = self.stability
        lines.append(f"string stability: {st['verdict']} (peak {st['analysis']['peak_gain']:.4g} at "
                     f"{st['analysis']['peak_frequency_rad_s']:.4g} rad/s; {st['analysis']['model']})")
        for row in st.get("simulation", {}).get("amplification", []):
            if row.get("reached", True) and row.get("simulated_amplification") is not None:
                lines.append(f"  simulated amplification follower 2 → {row['n']}: {row['simulated_amplification']:.4g} "
                             f"(linear prediction {row['linear_prediction']:.4g})")
            else:
                lines.append(f"  follower 2 → {row['n']}: {row.get('reason') or 'not reached within the horizon'} "
                             f"(linear prediction {row['linear_prediction']:.4g})")
        return lines

    def scalars(self) -> dict[str, float]:
        return {"bound": math.nan, **self._verdict_scalars()}


@dataclass(frozen=True)
class PlatoonCertification:
    """Everything a platoon run is certified by, before any simulation."""

    leader: TrackingCertificate
    follower: TrackingCertificate
    design: PlatoonDesign
    noise_certificates: tuple | None  # (leader, follower) NoiseCertificate or None each; None without noise
    noise_terms: tuple | None  # per robot NoiseTerms (None for an uncertified robot); None without noise
    member_index: np.ndarray  # (batch,): which distinct initial state each batch member has
    string: StringCertificate | None = None  # the followers' link under a spacing policy (None: constant)
    policy_lmi: StringDesignCertificate | None = None  # decay α and γ = 1 of the policy's loop (headway, cacc)
    adaptive: bool = False  # the followers' ρ is an adaptive estimate Θ̂ (no certificate)

    def checks(self) -> list:
        """The :class:`cortege.analysis.verdict.CertificateCheck` of every certificate the run relies on."""
        fthm = CHAPTER_3_THEOREM[self.follower.theorem]
        out = [V.certificate_check(f"leader: Theorem {self.leader.theorem}", self.leader)]
        if self.string is not None:  # a spacing policy: Chapter 3's certificates are for constant spacing
            name = self.string.policy.policy
            out.append(V.CertificateCheck(
                f"followers: string stability of policy '{name}'", self.string.string_stable,
                "" if self.string.string_stable else
                f"peak gain {self.string.peak_gain:.4g} > 1" + (f" (minimum headway {self.string.min_headway:.4g} s)"
                                                                if self.string.min_headway is not None else "")))
            if self.policy_lmi is not None:
                out.append(V.certificate_check(f"followers: decay α = {self.policy_lmi.alpha:g} of policy '{name}' "
                                               "(LMI, cortege.design.string)", self.policy_lmi))
            return out
        out.append(V.certificate_check(f"followers: Theorem {fthm}", self.follower))
        if self.adaptive:
            out.append(V.CertificateCheck("followers: adaptive robust gain (Section 5.2)", False,
                                          "no certificate: the thesis proposes the law as future work, without a "
                                          "proof, and cortege proves none"))
        for who, nc in zip(("leader", "followers"), self.noise_certificates or ()):
            if nc is not None:
                out.append(V.certificate_check(f"{who}: Theorem 2.3 noise bound", nc))
        d = self.design
        bad = [lk for lk in d.links if lk.certificate.certified and not lk.valid]
        if self.leader.certified and self.follower.certified and not self.adaptive:  # Θ̂ replaces the ρ chain
            reason = ""
            if bad:
                more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
                reason = (f"robot {bad[0].robot}{more}: the 'thesis' rule's ρ = η + ρ needs sup V < 1 (Theorem 3.2 "
                          f"(ii)), but its comparison bound gives sup W = {bad[0].level_sup:.3g}, so the next robot's "
                          "ρ is not guaranteed; use rho_rule = \"certified\"")
            out.append(V.CertificateCheck(f"ρ chain (rule '{d.rule}')", not bad, reason))
        return out


def certify_platoon(scenario: Scenario) -> PlatoonCertification:
    """Design the leader, the followers and the ρ chain (no simulation): ρ from the worst of the
    batch's distinct initial states, a level bound for each of them."""
    noise = scenario.noise.build() if scenario.noise is not None else None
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
    _, index = member_initial_errors(scenario, scenario.initial_states(), follower.K)
    policy = scenario.followers.spacing.build()
    string = lmi = None
    if policy.policy != "constant":
        string = string_certificate(policy, follower.K)
        if policy.policy in ("headway", "cacc"):
            lmi = certify_string_gain(policy, follower.K, scenario.followers.alpha, solver=scenario.followers.solver)
    return PlatoonCertification(leader, follower, design, None if noise is None else (n_lead, n_foll),
                                None if terms is None else tuple(terms), index, string, lmi,
                                adaptive=scenario.followers.robust_gain is not None)


def run_platoon(scenario: Scenario) -> PlatoonRunResult:
    t0 = time.perf_counter()
    pc = certify_platoon(scenario)
    leader, follower, design = pc.leader, pc.follower, pc.design
    t1 = time.perf_counter()
    sim = scenario.simulation
    loop = loop_for(scenario, design)
    traj = simulate_loop(scenario, loop)
    t2 = time.perf_counter()
    ds = run_dataset(scenario, traj, scenario.build_offsets())
    safety = safety_report_for(scenario, loop, traj, ds, scenario.build_offsets())
    metrics = tracking_metrics(ds, sim.steady_state_fraction)
    reasons = V.run_reasons(traj, sim.v_min, ds["v"].values)
    checks = platoon_checks(ds, design, traj, scenario, pc.member_index, pc.noise_terms, reasons)
    rows = checks.rows + ([] if safety is None else separation_rows(safety, traj, loop.safety, scenario.safety.radius))
    verdict = V.Verdict.build(pc.checks(), rows, reasons, scenario.advisories(), safety_alarms(safety))
    t3 = time.perf_counter()
    stability = string_stability(scenario, leader, follower, design)
    t4 = time.perf_counter()
    mc = None
    if pc.noise_certificates is not None:
        n_foll = pc.noise_certificates[1]
        claimed = n_foll.bound if n_foll is not None and n_foll.certified else None
        mc = platoon_noise_check(ds, design, sim.steady_state_fraction, claimed)
    timings = {"design": t1 - t0, "lmi_solve": leader.solve_time + follower.solve_time, "simulate": t2 - t1,
               "analyse": t3 - t2, "string_stability": t4 - t3}
    adaptive = None
    if loop.adaptive is not None:
        adaptive = adaptive_summary(ds["theta_hat"].values, ds["time"].values, ds["u_norm"].values, loop.adaptive,
                                    ds["w_norm"].values)
    return PlatoonRunResult(scenario, leader, follower, design, traj, ds, metrics, checks, stability, timings,
                            pc.noise_certificates, pc.noise_terms, mc, verdict, safety, adaptive)


def certify(scenario: Scenario) -> list:
    """The certificates a platoon run of ``scenario`` relies on, without simulating it."""
    return certify_platoon(scenario).checks()


def control(scenario: Scenario):
    """The loop with the gains :func:`run_platoon` designs (the chain with ρ along it), and its
    certificates, without simulating."""
    pc = certify_platoon(scenario)
    return loop_for(scenario, pc.design), pc.checks()


def loop_of(result: PlatoonRunResult):
    """The loop ``result``'s run simulated, from its designed gains, ρ and layers."""
    return loop_for(result.scenario, result.design)


#: A leader tracking a reference and followers keeping offsets to their predecessors (Theorems 3.1–3.2, Remark 3.3).
KIND = RunKind("platoon", run_platoon, certify, sweep_point_by_running(certify, run_platoon), control, loop_of)
