"""Measured against certified, for every run kind: each comparison a frozen dataclass.

One module builds every measured-vs-certified comparison of a run — the tracking envelope
and feedback bound (Theorems 2.1–2.3), the platoon's envelopes and input bounds robot by
robot (Theorems 3.1–3.2), the delayed platoon's envelope and radii (Theorems 4.1–4.3), and the
Monte-Carlo checks of noisy runs against (2.33) — from the run's dataset and its certificates.
Each row is a :class:`cortege.analysis.verdict.BoundCheck` (status holds / violated / vacuous /
not applicable, with reasons); the per-robot records here gather a robot's rows with the numbers
the run reports beside them, and ``to_dict()`` is the ``bound_check`` table of summary.json.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr

from . import verdict as V
from .comparison import error_from_level, feedback_gain_bound, finite_or_none, lyapunov_comparison, noise_terms
from .metrics import distribution, min_abs

__all__ = [
    "DelayedChecks", "DelayedRobotCheck", "NoiseCheck", "PlatoonChecks", "PlatoonNoiseCheck", "PlatoonNoiseRobot",
    "PlatoonRobotCheck", "TrackingChecks", "TrackingRobotCheck", "delayed_checks", "noise_check", "platoon_checks",
    "platoon_noise_check", "tracking_checks",
]


#: the names of the bound rows the figures draw (:meth:`cortege.runs.protocol.RunResult.drawn_bounds`)
ENVELOPE_2_1 = "‖e(t)‖ within Theorem 2.1's envelope"
ETA_2_2 = "‖Ke(t)‖ within Theorem 2.2's η"
ENVELOPE_4_1 = "‖e(t)‖ within Theorem 4.1's envelope"
NOISY_LEADER_ENVELOPE = "‖e(t)‖ within the noisy comparison envelope"
NOISE_ENVELOPE = "‖e(t)‖ within the comparison envelope with noise terms"
#: ``.format("x")`` (Theorem 2.3, positions) or ``.format("vx")`` (Remark 2.1, velocities)
STEADY_2_33 = "steady-state ‖e_{}‖ within (2.33) on the noise's support"
LEMMA_2_1 = "error within Lemma 2.1's envelope"
CHAIN_ENVELOPE = "‖e(t)‖ within the certified envelope"
CHAIN_POSITION = "‖e_p(t)‖ within the certified envelope"
CHAIN_INPUT = "‖u(t)‖ within the guaranteed input bound"


def _initial_errors(ds: xr.Dataset) -> np.ndarray:
    """e(0) of every batch member and robot, shape (batch, robot, 4)."""
    return np.stack([ds[n].isel(time=0).values for n in ("ex", "ey", "evx", "evy")], axis=-1)


def _window(ds: xr.Dataset, fraction: float) -> np.ndarray:
    t = ds["time"].values
    return t >= t[-1] * (1.0 - fraction)


# --------------------------------------------------------------------------- tracking (Chapter 2)
@dataclass(frozen=True)
class TrackingRobotCheck:
    """One robot of a tracking run: ‖e(t)‖ against its envelope and, for Theorem 2.2, the
    feedback ‖Ke(t)‖ against η (or the certified feedback bound under noise)."""

    robot: int
    envelope: V.BoundCheck
    feedback: V.BoundCheck | None = None
    initial_lyapunov_level_max: float | None = None  # max over the batch of e₀ᵀPe₀ (Theorem 2.2)

    @property
    def rows(self) -> tuple[V.BoundCheck, ...]:
        return (self.envelope,) if self.feedback is None else (self.envelope, self.feedback)

    def to_dict(self) -> dict:
        out = {"robot": self.robot, "max_error_to_envelope_ratio": self.envelope.comparison.ratio,
               "envelope_respected": self.envelope.comparison.holds, "envelope_status": self.envelope.status}
        if self.feedback is not None:
            fb = self.feedback
            out.update({"max_feedback_norm": fb.comparison.measured_max, "feedback_bound": fb.comparison.bound_max,
                        "feedback_bound_respected": fb.comparison.holds, "feedback_bound_status": fb.status,
                        "initial_lyapunov_level_max": self.initial_lyapunov_level_max,
                        "initial_error_admitted": bool(self.initial_lyapunov_level_max < 1.0)})
        return out


@dataclass(frozen=True)
class TrackingChecks:
    """Every robot of a tracking run; ``reason`` when there is nothing to check (K uncertified)."""

    robots: tuple[TrackingRobotCheck, ...]
    applicable: bool
    reason: str = ""

    @property
    def rows(self) -> list[V.BoundCheck]:
        return [row for r in self.robots for row in r.rows]

    def to_dict(self) -> dict:
        if not self.robots:
            return {"applicable": False, "reason": self.reason}
        table = {"applicable": self.applicable, "robots": [r.to_dict() for r in self.robots]}
        table.update({k: v for k, v in table["robots"][0].items() if k != "robot"})  # robot 1, flat, as before
        return table


def tracking_checks(ds: xr.Dataset, scenario, cert, run: list[str], noise=None, ncert=None) -> TrackingChecks:
    """Measured against certified for a tracking run, per robot and batch member.

    Without noise: Theorem 2.1's envelope ‖e(t)‖ ≤ √(e₀ᵀPe₀/λ_min(P))·e^{−αt/2} and, for
    Theorem 2.2, ‖Ke‖ < η where e₀ᵀPe₀ < 1.  With noise: the comparison bound of
    :mod:`cortege.analysis.comparison` with the noise terms of (K, P) (route 4 when Theorem 2.3
    certifies K), and the feedback bound ‖KP^{−1/2}‖√(sup W) + sup‖Kδ‖.  (Theorem 2.3's
    Monte Carlo against (2.33) is :func:`noise_check`.)
    run : the run-wide reasons no bound applies (:func:`cortege.analysis.verdict.run_reasons`).
    """
    if not cert.certified:
        return TrackingChecks((), False, "the gain is not certified; there is no bound to check")
    t = ds["time"].values
    e = ds["e_norm"].values  # (T, batch, robot)
    e0 = _initial_errors(ds)
    scale = V.formation_scale(None, scenario.design.mu1)
    V0 = cert.lyapunov_level(e0)  # (batch, robot)
    fb = ds["u_fb_norm"].values
    if noise is None:
        env = cert.error_envelope(e0, t)  # (T, batch, robot)
        name = ENVELOPE_2_1
        fb_bound, fb_why = cert.spec.eta, ([] if np.all(V0 < 1.0) else [
            f"the initial error is outside Theorem 2.2's admitted set (e₀ᵀPe₀ = {float(V0.max()):.3g} ≥ 1)"])
    else:
        b = ncert.spec.b if ncert is not None and ncert.certified else None
        terms = noise_terms(cert.K, cert.P, noise, b)
        W = lyapunov_comparison(t, V0.ravel(), cert.spec.alpha, cert.P, noise=terms).reshape(t.shape + V0.shape)
        env = error_from_level(W, cert.P)[0]
        name = NOISE_ENVELOPE
        fb_bound = feedback_gain_bound(cert.K, cert.P) * np.sqrt(W) + terms.input  # (T, batch, robot)
        fb_why = []
    window = _window(ds, scenario.simulation.steady_state_fraction)
    robots = []
    for r in range(e.shape[2]):
        steady = float(env[window, :, r].max())
        row = V.check(name, r + 1, e[..., r], env[..., r], reasons=run, scale=scale, shown=steady, unit=" m")
        frow, level = None, None
        if cert.theorem == "2.2":
            fbb = fb_bound if np.ndim(fb_bound) == 0 else fb_bound[..., r]
            frow = V.check(ETA_2_2 if noise is None else
                           "‖Kẽ(t)‖ within the certified feedback bound", r + 1, fb[..., r], fbb,
                           reasons=run + fb_why, unit=" m/s²")
            level = float(V0[:, r].max())
        robots.append(TrackingRobotCheck(r + 1, row, frow, level))
    return TrackingChecks(tuple(robots), not run)


# --------------------------------------------------------------------------- noise Monte Carlo (Theorem 2.3)
@dataclass(frozen=True)
class NoiseCheck:
    """A noisy tracking run against a :class:`~cortege.design.noise.NoiseCertificate`: the
    steady-state error of every realisation against (2.33) on the noise's support, every sample
    against Lemma 2.1's envelope (both None when the gain is not certified for the noise)."""

    target: str
    robot: int
    window: tuple[float, float]
    steady_state_error: dict  # the distribution over the batch (:func:`cortege.analysis.metrics.distribution`)
    certified: bool
    steady: V.BoundCheck | None = None
    envelope: V.BoundCheck | None = None
    bound: float | None = None  # (2.33) as certified
    bound_on_noise_support: float | None = None
    runs_above_bound: int | None = None
    applicable: bool = True

    @property
    def rows(self) -> list[V.BoundCheck]:
        return [] if self.steady is None else [self.steady, self.envelope]

    @property
    def ratio_max_to_bound(self) -> float | None:
        """The worst realisation's steady-state error over (2.33)."""
        return None if self.bound is None else self.steady_state_error["max"] / self.bound

    @property
    def holds(self) -> bool:
        return self.steady is not None and self.steady.comparison.holds and self.envelope.comparison.holds

    @property
    def status(self) -> str:
        """holds / violated, or "not applicable" (the run's reasons, or no certified bound at all)."""
        if self.steady is None or not self.applicable:
            return "not applicable"
        return "holds" if self.holds else "violated"

    def to_dict(self) -> dict:
        out = {"target": self.target, "robot": self.robot, "steady_state_window_s": list(self.window),
               "steady_state_error": self.steady_state_error, "certified": self.certified}
        if self.steady is None:
            out["reason"] = "the gain is not certified for this noise; there is no bound to check"
            return out
        worst = self.steady_state_error["max"]
        out.update({
            "bound": self.bound,
            "bound_on_noise_support": self.bound_on_noise_support,
            "ratio_max_to_bound": self.ratio_max_to_bound,
            "ratio_max_to_bound_on_support": worst / self.bound_on_noise_support,
            "runs_above_bound_in_steady_state": self.runs_above_bound,
            "runs_above_support_bound_in_steady_state": self.steady.comparison.violations,
            "samples_above_envelope": self.envelope.comparison.violations,
            "max_error_to_envelope_ratio": self.envelope.comparison.ratio,
            "bound_respected": self.holds,
            "bound_status": self.status,
        })
        return out


