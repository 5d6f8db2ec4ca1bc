"""A Chapter 4 run: followers measuring late (4.10), offsets that may switch, Theorem 4.1's
certificate, the envelope and radii it implies, and the delay margins.

The followers use ``uⁱ = Kⁱ eⁱ(t − τ(t))`` (no robust term, as in (4.10)); the leader
tracks its reference with (2.7), undelayed unless ``delay.robots = "all"``.  ρ along the
chain: the leader's input bound (its reference acceleration plus its certified feedback),
then ``ρᵢ₊₁ = ‖K‖₂·sup‖eⁱ‖`` from follower i's certified envelope (its input is K eⁱ(t − τ)).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from .. import plots
from ..analysis import verdict as V
from ..analysis.checks import ENVELOPE_2_1, ENVELOPE_4_1, NOISY_LEADER_ENVELOPE, DelayedChecks, delayed_checks
from ..analysis.comparison import error_from_level, feedback_gain_bound, lyapunov_comparison, noise_terms
from ..signals.delay import check_bounds
from ..errors import InfeasibleDesign, SolverFailure
from ..analysis.delay_margin import exact_constant_delay_margin
from ..design import TrackingCertificate
from ..design.delay import DelayCertificate, DelaySpec, design_delay, max_delay_bound
from ..analysis.dwell import DwellConstants, constants, initial_functional, level_envelope
from ..signals.formation import ConstantOffsets, TransitionOffsets
from ..signals.references import Ramp
from .platoon import member_initial_errors
from .protocol import RunKind, RunResult, run_dataset
from .tracking import certificate_for
from ..analysis.metrics import tracking_metrics
from ..io import summary_header
from ..model import state_from_planar
from ..scenario import Scenario
from ..simulator import PlatoonLoop, Trajectory, simulate
from ..signals.switching import SwitchedOffsets, check_schedule


def radii(certificate: DelayCertificate, rho: np.ndarray, noise_input: float) -> list[float]:
    """Theorem 4.1's radius (4.14) of every follower with its ρ (plus sup‖Kδ‖, the noise's share)."""
    return [certificate.radius_for(r + noise_input) for r in rho[1:]]


def pieces(offsets, n_followers: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(switch times, ε per piece and follower (pieces, n), λ) of Assumption 3.1 for the offsets."""
    if isinstance(offsets, SwitchedOffsets):
        gaps = offsets.knots - offsets.targets[np.asarray(offsets.order)]  # (pieces, n, 2)
        return offsets.times, offsets.rate * np.linalg.norm(gaps, axis=-1), offsets.rate
    if isinstance(offsets, TransitionOffsets):
        gap = np.linalg.norm(offsets.start - offsets.end, axis=-1)
        return np.zeros(0), (offsets.rate * gap)[None], offsets.rate
    if isinstance(offsets, ConstantOffsets):
        return np.zeros(0), np.zeros((1, n_followers)), 1.0
    raise ValueError(f"offsets of type {type(offsets).__name__} have no known (ε, λ); use constant, "
                     "transition or switching offsets with a delay.")


