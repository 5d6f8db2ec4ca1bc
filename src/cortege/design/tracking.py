"""Trajectory-tracking designs of Chapter 2: Theorems 2.1 and 2.2, and certifying a given K.

Theorem 2.1 (LMI 2.8): find ``R ≻ 0, S`` with ``RAᵀ + AR + SᵀBᵀ + BS + αR ≺ 0``;
``K = SR⁻¹``, ``P = R⁻¹`` give ``V̇ ≤ −αV`` for ``V = eᵀPe`` (2.9)–(2.10), so

    ‖e(t)‖ ≤ √κ(P) · e^{−αt/2} · ‖e(0)‖,   κ(P) = λ_max(P)/λ_min(P).

Theorem 2.2 (LMIs 2.11–2.13) adds ``[[η²R, Sᵀ], [S, I]] ≻ 0`` (⇔ ``KᵀK ≺ η²P``, (2.15))
and ``R ≻ 4·diag(μ₁², μ₁², μ₂², μ₂²)``; then ``‖Ke(t)‖ < η`` for all t ≥ 0 from every
``e(0)`` with ``e(0)ᵀPe(0) < 1`` (2.16)–(2.18), in particular from every e(0) whose
components satisfy ``|e_px|, |e_py| ≤ μ₁`` and ``|e_vx|, |e_vy| ≤ μ₂`` (2.19).  Note that
the bound is on the feedback part ``Ke`` of ``u = Ke + a_r`` (the thesis's "a").

Strictness.  Each ``≺ 0`` is posed with a relative margin ``m`` (default 1e-6): (2.11)
with ``α + m`` in place of α, (2.12) with its diagonal blocks scaled by ``1 − m``, (2.13)
as ``R ⪰ 4(1 + m)D``.  Theorem 2.1 alone is homogeneous in (R, S), so it is normalised
by ``R ⪰ I`` and the condition number of R is minimised (a well-conditioned P makes the
envelope above tight; if that solve is inaccurate, plain feasibility is solved instead).
Theorem 2.2 is posed as a feasibility problem.

Certifying a given K.  The same inequalities with K fixed are LMIs in P alone
((2.9), (2.14), and ``P ≺ ¼D⁻¹``, the P-form of (2.13)); :func:`certify_gain` solves
them as a feasibility problem (normalised by ``P ⪰ I`` for Theorem 2.1).  The largest α that Theorem 2.1 certifies for K is ``2·min(−Re λ(A+BK))`` (a
supremum, not attained when A+BK is not diagonalisable); for Theorem 2.2 it is found by
bisection on a parametrised problem (:func:`max_certified_alpha`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..control import gain_matrix
from ..errors import InfeasibleDesign, SolverFailure
from ..model import A, B
from ..checks import finite_number
from ._lmi import DEFAULT_SOLVER, LMIProblem, SolveResult
from .certificate import Certificate, solved
from .verification import DEFAULT_RTOL, Verification, check_positive_definite, term_scale

DEFAULT_MARGIN = 1e-6


@dataclass(frozen=True)
class TrackingSpec:
    """Parameters of Theorem 2.1 (``alpha`` only) or 2.2 (``alpha``, ``eta``, ``mu1``, ``mu2``).

    alpha : decay rate of V = eᵀPe [1/s]; ‖e‖ then decays at rate α/2.
    eta   : bound on ‖Ke(t)‖ [m/s²].
    mu1   : envelope of each position-error component [m].
    mu2   : envelope of each velocity-error component [m/s].
    """

    alpha: float
    eta: float | None = None
    mu1: float | None = None
    mu2: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "alpha", finite_number(self.alpha, "alpha"))
        given = [x is not None for x in (self.eta, self.mu1, self.mu2)]
        if any(given) and not all(given):
            raise ValueError(
                "Theorem 2.2 needs all of `eta`, `mu1` and `mu2`; give all three, or none for Theorem 2.1."
            )
        if all(given):
            for name in ("eta", "mu1", "mu2"):
                object.__setattr__(self, name, finite_number(getattr(self, name), name))

    @property
    def theorem(self) -> str:
        return "2.2" if self.eta is not None else "2.1"

    @property
    def envelope(self) -> np.ndarray | None:
        """``D = diag(μ₁², μ₁², μ₂², μ₂²)`` of (2.13), or None for Theorem 2.1."""
        if self.eta is None:
            return None
        return np.diag([self.mu1**2, self.mu1**2, self.mu2**2, self.mu2**2])

    def to_dict(self) -> dict:
        return {"theorem": self.theorem, "alpha": self.alpha, "eta": self.eta, "mu1": self.mu1, "mu2": self.mu2}


def gain_from_pair(k1: float, k2: float) -> np.ndarray:
    """``K = [k₁ I₂, k₂ I₂]``, the structure of the thesis's gains (2.34)
    (:func:`cortege.control.gain_matrix` of ``[k1, k2]``)."""
    return gain_matrix([k1, k2])


def verify_tracking(
    K: np.ndarray, P: np.ndarray, spec: TrackingSpec, rtol: float = DEFAULT_RTOL
) -> Verification:
    """Re-check Theorem 2.1/2.2's inequalities on (K, P) with numpy eigenvalues.

    Checks, each as ``F ≻ 0`` (see :mod:`cortege.design.verification`):
    ``P`` itself; ``−[(A+BK)ᵀP + P(A+BK) + αP]`` (2.9); and for Theorem 2.2
    ``[[η²P, Kᵀ], [K, I]]`` (2.14) and ``¼D⁻¹ − P`` (the P-form of (2.13)).  The differences
    (2.9) and (2.13) are checked relative to the size of their terms, so that one which cancels
    to round-off (only semidefinite) is refused.
    """
    Acl = A + B @ K
    PA = P @ Acl
    checks = [
        check_positive_definite(P, "P positive definite", "P ≻ 0", rtol),
        check_positive_definite(
            -(PA.T + PA + spec.alpha * P), "decay rate", "(2.9) (A+BK)ᵀP + P(A+BK) + αP ≺ 0", rtol,
            scale=term_scale(PA, PA, spec.alpha * P),
        ),
    ]
    if spec.theorem == "2.2":
        checks.append(
            check_positive_definite(
                np.block([[spec.eta**2 * P, K.T], [K, np.eye(2)]]),
                "input bound",
                "(2.14) [[η²P, Kᵀ], [K, I]] ≻ 0",
                rtol,
            )
        )
        quarter = 0.25 * np.linalg.inv(spec.envelope)
        checks.append(
            check_positive_definite(
                quarter - P, "error envelope", "(2.13) P ≺ ¼·diag(μ₁⁻², μ₁⁻², μ₂⁻², μ₂⁻²)", rtol,
                scale=term_scale(quarter, P),
            )
        )
    return Verification(tuple(checks), rtol)


@dataclass(frozen=True)
class TrackingCertificate(Certificate):
    """A tracking gain with the Lyapunov matrix that certifies it.

    ``certified`` is True only when the solver reported ``optimal`` and every inequality
    re-verified with numpy; :meth:`guarantees` is empty otherwise.
    """

    spec: TrackingSpec
    K: np.ndarray
    P: np.ndarray
    origin: str  # "synthesised" or "given"
    R: np.ndarray | None = field(default=None, repr=False)
    S: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", gain_matrix(self.K, "K"))
        P = np.asarray(self.P, dtype=float)
        if P.shape != (4, 4):
            raise ValueError(f"P has the wrong shape; expected (4, 4) instead of {P.shape}.")
        object.__setattr__(self, "P", 0.5 * (P + P.T))

    @property
    def theorem(self) -> str:
        return self.spec.theorem

    @property
    def closed_loop_eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(A + B @ self.K)

    @property
    def condition_number(self) -> float | None:
        """κ(P) = λ_max(P)/λ_min(P), or None when P is not positive definite (nothing certified)."""
        eig = np.linalg.eigvalsh(self.P)
        return float(eig[-1] / eig[0]) if eig[0] > 0 else None

    def lyapunov_level(self, e: np.ndarray) -> np.ndarray:
        """``eᵀPe`` for errors of shape (..., 4)."""
        e = np.asarray(e, dtype=float)
        return np.einsum("...i,ij,...j->...", e, self.P, e)

    def error_envelope(self, e0: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Theorem 2.1's bound ``‖e(t)‖ ≤ √(e₀ᵀPe₀/λ_min(P)) · e^{−αt/2}``.

        e0 : shape (..., 4); t : shape (T,); returns shape (T, ...).
        """
        lam_min = float(np.linalg.eigvalsh(self.P)[0])
        level = np.sqrt(self.lyapunov_level(e0) / lam_min)
        return np.exp(-0.5 * self.spec.alpha * np.asarray(t, dtype=float)).reshape((-1,) + (1,) * np.ndim(level)) * level

    def admits_initial_error(self, e0: np.ndarray) -> np.ndarray:
        """Theorem 2.2's hypothesis (2.18): ``e₀ᵀPe₀ < 1`` (elementwise over leading axes)."""
        return self.lyapunov_level(e0) < 1.0

    def guarantees(self) -> dict:
        """The guaranteed quantities, or an empty dict when the certificate does not hold."""
        if not self.certified:
            return {}
        g = {
            "lyapunov_decay_rate": self.spec.alpha,
            "error_decay_rate": 0.5 * self.spec.alpha,
            "overshoot_factor": math.sqrt(self.condition_number),
            "statement": "‖e(t)‖ ≤ √(e₀ᵀPe₀/λ_min(P))·exp(−αt/2) (Theorem 2.1)",
        }
        if self.theorem == "2.2":
            g["feedback_input_bound"] = self.spec.eta
            g["statement"] += "; ‖Ke(t)‖ < η for every e₀ with e₀ᵀPe₀ < 1 (Theorem 2.2)"
        return g

    def summary_line(self) -> str:
        return (
            f"Theorem {self.theorem} ({self.origin} K): {self._verdict} — solver {self.solver} status {self.status}, "
            f"verification {'passed' if self.verification.passed else 'failed'}"
        )

    def report_lines(self) -> list[str]:
        eig = self.closed_loop_eigenvalues
        return [self.summary_line(),
                f"K =\n{np.array2string(self.K, precision=6, suppress_small=True)}",
                f"P =\n{np.array2string(self.P, precision=6)}",
                f"closed-loop eigenvalues: {', '.join(f'{z.real:.4g}{z.imag:+.4g}j' for z in eig)}",
                *self.check_lines(),
                *(f"  guarantee {k}: {v}" for k, v in self.guarantees().items())]

    def to_dict(self) -> dict:
        return {
            "theorem": self.theorem,
            "spec": self.spec.to_dict(),
            "origin": self.origin,
            "K": self.K.tolist(),
            "P": self.P.tolist(),
            **self.solve_dict(),
            "closed_loop_eigenvalues": [[z.real, z.imag] for z in self.closed_loop_eigenvalues],
            "condition_number_P": self.condition_number,
            "guarantees": self.guarantees(),
            "verification": self.verification.to_dict(),
        }


