"""Chapter 3 examples: Example 3.1 (Theorem 3.2 on the circle) and Example 3.2 (the
shrinking triangle on the ramp), with ρ along the chain and the string-stability diagnosis."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..design import design_tracking, spectral_alpha
from ..runs.platoon import PlatoonRunResult, run_platoon
from ..io import write_dataset, write_json
from ..scenario import load_scenario, shipped_path
from .report import Comparison, ExampleReport, fmt, gain_pair_text


def _run(example: str, out: Path) -> PlatoonRunResult:
    result = run_platoon(load_scenario(shipped_path(f"example-{example}")))
    out.mkdir(parents=True, exist_ok=True)
    write_dataset(out / "run.nc", result.dataset)
    write_json(out / "summary.json", result.summary())
    return result


def _stability_rows(r: PlatoonRunResult) -> list[Comparison]:
    st = r.stability
    a = st["analysis"]
    rows = [
        Comparison(
            "string stability: peak of |a_follower/a_predecessor|(jω)",
            "not studied",
            f"{fmt(a['peak_gain'])} at {fmt(a['peak_frequency_rad_s'])} rad/s (inside the boundary layer); "
            f"{fmt(a['without_robust_term']['peak_gain'])} with K alone — {st['verdict']}",
            "beyond",
            "predecessor following at constant spacing amplifies disturbances down a long chain",
        )
    ]
    sim = st.get("simulation")
    if sim and sim.get("diverged"):
        rows.append(Comparison("simulated amplification along the chain", "not studied", sim["message"], "beyond"))
    elif sim and "amplification" in sim:
        text = "; ".join(
            f"n = {row['n']}: {fmt(row['simulated_amplification'])} (linear {fmt(row['linear_prediction'])})"
            if row.get("reached", True) and row.get("simulated_amplification") is not None else
            f"n = {row['n']}: {row.get('reason') or 'not reached'}"
            for row in sim["amplification"]
        )
        if sim["linear_regime_until_robot"] < sim["robots"]:
            text += (f"; the growth follows the linear model only up to robot {sim['linear_regime_until_robot']}, "
                     "beyond it the disturbance is no longer small and the ratios are not a gain")
        note = "" if sim["boundary_layer_resolved_by_rk4"] else (
            f"RK4 does not resolve the boundary layer of the long chain (dt·λ up to {fmt(sim['max_dt_times_fastest_mode'])}): "
            "the far followers chatter numerically"
        )
        rows.append(Comparison("simulated amplification follower 2 → n (leader disturbance at the peak frequency)",
                               "not studied", text, "beyond", note))
    return rows


def _chatter_row(r: PlatoonRunResult) -> Comparison:
    res = r.summary()["boundary_layer_resolution"]
    parts = [
        f"robot {row.robot}: {fmt(row.fraction_outside_layer or 0)} of steps outside the layer, "
        f"TV(u)/t = {fmt(row.u_total_variation_per_s)} m/s³"
        for row in r.checks.robots[1:]
    ]
    return Comparison(
        "chattering of the robust law (3.8) at dt = " + f"{r.scenario.simulation.dt:g} s",
        "not discussed",
        "; ".join(parts) + f"; layer resolved by RK4: {res['resolved_by_rk4']} "
        f"(dt·λ max {fmt(max(res['dt_times_fastest_mode']))})",
        "beyond",
        "the switching term −ρ w/‖w‖ chatters in a fixed-step run; cortege measures it with a continuous layer",
    )


def _rho_row(r: PlatoonRunResult, thesis_rho: str) -> Comparison:
    links = r.design.links
    return Comparison(
        "ρ of the followers (Assumption 3.2)",
        thesis_rho,
        f"rule '{r.design.rule}': " + ", ".join(f"ρ{lk.robot} = {fmt(lk.rho)}" for lk in links[1:]),
        "beyond",
        "ρᵢ bounds the predecessor's acceleration, so it is computed along the chain (DESIGN.md)",
    )


def _input_rows(r: PlatoonRunResult, fig: str) -> list[Comparison]:
    rows = []
    for row, lk in zip(r.checks.robots, r.design.links):
        who = "leader" if lk.robot == 1 else f"follower {lk.robot}"
        thesis = "holds" if lk.thesis_input_bound is not None else "not stated"
        bound = f"‖u‖ < η + ρ = {fmt(lk.thesis_input_bound)}" if lk.thesis_input_bound is not None else "certified bound"
        rows.append(
            Comparison(
                f"input bound, {who} ({fig})",
                thesis,
                f"measured max ‖u‖ = {fmt(row.input.comparison.measured_max)}; guaranteed {fmt(lk.input_bound)} "
                f"({bound}; certified {fmt(lk.certified_input_bound)})",
                "matched" if row.input.comparison.holds else "differs",
                "" if row.input.comparison.holds else "the simulated input exceeded its guaranteed bound",
            )
        )
    return rows


def _convergence_rows(r: PlatoonRunResult, figs: str) -> list[Comparison]:
    m = r.metrics
    rows = []
    for i in range(1, r.design.n_robots):
        final = m["final_position_error"][i]
        rows.append(
            Comparison(
                f"follower {i + 1} reaches its offset ({figs})",
                "yes",
                f"‖e_p‖ = {fmt(m['initial_error_norm'][i])} at t = 0 → {fmt(final)} m at t = {r.scenario.simulation.t_final:g} s; "
                f"steady ‖e_v‖ = {fmt(m['steady_state_velocity_error'][i])} m/s",
                "matched" if final < 1e-2 else "differs",
                "" if final < 1e-2 else (
                    "with measurement noise the follower settles at an offset (see the noise rows)"
                    if r.scenario.noise is not None else "the follower has not settled within the horizon"),
            )
        )
    env_ok = r.checks.all_envelopes_respected
    ratios = ", ".join(fmt(row.position.comparison.ratio) for row in r.checks.robots)
    rows.append(
        Comparison(
            "‖e_p(t)‖ inside the certified bound (every robot)",
            "not printed",
            f"max ratio simulated/bound per robot: {ratios}",
            "beyond" if env_ok else "differs",
            "comparison-lemma bound of cortege.analysis.comparison (Cauchy–Schwarz route, tighter than the thesis's Young route)",
        )
    )
    return rows


def example_3_1(out: Path) -> ExampleReport:
    r = _run("3.1", out)
    figs = r.write_figures(out, label="Example 3.1")
    spec = r.follower.spec
    own = design_tracking(spec)
    thesis_K = r.follower.K
    rows = [
        Comparison(
            "follower gain K (Thm 3.2, α = 0.04, η = 0.04, μ1 = 4, μ2 = 0.3)",
            "k1 = -0.0007, k2 = -0.0420",
            f"cortege synthesis: {gain_pair_text(own.K)} ({own.solver} {own.status}, verified {own.verification.passed})",
            "differs",
            "(3.16a–c) is a feasibility LMI with many solutions; the guarantees are compared below",
        ),
        Comparison(
            "thesis follower K satisfies Theorem 3.2",
            "yes (obtained from Thm 3.2)",
            f"{'certified' if r.follower.certified else 'NOT certified'}; largest α by Thm 3.1: {fmt(spectral_alpha(thesis_K) or 0)}",
            "matched" if r.follower.certified else "differs",
        ),
        Comparison(
            "d(t)",
            "(1 − 2(1 − e^{−t}))·(1, −1) (garbled in print)",
            "transition (1, −1) → (−1, 1) at rate λ = 1",
            "matched",
            "the reading DESIGN.md gives; it matches the initial positions",
        ),
        Comparison("initial positions", "(1.9, 0.1), (2.8, −0.8)", "(1.9, 0.1), (2.8, −0.8); heading π/2, speed 0.05 m/s chosen",
                   "matched", "the thesis is silent on heading and speed"),
        _rho_row(r, "not printed (Ch. 4 uses 0.0013 for this circle)"),
    ]
    rows += _input_rows(r, "Fig. 3.6")
    rows += _convergence_rows(r, "Figs 3.2–3.4")
    rows += [_chatter_row(r)] + _stability_rows(r)
    figures = {
        "Fig. 3.2 equivalent: relative position along x vs d_x": figs["relative_x"].name,
        "Fig. 3.3 equivalent: relative position along y vs d_y": figs["relative_y"].name,
        "Fig. 3.4 equivalent: follower velocity error": figs["velocity_error"].name,
        "Fig. 3.5 equivalent: leader and follower in the plane": figs["formation"].name,
        "Fig. 3.6 equivalent: ‖u^l‖ and ‖u^f‖ against their bounds": figs["u_norms"].name,
        "‖e_p‖ per robot against the certified bound": figs["error_bounds"].name,
    }
    if "amplification" in figs:
        figures["disturbance amplitude along a 200-robot chain"] = figs["amplification"].name
    notes = (f"Simulation {r.timings['simulate']:.2f} s; LMI solves {r.timings['lmi_solve'] * 1e3:.1f} ms; "
             f"string-stability experiment {r.timings['string_stability']:.2f} s.",)
    return ExampleReport("3.1", "Example 3.1", tuple(rows), figures, notes, verdict=r.verdict.headline(), status=r.verdict.status)


def _noise_rows(r: PlatoonRunResult) -> list[Comparison]:
    """Remark 3.3 as stated beside cortege's corrected follower bounds and the Monte Carlo."""
    lead, foll = r.noise_certificates
    mc = r.monte_carlo.robots
    claimed = foll.bound if foll is not None and foll.certified else None
    runs = mc[0].steady_state_error["runs"]
    rows = [
        Comparison(
            "steady-state position bound of the followers (Remark 3.3 as stated: (2.33))",
            "9.7e-03",
            f"{fmt(claimed) if claimed else 'not certified'} (Theorem 2.3 at b = {foll.spec.b:g} for the printed K, "
            f"Δ_ep = {foll.spec.delta_p:.3g}, Δ_ev = {foll.spec.delta_v:.3g})",
            "differs",
            "as in Example 2.2: the printed K is certified from b ≈ 1.5505 on, and the thesis's Δ is about twice "
            "this noise's max ‖δ‖²",
        ),
        Comparison(
            "simulated steady-state position error, follower 1 (robot 2)",
            "≈ 3e-03",
            f"max {fmt(mc[1].steady_state_error['max'])} m over {runs} realisations "
            f"(median {fmt(mc[1].steady_state_error['quantiles']['q50'])})",
            "differs",
            "this noise's mean leaves an offset of a few 1e-4 m per link; 3e-3 m is about ten times more",
        ),
    ]
    for row, lk in zip(mc[1:], r.design.links[1:]):
        above = row.runs_above_thesis_bound or 0
        rows.append(
            Comparison(
                f"follower {lk.robot - 1} (robot {lk.robot}): simulated error against the bounds",
                "below (2.33)",
                f"max {fmt(row.steady_state_error['max'])} m; Remark 3.3's bound exceeded in {above} of {runs} runs; "
                f"cortege's certified bound {fmt(row.certified_bound)} (ultimate {fmt(row.ultimate_bound)}) "
                f"exceeded in {row.runs_above_certified_bound} runs",
                "matched" if above == 0 else "differs",
                "" if above == 0 else (
                    f"Remark 3.3 omits the robust term acting on the noisy error: with ρ = {fmt(lk.rho)}, "
                    f"ϑ = {fmt(lk.layer)} the layer's gain ρ/ϑ = {fmt(lk.rho / lk.layer)} turns the noise's mean "
                    "into a steady offset; cortege's bound includes 4ρ·sup‖BᵀPδ‖ and holds"),
            )
        )
    rows.append(
        Comparison(
            "every realisation inside cortege's certified bounds (every robot, every sample)",
            "not printed",
            f"steady state: {sum(x.runs_above_certified_bound for x in mc)} runs above; over time: "
            f"envelopes respected: {r.checks.all_envelopes_respected}",
            "beyond",
            "noise-aware comparison bounds (cortege.analysis.comparison): Cauchy–Schwarz, Young and Theorem 2.3 routes",
        )
    )
    return rows