@dataclass(frozen=True)
class DelayRunResult(RunResult):
    """A delayed platoon run (Chapter 4); see :class:`cortege.runs.protocol.RunResult`."""

    scenario: Scenario
    leader: TrackingCertificate
    follower: TrackingCertificate
    certificate: DelayCertificate
    rho: np.ndarray  # (n,), ρ of each follower (0 for the leader)
    constants: tuple[DwellConstants, ...]  # corrected σ, per follower
    envelope: np.ndarray  # (T, n) certified bound on ‖eⁱ(t)‖ (leader: its own)
    trajectory: Trajectory = field(repr=False)
    dataset: xr.Dataset = field(repr=False)
    metrics: dict = field(default_factory=dict)
    checks: DelayedChecks | None = None
    margins: dict = field(default_factory=dict)
    switching: dict | None = None
    timings: dict = field(default_factory=dict)
    verdict: V.Verdict | None = None
    noise_input: float = 0.0  # sup‖Kδ‖ of the followers (0 without noise)

    def radii(self) -> list[float]:
        """Theorem 4.1's radius (4.14) of every follower with its ρ (plus the noise's share)."""
        return radii(self.certificate, self.rho, self.noise_input)

    def summary(self) -> dict:
        s = self.scenario
        return {
            **summary_header(s),
            "verdict": self.verdict.to_dict(),
            "leader_certificate": self.leader.to_dict(),
            "follower_gain_certificate": self.follower.to_dict(),
            "delay": {"model": s.delay.build().to_dict(), "robots": s.delay.robots},
            **({"noise": {"model": s.noise.build().to_dict(), "hold_steps": s.noise_hold_steps, "seed": s.noise_seed,
                          "followers_sup_K_delta": self.noise_input,
                          "accounted": "leader: comparison bound with its noise terms; followers: Theorem 4.1 "
                                       "with ρ + sup‖Kδ‖"}} if s.noise is not None else {}),
            "theorem_4_1": self.certificate.to_dict(),
            "rho": self.rho.tolist(),
            "radius_4_14": self.radii(),
            "dwell_constants_corrected": [c.to_dict() for c in self.constants],
            "switching": self.switching,
            "margins": self.margins,
            "bound_check": self.checks.to_dict(),
            "measured": self.metrics,
            "simulation": {"dt": s.simulation.dt, "t_final": s.simulation.t_final, "steps": self.trajectory.n_steps,
                           "engine": self.trajectory.engine, "batch": self.trajectory.batch,
                           "robots": self.trajectory.n_robots},
            "timings_s": self.timings,
        }


    def figure_makers(self, label: str = "") -> dict:
        ds = self.dataset
        tag = f"{label}: " if label else ""
        # each follower's radius that applies in this run ((4.29)/(4.34) when the offsets switch,
        # else (4.14)), none where it is vacuous
        radii = [None] + [None if row.radius_vacuous else row.radius_that_applies() for row in self.checks.robots[1:]]
        return {
            "relative_x": lambda: plots.relative_position(ds, "x", f"{tag}relative position along x"),
            "relative_y": lambda: plots.relative_position(ds, "y", f"{tag}relative position along y"),
            "formation": lambda: plots.formation_motion(ds, f"{tag}planar motion"),
            "formation_frame": lambda: plots.formation_frame(
                ds, f"{tag}the formation seen from the leader over the second half of the run"),
            "error_envelope": lambda: plots.error_against_envelope(
                ds, self.envelope, radii, f"{tag}‖eⁱ(t)‖ against Theorem 4.1's envelope and radius",
                drawn=self.drawn_bounds(ENVELOPE_2_1, ENVELOPE_4_1, NOISY_LEADER_ENVELOPE)),
        }

    def detail_lines(self) -> list[str]:
        lines = [self.certificate.summary_line()]
        for row in self.checks.robots[1:]:
            radius = row.radius_that_applies()
            rtxt = "" if radius is None else (f", radius {radius[0]} = {radius[1]:.4g}"
                                              + (" (vacuous)" if row.radius_vacuous else ""))
            lines.append(f"  robot {row.robot}: ρ = {row.rho:.4g}{rtxt}, steady-state ‖e‖ = "
                         f"{row.steady_state_error:.4g}, envelope: {row.envelope.status}")
        if self.margins:
            lines.append(f"  delay margins: LMI h_max = {self.margins['lmi_h_max']:.4g} s, exact constant "
                         f"{self.margins['exact_constant_delay']:.4g} s")
        return lines

    def scalars(self) -> dict[str, float]:
        # the first follower's radius that applies in this run: (4.29)/(4.34) when the offsets
        # switch ((4.14) does not hold across switches), else (4.14)
        applies = self.checks.robots[1].radius_that_applies() if len(self.checks.robots) > 1 else None
        bound = applies[1] if applies is not None and self.verdict.certified else math.nan
        return {"bound": bound, **self._verdict_scalars()}


