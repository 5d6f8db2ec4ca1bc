"""The thesis's inequalities rebuilt from the statements of its theorems, in plain numpy.

Nothing here imports cortege: A and B are written out from (2.6), every matrix is assembled
from the printed statement (docs/theory.md gives cortege's reading of the garbled ones, which is
followed here: N in (4.12) is the stacked [N₁; N₂], the corrected (4.24a)/(4.24b), the
Hespanha–Morse average dwell time).  Where cortege checks a P-form, this module checks the
R-form the thesis states (R = P⁻¹, S = KR), or assembles the matrix another way (index slices
instead of block lists), so that an error in cortege's own builders shows up here.

Strictness.  ``F ≻ 0`` is accepted when ``λ_min(F) ≥ MARGIN · Σ‖Tᵢ‖₂``, where the Tᵢ are the
terms F is built from.  Forming F costs about n·ε·Σ‖Tᵢ‖ ≈ 5e-15·Σ‖Tᵢ‖ of round-off (n ≤ 24), so
MARGIN = 1e-10 sits four orders above it; a matrix that is only semidefinite — λ_min = 0 in exact
arithmetic, round-off in floating point — is refused however small its own norm is.
"""

from __future__ import annotations

import math

import numpy as np

MARGIN = 1e-10

I2 = np.eye(2)
Z2 = np.zeros((2, 2))
#: (2.6): ė = Ae + Bu − Ba_r, the planar double integrator.
A = np.block([[Z2, I2], [Z2, Z2]])
B = np.vstack((Z2, I2))
E_POSITION = np.hstack((I2, Z2))
E_VELOCITY = np.hstack((Z2, I2))


def norm(M) -> float:
    return float(np.linalg.norm(np.atleast_2d(np.asarray(M, dtype=float)), 2))


def slack(F, *terms) -> float:
    """``λ_min(sym F) / Σ‖Tᵢ‖₂`` (each term given as a matrix or a float norm): ≥ MARGIN means F ≻ 0."""
    F = np.asarray(F, dtype=float)
    if not np.all(np.isfinite(F)):
        return -math.inf
    scale = sum(t if np.isscalar(t) else norm(t) for t in terms) or norm(F)
    return float(np.linalg.eigvalsh(0.5 * (F + F.T))[0]) / scale


def semidefinite(M) -> float:
    """``F ⪰ 0`` allows a zero eigenvalue: MARGIN (met) when λ_min ≥ −MARGIN·‖F‖, else the slack."""
    s = slack(M, M) if norm(M) > 0 else 0.0
    return MARGIN if s >= -MARGIN else s


def holds(slacks: dict) -> bool:
    return all(s >= MARGIN for s in slacks.values())


def failed(slacks: dict) -> set:
    return {k for k, s in slacks.items() if s < MARGIN}


# --------------------------------------------------------------------------- Chapter 2
def _inverse(P):
    """R = P⁻¹ when P ≻ 0 (with MARGIN), else None: the R-forms need R to exist."""
    return np.linalg.inv(P) if slack(P, P) >= MARGIN else None


def theorem_2_1(K, P, alpha) -> dict:
    """Theorem 2.1 as stated: R = P⁻¹ ≻ 0 and (2.8) RAᵀ + AR + SᵀBᵀ + BS + αR ≺ 0, S = KR."""
    R = _inverse(P)
    if R is None:
        return {"R ≻ 0": slack(P, P), "(2.8)": -math.inf}
    S = K @ R
    AR, BS = A @ R, B @ S
    return {"R ≻ 0": slack(R, R),
            "(2.8)": slack(-(AR.T + AR + BS.T + BS + alpha * R), AR, AR, BS, BS, alpha * norm(R))}


def theorem_2_2(K, P, alpha, eta, mu1, mu2) -> dict:
    """Theorem 2.2 as stated: (2.11) = (2.8), (2.12) [[η²R, Sᵀ], [S, I₂]] ≻ 0, (2.13) R ≻ 4D."""
    out = theorem_2_1(K, P, alpha)
    R = _inverse(P)
    if R is None:
        return out | {"(2.12)": -math.inf, "(2.13)": -math.inf}
    S = K @ R
    D = np.diag([mu1**2, mu1**2, mu2**2, mu2**2])
    out["(2.12)"] = slack(np.block([[eta**2 * R, S.T], [S, I2]]), eta**2 * norm(R), S, S, 1.0)
    out["(2.13)"] = slack(R - 4 * D, R, 4 * D)
    return out


