"""Figures: long lines are thinned without losing what a figure shows (cortege.plots.thin_lines)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from cortege.plots import thin_indices, thin_lines


def _buckets(n: int, buckets: int) -> np.ndarray:
    return np.linspace(0, n, buckets + 1).astype(np.int64)


def test_thin_indices_keep_every_buckets_extremes_and_the_ends():
    rng = np.random.default_rng(1)
    n, buckets = 200_003, 997
    t = np.arange(n) * 0.5
    y = np.cumsum(rng.standard_normal(n))
    y[12_345] = 1e3  # a one-sample spike: striding would miss it
    x = np.cos(t / 300.0) * t  # a path whose x is not monotone
    idx = thin_indices(x, y, buckets)
    assert idx[0] == 0 and idx[-1] == n - 1 and np.all(np.diff(idx) > 0)  # in order, no repeats
    assert idx.size <= 6 * buckets
    edges = _buckets(n, buckets)
    kept = np.zeros(n, bool)
    kept[idx] = True
    for lo, hi in zip(edges[:-1], edges[1:]):
        for v in (x, y):
            seg = v[lo:hi]
            assert kept[lo + np.argmin(seg)] and kept[lo + np.argmax(seg)]
    assert 12_345 in idx


def test_thin_indices_leave_short_lines_and_keep_gaps():
    x = np.arange(100.0)
    assert np.array_equal(thin_indices(x, x, 50), np.arange(100))
    y = np.sin(np.arange(10_000.0))
    y[5_000] = np.nan  # matplotlib breaks the line at a gap: the gap must survive
    idx = thin_indices(np.arange(10_000.0), y, 100)
    assert 5_000 in idx and idx.size < 10_000


def test_thin_lines_thins_only_long_lines_and_keeps_their_range():
    fig = Figure()
    ax = fig.subplots()
    t = np.linspace(0, 1e4, 10**6)
    y = np.sin(t) * np.exp(-t / 5e3)
    (long_line,) = ax.plot(t, y)
    (short_line,) = ax.plot(t[:100], y[:100])
    assert thin_lines(fig, max_points=20_000) is fig
    xs, ys = long_line.get_data()
    assert 1_000 < xs.size <= 20_000
    assert ys.max() == y.max() and ys.min() == y.min() and xs[0] == t[0] and xs[-1] == t[-1]
    assert short_line.get_data()[0].size == 100


def test_marker_only_lines_are_left_whole_and_gaps_keep_their_edges():
    fig = Figure()
    ax = fig.subplots()
    t = np.arange(50_000.0)
    (dots,) = ax.plot(t, np.sin(t), ".", ls="none")
    y = np.sin(t / 100)
    y[20_000:20_010] = np.nan
    (line,) = ax.plot(t, y)
    thin_lines(fig, max_points=6_000)
    assert dots.get_data()[0].size == t.size
    xs = line.get_data()[0]
    assert xs.size < t.size and {19_999.0, 20_010.0} <= set(xs)  # the last point before, the first after