def example_3_2(out: Path) -> ExampleReport:
    r = _run("3.2", out)
    figs = r.write_figures(out, label="Example 3.2")
    K = r.follower.K
    lead_n, foll_n = r.noise_certificates
    d_end = r.scenario.build_offsets().final()
    rel = np.stack([r.dataset[a].isel(batch=0, time=-1).values for a in ("x", "y")], -1)
    side = [np.linalg.norm(rel[1] - rel[0]), np.linalg.norm(rel[2] - rel[0]), np.linalg.norm(rel[2] - rel[1])]
    side_ok = max(abs(x - 1.0) for x in side) < 1e-2
    rows = [
        Comparison(
            "follower gain K (Remark 3.3, α = 0.04, b = 1.55)",
            "k1 = -1.6724, k2 = -0.7615",
            f"thesis K used; Theorem 2.3 at b = {foll_n.spec.b:g}: {'certified' if foll_n.certified else 'NOT certified'} "
            f"(Theorem 3.1 decay rate up to {fmt(spectral_alpha(K) or 0)})",
            "matched" if foll_n.certified else "differs",
            "certified at b = 1.6: at the printed b = 1.55 the K sits on the feasibility boundary (Example 2.2)",
        ),
        Comparison(
            "final triangle side",
            "1 m (equilateral)",
            f"sides {', '.join(fmt(x) for x in side)} m at t = {r.scenario.simulation.t_final:g} s (realisation 0); "
            f"target offsets {d_end.round(4).tolist()}",
            "matched" if side_ok else "differs",
            "" if side_ok else "the noise offsets of the followers (rows below) distort the triangle",
        ),
        _rho_row(r, "not printed"),
    ]
    rows += _noise_rows(r)
    rows += _input_rows(r, "not shown in the thesis")
    rows += _convergence_rows(r, "Figs 3.7–3.8")
    rows += [_chatter_row(r)] + _stability_rows(r)
    figures = {
        "Fig. 3.7 equivalent (x): relative position of the followers": figs["relative_x"].name,
        "Fig. 3.7 equivalent (y): relative position of the followers": figs["relative_y"].name,
        "Fig. 3.8 equivalent: velocity error of the followers": figs["velocity_error"].name,
        "Fig. 3.9 equivalent: planar motion of the formation": figs["formation"].name,
        "‖u‖ of every robot against its bound": figs["u_norms"].name,
        "‖e_p‖ per robot against the certified bound": figs["error_bounds"].name,
    }
    if "noise_monte_carlo" in figs:
        figures["steady-state ‖e_p‖ of every realisation against the bounds"] = figs["noise_monte_carlo"].name
    if "amplification" in figs:
        figures["disturbance amplitude along a 200-robot chain"] = figs["amplification"].name
    notes = (f"Simulation ({r.trajectory.batch} noise realisations, {r.trajectory.n_robots} robots, "
             f"{r.trajectory.n_steps} steps) {r.timings['simulate']:.2f} s; "
             f"string-stability experiment {r.timings['string_stability']:.2f} s.",)
    return ExampleReport("3.2", "Example 3.2 (noisy measurements, Remark 3.3)", tuple(rows), figures, notes, verdict=r.verdict.headline(), status=r.verdict.status)
