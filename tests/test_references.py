import numpy as np
import pytest

from cortege.signals.references import (
    BodyFrameUnavailable,
    Custom,
    Harmonic,
    Ramp,
    Sum,
    Waypoints,
    circle,
    figure_eight,
    heading_bounds,
)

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


# --------------------------------------------------------------------------- jerk and heading bounds
JERKY = {
    "circle": circle(),
    "figure_eight": figure_eight(),
    "harmonic": Harmonic((1, 2), (0.3, 0.7), (0.1, 0.2), (1, -1)),
    "ramp": Ramp((0.4, -0.1)),
    "waypoints": Waypoints([0.0, 10.0, 20.0, 30.0, 60.0], [[0, 0], [1, 2], [3, 2], [4, 0], [6, 1]]),
    "sum": Sum((Ramp((0.3, 0.0)), Harmonic((0.5, 0.5), (0.2, 0.2), (0.0, 0.3)))),
}


@pytest.mark.parametrize("name", JERKY)
def test_jerk_is_the_derivative_of_the_acceleration(name):
    ref = JERKY[name]
    t = np.linspace(0.5, 59.5, 119) + 0.123  # off the waypoint knots, where the spline's jerk jumps
    jerk = ref.jerk(t)
    assert jerk.shape == t.shape + (2,) and ref.jerk(1.0).shape == (2,)
    np.testing.assert_allclose(jerk, _numeric_derivative(lambda s: ref.evaluate(s)[2], t), atol=1e-8)


def _sampled_heading(ref, t):
    _, v, a = ref.evaluate(t)
    j = ref.jerk(t)
    s2 = np.sum(v * v, -1)
    rate = (v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / s2
    acc = (v[:, 0] * j[:, 1] - v[:, 1] * j[:, 0]) / s2 - 2 * rate * np.sum(v * a, -1) / s2
    return np.sqrt(s2).min(), np.abs(rate).max(), np.abs(acc).max(), np.sqrt(acc**2 + rate**4).max()


@pytest.mark.parametrize("name, horizon", [("figure_eight", 2 * np.pi / 0.1), ("sum", 2 * np.pi / 0.2),
                                           ("waypoints", 60.0), ("ellipse", 2 * np.pi / 0.3)])
def test_heading_bounds_hold_on_a_dense_grid_within_their_margin(name, horizon):
    ref = JERKY.get(name) or Harmonic((2.0, 0.5), (0.3, 0.3), (0.0, 1.0))
    b = heading_bounds(ref)
    speed, rate, acc, turn = _sampled_heading(ref, np.linspace(0.0, 3 * horizon if name != "waypoints" else horizon,
                                                               1_000_001))
    assert b.min_speed <= speed and b.rate >= rate and b.acceleration >= acc and b.turn >= turn, b
    assert b.min_speed > 0.999 * speed and b.rate < 1.002 * rate and b.turn < 1.002 * turn, b
    assert b.acceleration < 1.002 * max(acc, turn), b


def test_heading_bounds_closed_forms_and_refusals():
    b = heading_bounds(circle(radius=2.0, angular_rate=-0.025))
    assert b.rate == pytest.approx(0.025, rel=1e-8) and b.turn == pytest.approx(0.025**2, rel=1e-8)
    assert b.min_speed == pytest.approx(0.05, rel=1e-8) and b.acceleration < 1e-12 and "closed form" in b.method
    b = heading_bounds(Ramp((0.4, 0.4)))
    assert (b.rate, b.acceleration, b.turn, b.min_speed) == (0.0, 0.0, 0.0, pytest.approx(0.4 * np.sqrt(2)))
    with pytest.raises(BodyFrameUnavailable, match="a Custom reference has no closed-form jerk"):
        heading_bounds(Custom(lambda t: np.stack((t, t), -1)))
    with pytest.raises(BodyFrameUnavailable, match="this one has Custom terms"):
        heading_bounds(Sum((Ramp((1.0, 0.0)), Custom(lambda t: np.stack((t, t), -1)))))
    with pytest.raises(BodyFrameUnavailable, match=r"the Harmonic reference (nearly )?stops"):
        heading_bounds(Harmonic((1, 2), (0.3, 0.6), (0.1, 0.2)))  # x, y phases locked: it halts at θ + 0.1 = π
    with pytest.raises(BodyFrameUnavailable, match="not in a ratio of small integers"):
        heading_bounds(Harmonic((1, 1), (0.1, 0.1 * np.sqrt(2))))
    with pytest.raises(ValueError, match="defined on"):
        JERKY["waypoints"].jerk(61.0)
