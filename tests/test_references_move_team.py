import math

import numpy as np
import pytest

from cortege.signals.references import (
    BodyFrameUnavailable,
    Custom,
    Move,
    Ramp,
    Team,
    circle,
    heading_bounds,
)

START, GOAL, T, T0 = np.array([1.0, -2.0]), np.array([4.0, 2.0]), 8.0, 3.0  # ‖goal − start‖ = 5
H = 1e-3


def _d1(f, t, h=H):
    """4th-order central first difference."""
    return (f(t - 2 * h) - 8 * f(t - h) + 8 * f(t + h) - f(t + 2 * h)) / (12 * h)


def _d2(f, t, h=1e-2):
    """4th-order central second difference."""
    return (-f(t - 2 * h) + 16 * f(t - h) - 30 * f(t) + 16 * f(t + h) - f(t + 2 * h)) / (12 * h * h)


@pytest.fixture
def move():
    return Move(START, GOAL, T, start_time=T0)


def _times(h):
    """Many times inside the motion, just inside both ends (stencils stay on one side), and outside it."""
    inside = np.linspace(T0 + 3 * h, T0 + T - 3 * h, 997)
    edges = np.array([T0 + 2.5 * h, T0 + 10 * h, T0 + T - 10 * h, T0 + T - 2.5 * h])
    outside = np.array([-5.0, 0.0, T0 - 3 * h, T0 + T + 3 * h, 20.0, 100.0])
    return np.concatenate((inside, edges, outside))


def test_move_derivatives_match_finite_differences(move):
    t = _times(H)
    pos, vel, acc = move.evaluate(t)
    assert pos.shape == vel.shape == acc.shape == (t.size, 2)
    position = lambda x: move.evaluate(x)[0]
    velocity = lambda x: move.evaluate(x)[1]
    acceleration = lambda x: move.evaluate(x)[2]
    np.testing.assert_allclose(vel, _d1(position, t), rtol=0, atol=1e-11)
    np.testing.assert_allclose(acc, _d1(velocity, t), rtol=0, atol=1e-11)
    np.testing.assert_allclose(move.jerk(t), _d1(acceleration, t), rtol=0, atol=1e-11)
    t2 = _times(1e-2)
    np.testing.assert_allclose(move.evaluate(t2)[2], _d2(position, t2), rtol=0, atol=1e-9)
    # closed forms by hand at the midpoint: s = 1/2, s' = 30/16, s'' = 0, s''' = −30
    p, v, a = move.evaluate(T0 + T / 2)
    np.testing.assert_allclose(p, (START + GOAL) / 2, atol=1e-15)
    np.testing.assert_allclose(v, (GOAL - START) * 1.875 / T, atol=1e-15)
    np.testing.assert_allclose(a, 0.0, atol=1e-15)
    np.testing.assert_allclose(move.jerk(T0 + T / 2), (GOAL - START) * -30.0 / T**3, atol=1e-15)
    # the motion is along the segment: p − start ∥ goal − start
    d = GOAL - START
    rel = move.evaluate(np.linspace(T0, T0 + T, 101))[0] - START
    np.testing.assert_allclose(rel[:, 0] * d[1] - rel[:, 1] * d[0], 0.0, atol=1e-13)


def test_move_is_c2_and_exact_at_both_ends(move):
    pos, vel, acc = move.evaluate(np.array([T0 - 1.0, T0, T0 + T, T0 + T + 1.0]))
    assert np.array_equal(pos[:2], [START, START]) and np.array_equal(pos[2:], [GOAL, GOAL])
    assert np.all(vel == 0.0) and np.all(acc == 0.0)
    # approaching each end from inside: position → end point, velocity ~ τ², acceleration ~ τ
    for eps in (1e-3, 1e-5, 1e-7):
        p0, v0, a0 = move.evaluate(T0 + eps)
        p1, v1, a1 = move.evaluate(T0 + T - eps)
        tau = eps / T
        assert np.linalg.norm(p0 - START) <= 5 * 10 * tau**3 * 1.001
        assert np.linalg.norm(p1 - GOAL) <= 5 * 10 * tau**3 * 1.001
        for v in (v0, v1):
            assert np.linalg.norm(v) <= 5 * 30 * tau**2 / T * 1.001
        for a in (a0, a1):
            assert np.linalg.norm(a) <= 5 * 60 * tau / T**2 * 1.001
    # jerk: right-continuous, jumping by 60 d/T³ at both ends
    j = move.jerk(np.array([T0 - 1e-9, T0, T0 + T - 1e-9, T0 + T]))
    jump = (GOAL - START) * 60.0 / T**3
    np.testing.assert_allclose(j, [[0, 0], jump, jump, [0, 0]], rtol=1e-6, atol=0)


