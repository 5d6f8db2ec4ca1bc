"""cortege: design, certification and simulation of formation control for unicycle platoons.

The public namespace, curated; see the README and docs/ for the conventions.
"""

__version__ = "0.1.0"

from .errors import CortegeError, InfeasibleDesign, ScenarioError, SimulationDiverged, SolverFailure  # noqa: E402

__all__ = [
    "CortegeError",
    "InfeasibleDesign",
    "ScenarioError",
    "SimulationDiverged",
    "SolverFailure",
    "__version__",
]
