"""String-stable follower designs: the bounded-real lemma with γ = 1 on the string transfer,
jointly with Theorem 2.1's decay rate and Theorem 2.2's input bound (issue 12).

Error dynamics per follower and axis (docs/spacing-synthesis.md has the derivation), with the
predecessor's applied acceleration w = uᵢ₋₁ as the input and ḋ = 0:

- ``headway`` (``constant`` is h = 0): ``e = [e_p; e_v]``, ``ė = A e + B_h uᵢ − B w`` with
  ``B_h = [hI; I]``; with ``uᵢ = Ke``: ``ė = (A + B_hK)e − Bw``, ``uᵢ = Ke``, so the string
  transfer is ``T(s) = −K(sI − A − B_hK)⁻¹B`` (the sign does not change σ_max).
- ``cacc``: ``ξ = [e_p; e_v; uᵢ]`` (the filter state is the applied acceleration),
  ``ė_p = e_v + h uᵢ``, ``ė_v = uᵢ − w``, ``h u̇ᵢ = −uᵢ + K[e_p; ė_p] + w(t − θ)``.

The DC tangency.  Every stabilising K has ``T(0) = I`` (at rest ``ė_v = uᵢ − w = 0``), so
``‖T‖∞ < 1`` is impossible and the BRL with γ = 1 can only hold non-strictly: its matrix
vanishes on the steady-state directions for *every* storage.  In the dual variables
``Q = P⁻¹, Y = KQ`` the LMI

    M(Q, Y) = [[He(AQ + B_hY), −B, Yᵀ], [−Bᵀ, −I, 0], [Y, 0, −I]] ⪯ 0

has ``vᵀMv = 0`` for ``v = (−Bζ, ζ, ζ)`` and all Q, Y; M ⪯ 0 then forces ``Mv = 0``, which
is exactly ``Q₂₂ = hI`` and ``YB = −I`` (``Y = [Y₁, −I]``).  These are imposed by
parametrisation (no loss of generality) and the remaining LMI is posed strictly on the
complement of v: ``Nᵀ M N ⪯ −m I``.  For ``constant`` (h = 0) the same argument demands
``Q₂₂ = 0``, contradicting Q ≻ 0: the BRL with γ = 1 is infeasible for every K — the LMI form
of Seiler, Pant & Hedrick (IEEE TAC 2004) — and the design refuses without calling a solver.

Consequences of the pinned storage (also proved, so refused without a solver):
``α < 2/h`` (the ``e_v`` block of the decay LMI is ``(αh − 2)I``), and with Theorem 2.2's
bound on the level set ``{eᵀP_in e ≤ 1}``, ``P_in = P/c``, the level c is a free scale (the BRL
is not homogeneous); ``η ≥ 2μ₂/h`` is necessary, and c is searched on a log grid.

``cacc``.  In the coordinates ``ζ = [e_p; ė_p; uᵢ]`` the loop is block-triangular:
``d/dt[e_p; ė_p] = (A + BK)[e_p; ė_p] + B(w(t − θ) − w)`` and
``h u̇ᵢ = −uᵢ + K[e_p; ė_p] + w(t − θ)``.  The LMI (block-diagonal ``Q_ζ = diag(Q_x, Q_u)``,
``Y = KQ_x``) certifies the decay rate α < 2/h and the bound ‖uᵢ‖ < η of the augmented loop;
the delay acts only on the exogenous input, so these hold for every θ.  With θ = 0 the string
transfer is ``1/(hs + 1)·I`` for every K with A + BK Hurwitz (which the decay check proves):
‖T‖∞ = 1 at DC.  With θ > 0 the LMI does *not* certify string stability; the certificate
takes it from the frequency-domain certifier :func:`cortege.analysis.spacing.certify_string`
(a dense-grid evaluation of Γ(jω), not an LMI) and says so.

Verification (numpy, on the returned K and P, from the statements above, not from the solver's
expressions): P ≻ 0; ``−(A_clᵀP + PA_cl + αP) ≻ 0``; for headway the primal BRL on the storage
``S = cP`` split at its DC null space — ``−(A_clᵀS + SA_cl + KᵀK) ≻ 0``, the Schur complement
``(1 + τ)²I − BᵀS(−A_clᵀS − SA_cl − KᵀK)⁻¹SB ≻ 0`` (⇔ the BRL matrix with γ = 1 + τ is ⪯ 0 ⇒
‖T‖∞ ≤ 1 + τ, τ = :data:`STRING_TOLERANCE`) and the BRL strictly negative off the steady-state
directions; for Theorem 2.2 ``[[η²P, Cᵀ], [C, I]] ≻ 0`` (C maps the state to uᵢ) and
``¼D⁻¹ − EᵀPE ≻ 0`` (E embeds [e_p; e_v], filter at rest).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import null_space

from ..control import gain_matrix
from ..errors import InfeasibleDesign, SolverFailure
from ..model import A, B
from ..spacing import SpacingPolicy
from ._lmi import DEFAULT_SOLVER, LMIProblem, SolveResult
from .certificate import Certificate, solved
from .tracking import TrackingSpec
from .verification import DEFAULT_RTOL, InequalityCheck, Verification, check_positive_definite, term_scale

DEFAULT_MARGIN = 1e-6
#: The certified string gain is ‖T‖∞ ≤ 1 + τ: T(0) = I leaves no room below 1, so the
#: numpy re-check needs a tolerance; it equals the frequency-domain certifier's (+1e-9).
STRING_TOLERANCE = 1e-9
#: Log-grid points tried for the Theorem 2.2 ellipsoid level c (headway).
LEVEL_GRID = 9

CONSTANT_SPACING_MESSAGE = (
    "constant spacing with only the predecessor's state is never string stable "
    "(Seiler, Pant & Hedrick 2004): use policy 'headway' or 'cacc'"
)
SYNTHESISED_POLICIES = ("headway", "cacc")

_I2 = np.eye(2)
_Z2 = np.zeros((2, 2))
#: Steady-state directions v = (−Bζ, ζ, ζ) of the dual BRL matrix (8×2) and an orthonormal
#: basis of their complement (8×6).
_DUAL_NULL = np.vstack((-B, _I2, _I2))
_DUAL_COMPLEMENT = null_space(_DUAL_NULL.T)


# --------------------------------------------------------------------------- the follower's loop
@dataclass(frozen=True)
class FollowerLoop:
    """The closed-loop follower as a state space with the predecessor's acceleration as input.

    ``ẋ = A x + B_pred w(t) + B_link w(t − θ)``,  ``uᵢ = C x``;  string transfer
    ``T(s) = C(sI − A)⁻¹(B_pred + B_link e^{−θs})``, shape (2, 2).

    state  : the names of the state's blocks (each of size 2, one per axis).
    A      : ndarray, shape (n, n);  B_pred, B_link : shape (n, 2);  C : shape (2, n).
    """

    policy: SpacingPolicy
    state: tuple[str, ...]
    A: np.ndarray
    B_pred: np.ndarray
    B_link: np.ndarray
    C: np.ndarray

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    @property
    def hurwitz(self) -> bool:
        return bool(np.max(self.eigenvalues.real) < 0)

    def transfer(self, s) -> np.ndarray:
        """``T(s)`` at complex s of any shape; returns shape s.shape + (2, 2)."""
        s = np.asarray(s, dtype=complex)
        M = s[..., None, None] * np.eye(self.n) - self.A
        Bs = self.B_pred + self.B_link * np.exp(-self.policy.comm_delay * s)[..., None, None]
        return self.C @ np.linalg.solve(M, Bs)


def headway_input(h: float) -> np.ndarray:
    """``B_h = [hI; I]``: how uᵢ enters ``[ė_p; ė_v]`` under the headway policy (h = 0: B)."""
    return np.vstack((h * _I2, _I2))


def cacc_coordinates(h: float) -> np.ndarray:
    """``T_c`` with ``ζ = T_c ξ``: ``[e_p; e_v; uᵢ] ↦ [e_p; ė_p; uᵢ]``, ``ė_p = e_v + h uᵢ``; (6, 6)."""
    Tc = np.eye(6)
    Tc[2:4, 4:6] = h * _I2
    return Tc


def follower_loop(policy: SpacingPolicy, K) -> FollowerLoop:
    """The follower's closed loop under ``policy`` with gain ``K`` (2×4 or [k1, k2]).

    constant / headway: state ``[e_p; e_v]``, ``A + B_hK``, ``B_pred = −B``, ``C = K``.
    cacc: state ``[e_p; e_v; uᵢ]`` with ``h u̇ᵢ = −uᵢ + K[e_p; ė_p] + w(t − θ)``.
    """
    K = gain_matrix(K, "K")
    if policy.policy in ("constant", "headway"):
        return FollowerLoop(policy, ("e_p", "e_v"), A + headway_input(policy.headway) @ K, -B, np.zeros((4, 2)), K)
    if policy.policy == "cacc":
        h = policy.headway
        K1, K2 = K[:, :2], K[:, 2:]
        Acl = np.block([[_Z2, _I2, h * _I2], [_Z2, _Z2, _I2], [K1 / h, K2 / h, K2 - _I2 / h]])
        B_pred = np.vstack((_Z2, -_I2, _Z2))
        B_link = np.vstack((_Z2, _Z2, _I2 / h))
        C = np.hstack((_Z2, _Z2, _I2))
        return FollowerLoop(policy, ("e_p", "e_v", "u"), Acl, B_pred, B_link, C)
    raise ValueError(
        f"the string design covers the policies constant, headway and cacc; got {policy.policy!r} "
        "(certify a leader-predecessor gain with cortege.analysis.spacing.certify_string)."
    )


def _embedding(n: int) -> np.ndarray:
    """E: ``[e_p; e_v] ↦`` the loop's state with the filter at rest; shape (n, 4)."""
    return np.eye(n)[:, :4]


