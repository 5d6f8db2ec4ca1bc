"""String-stability certificates of every spacing policy (docs/spacing.md).

Per follower and per axis of the feedback-linearised double integrator (2.5), with
``K = [k₁I, k₂I]``, ``k_p = −k₁``, ``k_d = −k₂`` and D(s) = s² + k_d s + k_p, the link transfers are

- ``constant``:            (k_d s + k_p)/D(s),                          u_{i−1} → u_i (accelerations)
- ``headway``:             (k_d s + k_p)/(s² + (k_d + h k_p)s + k_p),   u_{i−1} → u_i
- ``cacc``:                (k_p + k_d s + s² e^{−θs})/((hs + 1)D(s)),   u_{i−1} → u_i
- ``leader-predecessor``:  ((1 − C1)s² + (k_d − C1 q)s + k_p)/D(s),     e_{p,i−1} → e_{p,i}, i ≥ 4

(Seiler, Pant & Hedrick, IEEE TAC 2004; Ploeg et al., IEEE T-ITS 2014; Swaroop & Hedrick, IEEE
TAC 1996; Rajamani, *Vehicle Dynamics and Control*, 2nd ed. 2012, ch. 7.)  For a general 2×4 K
the first three are the 2×2 MIMO transfers of the state-space models below (σ_max is the gain);
``leader-predecessor`` needs the scalar structure (its q is a root of D) and refuses any other K.

What a :class:`StringCertificate` guarantees:

- ``peak_gain`` = sup_ω σ_max(Γ(jω)): a dense log grid (plus ω = 0, plus — with a link delay — a
  linear grid finer than the ripple period 2π/θ up to the frequency beyond which a delay-free
  bound on |Γ| is below half the grid's maximum), the best local maxima refined by bounded scalar
  optimisation, then re-checked on a dense linear grid around the peak (``grid_check``).  It is a
  sampled supremum, not an interval-arithmetic bound: a peak narrower than the grid spacing away
  from the refined maxima could be missed.  L2 string stable: ``peak_gain ≤ 1 + 1e-9``.
- ``impulse_l1`` = ‖g‖₁ (for a 2×2 Γ, the ℓ∞-induced norm max_i Σ_j ‖g_ij‖₁; with
  K = [k₁I, k₂I] this is the scalar ‖g‖₁), computed from a state-space realisation: exact
  samples of g(t) = c e^{Ft} x (matrix exponential of the step), exact integrals between them
  (∫c e^{Ft}x = c F⁻¹(e^{Ft} − I)x), every sign change located to round-off, and the
  integration stopped once a Lyapunov bound on the remaining tail, ∫_T^∞|g| ≤ ‖c‖_{P⁻¹}‖x(T)‖_P/μ,
  is below 1e-12 (``grid_check["impulse_tail_bound"]``).  L∞ string stable: ``impulse_l1 ≤ 1 + 1e-9``.
- ``min_headway``: ``headway`` the closed form (√(k_d² + 2k_p) − k_d)/k_p; ``cacc`` with θ > 0 the
  smallest h with peak ≤ 1 by bracketing and bisection on h (each step a certified peak; valid
  because |Γ(jω)| = |N(jω)/D(jω)|/√(1 + h²ω²) falls with h at every ω); 0 for ``cacc`` with θ = 0.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov
from scipy.optimize import brentq, minimize_scalar

from ..control import gain_matrix
from ..model import A, B
from ..spacing import POLICIES, SpacingPolicy

#: L2/L∞ string stability allows this much above 1 (round-off in the peak and ‖g‖₁).
STRING_TOL = 1e-9
#: The impulse response is integrated until the bound on the neglected tail is below this.
IMPULSE_TOL = 1e-12

TRANSFERS = {
    "constant": "predecessor's acceleration u_{i-1} -> follower's acceleration u_i (per axis)",
    "headway": "predecessor's acceleration u_{i-1} -> follower's acceleration u_i (per axis)",
    "cacc": "predecessor's applied acceleration u_{i-1} (received theta late) -> follower's "
            "filtered acceleration u_i (per axis)",
    "leader-predecessor": "predecessor's spacing error e_{p,i-1} -> follower's spacing error e_{p,i}, "
                          "for followers i >= 4 (robot 1 the leader; see docs/spacing.md for the "
                          "first two followers)",
}


# --------------------------------------------------------------------------- gains and realisations
def _gain(K) -> np.ndarray:
    return gain_matrix(K, "K")


def _pair(K: np.ndarray) -> tuple[float, float] | None:
    """``(k_p, k_d)`` when ``K = [k₁I, k₂I]`` (to round-off), else None."""
    k1, k2 = K[0, 0], K[0, 2]
    structured = np.hstack((k1 * np.eye(2), k2 * np.eye(2)))
    if np.allclose(K, structured, rtol=0.0, atol=1e-12 * max(float(np.abs(K).max()), 1e-300)):
        return float(-k1), float(-k2)
    return None


def _need_pair(K: np.ndarray, what: str) -> tuple[float, float]:
    kk = _pair(K)
    if kk is None:
        raise ValueError(f"{what} needs K = [k1 I, k2 I] (pass the pair [k1, k2]); got a general 2x4 K "
                         f"{np.round(K, 6).tolist()}.")
    return kk


@dataclass(frozen=True)
class _Realisation:
    """``Γ(s) = C (sI − F)⁻¹ Σ_m e^{−θ_m s} B_m + D``: g(t) = Dδ(t) + Σ_m C e^{F(t−θ_m)}B_m 1(t ≥ θ_m).

    F : (n, n) Hurwitz; C : (p, n); pieces : ((θ_m, B_m (n, q)), …) with θ ascending; D : (p, q)."""

    F: np.ndarray
    C: np.ndarray
    pieces: tuple
    D: np.ndarray

    def transfer(self, s) -> np.ndarray:
        s = np.asarray(s, dtype=complex)
        n = self.F.shape[0]
        M = s[..., None, None] * np.eye(n) - self.F
        Bs = sum(np.exp(-theta * s)[..., None, None] * Bm for theta, Bm in self.pieces)
        return self.C @ np.linalg.solve(M, np.broadcast_to(Bs, s.shape + self.pieces[0][1].shape)) + self.D

    def delay_free_bound(self, omega) -> np.ndarray:
        """``Σ_m σ_max(C (jωI − F)⁻¹ B_m) + σ_max(D) ≥ σ_max(Γ(jω))`` (the delays only rotate phases)."""
        s = 1j * np.asarray(omega, dtype=float)
        n = self.F.shape[0]
        M = s[..., None, None] * np.eye(n) - self.F
        out = np.linalg.svd(self.D, compute_uv=False)[0] * np.ones(s.shape)
        for _, Bm in self.pieces:
            G = self.C @ np.linalg.solve(M, np.broadcast_to(Bm.astype(complex), s.shape + Bm.shape))
            out = out + np.linalg.svd(G, compute_uv=False)[..., 0]
        return out


def _observable(den, numerators, direct: float = 0.0) -> _Realisation:
    """SISO observable canonical form of ``Σ_m e^{−θ_m s} num_m(s)/den(s) + direct``.

    den : leading coefficient first, degree n; numerators : ((θ_m, num_m), …), each of degree < n.
    One shared (F, C); each delayed numerator is its own B_m."""
    den = np.asarray(den, dtype=float)
    a = den[1:] / den[0]
    n = a.size
    F = np.zeros((n, n))
    F[:, 0] = -a
    F[:-1, 1:] = np.eye(n - 1)
    C = np.zeros((1, n))
    C[0, 0] = 1.0
    pieces = []
    for theta, num in numerators:
        num = np.asarray(num, dtype=float) / den[0]
        b = np.zeros(n)
        b[n - num.size:] = num
        pieces.append((float(theta), b[:, None]))
    return _Realisation(F, C, tuple(pieces), np.array([[direct]]))


def _lp_q(kp: float, kd: float) -> float:
    """``q = (ζ + √(ζ² − 1))ω_n`` with ω_n² = k_p, 2ζω_n = k_d: the larger root of D(s) = s² + k_d s + k_p."""
    return 0.5 * (kd + math.sqrt(max(kd * kd - 4.0 * kp, 0.0)))


def _check_leader_predecessor(kp: float, kd: float) -> None:
    if not (kp > 0 and kd > 0):
        raise ValueError(f"leader-predecessor: K does not stabilise the follower (needs kp = -k1 > 0 and "
                         f"kd = -k2 > 0; got kp = {kp:g}, kd = {kd:g}); no string-stability peak is defined.")
    if kd * kd < 4.0 * kp * (1.0 - 1e-12):
        raise ValueError(f"leader-predecessor needs real poles of s^2 + kd s + kp, kd^2 >= 4 kp (zeta >= 1), "
                         f"for q = (zeta + sqrt(zeta^2 - 1)) omega_n; got kd^2 = {kd * kd:.6g} < 4 kp = "
                         f"{4 * kp:.6g}: raise kd to >= {2 * math.sqrt(kp):.6g} or lower kp to <= {kd * kd / 4:.6g}.")


def _scalar_realisation(policy: SpacingPolicy, kp: float, kd: float) -> _Realisation:
    """The per-axis closed form of :func:`scalar_transfer` as a SISO realisation."""
    kind, h, theta = policy.policy, policy.headway, policy.comm_delay
    if kind == "constant":
        return _observable([1.0, kd, kp], [(0.0, [kd, kp])])
    if kind == "headway":
        return _observable([1.0, kd + h * kp, kp], [(0.0, [kd, kp])])
    if kind == "cacc":
        if theta == 0.0:
            return _observable([h, 1.0], [(0.0, [1.0])])
        den = np.polymul([h, 1.0], [1.0, kd, kp])
        return _observable(den, [(0.0, [kd, kp]), (theta, [1.0, 0.0, 0.0])])
    c1 = policy.c1
    q = _lp_q(kp, kd)
    # ((1 − C1)s² + (kd − C1 q)s + kp)/D = (1 − C1) + (C1(kd − q)s + C1 kp)/D
    return _observable([1.0, kd, kp], [(0.0, [c1 * (kd - q), c1 * kp])], direct=1.0 - c1)


def _state_space(policy: SpacingPolicy, K: np.ndarray) -> _Realisation:
    """The follower's state-space model for a general 2×4 ``K = [K₁ K₂]`` (2×2 blocks on e_p, e_v).

    constant: ė = (A + BK)e − B u_{i−1}, u_i = Ke.
    headway:  ė = (A + B_h K)e − B u_{i−1}, B_h = [hI; I], u_i = Ke  (ė_p = e_v + h u_i).
    cacc:     x = [e_p; e_v; u_i]: ė_p = e_v + h u_i, ė_v = u_i − u_{i−1},
              h u̇_i = −u_i + K₁e_p + K₂(e_v + h u_i) + u_{i−1}(t − θ);  output u_i.
    """
    kind, h, theta = policy.policy, policy.headway, policy.comm_delay
    I2, Z2 = np.eye(2), np.zeros((2, 2))
    if kind == "constant":
        return _Realisation(A + B @ K, K.copy(), ((0.0, -B),), np.zeros((2, 2)))
    if kind == "headway":
        Bh = np.vstack((h * I2, I2))
        return _Realisation(A + Bh @ K, K.copy(), ((0.0, -B),), np.zeros((2, 2)))
    if kind == "cacc":
        K1, K2 = K[:, :2], K[:, 2:]
        F = np.block([[Z2, I2, h * I2], [Z2, Z2, I2], [K1 / h, K2 / h, (h * K2 - I2) / h]])
        C = np.hstack((Z2, Z2, I2))
        B0 = np.vstack((Z2, -I2, Z2))
        Bt = np.vstack((Z2, Z2, I2 / h))
        pieces = ((0.0, B0 + Bt),) if theta == 0.0 else ((0.0, B0), (theta, Bt))
        return _Realisation(F, C, pieces, np.zeros((2, 2)))
    raise ValueError(f"policy {kind!r} has no state-space model for a general K; "
                     f"leader-predecessor needs K = [k1 I, k2 I].")


_STABLE_NEEDS = {
    "constant": "for K = [k1 I, k2 I] it needs kp = -k1 > 0 and kd = -k2 > 0",
    "headway": "for K = [k1 I, k2 I] it needs kp = -k1 > 0 and kd + h kp > 0",
    "cacc": "for K = [k1 I, k2 I] it needs kp = -k1 > 0 and kd = -k2 > 0 (the filter pole -1/h is stable)",
}


def _check_stable(policy: SpacingPolicy, real: _Realisation) -> None:
    eig = np.linalg.eigvals(real.F)
    worst = float(eig.real.max())
    if not worst < -1e-12 * max(float(np.abs(eig).max()), 1e-300):
        raise ValueError(f"{policy.policy}: K does not stabilise the follower (a closed-loop pole at Re s = "
                         f"{worst:.4g}; {_STABLE_NEEDS[policy.policy]}); no string-stability peak is defined.")


def _prepare(policy: SpacingPolicy, K) -> tuple[np.ndarray, tuple[float, float] | None, _Realisation]:
    """Validated K, its (k_p, k_d) when structured, and the realisation the certificate uses
    (the scalar closed form when K = [k₁I, k₂I], the MIMO model otherwise); refuses a K that
    does not stabilise the follower."""
    if not isinstance(policy, SpacingPolicy):
        raise TypeError(f"`policy` must be a SpacingPolicy; got {type(policy).__name__}.")
    K = _gain(K)
    kk = _pair(K)
    if policy.policy == "leader-predecessor":
        kp, kd = _need_pair(K, "leader-predecessor")
        _check_leader_predecessor(kp, kd)
        return K, kk, _scalar_realisation(policy, kp, kd)
    real = _scalar_realisation(policy, *kk) if kk is not None else _state_space(policy, K)
    _check_stable(policy, real)
    return K, kk, real


# --------------------------------------------------------------------------- transfers
def scalar_transfer(policy: SpacingPolicy, K, s) -> np.ndarray:
    """The per-axis closed form γ(s) of the policy's link (module table) at complex ``s``.

    K : [k1, k2] or a 2×4 matrix of the form [k₁I, k₂I] (any other is refused).
    s : complex, any shape.  Returns shape ``s.shape``.  ``leader-predecessor`` requires
    k_d² ≥ 4k_p.  No stability check: this is the formula, evaluated."""
    K = _gain(K)
    kp, kd = _need_pair(K, "scalar_transfer")
    s = np.asarray(s, dtype=complex)
    kind, h, theta = policy.policy, policy.headway, policy.comm_delay
    D = s * s + kd * s + kp
    if kind == "constant":
        return (kd * s + kp) / D
    if kind == "headway":
        return (kd * s + kp) / (s * s + (kd + h * kp) * s + kp)
    if kind == "cacc":
        return (kp + kd * s + s * s * np.exp(-theta * s)) / ((h * s + 1.0) * D)
    _check_leader_predecessor(kp, kd)
    q, c1 = _lp_q(kp, kd), policy.c1
    return ((1.0 - c1) * s * s + (kd - c1 * q) * s + kp) / D


def string_transfer(policy: SpacingPolicy, K, s) -> np.ndarray:
    """Γ(s) of the policy's link (see :data:`TRANSFERS` for which signal to which) at complex ``s``.

    policy : SpacingPolicy.  K : [k1, k2] or any 2×4 matrix (``leader-predecessor``: [k₁I, k₂I] only).
    s : complex, any shape.  Returns ndarray, shape ``s.shape + (2, 2)``: for constant, headway and
    cacc the MIMO transfer of the state-space model (:func:`_state_space`), for leader-predecessor
    ``γ(s)·I``.  With K = [k₁I, k₂I] every one is ``scalar_transfer(policy, K, s)·I``."""
    K = _gain(K)
    s = np.asarray(s, dtype=complex)
    if policy.policy == "leader-predecessor":
        return scalar_transfer(policy, K, s)[..., None, None] * np.eye(2)
    return _state_space(policy, K).transfer(s)


# --------------------------------------------------------------------------- the certified peak
def _gain_function(policy: SpacingPolicy, K: np.ndarray, kk, real: _Realisation):
    if kk is not None:
        return lambda w: np.abs(scalar_transfer(policy, K, 1j * np.asarray(w, dtype=float)))
    return lambda w: np.linalg.svd(real.transfer(1j * np.asarray(w, dtype=float)), compute_uv=False)[..., 0]


def _certified_peak(gain, real: _Realisation, n_grid: int = 4000, n_band: int = 20001,
                    n_refine: int = 4) -> tuple[float, float, dict]:
    """``(sup_ω gain(ω), argmax, grid_check)`` — the grid, refinement and re-check of the module docstring."""
    mod = np.abs(np.linalg.eigvals(real.F))
    lo, hi = 1e-6 * float(mod.min()), 1e4 * float(mod.max())
    logs = np.logspace(math.log10(lo), math.log10(hi), n_grid)
    grid = np.concatenate(([0.0], logs))
    theta_max = max(theta for theta, _ in real.pieces)
    linear = None
    if theta_max > 0:
        vals_log = gain(logs)  # where a delay-free bound drops below half of it, no peak can be
        bound = real.delay_free_bound(logs)
        above = np.nonzero(bound >= 0.5 * vals_log.max())[0]
        w_b = float(logs[above[-1]]) if above.size else float(logs[0])
        step = 2 * math.pi / theta_max / 64
        n_lin = min(int(math.ceil(w_b / step)) + 1, 400_000)
        linear = {"omega_max": w_b, "points": n_lin, "step": w_b / max(n_lin - 1, 1)}
        grid = np.unique(np.concatenate((grid, np.linspace(0.0, w_b, n_lin))))
    # the loop's own frequencies (|λ| and Im λ of its modes): a resonance bump can be narrower than the
    # log grid's step and barely above a near-flat gain (cacc with a slow K peaks 1e-8 above 1 at √k_p)
    modes = np.unique(np.concatenate((mod, np.abs(np.linalg.eigvals(real.F).imag))))
    modes = modes[(modes > 0) & np.isfinite(modes)]
    grid = np.unique(np.concatenate((grid, modes)))
    values = gain(grid)
    # the best local maxima of the grid, each refined on its bracket, and every mode's frequency
    inner = np.nonzero((values[1:-1] >= values[:-2]) & (values[1:-1] >= values[2:]))[0] + 1
    cands = [0] + list(inner[np.argsort(values[inner])[::-1][:n_refine]])
    cands += [int(np.searchsorted(grid, w)) for w in modes]
    best_w, best = 0.0, float(values[0])
    for k in cands:
        k = int(k)
        if values[k] > best:
            best_w, best = float(grid[k]), float(values[k])
        a, b = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
        if grid[k] in modes:  # a mode's frequency: refine over ±20 % around it
            a, b = grid[k] / 1.2, grid[k] * 1.2
        if b > a:
            res = minimize_scalar(lambda w: -float(gain(np.array(w))), bounds=(a, b), method="bounded",
                                  options={"xatol": 1e-12 * b})
            if -res.fun > best:
                best_w, best = float(res.x), float(-res.fun)
    dc = float(values[0])
    if best <= dc * (1 + 1e-15):  # a round-off bump over the DC value: the peak is at ω = 0
        best_w, best = 0.0, dc
    refined = best
    band = (best_w / 1.1, best_w * 1.1) if best_w > 0 else (0.0, 10.0 * float(logs[0]))
    dense = np.linspace(band[0], band[1], n_band)
    dvals = gain(dense)
    j = int(np.argmax(dvals))
    if dvals[j] > best and not (best_w == 0.0 and dvals[j] <= dc * (1 + 1e-15)):
        best_w, best = float(dense[j]), float(dvals[j])
    check = {"grid_points": int(grid.size), "omega_min": lo, "omega_max": hi, "refined_peak": refined,
             "band": [float(band[0]), float(band[1])], "band_points": n_band, "band_max": float(dvals[j]),
             "consistent": bool(dvals[j] <= refined * (1 + 1e-9))}
    if linear is not None:
        check["delay_linear_grid"] = linear
    return best, best_w, check


# --------------------------------------------------------------------------- the impulse response's L1 norm
def _modal(F: np.ndarray):
    """``(λ, V, V⁻¹)`` of a diagonalisable F with cond(V) ≤ 1e8, else None (defective or nearly so)."""
    lam, V = np.linalg.eig(F)
    if not np.isfinite(np.linalg.cond(V)) or np.linalg.cond(V) > 1e8:
        return None
    return lam, V, np.linalg.inv(V)


def _advance(F: np.ndarray, modal, X: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Rows ``e^{Fτ_k} x_k`` (X : (m, n), tau : (m,)) — modal when F has a well-conditioned
    eigenbasis, else one matrix exponential per row."""
    if modal is not None:
        lam, V, Vi = modal
        return np.real((np.exp(tau[:, None] * lam[None, :]) * (X @ Vi.T)) @ V.T)
    return np.array([expm(F * t) @ x for t, x in zip(tau, X)]).reshape(X.shape)