# --------------------------------------------------------------------------- synthesis
def _synthesis_problem(
    spec: TrackingSpec, margin: float, well_conditioned: bool = True
) -> tuple[LMIProblem, object, object]:
    prob = LMIProblem()
    R = prob.symmetric("R", 4)
    S = prob.matrix("S", (2, 4))
    alpha = prob.parameter("alpha", spec.alpha)
    prob.psd(-(R @ A.T + A @ R + S.T @ B.T + B @ S + (alpha + margin) * R))
    if spec.theorem == "2.1":
        prob.psd(R - np.eye(4))  # normalisation; (2.8) is homogeneous in (R, S)
        if well_conditioned:
            t = prob.scalar("t")
            prob.psd(t * np.eye(4) - R)
            prob.minimize(t)
    else:
        prob.psd(prob.block([[(1 - margin) * spec.eta**2 * R, S.T], [S, (1 - margin) * np.eye(2)]]))
        prob.psd(R - 4 * (1 + margin) * spec.envelope)
    return prob, R, S


def _raise_for_status(result: SolveResult, what: str) -> None:
    if result.status in ("failed", "unbounded"):
        raise SolverFailure(
            f"{what}: solver {result.solver} failed ({result.solver_status}). "
            "Try another solver (--solver SCS) or rescale the parameters."
        )