def test_move_acceleration_bound_is_exact(move):
    # the derivation: s''' = 60(1 − 6τ + 6τ²) = 0 at τ = (3 ∓ √3)/6, where |s''| = 10/√3
    roots = np.sort(np.roots([6.0, -6.0, 1.0]))
    np.testing.assert_allclose(roots, [(3 - math.sqrt(3)) / 6, (3 + math.sqrt(3)) / 6], rtol=1e-14)
    s2 = lambda x: 60 * x * (1 - x) * (1 - 2 * x)
    np.testing.assert_allclose(np.abs(s2(roots)), 10 / math.sqrt(3), rtol=1e-14)
    tau = np.linspace(0.0, 1.0, 2_000_001)
    assert np.abs(s2(tau)).max() == pytest.approx(10 / math.sqrt(3), rel=1e-9)
    # against the sampled reference
    bound = move.acceleration_bound()
    assert bound == pytest.approx(5.0 * (10 / math.sqrt(3)) / T**2, rel=1e-15)
    t = np.linspace(T0 - 1.0, T0 + T + 1.0, 1_000_001)
    sampled = np.linalg.norm(move.evaluate(t)[2], axis=-1).max()
    assert sampled <= bound * (1 + 1e-12)
    assert sampled == pytest.approx(bound, rel=1e-6)
    # scales as ‖d‖/T²
    assert Move((0, 0), (0, 10), 2.0).acceleration_bound() == pytest.approx(10 * (10 / math.sqrt(3)) / 4, rel=1e-15)


def test_move_peak_speed(move):
    t = np.linspace(T0, T0 + T, 100_001)
    speed = np.linalg.norm(move.evaluate(t)[1], axis=-1)
    expected = 1.875 * 5.0 / T
    assert move.peak_speed() == pytest.approx(expected, rel=1e-15)
    assert speed.max() == pytest.approx(expected, rel=1e-12)
    assert t[np.argmax(speed)] == pytest.approx(T0 + T / 2, abs=1e-9)
    assert speed[0] == 0.0 and speed[-1] == 0.0


def test_move_staying_put_and_shapes():
    stay = Move((1.5, -0.5), (1.5, -0.5), 4.0)
    t = np.linspace(-1.0, 6.0, 70).reshape(7, 10)
    pos, vel, acc = stay.evaluate(t)
    assert pos.shape == vel.shape == acc.shape == stay.jerk(t).shape == (7, 10, 2)
    assert np.all(pos == [1.5, -0.5]) and np.all(vel == 0) and np.all(acc == 0) and np.all(stay.jerk(t) == 0)
    assert stay.acceleration_bound() == 0.0 and stay.peak_speed() == 0.0
    p, v, a = Move((0, 0), (1, 1), 1.0).evaluate(0.5)
    assert p.shape == v.shape == a.shape == (2,)
    assert Move((0, 0), (1, 1), 2.0, start_time=-1.0).end_time == 1.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(start=(0, 0), goal=(1, 1), duration=0.0), "duration"),
        (dict(start=(0, 0), goal=(1, 1), duration=-1.0), "duration"),
        (dict(start=(0, 0), goal=(1, 1), duration=float("inf")), "duration"),
        (dict(start=(0, 0), goal=(1, 1), duration="soon"), "duration"),
        (dict(start=(0, np.nan), goal=(1, 1), duration=1.0), "start"),
        (dict(start=(0, 0, 0), goal=(1, 1), duration=1.0), "start"),
        (dict(start=0.0, goal=(1, 1), duration=1.0), "start"),
        (dict(start=(0, 0), goal=(1, np.inf), duration=1.0), "goal"),
        (dict(start=(0, 0), goal="here", duration=1.0), "goal"),
        (dict(start=(0, 0), goal=(1, 1), duration=1.0, start_time=np.nan), "start_time"),
    ],
)
def test_move_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Move(**kwargs)


def test_move_has_no_heading_bounds(move):
    with pytest.raises(BodyFrameUnavailable, match="at rest"):
        heading_bounds(move)


