"""Chapter 2 examples: Example 2.1(a) and (b), Theorem 2.2 with the thesis's gain (2.34)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..design import design_tracking, max_certified_alpha, spectral_alpha
from ..pipeline import run_scenario, write_figures
from ..results import write_dataset, write_json
from .report import Comparison, ExampleReport, fmt, gain_pair_text, load_scenario, scenario_path


def example_2_1(case: str, out: Path) -> ExampleReport:
    scenario = load_scenario(scenario_path(f"example-2.1{case}"))
    thesis_run = run_scenario(scenario)  # the thesis's K (2.34), certified against Thm 2.2
    spec = thesis_run.certificate.spec
    own_cert = design_tracking(spec, solver=scenario.design.solver, margin=scenario.design.margin)
    own_design = scenario.design.model_copy(update={"gain": None})
    own_run = run_scenario(scenario.model_copy(update={"design": own_design}), certificate=own_cert)

    out.mkdir(parents=True, exist_ok=True)
    first = {"a": 3, "b": 8}[case]
    names = ["x_tracking", "y_tracking", "velocity_error", "path", "u_norm"]
    paths = write_figures(thesis_run, out, label=f"Example 2.1({case}), thesis K")
    own_paths = write_figures(own_run, out, prefix="cortege_K_", label=f"Example 2.1({case}), cortege K")
    figures = {f"Fig. 2.{first + i} equivalent: {names[i].replace('_', ' ')}": paths[n].name for i, n in enumerate(names)}
    figures["‖e(t)‖ against the certified envelope (thesis K)"] = paths["error_envelope"].name
    figures["‖e(t)‖ against the certified envelope (cortege K)"] = own_paths["error_envelope"].name
    figures["input norm with cortege's K"] = own_paths["u_norm"].name
    write_dataset(out / "run.nc", thesis_run.dataset)
    write_json(out / "summary.json", thesis_run.summary())
    write_json(out / "cortege_K_summary.json", own_run.summary())

    tc, oc = thesis_run.certificate, own_cert
    K = tc.K
    alpha21 = spectral_alpha(K)
    alpha22 = max_certified_alpha(K, spec)
    m, om = thesis_run.metrics, own_run.metrics
    chk, ochk = thesis_run.bound_check, own_run.bound_check
    ref_acc = scenario.build_reference().acceleration_bound()
    eta = spec.eta
    x0 = scenario.robots[0]
    rows = [
        Comparison(
            "gain K (2.34)",
            "k1 = -0.0007, k2 = -0.0469",
            f"Thm 2.2 synthesis: {gain_pair_text(oc.K)} ({oc.solver} {oc.status}, verified: {oc.verification.passed})",
            "differs",
            "Theorem 2.2 is a feasibility LMI with many solutions; compare what each K guarantees (rows below).",
        ),
        Comparison(
            f"thesis K satisfies Thm 2.2 (α = {spec.alpha:g}, η = {eta:g}, μ1 = {spec.mu1:g}, μ2 = {spec.mu2:g})",
            "yes (K obtained from Thm 2.2)",
            f"{'certified' if tc.certified else 'NOT certified'} ({tc.solver} {tc.status}; smallest slack "
            f"{min(c.min_eigenvalue for c in tc.verification.checks):.3g})",
            "matched" if tc.certified else "differs",
            "" if tc.certified else "no P satisfies (2.9), (2.14) and (2.13) for this K at this α",
        ),
        Comparison(
            "decay rate α certified for the thesis K",
            f"α = {spec.alpha:g}",
            f"Thm 2.1 supremum 2·min(−Re λ(A+BK)) = {fmt(alpha21 or 0)}; Thm 2.2 (same η, μ) up to {fmt(alpha22 or 0)}",
            "matched" if alpha22 is not None and alpha22 >= spec.alpha else "differs",
            "cortege certifies a slightly larger rate than the thesis states; both shown",
        ),
        Comparison(
            "ε₀ = 2·10⁻⁹",
            "2e-09",
            f"not used; strictness margin {scenario.design.margin:g}, re-verification rtol {tc.verification.rtol:g}",
            "differs",
            "ε₀ belongs to R_r of Theorem 2.3 (2.23b); it appears nowhere in (2.11)–(2.13).",
        ),
        Comparison(
            "initial position",
            f"({x0.x:g}, {x0.y:g})",
            f"({x0.x:g}, {x0.y:g}); heading {x0.theta:.4g} rad and speed {x0.v:.4g} m/s chosen (thesis silent)",
            "matched",
            "heading and speed are the reference's at t = 0, so e(0) is the pure position offset",
        ),
    ]
    max_u, max_fb = m["max_u_norm"][0], m["max_feedback_norm"][0]
    if max_u < eta:
        rows.append(
            Comparison(
                f"‖u‖ < η = {eta:g} (Fig. 2.{first + 4})",
                "holds",
                f"max ‖u‖ = {fmt(max_u)}, max ‖Ke‖ = {fmt(max_fb)}",
                "matched",
            )
        )
    else:
        rows.append(
            Comparison(
                f"‖u‖ < η = {eta:g} (Fig. 2.{first + 4})",
                "holds",
                f"max ‖u‖ = {fmt(max_u)} > η; max ‖Ke‖ = {fmt(max_fb)} < η",
                "differs",
                f"Theorem 2.2 bounds ‖Ke‖ (the thesis's 'a' in (2.7)), not ‖u‖ = ‖Ke + a_r‖; on this reference "
                f"‖a_r‖ alone reaches {fmt(ref_acc)} > η, so no gain keeps ‖u‖ < η.",
            )
        )
    rows += [
        Comparison(
            f"position tracking achieved (Figs 2.{first}, 2.{first + 1})",
            "yes",
            f"‖e_p‖: {fmt(m['initial_error_norm'][0])} m at t = 0 → {fmt(m['final_position_error'][0])} m at "
            f"t = {scenario.simulation.t_final:g} s",
            "matched" if m["final_position_error"][0] < 1e-2 * m["initial_error_norm"][0] else "differs",
        ),
        Comparison(
            f"velocity error → 0 (Fig. 2.{first + 2})",
            "yes",
            f"steady-state ‖e_v‖ = {fmt(m['steady_state_velocity_error'][0])} m/s",
            "matched" if m["steady_state_velocity_error"][0] < 1e-3 else "differs",
        ),
        Comparison(
            "‖e(t)‖ ≤ √(e₀ᵀPe₀/λ_min P)·e^{−αt/2} (thesis K)",
            "not printed",
            f"max ratio simulated/bound = {fmt(chk.get('max_error_to_envelope_ratio', float('nan')))}",
            "beyond",
            "the envelope Theorem 2.1 implies; ≤ 1 means the simulated error stayed inside it",
        ),
        Comparison(
            "Thm 2.2 hypothesis e₀ᵀPe₀ < 1 (thesis K)",
            "not printed",
            f"e₀ᵀPe₀ = {fmt(chk.get('initial_lyapunov_level_max', float('nan')))}",
            "beyond",
        ),
        Comparison(
            "cortege K: max ‖Ke‖ and envelope ratio",
            "not printed",
            f"max ‖Ke‖ = {fmt(om['max_feedback_norm'][0])} < η; ratio {fmt(ochk.get('max_error_to_envelope_ratio', float('nan')))}; "
            f"‖e_p(T)‖ = {fmt(om['final_position_error'][0])} m",
            "beyond",
        ),
    ]
    notes = (
        f"Simulation: RK4, dt = {scenario.simulation.dt:g} s, {thesis_run.trajectory.n_steps} steps, "
        f"{thesis_run.timings['simulate']:.2f} s; LMI solve {tc.solve_time * 1e3:.1f} ms (certify), "
        f"{oc.solve_time * 1e3:.1f} ms (synthesis).",
    )
    return ExampleReport(f"2.1{case}", f"Example 2.1({case})", tuple(rows), figures, notes)