# --------------------------------------------------------------------------- verification
def _brl_checks(loop: FollowerLoop, S: np.ndarray, tolerance: float, rtol: float) -> list[InequalityCheck]:
    """The primal BRL ``[[AᵀS + SA + CᵀC, SB_pred], [B_predᵀS, −γ²I]] ⪯ 0`` split at its DC null space."""
    Acl, Bp, C = loop.A, loop.B_pred, loop.C
    SA, CC = S @ Acl, C.T @ C
    M11 = SA.T + SA + CC
    state = check_positive_definite(-M11, "BRL state block", "−(A_clᵀS + SA_cl + KᵀK) ≻ 0, S = cP", rtol,
                                    scale=term_scale(SA, SA, CC))
    gain_eq = f"(1+τ)²I − BᵀS(−A_clᵀS − SA_cl − KᵀK)⁻¹SB ≻ 0 (‖T‖∞ ≤ 1 + τ, τ = {tolerance:g})"
    if state.passed:
        G = Bp.T @ S @ np.linalg.solve(-M11, S @ Bp)
        # relative to its own norm only: the claim ‖T‖∞ ≤ 1 + τ is non-strict, τ is its margin
        gain = check_positive_definite((1.0 + tolerance) ** 2 * _I2 - G, "BRL γ = 1", gain_eq, rtol)
    else:
        gain = InequalityCheck("BRL γ = 1", gain_eq, float("-inf"), 0.0)
    off_eq = "−Nᵀ[[A_clᵀS + SA_cl + KᵀK, −SB], [−BᵀS, −I]]N ≻ 0, N ⟂ steady states [A_cl⁻¹B; I]"
    try:
        V = np.vstack((-np.linalg.solve(Acl, Bp), _I2))
    except np.linalg.LinAlgError:
        off = InequalityCheck("BRL off DC", off_eq, float("-inf"), 0.0)
    else:
        Mp = np.block([[M11, S @ Bp], [Bp.T @ S, -_I2]])
        N = null_space(V.T)
        off = check_positive_definite(-(N.T @ Mp @ N), "BRL off DC", off_eq, rtol,
                                      scale=term_scale(SA, SA, CC, S @ Bp, S @ Bp, 1.0))
    return [state, gain, off]


