import numpy as np
import pytest

from cortege.signals.references import Custom, Harmonic, Ramp, Waypoints, circle, figure_eight

T = np.linspace(0.0, 60.0, 241)


def _numeric_derivative(f, t, h=1e-4):
    return (f(t + h) - f(t - h)) / (2 * h)


@pytest.mark.parametrize("ref", [circle(), figure_eight(), Harmonic((1, 2), (0.3, 0.7), (0.1, 0.2), (1, -1))])
def test_velocity_and_acceleration_are_the_derivatives(ref):
    pos, vel, acc = ref.evaluate(T)
    np.testing.assert_allclose(vel, _numeric_derivative(lambda t: ref.evaluate(t)[0], T), atol=1e-8)
    np.testing.assert_allclose(acc, _numeric_derivative(lambda t: ref.evaluate(t)[1], T), atol=1e-8)


def test_thesis_references_closed_forms():
    pos, vel, acc = circle().evaluate(T)
    np.testing.assert_allclose(pos, np.stack((2 * np.cos(0.025 * T), 2 * np.sin(0.025 * T)), -1), atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(acc, axis=-1), 2 * 0.025**2, rtol=1e-12)
    assert circle().acceleration_bound() == pytest.approx(0.00125)
    pos, _, acc = figure_eight().evaluate(T)
    np.testing.assert_allclose(pos, np.stack((np.sin(0.1 * T), np.sin(0.2 * T)), -1), atol=1e-14)
    assert np.linalg.norm(acc, axis=-1).max() <= figure_eight().acceleration_bound() + 1e-15
    pos, vel, acc = Ramp((0.4, 0.4)).evaluate(T)
    np.testing.assert_allclose(pos[:, 0], 0.4 * T)
    assert np.all(acc == 0) and Ramp((0.4, 0.4)).acceleration_bound() == 0.0


def test_waypoints_interpolate_and_refuse_outside():
    wp = Waypoints([0.0, 10.0, 20.0, 30.0], [[0, 0], [1, 2], [3, 2], [4, 0]])
    pos, vel, acc = wp.evaluate(np.array([0.0, 10.0, 20.0, 30.0]))
    np.testing.assert_allclose(pos, [[0, 0], [1, 2], [3, 2], [4, 0]], atol=1e-12)
    tt = np.linspace(0.5, 29.5, 50)
    np.testing.assert_allclose(vel, wp.evaluate(np.array([0.0, 10, 20, 30]))[1])
    np.testing.assert_allclose(wp.evaluate(tt)[1], _numeric_derivative(lambda t: wp.evaluate(t)[0], tt), atol=1e-6)
    assert wp.acceleration_bound() >= np.linalg.norm(wp.evaluate(tt)[2], axis=-1).max() - 1e-12
    with pytest.raises(ValueError, match="defined on"):
        wp.evaluate(31.0)
    with pytest.raises(ValueError, match="strictly increasing"):
        Waypoints([0.0, 0.0], [[0, 0], [1, 1]])
    with pytest.raises(ValueError, match="shape"):
        Waypoints([0.0, 1.0], [[0, 0]])


def test_custom_reference_finite_differences_are_accurate():
    def position(t):
        return np.stack((np.sin(0.3 * t), t**2 / 100), axis=-1)

    ref = Custom(position)
    pos, vel, acc = ref.evaluate(T)
    np.testing.assert_allclose(vel, np.stack((0.3 * np.cos(0.3 * T), T / 50), -1), atol=1e-10)
    np.testing.assert_allclose(acc, np.stack((-0.09 * np.sin(0.3 * T), np.full_like(T, 0.02)), -1), atol=1e-9)
    with pytest.raises(ValueError, match="must return shape"):
        Custom(lambda t: t).evaluate(T)


def test_bad_reference_parameters_are_rejected():
    with pytest.raises(ValueError, match="radius"):
        circle(radius=-1)
    with pytest.raises(ValueError, match="amplitude"):
        Harmonic((1, 2, 3), (1, 1))
