"""The reproduction report: comparison rows, example reports, Markdown and JSON writing.

Each example is a function that runs what the thesis ran and returns an
:class:`ExampleReport`: rows of :class:`Comparison` (quantity, the thesis's value,
cortege's, a verdict and the reason) and the figures it wrote.  Verdicts:

``matched``  cortege computes or simulates the thesis's value (within the stated tolerance);
``differs``  it does not, and the reason says why (never tuned away);
``beyond``   a quantity the thesis does not print, certified or measured by cortege.

No number here is fitted to the thesis: every cortege value is computed by the same
code a user runs (:mod:`cortege.runs.tracking`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io import dumps, write_atomic
from ..report_html import write_reproduction_report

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
    verdict: str = ""  # the headline of the example's run verdict (cortege.analysis.verdict), as `cortege run` prints it
    status: str = ""  # that verdict's Verdict.status ("ok", "warn", "fail"): the colour report.html gives it

    def __post_init__(self) -> None:
        if self.verdict and self.status not in ("ok", "warn", "fail"):
            raise ValueError(f"example {self.example_id}: a run verdict needs its status (Verdict.status: 'ok', "
                             f"'warn' or 'fail'); got {self.status!r}")

    def to_dict(self) -> dict:
        return {
            "id": self.example_id,
            "title": self.title,
            "run_verdict": self.verdict,
            "run_verdict_status": self.status,
            "rows": [r.__dict__ for r in self.rows],
            "figures": self.figures,
            "notes": list(self.notes),
        }


def fmt(x: float) -> str:
    return f"{x:.4g}"


def gain_pair_text(K: np.ndarray) -> str:
    tol = 1e-6 * max(float(np.max(np.abs(K))), 1e-300)
    structured = np.allclose(K, np.hstack((K[0, 0] * np.eye(2), K[0, 2] * np.eye(2))), rtol=0, atol=tol)
    return f"k1 = {K[0, 0]:.4g}, k2 = {K[0, 2]:.4g}" if structured else np.array2string(K, precision=4)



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
        if rep.verdict:
            lines += [f"Run verdict: {rep.verdict}", ""]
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


def write_report(out: Path, reports: list[ExampleReport]) -> None:
    """Write ``report.md``, ``report.json`` and ``report.html`` (the same, self-contained, with every
    figure each example wrote embedded: :func:`cortege.report_html.write_reproduction_report`) for
    the given example reports, each atomically."""
    out = Path(out)
    text = _markdown(reports)
    write_atomic(out / "report.md", lambda p: p.write_text(text, encoding="utf-8"))
    payload = dumps({"examples": [r.to_dict() for r in reports]})
    write_atomic(out / "report.json", lambda p: p.write_text(payload + "\n", encoding="utf-8"))
    write_reproduction_report(out, reports)
