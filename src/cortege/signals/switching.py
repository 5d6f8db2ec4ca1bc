"""Switching formations (Section 4.3.2): offsets that switch among known targets, schedules
with a dwell time or an average dwell time, and a checker.

:class:`SwitchedOffsets` — at each switching instant ``t_k`` follower i starts a new
exponential transition towards the target of piece k,

    dⁱ(t) = d̄ᵢ,ₖ + (dⁱ(t_k) − d̄ᵢ,ₖ) e^{−λ(t − t_k)},      t ∈ [t_k, t_{k+1}),

so d is continuous at the switches (the thesis's assumption) and each piece satisfies
Assumption 3.1 with rate λ and gain ``εₖ = λ‖dⁱ(t_k) − d̄ᵢ,ₖ‖`` for ``φ = [−ḋ; 0]``:
``‖φ(t)‖ ≤ ε e^{−λ(t − t_k)}`` with ``ε = maxₖ εₖ`` ((4.4)–(4.5), computed exactly).

Average dwell time uses the standard Hespanha–Morse definition (DESIGN.md; the thesis's
(4.1) is garbled): the number of switches in (t, T] satisfies ``N(t, T) ≤ N₀ + (T − t)/T_a``
for all T ≥ t ≥ 0.  The supremum over t of ``N(t, T) − (T − t)/T_a`` is reached just
before a switch, so :func:`check_schedule` evaluates it exactly over pairs of switches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..checks import finite_number


@dataclass(frozen=True)
class SwitchedOffsets:
    """Offsets of n followers switching among targets.

    start : (n, 2), dⁱ(0).  targets : (m, n, 2), the known set.  times : increasing switch
    instants t₁ < t₂ < …  (t₀ = 0 is the start).  order : target index of each piece
    (len(times) + 1 entries: piece 0 before t₁).  rate : λ > 0.
    """

    start: np.ndarray
    targets: np.ndarray
    times: np.ndarray
    order: tuple[int, ...]
    rate: float
    knots: np.ndarray = field(init=False, repr=False)  # d(t_k) at every piece start, (pieces, n, 2)

    def __post_init__(self) -> None:
        start = np.asarray(self.start, dtype=float)
        targets = np.asarray(self.targets, dtype=float)
        times = np.asarray(self.times, dtype=float).ravel()
        if start.ndim != 2 or start.shape[1] != 2:
            raise ValueError(f"switching start offsets must have shape (followers, 2); got {start.shape}.")
        if targets.ndim != 3 or targets.shape[1:] != start.shape:
            raise ValueError(f"switching targets must have shape (m, {start.shape[0]}, 2); got {targets.shape}.")
        if times.size and (times[0] <= 0 or np.any(np.diff(times) <= 0)):
            raise ValueError("switching times must be positive and strictly increasing.")
        order = tuple(int(i) for i in self.order)
        if len(order) != times.size + 1:
            raise ValueError(f"give one target index per piece: {times.size + 1} for {times.size} switches; got {len(order)}.")
        if any(i < 0 or i >= targets.shape[0] for i in order):
            raise ValueError(f"target indices must be in 0..{targets.shape[0] - 1}.")
        finite_number(self.rate, "rate", prefix="switching ")  # λ
        knots = [start]
        t_prev = 0.0
        for k, t in enumerate(times):
            d = targets[order[k]] + (knots[-1] - targets[order[k]]) * math.exp(-self.rate * (t - t_prev))
            knots.append(d)
            t_prev = t
        for name, value in (("start", start), ("targets", targets), ("times", times), ("order", order)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "knots", np.stack(knots))

    @property
    def n_followers(self) -> int:
        return self.start.shape[0]

    def _piece(self, t: np.ndarray) -> np.ndarray:
        return np.searchsorted(self.times, t, side="right")

    def evaluate(self, t):
        """``(d, ḋ)``, each of shape ``t.shape + (n, 2)``."""
        t = np.asarray(t, dtype=float)
        k = self._piece(t)
        t0 = np.concatenate(([0.0], self.times))[k]
        target = self.targets[np.asarray(self.order)[k]]
        decay = np.exp(-self.rate * (t - t0))[..., None, None]
        gap = self.knots[k] - target
        return target + gap * decay, -self.rate * gap * decay

    def final(self) -> np.ndarray:
        return self.targets[self.order[-1]]

    @property
    def epsilon(self) -> float:
        """ε of (4.4)–(4.5a): ``λ·max_k max_i ‖dⁱ(t_k) − d̄ᵢ,ₖ‖`` (exact for these pieces)."""
        gaps = self.knots - self.targets[np.asarray(self.order)]
        return float(self.rate * np.max(np.linalg.norm(gaps, axis=-1)))

    def to_dict(self) -> dict:
        return {"kind": "switched", "rate": self.rate, "epsilon": self.epsilon, "times": self.times.tolist(),
                "order": list(self.order), "targets": self.targets.tolist()}


# --------------------------------------------------------------------------- schedules
def dwell_schedule(t_end: float, dwell: float, n_targets: int, *, start_target: int = 0) -> tuple[np.ndarray, tuple]:
    """Switch every ``dwell`` seconds, cycling through the targets: (times, order)."""
    finite_number(dwell, "dwell")
    finite_number(t_end, "t_end")
    if n_targets < 2:
        raise ValueError("switching needs at least two targets.")
    times = np.arange(dwell, t_end, dwell)
    times = times[times < t_end - 1e-12]
    order = tuple((start_target + k) % n_targets for k in range(times.size + 1))
    return times, order


def average_dwell_schedule(t_end: float, average_dwell: float, chatter: int, n_targets: int, *,
                           seed: int = 0, intensity: float = 3.0) -> tuple[np.ndarray, tuple]:
    """Random switching times satisfying ``N(t, T) ≤ N₀ + (T − t)/T_a``: candidates from a
    Poisson process ``intensity`` times faster than 1/T_a, kept only when the condition still
    holds; targets drawn at random (never repeating the current one)."""
    finite_number(average_dwell, "average_dwell")
    finite_number(t_end, "t_end")
    if chatter < 1:
        raise ValueError(f"the chatter bound N₀ must be at least 1; got {chatter}.")
    rng = np.random.default_rng(seed)
    kept: list[float] = []
    t = 0.0
    while True:
        t += rng.exponential(average_dwell / intensity)
        if t >= t_end:
            break
        # only the windows that end at the new switch change: [t_i, t] for every kept t_i
        prev = np.array(kept)
        worst = 1.0 if prev.size == 0 else max(1.0, float(np.max(prev.size + 1 - np.arange(prev.size)
                                                                  - (t - prev) / average_dwell)))
        if worst <= chatter + 1e-12:
            kept.append(t)
    order = [int(rng.integers(n_targets))]
    for _ in kept:
        order.append(int((order[-1] + 1 + rng.integers(n_targets - 1)) % n_targets))
    return np.array(kept), tuple(order)


def _needed_chatter(times: np.ndarray, average_dwell: float) -> float:
    """``max over i ≤ j of (j − i + 1) − (t_j − t_i)/T_a``: the smallest N₀ the schedule needs."""
    if times.size == 0:
        return 0.0
    i, j = np.triu_indices(times.size)
    return float(np.max((j - i + 1) - (times[j] - times[i]) / average_dwell))


def check_schedule(times, *, dwell: float | None = None, average_dwell: float | None = None,
                   chatter: float | None = None) -> dict:
    """Which conditions a switching schedule satisfies.

    Always reports the smallest spacing (the dwell time it has).  With ``average_dwell``
    it reports the smallest chatter bound N₀ it needs, and with ``chatter`` too whether
    it satisfies ``N(t, T) ≤ N₀ + (T − t)/T_a``.
    """
    times = np.asarray(times, dtype=float).ravel()
    if np.any(np.diff(times) <= 0):
        raise ValueError("switching times must be strictly increasing.")
    gaps = np.diff(np.concatenate(([0.0], times)))
    out: dict = {"switches": int(times.size), "min_spacing": float(gaps.min()) if gaps.size else math.inf}
    if dwell is not None:
        out["dwell_time"] = dwell
        out["satisfies_dwell_time"] = bool(out["min_spacing"] >= dwell - 1e-12)
    if average_dwell is not None:
        need = _needed_chatter(times, average_dwell)
        out["average_dwell_time"] = average_dwell
        out["needed_chatter_bound"] = need
        if chatter is not None:
            out["chatter_bound"] = chatter
            out["satisfies_average_dwell_time"] = bool(need <= chatter + 1e-12)
    return out