def design_tracking(
    spec: TrackingSpec, *, solver: str = DEFAULT_SOLVER, margin: float = DEFAULT_MARGIN, rtol: float = DEFAULT_RTOL
) -> TrackingCertificate:
    """Synthesise K by Theorem 2.1 (``spec.eta is None``) or Theorem 2.2.

    Raises :class:`InfeasibleDesign` naming the theorem and what to relax; for
    Theorem 2.2 the message includes the largest α feasible with the given η, μ₁, μ₂.
    An inaccurate solve is returned with ``certified = False`` and no guarantees.
    """
    prob, _, _ = _synthesis_problem(spec, margin)
    result = prob.solve(solver)
    if result.status == "inaccurate" and spec.theorem == "2.1":
        # Minimising κ(R) drives the solver to the boundary; plain feasibility is robust.
        prob, _, _ = _synthesis_problem(spec, margin, well_conditioned=False)
        result = prob.solve(solver)
    what = f"Theorem {spec.theorem} synthesis"
    _raise_for_status(result, what)
    if result.status == "infeasible":
        raise InfeasibleDesign(_infeasible_message(spec, solver, margin))
    R, S = result.values["R"], result.values["S"]
    R = 0.5 * (R + R.T)
    P = np.linalg.inv(R)
    K = S @ P
    return TrackingCertificate(
        spec=spec,
        K=K,
        P=P,
        origin="synthesised",
        **solved(result),
        margin=margin,
        verification=verify_tracking(K, P, spec, rtol),
        R=R,
        S=S,
    )


def _infeasible_message(spec: TrackingSpec, solver: str, margin: float) -> str:
    if spec.theorem == "2.1":  # (A, B) is controllable: Theorem 2.1 is feasible for every α.
        return f"Theorem 2.1 reported infeasible for α={spec.alpha:g}; this should not happen — try --solver SCS."
    best = max_feasible_alpha(spec.eta, spec.mu1, spec.mu2, solver=solver, margin=margin)
    head = (
        f"Theorem 2.2 is infeasible for α={spec.alpha:g}, η={spec.eta:g}, μ1={spec.mu1:g}, μ2={spec.mu2:g}: "
        "LMIs (2.11)–(2.13) have no solution. "
    )
    if best is None:
        return head + "No α > 0 is feasible with this η, μ1, μ2: raise η or shrink μ1/μ2."
    return head + f"Lower α (the largest feasible with this η, μ1, μ2 is ≈ {best:.6g}), raise η, or shrink μ1/μ2."


def _bisect(feasible, lo: float, hi: float, rel_tol: float, max_iter: int = 60) -> float:
    """Largest x in [lo, hi] with feasible(x), assuming feasible(lo) and monotonicity."""
    for _ in range(max_iter):
        if hi - lo <= rel_tol * max(hi, 1e-300):
            break
        mid = 0.5 * (lo + hi)
        if feasible(mid):
            lo = mid
        else:
            hi = mid
    return lo


def max_feasible_alpha(
    eta: float, mu1: float, mu2: float, *, solver: str = DEFAULT_SOLVER, margin: float = DEFAULT_MARGIN,
    rel_tol: float = 1e-4,
) -> float | None:
    """The largest α for which Theorem 2.2's synthesis LMIs are feasible (bisection), or None.

    One parametrised problem is built and re-solved for each trial α.
    """
    spec = TrackingSpec(alpha=1.0, eta=eta, mu1=mu1, mu2=mu2)
    prob, _, _ = _synthesis_problem(spec, margin)

    def feasible(alpha: float) -> bool:
        prob.set("alpha", alpha)
        return prob.solve(solver, fallback=False).status == "optimal"

    if not feasible(1e-9):
        return None
    lo, hi = 1e-9, 1.0
    while feasible(hi):
        lo, hi = hi, 2.0 * hi
        if hi > 1e6:
            return lo
    return _bisect(feasible, lo, hi, rel_tol)


# --------------------------------------------------------------------------- certification
def _certify_problem(K: np.ndarray, spec: TrackingSpec, margin: float) -> tuple[LMIProblem, object]:
    prob = LMIProblem()
    P = prob.symmetric("P", 4)
    alpha = prob.parameter("alpha", spec.alpha)
    Acl = A + B @ K
    prob.psd(-(Acl.T @ P + P @ Acl + (alpha + margin) * P))
    if spec.theorem == "2.1":
        prob.psd(P - np.eye(4))  # normalisation; (2.9) is homogeneous in P
    else:
        prob.psd(prob.block([[(1 - margin) * spec.eta**2 * P, K.T], [K, (1 - margin) * np.eye(2)]]))
        prob.psd(0.25 * (1 - margin) * np.linalg.inv(spec.envelope) - P)
    return prob, P


def certify_gain(
    K, spec: TrackingSpec, *, solver: str = DEFAULT_SOLVER, margin: float = DEFAULT_MARGIN, rtol: float = DEFAULT_RTOL
) -> TrackingCertificate:
    """Does some P make the given K satisfy Theorem 2.1/2.2's inequalities?

    Returns a certificate whether or not one exists: ``certified`` says which, and an
    infeasible problem gives ``status = "infeasible"`` with P = 0 (nothing is claimed).
    """
    K = gain_matrix(K, "K")
    prob, _ = _certify_problem(K, spec, margin)
    result = prob.solve(solver)
    _raise_for_status(result, f"Theorem {spec.theorem} certification")
    if result.status == "infeasible":
        P = np.zeros((4, 4))
        verification = Verification(
            (check_positive_definite(P, "P positive definite", "P ≻ 0", rtol),), rtol
        )
    else:
        P = result.values["P"]
        verification = verify_tracking(K, P, spec, rtol)
    return TrackingCertificate(
        spec=spec,
        K=K,
        P=P,
        origin="given",
        **solved(result),
        margin=margin,
        verification=verification,
    )


def spectral_alpha(K) -> float | None:
    """``2·min(−Re λ(A+BK))``: the supremum of the α Theorem 2.1 certifies for K.

    None when A+BK is not Hurwitz (no α > 0 is certified).
    """
    K = gain_matrix(K, "K")
    sup = float(-2.0 * np.max(np.linalg.eigvals(A + B @ K).real))
    return sup if sup > 0 else None


def max_certified_alpha(
    K, spec: TrackingSpec | None = None, *, solver: str = DEFAULT_SOLVER, margin: float = DEFAULT_MARGIN,
    rel_tol: float = 1e-4,
) -> float | None:
    """The largest α for which ``certify_gain(K, …)`` succeeds, by bisection on α.

    With ``spec`` None or Theorem 2.1 only the decay inequality (2.9) is imposed; with a
    Theorem 2.2 spec its η, μ₁, μ₂ are kept and only α varies.  Returns None when no
    α > 0 is certified.  The parametrised problem is built once.
    """
    K = gain_matrix(K, "K")
    sup = spectral_alpha(K)
    if sup is None:
        return None
    base = spec if spec is not None else TrackingSpec(alpha=sup / 2)
    base = TrackingSpec(alpha=sup / 2, eta=base.eta, mu1=base.mu1, mu2=base.mu2)
    prob, _ = _certify_problem(K, base, margin)

    def feasible(alpha: float) -> bool:
        prob.set("alpha", alpha)
        return prob.solve(solver, fallback=False).status == "optimal"

    lo = sup * 1e-6
    if not feasible(lo):
        return None
    return _bisect(feasible, lo, sup, rel_tol)
