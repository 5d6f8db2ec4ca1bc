"""Beyond the thesis: what Section 5.2 leaves to future work — collision avoidance and the
adaptive robust gain — run on the shipped scenarios.

``swap-16``: sixteen robots swap to antipodal points through the centre, with the safety filter
(keep-right rule on) and without the filter at all; ``swap-8`` without the deadlock bias, where
the perfectly symmetric filter stops robots short of their goals.
``adaptive-noise``: the thesis's adaptive law against the σ-modification under measurement noise.
"""

from __future__ import annotations

from pathlib import Path

from .. import plots
from ..runs import run
from ..scenario import load_scenario
from .report import Comparison, ExampleReport, fmt


def example_safety(out: Path) -> ExampleReport:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    swap = run(load_scenario("swap-16"))
    r = swap.safety
    w = r.without_filter
    rows.append(Comparison(
        "16-robot antipodal swap: closest pair, min ‖pᵢ − pⱼ‖ − Dₛ",
        "collision avoidance: future work (Section 5.2)",
        f"with the filter {fmt(r.min_separation)} m, {100 * r.intervention_rate:.3g} % of robot-steps changed, "
        f"infeasible {r.infeasible_steps}, deadlocks {len(r.deadlocks)}, final ‖e_p‖ {fmt(r.error_final)} m; "
        f"without it {fmt(w['min_separation_m'])} m (every robot through the centre at once)",
        "beyond", "the braking-distance barrier keeps every pair ≥ Dₛ; the verdict calls the bounds not applicable "
                  "while the filter acts"))
    d = load_scenario("swap-8").model_dump()
    d["safety"]["bias"] = 0.0
    d["safety"]["compare"] = False
    stuck = run(d).safety
    rows.append(Comparison(
        "the 8-robot swap without the keep-right bias",
        "not in the thesis",
        f"deadlocked robots {len(stuck.deadlocks)} of 8 (stopped away from their goals with the filter acting), "
        f"min ‖pᵢ − pⱼ‖ − Dₛ {fmt(stuck.min_separation)} m, final ‖e_p‖ {fmt(stuck.error_final)} m",
        "beyond", "a symmetric filter keeps the robots apart but can stop them for good: the summary counts them"))
    figs = {"the swap with the filter: paths, and where it changed u": plots.save_figure(
        swap.plot("safety_paths"), out / "swap16_paths.png").name}
    laws = {}
    for law in ("thesis", "sigma"):
        d = load_scenario("adaptive-noise").model_dump()
        if law == "thesis":
            d["followers"]["robust_gain"] = {"kind": "adaptive", "law": "thesis"}
        res = run(d)
        laws[law] = res.adaptive
        figs[f"adaptive gain Θ̂(t), law '{law}'"] = plots.save_figure(
            res.plot("adaptive_gain"), out / f"adaptive_{law}.png").name
    th, sg = laws["thesis"], laws["sigma"]
    rows.append(Comparison(
        "adaptive robust gain under noise: Θ̂ of robots 2, 3 at 60 s (drift over the last 20 %)",
        "proposed, dΘ̂/dt = ‖eᵀPB‖, without a proof (Section 5.2)",
        f"law 'thesis' {fmt(th['theta_end'][1])}, {fmt(th['theta_end'][2])} ({fmt(th['drift'][1])}, "
        f"{fmt(th['drift'][2])} per s); σ-modified {fmt(sg['theta_end'][1])}, {fmt(sg['theta_end'][2])} "
        f"({fmt(sg['drift'][1])}, {fmt(sg['drift'][2])} per s), within its bound: {sg['bounded'][1] and sg['bounded'][2]}",
        "beyond", "as written the estimate only grows under noise; the σ-modification keeps it bounded. Neither "
                  "is certified: the runs say NOT CERTIFIED"))
    notes = ("swap-16: Dₛ = 0.4 m, braking 1 m/s², the centralised filter (one exact QP per evaluation), RK4 at "
             "dt = 0.01 s (the kernel keeps û where every barrier condition holds, apply answers the rest).",
             "adaptive-noise: 3 robots at 0.5 m/s, uniform noise ±0.02 m, ±0.05 m/s; γₐ = 1, σ = 0.5.")
    return ExampleReport("safety", "Beyond the thesis: collision avoidance and the adaptive robust gain (Section 5.2)",
                         tuple(rows), figs, notes, verdict=swap.verdict.headline(), status=swap.verdict.status)
