"""What every LMI certificate of :mod:`cortege.design` carries: the solve and its re-verification.

:class:`Certificate` holds the solver's report (``solver``, ``status``, ``solver_status``,
``solve_time``), the numpy re-check (``verification``) and, where the design poses its strict
inequalities with one, the strictness ``margin``.  A certificate is ``certified`` only when the
solver said ``optimal`` and every re-checked inequality passed.  Its fields are keyword-only,
so each theorem's certificate keeps its own fields first, in its own order.
"""

from __future__ import annotations

from dataclasses import dataclass

from ._lmi import SolveResult
from .verification import Verification


@dataclass(frozen=True, kw_only=True)
class Certificate:
    """The solver-status part of a theorem's certificate (see the module docstring)."""

    solver: str
    status: str
    solver_status: str
    solve_time: float
    verification: Verification
    margin: float | None = None  # None: the design keeps no margin of its own on record

    @property
    def certified(self) -> bool:
        return self.status == "optimal" and self.verification.passed

    @property
    def _verdict(self) -> str:  # the word of every summary_line()
        return "CERTIFIED" if self.certified else "NOT CERTIFIED"

    def check_lines(self, label: str = "λ_min = ") -> list[str]:
        """One line per re-checked inequality: ``[ok]`` or ``[FAIL]``, its equation, its smallest
        eigenvalue (``label``) and the threshold it needs."""
        return [f"  [{'ok' if c.passed else 'FAIL'}] {c.equation}: {label}{c.min_eigenvalue:.4g} "
                f"(needs ≥ {c.threshold:.2g})" for c in self.verification.checks]

    def report_lines(self) -> list[str]:
        """The certificate as ``cortege design``/``certify`` print it (each theorem's own)."""
        raise NotImplementedError

    def solve_dict(self) -> dict:
        """The shared part of ``to_dict()``: status, solver, solver_status, solve_time_s,
        margin (when kept) and certified, in that order."""
        out = {"status": self.status, "solver": self.solver, "solver_status": self.solver_status,
               "solve_time_s": self.solve_time}
        if self.margin is not None:
            out["margin"] = self.margin
        out["certified"] = self.certified
        return out


def solved(result: SolveResult) -> dict:
    """The solver's report in ``result`` as :class:`Certificate` keyword arguments."""
    return {"solver": result.solver, "status": result.status, "solver_status": result.solver_status,
            "solve_time": result.solve_time}
