"""Independent re-verification of LMI solutions with numpy eigenvalues.

A solver's "optimal" means "feasible to the solver's tolerance".  Each certificate
therefore rebuilds its theorem's inequalities from the matrices it returns and checks
them with :func:`numpy.linalg.eigvalsh`, outside the solver.

Margin.  A strict inequality ``F ≻ 0`` is accepted when

    λ_min(F) ≥ rtol · max(‖F‖₂, floor)

with ``rtol = 1e-9`` by default.  ``eigvalsh`` is backward stable (error ≲ n·ε·‖F‖₂,
ε ≈ 2.2e-16), so a pass leaves more than six orders of magnitude between the reported
slack and round-off; the threshold scales with F, so it does not depend on the units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_RTOL = 1e-9


@dataclass(frozen=True)
class InequalityCheck:
    """One re-checked inequality ``F ≻ 0``: its smallest eigenvalue against the threshold."""

    name: str
    equation: str
    min_eigenvalue: float
    threshold: float

    @property
    def passed(self) -> bool:
        return bool(self.min_eigenvalue >= self.threshold)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "equation": self.equation,
            "min_eigenvalue": self.min_eigenvalue,
            "threshold": self.threshold,
            "passed": self.passed,
        }


@dataclass(frozen=True)
class Verification:
    """All the checks of one certificate; ``passed`` only when every check passed."""

    checks: tuple[InequalityCheck, ...]
    rtol: float

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    def to_dict(self) -> dict:
        return {"passed": self.passed, "rtol": self.rtol, "checks": [c.to_dict() for c in self.checks]}


def check_positive_definite(
    F: np.ndarray, name: str, equation: str, rtol: float = DEFAULT_RTOL, floor: float = 1e-300
) -> InequalityCheck:
    """Check ``F ≻ 0`` (F symmetrised first) with the relative margin described above."""
    F = np.asarray(F, dtype=float)
    if not np.all(np.isfinite(F)):
        return InequalityCheck(name, equation, float("-inf"), 0.0)
    Fs = 0.5 * (F + F.T)
    eig = np.linalg.eigvalsh(Fs)
    scale = max(float(np.max(np.abs(eig))), floor)
    return InequalityCheck(name, equation, float(eig[0]), rtol * scale)
