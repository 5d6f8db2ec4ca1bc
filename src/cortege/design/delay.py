"""Theorem 4.1: delayed measurements ``uⁱ = Kⁱ eⁱ(t − τ(t))``, ``0 ≤ τ ≤ h``, ``|τ̇| ≤ b < 1``.

For given K, α, 0 < ξ < α, h and b, LMI (4.12)–(4.13) asks for ``P ≻ 0``, ``Q ⪰ 0``,
``Z₁, Z₂ ⪰ 0`` (4×4), ``N = [N₁; N₂]`` (8×4, as DESIGN.md reads it), and ``δ₁, δ₂, ς₁ > 0``
with (block rows of sizes 8, 8, 2, 4, 2)

    𝔼 = [[ℰ + hZ + Ñ,  hN[A BK],   hNB,   hN,    [PB; 0]],
         [  *,         −hZe^{−ξh},  0,     0,     0     ],
         [  *,          *,         −hδ₁I,  0,     0     ],
         [  *,          *,          *,    −hδ₂I,  0     ],
         [  *,          *,          *,     *,    −ς₁I   ]]  ≺ 0,

    ℰ = [[PA + AᵀP + Q + αP,  PBK], [KᵀBᵀP, −(1−b)Qe^{−ξh}]],   Z = diag(Z₁, Z₂),
    Ñ = [[N₁ + N₁ᵀ, −N₁ + N₂ᵀ], [−N₁ᵀ + N₂, −N₂ − N₂ᵀ]].

Then the error converges at rate ξ/2 to the ball of radius (4.14)
``r = √(ρ²(ς₁ + hδ₁)/(ξ λ_min(P)))``, ρ the bound on the predecessor's acceleration.

Homogeneity.  (4.12) is homogeneous in all its variables, and r depends only on the ratio
(ς₁ + hδ₁)/λ_min(P).  So :func:`design_delay` normalises ``P ⪰ I`` and, with
``tightest=True``, minimises ``ς₁ + hδ₁`` (by bisection on a cap, each step a feasibility
problem: the direct minimisation leaves δ₂, Q, Z unbounded and solvers inaccurate): the
smallest radius (4.12) can certify for this K, to ``rel_tol``.  Without it, a feasible point is returned and its
radius reported as the thesis would compute it.

Strictness: (4.12) is posed as ``𝔼 ⪯ −m·I`` relative to the normalisation P ⪰ I (so m
is a true margin), δ's and ς₁ ≥ m.  Every certificate re-checks with numpy eigenvalues
that 𝔼 ≺ 0, P ≻ 0, Q, Z ⪰ 0 and the scalars are positive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..checks import finite_number
from ..control import gain_matrix
from ..errors import InfeasibleDesign, SolverFailure
from ..model import A, B
from ._lmi import DEFAULT_SOLVER, LMIProblem
from .certificate import Certificate, solved
from .verification import DEFAULT_RTOL, InequalityCheck, Verification, check_positive_definite, term_scale

DEFAULT_DELAY_MARGIN = 1e-7


@dataclass(frozen=True)
class DelaySpec:
    """Theorem 4.1's data: rates α > ξ > 0, delay bounds h > 0 and 0 ≤ b < 1, and ρ for the radius."""

    alpha: float
    xi: float
    h: float
    b: float
    rho: float = 0.0

    def __post_init__(self) -> None:
        for name in ("alpha", "xi", "h"):
            object.__setattr__(self, name, finite_number(getattr(self, name), name))
        object.__setattr__(self, "b", finite_number(self.b, "b", strict=False))
        object.__setattr__(self, "rho", finite_number(self.rho, "rho", strict=False))
        if not self.xi < self.alpha:
            raise ValueError(f"Theorem 4.1 needs 0 < ξ < α; got ξ = {self.xi:g}, α = {self.alpha:g}.")
        if not self.b < 1.0:
            raise ValueError(f"Theorem 4.1 needs the delay rate bound b < 1 (4.11b); got b = {self.b:g}.")

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def lmi_matrix(K, P, Q, Z1, Z2, N, delta1, delta2, varsigma1, spec: DelaySpec, xp=np, h=None, g=None, hg=None):
    """𝔼 of (4.12) as a 24×24 block matrix (numpy arrays, or cvxpy expressions with ``xp`` = the builder).

    ``h``, ``g = e^{−ξh}`` and ``hg = h·g`` may be given as cvxpy Parameters (a bisection on h
    then re-solves one problem); by default they come from ``spec``."""
    b, a, xi = spec.b, spec.alpha, spec.xi
    if h is None:
        h = spec.h
        g = math.exp(-xi * h)
        hg = h * g
    BK = B @ K
    N1, N2 = N[:4, :], N[4:, :]
    O = np.zeros
    block = xp.block
    E = block([[P @ A + A.T @ P + Q + a * P, P @ BK], [BK.T @ P, -(1 - b) * (g * Q)]])
    Zd = block([[Z1, O((4, 4))], [O((4, 4)), Z2]])
    Nt = block([[N1 + N1.T, -N1 + N2.T], [-N1.T + N2, -N2 - N2.T]])
    ABK = np.hstack((A, BK))  # [A  BK], 4×8
    PB0 = block([[P @ B], [O((4, 2))]])
    I2, I4 = np.eye(2), np.eye(4)
    return block([
        [E + h * Zd + Nt, h * (N @ ABK), h * (N @ B), h * N, PB0],
        [h * (N @ ABK).T, -(hg * Zd), O((8, 2)), O((8, 4)), O((8, 2))],
        [h * (N @ B).T, O((2, 8)), -(h * delta1) * I2, O((2, 4)), O((2, 2))],
        [h * N.T, O((4, 8)), O((4, 2)), -(h * delta2) * I4, O((4, 2))],
        [PB0.T, O((2, 8)), O((2, 2)), O((2, 4)), -varsigma1 * I2],
    ])