def noise_check(ds: xr.Dataset, certificate, noise, steady_state_fraction: float, robot: int = 0,
                reasons=()) -> NoiseCheck:
    """Monte-Carlo check of a noisy run against a :class:`~cortege.design.noise.NoiseCertificate`.

    Per batch member (one noise realisation each) the largest ‖e_p‖ (‖e_v‖ for a velocity
    certificate) over the steady-state window; their distribution beside the certified bound
    (2.33), the same certificate evaluated on the noise's support
    (:meth:`~cortege.design.noise.NoiseCertificate.bound_for`), and every recorded sample against
    Lemma 2.1's envelope over time; not applicable for ``reasons``.
    """
    t = ds["time"].values
    window = _window(ds, steady_state_fraction)
    names = ("ex", "ey") if certificate.spec.target == "position" else ("evx", "evy")
    err = np.hypot(ds[names[0]].values[:, :, robot], ds[names[1]].values[:, :, robot])  # (T, batch)
    steady = err[window].max(axis=0)
    common = {"target": certificate.spec.target, "robot": robot + 1, "window": (float(t[window][0]), float(t[-1])),
              "steady_state_error": distribution(steady), "certified": certificate.certified}
    if not certificate.certified:
        return NoiseCheck(**common)
    e0 = _initial_errors(ds)[:, robot]
    env = certificate.envelope(e0, t, noise)  # (T, batch)
    tight = certificate.bound_for(noise)
    unit = " m" if certificate.spec.target == "position" else " m/s"
    steady_row = V.check(STEADY_2_33.format(names[0][1:]), robot + 1, steady,
                         tight, reasons=reasons, unit=unit, rtol=0.0, atol=0.0)
    env_row = V.check(LEMMA_2_1, robot + 1, err, env, reasons=reasons, unit=unit)
    return NoiseCheck(**common, steady=steady_row, envelope=env_row, bound=certificate.bound,
                      bound_on_noise_support=tight, runs_above_bound=int(np.sum(steady >= certificate.bound)),
                      applicable=not reasons)


