"""Run kinds and the front door :func:`run`.

Each run kind is one module here (tracking, platoon, delayed) defining its result class (a
:class:`~cortege.runs.protocol.RunResult`) and ``KIND`` (a :class:`~cortege.runs.protocol.RunKind`);
:data:`KINDS` keys them on :attr:`cortege.scenario.Scenario.kind`.  A new run kind is one new
module and one entry in :data:`KINDS`.
"""

from __future__ import annotations

from pathlib import Path

from ..io import check_output_folder
from ..scenario import Scenario, load_scenario
from . import delayed, platoon, tracking
from .protocol import RunKind, RunResult

#: Every run kind, keyed on ``Scenario.kind``.
KINDS: dict[str, RunKind] = {k.name: k for k in (tracking.KIND, platoon.KIND, delayed.KIND)}


def kind_of(scenario: Scenario) -> RunKind:
    """The run kind of a validated scenario."""
    return KINDS[scenario.kind]


def run(source, *, out: str | Path | None = None, figures: bool = True) -> RunResult:
    """Design, certify, simulate and check one scenario; write its files when ``out`` is given.

    source  : a scenario file's path, the name of a shipped scenario (``"example-2.1a"``), a TOML
              text, the dict a TOML file parses to, or a :class:`~cortege.scenario.Scenario`
              (see :func:`cortege.scenario.load_scenario`).
    out     : an output folder: ``run.nc``, ``summary.json`` and the figures are written there,
              the same files ``cortege run`` writes (the folder is checked before the run starts).
    figures : with ``out``, also write the figures (PNG).

    On a fresh install the compiled kernel is not built yet: a run that numpy finishes sooner than
    the compilation runs numpy while the kernel compiles in a background process for the next run
    (:mod:`cortege.simulator.warmup`; ``CORTEGE_BACKGROUND_COMPILE=0`` turns this off).

    Returns the run's result (:class:`~cortege.runs.protocol.RunResult`): ``.verdict``,
    ``.dataset``, ``.summary()``, ``.to_pandas()``, ``.plot(name)``, ``.write(out)``.
    Raises :class:`~cortege.errors.ScenarioError` for a scenario that does not validate,
    :class:`~cortege.errors.InfeasibleDesign` when a design has no solution, and
    :class:`~cortege.errors.SimulationDiverged` when the simulation leaves its bound.
    """
    from ..simulator.integrate import BACKGROUND_COMPILE

    scenario = load_scenario(source)
    if out is not None:
        check_output_folder(out, name="out =")
    token = BACKGROUND_COMPILE.set(True)  # a first run: numpy while the kernel compiles, if that is sooner
    try:
        result = kind_of(scenario).run(scenario)
    finally:
        BACKGROUND_COMPILE.reset(token)
    if out is not None:
        result.write(out, figures=figures)
    return result


__all__ = ["KINDS", "RunKind", "RunResult", "kind_of", "run"]