def _roots_in_steps(F: np.ndarray, modal, c: np.ndarray, X: np.ndarray, dt: float) -> np.ndarray:
    """For each row x_k of X, where g(τ) = c e^{Fτ}x_k changes sign on [0, dt], that root τ.

    Newton's method from the linear interpolant, vectorised over the steps (g′(τ) = c F e^{Fτ}x_k);
    any step it does not settle to round-off is finished by Brent's method."""
    g0 = X @ c
    g1 = _advance(F, modal, X, np.full(X.shape[0], dt)) @ c
    tau = np.clip(dt * g0 / (g0 - g1), 0.0, dt)
    cF = c @ F
    for _ in range(8):
        Y = _advance(F, modal, X, tau)
        slope = Y @ cF
        step = np.divide(Y @ c, slope, out=np.zeros_like(tau), where=slope != 0)
        tau = np.clip(tau - step, 0.0, dt)
    res = _advance(F, modal, X, tau) @ c
    bad = ~(np.abs(res) <= 1e-11 * np.maximum(np.abs(g0), np.abs(g1)))
    for k in np.nonzero(bad)[0]:
        xk = X[k]
        tau[k] = brentq(lambda t: float(c @ (expm(F * t) @ xk)), 0.0, dt, xtol=1e-13 * dt, rtol=1e-15)
    return tau