# --------------------------------------------------------------------------- platoon (Chapter 3)
@dataclass(frozen=True)
class PlatoonRobotCheck:
    """One robot of a platoon: ‖e‖ and ‖e_p‖ against its certified envelope, ‖u‖ against its
    guaranteed input bound, with ρ and the numbers the run reports beside them."""

    robot: int
    rho: float
    input_bound: float
    thesis_input_bound: float | None  # η + ρ as Theorem 3.2 states it
    envelope: V.BoundCheck
    position: V.BoundCheck
    input: V.BoundCheck
    steady_state_envelope: float
    fraction_outside_layer: float | None
    u_total_variation_per_s: float

    @property
    def rows(self) -> tuple[V.BoundCheck, ...]:
        return self.envelope, self.position, self.input

    def to_dict(self) -> dict:
        return {
            "robot": self.robot,
            "rho": finite_or_none(self.rho),
            "guaranteed_max_u_norm": finite_or_none(self.input_bound),
            "thesis_bound_eta_plus_rho": self.thesis_input_bound,
            "measured_max_u_norm": self.input.comparison.measured_max,
            "input_bound_respected": self.input.comparison.holds,
            "input_bound_status": self.input.status,
            "max_error_to_envelope_ratio": self.envelope.comparison.ratio,
            "max_position_error_to_envelope_ratio": self.position.comparison.ratio,
            "envelope_respected": self.envelope.comparison.holds and self.position.comparison.holds,
            "envelope_status": self.envelope.status,
            "steady_state_envelope": finite_or_none(self.steady_state_envelope),
            "fraction_of_steps_outside_layer": self.fraction_outside_layer,
            "u_total_variation_per_s": self.u_total_variation_per_s,
        }


