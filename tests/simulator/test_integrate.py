import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from cortege.control import Saturation
from cortege.design import TrackingSpec, design_tracking, gain_from_pair
from cortege.errors import SimulationDiverged
from cortege.model import A, B, DEFAULT_V_MIN, effective_speed
from cortege.signals.references import Ramp, circle
from cortege.simulator import OpenLoop, TrackingLoop, simulate


def _open_loop_exact(x0, omega, t):
    x, y, th, v = x0
    th_t = th + omega * t
    return np.array([x + v / omega * (np.sin(th_t) - np.sin(th)), y - v / omega * (np.cos(th_t) - np.cos(th)), th_t, v])


def _observed_order(dts, errors):
    slope, _ = np.polyfit(np.log(dts), np.log(errors), 1)
    return slope


def test_rk4_observed_order_is_four_on_a_known_solution():
    x0 = np.array([0.5, -1.0, 0.3, 2.0])
    omega, T = 1.3, 8.0
    exact = _open_loop_exact(x0, omega, T)
    dts = np.array([0.4, 0.2, 0.1, 0.05])
    errs = []
    for dt in dts:
        traj = simulate(OpenLoop(0.0, omega), x0[None, None], dt=dt, t_final=T, record_interval=T)
        errs.append(np.abs(traj.state[-1, 0, 0] - exact).max())
    order = _observed_order(dts, errs)
    assert 3.8 < order < 4.2, (order, errs)


def test_closed_loop_converges_at_fourth_order_against_a_tight_reference():
    """The tracking loop (law evaluated at every stage) keeps RK4's order."""
    K = design_tracking(TrackingSpec(0.5)).K
    loop = TrackingLoop(circle(2.0, 0.25), K)
    x0 = np.array([1.5, 0.3, np.pi / 2, 0.4])
    T = 20.0

    def f(t, s):
        dX, _ = loop.rhs(s[None, None], tuple(a for a in loop.exogenous(np.array(t))))
        return dX[0, 0]

    ref = solve_ivp(f, (0, T), x0, method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
    dts = np.array([0.2, 0.1, 0.05])
    errs = [np.abs(simulate(loop, x0[None, None], dt=dt, t_final=T, record_interval=T).state[-1, 0, 0] - ref).max() for dt in dts]
    order = _observed_order(dts, errs)
    assert 3.7 < order < 4.3, (order, errs)


def test_error_trajectory_is_expm_of_the_closed_loop_where_linearisation_is_exact():
    """With |v| ≥ v_min and no saturation, u = Ke + a_r makes ė = (A+BK)e exactly."""
    K = design_tracking(TrackingSpec(0.4)).K
    ref = Ramp((0.6, 0.3))
    loop = TrackingLoop(ref, K)
    x0 = np.array([[[0.2, -0.1, np.arctan2(0.3, 0.6) + 0.1, 0.7]]])
    traj = simulate(loop, x0, dt=0.01, t_final=15.0, record_interval=0.5)
    assert traj.state[..., 3].min() > 10 * DEFAULT_V_MIN
    e = traj.outputs["e"][:, 0, 0]
    Acl = A + B @ K
    expected = np.stack([expm(Acl * t) @ e[0] for t in traj.time])
    np.testing.assert_allclose(e, expected, atol=1e-9 * np.linalg.norm(e[0]))


def test_batch_and_robots_are_independent_and_match_single_runs():
    K = gain_from_pair(-0.5, -1.2)
    loop = TrackingLoop(circle(), K)
    rng = np.random.default_rng(3)
    x0 = np.concatenate((rng.normal(size=(2, 3, 2)) + [2, 0], np.full((2, 3, 1), 1.5), np.full((2, 3, 1), 0.05)), -1)
    full = simulate(loop, x0, dt=0.05, t_final=5.0)
    for b in range(2):
        for r in range(3):
            single = simulate(loop, x0[b : b + 1, r : r + 1], dt=0.05, t_final=5.0)
            np.testing.assert_allclose(full.state[:, b, r], single.state[:, 0, 0], rtol=0, atol=1e-13)


def test_per_robot_gains():
    Ks = np.stack((gain_from_pair(-0.5, -1.0), gain_from_pair(-2.0, -2.0)))
    x0 = np.tile(np.array([2.2, 0.0, np.pi / 2, 0.05]), (1, 2, 1))
    traj = simulate(TrackingLoop(circle(), Ks), x0, dt=0.05, t_final=10.0)
    e = np.linalg.norm(traj.outputs["e"][-1, 0], axis=-1)
    assert e[1] < e[0]  # the stiffer gain converges faster


def test_saturation_limits_hold_and_are_counted():
    K = gain_from_pair(-4.0, -4.0)
    sat = Saturation(u_max=0.3, omega_max=0.8)
    loop = TrackingLoop(circle(), K, saturation=sat)
    x0 = np.array([[[3.0, 1.0, 0.0, 0.5]]])
    traj = simulate(loop, x0, dt=0.01, t_final=20.0)
    u = np.linalg.norm(traj.outputs["u_fb"][:, 0, 0] + 0, axis=-1)
    assert u.max() > 0.3  # the unsaturated demand exceeds the limit …
    applied = np.linalg.norm(traj.outputs["u"][:, 0, 0], axis=-1)
    assert applied.max() <= 0.3 + 1e-12  # … the applied u never does
    assert np.abs(traj.outputs["inputs"][:, 0, 0, 1]).max() <= 0.8 + 1e-12
    counts = traj.counts
    assert counts["u_max"][0, 0] > 0 and counts["omega_max"][0, 0] > 0
    assert counts["u_max"][0, 0] <= traj.n_steps
    # without limits nothing is counted
    free = simulate(TrackingLoop(circle(), K), x0, dt=0.01, t_final=1.0)
    assert all(int(c.sum()) == 0 for c in free.counts.values())


def test_divergence_stops_with_a_clear_error():
    loop = TrackingLoop(circle(), gain_from_pair(0.5, 0.5))  # unstable
    with pytest.raises(SimulationDiverged, match=r"diverged at t = .* s"):
        simulate(loop, np.array([[[1.9, 0.1, 1.5, 0.05]]]), dt=0.05, t_final=500.0, divergence_bound=1e3)


def test_start_at_rest_is_finite():
    K = design_tracking(TrackingSpec(0.2)).K
    traj = simulate(TrackingLoop(circle(), K), np.array([[[1.9, 0.1, 0.0, 0.0]]]), dt=0.01, t_final=100.0)
    assert np.all(np.isfinite(traj.state))
    assert np.linalg.norm(traj.outputs["e"][-1, 0, 0]) < 1e-2 * np.linalg.norm(traj.outputs["e"][0, 0, 0])
    assert effective_speed(np.array(0.0), DEFAULT_V_MIN) > 0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"x0": np.zeros((1, 4))}, "shape"),
        ({"x0": np.full((1, 1, 4), np.nan)}, "finite"),
        ({"dt": 0.0}, "dt"),
        ({"t_final": 1.005}, "whole multiple"),
        ({"record_interval": 0.3}, "whole multiple"),
    ],
)
def test_bad_arguments_are_rejected(kwargs, match):
    args = {"x0": np.zeros((1, 1, 4)), "dt": 0.01, "t_final": 1.0, "record_interval": None} | kwargs
    x0 = args.pop("x0")
    with pytest.raises(ValueError, match=match):
        simulate(TrackingLoop(circle(), gain_from_pair(-1, -1)), x0, **args)
