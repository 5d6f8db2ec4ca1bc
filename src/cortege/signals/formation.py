"""Formation offsets dⁱ(t) of the platoon (thesis §3.2, Assumption 3.1) and shape helpers.

Follower i (robot i ≥ 2, index i−1 in arrays) keeps ``p_i − p_{i−1} → dⁱ(t)``.  By
Assumption 3.1 each dⁱ is constant or the output of a stable autonomous linear system
``q̇ = Γq, d = Πq`` whose non-zero eigenvalues have real part ≤ −λ, so dⁱ converges
exponentially at rate λ and the forcing ``φ = [−ḋ; 0]`` of (3.7) decays like e^{−λt}
(DESIGN.md: the (3.6) typo has −d̈; the line above it has ė_p = e_v − ḋ).

Offsets objects have ``evaluate(t) -> (d, ḋ)``, each of shape ``t.shape + (n−1, 2)``, and
``rate`` (λ; ``inf`` for constant offsets).  Shapes are written as positions of every
robot relative to the leader and turned into predecessor offsets by
:func:`predecessor_offsets`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from ..checks import finite_array, finite_number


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

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        d = np.broadcast_to(self.offsets, t.shape + self.offsets.shape).copy()
        return d, np.zeros_like(d)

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

    @property
    def n_followers(self) -> int:
        return self.start.shape[0]

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)[..., None, None]
        decay = np.exp(-self.rate * t)
        delta = self.start - self.end
        return self.end + delta * decay, -self.rate * delta * decay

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

    def final(self) -> np.ndarray:
        return self.evaluate(np.array(1e6 / max(self.rate, 1e-6)))[0]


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
