"""cortege: design, certification and simulation of formation control for unicycle platoons.

The front door, for scripts and notebooks::

    import cortege
    result = cortege.run("example-2.1a")          # a shipped scenario, a path, a TOML text, a dict
    result.verdict.certified, result.verdict.notes
    result.to_pandas()                             # one row per time × batch member × robot
    result.plot("error_envelope")                  # the figures cortege run writes
    result.write("runs/example-2.1a")              # run.nc, summary.json, figures

The families of theorems, each a design (synthesis) and a certification of a given gain:
Theorems 2.1/2.2 :func:`design_tracking` / :func:`certify_gain`; Theorem 2.3 and Remark 2.1
:func:`design_noise` / :func:`certify_noise_gain` (:func:`search_b` over b); Chapter 3
:func:`design_platoon` / :func:`certify_platoon`; Theorem 4.1 :func:`design_delay` /
:func:`certify_delayed`.  See docs/python.md for a walk-through and docs/theory.md for the
mathematics.  The names are loaded on first use, so ``import cortege`` (and the CLI) stays fast.
"""

from __future__ import annotations

import importlib
import logging

from ._version import __version__
from .errors import CortegeError, InfeasibleDesign, ScenarioError, SimulationDiverged, SolverFailure

# library logging: quiet unless the application configures logging (logging.basicConfig, or a
# handler on "cortege")
logging.getLogger("cortege").addHandler(logging.NullHandler())

#: public name → the module that defines it
_LAZY = {
    # running
    "run": "cortege.runs",
    "RunResult": "cortege.runs.protocol",
    "KINDS": "cortege.runs",
    # scenarios
    "load_scenario": "cortege.scenario",
    "Scenario": "cortege.scenario",
    "shipped_scenarios": "cortege.scenario",
    # simulation
    "simulate": "cortege.simulator",
    "Trajectory": "cortege.simulator",
    "TrackingLoop": "cortege.simulator",
    "PlatoonLoop": "cortege.simulator",
    # safety (beyond the thesis, Section 5.2's future work)
    "SafetyFilter": "cortege.safety",
    "Circle": "cortege.safety",
    "Wall": "cortege.safety",
    "AdaptiveGain": "cortege.control",
    # driving kinematic (v, ω) robots and other simulators: IR-SIM, the Robotarium (docs/bridge.md)
    "controller": "cortege.bridge",
    "Controller": "cortege.bridge",
    # Theorems 2.1, 2.2
    "TrackingSpec": "cortege.design.tracking",
    "design_tracking": "cortege.design.tracking",
    "certify_gain": "cortege.design.tracking",
    "max_certified_alpha": "cortege.design.tracking",
    "spectral_alpha": "cortege.design.tracking",
    # Theorem 2.3, Remark 2.1
    "NoiseSpec": "cortege.design.noise",
    "design_noise": "cortege.design.noise",
    "certify_noise_gain": "cortege.design.noise",
    "search_b": "cortege.design.noise",
    # Chapter 3
    "design_platoon": "cortege.design.platoon",
    "certify_platoon": "cortege.runs.platoon",
    # Theorem 4.1
    "DelaySpec": "cortege.design.delay",
    "design_delay": "cortege.design.delay",
    "max_delay_bound": "cortege.design.delay",
    "certify_delayed": "cortege.runs.delayed",
}

__all__ = ["CortegeError", "InfeasibleDesign", "ScenarioError", "SimulationDiverged", "SolverFailure",
           "__version__", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value  # once loaded, an ordinary attribute
        return value
    raise AttributeError(f"module 'cortege' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
