"""Formation offsets dⁱ(t) of the platoon (thesis §3.2, Assumption 3.1) and shape helpers.

Follower i (robot i ≥ 2, index i−1 in arrays) keeps ``p_i − p_{i−1} → dⁱ(t)``.  By
Assumption 3.1 each dⁱ is constant or the output of a stable autonomous linear system
``q̇ = Γq, d = Πq`` whose non-zero eigenvalues have real part ≤ −λ, so dⁱ converges
exponentially at rate λ and the forcing ``φ = [−ḋ; 0]`` of (3.7) decays like e^{−λt}
(DESIGN.md: the (3.6) typo has −d̈; the line above it has ė_p = e_v − ḋ).

Offsets objects have ``evaluate(t) -> (d, ḋ)``, each of shape ``t.shape + (n−1, 2)``,
``rate`` (λ; ``inf`` for constant offsets), ``final()`` and ``feedforward``.  Shapes are
written as positions of every robot relative to the leader and turned into predecessor
offsets by :func:`predecessor_offsets`.

Beyond the thesis, :class:`BodyFrameOffsets` gives the offsets in the reference's body frame,
``d(t) = R(ψ_r(t)) d_b(t)``, so a formation turns with the leader.  Those offsets never settle,
so they do not satisfy Assumption 3.1; instead they have ``feedforward = True``: the followers'
velocity error is ``vᵢ − vᵢ₋₁ − ḋᵢ`` and ``d̈ᵢ`` (``acceleration(t)``) is added to ``uᵢ``, which
leaves each follower the error dynamics of constant offsets (φ = 0) at the price of
``sup‖d̈ᵢ‖`` (``acceleration_bound()``) more input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from ..checks import finite_array, finite_number
from .references import BodyFrameUnavailable, HeadingBounds, heading_bounds
from .switching import SwitchedOffsets


def _offset_array(d, name: str) -> np.ndarray:
    d = np.asarray(d, dtype=float)
    if d.ndim != 2 or d.shape[1] != 2 or d.shape[0] < 1:
        raise ValueError(f"`{name}` must have shape (followers, 2); got {d.shape}.")
    return finite_array(d, name, None)


@dataclass(frozen=True)
class ConstantOffsets:
    """``dⁱ(t) = dⁱ``; φ = 0."""

    offsets: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "offsets", _offset_array(self.offsets, "offsets"))

    @property
    def n_followers(self) -> int:
        return self.offsets.shape[0]

    rate = math.inf
    feedforward = False

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        d = np.broadcast_to(self.offsets, t.shape + self.offsets.shape).copy()
        return d, np.zeros_like(d)

    def acceleration(self, t) -> np.ndarray:
        """``d̈ = 0``, shape ``t.shape + (n, 2)``."""
        return np.zeros(np.shape(t) + self.offsets.shape)

    def final(self) -> np.ndarray:
        return self.offsets


@dataclass(frozen=True)
class TransitionOffsets:
    """Move from formation A to formation B at rate λ: ``d(t) = d_B + (d_A − d_B) e^{−λt}``.

    The Assumption 3.1 system ``q̇ = −λ(q − d_B)`` (Γ has eigenvalues 0 and −λ).  Example
    3.1's ``d(t) = (1 − 2(1 − e^{−t}))·(1, −1)`` is d_A = (1, −1), d_B = (−1, 1), λ = 1.
    """

    start: np.ndarray
    end: np.ndarray
    rate: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _offset_array(self.start, "start"))
        object.__setattr__(self, "end", _offset_array(self.end, "end"))
        if self.start.shape != self.end.shape:
            raise ValueError(f"formation `start` {self.start.shape} and `end` {self.end.shape} differ in shape.")
        finite_number(self.rate, "rate", prefix="transition ")  # λ

    feedforward = False

    @property
    def n_followers(self) -> int:
        return self.start.shape[0]

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)[..., None, None]
        decay = np.exp(-self.rate * t)
        delta = self.start - self.end
        return self.end + delta * decay, -self.rate * delta * decay

    def acceleration(self, t) -> np.ndarray:
        """``d̈ = λ²(d_A − d_B) e^{−λt}``, shape ``t.shape + (n, 2)``."""
        t = np.asarray(t, dtype=float)[..., None, None]
        return self.rate**2 * (self.start - self.end) * np.exp(-self.rate * t)

    def final(self) -> np.ndarray:
        return self.end


@dataclass(frozen=True)
class LinearOffsets:
    """The general Assumption 3.1 system ``q̇ = Γq``, ``d = Π q`` with ``Π : (n−1, 2, k)``.

    ``rate`` is λ, minus the real part of Γ's rightmost non-zero eigenvalue.
    """

    gamma: np.ndarray
    pi: np.ndarray
    q0: np.ndarray

    def __post_init__(self) -> None:
        G = np.asarray(self.gamma, dtype=float)
        Pi = np.asarray(self.pi, dtype=float)
        q0 = np.asarray(self.q0, dtype=float)
        k = q0.shape[0] if q0.ndim == 1 else -1
        if G.shape != (k, k) or Pi.ndim != 3 or Pi.shape[1:] != (2, k):
            raise ValueError(
                f"need gamma (k, k), pi (followers, 2, k), q0 (k,); got {G.shape}, {Pi.shape}, {q0.shape}."
            )
        eig = np.linalg.eigvals(G)
        zero = np.abs(eig) < 1e-12
        # The thesis allows one eigenvalue at 0 per scalar offset; for several outputs any
        # number of zero eigenvalues is fine as long as they are semisimple (q stays bounded).
        semisimple = k - np.linalg.matrix_rank(G, tol=1e-10) == int(zero.sum())
        if np.any(eig[~zero].real >= 0) or not semisimple:
            raise ValueError(
                "Assumption 3.1: gamma's eigenvalues must lie in the open left half-plane, "
                "except semisimple ones at 0."
            )
        object.__setattr__(self, "gamma", G)
        object.__setattr__(self, "pi", Pi)
        object.__setattr__(self, "q0", q0)

    feedforward = False

    @property
    def n_followers(self) -> int:
        return self.pi.shape[0]

    @property
    def rate(self) -> float:
        eig = np.linalg.eigvals(self.gamma)
        nonzero = eig[np.abs(eig) >= 1e-12]
        return float(-nonzero.real.max()) if nonzero.size else math.inf

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        q = (expm(self.gamma * t.reshape(-1, 1, 1)) @ self.q0).reshape(t.shape + self.q0.shape)
        qdot = q @ self.gamma.T
        return np.einsum("fjk,...k->...fj", self.pi, q), np.einsum("fjk,...k->...fj", self.pi, qdot)

    def acceleration(self, t) -> np.ndarray:
        """``d̈ = Π Γ² q(t)``, shape ``t.shape + (n, 2)``."""
        t = np.asarray(t, dtype=float)
        q = (expm(self.gamma * t.reshape(-1, 1, 1)) @ self.q0).reshape(t.shape + self.q0.shape)
        return np.einsum("fjk,...k->...fj", self.pi, q @ (self.gamma @ self.gamma).T)

    def final(self) -> np.ndarray:
        return self.evaluate(np.array(1e6 / max(self.rate, 1e-6)))[0]


# --------------------------------------------------------------------------- turning with the reference
def _rotate_rows(x: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``R(ψ) x`` row by row, R = [[c, −s], [s, c]]; x : (..., n, 2), c, s : (..., 1)."""
    return np.stack((c * x[..., 0] - s * x[..., 1], s * x[..., 0] + c * x[..., 1]), axis=-1)


