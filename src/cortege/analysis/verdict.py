"""One verdict per run: what is certified, which bounds apply in this run, and whether they held.

Every run kind (tracking, platoon, delayed platoon) hands this module the certificates it
relies on and one :class:`BoundCheck` per measured-against-certified comparison; the rules
that decide whether a bound *applies* live here and nowhere else, and the console,
``summary.json``, sweeps and ``cortege reproduce`` all render the same :class:`Verdict`.

A bound applies only where its theorem's hypotheses hold in that run:

- its certificate holds, and so does every certificate it is built on (a follower's ρ is
  its predecessor's certified input bound: Assumption 3.2);
- no input limit was active (the theorems assume none) and the speed stayed above the
  floor ``v_min`` of the inverse linearisation (below it (2.5) is not exact);
- measurement noise, when present, is in the bound (its noise terms), or the bound is
  marked not applicable;
- the predecessor's measured ‖u‖ stayed within the follower's ρ (Assumption 3.2 checked on
  the simulation);
- it is compared per batch member, from that member's own initial state.

A bound that applies but exceeds the scenario's scale (μ₁ of Theorem 2.2, or ten
formation spacings) is *vacuous*: true, but it says nothing, and the verdict says so.

Every comparison is made by :func:`compare`, so a row's ratio and its flag are computed on
the same samples with the same allowance and can never contradict each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .metrics import min_abs
from .safety import intervention_reason

#: Relative allowance of a comparison (round-off of a bound evaluated in float64).
RTOL = 1e-9
#: Absolute allowance [same unit as the bound]: a robot that starts exactly on its target has a
#: zero envelope, and its simulated error is round-off, not a violation.
ATOL = 1e-9
#: A bound is vacuous when it exceeds this many formation spacings (or μ₁ where given).
SPACINGS_FOR_SCALE = 10.0


@dataclass(frozen=True)
class Comparison:
    """``measured ≤ bound·(1 + rtol) + atol`` sample by sample.

    ``ratio`` is ``max measured / (bound + atol)`` over the same samples and ``holds`` is
    ``ratio ≤ 1 + rtol``, so the two always agree.  ``violations`` counts the samples above.
    """

    ratio: float
    holds: bool
    violations: int
    samples: int
    measured_max: float
    bound_max: float
    allowance: float = ATOL  # the atol of this comparison [the bound's unit]

    def to_dict(self) -> dict:
        """JSON-ready: a bound that does not exist (infinite) is None."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in self.__dict__.items()}


def status_of(certified: bool, bounds_hold: bool | None, alarms: bool, bounds: bool, bounds_applicable: bool) -> str:
    """:attr:`Verdict.status` from the fields it is made of (also those of a summary.json's
    ``verdict``): fail when a certificate does not hold, an applicable bound was violated or an
    alarm was raised; warn when some bound of a certified run does not apply; ok otherwise."""
    if not certified or bounds_hold is False or alarms:
        return "fail"
    return "warn" if bounds and not bounds_applicable else "ok"


def compare(measured, bound, *, rtol: float = RTOL, atol: float = ATOL) -> Comparison:
    """Compare measured samples with their bound (broadcast against each other)."""
    m, b = np.broadcast_arrays(np.asarray(measured, dtype=float), np.asarray(bound, dtype=float))
    if m.size == 0:
        return Comparison(0.0, True, 0, 0, 0.0, 0.0, atol)
    ratio = m / (np.maximum(b, 0.0) + atol)
    above = ratio > 1.0 + rtol
    return Comparison(float(ratio.max()), not bool(above.any()), int(above.sum()), int(m.size), float(m.max()),
                      float(b.max()), atol)


@dataclass(frozen=True)
class CertificateCheck:
    """One certificate the run relies on."""

    name: str
    certified: bool
    reason: str = ""  # why not, when not

    def to_dict(self) -> dict:
        return {"name": self.name, "certified": self.certified, "reason": self.reason or None}


def certificate_check(name: str, certificate) -> CertificateCheck:
    """A :class:`CertificateCheck` of any cortege certificate (it has ``certified``, ``status``
    and ``verification``); the reason names the solver status and the re-verification."""
    if certificate.certified:
        return CertificateCheck(name, True)
    ver = "passed" if certificate.verification.passed else "failed"
    return CertificateCheck(name, False, f"solver status {certificate.status}, numpy re-verification {ver}")