def theorem_2_3(K, R, alpha, b, beta1, beta2) -> dict:
    """Theorem 2.3's (2.28) with S = KR, and R ≻ R_l = diag(β₁I₂, β₂I₂) (2.23a)."""
    S = K @ R
    AR, BS = A @ R, B @ S
    top = AR.T + AR + BS.T + BS + alpha * R
    M = np.zeros((8, 8))
    M[:4, :4], M[:4, 4:], M[4:, :4], M[4:, 4:] = top, BS, BS.T, -b * R
    Rl = np.diag([beta1, beta1, beta2, beta2])
    return {"R ≻ 0": slack(R, R),
            "(2.28)": slack(-M, AR, AR, BS, BS, BS, BS, alpha * norm(R), b * norm(R)),
            "(2.23a)": slack(R - Rl, R, Rl)}


def bound_2_33(alpha, b, gamma1, beta1, beta2, delta_p, delta_v) -> float:
    """(2.33): ‖e_p(∞)‖ < √((bγ₁/α)(Δ_p/β₁ + Δ_v/β₂))."""
    return math.sqrt(b * gamma1 / alpha * (delta_p / beta1 + delta_v / beta2))


def noise_impulse_worst_case(K, delta_p, delta_v, target="position", t_end=None, dt=None, directions=36) -> float:
    """The exact worst case of limsup ‖E e(t)‖ for ė = (A+BK)e + BKδ over every noise signal with
    ‖δ_p(t)‖² ≤ Δ_p and ‖δ_v(t)‖² ≤ Δ_v (what (2.33) covers): from e(0) = 0,

        sup_δ uᵀE e(T) = ∫₀^T (√Δ_p‖G_p(s)ᵀu‖ + √Δ_v‖G_v(s)ᵀu‖) ds,   G(s) = E e^{(A+BK)s} BK,

    maximised over unit u: the L1 norm of the impulse response from δ to E e, attained by the
    bang-bang noise δ(t) = sign pattern of G(T − t)ᵀu.  Exact discretisation of the impulse
    response (scipy's expm), Simpson's rule on a grid of ``dt`` (default 0.005/max(1, decay rate):
    within 1e-7 of a 0.001 grid on Example 2.2), ``directions`` values of u over a half circle; the
    tail beyond ``t_end`` is below e^{−40} of the peak."""
    from scipy.integrate import simpson
    from scipy.linalg import expm

    Acl = A + B @ K
    decay = -float(np.max(np.linalg.eigvals(Acl).real))
    t_end = 40.0 / decay if t_end is None else t_end
    n = int(math.ceil(t_end / (dt or 0.005 / max(1.0, decay))))
    n += n % 2  # even number of intervals for Simpson
    h = t_end / n
    step = expm(Acl * h)
    E = E_POSITION if target == "position" else E_VELOCITY
    G = np.empty((n + 1, 2, 4))
    X = B @ K
    for k in range(n + 1):
        G[k] = E @ X
        X = step @ X
    angles = np.linspace(0.0, math.pi, directions, endpoint=False)  # u and −u give the same value
    best = 0.0
    for a in angles:
        u = np.array([math.cos(a), math.sin(a)])
        row = np.einsum("i,kij->kj", u, G)  # (n+1, 4): uᵀG(s)
        f = math.sqrt(delta_p) * np.linalg.norm(row[:, :2], axis=1) + math.sqrt(delta_v) * np.linalg.norm(row[:, 2:], axis=1)
        best = max(best, float(simpson(f, dx=h)))
    return best