def verify_string(
    policy: SpacingPolicy, K, P: np.ndarray, spec: TrackingSpec, *, storage_scale: float = 1.0,
    tolerance: float = STRING_TOLERANCE, rtol: float = DEFAULT_RTOL,
) -> Verification:
    """Re-check the string design's inequalities on (K, P) with numpy eigenvalues.

    P : ndarray, shape (4, 4) (constant/headway) or (6, 6) (cacc, state [e_p; e_v; uᵢ]).
    storage_scale : c with the BRL storage ``S = cP`` (headway with Theorem 2.2; 1 otherwise).
    Checks (each ``F ≻ 0`` as in :mod:`cortege.design.verification`): P; the decay rate
    ``−(A_clᵀP + PA_cl + αP)``; for constant/headway the BRL with γ = 1 (three checks, see the
    module docstring); for Theorem 2.2 ``[[η²P, Cᵀ], [C, I]]`` and ``¼D⁻¹ − EᵀPE``.
    """
    loop = follower_loop(policy, K)
    P = np.asarray(P, dtype=float)
    if P.shape != (loop.n, loop.n):
        raise ValueError(f"P has the wrong shape; expected {(loop.n, loop.n)} instead of {P.shape}.")
    PA = P @ loop.A
    checks = [
        check_positive_definite(P, "P positive definite", "P ≻ 0", rtol),
        check_positive_definite(-(PA.T + PA + spec.alpha * P), "decay rate",
                                "(2.9) A_clᵀP + PA_cl + αP ≺ 0", rtol, scale=term_scale(PA, PA, spec.alpha * P)),
    ]
    if policy.policy in ("constant", "headway"):
        checks += _brl_checks(loop, storage_scale * P, tolerance, rtol)
    if spec.theorem == "2.2":
        C = loop.C
        checks.append(check_positive_definite(np.block([[spec.eta**2 * P, C.T], [C, _I2]]), "input bound",
                                              "(2.14) [[η²P, Cᵀ], [C, I]] ≻ 0, uᵢ = Cx", rtol))
        E = _embedding(loop.n)
        quarter, PE = 0.25 * np.linalg.inv(spec.envelope), E.T @ P @ E
        checks.append(check_positive_definite(quarter - PE, "error envelope",
                                              "(2.13) EᵀPE ≺ ¼·diag(μ₁⁻², μ₁⁻², μ₂⁻², μ₂⁻²)", rtol,
                                              scale=term_scale(quarter, PE)))
    return Verification(tuple(checks), rtol)