@dataclass(frozen=True)
class BoundCheck:
    """One measured-against-certified comparison, with whether it applies in this run.

    ``status`` is ``"holds"``, ``"violated"``, ``"vacuous"`` (applies and holds but exceeds the
    scenario's scale) or ``"not applicable"``; ``reason`` says why for the last two.
    """

    name: str
    robot: int | None
    comparison: Comparison
    applicable: bool
    reason: str = ""
    vacuous: bool = False
    bound: float | None = None  # the representative value shown (e.g. a radius), else the bound's max
    unit: str = ""

    @property
    def holds(self) -> bool | None:
        return self.comparison.holds if self.applicable else None

    @property
    def status(self) -> str:
        if not self.applicable:
            return "not applicable"
        if not self.comparison.holds:
            return "violated"
        return "vacuous" if self.vacuous else "holds"

    def line(self) -> str:
        """One line for the console: what, for whom, the status and the numbers."""
        who = f"robot {self.robot}: " if self.robot is not None else ""
        value = self.bound if self.bound is not None else self.comparison.bound_max
        nums = f"measured max {self.comparison.measured_max:.4g} vs bound {value:.4g}{self.unit}"
        if self.status == "not applicable":
            return f"{who}{self.name}: not applicable ({self.reason}); {nums}"
        if self.status == "vacuous":
            return f"{who}{self.name}: holds but vacuous ({self.reason}); {nums}"
        return f"{who}{self.name}: {self.status.upper() if self.status == 'violated' else self.status} " \
               f"(max ratio {self.comparison.ratio:.3g}); {nums}"

    def to_dict(self) -> dict:
        return {"name": self.name, "robot": self.robot, "status": self.status, "applicable": self.applicable,
                "holds": self.holds, "vacuous": self.vacuous, "reason": self.reason or None,
                "bound": None if self.bound is None or not math.isfinite(self.bound) else self.bound, **{f"max_{k}" if k == "ratio" else k: v
                                        for k, v in self.comparison.to_dict().items()}}


def check(name: str, robot: int | None, measured, bound, *, reasons=(), scale: float | None = None,
          shown: float | None = None, unit: str = "", rtol: float = RTOL, atol: float = ATOL) -> BoundCheck:
    """A :class:`BoundCheck` of ``measured`` against ``bound``.

    reasons : why the bound does not apply in this run (empty: it applies).
    shown : the bound's representative value (e.g. its largest value over the steady-state
        window); default: the bound's largest value.
    scale : the scenario's length (or input) scale; the bound is vacuous when ``shown`` exceeds it.
    """
    comp = compare(measured, bound, rtol=rtol, atol=atol)
    reasons = [r for r in reasons if r]
    judged = shown if shown is not None else comp.bound_max
    vac = scale is not None and math.isfinite(scale) and (not math.isfinite(judged) or judged > scale)
    why = "; ".join(reasons) if reasons else (f"bound {judged:.4g}{unit} exceeds the scenario's scale "
                                              f"{scale:.4g}{unit}" if vac else "")
    return BoundCheck(name, robot, comp, not reasons, why, vac and not reasons, shown, unit)