def leader_rho(scenario: Scenario, leader: TrackingCertificate, level: float, noise_input: float = 0.0) -> float:
    """ρ of follower 2: a bound on the undelayed leader's acceleration ‖u¹‖ = ‖K(e + δ) + a_r‖,
    ``max‖a_r‖ + ‖KP^{−1/2}‖√level + noise_input``, where ``level`` bounds the leader's
    V = eᵀPe over the run (e₀ᵀPe₀ of its worst initial state without noise, the sup of its noisy
    comparison bound with noise) and ``noise_input`` is sup‖Kδ‖ (0 without noise)."""
    acc = scenario.build_reference().acceleration_bound()
    if acc is None:
        raise ValueError("the leader's reference has no known acceleration bound; ρ cannot be computed")
    if not leader.certified:
        raise ValueError("the leader's gain is not certified, so no bound on its acceleration (ρ) exists")
    return acc + feedback_gain_bound(leader.K, leader.P) * math.sqrt(level) + noise_input


def delayed_loop(scenario: Scenario, K_leader: np.ndarray, K: np.ndarray, offsets=None) -> PlatoonLoop:
    """The closed loop (4.10): followers apply K to their delayed error, no robust term."""
    n = scenario.n_robots
    return PlatoonLoop(
        reference=scenario.build_reference(), offsets=offsets or scenario.build_offsets(),
        K=np.stack([K_leader] + [K] * (n - 1)), BtP=np.zeros((n, 2, 4)), rho=np.zeros(n), layer=np.ones(n),
        v_min=scenario.simulation.v_min, saturation=scenario.saturation.build(), delay_mask=np.arange(n) > 0,
    )


@dataclass(frozen=True)
class DelayCertification:
    """What a delayed-platoon run is certified by, before any simulation.

    ``envelope`` bounds ‖eⁱ(t)‖ for every batch member (the worst initial state);
    ``member_envelope`` for each distinct initial state, shape (T, m, n), and ``member_index``
    maps batch members to them.  Under measurement noise the bounds include it: the followers'
    disturbance B(Kδ − s) has ‖Kδ − s‖ ≤ ρ + sup‖Kδ‖ (so Theorem 4.1 is applied with that ρ), and
    the leader's level bound is the comparison bound with its noise terms.
    """

    leader: TrackingCertificate
    follower: TrackingCertificate
    certificate: DelayCertificate
    rho: np.ndarray  # (n,), ρ of each follower (0 for the leader): the bound on its predecessor's ‖u‖
    noise_input: float  # sup‖Kδ‖ of the followers' gain (0 without noise)
    constants: tuple[DwellConstants, ...]
    envelope: np.ndarray  # (T, n)
    member_envelope: np.ndarray  # (T, m, n)
    member_index: np.ndarray  # (batch,)
    time: np.ndarray

    def checks(self) -> list:
        return [V.certificate_check(f"leader: Theorem {self.leader.theorem}", self.leader),
                V.certificate_check(f"followers: Theorem 4.1 (h = {self.certificate.spec.h:g}, "
                                    f"b = {self.certificate.spec.b:g})", self.certificate)]

    def radii(self) -> list[float]:
        """Theorem 4.1's radius (4.14) of every follower with its ρ (plus the noise's share)."""
        return radii(self.certificate, self.rho, self.noise_input)