# --------------------------------------------------------------------------- the certificate
@dataclass(frozen=True, kw_only=True)
class StringDesignCertificate(Certificate):
    """A follower gain with the Lyapunov matrix that certifies decay, input bound and string gain.

    K : shape (2, 4), the gain on ``[e_p; e_v]`` (headway) or on ``[e_p; ė_p]`` (cacc).
    P : shape (4, 4) or (6, 6) for cacc (state ``[e_p; e_v; uᵢ]``); Theorem 2.2's level set is
        ``eᵀPe < 1``.  For headway the BRL storage is ``storage_scale·P``.
    string_basis : how string stability is established (BRL, closed form, or frequency grid).
    frequency : cacc with θ > 0 — the :mod:`cortege.analysis.spacing` certificate used.
    reason : why nothing is certified, when that is known without the solver.
    ``certified`` needs the solver's ``optimal``, every numpy check, and ``string_stable``.
    """

    policy: SpacingPolicy
    spec: TrackingSpec
    K: np.ndarray
    P: np.ndarray
    origin: str  # "synthesised" or "given"
    gamma: float = 1.0
    tolerance: float = STRING_TOLERANCE
    storage_scale: float | None = None
    string_basis: str = ""
    frequency: object | None = field(default=None, repr=False)
    reason: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", gain_matrix(self.K, "K"))
        P = np.asarray(self.P, dtype=float)
        n = 6 if self.policy.policy == "cacc" else 4
        if P.shape != (n, n):
            raise ValueError(f"P has the wrong shape; expected {(n, n)} instead of {P.shape}.")
        object.__setattr__(self, "P", 0.5 * (P + P.T))

    # -- the parameters ------------------------------------------------------------
    @property
    def alpha(self) -> float:
        return self.spec.alpha

    @property
    def eta(self) -> float | None:
        return self.spec.eta

    @property
    def mu1(self) -> float | None:
        return self.spec.mu1

    @property
    def mu2(self) -> float | None:
        return self.spec.mu2

    @property
    def theorem(self) -> str:
        return self.spec.theorem

    # -- the loop ------------------------------------------------------------------
    @property
    def loop(self) -> FollowerLoop:
        return follower_loop(self.policy, self.K)

    @property
    def closed_loop_eigenvalues(self) -> np.ndarray:
        return self.loop.eigenvalues

    @property
    def string_stable(self) -> bool:
        """Is ‖T‖∞ ≤ 1 (+τ) established, by the basis :attr:`string_basis` names?"""
        if self.policy.policy in ("constant", "headway"):
            brl = [c for c in self.verification.checks if c.name.startswith("BRL")]
            return bool(brl) and all(c.passed for c in brl)
        if self.policy.comm_delay == 0.0:  # closed form 1/(hs + 1), given A + BK Hurwitz (the decay check)
            decay = [c for c in self.verification.checks if c.name == "decay rate"]
            return self.status == "optimal" and bool(decay) and decay[0].passed
        return bool(self.frequency is not None and self.frequency.string_stable)

    @property
    def certified(self) -> bool:
        return super().certified and self.string_stable

    def admits_initial_error(self, e0: np.ndarray) -> np.ndarray:
        """Theorem 2.2's hypothesis ``[e₀; 0]ᵀP[e₀; 0] < 1`` (filter at rest); e0 : shape (..., 4)."""
        E = _embedding(self.P.shape[0])
        Pe = E.T @ self.P @ E
        e0 = np.asarray(e0, dtype=float)
        return np.einsum("...i,ij,...j->...", e0, Pe, e0) < 1.0

    def guarantees(self) -> dict:
        """The guaranteed quantities, or an empty dict when the certificate does not hold."""
        if not self.certified:
            return {}
        g = {"lyapunov_decay_rate": self.alpha, "error_decay_rate": 0.5 * self.alpha}
        statement = "‖x(t)‖ ≤ √(x₀ᵀPx₀/λ_min(P))·exp(−αt/2) for uᵢ₋₁ ≡ 0 (Theorem 2.1)"
        if self.policy.policy == "headway":
            g["string_gain_bound"] = self.gamma + self.tolerance
            statement += f"; ‖uᵢ‖_L2 ≤ (1 + {self.tolerance:g})·‖uᵢ₋₁‖_L2 from rest (BRL, γ = 1)"
        elif self.policy.comm_delay == 0.0:
            g["string_gain_bound"] = 1.0
            statement += "; Γ(s) = 1/(hs + 1): ‖uᵢ‖_L2 ≤ ‖uᵢ₋₁‖_L2 and ‖g‖₁ = 1 (closed form, θ = 0)"
        else:
            g["string_peak_gain"] = float(self.frequency.peak_gain)
            statement += f"; sup_ω|Γ(jω)| = {self.frequency.peak_gain:.6g} on a frequency grid (θ > 0, not an LMI)"
        if self.theorem == "2.2":
            g["input_bound"] = self.eta
            statement += "; ‖uᵢ(t)‖ < η from every [e₀; 0] with e₀ᵀPe₀ < 1 while uᵢ₋₁ ≡ 0 (Theorem 2.2)"
            if self.policy.policy == "headway":
                statement += (f", and ‖uᵢ(t)‖² < η²(e₀ᵀPe₀ + ‖uᵢ₋₁‖²_L2[0,t]/{self.storage_scale:.6g}) "
                              "for any predecessor (BRL storage)")
        g["statement"] = statement + "; ḋ = 0 throughout"
        return g

    def _policy_text(self) -> str:
        p = self.policy
        text = p.policy
        if p.policy in ("headway", "cacc"):
            text += f", h = {p.headway:g} s"
        if p.policy == "cacc":
            text += f", θ = {p.comm_delay:g} s"
        return text

    def summary_line(self) -> str:
        line = (f"String design ({self._policy_text()}; {self.origin} K, Theorem {self.theorem} + γ = 1): "
                f"{self._verdict} — string stability by {self.string_basis or 'nothing'}, solver {self.solver} "
                f"status {self.status}, verification {'passed' if self.verification.passed else 'failed'}")
        return line + (f"; {self.reason}" if self.reason else "")

    def report_lines(self) -> list[str]:
        eig = self.closed_loop_eigenvalues
        lines = [self.summary_line(),
                 f"state: [{'; '.join(self.loop.state)}]",
                 f"K =\n{np.array2string(self.K, precision=6, suppress_small=True)}",
                 f"P =\n{np.array2string(self.P, precision=6)}"]
        if self.storage_scale not in (None, 1.0):
            lines.append(f"BRL storage = {self.storage_scale:.6g}·P")
        lines += [f"closed-loop eigenvalues: {', '.join(f'{z.real:.4g}{z.imag:+.4g}j' for z in eig)}",
                  *self.check_lines()]
        if self.frequency is not None:
            lines.append(f"  frequency grid: peak {self.frequency.peak_gain:.6g} at {self.frequency.peak_frequency:.4g} "
                         f"rad/s, string stable {self.frequency.string_stable}")
        return lines + [f"  guarantee {k}: {v}" for k, v in self.guarantees().items()]

    def to_dict(self) -> dict:
        return {
            "theorem": self.theorem,
            "policy": self.policy.to_dict(),
            "spec": self.spec.to_dict(),
            "origin": self.origin,
            "state": list(self.loop.state),
            "K": self.K.tolist(),
            "P": self.P.tolist(),
            "storage_scale": self.storage_scale,
            "gamma": self.gamma,
            "tolerance": self.tolerance,
            "string_basis": self.string_basis,
            "string_stable": self.string_stable,
            **self.solve_dict(),
            "reason": self.reason,
            "closed_loop_eigenvalues": [[z.real, z.imag] for z in self.closed_loop_eigenvalues],
            "frequency": self.frequency.to_dict() if self.frequency is not None else None,
            "guarantees": self.guarantees(),
            "verification": self.verification.to_dict(),
        }