def _l1_free(F: np.ndarray, c: np.ndarray, x0: np.ndarray, span: float, tol: float,
             chunk: int = 2048, max_steps: int = 5_000_000) -> tuple[float, float, float]:
    """``∫_0^span |c e^{Ft} x0| dt`` (span may be inf): ``(value, tail bound, horizon)``.

    Exact samples x_{k+1} = e^{F dt} x_k, exact integrals between samples via c F⁻¹(x_{k+1} − x_k),
    each sign change of g located to round-off (:func:`_roots_in_steps`).  The step is
    dt = 0.25/max|λ| (≥ 25 samples per period of the fastest oscillation) over the modes still
    alive (a mode e^{λt} is retired once e^{Re λ·t} < 1e-20, so a stiff link is not stepped at its
    fastest rate for its slowest decay); two zeros inside one step would be missed (an error
    ≤ dt³ max|g''|/4 per such step).  With ``span = inf`` it stops at the first sample T where the
    tail bound ‖c‖_{P⁻¹}‖x(T)‖_P/μ is ≤ tol: with μ = 0.8 λ_min and (F + μI)ᵀP + P(F + μI) = −I,
    d/dt xᵀPx ≤ −2μ xᵀPx, so |g(t)| ≤ ‖c‖_{P⁻¹}‖x(T)‖_P e^{−μ(t−T)} for t ≥ T."""
    n = F.shape[0]
    eig = np.linalg.eigvals(F)
    lam = float(-eig.real.max())
    life = 46.0 / -eig.real  # e^{Re λ t} < 1e-20 after this
    mods = np.abs(eig)
    modal = _modal(F)
    Finv_c = np.linalg.solve(F.T, c)  # (c F⁻¹)ᵀ
    mu = 0.8 * lam
    P = solve_continuous_lyapunov((F + mu * np.eye(n)).T, -np.eye(n))
    P = 0.5 * (P + P.T)
    cP = math.sqrt(max(float(c @ np.linalg.solve(P, c)), 0.0))
    total, x, t, steps = 0.0, np.asarray(x0, dtype=float), 0.0, 0
    while t < span:
        alive = life > t * (1 + 1e-12)
        seg_end = min(float(life[alive].min()) if alive.any() else math.inf, span)
        dt = 0.25 / float(mods[alive].max() if alive.any() else mods.min())
        n_seg = max(int(math.ceil((seg_end - t) / dt)), 1) if math.isfinite(seg_end) else None
        if n_seg is not None:
            dt = (seg_end - t) / n_seg
        Phi = expm(F * dt)
        powers = np.empty((chunk + 1, n, n))
        powers[0] = np.eye(n)
        for j in range(chunk):
            powers[j + 1] = Phi @ powers[j]
        done = 0
        while n_seg is None or done < n_seg:
            m = chunk if n_seg is None else min(chunk, n_seg - done)
            X = powers[: m + 1] @ x  # x at steps done … done + m of this segment
            stop = None
            if not math.isfinite(span):
                tails = cP * np.sqrt(np.maximum(np.einsum("ki,ij,kj->k", X, P, X), 0.0)) / mu
                below = np.nonzero(tails <= tol)[0]
                if below.size:
                    stop = int(below[0])
                    X = X[: stop + 1]
            g = X @ c
            I = X @ Finv_c  # the antiderivative, up to a constant
            dI = np.abs(np.diff(I))
            flips = np.nonzero(g[:-1] * g[1:] < 0)[0]
            total += float(dI.sum() - dI[flips].sum())
            if flips.size:
                Xf = X[flips]
                r = _roots_in_steps(F, modal, c, Xf, dt)
                Ir = _advance(F, modal, Xf, r) @ Finv_c
                total += float(np.sum(np.abs(Ir - I[flips]) + np.abs(I[flips + 1] - Ir)))
            if stop is not None:
                return total, float(tails[stop]), t + (done + stop) * dt
            x = X[m]
            done += m
            steps += m
            if steps > max_steps:
                raise RuntimeError(f"the impulse response did not decay to {tol:g} within {max_steps} steps; "
                                   f"the link's slowest pole is at Re s = {-lam:.3g}.")
        t = seg_end
    return total, 0.0, span


