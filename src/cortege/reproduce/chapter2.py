"""Chapter 2 examples: Example 2.1(a) and (b), Theorem 2.2 with the thesis's gain (2.34)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..design import design_tracking, max_certified_alpha, spectral_alpha
from ..runs.tracking import run_scenario
from ..io import write_dataset, write_json
from ..scenario import load_scenario, shipped_path
from .report import Comparison, ExampleReport, fmt, gain_pair_text


def example_2_1(case: str, out: Path) -> ExampleReport:
    scenario = load_scenario(shipped_path(f"example-2.1{case}"))
    thesis_run = run_scenario(scenario)  # the thesis's K (2.34), certified against Thm 2.2
    spec = thesis_run.certificate.spec
    own_cert = design_tracking(spec, solver=scenario.design.solver, margin=scenario.design.margin)
    own_design = scenario.design.model_copy(update={"gain": None})
    own_run = run_scenario(scenario.model_copy(update={"design": own_design}), certificate=own_cert)

    out.mkdir(parents=True, exist_ok=True)
    first = {"a": 3, "b": 8}[case]
    names = ["x_tracking", "y_tracking", "velocity_error", "path", "u_norm"]
    paths = thesis_run.write_figures(out, label=f"Example 2.1({case}), thesis K")
    own_paths = own_run.write_figures(out, prefix="cortege_K_", label=f"Example 2.1({case}), cortege K")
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
    nan = float("nan")
    chk = thesis_run.checks.robots[0] if thesis_run.checks.robots else None
    ochk = own_run.checks.robots[0] if own_run.checks.robots else None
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
            f"max ratio simulated/bound = {fmt(chk.envelope.comparison.ratio if chk else nan)}",
            "beyond",
            "the envelope Theorem 2.1 implies; ≤ 1 means the simulated error stayed inside it",
        ),
        Comparison(
            "Thm 2.2 hypothesis e₀ᵀPe₀ < 1 (thesis K)",
            "not printed",
            f"e₀ᵀPe₀ = {fmt(chk.initial_lyapunov_level_max if chk and chk.initial_lyapunov_level_max is not None else nan)}",
            "beyond",
        ),
        Comparison(
            "cortege K: max ‖Ke‖ and envelope ratio",
            "not printed",
            f"max ‖Ke‖ = {fmt(om['max_feedback_norm'][0])} < η; ratio {fmt(ochk.envelope.comparison.ratio if ochk else nan)}; "
            f"‖e_p(T)‖ = {fmt(om['final_position_error'][0])} m",
            "beyond",
        ),
    ]
    notes = (
        f"Simulation: RK4, dt = {scenario.simulation.dt:g} s, {thesis_run.trajectory.n_steps} steps, "
        f"{thesis_run.timings['simulate']:.2f} s; LMI solve {tc.solve_time * 1e3:.1f} ms (certify), "
        f"{oc.solve_time * 1e3:.1f} ms (synthesis).",
    )
    return ExampleReport(f"2.1{case}", f"Example 2.1({case})", tuple(rows), figures, notes, verdict=thesis_run.verdict.headline(), status=thesis_run.verdict.status)




def _mc_text(mc) -> str:
    d = mc.steady_state_error
    return (f"max {fmt(d['max'])} m over {d['runs']} realisations (median {fmt(d['quantiles']['q50'])}, "
            f"q99 {fmt(d['quantiles']['q99'])})")


def example_2_2(out: Path) -> ExampleReport:
    """Theorem 2.3 on the ramp with uniform, non-zero-mean noise (Figs 2.13–2.15).

    Runs the scenario's well-posed design and the thesis's K as 1000-realisation batches,
    and solves the thesis's formulation, the given-K certification and the b search
    beside them.
    """
    from ..design.noise import (
        NoiseSpec, certify_noise_gain, design_noise, min_feasible_b, search_b, steady_offset,
    )

    scenario = load_scenario(shipped_path("example-2.2"))
    noise = scenario.noise.build()
    d = scenario.design
    spec = NoiseSpec(d.alpha, d.b, noise.delta_p, noise.delta_v)
    K_thesis = np.hstack((-1.6724 * np.eye(2), -0.7615 * np.eye(2)))

    own = run_scenario(scenario)  # well-posed synthesis at b = 1.55
    as_written = design_noise(spec, formulation="thesis", eps0=d.eps0, weights=d.weights)
    rescaled = design_noise(spec, formulation="thesis", eps0=1e-6, weights=d.weights)
    at_155 = certify_noise_gain(K_thesis, spec)
    b_min = min_feasible_b(spec, K=K_thesis, b_range=(1.0, 3.0))
    thesis_search = search_b(spec, K=K_thesis, b_range=(1.0, 10.0))
    best_thesis = thesis_search.best
    wp_search = search_b(spec, b_range=(0.1, 10.0))
    thesis_design = d.model_copy(update={"gain": [-1.6724, -0.7615], "b": best_thesis.spec.b})
    thesis_run = run_scenario(scenario.model_copy(update={"design": thesis_design}))
    velocity = certify_noise_gain(K_thesis, NoiseSpec(d.alpha, best_thesis.spec.b, noise.delta_p, noise.delta_v,
                                                      "velocity"))

    out.mkdir(parents=True, exist_ok=True)
    paths = thesis_run.write_figures(out, label="Example 2.2, thesis K")
    own_paths = own.write_figures(out, prefix="cortege_K_", label="Example 2.2, cortege K", only=("noise_monte_carlo",))
    write_dataset(out / "run.nc", thesis_run.dataset)
    write_json(out / "summary.json", thesis_run.summary())
    write_json(out / "cortege_K_summary.json", own.summary())
    figures = {
        "Fig. 2.13 equivalent: position error (thesis K, 50 of 1000 realisations)": paths["position_error"].name,
        "Fig. 2.14 equivalent: velocity error (thesis K)": paths["velocity_error"].name,
        "Fig. 2.15 equivalent: path in the plane (thesis K)": paths["path"].name,
        "‖e_p(t)‖ of 1000 realisations against the bound (thesis K)": paths["noise_monte_carlo"].name,
        "‖e_p(t)‖ of 1000 realisations against the bound (cortege K)": own_paths["noise_monte_carlo"].name,
    }

    mc_t, mc_o = thesis_run.monte_carlo, own.monte_carlo
    offset = steady_offset(K_thesis, noise.mean)
    K_ratio = abs(as_written.K[0, [0, 2]] / K_thesis[0, [0, 2]] - 1).max()
    rows = [
        Comparison(
            "gain K, Theorem 2.3 as written (α = 0.04, b = 1.55, Ω = (−1, −2, 1), ε₀ = 2e-9)",
            "k1 = -1.6724, k2 = -0.7615",
            f"{gain_pair_text(as_written.K)} ({as_written.solver} {as_written.status}, verified "
            f"{as_written.verification.passed}); R at {as_written.cap_ratio():.3f} of the ε₀ cap",
            "matched" if K_ratio < 0.01 and as_written.certified else "differs",
            f"within {K_ratio:.1%}; but see the next row: at ε₀ = 2e-9 the variables are ~5e8 and the solver "
            "stops at a feasible, suboptimal point — the printed K reflects that numerical path",
        ),
        Comparison(
            "Theorem 2.3 as written with ε₀ = 1e-6 (the same problem up to scale)",
            "not in the thesis",
            f"{gain_pair_text(rescaled.K)}, bound {fmt(rescaled.bound)} ({'certified' if rescaled.certified else 'NOT certified'}); "
            f"β2 = {rescaled.beta2:.4g} vs {as_written.beta2:.4g} at ε₀ = 2e-9",
            "beyond",
            "(2.28) and R_l ≺ R are homogeneous, so the optimum only rescales with 1/ε₀; well-scaled, the "
            "solver reaches it, and K is not the printed one — the thesis's objective does not pin K down",
        ),
        Comparison(
            "steady-state position bound (2.33), Theorem 2.3 as written at b = 1.55",
            "9.7e-03",
            f"{fmt(as_written.bound)} with Δ_ep = {noise.delta_p:.3g} m², Δ_ev = {noise.delta_v:.3g} m²/s² "
            f"(β1 = {as_written.beta1:.4g}, β2 = {as_written.beta2:.4g}, γ1 = {as_written.gamma1:.4g})",
            "differs",
            f"the thesis prints neither Δ nor β, γ; (9.7e-3/{fmt(as_written.bound)})² = "
            f"{(9.7e-3 / as_written.bound) ** 2:.2f}, i.e. its Δ is about twice the max ‖δ‖² of this noise",
        ),
        Comparison(
            "thesis K certified by Theorem 2.3 at b = 1.55",
            "yes (obtained from it)",
            f"{'certified' if at_155.certified else 'NOT certified'} ({at_155.solver} {at_155.status}); "
            f"smallest b certifying it: {f'{b_min:.6g}' if b_min else 'none in [1, 3]'}",
            "matched" if at_155.certified else "differs",
            "the printed K (rounded to 4 digits) sits on the feasibility boundary of (2.28) at b ≈ 1.55",
        ),
        Comparison(
            "bound certified for the thesis K (best b)",
            "9.7e-03",
            f"{fmt(best_thesis.bound)} at b = {best_thesis.spec.b:.5g} (same certificate on the noise's box: "
            f"{fmt(best_thesis.bound_for(noise))})",
            "beyond",
            "Theorem 2.3's smallest bound for the printed K, by the given-K LMI in R",
        ),
        Comparison(
            "well-posed synthesis at b = 1.55 (γ1 = 1, minimise the bound)",
            "not in the thesis",
            f"{gain_pair_text(own.noise_certificate.K)}, bound {fmt(own.noise_certificate.bound)}",
            "beyond",
            "tighter than the thesis's formulation at the same b (its feasible set contains the thesis's)",
        ),
        Comparison(
            "well-posed synthesis, best b in [0.1, 10]",
            "b = 1.55 fixed",
            f"bound {fmt(wp_search.best.bound)} at b = {wp_search.best.spec.b:.4g}, {gain_pair_text(wp_search.best.K)}"
            + (" — at the edge of the range" if wp_search.at_edge else ""),
            "beyond",
            "the bound keeps falling with b while K grows (k1 ≈ −400 near b = 25), so b's range must be explicit",
        ),
        Comparison(
            "simulated steady-state position error (thesis K)",
            "≈ 5e-03",
            _mc_text(mc_t),
            "differs",
            f"with e(0) = 0 the error is the offset of the noise's mean, −(A+BK)⁻¹BKδ̄ = {fmt(np.linalg.norm(offset[:2]))} m "
            "(exact), plus a ripple; 5e-3 m is about ten times what this noise can cause in steady state",
        ),
        Comparison(
            "bound ≥ simulated error in steady state, all realisations (thesis K)",
            "yes (9.7e-3 > 5e-3)",
            f"{mc_t.runs_above_bound} of {mc_t.steady_state_error['runs']} runs above; "
            f"ratio max/bound = {fmt(mc_t.ratio_max_to_bound)}; {mc_t.envelope.comparison.violations} samples above "
            "Lemma 2.1's envelope",
            "matched" if mc_t.holds else "differs",
        ),
        Comparison(
            "cortege K: simulated error against its bound",
            "not in the thesis",
            f"{_mc_text(mc_o)}; ratio max/bound = {fmt(mc_o.ratio_max_to_bound)}; "
            f"{mc_o.runs_above_bound} runs above",
            "beyond",
        ),
        Comparison(
            "steady-state velocity bound (Remark 2.1), thesis K",
            "not printed",
            f"{fmt(velocity.bound)} m/s at b = {velocity.spec.b:.5g} ({'certified' if velocity.certified else 'NOT certified'}); "
            f"simulated max {fmt(thesis_run.metrics['steady_state_velocity_error'][0])} m/s",
            "beyond",
        ),
    ]
    notes = (
        f"Monte Carlo: {mc_t.steady_state_error['runs']} noise realisations in one batched RK4 run "
        f"(dt = {scenario.simulation.dt:g} s, {thesis_run.trajectory.n_steps} steps): {thesis_run.timings['simulate']:.2f} s.",
        "The noise is sampled once per step and held (a sampled sensor); the bounds use only its support.",
    )
    return ExampleReport("2.2", "Example 2.2 (noisy measurements, Theorem 2.3)", tuple(rows), figures, notes, verdict=thesis_run.verdict.headline(), status=thesis_run.verdict.status)
