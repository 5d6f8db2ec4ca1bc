"""The one module of cortege that talks to cvxpy.

Design modules describe their LMIs through :class:`LMIProblem` — variables, parameters,
definiteness constraints with an explicit margin, an objective — and get back a
:class:`SolveResult` holding numpy arrays and a status from a small vocabulary:

``optimal``      the solver converged; the values may be used (and are re-verified);
``inaccurate``   the solver stopped at reduced accuracy: never a guarantee;
``infeasible``   the solver found a certificate of infeasibility;
``unbounded``    the objective is unbounded (a modelling error);
``failed``       the solver crashed or gave up.

Strict inequalities do not exist numerically (CVXPY's docs say so too): every
``F ≻ 0`` of the thesis is posed as ``F ⪰ margin-term`` by the caller.  Clarabel is the
default solver; when it fails or is inaccurate the problem is retried once with SCS and
the solver actually used is reported.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np

DEFAULT_SOLVER = "CLARABEL"
FALLBACK_SOLVER = "SCS"

_STATUS_MAP = {
    cp.OPTIMAL: "optimal",
    cp.OPTIMAL_INACCURATE: "inaccurate",
    cp.INFEASIBLE: "infeasible",
    cp.INFEASIBLE_INACCURATE: "infeasible",
    cp.UNBOUNDED: "unbounded",
    cp.UNBOUNDED_INACCURATE: "unbounded",
}


@dataclass(frozen=True)
class SolveResult:
    """What a solve returned: numpy values of every variable and a status."""

    status: str
    solver: str
    solver_status: str
    solve_time: float
    values: dict[str, np.ndarray] = field(default_factory=dict)
    objective: float | None = None


class LMIProblem:
    """A small builder of semidefinite programs.

    Variables are cvxpy expressions, so design modules write LMIs with ``@``, ``+`` and
    ``.T``; block matrices go through :meth:`block`.  A built problem can be re-solved
    after changing its parameters (:meth:`set`), which bisections use instead of
    rebuilding (cvxpy caches the canonicalisation of a DPP problem).
    """

    def __init__(self) -> None:
        self._vars: dict[str, cp.Variable] = {}
        self._params: dict[str, cp.Parameter] = {}
        self._constraints: list[Any] = []
        self._objective: Any = cp.Minimize(0)
        self._problem: cp.Problem | None = None

    # -- variables and parameters -------------------------------------------------
    def symmetric(self, name: str, n: int):
        self._vars[name] = v = cp.Variable((n, n), symmetric=True, name=name)
        return v

    def matrix(self, name: str, shape: tuple[int, int]):
        self._vars[name] = v = cp.Variable(shape, name=name)
        return v

    def scalar(self, name: str, nonneg: bool = False):
        self._vars[name] = v = cp.Variable(nonneg=nonneg, name=name)
        return v

    def parameter(self, name: str, value: float, nonneg: bool = True):
        self._params[name] = p = cp.Parameter(nonneg=nonneg, name=name, value=value)
        return p

    def set(self, name: str, value: float) -> None:
        self._params[name].value = value

    # -- expressions --------------------------------------------------------------
    @staticmethod
    def block(rows):
        """Block matrix from a nested list of expressions or arrays."""
        return cp.bmat(rows)

    @staticmethod
    def inv_pos(expr):
        """``1/x`` for a positive scalar expression (convex; SOC-representable)."""
        return cp.inv_pos(expr)

    # -- constraints ---------------------------------------------------------------
    def psd(self, expr) -> None:
        """Constrain the (mathematically symmetric) matrix ``expr`` to be ⪰ 0.

        The symmetric part is taken explicitly, since cvxpy cannot always prove the
        symmetry of expressions such as ``R Aᵀ + A R``.
        """
        self._constraints.append(0.5 * (expr + expr.T) >> 0)
        self._problem = None

    def scalar_le(self, lhs, rhs) -> None:
        self._constraints.append(lhs <= rhs)
        self._problem = None

    def minimize(self, expr) -> None:
        self._objective = cp.Minimize(expr)
        self._problem = None

    # -- solving -------------------------------------------------------------------
    def solve(self, solver: str = DEFAULT_SOLVER, fallback: bool = True) -> SolveResult:
        """Solve; on failure or inaccuracy retry once with SCS when ``fallback``."""
        if self._problem is None:
            self._problem = cp.Problem(self._objective, self._constraints)
        result = self._solve_with(solver)
        if fallback and result.status in ("failed", "inaccurate") and solver != FALLBACK_SOLVER:
            retry = self._solve_with(FALLBACK_SOLVER)
            if retry.status == "optimal":
                return retry
        return result

    def _solve_with(self, solver: str) -> SolveResult:
        problem = self._problem
        assert problem is not None
        solver = solver.upper()
        if solver not in cp.installed_solvers():
            return SolveResult("failed", solver, f"solver {solver} is not installed", 0.0)
        start = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                problem.solve(solver=solver)
        except cp.error.SolverError as exc:
            return SolveResult("failed", solver, f"SolverError: {exc}", time.perf_counter() - start)
        elapsed = time.perf_counter() - start
        raw = str(problem.status)
        status = _STATUS_MAP.get(problem.status, "failed")
        values: dict[str, np.ndarray] = {}
        if status in ("optimal", "inaccurate"):
            for name, var in self._vars.items():
                if var.value is None:
                    return SolveResult("failed", solver, raw + " (no value returned)", elapsed)
                values[name] = np.array(var.value, dtype=float)
        objective = float(problem.value) if status == "optimal" and problem.value is not None else None
        return SolveResult(status, solver, raw, elapsed, values, objective)