def certify_delayed(scenario: Scenario, *, tightest: bool | None = None) -> DelayCertification:
    """Leader certificate, Theorem 4.1 for the followers' gain, ρ along the chain and the
    certified envelopes (no simulation).  ``tightest``: minimise the radius (default: the
    scenario's ``delay.tightest``); False solves for a feasible point only."""
    if scenario.followers.robust_term:
        raise ValueError("Theorem 4.1 is for uⁱ = Kⁱeⁱ(t − τ(t)) without the robust term; "
                         "set followers.robust_term = false")
    if scenario.delay.robots == "all":
        raise ValueError("delay.robots = \"all\" is not certified by Theorem 4.1 here (its leader has a reference, "
                         "not a predecessor); use \"followers\"")
    delay = scenario.delay.build()
    check_bounds(delay, "delay")
    leader = certificate_for(scenario.design)
    if not leader.certified:
        raise InfeasibleDesign(f"the leader's gain is not certified by Theorem {leader.theorem} ({leader.status}), "
                               "so no bound on its acceleration (ρ) exists for Theorem 4.1")
    follower = certificate_for(scenario.followers.as_design())
    K = follower.K
    n = scenario.n_robots
    e0, index = member_initial_errors(scenario, scenario.initial_states())  # (m, n, 4)
    noise = scenario.noise.build() if scenario.noise is not None else None
    sim = scenario.simulation
    t_grid = np.arange(sim.n_records) * (sim.record_interval or sim.dt)
    # the leader: Theorem 2.1's envelope, or with noise the comparison bound with its noise terms
    V0_lead = leader.lyapunov_level(e0[:, 0])  # (m,)
    if noise is None:
        lead_env = leader.error_envelope(e0[:, 0], t_grid)  # (T, m)
        rho1, kd = leader_rho(scenario, leader, float(V0_lead.max())), 0.0
    else:
        terms = noise_terms(leader.K, leader.P, noise)
        W = lyapunov_comparison(t_grid, V0_lead, leader.spec.alpha, leader.P, noise=terms)
        lead_env = error_from_level(W, leader.P)[0]  # (T, m)
        rho1, kd = leader_rho(scenario, leader, float(W.max()), terms.input), noise.sup_norm(K)
    d = scenario.delay
    cert = design_delay(K, DelaySpec(d.alpha, d.xi, delay.h, delay.b, rho1 + kd),
                        tightest=d.tightest if tightest is None else tightest)
    if not cert.certified:
        raise InfeasibleDesign(f"Theorem 4.1 did not certify the followers' gain ({cert.status}); lower h, b or α")
    offsets = scenario.build_offsets()
    switch_times, eps, lam = pieces(offsets, n - 1)
    if not np.any(eps > 0):
        lam = max(lam, d.xi)  # no forcing (ε = 0): every λ bounds it; one with 2λ > ξ for Lemma 4.1
    elif not 2 * lam > d.xi:
        # ‖φ‖ ≤ εe^{−λt} bounds nothing faster: a λ above the offsets' own rate would be unsound
        raise InfeasibleDesign(f"the offsets settle at rate λ = {lam:g}, but Lemma 4.1 (the envelope under changing offsets) needs "
                               f"2λ > ξ = {d.xi:g}; raise the formation's `rate` above {d.xi / 2:g} or lower `delay.xi`")
    lam_min = float(np.linalg.eigvalsh(cert.P)[0])
    K_norm = float(np.linalg.norm(K, 2))
    rho = np.zeros(n)
    env = np.zeros((t_grid.size, len(e0), n))
    env[:, :, 0] = lead_env
    decay = np.exp(-d.xi * t_grid)[:, None]
    tau0 = float(delay.evaluate(0.0))
    consts = []
    r = rho1
    for i in range(1, n):
        rho[i] = r
        c = constants(cert.P, cert.varsigma1, cert.delta1, cert.delta2, h=delay.h, alpha=d.alpha, xi=d.xi, rho=r + kd,
                      epsilon=float(eps[:, i - 1].max()), lam=lam)
        consts.append(c)
        # (4.3) piece by piece is affine in V(0): W(t) = W(t; V0 = 0) + e^{−ξt} V0
        V0 = np.array([initial_functional(e0[m, i], cert, tau0) for m in range(len(e0))])
        W = level_envelope(t_grid, 0.0, c, switch_times, eps[:, i - 1])[:, None] + decay * V0
        env[:, :, i] = np.sqrt(W / lam_min)
        r = K_norm * float(env[:, :, i].max()) + kd  # the next ρ: sup‖u_i‖ = sup‖K(eⁱ(t − τ) + δ)‖
    return DelayCertification(leader, follower, cert, rho, kd, tuple(consts), env.max(axis=1), env, index, t_grid)