def _impulse_l1(real: _Realisation, tol: float = IMPULSE_TOL) -> tuple[float, float, float]:
    """``(max_i Σ_j ‖g_ij‖₁, tail bound, horizon)`` of :class:`_Realisation` ``real`` (with delays:
    g is c e^{F(t−θ_m)}x_m on [θ_m, θ_{m+1}), x_m = e^{F(θ_m − θ_{m−1})}x_{m−1} + B_m — exact, no
    Padé approximant and no delay-differential integration is needed, since the delay is only on
    the link's input)."""
    p, q = real.D.shape
    worst, tail_all, horizon = 0.0, 0.0, 0.0
    thetas = [theta for theta, _ in real.pieces]
    for i in range(p):
        row = 0.0
        for j in range(q):
            c = real.C[i]
            total = abs(float(real.D[i, j]))
            x = np.zeros(real.F.shape[0])
            prev = 0.0
            for m, (theta, Bm) in enumerate(real.pieces):
                if theta > prev:
                    x = expm(real.F * (theta - prev)) @ x
                x = x + Bm[:, j]
                span = thetas[m + 1] - theta if m + 1 < len(thetas) else math.inf
                v, tail, hor = _l1_free(real.F, c, x, span, tol / len(thetas))
                total += v
                if not math.isfinite(span):
                    tail_all = max(tail_all, tail)
                    horizon = max(horizon, theta + hor)
                prev = theta
            row += total
        worst = max(worst, row)
    return worst, tail_all, horizon


