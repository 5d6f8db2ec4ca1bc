"""Neighbour search for the safety filter: which pairs of robots need a barrier constraint.

A pair farther apart than the cutoff gets no constraint (the filter's ``cutoff`` says how far
that must be).  Three searches over positions (n, 2), all through ``scipy.spatial.cKDTree``:

- :func:`pairs_within`: every pair closer than the cutoff (``query_pairs``); :func:`pairs_brute`
  the O(n²) reference the tests compare it with.
- :class:`NeighbourList`: a Verlet list (Verlet, Phys. Rev. 159, 1967; Allen & Tildesley,
  *Computer Simulation of Liquids*, §5.3): it keeps the pairs within ``cutoff + skin`` of its last
  build and rebuilds only when some robot moved more than ``skin/2`` since, so the filter,
  called at every RK4 stage, does not build a tree at every call.
- :func:`nearest`: each robot's k nearest robots within the cutoff (the decentralised filter's
  neighbours; the filter takes the same answer from its Verlet lists, :func:`nearest_from_pairs`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..checks import finite_array, finite_number


def _positions(positions) -> np.ndarray:
    p = finite_array(positions, "positions", None)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"`positions` must have shape (n, 2); got {p.shape}.")
    return p


def _sorted(i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    order = np.lexsort((j, i))
    return i[order].astype(np.intp), j[order].astype(np.intp)


def _within(p: np.ndarray, i: np.ndarray, j: np.ndarray, cutoff: float) -> np.ndarray:
    d = p[i] - p[j]
    return d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] < cutoff * cutoff


def pairs_within(positions, cutoff: float) -> tuple[np.ndarray, np.ndarray]:
    """Every pair with ``‖pᵢ − pⱼ‖ < cutoff`` (strictly): int arrays ``(i, j)``, ``i < j``, sorted
    by (i, j).  ``cKDTree.query_pairs(output_type="ndarray")`` (which includes ``= cutoff``)
    filtered by the squared distance."""
    p = _positions(positions)
    cutoff = finite_number(cutoff, "cutoff")
    if len(p) < 2:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty.copy()
    pairs = cKDTree(p).query_pairs(cutoff, output_type="ndarray")
    i, j = np.minimum(pairs[:, 0], pairs[:, 1]), np.maximum(pairs[:, 0], pairs[:, 1])
    keep = _within(p, i, j, cutoff)
    return _sorted(i[keep], j[keep])


def pairs_brute(positions, cutoff: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`pairs_within` by comparing all n(n − 1)/2 pairs (O(n²) time and memory; tests)."""
    p = _positions(positions)
    i, j = np.triu_indices(len(p), k=1)
    keep = _within(p, i, j, float(cutoff))
    return _sorted(i[keep], j[keep])


class NeighbourList:
    """A Verlet neighbour list over positions (n, 2).

    ``pairs(positions)`` returns exactly :func:`pairs_within` ``(positions, cutoff)``: it filters the
    cached list — the pairs within ``cutoff + skin`` at the last build — by the current distances.
    That is exact while no robot has moved more than ``skin/2`` since the build: a pair now closer
    than the cutoff was then closer than ``cutoff + skin``.  When one has (or n changed), it
    rebuilds first.  ``rebuilds`` counts the builds; one list per batch member.
    """

    def __init__(self, cutoff: float, skin: float) -> None:
        self.cutoff = finite_number(cutoff, "cutoff")
        self.skin = finite_number(skin, "skin", minimum=0.0, strict=False)
        self.rebuilds = 0
        self._reference: np.ndarray | None = None
        self._i = self._j = np.zeros(0, dtype=np.intp)

    def needs_rebuild(self, positions: np.ndarray) -> bool:
        """True when n changed or some robot moved more than ``skin/2`` since the last build."""
        ref = self._reference
        if ref is None or ref.shape != positions.shape:
            return True
        d = positions - ref
        return bool(np.max(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1], initial=0.0) > 0.25 * self.skin * self.skin)

    def pairs(self, positions) -> tuple[np.ndarray, np.ndarray]:
        """The pairs ``(i, j)``, ``i < j``, with ``‖pᵢ − pⱼ‖ < cutoff`` (sorted by (i, j))."""
        p = _positions(positions)
        if self.needs_rebuild(p):
            self._i, self._j = pairs_within(p, self.cutoff + self.skin)
            self._reference = p.copy()
            self.rebuilds += 1
        keep = _within(p, self._i, self._j, self.cutoff)
        return self._i[keep], self._j[keep]

    def candidates(self, positions) -> tuple[np.ndarray, np.ndarray]:
        """The cached list itself (rebuilt first when needed): every pair within ``cutoff`` and
        some up to ``cutoff + skin`` — a superset of :meth:`pairs` without filtering by the
        current distances, for callers to whom more pairs are harmless."""
        p = _positions(positions)
        if self.needs_rebuild(p):
            self._i, self._j = pairs_within(p, self.cutoff + self.skin)
            self._reference = p.copy()
            self.rebuilds += 1
        return self._i, self._j

    @property
    def cached(self) -> int:
        """The number of pairs in the cached (cutoff + skin) list."""
        return len(self._i)