# ------------------------------------------------------------------------------------- Team
def _moves():
    return [Move((0, 0), (3, 4), 5.0), Move((1, 1), (1, -1), 2.0, start_time=1.0), Move((2, 2), (2, 2), 1.0)]


def test_team_shapes_and_broadcasting():
    team = Team(_moves())
    assert len(team) == team.n_robots == 3 and isinstance(team.members, tuple)
    for t, shape in ((2.5, (3, 2)), (np.float64(2.5), (3, 2)), (np.linspace(0, 6, 7), (7, 3, 2)),
                     (np.zeros((4, 5)), (4, 5, 3, 2))):
        pos, vel, acc = team.evaluate(t)
        assert pos.shape == vel.shape == acc.shape == team.jerk(t).shape == shape
    # a state of shape (batch, n, 4): the per-robot tracking error broadcasts
    t = np.linspace(0, 6, 9)
    state = np.random.default_rng(0).normal(size=(t.size, 3, 4))
    pos, vel, _ = team.evaluate(t)
    err = state[..., :2] - pos
    assert err.shape == (t.size, 3, 2)
    np.testing.assert_array_equal(err[:, 1], state[:, 1, :2] - team.member(1).evaluate(t)[0])
    np.testing.assert_array_equal((state[..., 2:] - vel)[:, 2], state[:, 2, 2:] - 0.0)


def test_team_of_one_is_its_member_with_a_robot_axis():
    ref = circle()
    team = Team([ref])
    t = np.linspace(0, 100, 51)
    for got, want in zip(team.evaluate(t), ref.evaluate(t)):
        assert got.shape == (51, 1, 2)
        np.testing.assert_array_equal(got[:, 0, :], want)
    np.testing.assert_array_equal(team.jerk(t)[:, 0, :], ref.jerk(t))
    assert team.acceleration_bound() == ref.acceleration_bound()
    assert team.member(0) is ref and team.member(-1) is ref


def test_team_of_moves_equals_each_member_alone():
    moves = _moves()
    team = Team(moves)
    t = np.linspace(-1.0, 7.0, 801)
    stacked = team.evaluate(t)
    jerk = team.jerk(t)
    for i, m in enumerate(moves):
        for got, want in zip(stacked, m.evaluate(t)):
            np.testing.assert_array_equal(got[:, i, :], want)
        np.testing.assert_array_equal(jerk[:, i, :], m.jerk(t))
        assert team.member(i) is m


def test_team_acceleration_bound():
    moves = _moves()
    team = Team(moves)
    expected = max(5 * (10 / math.sqrt(3)) / 25, 2 * (10 / math.sqrt(3)) / 4, 0.0)
    assert team.acceleration_bound() == pytest.approx(expected, rel=1e-15)
    assert team.acceleration_bound() == max(m.acceleration_bound() for m in moves)
    t = np.linspace(-1, 7, 400_001)
    sampled = np.linalg.norm(team.evaluate(t)[2], axis=-1).max()
    assert sampled <= team.acceleration_bound() * (1 + 1e-12)
    assert sampled == pytest.approx(team.acceleration_bound(), rel=1e-6)
    no_bound = Custom(lambda t: np.stack((t, t), -1), velocity=lambda t: np.ones(t.shape + (2,)),
                      acceleration=lambda t: np.zeros(t.shape + (2,)))
    assert Team([moves[0], no_bound]).acceleration_bound() is None
    assert Team([Ramp((1, 0)), circle()]).acceleration_bound() == pytest.approx(circle().acceleration_bound())


def test_team_validation_and_errors():
    with pytest.raises(ValueError, match="at least one member"):
        Team([])
    with pytest.raises(TypeError, match="member 1"):
        Team([circle(), object()])
    with pytest.raises(TypeError, match="list of references"):
        Team(circle())
    custom = Custom(lambda t: np.stack((t, t), -1))
    with pytest.raises(TypeError, match="member 1 \\(Custom\\).*jerk"):
        Team([circle(), custom]).jerk(1.0)
    bad = Custom(lambda t: np.stack((t, t), -1)[..., :1] if np.ndim(t) else np.zeros(2))
    with pytest.raises(ValueError):
        Team([circle(), bad]).evaluate(np.ones(3))
    team = Team(_moves())
    with pytest.raises(IndexError, match="0 … 2"):
        team.member(3)
    with pytest.raises(BodyFrameUnavailable, match="member"):
        heading_bounds(team)