# --------------------------------------------------------------------------- min headway
def _closed_form_headway(kp: float, kd: float) -> float:
    return (math.sqrt(kd * kd + 2.0 * kp) - kd) / kp


#: The bisection asks for peak ≤ 1 to round-off (not 1 + STRING_TOL), so at the returned h the
#: sup touches 1 rather than 1 + 1e-9.
_BISECT_TOL = 1e-12


def _cacc_min_headway(kp: float, kd: float, theta: float, rel_tol: float = 1e-9) -> float:
    """Smallest h with a certified peak ≤ 1 (+ round-off, :data:`_BISECT_TOL`): the upper end
    of the final bracket."""
    K = np.array([-kp, -kd])

    def stable(h: float) -> bool:
        pol = SpacingPolicy("cacc", headway=h, comm_delay=theta)
        Kg, kk, real = _prepare(pol, K)
        return _certified_peak(_gain_function(pol, Kg, kk, real), real)[0] <= 1.0 + _BISECT_TOL

    hi = max(theta, 1e-6)
    for _ in range(80):
        if stable(hi):
            break
        hi *= 2.0
    else:
        raise RuntimeError(f"cacc: no headway up to {hi:g} s makes the link string stable for theta = {theta:g}.")
    lo = 0.0
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        if stable(mid):
            hi = mid
        else:
            lo = mid
    return hi