def nearest(positions, k: int, cutoff: float) -> tuple[np.ndarray, int]:
    """Each robot's at most ``k`` nearest other robots closer than ``cutoff`` (strictly).

    Returns ``(indices, truncated)``: indices (n, k) int, nearest first, padded with −1;
    ``truncated`` the number of robots that had more than k others within the cutoff (their
    list kept only the k nearest).  One ``cKDTree.query`` with ``k + 2`` neighbours and
    ``distance_upper_bound = cutoff``: the robot itself plus one more than k, the extra one only
    to detect truncation.  The robot itself is removed by index (not by being the first column),
    so coincident robots are handled.
    """
    p = _positions(positions)
    k = int(k)
    if k < 1:
        raise ValueError(f"`k` must be an integer ≥ 1; got {k!r}.")
    cutoff = finite_number(cutoff, "cutoff")
    n = len(p)
    if n == 0:
        return np.zeros((0, k), dtype=np.intp), 0
    dist, idx = cKDTree(p).query(p, k=k + 2, distance_upper_bound=cutoff)
    dist = dist.reshape(n, k + 2)
    idx = idx.reshape(n, k + 2)
    valid = (idx < n) & (idx != np.arange(n)[:, None]) & (dist < cutoff)
    count = np.sum(valid, axis=1)
    order = np.argsort(~valid, axis=1, kind="stable")[:, :k]  # valid ones first, by distance
    out = np.take_along_axis(np.where(valid, idx, -1), order, axis=1)
    return out.astype(np.intp), int(np.sum(count > k))


def nearest_from_pairs(i, j, distance, k: int, n: int) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`nearest` from a list of undirected pairs: the same neighbours, as directed pairs.

    i, j : the pairs (each once, e.g. from :class:`NeighbourList`), all closer than the cutoff;
    distance : their distances; n : the number of robots.  Returns ``(owner, neighbour,
    truncated)``: each robot (owner) with its at most k nearest partners (in no particular
    order), and the number of robots that had more than k.  The same sets as :func:`nearest`
    (up to the choice among equal distances); the filter uses it so that the decentralised mode
    reuses the Verlet lists instead of building a tree at every call.  Sorts only when some robot
    has more than k partners.
    """
    i, j = np.asarray(i, dtype=np.intp), np.asarray(j, dtype=np.intp)
    owner = np.concatenate((i, j))
    other = np.concatenate((j, i))
    counts = np.bincount(owner, minlength=n)
    truncated = int(np.sum(counts > k))
    if truncated == 0:
        return owner, other, 0
    d = np.concatenate((distance, distance))
    order = np.argsort(d, kind="stable")
    order = order[np.argsort(owner[order], kind="stable")]  # by owner, then distance
    owner, other = owner[order], other[order]
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    keep = np.arange(len(owner)) - starts[owner] < k
    return owner[keep], other[keep], truncated