# --------------------------------------------------------------------------- Theorem 4.1
def delay_lmi(K, P, Q, Z1, Z2, N, delta1, delta2, varsigma1, *, alpha, xi, h, b) -> np.ndarray:
    """𝔼 of (4.12)–(4.13), 24×24, assembled by index slices (block rows 8, 8, 2, 4, 2)."""
    g = math.exp(-xi * h)
    BK = B @ K
    N1, N2 = N[:4], N[4:]
    E = np.zeros((24, 24))
    r1, r2, r3, r4, r5 = slice(0, 8), slice(8, 16), slice(16, 18), slice(18, 22), slice(22, 24)
    # ℰ + hZ + Ñ
    E[0:4, 0:4] = P @ A + A.T @ P + Q + alpha * P + h * Z1 + N1 + N1.T
    E[0:4, 4:8] = P @ BK - N1 + N2.T
    E[4:8, 0:4] = E[0:4, 4:8].T
    E[4:8, 4:8] = -(1 - b) * g * Q + h * Z2 - N2 - N2.T
    ABK = np.zeros((4, 8))
    ABK[:, :4], ABK[:, 4:] = A, BK
    E[r1, r2] = h * N @ ABK
    E[r1, r3] = h * N @ B
    E[r1, r4] = h * N
    E[0:4, r5] = P @ B  # [PᵢB; 0]
    E[8:12, 8:12] = -h * g * Z1
    E[12:16, 12:16] = -h * g * Z2
    E[r3, r3] = -h * delta1 * I2
    E[r4, r4] = -h * delta2 * np.eye(4)
    E[r5, r5] = -varsigma1 * I2
    for a, c in ((r1, r2), (r1, r3), (r1, r4), (r1, r5)):
        E[c, a] = E[a, c].T
    return E


def theorem_4_1(K, P, Q, Z1, Z2, N, delta1, delta2, varsigma1, *, alpha, xi, h, b) -> dict:
    """Theorem 4.1's hypotheses: 𝔼 ≺ 0, P ≻ 0, Q, Z₁, Z₂ ⪰ 0, δ₁, δ₂, ς₁ > 0, 0 < ξ < α, 0 ≤ b < 1.

    The semidefinite ones are met down to ``λ_min ≥ −MARGIN·‖F‖`` (⪰ allows a zero eigenvalue)."""
    E = delay_lmi(K, P, Q, Z1, Z2, N, delta1, delta2, varsigma1, alpha=alpha, xi=xi, h=h, b=b)
    terms = [E, 2 * norm(P @ A), Q, alpha * norm(P), h * norm(Z1) + h * norm(Z2), 2 * norm(N), norm(P @ B @ K)]
    out = {"(4.12) 𝔼 ≺ 0": slack(-E, *terms), "P ≻ 0": slack(P, P)}
    for name, M in (("Q ⪰ 0", Q), ("Z1 ⪰ 0", Z1), ("Z2 ⪰ 0", Z2)):
        out[name] = semidefinite(M)
    for name, v in (("δ1 > 0", delta1), ("δ2 > 0", delta2), ("ς1 > 0", varsigma1)):
        out[name] = math.inf if v > 0 else -math.inf
    out["0 < ξ < α, 0 ≤ b < 1"] = math.inf if (0 < xi < alpha and 0 <= b < 1) else -math.inf
    return out


def radius_4_14(P, varsigma1, delta1, *, h, xi, rho) -> float:
    """(4.14) with ς = 1/(ς₁ + hδ₁): r = √(ρ²/(ξ ς λ_min(P)))."""
    varsigma = 1.0 / (varsigma1 + h * delta1)
    return math.sqrt(rho**2 / (xi * varsigma * float(np.linalg.eigvalsh(P)[0])))


# --------------------------------------------------------------------------- Theorems 4.2 / 4.3
def sigma_4_24a(P, *, alpha, xi, h, delta2, lam, fraction=1.0 - 1e-9) -> float:
    """The corrected (4.24a): the largest σ with (1/σ₁)‖Pφ‖² + hδ₂e^{2λh}‖φ‖² ≤ (1/σ)‖φ‖² for every φ,
    i.e. 1/σ = λ_max(P)²/σ₁ + hδ₂e^{2λh}, with σ₁ just below (α − ξ)λ_min(P)."""
    ev = np.linalg.eigvalsh(P)
    sigma1 = fraction * (alpha - xi) * ev[0]
    return 1.0 / (ev[-1] ** 2 / sigma1 + h * delta2 * math.exp(2 * lam * h))