# --------------------------------------------------------------------------- proofs without a solver
def _refusal(policy: SpacingPolicy, spec: TrackingSpec, margin: float) -> str | None:
    """A one-line reason when the LMIs are infeasible by a structural argument, else None."""
    if policy.policy == "constant":
        return CONSTANT_SPACING_MESSAGE
    h = policy.headway
    if spec.alpha + margin >= 2.0 / h:
        why = ("the (e_v, e_v) block of the decay LMI is (αh − 2)I once the γ = 1 storage pins (P⁻¹)₂₂ = hI"
               if policy.policy == "headway" else "the filter mode e^{−t/h} decays eᵀPe at the rate 2/h at most")
        return f"α = {spec.alpha:g} must be below 2/h = {2.0 / h:.6g} for policy '{policy.policy}': {why}"
    if spec.theorem == "2.2" and policy.policy == "headway":
        need = 2.0 * spec.mu2 * math.sqrt(1 + margin) / ((1 - margin) * h)
        if spec.eta < need:
            return (f"η = {spec.eta:g} must be at least 2μ₂/h = {need:.6g} for policy 'headway': the γ = 1 storage pins "
                    "(P⁻¹)₂₂ = hI and KP⁻¹B = −I, so (2.12)–(2.13) need η²h/c ≥ 1 and h ≥ 4cμ₂² for the level c; "
                    "raise η or h, or lower μ2")
    return None


def _check_policy(policy: SpacingPolicy) -> None:
    if not isinstance(policy, SpacingPolicy):
        raise TypeError(f"`policy` must be a cortege.spacing.SpacingPolicy; got {type(policy).__name__}.")
    if policy.policy not in ("constant",) + SYNTHESISED_POLICIES:
        follower_loop(policy, np.zeros((2, 4)))  # raises the ValueError naming the policies


# --------------------------------------------------------------------------- LMI problems
def _he(X):
    return X + X.T