def radius(spec: DelaySpec, P: np.ndarray, varsigma1: float, delta1: float, rho: float | None = None) -> float:
    """(4.14): ``√(ρ²(ς₁ + hδ₁)/(ξ λ_min(P)))``, with ``spec.rho`` unless ``rho`` is given
    (the LMI does not involve ρ, so one certificate serves every follower's ρ)."""
    lam = float(np.linalg.eigvalsh(P)[0])
    rho = spec.rho if rho is None else rho
    return math.sqrt(rho**2 * (varsigma1 + spec.h * delta1) / (spec.xi * lam))


def verify_delay(K, P, Q, Z1, Z2, N, delta1, delta2, varsigma1, spec: DelaySpec,
                 rtol: float = DEFAULT_RTOL) -> Verification:
    """Re-check Theorem 4.1 on returned matrices: −𝔼 ≻ 0, P ≻ 0, Q, Z₁, Z₂ ⪰ 0, δ₁, δ₂, ς₁ > 0."""
    E = lmi_matrix(K, P, Q, Z1, Z2, N, delta1, delta2, varsigma1, spec)
    # the (1,1) block sums PA + AᵀP + Q + αP + hZ + Ñ: the threshold is relative to those terms too
    terms = term_scale(P @ A, P @ A, Q, spec.alpha * P, spec.h * Z1, spec.h * Z2, N, N, P @ B @ K)
    checks = [
        check_positive_definite(-E, "delay LMI", "(4.12) 𝔼 ≺ 0", rtol, scale=terms),
        check_positive_definite(P, "P positive definite", "P ≻ 0", rtol),
    ]
    for name, M in (("Q", Q), ("Z1", Z1), ("Z2", Z2)):
        eig = float(np.linalg.eigvalsh(0.5 * (M + M.T))[0])
        scale = max(float(np.max(np.abs(np.linalg.eigvalsh(0.5 * (M + M.T))))), 1e-300)
        checks.append(InequalityCheck(f"{name} semidefinite", f"{name} ⪰ 0", eig, -rtol * scale))
    for name, v in (("δ1", delta1), ("δ2", delta2), ("ς1", varsigma1)):
        checks.append(InequalityCheck(f"{name} positive", f"{name} > 0", float(v), 0.0 if v != 0 else 1e-300))
    return Verification(tuple(checks), rtol)