@dataclass(frozen=True)
class PlatoonChecks:
    robots: tuple[PlatoonRobotCheck, ...]
    min_speed: float
    saturation_active: bool
    per_batch_member: bool

    @property
    def rows(self) -> list[V.BoundCheck]:
        return [row for r in self.robots for row in r.rows]

    @property
    def all_envelopes_respected(self) -> bool:
        return all(r.envelope.comparison.holds and r.position.comparison.holds for r in self.robots)

    def to_dict(self) -> dict:
        return {"robots": [r.to_dict() for r in self.robots],
                "all_input_bounds_respected": all(r.input.comparison.holds for r in self.robots),
                "all_envelopes_respected": self.all_envelopes_respected, "min_speed": self.min_speed,
                "saturation_active": self.saturation_active, "per_batch_member": self.per_batch_member}


#: why a follower's Chapter 3 bounds do not apply with an adaptive robust gain
ADAPTIVE_REASON = ("the followers' robust gain is adaptive (Θ̂ᵢ of Section 5.2): Theorems 3.1–3.2 certify a fixed ρ, "
                   "and the thesis proposes the adaptive law without a proof")


def platoon_checks(ds: xr.Dataset, design, trajectory, scenario, member_index: np.ndarray | None,
                   noise_terms: list | None, run: list[str]) -> PlatoonChecks:
    """Measured against guaranteed, robot by robot and batch member by batch member.

    design : the :class:`cortege.design.platoon.PlatoonDesign` (its envelopes per distinct
        initial state, ρ and input bound per robot).
    member_index : shape (batch,), which of the design's distinct initial states each member has
        (:func:`cortege.runs.platoon.member_initial_errors`); default: all the first.
    noise_terms : the per-robot noise terms the design accounted for (None without noise).
    run : the run-wide reasons no bound applies (:func:`cortege.analysis.verdict.run_reasons`).
    A robot's bounds do not apply when its gain is uncertified, when its ρ rests on a predecessor
    whose bound is unproven, when its predecessor's measured ‖u‖ exceeds ρ (Assumption 3.2
    fails in the run) or when noise is present but not in the bound.
    """
    batch = ds.sizes["batch"]
    idx = np.zeros(batch, dtype=int) if member_index is None else np.asarray(member_index)
    env_e, env_p = design.envelopes(per_member=True)  # (T, m, n): member b's is [:, idx[b]]
    dims = ("time", "batch", "robot")
    e, ex, ey, u = (ds[n].transpose(*dims).values for n in ("e_norm", "ex", "ey", "u_norm"))  # (T, batch, n)
    window = _window(ds, scenario.simulation.steady_state_fraction)
    offsets = scenario.build_offsets()
    scales = [V.formation_scale(offsets, scenario.design.mu1)] + \
        [V.formation_scale(offsets, scenario.followers.mu1)] * (design.n_robots - 1)
    steps = trajectory.n_steps * trajectory.batch
    outside = trajectory.counts.get("outside_layer")
    policy = scenario.followers.spacing.policy
    adaptive = scenario.followers.robust_gain
    robots = []
    upstream_ok, prev_input = True, None
    for i, lk in enumerate(design.links):
        cert = lk.certificate
        why = list(run)
        if not cert.certified:
            why.append(f"Theorem {cert.theorem} does not certify this robot's gain")
        elif not upstream_ok:
            why.append("its ρ is the input bound of a predecessor whose bound is not certified (see the ρ chain)")
        if prev_input is not None and not prev_input.holds:
            why.append(f"Assumption 3.2 fails in this run: the predecessor's measured max ‖u‖ = "
                       f"{prev_input.measured_max:.4g} exceeds ρ = {lk.rho:.4g}")
        accounted = noise_terms is not None and noise_terms[i] is not None
        why.append(V.noise_reason(scenario, accounted))
        if i > 0 and policy != "constant":
            why.append(f"Chapter 3's envelopes and input bounds assume constant spacing; under policy '{policy}' "
                       "the followers are certified for string stability (and decay) only")
        if i > 0 and adaptive is not None:
            why.append(ADAPTIVE_REASON)
        # one robot at a time: temporaries of (T, batch), not of the whole recording
        env_ei, env_pi = env_e[:, idx, i], env_p[:, idx, i]  # (T, batch)
        steady = float(env_ei[window].max())
        env_row = V.check(CHAIN_ENVELOPE, lk.robot, e[..., i], env_ei, reasons=why,
                          scale=scales[i], shown=steady, unit=" m")
        steady_p = float(env_pi[window].max())
        pos_row = V.check(CHAIN_POSITION, lk.robot, np.hypot(ex[..., i], ey[..., i]),
                          env_pi, reasons=why, scale=scales[i], shown=steady_p, unit=" m")
        own = [] if lk.valid or not cert.certified else [
            f"the 'thesis' ρ rule needs sup V < 1 for Theorem 3.2 (ii); its comparison bound gives sup W = "
            f"{lk.level_sup:.3g}"]
        input_row = V.check(CHAIN_INPUT, lk.robot, u[..., i], lk.input_bound,
                            reasons=why + own, unit=" m/s²")
        prev_input = input_row.comparison
        upstream_ok = upstream_ok and lk.valid
        robots.append(PlatoonRobotCheck(
            lk.robot, lk.rho, lk.input_bound, lk.thesis_input_bound, env_row, pos_row, input_row, steady,
            None if i == 0 or outside is None else float(outside[:, i].sum() / steps),
            float(trajectory.variation["u"][:, i].max() / (trajectory.n_steps * trajectory.dt))))
    return PlatoonChecks(tuple(robots), min_abs(ds["v"].values),
                         any(int(c.sum()) > 0 for k, c in trajectory.counts.items() if k != "outside_layer"),
                         bool(member_index is not None and np.unique(idx).size > 1))


