"""Chapter 4 examples: Example 4.1 (time-varying measurement delay, Theorem 4.1) and
Example 4.2 (switching offsets under the same delay, Theorem 4.2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..signals.delay import ConstantDelay, SinusoidalDelay
from ..runs.delayed import DelayRunResult, run_delayed, simulated_margin
from ..design.delay import DelaySpec, check_given, design_delay, radius
from ..analysis.dwell import constants
from ..io import write_dataset, write_json
from ..scenario import load_scenario, shipped_path
from .report import Comparison, ExampleReport, fmt

#: The thesis's printed solution of (4.12) for Examples 4.1 and 4.2 (4.40).
THESIS_P = np.array([[227.3297, 0, 71.2285, 0], [0, 227.3297, 0, 71.2285],
                     [71.2285, 0, 78.0058, 0], [0, 71.2285, 0, 78.0058]])
THESIS_VARSIGMA1, THESIS_DELTA1, THESIS_DELTA2 = 1.7269e3, 3.4201e3, 9.0
THESIS_SIGMA, THESIS_VARSIGMA = 0.5789, 3.8730e-4


def _run(example: str, out: Path, margins: bool) -> DelayRunResult:
    r = run_delayed(load_scenario(shipped_path(f"example-{example}")), margins=margins)
    out.mkdir(parents=True, exist_ok=True)
    write_dataset(out / "run.nc", r.dataset)
    write_json(out / "summary.json", r.summary())
    return r


def _tuple_rows(r: DelayRunResult) -> list[Comparison]:
    spec = r.certificate.spec
    K = r.follower.K
    given = check_given(K, spec, THESIS_P, THESIS_VARSIGMA1, THESIS_DELTA1, THESIS_DELTA2)
    free = check_given(K, spec, THESIS_P, THESIS_VARSIGMA1, THESIS_DELTA1, None)
    return [
        Comparison(
            "printed (P, ς1, δ1, δ2 = 9) satisfy (4.12) for some Q, Z, N",
            "yes (solution of (4.12))",
            f"{given['status']}: {'satisfied' if given['satisfies_4_12'] else 'no Q, Z1, Z2, N make 𝔼 ≺ 0'}",
            "matched" if given["satisfies_4_12"] else "differs",
            "" if given["satisfies_4_12"] else "with δ2 = 9 the block −hδ2I cannot absorb hN (DESIGN.md)",
        ),
        Comparison(
            "printed (P, ς1, δ1) with δ2 free",
            "—",
            f"{free['status']}; " + (f"feasible with δ2 = {fmt(free['delta2'])}, re-verified {free.get('verified')}"
                                     if free["status"] == "optimal" else "infeasible"),
            "beyond",
            "the printed P, ς1, δ1 are usable (their radius stands) once δ2 is not 9",
        ),
    ]


def example_4_1(out: Path) -> ExampleReport:
    r = _run("4.1", out, margins=True)
    figs = r.write_figures(out, label="Example 4.1")
    c = r.certificate
    spec = c.spec
    feas = design_delay(r.follower.K, spec, tightest=False)
    thesis_r = radius(DelaySpec(spec.alpha, spec.xi, spec.h, spec.b, 0.00125), THESIS_P, THESIS_VARSIGMA1, THESIS_DELTA1)
    m = r.margins
    const = simulated_margin(r.scenario, ConstantDelay, 0.30, 0.42, points=13)
    sinus = simulated_margin(r.scenario, lambda p: SinusoidalDelay(p - 0.1, 0.1, 2.0), 0.30, 0.70, points=17)
    rows = [
        Comparison("delay bounds h, b of τ = 0.15 + 0.1 sin 2t", "h = 0.25, b = 0.2", f"h = {fmt(spec.h)}, b = {fmt(spec.b)}",
                   "matched" if abs(spec.h - 0.25) < 1e-12 and abs(spec.b - 0.2) < 1e-12 else "differs"),
        Comparison("ρ (leader acceleration on the circle)", "0.0013", f"{fmt(r.rho[1])} = 2·0.025²", "matched",
                   "printed rounded; r = 0.0286 needs 0.00125 (DESIGN.md)"),
        Comparison("radius (4.14) from the printed P, ς1, δ1", "r = 0.0286", fmt(thesis_r),
                   "matched" if abs(thesis_r - 0.0286) < 5e-4 else "differs", "the thesis's arithmetic, redone"),
        Comparison("Theorem 4.1 certificate for K = (−4, −3), α = 0.2, ξ = 0.1",
                   "P (4.40), ς1 = 1727, δ1 = 3420",
                   f"feasible point: radius {fmt(feas.radius)}; tightest (P ⪰ I, min ς1 + hδ1): radius {fmt(c.radius)} "
                   f"({c.solver} {c.status}, re-verified {c.verification.passed})",
                   "beyond", "(4.12) is homogeneous: only (ς1 + hδ1)/λ_min(P) matters; cortege minimises it"),
        Comparison("rate λ̄ = ξ/2", "0.05", fmt(c.rate), "matched"),
        *_tuple_rows(r),
        Comparison("simulated ‖e‖ of the follower in steady state vs the radius", "inside B(0.0286)",
                   f"{fmt(r.checks.robots[1].steady_state_error)} (radius {fmt(r.radii()[0])}); whole run inside "
                   f"the certified envelope: {r.checks.all_envelopes_respected} (max ratio "
                   f"{fmt(r.checks.robots[1].envelope.comparison.ratio)})",
                   "matched" if r.checks.all_envelopes_respected else "differs"),
        Comparison("delay margin: LMI (4.12) feasible up to h (b = 0.2)", "not printed", fmt(m["lmi_h_max"]), "beyond"),
        Comparison("delay margin: exact, constant delay", "not printed",
                   f"τ* = {fmt(m['exact_constant_delay'])} s at ω = {fmt(m['crossover_frequency'])} rad/s; simulated: decays at "
                   f"{fmt(const['largest_decaying'])}, grows at {fmt(const['smallest_growing'])}",
                   "beyond", "the characteristic equation det(sI − A − BKe^{−sτ}) = 0, and a batch of simulations"),
        Comparison("'unstable for ‖τ(t)‖ > 0.3'", "unstable above 0.3",
                   f"constant 0.3 s decays (margin {fmt(m['exact_constant_delay'])}); τ = c − 0.1 + 0.1 sin 2t first grows at "
                   f"peak c = {fmt(sinus['smallest_growing']) if sinus['smallest_growing'] else '> 0.7'} "
                   f"(decays at {fmt(sinus['largest_decaying'])})",
                   "differs", "does not reproduce (DESIGN.md): the loop stays stable well above 0.3 s"),
    ]
    figures = {
        "Fig. 4.1 equivalent: relative position along x vs d_x": figs["relative_x"].name,
        "Fig. 4.2 equivalent: relative position along y vs d_y": figs["relative_y"].name,
        "Fig. 4.3 equivalent: leader and follower in the plane": figs["formation"].name,
        "‖e(t)‖ against Theorem 4.1's envelope and radius": figs["error_envelope"].name,
    }
    notes = (f"Simulation {r.timings['simulate']:.2f} s ({r.trajectory.n_steps} RK4 steps, delay line of "
             f"{int(np.ceil(spec.h / r.scenario.simulation.dt)) + 6} samples); Theorem 4.1 {c.solve_time:.2f} s; "
             f"margins {r.timings['margins']:.2f} s.",)
    return ExampleReport("4.1", "Example 4.1 (time-varying measurement delay, Theorem 4.1)", tuple(rows), figures, notes, verdict=r.verdict.headline(), status=r.verdict.status)


def example_4_2(out: Path) -> ExampleReport:
    r = _run("4.2", out, margins=False)
    figs = r.write_figures(out, label="Example 4.2")
    c = r.certificate
    spec = c.spec
    sw = r.switching["followers"][0]
    eps, lam, Td = 3.0, 1.0, 20.0  # the thesis's constants
    args = dict(h=spec.h, alpha=spec.alpha, xi=spec.xi, rho=0.00125, epsilon=eps, lam=lam)
    printed = constants(THESIS_P, THESIS_VARSIGMA1, THESIS_DELTA1, THESIS_DELTA2, sigma=THESIS_SIGMA,
                        varsigma=THESIS_VARSIGMA, **args)
    as_printed = constants(THESIS_P, THESIS_VARSIGMA1, THESIS_DELTA1, THESIS_DELTA2, rule="thesis", **args)
    corrected_thesis_P = constants(THESIS_P, THESIS_VARSIGMA1, THESIS_DELTA1, THESIS_DELTA2, **args)
    own = r.constants[0]
    target = 1.0
    need = own.dwell_for_radius(target)
    rows = [
        Comparison("ς = 1/(ς1 + hδ1)", "3.8730e-04", fmt(1 / (THESIS_VARSIGMA1 + spec.h * THESIS_DELTA1)), "matched"),
        Comparison("r² = 0.1350/(1 − e^{−0.1T}) with the printed σ = 0.5789, ε = 3, λ = 1",
                   "0.1350", fmt(printed.level / printed.lam_min), "matched" if abs(printed.level / printed.lam_min - 0.135) < 5e-4 else "differs",
                   "the thesis's arithmetic of (4.29), redone"),
        Comparison("radius (4.29) for T_d = 20 s, printed σ", "0.3951", fmt(printed.dwell_radius(Td)),
                   "matched" if abs(printed.dwell_radius(Td) - 0.3951) < 5e-4 else "differs"),
        Comparison("σ from (4.24a) as printed (σ ≥ σ1/(λ_min + hδ2σ1), σ1 → (α−ξ)λ_min)", "0.5789",
                   f"{fmt(as_printed.sigma)} (its supremum over σ1 is 1/(hδ2) = {fmt(1 / (spec.h * THESIS_DELTA2))})",
                   "differs", "0.5789 does not follow from (4.24a) for any σ1 > 0"),
        Comparison("σ from the corrected (4.24a) (σ ≤ σ1/(λ_max² + hδ2σ1e^{2λh})), thesis P", "—",
                   f"σ = {fmt(corrected_thesis_P.sigma)}; radius (4.29) at T_d = 20 s: {fmt(corrected_thesis_P.dwell_radius(Td))}",
                   "differs", "the direction of (4.24a) is reversed and it needs λ_max(P)² (DESIGN.md): the radius grows a lot"),
        Comparison("cortege: Theorem 4.1 tightest certificate + corrected σ, ε and λ from the offsets",
                   "r = 0.3951",
                   f"ε = {fmt(own.epsilon)}, λ = {fmt(own.lam)}; radius (4.29) at T_d = {fmt(sw['dwell_time'])} s: "
                   f"{fmt(sw['radius_4_29'])}; its limit for T_d → ∞: {fmt(np.sqrt(own.level / own.lam_min))}",
                   "differs", "certified with the corrected inequalities; far above the printed value"),
        Comparison("smallest dwell time for radius 1 m (cortege constants)", "not asked",
                   f"{fmt(need)} s" if need is not None else "none: no dwell time certifies r = 1 m with these constants",
                   "beyond", "the inverse of (4.29): r ≥ √(C/λ_min(P)) for every dwell time"),
        Comparison("simulated ‖e‖ after the first switch", "inside B(0.3951)",
                   f"max {fmt(sw['simulated_max_error_after_first_switch'])} (at the switch instants "
                   f"{fmt(sw['simulated_max_error_at_switch_instants'] or 0)}); schedule-aware certified envelope respected: "
                   f"{r.checks.all_envelopes_respected} (max ratio {fmt(r.checks.robots[1].envelope.comparison.ratio)})",
                   "differs" if sw["simulated_max_error_after_first_switch"] > 0.3951 else "matched",
                   "each switch makes ḋ jump, and the follower's error (3.5) (relative velocity, no −ḋ) jumps with it: "
                   "the printed ball is left at every switch; cortege's bounds hold"),
        *_tuple_rows(r),
    ]
    figures = {
        "Fig. 4.4 equivalent: relative position along x vs the switching d_x": figs["relative_x"].name,
        "Fig. 4.5 equivalent: relative position along y vs the switching d_y": figs["relative_y"].name,
        "Fig. 4.6 equivalent: leader and follower in the plane": figs["formation"].name,
        "‖e(t)‖ against the schedule-aware certified envelope": figs["error_envelope"].name,
    }
    notes = (f"Switching schedule: {r.switching['schedule']}.", f"Simulation {r.timings['simulate']:.2f} s.")
    return ExampleReport("4.2", "Example 4.2 (switching offsets under delay, Theorem 4.2)", tuple(rows), figures, notes, verdict=r.verdict.headline(), status=r.verdict.status)