def _headway_problem(policy, spec, margin, K=None, conditioned=False):
    """Headway: decay, Q ≻ 0, the reduced BRL and (Theorem 2.2, level parameter β = 1/c) (2.12)–(2.13).

    Synthesis: Q = [[Q₁₁, Q₁₂], [Q₁₂ᵀ, hI]], Y = [Y₁, −I].  Given K: Y = KQ with
    Q₁₂ = −K₁⁻¹(I + hK₂), the unique value with KQB = −I.
    """
    h = policy.headway
    prob = LMIProblem()
    Q11 = prob.symmetric("Q11", 2)
    if K is None:
        Q12 = prob.matrix("Q12", (2, 2))
        Q = prob.block([[Q11, Q12], [Q12.T, h * _I2]])
        Y = prob.block([[prob.matrix("Y1", (2, 2)), -_I2]])
    else:
        Q12 = -np.linalg.solve(K[:, :2], _I2 + h * K[:, 2:])
        Q = prob.block([[Q11, Q12], [Q12.T, h * _I2]])
        Y = K @ Q
    alpha = prob.parameter("alpha", spec.alpha)
    AQ = A @ Q + headway_input(h) @ Y
    prob.psd(-(_he(AQ) + (alpha + margin) * Q))
    prob.psd(Q - margin * np.eye(4))
    M = prob.block([[_he(AQ), -B, Y.T], [-B.T, -_I2, _Z2], [Y, _Z2, -_I2]])
    prob.psd(-(_DUAL_COMPLEMENT.T @ M @ _DUAL_COMPLEMENT) - margin * np.eye(6))
    if spec.theorem == "2.2":
        beta = prob.parameter("beta", 1.0)
        prob.psd(prob.block([[(1 - margin) * spec.eta**2 * beta * Q, Y.T], [Y, (1 - margin) * _I2]]))
        prob.psd(Q - 4 * (1 + margin) * beta * spec.envelope)
    elif conditioned:
        t = prob.scalar("t")
        prob.psd(t * np.eye(4) - Q)
        prob.minimize(t)
    return prob


def _headway_values(policy, result: SolveResult, K=None):
    """(K, P) from the dual variables: P = Q⁻¹, K = YQ⁻¹."""
    h = policy.headway
    v = result.values
    Q11 = 0.5 * (v["Q11"] + v["Q11"].T)
    Q12 = v["Q12"] if K is None else -np.linalg.solve(K[:, :2], _I2 + h * K[:, 2:])
    Q = np.block([[Q11, Q12], [Q12.T, h * _I2]])
    P = np.linalg.inv(Q)
    if K is None:
        K = np.hstack((v["Y1"], -_I2)) @ P
    return K, 0.5 * (P + P.T)


def _level_grid(policy, spec, margin) -> np.ndarray:
    """β = 1/c between the necessary bounds 1/((1−m)²η²h) and h/(4(1+m)μ₂²), centre first."""
    h = policy.headway
    lo = 1.0 / ((1 - margin) ** 2 * spec.eta**2 * h)
    hi = h / (4 * (1 + margin) * spec.mu2**2)
    grid = np.geomspace(lo, hi, LEVEL_GRID + 2)[1:-1]
    order = np.argsort(np.abs(np.arange(grid.size) - (grid.size - 1) / 2), kind="stable")
    return grid[order]


def _solve_headway(policy, spec, margin, solver, K=None):
    """Solve; returns (result, K, P, storage_scale) or (result, None, None, None)."""
    if spec.theorem == "2.1":
        prob = _headway_problem(policy, spec, margin, K, conditioned=K is None)
        result = prob.solve(solver)
        if result.status == "inaccurate" and K is None:
            result = _headway_problem(policy, spec, margin).solve(solver)
        if result.status not in ("optimal", "inaccurate"):
            return result, None, None, None
        Kv, P = _headway_values(policy, result, K)
        return result, Kv, P, 1.0
    prob = _headway_problem(policy, spec, margin, K)
    elapsed, fallback = 0.0, None
    for beta in _level_grid(policy, spec, margin):
        prob.set("beta", float(beta))
        result = prob.solve(solver)
        elapsed += result.solve_time
        if result.status in ("optimal", "inaccurate"):
            Kv, Q_inv = _headway_values(policy, result, K)
            timed = SolveResult(result.status, result.solver, result.solver_status, elapsed, result.values)
            if result.status == "optimal":
                return timed, Kv, float(beta) * Q_inv, 1.0 / float(beta)
            fallback = fallback or (timed, Kv, float(beta) * Q_inv, 1.0 / float(beta))
        elif fallback is None or fallback[0].status != "inaccurate":
            fallback = (SolveResult(result.status, result.solver, result.solver_status, elapsed), None, None, None)
    return fallback


