"""The sweep heat map: cells centred on uneven grids, exact certified hatching, invalid cells, caption."""

import numpy as np
import pytest
import xarray as xr
from matplotlib.collections import QuadMesh
from matplotlib.colors import to_rgba

from cortege.plots import sweep_map


def _sweep(xs, ys, certified=None, growth=None, status=None, attrs=None):
    """A hand-built two-parameter sweep with dims (b, a): ``a`` along x, ``b`` along y."""
    shape = (len(ys), len(xs))
    if growth is None:
        growth = np.outer(np.linspace(0.2, 5.0, len(ys)), np.linspace(0.5, 2.0, len(xs)))
    certified = np.zeros(shape) if certified is None else np.asarray(certified, dtype=float)
    status = np.full(shape, b"ok", dtype="S40") if status is None else np.asarray(status)
    dims = ("b", "a")
    return xr.Dataset(
        {"certified": (dims, certified), "simulated_growth": (dims, np.asarray(growth, dtype=float)),
         "simulated_error": (dims, np.ones(shape)), "bound": (dims, np.full(shape, np.nan)),
         "status": (dims, status)},
        coords={"a": np.asarray(xs, dtype=float), "b": np.asarray(ys, dtype=float)},
        attrs={"scenario": "hand-made", **(attrs or {})})


@pytest.fixture
def draw():
    def _draw(ds, **kw):
        fig = sweep_map(ds, **kw)
        fig.draw_without_rendering()  # colours are mapped at draw time (the figure has no pyplot canvas)
        return fig, fig.axes[0]

    return _draw


def _mesh(ax) -> QuadMesh:
    (mesh,) = [c for c in ax.collections if isinstance(c, QuadMesh)]
    return mesh


def _hatched_cells(ax, xs, ys):
    """(row, column) of every hatched patch, located by the grid value inside it."""
    cells = []
    for p in ax.patches:
        if not p.get_hatch():
            continue
        (x0, y0), w, h = p.get_xy(), p.get_width(), p.get_height()
        (j,) = [j for j, v in enumerate(xs) if x0 < v < x0 + w]
        (i,) = [i for i, v in enumerate(ys) if y0 < v < y0 + h]
        cells.append((i, j))
    return cells


def test_cells_are_centred_on_uneven_grids(draw):
    xs = [0.05, 0.1, 0.2, 0.4]  # geometric: geometric midpoints, log axis
    ys = [0.0, 0.1, 0.3]  # uneven, not geometric: arithmetic midpoints
    fig, ax = draw(_sweep(xs, ys))
    coords = _mesh(ax).get_coordinates()  # (rows + 1, columns + 1, 2)
    x_edges, y_edges = coords[0, :, 0], coords[:, 0, 1]
    r = np.sqrt(2.0)
    np.testing.assert_allclose(x_edges, [0.05 / r, np.sqrt(0.05 * 0.1), np.sqrt(0.1 * 0.2), np.sqrt(0.2 * 0.4), 0.4 * r])
    np.testing.assert_allclose(y_edges, [-0.05, 0.05, 0.2, 0.4])
    assert ax.get_xscale() == "log" and ax.get_yscale() == "linear"
    # on the geometric axis every cell is centred on its value (on the log scale it is drawn on)
    np.testing.assert_allclose(np.sqrt(x_edges[:-1] * x_edges[1:]), xs)


def test_a_single_value_axis_gets_a_cell_of_some_width(draw):
    xs, ys = [0.05, 0.1, 0.3], [0.2]
    fig, ax = draw(_sweep(xs, ys, certified=[[1, 0, 1]]))
    y_edges = _mesh(ax).get_coordinates()[:, 0, 1]
    assert y_edges.size == 2 and y_edges[0] < 0.2 < y_edges[1]
    assert sorted(_hatched_cells(ax, xs, ys)) == [(0, 0), (0, 2)]


def test_exactly_the_certified_cells_are_hatched(draw):
    xs, ys = [0.0, 0.1, 0.3, 0.4], [1.0, 2.0, 4.0]
    certified = np.array([[1, 0, 0, 1],  # corners
                          [0, 1, 0, 0],  # a 1-wide island
                          [1, 1, 0, np.nan]])  # an edge strip; NaN is not certified
    fig, ax = draw(_sweep(xs, ys, certified=certified))
    hatched = _hatched_cells(ax, xs, ys)
    assert len(hatched) == len(set(hatched))
    assert sorted(hatched) == sorted(zip(*np.nonzero(certified == 1)))
    # the outline runs along cell edges only
    xe, ye = _mesh(ax).get_coordinates()[0, :, 0], _mesh(ax).get_coordinates()[:, 0, 1]
    outline = [c for c in ax.collections if c.get_gid() == "certified-outline"]
    assert outline
    for seg in outline[0].get_segments():
        (xa, ya), (xb, yb) = seg
        assert (np.isclose(xa, xb) and np.isclose(xe, xa).any()) or (np.isclose(ya, yb) and np.isclose(ye, ya).any())


@pytest.mark.parametrize("ok, failed", [(b"ok", b"error: negative delay"), ("ok", "error: negative delay")])
def test_failed_and_missing_points_are_grey_and_named(draw, ok, failed):
    xs, ys = [0.1, 0.2, 0.3], [0.0, 1.0]
    growth = np.array([[0.5, 0.8, 2.0], [np.nan, 1.5, 3.0]])
    status = np.array([[ok, failed, ok], [ok, ok, ok]], dtype=object if isinstance(ok, str) else "S40")
    fig, ax = draw(_sweep(xs, ys, growth=growth, status=status))
    colours = _mesh(ax).get_facecolors().reshape(2, 3, 4)
    invalid = np.array([[False, True, False], [True, False, False]])
    grey = np.array(to_rgba("0.6"))
    for i, j in np.ndindex(invalid.shape):
        assert np.allclose(colours[i, j], grey) == invalid[i, j], (i, j)
    assert "grey: invalid" in ax.get_title()


def test_caption_names_what_certified_means(draw):
    xs, ys = [0.1, 0.2], [0.0, 0.1]
    meaning = "every certificate the run relies on holds"
    _, ax = draw(_sweep(xs, ys, certified=[[1, 0], [0, 0]], attrs={"certified_meaning": meaning}))
    assert f"hatched: {meaning}" in ax.get_title() and "4.1" not in ax.get_title()
    _, ax = draw(_sweep(xs, ys, certified=[[1, 0], [0, 0]]))
    assert "hatched: certified" in ax.get_title() and "4.1" not in ax.get_title()