@dataclass(frozen=True)
class PlatoonNoiseRobot:
    """One robot of a noisy platoon: the steady-state ‖e_p‖ of every realisation against the
    design's certified bound (and the bound Remark 3.3 claims, for the followers)."""

    robot: int
    steady_state_error: dict
    certified_bound: float
    ultimate_bound: float
    runs_above_certified_bound: int
    thesis_remark_3_3_bound: float | None = None
    runs_above_thesis_bound: int | None = None

    def to_dict(self) -> dict:
        worst = self.steady_state_error["max"]
        out = {"robot": self.robot, "steady_state_error": self.steady_state_error,
               "certified_bound": self.certified_bound, "ultimate_bound": self.ultimate_bound,
               "runs_above_certified_bound": self.runs_above_certified_bound,
               "ratio_max_to_certified_bound": worst / self.certified_bound if self.certified_bound > 0 else None}
        if self.thesis_remark_3_3_bound is not None:
            out["thesis_remark_3_3_bound"] = self.thesis_remark_3_3_bound
            out["runs_above_thesis_bound"] = self.runs_above_thesis_bound
        return out


@dataclass(frozen=True)
class PlatoonNoiseCheck:
    window: tuple[float, float]
    robots: tuple[PlatoonNoiseRobot, ...]

    @property
    def all_bounds_respected(self) -> bool:
        return all(r.runs_above_certified_bound == 0 for r in self.robots)

    def to_dict(self) -> dict:
        return {"steady_state_window_s": list(self.window), "robots": [r.to_dict() for r in self.robots],
                "all_bounds_respected": self.all_bounds_respected}


