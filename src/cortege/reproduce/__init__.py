"""``cortege reproduce``: the thesis's examples, its printed numbers beside cortege's.

Each example is a function ``out -> ExampleReport`` registered in :data:`EXAMPLES`; one
module per chapter.  Verdicts: ``matched``, ``differs`` (with the reason, never tuned
away), ``beyond`` (certified or measured by cortege, not printed by the thesis).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ..scenario import Scenario, load_scenario, shipped_path
from .chapter2 import example_2_1, example_2_2
from .chapter3 import example_3_1, example_3_2
from .beyond import example_string
from .safety import example_safety
from .chapter4 import example_4_1, example_4_2
from .report import VERDICTS, Comparison, ExampleReport, write_report

EXAMPLES: dict[str, tuple[str, Callable[[Path], ExampleReport]]] = {
    "2.1a": ("Example 2.1(a): circle, Theorem 2.2", lambda out: example_2_1("a", out)),
    "2.1b": ("Example 2.1(b): figure eight, Theorem 2.2", lambda out: example_2_1("b", out)),
    "2.2": ("Example 2.2: ramp with noisy measurements, Theorem 2.3", example_2_2),
    "3.1": ("Example 3.1: leader and follower on the circle, Theorem 3.2", example_3_1),
    "3.2": ("Example 3.2: shrinking triangle on the ramp with noise, Remark 3.3", example_3_2),
    "4.1": ("Example 4.1: time-varying measurement delay, Theorem 4.1", example_4_1),
    "4.2": ("Example 4.2: switching offsets under delay, Theorem 4.2", example_4_2),
    "string": ("Beyond the thesis: string-stable spacing policies (100- and 10⁴-robot columns)", example_string),
    "safety": ("Beyond the thesis: collision avoidance (16-robot swap) and the adaptive robust gain", example_safety),
}


def reproduce(out: str | Path, only: list[str] | None = None) -> list[ExampleReport]:
    """Run the selected examples (all by default); write ``report.md`` and ``report.json``."""
    ids = list(EXAMPLES) if not only else list(only)
    unknown = [i for i in ids if i not in EXAMPLES]
    if unknown:
        raise ValueError(f"unknown example {unknown[0]!r}; available: {', '.join(EXAMPLES)}")
    out = Path(out)
    reports = [EXAMPLES[i][1](out / i) for i in ids]
    write_report(out, reports)
    return reports


def load_example_scenario(example_id: str) -> Scenario:
    return load_scenario(shipped_path(f"example-{example_id}"))


__all__ = ["EXAMPLES", "VERDICTS", "Comparison", "ExampleReport", "load_example_scenario", "reproduce"]
