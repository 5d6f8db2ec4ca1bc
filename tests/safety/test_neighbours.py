"""Neighbour search: KD-tree pairs against brute force, the Verlet list, the k nearest."""

import numpy as np
import pytest

from cortege.safety.neighbours import NeighbourList, nearest, pairs_brute, pairs_within


def _as_set(i, j):
    return set(zip(i.tolist(), j.tolist()))


@pytest.mark.parametrize("seed, n, side, cutoff", [(0, 300, 10.0, 1.0), (1, 50, 1.0, 0.3), (2, 2, 1.0, 5.0), (3, 1, 1.0, 1.0)])
def test_pairs_within_is_brute_force(seed, n, side, cutoff):
    p = np.random.default_rng(seed).uniform(0, side, (n, 2))
    i, j = pairs_within(p, cutoff)
    bi, bj = pairs_brute(p, cutoff)
    np.testing.assert_array_equal(i, bi)
    np.testing.assert_array_equal(j, bj)
    assert np.all(i < j)
    if n > 2:
        assert len(i) > 0
        d = np.linalg.norm(p[i] - p[j], axis=1)
        assert np.all(d < cutoff)


def test_pairs_within_is_strict_at_the_cutoff():
    p = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.5]])
    assert _as_set(*pairs_within(p, 1.0)) == {(0, 2)}
    assert _as_set(*pairs_brute(p, 1.0)) == {(0, 2)}


def test_the_verlet_list_is_exact_and_rebuilds_only_when_needed():
    rng = np.random.default_rng(4)
    p = rng.uniform(0, 8, (400, 2))
    cutoff, skin = 1.0, 0.4
    nl = NeighbourList(cutoff, skin)
    assert _as_set(*nl.pairs(p)) == _as_set(*pairs_brute(p, cutoff))
    assert nl.rebuilds == 1
    # many small moves: every robot at most skin/2 from the build, no rebuild, still exact
    start = p.copy()
    for _ in range(20):
        step = rng.normal(0, 1, p.shape)
        q = start + 0.199 * step / np.linalg.norm(step, axis=1, keepdims=True) * rng.uniform(0, 1, (len(p), 1))
        assert _as_set(*nl.pairs(q)) == _as_set(*pairs_brute(q, cutoff))
    assert nl.rebuilds == 1
    # one robot moves beyond skin/2: a rebuild, exact again
    q = start.copy()
    q[7] += [0.25, 0.0]
    assert _as_set(*nl.pairs(q)) == _as_set(*pairs_brute(q, cutoff))
    assert nl.rebuilds == 2
    # large moves everywhere: rebuilds each time, always exact
    for k in range(3):
        q = q + rng.normal(0, 0.5, q.shape)
        assert _as_set(*nl.pairs(q)) == _as_set(*pairs_brute(q, cutoff))
    assert nl.rebuilds == 5
    # the skin matters: without a rebuild the cached list would miss pairs that came closer
    assert nl.cached >= len(pairs_brute(q, cutoff)[0])
    # a different n rebuilds
    nl.pairs(q[:100])
    assert nl.rebuilds == 6


def test_the_verlet_list_would_be_wrong_without_its_rebuild_rule():
    """Two robots 1.3 apart, cutoff 1, skin 0.2: not in the cached list (1.3 > 1.2); moving both
    by 0.2 towards each other (more than skin/2 each) makes them neighbours: the rebuild finds them."""
    nl = NeighbourList(1.0, 0.2)
    p = np.array([[0.0, 0.0], [1.3, 0.0]])
    assert len(nl.pairs(p)[0]) == 0 and nl.cached == 0
    q = np.array([[0.2, 0.0], [1.1, 0.0]])
    assert _as_set(*nl.pairs(q)) == {(0, 1)}
    assert nl.rebuilds == 2


def test_nearest_neighbours_pads_and_counts_truncations():
    rng = np.random.default_rng(5)
    p = rng.uniform(0, 5, (200, 2))
    k, cutoff = 4, 0.8
    idx, truncated = nearest(p, k, cutoff)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    within = d < cutoff
    expected_truncated = int(np.sum(np.sum(within, axis=1) > k))
    assert truncated == expected_truncated and 0 < truncated < 200
    for i in range(200):
        ref = np.argsort(d[i])[: min(k, int(np.sum(within[i])))]
        got = idx[i][idx[i] >= 0]
        np.testing.assert_array_equal(got, ref)
        assert np.all(idx[i][len(got):] == -1)
    # coincident robots: each sees the others, never itself
    q = np.zeros((3, 2))
    idx, truncated = nearest(q, 2, 1.0)
    assert truncated == 0
    for i in range(3):
        assert sorted(idx[i].tolist()) == sorted(set(range(3)) - {i})