def platoon_noise_check(ds: xr.Dataset, design, steady_state_fraction: float,
                        claimed: float | None) -> PlatoonNoiseCheck:
    """Per robot: the steady-state ‖e_p‖ of every noise realisation against the certified bounds.

    ``certified_bound`` is the largest ‖e_p‖ bound of the design's envelope over the
    steady-state window (rigorous at every sample), ``ultimate_bound`` its limit for
    t → ∞; ``claimed`` is the bound the thesis's Remark 3.3 states for every follower
    ((2.33) of the follower's certificate), which omits the robust term's noise terms.
    """
    t = ds["time"].values
    window = _window(ds, steady_state_fraction)
    _, env_p = design.envelopes()
    dims = ("time", "batch", "robot")
    ex, ey = (ds[n].transpose(*dims).values[window] for n in ("ex", "ey"))  # the window only
    steady = np.hypot(ex, ey).max(axis=0)  # (batch, n)
    robots = []
    for i, lk in enumerate(design.links):
        bound = float(env_p[window, i].max())
        _, ult = error_from_level(np.array(lk.ultimate_level), lk.certificate.P)
        thesis = claimed if i > 0 else None
        robots.append(PlatoonNoiseRobot(
            lk.robot, distribution(steady[:, i]), bound, float(ult), int(np.sum(steady[:, i] > bound)), thesis,
            None if thesis is None else int(np.sum(steady[:, i] > thesis))))
    return PlatoonNoiseCheck((float(t[window][0]), float(t[-1])), tuple(robots))


# --------------------------------------------------------------------------- delayed platoon (Chapter 4)
@dataclass(frozen=True)
class DelayedRobotCheck:
    """One robot of a delayed platoon: ‖e(t)‖ against its certified envelope and, for a follower,
    ρ and the radius its error converges to — (4.14), or with switching (4.29)/(4.34)."""

    robot: int
    envelope: V.BoundCheck
    steady_state_envelope: float
    steady_state_error: float
    rho: float | None = None
    radius_4_14: float | None = None  # Theorem 4.1 (without switching: the radius that applies)
    switching: bool = False
    radius_4_29: float | None = None  # Theorem 4.2 at the schedule's smallest spacing
    average_dwell: bool = False  # Theorem 4.3 asked for (the radius may still not apply: None)
    radius_4_34: float | None = None
    vacuous_above: float | None = None  # the formation scale a radius is vacuous above

    def radius_that_applies(self) -> tuple[str, float] | None:
        """(name, value) of the radius the error converges to in this run: (4.34) with an average
        dwell time, (4.29) with a dwell time (switching), else Theorem 4.1's (4.14)."""
        for name, value in (("(4.34)", self.radius_4_34), ("(4.29)", self.radius_4_29),
                            ("(4.14)", None if self.switching else self.radius_4_14)):
            if value is not None:
                return name, value
        return None

    @property
    def radius_vacuous(self) -> bool | None:
        shown = self.radius_that_applies()
        return None if shown is None or self.vacuous_above is None else bool(shown[1] > self.vacuous_above)

    def to_dict(self) -> dict:
        out = {"robot": self.robot, "max_error_to_envelope_ratio": self.envelope.comparison.ratio,
               "envelope_respected": self.envelope.comparison.holds, "envelope_status": self.envelope.status,
               "steady_state_envelope": self.steady_state_envelope, "steady_state_error": self.steady_state_error}
        if self.rho is None:
            return out
        out["rho"] = self.rho
        out["radius_4_14_without_switching" if self.switching else "radius_4_14"] = self.radius_4_14
        if self.radius_4_29 is not None:
            out["radius_4_29"] = self.radius_4_29
        if self.average_dwell:
            out["radius_4_34"] = self.radius_4_34
        if self.radius_vacuous is not None:
            out["radius_vacuous"] = self.radius_vacuous
        return out


@dataclass(frozen=True)
class DelayedChecks:
    robots: tuple[DelayedRobotCheck, ...]
    saturation_active: bool
    min_speed: float
    per_batch_member: bool

    @property
    def rows(self) -> list[V.BoundCheck]:
        return [r.envelope for r in self.robots]

    @property
    def all_envelopes_respected(self) -> bool:
        return all(r.envelope.comparison.holds for r in self.robots)

    def to_dict(self) -> dict:
        return {"robots": [r.to_dict() for r in self.robots], "all_envelopes_respected": self.all_envelopes_respected,
                "saturation_active": self.saturation_active, "min_speed": self.min_speed,
                "per_batch_member": self.per_batch_member}