@dataclass(frozen=True)
class DelayCertificate(Certificate):
    """Theorem 4.1's matrices and scalars for a given K, with the radius (4.14) they certify."""

    spec: DelaySpec
    K: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    Z1: np.ndarray
    Z2: np.ndarray
    N: np.ndarray
    delta1: float
    delta2: float
    varsigma1: float
    tightest: bool
    origin: str = "LMI (4.12)"

    @property
    def varsigma(self) -> float:
        """ς = 1/(ς₁ + hδ₁) of Theorem 4.1 (the value (4.24b) allows with equality)."""
        return 1.0 / (self.varsigma1 + self.spec.h * self.delta1)

    @property
    def radius(self) -> float:
        return radius(self.spec, self.P, self.varsigma1, self.delta1)

    def radius_for(self, rho: float) -> float:
        """(4.14) for another bound ρ on the predecessor's acceleration."""
        return radius(self.spec, self.P, self.varsigma1, self.delta1, rho)

    @property
    def rate(self) -> float:
        """λ̄ = ξ/2: the rate at which ‖e‖ approaches the ball."""
        return 0.5 * self.spec.xi

    def guarantees(self) -> dict:
        if not self.certified:
            return {}
        return {"rate": self.rate, "radius": self.radius,
                "statement": f"‖e(t)‖ ≤ ψe^{{−{self.rate:g}t}} + {self.radius:.6g} for every delay with τ ≤ h, "
                             f"|τ̇| ≤ b (Theorem 4.1)"}

    def summary_line(self) -> str:
        return (f"Theorem 4.1 (h = {self.spec.h:g}, b = {self.spec.b:g}, α = {self.spec.alpha:g}, ξ = {self.spec.xi:g})"
                f"{' tightest' if self.tightest else ''}: {self._verdict} — radius {self.radius:.4g}, rate {self.rate:g}, "
                f"solver {self.solver} status {self.status}")

    def report_lines(self) -> list[str]:
        return [self.summary_line(), f"P =\n{np.array2string(self.P, precision=6)}",
                f"ς1 = {self.varsigma1:.6g}, δ1 = {self.delta1:.6g}, δ2 = {self.delta2:.6g}, λ_min(P) = "
                f"{np.linalg.eigvalsh(self.P)[0]:.6g}", *self.check_lines(label="")]

    def to_dict(self) -> dict:
        return {
            "theorem": "4.1", "origin": self.origin, "spec": self.spec.to_dict(), "K": self.K.tolist(),
            "P": self.P.tolist(), "lambda_min_P": float(np.linalg.eigvalsh(self.P)[0]),
            "Q": self.Q.tolist(), "Z1": self.Z1.tolist(), "Z2": self.Z2.tolist(), "N": self.N.tolist(),
            "delta1": self.delta1, "delta2": self.delta2, "varsigma1": self.varsigma1, "varsigma": self.varsigma,
            "tightest": self.tightest, "radius": self.radius, "rate": self.rate, **self.solve_dict(),
            "guarantees": self.guarantees(), "verification": self.verification.to_dict(),
        }


def _build(K, spec: DelaySpec, margin: float, tightest: bool, fixed: dict | None = None,
           cap: float | None = None, h_parameter: bool = False):
    prob = LMIProblem()
    hp = gp = hgp = None
    if h_parameter:  # h, e^{−ξh}, h·e^{−ξh} as Parameters (set them together with set_h)
        g = math.exp(-spec.xi * spec.h)
        hp, gp, hgp = prob.parameter("h", spec.h), prob.parameter("g", g), prob.parameter("hg", spec.h * g)
    fixed = fixed or {}
    P = fixed["P"] if "P" in fixed else prob.symmetric("P", 4)
    Q = prob.symmetric("Q", 4)
    Z1 = prob.symmetric("Z1", 4)
    Z2 = prob.symmetric("Z2", 4)
    N = prob.matrix("N", (8, 4))
    d1 = fixed["delta1"] if "delta1" in fixed else prob.scalar("delta1")
    d2 = fixed["delta2"] if "delta2" in fixed else prob.scalar("delta2")
    s1 = fixed["varsigma1"] if "varsigma1" in fixed else prob.scalar("varsigma1")
    E = lmi_matrix(K, P, Q, Z1, Z2, N, d1, d2, s1, spec, xp=prob, h=hp, g=gp, hg=hgp)
    prob.psd(-E - margin * np.eye(24))
    if "P" not in fixed:
        prob.psd(P - np.eye(4))  # normalisation: (4.12) is homogeneous
    for M in (Q, Z1, Z2):
        prob.psd(M)
    for name, v in (("delta1", d1), ("delta2", d2), ("varsigma1", s1)):
        if name not in fixed:
            prob.scalar_le(margin, v)
    if cap is not None:  # a Parameter: the bisection re-solves one canonicalised problem
        prob.scalar_le(s1 + spec.h * d1, prob.parameter("cap", cap))
    return prob