@dataclass(frozen=True)
class Verdict:
    """The run's verdict: certificates, bound checks and the notes that explain them.

    certified : every certificate the run relies on holds.
    bounds_applicable : every bound the run reports applies in this run.
    bounds_hold : every applicable bound held (None when no bound applies or none was checked).
    notes : one-line reasons, the most important first (certificates, applicability,
        violations, vacuous bounds, advisories).
    """

    certified: bool
    bounds_applicable: bool
    bounds_hold: bool | None
    notes: tuple[str, ...]
    certificates: tuple[CertificateCheck, ...]
    bounds: tuple[BoundCheck, ...] = field(default=())
    #: what happened in the run whatever the certificates say (a collision, a deadlock): first in
    #: the notes and appended to the headline
    alarms: tuple[str, ...] = field(default=())

    @classmethod
    def build(cls, certificates, bounds=(), run_reasons=(), advisories=(), alarms=()) -> "Verdict":
        certificates, bounds, alarms = tuple(certificates), tuple(bounds), tuple(a for a in alarms if a)
        notes: list[str] = list(alarms)
        for c in certificates:
            if not c.certified:
                notes.append(f"{c.name}: not certified — {c.reason}" if c.reason else f"{c.name}: not certified")
        notes += [r for r in run_reasons if r]
        seen = set()
        for b in bounds:
            who = f"robot {b.robot}: " if b.robot is not None else ""
            if b.status == "not applicable" and b.reason not in seen and b.reason not in run_reasons:
                seen.add(b.reason)
                notes.append(f"{who}{b.name} not applicable: {b.reason}")
        for b in bounds:
            if b.status == "violated":
                notes.append(b.line())
        for b in bounds:
            if b.status == "vacuous":
                notes.append(b.line())
        notes += [a for a in advisories if a]
        applicable = [b for b in bounds if b.applicable]
        return cls(
            certified=all(c.certified for c in certificates) and bool(certificates),
            bounds_applicable=bool(bounds) and len(applicable) == len(bounds),
            bounds_hold=(all(b.comparison.holds for b in applicable) if applicable else None),
            notes=tuple(notes),
            certificates=certificates,
            bounds=bounds,
            alarms=alarms,
        )

    @property
    def status(self) -> str:
        """``"ok"``, ``"warn"`` or ``"fail"``: fail when a certificate does not hold, an applicable
        bound was violated or the run raised an alarm (a collision, a deadlock); warn when it is
        certified and nothing was violated but some bound does not apply in this run; ok
        otherwise.  The colour of every rendering of a verdict (report.html, the notebook, the
        reproduction), and what a reproduction keeps of it beside the headline."""
        return status_of(self.certified, self.bounds_hold, bool(self.alarms), bool(self.bounds), self.bounds_applicable)

    def headline(self) -> str:
        """The console's first result line: the certificates' and bounds' verdict, then any alarm."""
        head = self._headline()
        return head if not self.alarms else f"{head} — {'; '.join(self.alarms)}"

    def _headline(self) -> str:
        if not self.certified:
            rest = self.notes[len(self.alarms):]
            return "NOT CERTIFIED: " + (rest[0] if rest else "no certificate")
        if self.bounds_hold is False:
            first = next(b for b in self.bounds if b.status == "violated")
            return "CERTIFIED, but a certified bound was VIOLATED: " + first.line()
        if not self.bounds:
            return "CERTIFIED (nothing simulated to check)"
        if not self.bounds_applicable:
            n = sum(not b.applicable for b in self.bounds)
            first = next(b for b in self.bounds if not b.applicable)
            held = "" if self.bounds_hold is None else ("; the applicable ones hold" if self.bounds_hold else "")
            return (f"CERTIFIED, but {n} of {len(self.bounds)} bounds do not apply in this run "
                    f"({first.reason}){held}")
        vac = sum(b.vacuous for b in self.bounds)
        return "CERTIFIED — every bound applies and holds" + (f" ({vac} vacuous)" if vac else "")

    def to_dict(self) -> dict:
        return {
            "certified": self.certified,
            "bounds_applicable": self.bounds_applicable,
            "bounds_hold": self.bounds_hold,
            "headline": self.headline(),
            "status": self.status,
            "notes": list(self.notes),
            "alarms": list(self.alarms),
            "certificates": [c.to_dict() for c in self.certificates],
            "bounds": [b.to_dict() for b in self.bounds],
        }


# --------------------------------------------------------------------------- run-wide rules
def run_reasons(trajectory, v_min: float, speed) -> list[str]:
    """Why no bound of this run applies: an input limit that was active, the speed floor, or a
    safety filter that changed u (:func:`cortege.analysis.safety.intervention_reason`).

    ``trajectory.counts`` holds, per limit, the number of steps (per batch member and robot) it
    was active; ``speed`` the recorded speeds v (any shape; between recorded samples the floor
    may have been reached unseen: record more often to be sure).
    """
    min_speed = min_abs(speed)
    out = []
    steps = max(1, trajectory.n_steps * trajectory.batch)
    for name in ("u_max", "a_max", "omega_max"):
        c = trajectory.counts.get(name)
        if c is not None and int(c.sum()) > 0:
            per_robot = c.sum(axis=0) / steps
            out.append(f"saturation {name} active on {100 * float(per_robot.max()):.3g} % of steps "
                       f"(robot {int(per_robot.argmax()) + 1}); the theorems assume no saturation")
    if min_speed < v_min:
        out.append(f"speed fell to {min_speed:.3g} m/s, below the floor v_min = {v_min:g} of the inverse "
                   "linearisation (2.5), which is then not exact")
    filtered = intervention_reason(trajectory)
    if filtered:
        out.append(filtered)
    return out


def noise_reason(scenario, accounted: bool) -> str:
    """The reason a bound does not apply under measurement noise it does not account for."""
    if scenario.noise is None or accounted:
        return ""
    return "measurement noise is present but not in this bound's certificate"


def formation_scale(offsets, mu1: float | None = None) -> float:
    """The length beyond which a follower's error bound says nothing: μ₁ where the design has
    it, else ten times the largest formation spacing ‖dⁱ‖ (start and end of the offsets)."""
    if mu1 is not None:
        return float(mu1)
    if offsets is None:
        return math.inf
    spans = [np.linalg.norm(np.asarray(offsets.evaluate(0.0)[0]), axis=-1).max()]
    final = getattr(offsets, "final", None)
    if final is not None:
        spans.append(np.linalg.norm(np.asarray(final()), axis=-1).max())
    targets = getattr(offsets, "targets", None)
    if targets is not None:
        spans.append(np.linalg.norm(np.asarray(targets), axis=-1).max())
    spacing = float(max(spans))
    return SPACINGS_FOR_SCALE * spacing if spacing > 0 else math.inf
