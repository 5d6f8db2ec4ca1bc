import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cortege.control import robust_term, saturate_abs, saturate_norm, tracking_law


@settings(max_examples=200, deadline=None)
@given(direction=st.floats(0, 2 * np.pi), rho=st.floats(1e-3, 10), layer=st.floats(1e-4, 1))
def test_boundary_layer_is_continuous_at_its_edge(direction, rho, layer):
    """Remark 3.1 corrected: −ρ w/max(‖w‖, ϑ) is continuous across ‖w‖ = ϑ."""
    unit = np.array([np.cos(direction), np.sin(direction)])
    inside, _ = robust_term((layer * (1 - 1e-9)) * unit, np.array(rho), np.array(layer))
    edge, _ = robust_term(layer * unit, np.array(rho), np.array(layer))
    outside, out = robust_term((layer * (1 + 1e-9)) * unit, np.array(rho), np.array(layer))
    np.testing.assert_allclose(inside, edge, atol=1e-8 * rho)
    np.testing.assert_allclose(outside, edge, atol=1e-8 * rho)
    np.testing.assert_allclose(edge, -rho * unit, rtol=1e-12, atol=1e-15 * rho)
    assert out  # ‖w‖ > ϑ is outside the layer


def test_robust_term_is_the_switching_law_outside_and_linear_inside():
    rho, layer = np.array([0.5, 0.5]), np.array([0.1, 0.1])
    w = np.array([[3.0, 4.0], [0.03, 0.04]])
    term, outside = robust_term(w, rho, layer)
    np.testing.assert_allclose(term[0], -0.5 * np.array([0.6, 0.8]))  # −ρ w/‖w‖ (3.8)
    np.testing.assert_allclose(term[1], -0.5 * w[1] / 0.1)  # −ρ w/ϑ inside the layer
    assert outside.tolist() == [True, False]
    assert np.all(np.linalg.norm(term, axis=-1) <= 0.5 + 1e-15)
    zero, _ = robust_term(np.zeros((1, 2)), np.array([0.5]), np.array([0.1]))
    assert np.all(zero == 0)


def test_tracking_law_and_saturations():
    K = np.hstack((-2 * np.eye(2), -3 * np.eye(2)))
    e = np.array([[1.0, 0.0, 0.0, 1.0]])
    np.testing.assert_allclose(tracking_law(K, e, np.array([0.1, 0.2])), [[-1.9, -2.8]])
    u, clipped = saturate_norm(np.array([[3.0, 4.0], [0.3, 0.4]]), 1.0)
    np.testing.assert_allclose(u, [[0.6, 0.8], [0.3, 0.4]])
    assert clipped.tolist() == [True, False]
    x, c = saturate_abs(np.array([-2.0, 0.5]), 1.0)
    assert x.tolist() == [-1.0, 0.5] and c.tolist() == [True, False]