def _cacc_problem(policy, spec, margin, conditioned=True):
    """cacc in ζ = [e_p; ė_p; uᵢ]: Q_ζ = diag(Q_x, Q_u), Y = KQ_x."""
    h = policy.headway
    prob = LMIProblem()
    Qx = prob.symmetric("Qx", 4)
    Qu = prob.symmetric("Qu", 2)
    Y = prob.matrix("Y", (2, 4))
    alpha = prob.parameter("alpha", spec.alpha)
    ZQ = np.zeros((4, 2))
    prob.psd(-prob.block([[_he(A @ Qx + B @ Y) + (alpha + margin) * Qx, Y.T / h],
                          [Y / h, (alpha + margin - 2.0 / h) * Qu]]))
    if spec.theorem == "2.1":
        Qz = prob.block([[Qx, ZQ], [ZQ.T, Qu]])
        prob.psd(Qz - np.eye(6))  # normalisation: the decay LMI is homogeneous
        if conditioned:
            t = prob.scalar("t")
            prob.psd(t * np.eye(6) - Qz)
            prob.minimize(t)
    else:
        prob.psd((1 - margin) * spec.eta**2 * _I2 - Qu)
        prob.psd(Qu - margin * _I2)
        prob.psd(Qx - 4 * (1 + margin) * spec.envelope)
    return prob


def _cacc_values(policy, result: SolveResult):
    v = result.values
    Qx, Qu = 0.5 * (v["Qx"] + v["Qx"].T), 0.5 * (v["Qu"] + v["Qu"].T)
    Px = np.linalg.inv(Qx)
    K = v["Y"] @ Px
    Pz = np.zeros((6, 6))
    Pz[:4, :4], Pz[4:, 4:] = Px, np.linalg.inv(Qu)
    Tc = cacc_coordinates(policy.headway)
    P = Tc.T @ Pz @ Tc
    return K, 0.5 * (P + P.T)


def _cacc_given_problem(policy, spec, margin, K):
    """cacc with K given: the P-form in ξ = [e_p; e_v; uᵢ] (no block structure needed)."""
    loop = follower_loop(policy, K)
    prob = LMIProblem()
    P = prob.symmetric("P", 6)
    alpha = prob.parameter("alpha", spec.alpha)
    prob.psd(-(loop.A.T @ P + P @ loop.A + (alpha + margin) * P))
    if spec.theorem == "2.1":
        prob.psd(P - np.eye(6))
    else:
        prob.psd(prob.block([[(1 - margin) * spec.eta**2 * P, loop.C.T], [loop.C, (1 - margin) * _I2]]))
        E = _embedding(6)
        prob.psd(0.25 * (1 - margin) * np.linalg.inv(spec.envelope) - E.T @ P @ E)
    return prob


def _solve_cacc(policy, spec, margin, solver, K=None):
    if K is None:
        result = _cacc_problem(policy, spec, margin).solve(solver)
        if result.status == "inaccurate" and spec.theorem == "2.1":
            result = _cacc_problem(policy, spec, margin, conditioned=False).solve(solver)
        if result.status not in ("optimal", "inaccurate"):
            return result, None, None, None
        Kv, P = _cacc_values(policy, result)
        return result, Kv, P, None
    result = _cacc_given_problem(policy, spec, margin, K).solve(solver)
    if result.status not in ("optimal", "inaccurate"):
        return result, None, None, None
    return result, K, result.values["P"], None


# --------------------------------------------------------------------------- front doors
def _frequency_certificate(policy: SpacingPolicy, K: np.ndarray):
    """cacc with θ > 0: the frequency-domain certificate, or None when the certifier is missing."""
    try:
        from ..analysis.spacing import certify_string
    except ImportError:
        return None
    return certify_string(policy, K)


def _certificate(policy, spec, origin, result, K, P, scale, margin, rtol, reason=None) -> StringDesignCertificate:
    n = 6 if policy.policy == "cacc" else 4
    if P is None:  # nothing to verify: P = 0 fails the first check, nothing is claimed
        P = np.zeros((n, n))
    verification = verify_string(policy, K, P, spec, storage_scale=1.0 if scale is None else scale, rtol=rtol)
    frequency = None
    if policy.policy in ("constant", "headway"):
        basis = "the BRL with γ = 1 (LMI, re-verified in numpy)"
    elif policy.comm_delay == 0.0:
        basis = "the closed form Γ(s) = 1/(hs + 1) (θ = 0; A + BK Hurwitz by the decay check)"
    else:
        basis = "a frequency grid of Γ(jω) (θ > 0: cortege.analysis.spacing.certify_string, not an LMI)"
        frequency = _frequency_certificate(policy, K) if follower_loop(policy, K).hurwitz else None
        if frequency is None and reason is None:
            reason = "θ > 0 and cortege.analysis.spacing is not available: string stability is not established"
        elif frequency is not None and not frequency.string_stable and reason is None:
            h_min = getattr(frequency, "min_headway", None)
            reason = (f"with θ = {policy.comm_delay:g} s this K has peak gain {frequency.peak_gain:.6g} > 1"
                      + (f"; it needs h ≥ {h_min:.6g} s" if h_min is not None else "")
                      + " (the LMI does not shape Γ for θ > 0)")
    return StringDesignCertificate(
        policy=policy, spec=spec, K=K, P=P, origin=origin, storage_scale=scale, string_basis=basis,
        frequency=frequency, reason=reason, margin=margin, verification=verification, **solved(result),
    )