def delayed_checks(ds: xr.Dataset, certification, trajectory, scenario, switching: dict | None,
                   run: list[str]) -> DelayedChecks:
    """Measured against certified, per robot and batch member (as :func:`platoon_checks`):
    each robot's ‖e(t)‖ against the envelope of :func:`cortege.runs.delayed.certify_delayed`
    (the leader's from Theorem 2.1 or its noisy comparison bound, the followers' from Theorem 4.1
    with switching), not applicable where the predecessor's measured ‖u‖ exceeds its ρ.
    ``switching``: the run's switching summary (its radii (4.29)/(4.34) per follower), or None.
    """
    dc = certification
    e = ds["e_norm"].values  # (T, batch, n)
    u = ds["u_norm"].values
    window = _window(ds, scenario.simulation.steady_state_fraction)
    env = dc.member_envelope[:, dc.member_index]  # (T, batch, n)
    scale_lead = V.formation_scale(scenario.build_offsets(), scenario.design.mu1)
    scale = V.formation_scale(scenario.build_offsets(), scenario.followers.mu1)
    follow = {r["robot"]: r for r in (switching or {}).get("followers", [])}
    robots = []
    for i in range(e.shape[2]):
        why = list(run)
        if i > 0:
            pred = V.compare(u[..., i - 1], dc.rho[i])
            if not pred.holds:
                why.append(f"Assumption 3.2 fails in this run: the predecessor's measured max ‖u‖ = "
                           f"{pred.measured_max:.4g} exceeds ρ = {dc.rho[i]:.4g}")
        steady = float(env[window, :, i].max())
        name = ENVELOPE_2_1 if i == 0 else ENVELOPE_4_1
        if i == 0 and scenario.noise is not None:
            name = NOISY_LEADER_ENVELOPE
        row = V.check(name, i + 1, e[..., i], env[..., i], reasons=why, scale=scale_lead if i == 0 else scale,
                      shown=steady, unit=" m")
        common = {"robot": i + 1, "envelope": row, "steady_state_envelope": steady,
                  "steady_state_error": float(e[window, :, i].max())}
        if i == 0:
            robots.append(DelayedRobotCheck(**common))
            continue
        sw = follow.get(i + 1, {})
        average = switching is not None and sw.get("radius_4_34") is not None
        ok = average and switching["schedule"].get("satisfies_average_dwell_time", False)
        robots.append(DelayedRobotCheck(
            **common, rho=float(dc.rho[i]), radius_4_14=dc.certificate.radius_for(dc.rho[i] + dc.noise_input),
            switching=switching is not None, radius_4_29=sw.get("radius_4_29"), average_dwell=average,
            radius_4_34=sw["radius_4_34"] if ok else None, vacuous_above=scale))
    return DelayedChecks(tuple(robots), any(int(c.sum()) > 0 for c in trajectory.counts.values()),
                         min_abs(ds["v"].values), bool(np.unique(dc.member_index).size > 1))


def restarted_envelope_rows(ds, certificate, report: SafetyReport, v_min: float, reasons=()) -> list:
    """Theorem 2.1's envelope restarted after each robot's last intervention (a tracking team:
    every robot's error dynamics are its own, so from t₀ on, with u the designed law again,
    ``‖e(t)‖ ≤ √(e(t₀)ᵀPe(t₀)/λ_min(P))·e^{−α(t−t₀)/2}``), one :class:`~.verdict.BoundCheck` per
    robot the filter changed; t₀ is the first recorded sample at or after ``bounds_apply_from_s``
    (worst batch member).  ``reasons``: the run-wide reasons other than the filter's (saturation,
    noise); a robot whose speed falls below ``v_min`` after t₀ gets that as its reason."""
    if not certificate.certified:
        return []
    t = ds["time"].values
    e = np.stack([ds[n].values for n in ("ex", "ey", "evx", "evy")], axis=-1)  # (T, batch, robot, 4)
    speed = np.abs(ds["v"].values)
    rows = []
    for r in report.robots:
        if r.bounds_apply_from_s is None:
            continue  # the filter acted until the end
        k0 = int(np.searchsorted(t, r.bounds_apply_from_s - 1e-9 * max(1.0, r.bounds_apply_from_s)))
        name = (f"{ENVELOPE_2_1} from t = {r.bounds_apply_from_s:g} s (after the filter's last "
                "change)" if r.last_s is not None else
                f"{ENVELOPE_2_1} from t = 0 (the filter never changed this robot's u)")
        if k0 >= t.size - 1:
            continue  # nothing recorded after the last intervention
        i = r.robot - 1
        env = certificate.error_envelope(e[k0, :, i], t[k0:] - t[k0])  # (T', batch)
        why = list(reasons)
        slow = float(speed[k0:, :, i].min())
        if slow < v_min:
            why.append(f"speed fell to {slow:.3g} m/s after t₀, below the floor v_min = {v_min:g}")
        rows.append(V.check(name, r.robot, np.linalg.norm(e[k0:, :, i], axis=-1), env, reasons=why, unit=" m"))
    return rows