def run_delayed(scenario: Scenario, *, margins: bool = True) -> DelayRunResult:
    t0 = time.perf_counter()
    dc = certify_delayed(scenario)
    leader, follower, cert = dc.leader, dc.follower, dc.certificate
    K = follower.K
    d = scenario.delay
    delay = d.build()
    t1 = time.perf_counter()
    sim = scenario.simulation
    offsets = scenario.build_offsets()
    loop = delayed_loop(scenario, leader.K, K, offsets)
    traj = simulate(loop, scenario.initial_states(), dt=sim.dt, t_final=sim.t_final, record_interval=sim.record_interval,
                    divergence_bound=sim.divergence_bound, noise=scenario.noise_stream(), delay=delay,
                    engine=sim.engine)
    t2 = time.perf_counter()
    ds = run_dataset(scenario, traj, offsets)
    ds["tau"] = (("time",), np.asarray(delay.evaluate(traj.time)), {"long_name": "measurement delay τ(t)", "units": "s"})
    metrics = tracking_metrics(ds, sim.steady_state_fraction)
    result_switching = None
    if isinstance(offsets, SwitchedOffsets):
        result_switching = _switching(scenario, offsets, dc.constants, ds)
    reasons = V.run_reasons(traj, sim.v_min, ds["v"].values)
    checks = delayed_checks(ds, dc, traj, scenario, result_switching, reasons)
    verdict = V.Verdict.build(dc.checks(), checks.rows, reasons, scenario.advisories())
    margin = {}
    t3 = time.perf_counter()
    if margins:
        exact = exact_constant_delay_margin(K)
        margin = exact.to_dict() | {"lmi_h_max": max_delay_bound(K, d.alpha, d.xi, delay.b), "for_b": delay.b}
    t4 = time.perf_counter()
    timings = {"design": t1 - t0, "lmi_solve": cert.solve_time, "simulate": t2 - t1, "analyse": t3 - t2,
               "margins": t4 - t3}
    return DelayRunResult(scenario, leader, follower, cert, dc.rho, dc.constants, dc.envelope, traj, ds, metrics,
                          checks, margin, result_switching, timings, verdict, dc.noise_input)


def _switching(scenario, offsets: SwitchedOffsets, consts, ds) -> dict:
    f = scenario.formation
    sched = check_schedule(offsets.times, dwell=f.dwell, average_dwell=f.average_dwell, chatter=f.chatter)
    gaps = np.diff(np.concatenate(([0.0], offsets.times)))
    dwell = float(gaps.min()) if gaps.size else math.inf
    out = {"schedule": sched, "epsilon": offsets.epsilon, "lambda": offsets.rate, "followers": []}
    e = ds["e_norm"].values
    t = ds["time"].values
    after = t >= (offsets.times[0] if offsets.times.size else 0.0)
    for i, c in enumerate(consts, start=1):
        at = np.searchsorted(t, offsets.times)  # first recorded sample at or after each switch
        at = at[at < t.size]
        row = {"robot": i + 1, "simulated_max_error_after_first_switch": float(e[after, :, i].max()),
               "simulated_max_error_at_switch_instants": float(e[at, :, i].max()) if at.size else None}
        if math.isfinite(dwell):
            row["dwell_time"] = dwell
            row["radius_4_29"] = c.dwell_radius(dwell)
        if f.average_dwell is not None:
            row["radius_4_34"] = c.average_dwell_radius(f.average_dwell, f.chatter)
        out["followers"].append(row)
    return out