def min_headway(policy_kind: str, K, comm_delay: float = 0.0) -> float | None:
    """The smallest headway h [s] whose link is L2 string stable (sup_ω |Γ(jω)| ≤ 1).

    policy_kind : one of POLICIES.  K : [k1, k2] or 2×4 [k₁I, k₂I].  comm_delay : θ [s] (cacc only).

    - ``headway``: (√(k_d² + 2k_p) − k_d)/k_p (needs k_p > 0; any k_d — at and above it
      k_d + h k_p > 0, so the link is stable).  |G(jω)|² ≤ 1 ⇔ ω² + (k_d + hk_p)² − k_d² − 2k_p ≥ 0.
    - ``cacc``: 0 with θ = 0 (Γ = 1/(hs + 1)); with θ > 0 numeric — bracket, then bisect on h to a
      relative 1e-9, each step a certified peak; returns the upper end, whose peak is ≤ 1 (to 1e-12).
    - ``constant``, ``leader-predecessor``: None (no headway; constant spacing is never string stable).

    Raises ValueError for a general 2×4 K (the bisection's monotonicity and the closed form are
    proven for K = [k₁I, k₂I] only), a K that stabilises the follower for no h, or θ on a policy
    that has no link delay."""
    if policy_kind not in POLICIES:
        raise ValueError(f"`policy_kind` must be one of {', '.join(POLICIES)}; got {policy_kind!r}.")
    theta = float(comm_delay)
    if not (math.isfinite(theta) and theta >= 0):
        raise ValueError(f"`comm_delay` must be finite and >= 0; got {comm_delay!r}.")
    if policy_kind != "cacc" and theta != 0.0:
        raise ValueError(f"policy {policy_kind!r} has no link delay; `comm_delay` must be 0 (got {theta:g}).")
    K = _gain(K)
    if policy_kind in ("constant", "leader-predecessor"):
        return None
    kp, kd = _need_pair(K, f"min_headway of {policy_kind!r}")
    if policy_kind == "headway":
        if not kp > 0:
            raise ValueError(f"headway: no headway stabilises the follower with kp = -k1 = {kp:g} "
                             f"(s^2 + (kd + h kp)s + kp needs kp > 0).")
        return _closed_form_headway(kp, kd)
    if not (kp > 0 and kd > 0):
        raise ValueError(f"cacc: K does not stabilise the follower for any headway (needs kp = -k1 > 0 and "
                         f"kd = -k2 > 0; got kp = {kp:g}, kd = {kd:g}).")
    if theta == 0.0:
        return 0.0
    return _cacc_min_headway(kp, kd, theta)


