"""Measurement-noise models (2.20)/(3.17): what is added to the error a controller measures.

Each model is a frozen dataclass describing a bounded random vector δ ∈ R⁴ ordered like the
error, ``(δ_px, δ_py, δ_vx, δ_vy)``, with

``sample(rng, shape)``       draws of shape ``shape + (4,)``;
``delta_p``, ``delta_v``     the thesis's ``Δ_{e_p} = max ‖δ_p‖²`` and ``Δ_{e_v} = max ‖δ_v‖²``;
``sup_norm(L)``              ``max ‖Lδ‖`` over the support (exact for boxes: a convex function
                             is maximised at a vertex; an upper bound for discs);
``sup_quadratic(Q)``         ``max δᵀQδ`` over the support (same remark), for Q ⪰ 0.

Models: :class:`UniformNoise` (independent uniform components on given intervals — the
thesis's Example 2.2 draws positions on (0, 2·10⁻⁵) and velocities on (0, 10⁻³), which are
*not* zero-mean), :class:`TruncatedGaussianNoise` (bounded Gaussian-like: a normal law
truncated at ``clip`` standard deviations) and :class:`DiscNoise` (a user-given bound: δ_p and
δ_v uniform in discs of given radii around a given mean).

In the simulator the noise is a sampled sensor: one draw per ``hold`` interval (default one
RK4 step), held over the interval, independent across batch members, robots and samples
(:class:`NoiseStream`).  The bounds of :mod:`cortege.analysis.comparison` and :mod:`cortege.design.noise`
only use the support, so they hold for every hold interval and every correlation in time.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy import special

from ..checks import finite_array, finite_number


def _vec4(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape == (2,):  # (position, velocity) → per component
        a = np.repeat(a, 2)
    if a.shape != (4,) or not np.all(np.isfinite(a)):
        raise ValueError(f"`{name}` must hold 4 finite numbers (px, py, vx, vy) or 2 (position, velocity); got {x!r}.")
    return a


#: elements per pass of the numpy path of :func:`truncnorm_ppf` (256 KB): its passes stay in cache
_PPF_CHUNK = 1 << 15


def truncnorm_ppf(u, clip: float, loc=0.0, scale=1.0, out: np.ndarray | None = None,
                  compiled: bool | None = None) -> np.ndarray:
    """``loc + scale·z``, z the quantile at probabilities ``u`` ∈ [0, 1] of the standard normal law
    truncated to ``[−clip, clip]``: the law and, to round-off, the values of
    ``scipy.stats.truncnorm.ppf(u, −clip, clip)``, 10–70× faster.

    ``z = ±Φ⁻¹(Φ(−c) + v·(Φ(c) − Φ(−c)))`` with ``v = min(u, 1 − u)`` and the sign of ``u − ½``
    (the upper half by symmetry; ``1 − u`` is exact in floating point for ``u ≥ ½``): both halves
    invert in the lower tail, where Φ⁻¹ keeps full relative accuracy down to
    ``Φ(−10) ≈ 7.6·10⁻²⁴``, so the far tails are as accurate as scipy's log-space construction.
    ``Φ(c) − Φ(−c)`` is ``erf(c/√2)``, without cancellation for small ``c``.  z is clipped to
    ``[−c, c]`` (it can leave it by round-off only at ``u = 0`` or ``1``).  ``loc``/``scale``
    broadcast against the last axis of ``u``; ``out`` (may be ``u`` itself, a C-contiguous
    float64 array) receives the result.

    compiled : True: one fused numba pass (:mod:`._ppf`, Φ⁻¹ by AS 241); False: numpy with
        :func:`scipy.special.ndtri`, in cache-sized chunks; None: compiled when numba is installed.
        The two agree to a few 1e-16 in z.
    """
    from . import _ppf

    c = float(clip)
    u = np.ascontiguousarray(u, dtype=float)
    if out is None:
        out = np.empty_like(u)
    elif out.shape != u.shape or out.dtype != np.float64 or not out.flags.c_contiguous:
        raise ValueError("`out` must be a C-contiguous float64 array of the shape of `u`.")
    loc, scale = np.asarray(loc, dtype=float), np.asarray(scale, dtype=float)
    tail, mass = float(special.ndtr(-c)), float(special.erf(c / math.sqrt(2.0)))
    width = u.shape[-1] if u.ndim and (loc.ndim or scale.ndim) else 1
    uf, of = u.reshape(-1, width), out.reshape(-1, width)  # rows of the last axis: loc/scale broadcast
    if compiled is None:
        compiled = _ppf.AVAILABLE
    if compiled:
        if not _ppf.AVAILABLE:
            raise ValueError("compiled=True needs numba (pip install 'cortege[fast]').")
        loc_row, scale_row = (np.ascontiguousarray(np.broadcast_to(a, (width,))) for a in (loc, scale))
        fill = _ppf.truncnorm_ppf_into_parallel if uf.size >= _ppf.PARALLEL_FROM else _ppf.truncnorm_ppf_into
        fill(uf, tail, mass, c, loc_row, scale_row, of)
        return out
    rows = max(1, _PPF_CHUNK // width)
    buf = np.empty((min(rows, uf.shape[0]), width))
    for i in range(0, uf.shape[0], rows):
        uc, oc = uf[i:i + rows], of[i:i + rows]
        v = buf[:uc.shape[0]]
        np.subtract(1.0, uc, out=v)
        np.minimum(uc, v, out=v)  # the lower-tail probability min(u, 1 − u) ≤ ½
        v *= mass
        v += tail
        special.ndtri(v, out=v)  # ≤ 0
        np.subtract(uc, 0.5, out=oc)  # (uc may be oc: u is not needed after this)
        np.copysign(v, oc, out=oc)  # the sign of u − ½
        np.clip(oc, -c, c, out=oc)
        oc *= scale
        oc += loc
    return out


class _Box:
    """Shared code of the models whose support is a box ``[lo, hi]`` ⊂ R⁴."""

    low: np.ndarray
    high: np.ndarray

    @property
    def delta_p(self) -> float:
        return float(np.sum(np.maximum(self.low[:2] ** 2, self.high[:2] ** 2)))

    @property
    def delta_v(self) -> float:
        return float(np.sum(np.maximum(self.low[2:] ** 2, self.high[2:] ** 2)))

    def vertices(self) -> np.ndarray:
        """The 16 vertices of the support, shape (16, 4)."""
        return np.array(list(itertools.product(*zip(self.low, self.high))), dtype=float)

    def sup_norm(self, L: np.ndarray) -> float:
        return float(np.max(np.linalg.norm(self.vertices() @ np.asarray(L, dtype=float).T, axis=-1)))

    def sup_quadratic(self, Q: np.ndarray) -> float:
        v = self.vertices()
        return float(np.max(np.einsum("ki,ij,kj->k", v, np.asarray(Q, dtype=float), v)))


@dataclass(frozen=True)
class UniformNoise(_Box):
    """Independent components, component j uniform on ``[low[j], high[j]]``."""

    low: np.ndarray
    high: np.ndarray
    kind = "uniform"

    def __post_init__(self) -> None:
        lo, hi = _vec4(self.low, "low"), _vec4(self.high, "high")
        if np.any(hi < lo):
            raise ValueError(f"noise interval with high < low: low = {lo.tolist()}, high = {hi.tolist()}.")
        object.__setattr__(self, "low", lo)
        object.__setattr__(self, "high", hi)

    def sample(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        r = rng.random(tuple(shape) + (4,))
        r *= self.high - self.low  # in place: low + (high − low)·r, the same values, no temporaries
        r += self.low
        return r

    @property
    def mean(self) -> np.ndarray:
        return 0.5 * (self.low + self.high)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "low": self.low.tolist(), "high": self.high.tolist(),
                "delta_p": self.delta_p, "delta_v": self.delta_v}


@dataclass(frozen=True)
class TruncatedGaussianNoise(_Box):
    """Component j normal with ``mean[j]``, ``std[j]``, truncated to ``mean ± clip·std``.

    Drawn by inverting the truncated CDF of uniform draws (:func:`truncnorm_ppf`: the law and, to
    round-off, the values of :func:`scipy.stats.truncnorm.ppf`, 10–70× faster), so the random
    stream does not depend on how the draws are blocked.
    """

    mean: np.ndarray
    std: np.ndarray
    clip: float = 3.0
    kind = "gaussian"

    def __post_init__(self) -> None:
        m = _vec4(self.mean, "mean")
        s = finite_array(_vec4(self.std, "std"), "std", strict=False, prefix="noise ")
        if not (math.isfinite(self.clip) and 0 < self.clip <= 10):
            raise ValueError(f"noise `clip` must be in (0, 10] standard deviations; got {self.clip!r}.")
        object.__setattr__(self, "mean", m)
        object.__setattr__(self, "std", s)

    @property
    def low(self) -> np.ndarray:  # type: ignore[override]
        return self.mean - self.clip * self.std

    @property
    def high(self) -> np.ndarray:  # type: ignore[override]
        return self.mean + self.clip * self.std

    def sample(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        u = rng.random(tuple(shape) + (4,))
        return truncnorm_ppf(u, self.clip, self.mean, self.std, out=u)  # in place: no temporaries

    def to_dict(self) -> dict:
        return {"kind": self.kind, "mean": self.mean.tolist(), "std": self.std.tolist(), "clip": self.clip,
                "delta_p": self.delta_p, "delta_v": self.delta_v}


@dataclass(frozen=True)
class DiscNoise:
    """δ_p uniform in the disc of radius ``position_radius`` around ``mean[:2]``, δ_v likewise."""

    position_radius: float
    velocity_radius: float
    mean: np.ndarray = field(default_factory=lambda: np.zeros(4))
    kind = "disc"

    def __post_init__(self) -> None:
        for name in ("position_radius", "velocity_radius"):
            finite_number(getattr(self, name), name, strict=False, prefix="noise ")
        object.__setattr__(self, "mean", _vec4(self.mean, "mean"))

    @property
    def delta_p(self) -> float:
        return (float(np.linalg.norm(self.mean[:2])) + self.position_radius) ** 2

    @property
    def delta_v(self) -> float:
        return (float(np.linalg.norm(self.mean[2:])) + self.velocity_radius) ** 2

    def sample(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        u = rng.random(tuple(shape) + (4,))
        radius = np.sqrt(u[..., ::2]) * np.array([self.position_radius, self.velocity_radius])
        angle = 2.0 * np.pi * u[..., 1::2]
        d = np.stack((radius[..., 0] * np.cos(angle[..., 0]), radius[..., 0] * np.sin(angle[..., 0]),
                      radius[..., 1] * np.cos(angle[..., 1]), radius[..., 1] * np.sin(angle[..., 1])), axis=-1)
        return self.mean + d

    def sup_norm(self, L: np.ndarray) -> float:
        L = np.asarray(L, dtype=float)
        return float(np.linalg.norm(L @ self.mean) + np.linalg.norm(L[:, :2], 2) * self.position_radius
                     + np.linalg.norm(L[:, 2:], 2) * self.velocity_radius)

    def sup_quadratic(self, Q: np.ndarray) -> float:
        w, V = np.linalg.eigh(0.5 * (np.asarray(Q, dtype=float) + np.asarray(Q, dtype=float).T))
        return self.sup_norm(np.sqrt(np.maximum(w, 0.0))[:, None] * V.T) ** 2

    def to_dict(self) -> dict:
        return {"kind": self.kind, "position_radius": self.position_radius, "velocity_radius": self.velocity_radius,
                "mean": self.mean.tolist(), "delta_p": self.delta_p, "delta_v": self.delta_v}


NoiseModel = UniformNoise | TruncatedGaussianNoise | DiscNoise


class NoiseStream:
    """Sample-and-hold noise for the simulator: one draw per ``hold_steps`` RK4 steps.

    ``block(k0, m)`` returns the noise of steps ``k0 … k0+m−1``, shape (m, batch, robot, 4);
    blocks must be requested in order.  Draws come from ``rng`` in time order, so the
    realisation does not depend on the simulator's block size.
    """

    def __init__(self, model, rng: np.random.Generator, shape: tuple[int, int], hold_steps: int = 1) -> None:
        if hold_steps < 1:
            raise ValueError(f"noise hold must be at least one step; got {hold_steps}.")
        self.model, self.rng, self.shape, self.hold = model, rng, tuple(shape), int(hold_steps)
        self._drawn = 0  # number of samples drawn so far
        self._last: np.ndarray | None = None

    def block(self, k0: int, m: int) -> np.ndarray:
        idx = np.arange(k0, k0 + m) // self.hold
        first = self._drawn - 1 if self._last is not None else 0
        if idx[0] < first:
            raise ValueError("noise blocks must be requested in time order.")
        drawn = self._drawn
        new = self.model.sample(self.rng, (int(idx[-1]) + 1 - drawn,) + self.shape)
        self._drawn = int(idx[-1]) + 1
        if self.hold == 1 and idx[0] == drawn:  # one fresh draw per step: the block is the draws
            self._last = new[-1].copy()  # not a view: the caller owns the block
            return new
        start = drawn if self._last is None else drawn - 1  # pool index 0 is sample `start`
        pool = new if self._last is None else np.concatenate((self._last[None], new))
        self._last = pool[-1]
        return pool[idx - start]
