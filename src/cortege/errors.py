"""Exceptions of cortege.

Every exception a user can provoke derives from :class:`CortegeError` and from the
built-in it refines (``ValueError`` for bad input, ``RuntimeError`` for a solver or a
simulation that fails), so ``except ValueError`` keeps working for callers who do not
know cortege.  Messages name the field or theorem and say what to change; the CLI
prints them as one line.
"""

from __future__ import annotations


class CortegeError(Exception):
    """Base class of every error cortege raises on purpose."""


class ScenarioError(CortegeError, ValueError):
    """A scenario file or value is malformed; the message names the field."""


class InfeasibleDesign(CortegeError, ValueError):
    """The LMIs of a theorem have no solution for the given parameters."""


class SolverFailure(CortegeError, RuntimeError):
    """The SDP solver failed or returned an inaccurate solution."""


class SimulationDiverged(CortegeError, RuntimeError):
    """A simulation produced non-finite values or left the divergence bound."""


class SweepInterrupted(CortegeError):
    """Ctrl-C during a sweep: the finished points are on disk; re-running resumes.  (Here, not in
    :mod:`cortege.sweep`, so that the CLI can catch it without importing the sweep's dependencies —
    2 s of matplotlib, xarray and the kernel — for every command.)"""