def separation_rows(report, trajectory, safety_filter, radius: float) -> list:
    """The safety filter's own guarantee as bound rows: forward invariance of every barrier's
    h ≥ 0 keeps each pair at least Dₛ apart (``Dₛ / min‖pᵢ − pⱼ‖ ≤ 1``) and each robot's disc off
    the obstacles (``(Dₛ/2) / (Dₛ/2 + min clearance) ≤ 1``) — at the recorded samples.

    The guarantee needs a feasible filter at every step (no safe stop: it is not certified), the
    filtered u realised by the robots (the speed floor v_min shrinks the lateral part, saturation
    clips; checked on the recorded samples: the realised ``M(θ, v)[a, ω]`` against the filtered u)
    and every pair starting inside its safe set (h ≥ 0 at t = 0); otherwise the rows say which
    does not hold."""
    from ..model import planar_velocity, u_from_inputs
    from ..safety.barriers import pair_barrier
    from ..safety.neighbours import pairs_within

    why = []
    if report.infeasible_steps:
        why.append(f"the filter had no feasible u on {report.infeasible_steps} robot-steps (their safe stop is not "
                   "certified)")
    out = trajectory.outputs
    filtered = out["u_nominal"] + out["u_correction"]
    realised = u_from_inputs(trajectory.state, out["inputs"])
    gap = np.linalg.norm(realised - filtered, axis=-1)
    off = gap > 1e-6 * (1.0 + np.linalg.norm(filtered, axis=-1))
    if off.any():
        why.append(f"the robots did not realise the filtered u on {100 * float(off.mean()):.3g} % of recorded "
                   f"robot-samples (by up to {float(gap.max()):.3g} m/s²: the speed floor v_min or saturation), "
                   "which the barrier's guarantee assumes")
    x0 = trajectory.state[0]
    a = np.broadcast_to(np.asarray(safety_filter.acceleration, dtype=float), x0.shape[1:2])
    kept = float(safety_filter.radius)  # the distance the barrier keeps (Dₛ + margin)
    starts = []
    for b in range(x0.shape[0]):
        v = planar_velocity(x0[b, :, :4])
        # a pair farther than the filter's own rule for these speeds has h > 0
        i, j = pairs_within(x0[b, :, :2], max(safety_filter.needed_cutoff(v, a), report.cutoff))
        if len(i):
            h, _, _ = pair_barrier(x0[b, i, :2] - x0[b, j, :2], v[i] - v[j], a[i] + a[j], kept, 1.0)
            starts += [(int(i[k]) + 1, int(j[k]) + 1) for k in np.flatnonzero(h < 0)]
    if starts:
        why.append(f"robots {starts[0][0]} and {starts[0][1]} start closing faster than they can brake (h < 0 at "
                   "t = 0), outside the barrier's safe set")
    far = int(report.filter_counters.get("far_active", 0))
    if far and safety_filter.cutoff is not None:
        why.append(f"{far} active constraints came within 0.8 of the given cutoff {safety_filter.cutoff:g} m: a pair "
                   "may have entered it closing faster than it can brake (raise safety.cutoff or leave it to the filter)")
    rows = []
    if np.isfinite(report.min_separation):  # a lone robot has no pair
        rows.append(V.check("closest pair: Dₛ / min ‖pᵢ − pⱼ‖ ≤ 1 (the safety filter's barrier invariance)", None,
                            radius / max(radius + report.min_separation, 1e-300), 1.0, reasons=why))
    if report.min_clearance is not None:
        half = radius / 2
        rows.append(V.check("obstacles: (Dₛ/2) / (Dₛ/2 + min clearance) ≤ 1 (the safety filter's barrier invariance)",
                            None, half / max(half + report.min_clearance, 1e-300), 1.0, reasons=why))
    return rows