def _quarter_turn(x: np.ndarray) -> np.ndarray:
    """``J x`` with J = [[0, −1], [1, 0]] (so that Ṙ(ψ) = ψ̇ J R(ψ))."""
    return np.stack((-x[..., 1], x[..., 0]), axis=-1)


def _body_sups(body) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(sup‖d_b‖, sup‖ḋ_b‖, sup‖d̈_b‖)`` over t ≥ 0, each shape (n,), exact for these offsets.

    A transition ``d_B + (d_A − d_B)e^{−λt}`` runs along the segment from d_A to d_B, whose
    farthest point from 0 is an end; its derivatives are largest at t = 0."""
    if isinstance(body, ConstantOffsets):
        zero = np.zeros(body.n_followers)
        return np.linalg.norm(body.offsets, axis=-1), zero, zero
    gap = np.linalg.norm(body.start - body.end, axis=-1)
    ends = np.maximum(np.linalg.norm(body.start, axis=-1), np.linalg.norm(body.end, axis=-1))
    return ends, body.rate * gap, body.rate**2 * gap


@dataclass(frozen=True)
class BodyFrameOffsets:
    """Offsets given in the reference's body frame: ``d(t) = R(ψ_r(t)) d_b(t)``.

    body : :class:`ConstantOffsets` or :class:`TransitionOffsets`, the offsets along the
        reference's axes (x forward along ṗ_r, y to its left).
    reference : a reference with ``jerk(t)`` whose heading :func:`~cortege.signals.references.heading_bounds`
        can bound (it never stops); refused otherwise with :class:`BodyFrameUnavailable`.

    ψ_r = atan2(ẏ_r, ẋ_r), taken as cos ψ = ẋ_r/‖v‖, sin ψ = ẏ_r/‖v‖; with Ṙ = ψ̇JR (J the quarter turn)

        ḋ = R (ḋ_b + ψ̇ J d_b),
        d̈ = R (d̈_b + 2ψ̇ J ḋ_b + (ψ̈ J − ψ̇²) d_b),
        ψ̇ = (ẋÿ − ẏẍ)/‖v‖²,   ψ̈ = (ẋy⃛ − ẏx⃛)/‖v‖² − 2ψ̇ (v·a)/‖v‖²,

    all from the reference's closed forms (known a priori).  ``feedforward = True``: such d
    never settle, so the followers use them as a feedforward (velocity error vᵢ − vᵢ₋₁ − ḋᵢ,
    d̈ᵢ added to uᵢ) and keep the error dynamics of constant offsets; ``acceleration_bound()``
    is what that costs in input.

    Switching body offsets are refused: ḋ_b jumps at every switch, so the feedforward's
    velocity error would jump by R Δḋ_b there, which none of cortege's bounds accounts for.
    The general :class:`LinearOffsets` is refused too (no closed-form bound on its d, ḋ, d̈).
    """

    body: ConstantOffsets | TransitionOffsets
    reference: object
    heading: HeadingBounds = field(init=False, repr=False, compare=False)

    feedforward = True

    def __post_init__(self) -> None:
        if isinstance(self.body, SwitchedOffsets):
            raise BodyFrameUnavailable(
                "switching offsets cannot turn with the reference: ḋ jumps at every switch, and the follower's "
                "velocity error vᵢ − vᵢ₋₁ − ḋᵢ with it; give constant offsets or one transition (end and rate)")
        if not isinstance(self.body, (ConstantOffsets, TransitionOffsets)):
            raise TypeError(f"body-frame offsets must be ConstantOffsets or TransitionOffsets; got "
                            f"{type(self.body).__name__}.")
        object.__setattr__(self, "heading", heading_bounds(self.reference))

    @property
    def n_followers(self) -> int:
        return self.body.n_followers

    @property
    def rate(self) -> float:
        """λ of the body offsets' own convergence (the shape's, not d's: d keeps turning)."""
        return self.body.rate

    def _frame(self, t: np.ndarray, jerk: bool):
        """cos ψ, sin ψ, ψ̇ (and ψ̈ with ``jerk``) at ``t``, each of shape ``t.shape + (1,)``."""
        _, v, a = self.reference.evaluate(t)
        s2 = np.sum(v * v, axis=-1)
        speed = np.sqrt(s2)
        rate = (v[..., 0] * a[..., 1] - v[..., 1] * a[..., 0]) / s2
        out = [v[..., 0] / speed, v[..., 1] / speed, rate]
        if jerk:
            j = self.reference.jerk(t)
            out.append((v[..., 0] * j[..., 1] - v[..., 1] * j[..., 0]) / s2 - 2.0 * rate * np.sum(v * a, axis=-1) / s2)
        return [x[..., None] for x in out]

    def evaluate(self, t):
        """``(d, ḋ)``, each of shape ``t.shape + (n, 2)``, in the world frame."""
        t = np.asarray(t, dtype=float)
        c, s, rate = self._frame(t, jerk=False)
        d_b, dd_b = self.body.evaluate(t)
        d = _rotate_rows(d_b, c, s)
        return d, _rotate_rows(dd_b, c, s) + rate[..., None] * _quarter_turn(d)

    def acceleration(self, t) -> np.ndarray:
        """``d̈``, shape ``t.shape + (n, 2)``, in the world frame (the feedforward added to uᵢ)."""
        t = np.asarray(t, dtype=float)
        c, s, rate, rate_dot = self._frame(t, jerk=True)
        d_b, dd_b = self.body.evaluate(t)
        d, dd = _rotate_rows(d_b, c, s), _rotate_rows(dd_b, c, s)  # R commutes with J
        w, w_dot = rate[..., None], rate_dot[..., None]
        return (_rotate_rows(self.body.acceleration(t), c, s) + 2.0 * w * _quarter_turn(dd)
                + w_dot * _quarter_turn(d) - w * w * d)

    def acceleration_bound(self) -> np.ndarray:
        """An upper bound on ``sup_{t≥0} ‖d̈ᵢ(t)‖`` for every follower, shape (n,).

        ``‖d̈‖ ≤ √(ψ̈² + ψ̇⁴)‖d_b‖ + 2|ψ̇|‖ḋ_b‖ + ‖d̈_b‖`` at every t (J d_b ⟂ d_b, and R keeps
        lengths), so it is at most ``turn·sup‖d_b‖ + 2·rate·sup‖ḋ_b‖ + sup‖d̈_b‖`` with the
        reference's :class:`HeadingBounds` (closed forms for a circle or a ramp; a grid over one
        period with a Lipschitz margin from the next derivative for other periodic references,
        see :func:`~cortege.signals.references.heading_bounds`) and the body offsets' own exact
        suprema.  For constant body offsets it is ``turn·‖d_b‖``, within the grid's margin
        (10⁻³ relative) of the true supremum.
        """
        d0, d1, d2 = _body_sups(self.body)
        h = self.heading
        return h.turn * d0 + 2.0 * h.rate * d1 + d2

    def final(self) -> np.ndarray:
        """The body offsets' final value, in the body frame: d itself keeps turning with the
        reference, but its rows' lengths converge to these."""
        return self.body.final()

    def to_dict(self) -> dict:
        return {"kind": "body_frame", "body": type(self.body).__name__, "heading": self.heading.to_dict(),
                "acceleration_bound": self.acceleration_bound().tolist()}