def _spec(alpha, eta, mu1, mu2) -> TrackingSpec:
    return TrackingSpec(alpha=alpha, eta=eta, mu1=mu1, mu2=mu2)  # validates: α, η, μ₁, μ₂ > 0


def design_string(
    policy: SpacingPolicy, alpha: float, *, eta: float | None = None, mu1: float | None = None,
    mu2: float | None = None, solver: str = DEFAULT_SOLVER, margin: float = DEFAULT_MARGIN,
    rtol: float = DEFAULT_RTOL,
) -> StringDesignCertificate:
    """Synthesise a follower gain K that is string stable (γ = 1) with decay rate α, and with
    Theorem 2.2's bound ‖uᵢ‖ < η on the errors |e_p| ≤ μ₁, |e_v| ≤ μ₂ when η, μ₁, μ₂ are given.

    headway: the joint LMI of the module docstring (γ = 1 BRL + decay [+ (2.12)–(2.13)]).
    cacc: the decay [+ input-bound] LMI of the augmented loop; string stability from the closed
    form (θ = 0) or the frequency-domain certifier (θ > 0, reported, not an LMI).
    Raises :class:`InfeasibleDesign` with one line saying why — for ``constant`` always, and
    without a solver call (Seiler, Pant & Hedrick) — and :class:`SolverFailure` when the
    solver fails.  An inaccurate solve is returned with ``certified = False``.
    """
    _check_policy(policy)
    spec = _spec(alpha, eta, mu1, mu2)
    why = _refusal(policy, spec, margin)
    if why is not None:
        raise InfeasibleDesign(why)
    solve = _solve_headway if policy.policy == "headway" else _solve_cacc
    result, K, P, scale = solve(policy, spec, margin, solver)
    what = f"String design ({policy.policy}, h = {policy.headway:g}, Theorem {spec.theorem})"
    if result.status in ("failed", "unbounded"):
        raise SolverFailure(f"{what}: solver {result.solver} failed ({result.solver_status}). "
                            "Try another solver (SCS) or rescale the parameters.")
    if result.status == "infeasible":
        raise InfeasibleDesign(_infeasible_message(policy, spec, what))
    return _certificate(policy, spec, "synthesised", result, K, P, scale, margin, rtol)


def _infeasible_message(policy, spec, what) -> str:
    if spec.theorem == "2.1" and policy.policy == "headway":
        return (f"{what} reported infeasible for α = {spec.alpha:g} < 2/h; lower α or raise h "
                "(or try another solver: SCS).")
    if spec.theorem == "2.1":
        return f"{what} reported infeasible for α = {spec.alpha:g} < 2/h; this should not happen — try SCS."
    return (f"{what} is infeasible for α = {spec.alpha:g}, η = {spec.eta:g}, μ1 = {spec.mu1:g}, μ2 = {spec.mu2:g}"
            + (" at every ellipsoid level tried" if policy.policy == "headway" else "")
            + ": lower α, raise η, or shrink μ1/μ2.")


def certify_string_gain(
    policy: SpacingPolicy, K, alpha: float, *, eta: float | None = None, mu1: float | None = None,
    mu2: float | None = None, solver: str = DEFAULT_SOLVER, margin: float = DEFAULT_MARGIN,
    rtol: float = DEFAULT_RTOL,
) -> StringDesignCertificate:
    """Does some P certify the given K (decay α, γ = 1, and Theorem 2.2 when η, μ₁, μ₂ are given)?

    The same inequalities as :func:`design_string` with K fixed (headway: Q₂₂ = hI and
    Q₁₂ = −K₁⁻¹(I + hK₂) are forced, only Q₁₁ is free; cacc: the P-form in ξ).  Returns a
    certificate whether or not one exists; ``status`` is ``infeasible`` with P = 0 when none
    does, and ``reason`` says why when it is known without a solver (constant spacing, a
    closed loop that is not Hurwitz, the structural bounds on α and η).
    """
    _check_policy(policy)
    K = gain_matrix(K, "K")
    spec = _spec(alpha, eta, mu1, mu2)
    loop = follower_loop(policy, K)
    why = _refusal(policy, spec, margin)
    if why is None and not loop.hurwitz:
        why = f"the closed loop of policy '{policy.policy}' with this K is not Hurwitz (max Re λ = " \
              f"{np.max(loop.eigenvalues.real):.4g})"
    if why is not None:
        result = SolveResult("infeasible", "none", "not solved: infeasible by proof", 0.0)
        return _certificate(policy, spec, "given", result, K, None, None, margin, rtol, reason=why)
    solve = _solve_headway if policy.policy == "headway" else _solve_cacc
    result, _, P, scale = solve(policy, spec, margin, solver, K=K)
    if result.status in ("failed", "unbounded"):
        raise SolverFailure(f"String certification ({policy.policy}): solver {result.solver} failed "
                            f"({result.solver_status}). Try another solver (SCS).")
    return _certificate(policy, spec, "given", result, K, P, scale, margin, rtol)