def simulated_growth(scenario: Scenario, delays, *, t_final: float | None = None, e0_scale: float = 1e-3) -> np.ndarray:
    """Does the follower's error grow under each delay model?  One batched simulation.

    A two-robot platoon (the scenario's gains, a leader moving straight at the reference's
    initial velocity, constant offsets at the final formation), the follower starting
    ``e0_scale`` m off its offset; batch member j uses ``delays[j]``.  Returns, per member,
    the ratio of the largest ‖e‖ over the last third of the run to that over the first
    third: above 1 the error grows (a stable loop decays to round-off, so the ratio is then
    tiny, never ≈ 1 by accident).
    """
    from ..signals.delay import DelayBatch
    leader = certificate_for(scenario.design)
    K = certificate_for(scenario.followers.as_design()).K
    offsets = ConstantOffsets(scenario.build_offsets().final()[:1])
    batch = DelayBatch(tuple(delays))
    pos0, vel0, _ = scenario.build_reference().evaluate(0.0)
    ref = Ramp(vel0, start=pos0)  # a straight leader: no forced response, so a stable loop decays to 0
    lead = state_from_planar(pos0, vel0)
    foll = lead.copy()
    foll[:2] += offsets.offsets[0] + e0_scale
    x0 = np.broadcast_to(np.stack((lead, foll)), (len(batch.models), 2, 4)).copy()
    loop = PlatoonLoop(reference=ref, offsets=offsets, K=np.stack((leader.K, K)), BtP=np.zeros((2, 2, 4)),
                       rho=np.zeros(2), layer=np.ones(2), v_min=scenario.simulation.v_min, delay_mask=np.array([False, True]))
    dt = scenario.simulation.dt
    t_final = t_final or 30.0
    traj = simulate(loop, x0, dt=dt, t_final=t_final, record_interval=10 * dt, delay=batch, divergence_bound=1e12)
    e = np.linalg.norm(traj.outputs["e"][:, :, 1], axis=-1)  # (T, batch)
    n = e.shape[0]
    return e[2 * n // 3:].max(axis=0) / np.maximum(e[: n // 3].max(axis=0), 1e-300)


def simulated_margin(scenario: Scenario, family, lo: float, hi: float, *, points: int = 21, rounds: int = 2,
                     t_final: float | None = None) -> dict:
    """The smallest parameter c in [lo, hi] at which ``family(c)`` (a delay model) makes the
    simulated error grow, refined over ``rounds`` grids of ``points`` members each."""
    grid_lo, grid_hi = lo, hi
    history = []
    found = None
    for _ in range(rounds):
        cs = np.linspace(grid_lo, grid_hi, points)
        growth = simulated_growth(scenario, [family(float(c)) for c in cs], t_final=t_final)
        history.append({"c": cs.tolist(), "growth": growth.tolist()})
        grows = np.flatnonzero(growth > 1.0)
        if grows.size == 0:
            return {"smallest_growing": None, "largest_decaying": float(cs[-1]), "scans": history}
        j = int(grows[0])
        if j == 0:
            return {"smallest_growing": float(cs[0]), "largest_decaying": None, "scans": history}
        found = (float(cs[j - 1]), float(cs[j]))
        grid_lo, grid_hi = found
    return {"largest_decaying": found[0], "smallest_growing": found[1], "scans": history}


def certify(scenario: Scenario) -> list:
    """The certificates a delayed run of ``scenario`` relies on, without simulating it (the
    feasibility solve of Theorem 4.1, not the tightest radius, which costs a bisection)."""
    return certify_delayed(scenario, tightest=False).checks()


def sweep_point(scenario: Scenario, simulate: bool) -> dict:
    """One sweep point: whether every certificate holds and the radius (4.14) of that feasible
    point; simulated, the growth of a small initial error over at most 40 s
    (:func:`simulated_growth`), which maps where the delayed loop is stable."""
    res = {}
    try:
        dc = certify_delayed(scenario, tightest=False)
        res["certified"] = float(all(c.certified for c in dc.checks()))
        res["bound"] = dc.radii()[0] if res["certified"] else math.nan
        if isinstance(scenario.build_offsets(), SwitchedOffsets):  # (4.14) does not hold across switches
            res["bound"] = math.nan
            res["message"] = ("the offsets switch: Theorem 4.1's radius (4.14) does not apply; the dwell-time "
                              "radii (4.29)/(4.34) need a run (cortege run)")
    except (InfeasibleDesign, SolverFailure) as exc:
        res["certified"], res["message"] = 0.0, str(exc).splitlines()[0][:300]  # why it is not certified
    if simulate:
        g = simulated_growth(scenario, [scenario.delay.build()], t_final=min(scenario.simulation.t_final, 40.0))
        res["simulated_growth"] = float(g[0])
    return res


def control(scenario: Scenario):
    """The loop (4.10) with the gains :func:`run_delayed` designs, and its certificates, without
    simulating (the loop reads whatever measurement it is given: the delay is the world's)."""
    dc = certify_delayed(scenario)
    return delayed_loop(scenario, dc.leader.K, dc.follower.K), dc.checks()


def loop_of(result: DelayRunResult):
    """The loop ``result``'s run simulated, from its designed gains."""
    return delayed_loop(result.scenario, result.leader.K, result.follower.K)


#: A platoon whose followers measure late, uⁱ = Kⁱeⁱ(t − τ(t)) (Theorems 4.1–4.3).
KIND = RunKind("delayed", run_delayed, certify, sweep_point, control, loop_of)