# --------------------------------------------------------------------------- shapes
def _rotate(points: np.ndarray, heading: float) -> np.ndarray:
    c, s = math.cos(heading), math.sin(heading)
    return points @ np.array([[c, s], [-s, c]])


def column(n_robots: int, spacing: float, heading: float = 0.0) -> np.ndarray:
    """Positions relative to the leader of a single file behind it, shape (n, 2)."""
    body = np.stack((-spacing * np.arange(n_robots), np.zeros(n_robots)), axis=-1)
    return _rotate(body, heading)


def line_abreast(n_robots: int, spacing: float, heading: float = 0.0) -> np.ndarray:
    """Robots side by side, the leader at one end (to the left), shape (n, 2)."""
    body = np.stack((np.zeros(n_robots), -spacing * np.arange(n_robots)), axis=-1)
    return _rotate(body, heading)


def wedge(n_robots: int, spacing: float, heading: float = 0.0, half_angle: float = math.pi / 6) -> np.ndarray:
    """A V behind the leader, alternating left and right; with n = 3 and half-angle 30° an
    equilateral triangle of side ``spacing`` (Example 3.2).  Shape (n, 2)."""
    pts = [np.zeros(2)]
    for k in range(1, n_robots):
        rank = (k + 1) // 2
        side = 1.0 if k % 2 else -1.0
        pts.append(rank * spacing * np.array([-math.cos(half_angle), side * math.sin(half_angle)]))
    return _rotate(np.array(pts), heading)


def predecessor_offsets(relative: np.ndarray) -> np.ndarray:
    """Turn positions relative to the leader (n, 2) into predecessor offsets dⁱ = rᵢ − rᵢ₋₁ (n−1, 2)."""
    relative = np.asarray(relative, dtype=float)
    if relative.ndim != 2 or relative.shape[1] != 2 or relative.shape[0] < 2:
        raise ValueError(f"relative positions must have shape (robots ≥ 2, 2); got {relative.shape}.")
    if not np.allclose(relative[0], 0.0):
        relative = relative - relative[0]
    return np.diff(relative, axis=0)


SHAPES = {"column": column, "line_abreast": line_abreast, "wedge": wedge}
