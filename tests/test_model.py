import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cortege.model import (
    A,
    B,
    effective_speed,
    inputs_from_u,
    state_from_planar,
    tracking_error,
    u_from_inputs,
    unicycle_rhs,
)

finite = st.floats(-50, 50, allow_nan=False)
V_MIN = 1e-3


@settings(max_examples=300, deadline=None)
@given(theta=st.floats(-10, 10), v=st.one_of(st.floats(V_MIN, 20), st.floats(-20, -V_MIN)), u1=finite, u2=finite)
def test_round_trip_u_to_inputs_to_u(theta, v, u1, u2):
    state = np.array([0.3, -0.2, theta, v])
    u = np.array([u1, u2])
    back = u_from_inputs(state, inputs_from_u(state, u, V_MIN))
    np.testing.assert_allclose(back, u, rtol=1e-9, atol=1e-9 * (1 + np.abs(u).max()))


@settings(max_examples=200, deadline=None)
@given(theta=st.floats(-10, 10), v=st.floats(V_MIN, 20), a=finite, w=finite)
def test_round_trip_inputs_to_u_to_inputs(theta, v, a, w):
    state = np.array([0.0, 0.0, theta, v])
    inputs = np.array([a, w])
    back = inputs_from_u(state, u_from_inputs(state, inputs), V_MIN)
    np.testing.assert_allclose(back, inputs, rtol=1e-8, atol=1e-8 * (1 + abs(a) + abs(w)))


def test_inverse_is_finite_at_rest_and_bounded_by_v_min():
    state = np.array([[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, -0.0], [0, 0, 1.0, 1e-9]])
    u = np.array([0.3, 0.4])
    inputs = inputs_from_u(state, u, V_MIN)
    assert np.all(np.isfinite(inputs))
    # heading 0: a is the x-component exactly, ω = u_y / v_min
    np.testing.assert_allclose(inputs[0], [0.3, 0.4 / V_MIN])
    assert np.all(np.abs(inputs[:, 1]) <= np.linalg.norm(u) / V_MIN + 1e-12)


def test_effective_speed_never_zero_and_exact_above_v_min():
    v = np.array([-2.0, -1e-3, -1e-5, 0.0, 1e-5, 1e-3, 2.0])
    ve = effective_speed(v, 1e-3)
    np.testing.assert_array_equal(ve, [-2.0, -1e-3, -1e-3, 1e-3, 1e-3, 1e-3, 2.0])


def test_inverse_rejects_nonpositive_v_min():
    with pytest.raises(ValueError, match="v_min"):
        inputs_from_u(np.zeros(4), np.ones(2), 0.0)


def test_linearised_double_integrator_matches_the_map():
    """(ẍ, ÿ) = u: d/dt of the planar velocity equals u_from_inputs, so ė = Ae + Bu − Ba_r."""
    rng = np.random.default_rng(1)
    for _ in range(20):
        s = rng.normal(size=4)
        inp = rng.normal(size=2)
        ds = unicycle_rhs(s, inp)
        th, v = s[2], s[3]
        dvel = np.array([ds[3] * np.cos(th) - v * np.sin(th) * ds[2], ds[3] * np.sin(th) + v * np.cos(th) * ds[2]])
        np.testing.assert_allclose(dvel, u_from_inputs(s, inp), atol=1e-14)
    assert A.shape == (4, 4) and B.shape == (4, 2)
    np.testing.assert_array_equal(A @ A, np.zeros((4, 4)))  # nilpotent double integrator


def test_tracking_error_and_state_from_planar():
    s = state_from_planar(np.array([1.0, 2.0]), np.array([0.0, -3.0]))
    np.testing.assert_allclose(s, [1.0, 2.0, -np.pi / 2, 3.0])
    e = tracking_error(s, np.array([0.5, 2.5]), np.array([0.0, -1.0]))
    np.testing.assert_allclose(e, [0.5, -0.5, 0.0, -2.0], atol=1e-15)