# --------------------------------------------------------------------------- the certificate
@dataclass(frozen=True)
class StringCertificate:
    """A spacing policy's link, certified (module docstring: what each number guarantees).

    policy : the SpacingPolicy.  K : ndarray, shape (2, 4).  peak_gain, peak_frequency [rad/s]:
    sup_ω σ_max(Γ(jω)) and where.  impulse_l1 : ‖g‖₁.  string_stable (L2), linf_string_stable (L∞).
    min_headway [s] or None.  transfer : which signal to which.  grid_check : how the peak was
    sampled, refined and re-checked, and the impulse integration's tail bound and horizon.
    """

    policy: SpacingPolicy
    K: np.ndarray
    peak_gain: float
    peak_frequency: float
    impulse_l1: float
    string_stable: bool
    linf_string_stable: bool
    min_headway: float | None
    transfer: str
    grid_check: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        K = np.array(self.K, dtype=float)
        if K.shape != (2, 4) or not np.all(np.isfinite(K)):
            raise ValueError(f"`K` must be a finite 2x4 matrix; got shape {K.shape}.")
        K.setflags(write=False)
        object.__setattr__(self, "K", K)
        for name in ("peak_gain", "impulse_l1"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"`{name}` must be finite and >= 0; got {getattr(self, name)!r}.")
        if self.string_stable != (self.peak_gain <= 1.0 + STRING_TOL):
            raise ValueError("`string_stable` must be peak_gain <= 1 + 1e-9.")
        if self.linf_string_stable != (self.impulse_l1 <= 1.0 + STRING_TOL):
            raise ValueError("`linf_string_stable` must be impulse_l1 <= 1 + 1e-9.")

    def to_dict(self) -> dict:
        return {"policy": self.policy.to_dict(), "K": self.K.tolist(), "peak_gain": self.peak_gain,
                "peak_frequency": self.peak_frequency, "impulse_l1": self.impulse_l1,
                "string_stable": self.string_stable, "linf_string_stable": self.linf_string_stable,
                "min_headway": self.min_headway, "transfer": self.transfer, "grid_check": self.grid_check}

    def report_lines(self) -> list[str]:
        """The certificate in a few lines (``cortege design string``)."""
        pol = ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}" for k, v in self.policy.to_dict().items())
        word = "STRING STABLE" if self.string_stable else "NOT STRING STABLE"
        lines = [f"{word} (L2) — {pol}",
                 f"  transfer: {self.transfer}",
                 f"  peak gain sup|G(jw)| = {self.peak_gain:.9g} at w = {self.peak_frequency:.6g} rad/s",
                 f"  impulse-response L1 norm = {self.impulse_l1:.9g} "
                 f"({'L-inf string stable' if self.linf_string_stable else 'not L-inf string stable'})"]
        if self.min_headway is not None:
            lines.append(f"  minimum headway = {self.min_headway:.9g} s")
        return lines


