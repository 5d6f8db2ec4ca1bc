"""Independent re-verification of LMI solutions with numpy eigenvalues.

A solver's "optimal" means "feasible to the solver's tolerance".  Each certificate
therefore rebuilds its theorem's inequalities from the matrices it returns and checks
them with :func:`numpy.linalg.eigvalsh`, outside the solver.

Margin.  A strict inequality ``F ≻ 0`` (F of size n) is accepted when

    λ_min(F) ≥ max(rtol · max(‖F‖₂, floor),  10³ · n · ε · scale)

with ``rtol = 1e-9`` by default, ε ≈ 2.2e-16, and ``scale`` the size of the terms F is formed
from (``term_scale``: e.g. ``2‖PA_cl‖ + α‖P‖`` for (2.9)).  ``eigvalsh`` is backward stable
(error ≲ n·ε·‖F‖₂), so the first part leaves more than six orders of magnitude between the
reported slack and its round-off; forming F from its terms costs ≲ n·ε·scale, and the second
part keeps three orders of magnitude above that.  Both scale with F and its terms, so the
threshold does not depend on the units.  The terms matter when they cancel: at the boundary of
(2.9) for a gain whose closed-loop modes share one real part, F is zero in exact arithmetic and
round-off (7e-16 for Example 2.2's K) in floating point, and a threshold relative to ‖F‖ alone
accepted that merely semidefinite F (issue 16).  The terms' part is not ``rtol·scale``: with a
badly conditioned P (a double closed-loop pole just below its supremum α, eig P from 1 to 7e6)
a true certificate has λ_min(F) ≈ 1e-3 against terms of 2.6e7, 10⁵ times its round-off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DEFAULT_RTOL = 1e-9
#: machine epsilon of float64
EPS = float(np.finfo(float).eps)
#: the terms' part of the threshold: this many times the round-off n·ε·scale of forming F
ROUNDOFF_FACTOR = 1e3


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


def term_scale(*terms) -> float:
    """``Σ‖Tᵢ‖₂`` of the terms a checked matrix is formed from (matrices, or their norms as floats);
    inf when a term is not finite (the check then fails)."""
    total = 0.0
    for t in terms:
        t = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(t)):
            return math.inf
        total += float(abs(t)) if t.ndim == 0 else float(np.linalg.norm(np.atleast_2d(t), 2))
    return total


def check_positive_definite(
    F: np.ndarray, name: str, equation: str, rtol: float = DEFAULT_RTOL, floor: float = 1e-300,
    scale: float = 0.0,
) -> InequalityCheck:
    """Check ``F ≻ 0`` (F symmetrised first) with the relative margin described above.

    scale : the size of the terms F is formed from (:func:`term_scale`); 0 when F is not a sum
        that can cancel (then ‖F‖₂ alone sets the threshold).
    """
    F = np.asarray(F, dtype=float)
    if not np.all(np.isfinite(F)) or not math.isfinite(scale):
        return InequalityCheck(name, equation, float("-inf"), 0.0)
    Fs = 0.5 * (F + F.T)
    eig = np.linalg.eigvalsh(Fs)
    size = max(float(np.max(np.abs(eig))), floor)
    cancel = ROUNDOFF_FACTOR * len(F) * EPS * float(scale)  # the round-off of forming F from its terms, × 10³
    return InequalityCheck(name, equation, float(eig[0]), max(rtol * size, cancel))
