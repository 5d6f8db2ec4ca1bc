"""Noisy-measurement designs: Theorem 2.3 as written, a well-posed version, Remark 2.1.

Under the law (2.20) ``u = K(e + δ) + a_r`` the error obeys (2.24)
``ė = (A+BK)e + BKδ``.  If, for ``V = eᵀR⁻¹e``,

    (2.28)   [[RAᵀ + AR + SᵀBᵀ + BS + αR,  BS ],
              [SᵀBᵀ,                       −bR]]  ≺ 0,      K = SR⁻¹,

then ``V̇ + αV − b δᵀR⁻¹δ < 0`` and Lemma 2.1 gives, for all t ≥ 0,

    V(t) ≤ e^{−αt} V(0) + (b/α)(1 − e^{−αt}) · max_t δᵀR⁻¹δ.

With ``R ≻ R_l = diag(β₁I, β₂I)`` (2.23a), ``δᵀR⁻¹δ < Δ_p/β₁ + Δ_v/β₂``; with the position
block of R below ``γ₁I`` — the thesis writes ``R ≺ R_r = diag(γ₁I, ε₀⁻¹I)`` (2.23b) —
``‖e_p‖² ≤ γ₁V``, hence the bound (2.33)

    ‖e_p(∞)‖² < (bγ₁/α)(Δ_p/β₁ + Δ_v/β₂).

Remark 2.1 swaps the roles of the blocks to bound ‖e_v(∞)‖ (``target = "velocity"``).

Why the thesis's objective is not the bound.  (2.28) and ``R_l ≺ R`` are homogeneous: if
(R, S, β, γ₁) is feasible, so is (cR, cS, cβ, cγ₁) for every c > 0, and the bound (2.33)
depends only on the ratios γ₁/β.  The thesis minimises ``Ω_β₁β₁ + Ω_β₂β₂ + Ω_γ₁γ₁`` with
``Ω_β < 0 < Ω_γ₁``: scaling every variable by c multiplies this objective by c, so it is
unbounded below but for the ``ε₀⁻¹`` entries of R_r, and its optimum is wherever the
velocity block of R meets that cap — a point fixed by ε₀ and Ω, not by the bound.
``formulation = "thesis"`` solves exactly that problem (and reports how close R sits to
the cap); ``formulation = "well-posed"`` normalises γ₁ = 1 (the position block of R ⪯ I,
no ε₀) and minimises the bound itself,

    minimise   Δ_p/β₁ + Δ_v/β₂        (convex: 1/β is convex for β > 0)
    subject to (2.28),  R ⪰ diag(β₁I, β₂I),  E R Eᵀ ⪯ I,

where E selects the target block; its optimal value times b/α is the squared bound for this
b.  The bound is not monotone in b (b/α grows, the feasible ratios improve), so b is
searched over an explicit range (:func:`search_b`).  Its feasible set contains the
thesis's (whose R_r is one particular bound on the position block), so for every b its
bound is at most the thesis formulation's.

Certifying a given K (``formulation = "given-gain"``): with S = KR fixed, (2.28) is an LMI
in R alone and the same objective gives the smallest bound (2.33) that Theorem 2.3
certifies for that K.

Strictness and checks.  (2.28) is posed with α + m and (1 − m)b, ``R ⪰ (1+m)R_l`` and the
upper bound with (1 − m); every certificate re-checks (2.27) (the P-form of (2.28), with
P = R⁻¹), ``R − R_l ≻ 0`` and the thesis's ``R ≺ R_r`` with numpy eigenvalues (the
well-posed γ₁ is read off as λ_max(E R Eᵀ), exact by construction), and is ``certified``
only when the solver said ``optimal`` and every check passed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize_scalar

from ..checks import finite_number
from ..control import gain_matrix
from ..errors import InfeasibleDesign, SolverFailure
from ..model import A, B
from ._lmi import DEFAULT_SOLVER, LMIProblem
from .certificate import Certificate, solved
from .tracking import DEFAULT_MARGIN, TrackingCertificate, TrackingSpec, verify_tracking
from .verification import DEFAULT_RTOL, Verification, check_positive_definite, term_scale

TARGETS = ("position", "velocity")
FORMULATIONS = ("well-posed", "thesis", "given-gain")
#: Example 2.1/2.2's ε₀ and Ω (the thesis prints ε₀ only for Example 2.1).
THESIS_EPS0 = 2e-9
THESIS_WEIGHTS = (-1.0, -2.0, 1.0)
DEFAULT_B_RANGE = (0.05, 50.0)

_E = {"position": np.hstack((np.eye(2), np.zeros((2, 2)))), "velocity": np.hstack((np.zeros((2, 2)), np.eye(2)))}


@dataclass(frozen=True)
class NoiseSpec:
    """Parameters of Theorem 2.3: decay rate α, the line-search value b, and the noise bounds.

    delta_p, delta_v : ``Δ_{e_p} = max ‖δ_p‖²`` [m²] and ``Δ_{e_v} = max ‖δ_v‖²`` [m²/s²].
    target : ``"position"`` (Theorem 2.3) or ``"velocity"`` (Remark 2.1).
    """

    alpha: float
    b: float
    delta_p: float
    delta_v: float
    target: str = "position"

    def __post_init__(self) -> None:
        object.__setattr__(self, "alpha", finite_number(self.alpha, "alpha"))
        object.__setattr__(self, "b", finite_number(self.b, "b"))
        object.__setattr__(self, "delta_p", finite_number(self.delta_p, "delta_p", strict=False))
        object.__setattr__(self, "delta_v", finite_number(self.delta_v, "delta_v", strict=False))
        if self.delta_p + self.delta_v == 0:
            raise ValueError("Theorem 2.3 needs a noise bound: `delta_p` and `delta_v` cannot both be 0.")
        if self.target not in TARGETS:
            raise ValueError(f"`target` must be one of {TARGETS}; got {self.target!r}.")

    def with_b(self, b: float) -> "NoiseSpec":
        return NoiseSpec(self.alpha, b, self.delta_p, self.delta_v, self.target)

    def to_dict(self) -> dict:
        return {"theorem": "2.3" if self.target == "position" else "2.3 / Remark 2.1", "alpha": self.alpha,
                "b": self.b, "delta_p": self.delta_p, "delta_v": self.delta_v, "target": self.target}


def verify_noise(
    K: np.ndarray, R: np.ndarray, spec: NoiseSpec, beta: tuple[float, float], upper: np.ndarray | None = None,
    rtol: float = DEFAULT_RTOL, upper_name: str = "(2.23b) R ≺ R_r",
) -> Verification:
    """Re-check Theorem 2.3's inequalities on (K, R) with numpy eigenvalues.

    ``R ≻ 0``; ``−(2.27) ≻ 0`` with ``P = R⁻¹``; ``R − diag(β₁I, β₂I) ≻ 0`` (2.23a); and,
    for the thesis formulation, ``R_r − R ≻ 0`` (2.23b).  (The other formulations take
    γ₁ = λ_max(E R Eᵀ), for which (2.31) holds without an inequality to check.)
    """
    P = np.linalg.inv(R)
    Acl = A + B @ K
    PA, PBK = P @ Acl, P @ B @ K
    lmi = np.block([[PA.T + PA + spec.alpha * P, PBK], [PBK.T, -spec.b * P]])
    Rl = np.diag([beta[0], beta[0], beta[1], beta[1]])
    checks = [
        check_positive_definite(R, "R positive definite", "R ≻ 0", rtol),
        check_positive_definite(-lmi, "noise dissipation", "(2.27) [[AclᵀP+PAcl+αP, PBK], [KᵀBᵀP, −bP]] ≺ 0", rtol,
                                scale=term_scale(PA, PA, spec.alpha * P, PBK, PBK, spec.b * P)),
        check_positive_definite(R - Rl, "noise weight", "(2.23a) R ≻ diag(β₁I, β₂I)", rtol, scale=term_scale(R, Rl)),
    ]
    if upper is not None:
        checks.append(check_positive_definite(upper - R, "error weight", upper_name, rtol, scale=term_scale(upper, R)))
    return Verification(tuple(checks), rtol)


@dataclass(frozen=True)
class NoiseCertificate(Certificate):
    """A gain with the matrices that certify its steady-state error bound (2.33).

    ``bound`` is ``√((bγ₁/α)(Δ_p/β₁ + Δ_v/β₂))`` on ‖e_p(∞)‖ (‖e_v(∞)‖ for Remark 2.1); it is
    a guarantee only when ``certified``.
    """

    spec: NoiseSpec
    formulation: str
    K: np.ndarray
    R: np.ndarray
    beta1: float
    beta2: float
    gamma1: float
    objective: float | None = None
    eps0: float | None = None
    weights: tuple[float, float, float] | None = None

    @property
    def P(self) -> np.ndarray:
        P = np.linalg.inv(self.R)
        return 0.5 * (P + P.T)

    @property
    def theorem(self) -> str:
        return "2.3"

    @property
    def noise_level(self) -> float:
        """``Δ_p/β₁ + Δ_v/β₂ ≥ max δᵀR⁻¹δ`` (2.30)."""
        return self.spec.delta_p / self.beta1 + self.spec.delta_v / self.beta2

    @property
    def bound_squared(self) -> float:
        """(2.33): ``(bγ₁/α)(Δ_p/β₁ + Δ_v/β₂)``."""
        return self.spec.b * self.gamma1 / self.spec.alpha * self.noise_level

    @property
    def bound(self) -> float:
        return math.sqrt(self.bound_squared)

    @property
    def target_factor(self) -> float:
        """``λ_max(E R Eᵀ)``: ‖E e‖² ≤ factor·V exactly (γ₁ is an upper bound on it)."""
        E = _E[self.spec.target]
        return float(np.linalg.eigvalsh(E @ self.R @ E.T)[-1])

    def bound_for(self, noise) -> float:
        """The same certificate evaluated tightly on a noise model's support:
        ``√(λ_max(ERE ᵀ)·(b/α)·max δᵀPδ)`` (max over the support, exact for boxes) — never above
        :attr:`bound`, since ``max δᵀPδ ≤ Δ_p/β₁ + Δ_v/β₂`` and ``λ_max(ERE ᵀ) ≤ γ₁``."""
        return math.sqrt(self.target_factor * self.spec.b / self.spec.alpha * noise.sup_quadratic(self.P))

    def envelope(self, e0: np.ndarray, t: np.ndarray, noise=None) -> np.ndarray:
        """Lemma 2.1 over time: ``‖E e(t)‖ ≤ √(λ_max(ERE ᵀ)(e^{−αt}V(0) + (b/α)(1−e^{−αt})N))``.

        N is ``max δᵀPδ`` on ``noise``'s support when given, else (2.30).  e0 : (..., 4);
        returns shape (T, ...).
        """
        P = self.P
        e0 = np.asarray(e0, dtype=float)
        V0 = np.einsum("...i,ij,...j->...", e0, P, e0)
        N = self.noise_level if noise is None else noise.sup_quadratic(P)
        decay = np.exp(-self.spec.alpha * np.asarray(t, dtype=float)).reshape((-1,) + (1,) * V0.ndim)
        level = decay * V0 + (self.spec.b / self.spec.alpha) * (1.0 - decay) * N
        return np.sqrt(self.target_factor * level)

    def tracking(self) -> TrackingCertificate:
        """The Theorem 2.1 certificate implied at the same α and P ((2.28) ⇒ (2.8))."""
        spec = TrackingSpec(self.spec.alpha)
        return TrackingCertificate(
            spec=spec, K=self.K, P=self.P, origin=f"Theorem 2.3 ({self.formulation})", solver=self.solver,
            status=self.status, solver_status=self.solver_status, solve_time=self.solve_time, margin=self.margin,
            verification=verify_tracking(self.K, self.P, spec),
        )

    def cap_ratio(self) -> float | None:
        """Thesis formulation only: ``λ_max(R_vv)·ε₀`` (1 means R sits on the ε₀ cap)."""
        if self.eps0 is None:
            return None
        other = _E["velocity" if self.spec.target == "position" else "position"]
        return float(np.linalg.eigvalsh(other @ self.R @ other.T)[-1] * self.eps0)

    def guarantees(self) -> dict:
        if not self.certified:
            return {}
        what = "‖e_p(∞)‖" if self.spec.target == "position" else "‖e_v(∞)‖"
        return {
            "lyapunov_decay_rate": self.spec.alpha,
            "steady_state_bound": self.bound,
            "steady_state_bound_squared": self.bound_squared,
            "statement": f"{what} < √((bγ₁/α)(Δ_p/β₁ + Δ_v/β₂)) = {self.bound:.6g} (Theorem 2.3, (2.33)); "
                         "‖e‖ decays exponentially when δ = 0",
        }

    def summary_line(self) -> str:
        return (f"Theorem 2.3 [{self.formulation}] b = {self.spec.b:g}: {self._verdict} — bound {self.bound:.4g}, "
                f"solver {self.solver} status {self.status}, verification "
                f"{'passed' if self.verification.passed else 'failed'}")

    def report_lines(self) -> list[str]:
        return [self.summary_line(),
                f"K =\n{np.array2string(self.K, precision=6, suppress_small=True)}",
                f"β1 = {self.beta1:.6g}, β2 = {self.beta2:.6g}, γ1 = {self.gamma1:.6g}"
                + (f", ε0 = {self.eps0:g} (R at {self.cap_ratio():.3f} of the ε0 cap)" if self.eps0 else ""),
                *self.check_lines(),
                f"  bound (2.33): {self.bound:.6g}" + ("" if self.certified else " — NOT a guarantee")]

    def to_dict(self) -> dict:
        return {
            "theorem": "2.3",
            "formulation": self.formulation,
            "spec": self.spec.to_dict(),
            "K": self.K.tolist(),
            "P": self.P.tolist(),
            "R": self.R.tolist(),
            "beta1": self.beta1,
            "beta2": self.beta2,
            "gamma1": self.gamma1,
            "eps0": self.eps0,
            "weights": list(self.weights) if self.weights else None,
            "objective": self.objective,
            "eps0_cap_ratio": self.cap_ratio(),
            "bound": self.bound,
            "bound_squared": self.bound_squared,
            **self.solve_dict(),
            "closed_loop_eigenvalues": [[z.real, z.imag] for z in np.linalg.eigvals(A + B @ self.K)],
            "guarantees": self.guarantees(),
            "verification": self.verification.to_dict(),
        }


# --------------------------------------------------------------------------- problems
def _problem(spec: NoiseSpec, formulation: str, margin: float, K=None, eps0=THESIS_EPS0, weights=THESIS_WEIGHTS):
    prob = LMIProblem()
    R = prob.symmetric("R", 4)
    S = prob.matrix("S", (2, 4)) if K is None else K @ R
    b = prob.parameter("b", spec.b)
    beta1 = prob.scalar("beta1", nonneg=True)
    beta2 = prob.scalar("beta2", nonneg=True)
    top = R @ A.T + A @ R + S.T @ B.T + B @ S + (spec.alpha + margin) * R
    prob.psd(-prob.block([[top, B @ S], [S.T @ B.T, -(1 - margin) * b * R]]))
    Rl = prob.block([[beta1 * np.eye(2), np.zeros((2, 2))], [np.zeros((2, 2)), beta2 * np.eye(2)]])
    prob.psd(R - (1 + margin) * Rl)
    E = _E[spec.target]
    if formulation == "thesis":
        gamma1 = prob.scalar("gamma1", nonneg=True)
        big = np.eye(2) / eps0
        blocks = [gamma1 * np.eye(2), big] if spec.target == "position" else [big, gamma1 * np.eye(2)]
        Rr = prob.block([[blocks[0], np.zeros((2, 2))], [np.zeros((2, 2)), blocks[1]]])
        prob.psd((1 - margin) * Rr - R)
        prob.minimize(weights[0] * beta1 + weights[1] * beta2 + weights[2] * gamma1)
    else:
        prob.psd((1 - margin) * np.eye(2) - E @ R @ E.T)
        # scaled to O(1): solvers' absolute tolerances (~1e-8) would otherwise be a
        # sizeable fraction of Δ/β ~ 1e-6
        scale = spec.delta_p + spec.delta_v
        terms = []
        if spec.delta_p > 0:
            terms.append((spec.delta_p / scale) * prob.inv_pos(beta1))
        if spec.delta_v > 0:
            terms.append((spec.delta_v / scale) * prob.inv_pos(beta2))
        prob.minimize(sum(terms))
    return prob


def _certificate(spec, formulation, result, margin, rtol, K=None, eps0=None, weights=None) -> NoiseCertificate:
    v = result.values
    R = 0.5 * (v["R"] + v["R"].T)
    K = v["S"] @ np.linalg.inv(R) if K is None else np.asarray(K, dtype=float)
    beta1, beta2 = float(v["beta1"]), float(v["beta2"])
    if formulation == "thesis":
        gamma1 = float(v["gamma1"])
        big = 1.0 / eps0
        diag = [gamma1, gamma1, big, big] if spec.target == "position" else [big, big, gamma1, gamma1]
        upper, name = np.diag(diag), "(2.23b) R ≺ R_r"
    else:
        # γ₁ is read off the solution: the smallest value with E R Eᵀ ⪯ γ₁I, so (2.31)
        # holds exactly (the normalisation E R Eᵀ ⪯ (1 − m)I only fixes the scale).
        E = _E[spec.target]
        gamma1 = float(np.linalg.eigvalsh(E @ R @ E.T)[-1])
        upper, name = None, ""
    # β's of a target-only term are free; keep them inside R's spectrum for a finite record
    lam = float(np.linalg.eigvalsh(R)[0])
    beta1 = beta1 if spec.delta_p > 0 else min(beta1, lam / (1 + margin))
    beta2 = beta2 if spec.delta_v > 0 else min(beta2, lam / (1 + margin))
    ver = verify_noise(K, R, spec, (beta1, beta2), upper, rtol, name)
    return NoiseCertificate(
        spec=spec, formulation=formulation, K=K, R=R, beta1=beta1, beta2=beta2, gamma1=gamma1,
        **solved(result), margin=margin, verification=ver, objective=result.objective,
        eps0=eps0 if formulation == "thesis" else None, weights=tuple(weights) if formulation == "thesis" else None,
    )


#: built problems kept for reuse across b (b is a cvxpy Parameter): a line search or a
#: bisection over b re-solves the same canonicalised problem instead of rebuilding it
_BUILT: dict = {}


def _built(spec, formulation, margin, K, eps0, weights) -> LMIProblem:
    key = (spec.alpha, spec.delta_p, spec.delta_v, spec.target, formulation, margin,
           None if K is None else np.asarray(K, dtype=float).tobytes(), eps0, weights)
    prob = _BUILT.get(key)
    if prob is None:
        if len(_BUILT) > 32:
            _BUILT.clear()
        prob = _BUILT[key] = _problem(spec, formulation, margin, K, eps0, weights)
    prob.set("b", spec.b)
    return prob


def _solve(spec, formulation, *, K=None, solver, margin, rtol, eps0, weights, fallback=True):
    if formulation not in FORMULATIONS:
        raise ValueError(f"`formulation` must be one of {FORMULATIONS}; got {formulation!r}.")
    if formulation == "thesis":
        eps0 = finite_number(eps0, "eps0")
        w = tuple(float(x) for x in weights)
        if len(w) != 3 or not (w[0] < 0 and w[1] < 0 and w[2] > 0):
            raise ValueError(f"Theorem 2.3 needs weights Ω_β1 < 0, Ω_β2 < 0, Ω_γ1 > 0; got {weights!r}.")
        weights = w
    result = _built(spec, formulation, margin, K, eps0, weights).solve(solver, fallback=fallback)
    what = f"Theorem 2.3 ({formulation}, b = {spec.b:g})"
    if result.status in ("failed", "unbounded"):
        raise SolverFailure(f"{what}: solver {result.solver} failed ({result.solver_status}); "
                            "this usually means (2.28) is infeasible or nearly so at this b: raise b, "
                            "lower α, or try --solver SCS.")
    if result.status == "infeasible":
        subject = "the given K" if K is not None else "any K"
        raise InfeasibleDesign(
            f"{what} is infeasible for α = {spec.alpha:g}: (2.28) has no solution for {subject}. "
            "Raise b (the noise term −bR must dominate), or lower α."
        )
    return _certificate(spec, formulation, result, margin, rtol, K, eps0, weights)


def design_noise(
    spec: NoiseSpec, *, formulation: str = "well-posed", eps0: float = THESIS_EPS0,
    weights: tuple[float, float, float] = THESIS_WEIGHTS, solver: str = DEFAULT_SOLVER,
    margin: float = DEFAULT_MARGIN, rtol: float = DEFAULT_RTOL, fallback: bool = True,
) -> NoiseCertificate:
    """Synthesise K for one b: the well-posed bound minimisation, or Theorem 2.3 as written.

    Raises :class:`InfeasibleDesign` when (2.28) has no solution for this α and b.
    ``fallback``: retry with SCS when the default solver fails (searches turn it off:
    near infeasibility Clarabel fails fast and SCS slowly).
    """
    if formulation == "given-gain":
        raise ValueError("use certify_noise_gain(K, spec) to certify a given gain.")
    return _solve(spec, formulation, solver=solver, margin=margin, rtol=rtol, eps0=eps0, weights=weights,
                  fallback=fallback)


def certify_noise_gain(
    K: np.ndarray, spec: NoiseSpec, *, solver: str = DEFAULT_SOLVER, margin: float = DEFAULT_MARGIN,
    rtol: float = DEFAULT_RTOL, fallback: bool = True,
) -> NoiseCertificate:
    """The smallest bound (2.33) Theorem 2.3 certifies for a given K at this α and b."""
    K = gain_matrix(K, "K")
    return _solve(spec, "given-gain", K=K, solver=solver, margin=margin, rtol=rtol, eps0=None, weights=None,
                  fallback=fallback)


@dataclass(frozen=True)
class BSearch:
    """The line search over b of Theorem 2.3: the bound at each tried b and the best certificate."""

    b: np.ndarray
    bound: np.ndarray  # inf where (2.28) is infeasible or the certificate did not verify
    best: NoiseCertificate
    b_range: tuple[float, float]
    at_edge: bool = field(default=False)  # the minimiser sits at an end of the range

    def to_dict(self) -> dict:
        return {"b_range": list(self.b_range), "b": self.b.tolist(),
                "bound": [x if math.isfinite(x) else None for x in self.bound.tolist()],
                "best_b": self.best.spec.b, "best_bound": self.best.bound, "minimiser_at_range_edge": self.at_edge}


def search_b(
    spec: NoiseSpec, *, b_range: tuple[float, float] = DEFAULT_B_RANGE, points: int = 17,
    formulation: str = "well-posed", K: np.ndarray | None = None, refine: int = 12, **kwargs,
) -> BSearch:
    """Minimise the certified bound over b ∈ [b_lo, b_hi] (ē_p,min of Theorem 2.3).

    A log-spaced grid of ``points`` values, then a bounded scalar minimisation in log b
    between the best grid point's neighbours (``refine`` evaluations).  Only certified
    solutions count.  ``K`` given: certify that K (``formulation`` is then ignored).
    """
    lo, hi = (finite_number(x, "b range") for x in b_range)
    if not lo < hi:
        raise ValueError(f"the b range must have lo < hi; got {b_range!r}.")

    cache: dict[float, NoiseCertificate | None] = {}

    kwargs.setdefault("fallback", False)
    given = {k: v for k, v in kwargs.items() if k not in ("eps0", "weights")}

    def at(b: float) -> float:
        if b not in cache:
            try:
                cert = (certify_noise_gain(K, spec.with_b(b), **given) if K is not None
                        else design_noise(spec.with_b(b), formulation=formulation, **kwargs))
                cache[b] = cert if cert.certified else None
            except (InfeasibleDesign, SolverFailure):
                cache[b] = None
        c = cache[b]
        return c.bound if c is not None else math.inf

    grid = np.geomspace(lo, hi, points)
    values = np.array([at(float(b)) for b in grid])
    if not np.any(np.isfinite(values)):
        raise InfeasibleDesign(
            f"Theorem 2.3 has no certified solution for α = {spec.alpha:g} and any b in [{lo:g}, {hi:g}] "
            f"({points} values tried): widen the b range or lower α."
        )
    j = int(np.argmin(values))
    a, c = grid[max(j - 1, 0)], grid[min(j + 1, points - 1)]
    if refine > 0 and c > a:
        minimize_scalar(lambda x: min(at(float(math.exp(x))), 1e300), bounds=(math.log(a), math.log(c)),
                        method="bounded", options={"maxiter": refine, "xatol": 1e-3})
    tried = sorted(cache)
    bounds = np.array([at(b) for b in tried])
    best_b = tried[int(np.argmin(bounds))]
    return BSearch(np.array(tried), bounds, cache[best_b], (lo, hi), at_edge=best_b in (lo, hi))


def min_feasible_b(
    spec: NoiseSpec, *, K: np.ndarray | None = None, b_range: tuple[float, float] = (1e-3, 1e3),
    rel_tol: float = 1e-4, **kwargs,
) -> float | None:
    """The smallest b in ``b_range`` at which Theorem 2.3 certifies (K given: that K), by bisection.

    Feasibility of (2.28) is monotone in b (a larger b only relaxes the −bR block), so the
    certified set is an interval [b_min, ∞).  Returns None when nothing in the range certifies.
    """
    given = {k: v for k, v in kwargs.items() if k not in ("eps0", "weights")}
    given.setdefault("fallback", False)

    def ok(b: float) -> bool:
        try:
            cert = (certify_noise_gain(K, spec.with_b(b), **given) if K is not None
                    else design_noise(spec.with_b(b), formulation="well-posed", **given))
        except (InfeasibleDesign, SolverFailure):
            return False
        return cert.certified

    lo, hi = b_range
    if not ok(hi):
        return None
    if ok(lo):
        return lo
    while hi - lo > rel_tol * hi:
        mid = math.sqrt(lo * hi) if hi / lo > 2 else 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return hi


def steady_offset(K: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """The equilibrium error of (2.24) under a constant noise δ: ``e = −(A+BK)⁻¹BKδ``.

    An exact, solver-free cross-check: a non-zero-mean noise leaves the robot at the
    offset of its mean (for Example 2.2's noise, the bulk of the steady-state error).
    δ : shape (..., 4); returns shape (..., 4).
    """
    M = -np.linalg.solve(A + B @ np.asarray(K, dtype=float), B @ np.asarray(K, dtype=float))
    return np.asarray(delta, dtype=float) @ M.T