def design_delay(K: np.ndarray, spec: DelaySpec, *, tightest: bool = True, solver: str = DEFAULT_SOLVER,
                 margin: float = DEFAULT_DELAY_MARGIN, rtol: float = DEFAULT_RTOL,
                 fallback: bool = True, rel_tol: float = 2e-3) -> DelayCertificate:
    """Solve Theorem 4.1's LMI (4.12) for a given K; ``tightest``: minimise the radius (4.14).

    Raises :class:`InfeasibleDesign` naming what to relax when (4.12) has no solution.
    """
    K = gain_matrix(K, "K")
    result = _build(K, spec, margin, False).solve(solver, fallback=fallback)
    what = f"Theorem 4.1 (h = {spec.h:g}, b = {spec.b:g}, α = {spec.alpha:g}, ξ = {spec.xi:g})"
    if result.status in ("failed", "unbounded"):
        raise SolverFailure(f"{what}: solver {result.solver} failed ({result.solver_status}); (4.12) may be "
                            "infeasible or nearly so: lower h, b or α.")
    if result.status == "infeasible":
        raise InfeasibleDesign(f"{what} is infeasible for this K: lower the delay bound h or its rate b, or α "
                               "(cortege margin delay gives the largest h).")
    cert = _certificate(K, spec, result, rtol, False)
    if not tightest or not cert.certified:
        return cert
    # Tightest radius: with P ⪰ I, r² ∝ (ς₁ + hδ₁)/λ_min(P) ≤ ς₁ + hδ₁; minimising it directly
    # leaves δ₂, Q, Z unbounded and the solver inaccurate, so bisect on the cap c ≥ ς₁ + hδ₁
    # with feasibility problems (robust), keeping the best verified certificate.
    best, lo, hi = cert, 0.0, cert.varsigma1 + spec.h * cert.delta1
    total = result.solve_time
    capped = _build(K, spec, margin, False, cap=hi)
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        capped.set("cap", mid)
        r = capped.solve(solver, fallback=False)
        total += r.solve_time
        c = _certificate(K, spec, r, rtol, True) if r.status == "optimal" else None
        if c is not None and c.certified:
            hi = min(mid, c.varsigma1 + spec.h * c.delta1)
            if c.radius < best.radius:
                best = c
        else:
            lo = mid
    return DelayCertificate(**{**best.__dict__, "tightest": True, "solve_time": total})


def _certificate(K, spec, result, rtol, tightest) -> DelayCertificate:
    v = result.values
    sym = {k: 0.5 * (v[k] + v[k].T) for k in ("P", "Q", "Z1", "Z2")}
    d1, d2, s1 = float(v["delta1"]), float(v["delta2"]), float(v["varsigma1"])
    ver = verify_delay(K, sym["P"], sym["Q"], sym["Z1"], sym["Z2"], v["N"], d1, d2, s1, spec, rtol)
    return DelayCertificate(spec=spec, K=K, P=sym["P"], Q=sym["Q"], Z1=sym["Z1"], Z2=sym["Z2"], N=v["N"], delta1=d1,
                            delta2=d2, varsigma1=s1, tightest=tightest, **solved(result), verification=ver)


def check_given(K, spec: DelaySpec, P, varsigma1: float, delta1: float, delta2: float | None = None, *,
                solver: str = DEFAULT_SOLVER, margin: float = 0.0) -> dict:
    """Do some Q, Z₁, Z₂, N (and δ₂ when not given) make a printed (P, ς₁, δ₁, δ₂) satisfy (4.12)?

    A feasibility LMI in the unprinted variables; returns its status and, when feasible,
    whether the numpy re-check passes.
    """
    K = gain_matrix(K, "K")
    fixed = {"P": np.asarray(P, dtype=float), "varsigma1": float(varsigma1), "delta1": float(delta1)}
    if delta2 is not None:
        fixed["delta2"] = float(delta2)
    result = _build(K, spec, margin, False, fixed).solve(solver)
    out = {"status": result.status, "solver": result.solver, "solver_status": result.solver_status,
           "fixed": sorted(fixed)}
    if result.status == "optimal":
        v = result.values
        d2 = fixed.get("delta2", float(v.get("delta2", np.nan)))
        ver = verify_delay(K, fixed["P"], v["Q"], v["Z1"], v["Z2"], v["N"], fixed["delta1"],
                           d2, fixed["varsigma1"], spec)
        out["verified"] = ver.passed
        out["min_eigenvalue_of_minus_E"] = ver.checks[0].min_eigenvalue
        if delta2 is None:
            out["delta2"] = d2
    out["satisfies_4_12"] = bool(out.get("verified", False))
    return out


def max_delay_bound(K: np.ndarray, alpha: float, xi: float, b: float, *, h_hi: float = 10.0,
                    rel_tol: float = 1e-3, solver: str = DEFAULT_SOLVER) -> float | None:
    """The largest h for which (4.12) is feasible (given K, α, ξ, b), by bisection; None if none.

    Feasibility is monotone in h for this LMI family (a solution for h serves every smaller
    h' after the free-weighting terms are rescaled), which the bisection assumes.
    """
    K = gain_matrix(K, "K")
    built = _build(K, DelaySpec(alpha, xi, 0.01, b), DEFAULT_DELAY_MARGIN, False, h_parameter=True)

    def ok(h: float) -> bool:
        spec = DelaySpec(alpha, xi, h, b)
        g = math.exp(-xi * h)
        built.set("h", h)
        built.set("g", g)
        built.set("hg", h * g)
        r = built.solve(solver, fallback=False)
        return r.status == "optimal" and _certificate(K, spec, r, DEFAULT_RTOL, False).certified

    lo, hi = 0.0, None
    h = 0.01
    while h <= h_hi:
        if ok(h):
            lo = h
            h *= 2.0
        else:
            hi = h
            break
    if lo == 0.0:
        return None
    if hi is None:
        return lo
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo
