import numpy as np
import pytest

from cortege.signals.formation import (
    ConstantOffsets,
    LinearOffsets,
    TransitionOffsets,
    column,
    line_abreast,
    predecessor_offsets,
    wedge,
)

T = np.linspace(0.0, 8.0, 81)


def test_example_3_1_offsets_read_as_design_md_says():
    off = TransitionOffsets([[1.0, -1.0]], [[-1.0, 1.0]], rate=1.0)
    d, dd = off.evaluate(T)
    expected = (1 - 2 * (1 - np.exp(-T)))[:, None] * np.array([1.0, -1.0])
    np.testing.assert_allclose(d[:, 0], expected, atol=1e-15)
    np.testing.assert_allclose(dd[:, 0], -2 * np.exp(-T)[:, None] * np.array([1.0, -1.0]), atol=1e-15)
    assert off.rate == 1.0


def test_linear_system_form_of_assumption_3_1_matches_the_transition():
    """q = (d_B, d_A − d_B) with Γ = diag(0, −λ) is the same offset trajectory."""
    lam = 0.7
    start, end = np.array([[2.0, 0.5]]), np.array([[1.0, -1.0]])
    gamma = np.diag([0.0, 0.0, -lam, -lam])
    pi = np.array([[[1, 0, 1, 0], [0, 1, 0, 1]]], dtype=float)
    q0 = np.concatenate((end[0], start[0] - end[0]))
    lin = LinearOffsets(gamma, pi, q0)
    tr = TransitionOffsets(start, end, lam)
    for a, b in zip(lin.evaluate(T), tr.evaluate(T)):
        np.testing.assert_allclose(a, b, atol=1e-12)
    assert lin.rate == pytest.approx(lam)
    with pytest.raises(ValueError, match="Assumption 3.1"):
        LinearOffsets(np.diag([0.0, 0.1]), np.ones((1, 2, 2)), np.ones(2))


def test_shapes_and_predecessor_offsets():
    tri = wedge(3, 2.0)
    sides = [np.linalg.norm(tri[i] - tri[j]) for i, j in ((0, 1), (0, 2), (1, 2))]
    np.testing.assert_allclose(sides, 2.0)
    d = predecessor_offsets(tri)
    np.testing.assert_allclose(np.cumsum(d, axis=0), tri[1:])
    col = column(4, 1.5, heading=np.pi / 2)
    np.testing.assert_allclose(predecessor_offsets(col), [[0.0, -1.5]] * 3, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(np.diff(line_abreast(5, 0.8), axis=0), axis=1), 0.8)
    const = ConstantOffsets(d)
    dd = const.evaluate(T)[1]
    assert dd.shape == (T.size, 2, 2) and not dd.any()


def test_bad_offsets_are_rejected():
    with pytest.raises(ValueError, match="shape"):
        ConstantOffsets([1.0, 2.0])
    with pytest.raises(ValueError, match="rate"):
        TransitionOffsets([[0, 0]], [[1, 1]], 0.0)
    with pytest.raises(ValueError, match="differ in shape"):
        TransitionOffsets([[0, 0]], [[1, 1], [2, 2]], 1.0)