def dwell_level(P, varsigma1, delta1, delta2, *, alpha, xi, h, rho, epsilon, lam, sigma=None, varsigma=None) -> float:
    """C = ζ_f + ρ²/(ςξ) of (4.29)/(4.34), ζ_f = γ(e^{−ξt*} − e^{−2λt*}) at t* = ln(ξ/2λ)/(ξ − 2λ)
    (the thesis's own form of the maximum), γ = ε²/(σ(2λ − ξ)) (4.28), ς = 1/(ς₁ + hδ₁)."""
    if sigma is None:
        sigma = sigma_4_24a(P, alpha=alpha, xi=xi, h=h, delta2=delta2, lam=lam)
    if varsigma is None:
        varsigma = 1.0 / (varsigma1 + h * delta1)
    gamma = epsilon**2 / (sigma * (2 * lam - xi))
    t_star = math.log(xi / (2 * lam)) / (xi - 2 * lam)
    return gamma * (math.exp(-xi * t_star) - math.exp(-2 * lam * t_star)) + rho**2 / (varsigma * xi)


def radius_4_29(C, lam_min, xi, dwell) -> float:
    return math.sqrt(C / (lam_min * (1.0 - math.exp(-xi * dwell))))


def radius_4_34(C, lam_min, xi, average_dwell, chatter) -> float:
    return math.sqrt(C * (1.0 / (1.0 - math.exp(-xi * average_dwell)) + chatter) / lam_min)


# --------------------------------------------------------------------------- string stability
def zoh_responses(K, dt: float, n: int) -> np.ndarray:
    """Φ_k (k = 0 … n−1) with e(n·dt) = Σ_k Φ_k δ_k for ė = (A+BK)e + BKδ from e(0) = 0, δ_k held
    over step k: the exact zero-order-hold discretisation (scipy's expm), independent of cortege's
    integrator.  Shape (n, 4, 4)."""
    from scipy.linalg import expm

    K = np.asarray(K, dtype=float)
    M = np.zeros((8, 8))
    M[:4, :4], M[:4, 4:] = A + B @ K, B @ K
    E = expm(M * dt)
    Ad, Gd = E[:4, :4], E[:4, 4:]
    out, X = np.empty((n, 4, 4)), Gd.copy()
    for k in range(n - 1, -1, -1):
        out[k] = X
        X = Ad @ X
    return out


def headway_loop(h, K):
    """Headway follower: ė_p = e_v + h uᵢ, ė_v = uᵢ − w, uᵢ = Ke; returns (A_cl, B_w, C)."""
    Acl = np.block([[h * K[:, :2], I2 + h * K[:, 2:]], [K[:, :2], K[:, 2:]]])
    return Acl, np.vstack((Z2, -I2)), K


def cacc_loop(h, K):
    """CACC follower (θ = 0), x = [e_p; e_v; u]: hu̇ = −u + K₁e_p + K₂(e_v + hu) + w."""
    K1, K2 = K[:, :2], K[:, 2:]
    Acl = np.block([[Z2, I2, h * I2], [Z2, Z2, I2], [K1 / h, K2 / h, K2 - I2 / h]])
    return Acl, np.vstack((Z2, -I2, I2 / h)), np.hstack((Z2, Z2, I2))


def decay(Acl, P, alpha) -> float:
    """Slack of −(A_clᵀP + PA_cl + αP) ≻ 0 ((2.9) for the loop)."""
    PA = P @ Acl
    return slack(-(PA + PA.T + alpha * P), PA, PA, alpha * norm(P))


def hinf_below(Acl, Bw, C, gamma) -> bool:
    """‖C(sI − A_cl)⁻¹B_w‖∞ < γ by the Hamiltonian test (Boyd, Balakrishnan & Kabamba 1989): for a
    Hurwitz A_cl it holds iff H = [[A_cl, B_wB_wᵀ/γ²], [−CᵀC, −A_clᵀ]] has no imaginary eigenvalue."""
    if np.max(np.linalg.eigvals(Acl).real) >= 0:
        return False
    H = np.block([[Acl, Bw @ Bw.T / gamma**2], [-C.T @ C, -Acl.T]])
    ev = np.linalg.eigvals(H)
    return bool(np.min(np.abs(ev.real)) > 1e-9 * max(1.0, np.max(np.abs(ev))))
