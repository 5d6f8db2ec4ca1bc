"""``cortege reproduce``: the thesis's examples, its printed numbers beside cortege's.

Each example is a function that runs what the thesis ran and returns an
:class:`ExampleReport`: rows of :class:`Comparison` (quantity, the thesis's value,
cortege's, a verdict and the reason) and the figures it wrote.  Verdicts:

``matched``  cortege computes or simulates the thesis's value (within the stated tolerance);
``differs``  it does not, and the reason says why (never tuned away);
``beyond``   a quantity the thesis does not print, certified or measured by cortege.

No number here is fitted to the thesis: every cortege value is computed by the same
code a user runs (:mod:`cortege.pipeline`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from .design import TrackingSpec, design_tracking, max_certified_alpha, spectral_alpha
from .pipeline import RunResult, run_scenario, write_figures
from .results import dumps, write_atomic, write_dataset, write_json
from .scenario import Scenario, load_scenario

VERDICTS = ("matched", "differs", "beyond")


@dataclass(frozen=True)
class Comparison:
    quantity: str
    thesis: str
    cortege: str
    verdict: str
    reason: str = ""

    def __post_init__(self) -> None:
        if self.verdict not in VERDICTS:
            raise ValueError(f"verdict must be one of {VERDICTS}; got {self.verdict!r}")


@dataclass(frozen=True)
class ExampleReport:
    example_id: str
    title: str
    rows: tuple[Comparison, ...]
    figures: dict[str, str] = field(default_factory=dict)  # caption → relative path
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return {
            "id": self.example_id,
            "title": self.title,
            "rows": [r.__dict__ for r in self.rows],
            "figures": self.figures,
            "notes": list(self.notes),
        }


def scenario_path(name: str) -> Path:
    """Path of a scenario shipped with cortege (``scenarios/NAME.toml``)."""
    return Path(str(resources.files("cortege") / "scenarios" / f"{name}.toml"))


def _g(x: float) -> str:
    return f"{x:.4g}"


def _pair_of(K: np.ndarray) -> str:
    return f"k1 = {K[0, 0]:.4g}, k2 = {K[0, 2]:.4g}" if np.allclose(K, np.hstack((K[0, 0] * np.eye(2), K[0, 2] * np.eye(2)))) else np.array2string(K, precision=4)


# --------------------------------------------------------------------------- Example 2.1
def _example_2_1(case: str, out: Path) -> ExampleReport:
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
            f"Thm 2.2 synthesis: {_pair_of(oc.K)} ({oc.solver} {oc.status}, verified: {oc.verification.passed})",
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
            f"Thm 2.1 supremum 2·min(−Re λ(A+BK)) = {_g(alpha21 or 0)}; Thm 2.2 (same η, μ) up to {_g(alpha22 or 0)}",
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
                f"max ‖u‖ = {_g(max_u)}, max ‖Ke‖ = {_g(max_fb)}",
                "matched",
            )
        )
    else:
        rows.append(
            Comparison(
                f"‖u‖ < η = {eta:g} (Fig. 2.{first + 4})",
                "holds",
                f"max ‖u‖ = {_g(max_u)} > η; max ‖Ke‖ = {_g(max_fb)} < η",
                "differs",
                f"Theorem 2.2 bounds ‖Ke‖ (the thesis's 'a' in (2.7)), not ‖u‖ = ‖Ke + a_r‖; on this reference "
                f"‖a_r‖ alone reaches {_g(ref_acc)} > η, so no gain keeps ‖u‖ < η.",
            )
        )
    rows += [
        Comparison(
            f"position tracking achieved (Figs 2.{first}, 2.{first + 1})",
            "yes",
            f"‖e_p‖: {_g(m['initial_error_norm'][0])} m at t = 0 → {_g(m['final_position_error'][0])} m at "
            f"t = {scenario.simulation.t_final:g} s",
            "matched" if m["final_position_error"][0] < 1e-2 * m["initial_error_norm"][0] else "differs",
        ),
        Comparison(
            f"velocity error → 0 (Fig. 2.{first + 2})",
            "yes",
            f"steady-state ‖e_v‖ = {_g(m['steady_state_velocity_error'][0])} m/s",
            "matched" if m["steady_state_velocity_error"][0] < 1e-3 else "differs",
        ),
        Comparison(
            "‖e(t)‖ ≤ √(e₀ᵀPe₀/λ_min P)·e^{−αt/2} (thesis K)",
            "not printed",
            f"max ratio simulated/bound = {_g(chk.get('max_error_to_envelope_ratio', float('nan')))}",
            "beyond",
            "the envelope Theorem 2.1 implies; ≤ 1 means the simulated error stayed inside it",
        ),
        Comparison(
            "Thm 2.2 hypothesis e₀ᵀPe₀ < 1 (thesis K)",
            "not printed",
            f"e₀ᵀPe₀ = {_g(chk.get('initial_lyapunov_level_max', float('nan')))}",
            "beyond",
        ),
        Comparison(
            "cortege K: max ‖Ke‖ and envelope ratio",
            "not printed",
            f"max ‖Ke‖ = {_g(om['max_feedback_norm'][0])} < η; ratio {_g(ochk.get('max_error_to_envelope_ratio', float('nan')))}; "
            f"‖e_p(T)‖ = {_g(om['final_position_error'][0])} m",
            "beyond",
        ),
    ]
    notes = (
        f"Simulation: RK4, dt = {scenario.simulation.dt:g} s, {thesis_run.trajectory.n_steps} steps, "
        f"{thesis_run.timings['simulate']:.2f} s; LMI solve {tc.solve_time * 1e3:.1f} ms (certify), "
        f"{oc.solve_time * 1e3:.1f} ms (synthesis).",
    )
    return ExampleReport(f"2.1{case}", f"Example 2.1({case})", tuple(rows), figures, notes)


EXAMPLES: dict[str, tuple[str, Callable[[Path], ExampleReport]]] = {
    "2.1a": ("Example 2.1(a): circle, Theorem 2.2", lambda out: _example_2_1("a", out)),
    "2.1b": ("Example 2.1(b): figure eight, Theorem 2.2", lambda out: _example_2_1("b", out)),
}


def _markdown(reports: list[ExampleReport]) -> str:
    lines = [
        "# cortege reproduction report",
        "",
        "Every number the thesis prints for the examples below, beside what cortege computes, "
        "certifies and simulates. *matched*: cortege obtains it; *differs*: it does not, and why; "
        "*beyond*: not printed by the thesis, certified or measured by cortege.",
        "",
    ]
    for rep in reports:
        counts = {v: sum(r.verdict == v for r in rep.rows) for v in VERDICTS}
        lines += [f"## {rep.title}", "", ", ".join(f"{n} {v}" for v, n in counts.items()), ""]
        lines += ["| quantity | thesis | cortege | verdict | reason |", "|---|---|---|---|---|"]
        for r in rep.rows:
            cells = [r.quantity, r.thesis, r.cortege, f"**{r.verdict}**", r.reason]
            lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
        lines.append("")
        for note in rep.notes:
            lines += [note, ""]
        for caption, path in rep.figures.items():
            lines += [f"**{caption}**", "", f"![{caption}]({rep.example_id}/{path})", ""]
    return "\n".join(lines)


def reproduce(out: str | Path, only: list[str] | None = None) -> list[ExampleReport]:
    """Run the selected examples (all by default); write ``report.md`` and ``report.json``."""
    ids = list(EXAMPLES) if not only else only
    unknown = [i for i in ids if i not in EXAMPLES]
    if unknown:
        raise ValueError(f"unknown example {unknown[0]!r}; available: {', '.join(EXAMPLES)}")
    out = Path(out)
    reports = [EXAMPLES[i][1](out / i) for i in ids]
    text = _markdown(reports)
    write_atomic(out / "report.md", lambda p: p.write_text(text, encoding="utf-8"))
    payload = dumps({"examples": [r.to_dict() for r in reports]})
    write_atomic(out / "report.json", lambda p: p.write_text(payload + "\n", encoding="utf-8"))
    return reports


def load_example_scenario(example_id: str) -> Scenario:
    return load_scenario(scenario_path(f"example-{example_id}"))