def certify_string(policy: SpacingPolicy, K) -> StringCertificate:
    """Certify the string stability of one link of ``policy`` with gain ``K``.

    policy : SpacingPolicy.  K : [k1, k2] or a 2×4 matrix (a general one is analysed through the
    MIMO state-space model; ``leader-predecessor`` refuses it).  With K = [k₁I, k₂I] the per-axis
    closed form is used (it equals the MIMO model: tests/test_spacing.py).

    Raises ValueError (one line) for a K that does not stabilise the follower (no peak is defined)
    and, for leader-predecessor, for k_d² < 4k_p.  ``min_headway`` is None for constant and
    leader-predecessor, and for headway/cacc with a general 2×4 K (see :func:`min_headway`)."""
    K, kk, real = _prepare(policy, K)
    peak, w_peak, check = _certified_peak(_gain_function(policy, K, kk, real), real)
    l1, tail, horizon = _impulse_l1(real)
    check["impulse_tail_bound"] = tail
    check["impulse_horizon"] = horizon
    hmin = None
    if kk is not None and policy.policy in ("headway", "cacc"):
        hmin = min_headway(policy.policy, K, policy.comm_delay)
    peak, w_peak, l1 = float(peak), float(w_peak), float(l1)
    if policy.policy == "leader-predecessor":
        # the link into robot 3 is −C1·s/(s + q′) (docs/spacing.md): peak C1 (as ω → ∞), ‖·‖₁ = 2C1 —
        # the chain is L∞ string stable only if that link is too (C1 ≤ 1/2)
        check["first_link"] = {"transfer": "e_{p,2} -> e_{p,3}: -C1 s/(s + q')", "peak_gain": policy.c1,
                               "impulse_l1": 2.0 * policy.c1}
        l1 = max(l1, 2.0 * policy.c1)  # its peak C1 < 1 stays below the later links' peak of 1
    return StringCertificate(policy, K, peak, w_peak, l1, peak <= 1.0 + STRING_TOL, l1 <= 1.0 + STRING_TOL,
                             hmin, TRANSFERS[policy.policy], check)


@functools.lru_cache(maxsize=64)
def _certified(policy: SpacingPolicy, gain: tuple) -> StringCertificate:
    return certify_string(policy, np.reshape(gain, (2, 4)))


def string_certificate(policy: SpacingPolicy, K) -> StringCertificate:
    """:func:`certify_string`, computed once per (policy, K) in a process: a scenario's warning, its
    run's certification and its summary all ask for the same certificate (for cacc with θ > 0 each
    costs a bisection of the minimum headway).  The certificate is frozen; treat its ``grid_check``
    as read-only (it is shared)."""
    return _certified(policy, tuple(float(x) for x in gain_matrix(K, "K").ravel()))
