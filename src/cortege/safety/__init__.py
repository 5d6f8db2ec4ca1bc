"""Control-barrier-function safety filter for swarms of feedback-linearised unicycles.

After the linearisation (2.5) every robot is a planar double integrator ``p̈ = u``; the filter
(:class:`SafetyFilter`) replaces the nominal accelerations by the closest ones that keep every
pair of robots at least Dₛ apart and every robot off the obstacles (:class:`Circle`,
:class:`Wall`), through the braking barrier certificates of Wang, Ames & Egerstedt (IEEE T-RO
33(3), 2017).  Modules: :mod:`.barriers` (h, ḣ and the linear constraints), :mod:`.obstacles`,
:mod:`.neighbours` (KD-tree and Verlet-list neighbour search), :mod:`.solvers` (closed forms,
exact 2-D projections, DAQP), :mod:`.filter`.
"""

from __future__ import annotations

from .filter import FilterStats, FilterStep, SafetyFilter
from .obstacles import Circle, Wall, clearance

__all__ = ["SafetyFilter", "FilterStep", "FilterStats", "Circle", "Wall", "clearance"]
