"""Delayed measurements: delay models, the delay line, the simulator against a method-of-steps
reference, and the exact constant-delay margin."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cortege.signals.delay import ConstantDelay, RandomDelay, SawtoothDelay, SinusoidalDelay, check_bounds
from cortege.analysis.delay_margin import characteristic, closed_form_margin, exact_constant_delay_margin
from cortege.design import gain_from_pair
from cortege.model import A, B, state_from_planar
from cortege.signals.references import Ramp
from cortege.simulator import TrackingLoop, simulate
from cortege.simulator.history import DelayLine

K = gain_from_pair(-4.0, -3.0)  # (4.39b)


@pytest.mark.parametrize("model", [SinusoidalDelay(0.15, 0.1, 2.0), SawtoothDelay(0.05, 0.3, 2.0, 0.8),
                                   RandomDelay(0.05, 0.3, 0.4, seed=3, horizon=100.0), ConstantDelay(0.2)])
def test_delay_bounds_h_and_b_are_exact(model):
    t = np.linspace(0, 50, 500001)
    tau = model.evaluate(t)
    rate = np.abs(np.diff(tau) / np.diff(t))
    assert tau.min() >= 0 and tau.max() <= model.h + 1e-12
    assert rate.max() <= model.b + 1e-6
    if not isinstance(model, RandomDelay):  # the random delay's h, b are bounds, not attained
        assert tau.max() == pytest.approx(model.h, abs=1e-3)
        assert rate.max() == pytest.approx(model.b, rel=1e-3, abs=1e-12)


def test_example_4_1_delay_bounds():
    d = SinusoidalDelay(0.15, 0.1, 2.0)
    assert (d.h, d.b) == pytest.approx((0.25, 0.2))


@pytest.mark.parametrize("model, match", [
    (SinusoidalDelay(0.6, 0.5, 3.0), "b = 1.5 ≥ 1"),
    (SawtoothDelay(0.0, 1.0, 1.0, 0.5), "b = 2 ≥ 1"),
])
def test_delay_faster_than_b_1_is_refused(model, match):
    with pytest.raises(ValueError, match=match):
        check_bounds(model)


def test_bad_delay_models_are_named():
    with pytest.raises(ValueError, match="negative"):
        SinusoidalDelay(0.1, 0.2, 1.0)
    with pytest.raises(ValueError, match="rise"):
        SawtoothDelay(0.0, 0.1, 1.0, 1.0)
    # fields with no lower bound (amplitude, phase) still need a finite number
    with pytest.raises(ValueError, match="delay `amplitude` must be finite; got nan"):
        SinusoidalDelay(0.1, float("nan"), 1.0)
    with pytest.raises(ValueError, match="delay `phase` must be a number"):
        SinusoidalDelay(0.1, 0.05, 1.0, "later")


def _line(fn, dt, n, h=1.0):
    line = DelayLine(fn(0.0), dt, h)
    for k in range(n):
        line.push(k, fn(k * dt))
    return line


def test_delay_line_is_exact_at_stored_times_and_fourth_order_between():
    f = lambda t: np.full((1, 1, 4), math.sin(t) + 0.3 * t)  # noqa: E731
    line = _line(f, 0.01, 200, h=2.0)
    for k in (5, 50, 120, 199):
        np.testing.assert_array_equal(line.read(k * 0.01), f(k * 0.01))
    errs = []
    for dt in (0.04, 0.02, 0.01):
        ln = _line(f, dt, int(round(1.0 / dt)) + 1, h=1.0)
        s = 0.48 + 0.37 * dt  # between stored samples, same place in the stencil for every dt
        errs.append(abs(float(ln.read(s)[0, 0, 0]) - float(f(s)[0, 0, 0])))
    assert errs[0] / errs[1] > 12 and errs[1] / errs[2] > 12  # ≈ 16: O(dt⁴)


def test_delay_line_initial_function_memory_and_limits():
    f = lambda t: np.full((2, 3, 4), t)  # noqa: E731
    line = _line(f, 0.01, 10_000, h=0.25)
    assert line.buffer.shape[0] == 31  # ceil(h/dt) + 6, whatever the horizon
    np.testing.assert_allclose(line.read(99.99 - 0.2), 99.79, atol=1e-10)
    with pytest.raises(ValueError, match="further back"):
        line.read(50.0)
    fresh = _line(f, 0.01, 20)
    np.testing.assert_array_equal(fresh.read(-0.1), f(0.0))  # e(s) = e(0) for s < 0
    np.testing.assert_allclose(fresh.read(np.array([0.05, 0.1, -1.0])[:2]), np.stack([f(0.05)[0], f(0.1)[1]]), atol=1e-12)


def _reference_dde(e0, delay, t_end):
    """Method of steps: ė = Ae + BKe(t − τ(t)), e(s) = e(0) for s ≤ 0, on pieces of length τ_min."""
    tau_min = float(np.min(delay.evaluate(np.linspace(0, t_end, 20001))))
    pieces = []

    def history(s):
        if s <= 0:
            return e0
        for a, b, sol in pieces:
            if a <= s <= b:
                return sol(s)
        raise AssertionError(f"history asked at {s}")

    t0, y0 = 0.0, e0.copy()
    while t0 < t_end - 1e-12:
        t1 = min(t0 + tau_min, t_end)
        sol = solve_ivp(lambda t, y: A @ y + B @ K @ history(t - float(delay.evaluate(t))), (t0, t1), y0,
                        method="DOP853", rtol=1e-11, atol=1e-13, dense_output=True)
        pieces.append((t0, t1, sol.sol))
        t0, y0 = t1, sol.y[:, -1]
    return history


E0 = np.array([0.2, -0.1, 0.05, 0.0])


def _run(delay, dt, t_final=8.0):
    ref = Ramp(velocity=(0.4, 0.3))
    x0 = state_from_planar(E0[:2], np.array([0.4, 0.3]) + E0[2:])[None, None]
    return simulate(TrackingLoop(ref, K), x0, dt=dt, t_final=t_final, record_interval=0.5, delay=delay)


def test_simulated_delay_agrees_with_a_method_of_steps_reference():
    # On a straight reference (a_r = 0) the unicycle's error obeys ė = Ae + BKe(t − τ(t)) exactly.
    delay = SinusoidalDelay(0.15, 0.1, 2.0)
    exact = _reference_dde(E0, delay, 8.0)
    errors = []
    for dt in (0.01, 0.005):
        traj = _run(delay, dt)
        errors.append(max(np.abs(traj.outputs["e"][k, 0, 0] - exact(t)).max() for k, t in enumerate(traj.time)))
    # The constant initial history has ė(0−) = 0 ≠ ė(0+): the step in which t − τ(t) crosses 0
    # integrates a kink, so the run is first-order accurate after it (documented in history.py).
    assert errors[1] < 4e-7 and 1.6 < errors[0] / errors[1] < 3.0


def test_delay_keeps_rk4_fourth_order_when_the_history_kink_is_on_the_grid():
    # τ = 0.2 is a multiple of every dt below: no step straddles the kink, RK4 + cubic reads stay O(dt⁴)
    runs = [_run(ConstantDelay(0.2), dt, 4.0).outputs["e"][:, 0, 0] for dt in (0.01, 0.005, 0.0025)]
    d1, d2 = np.abs(runs[0] - runs[1]).max(), np.abs(runs[1] - runs[2]).max()
    assert d1 / d2 > 12


def test_exact_margin_matches_the_closed_form_and_the_characteristic_equation():
    m = exact_constant_delay_margin(K)
    tau, w = closed_form_margin(-4.0, -3.0)
    assert m.tau == pytest.approx(tau, rel=1e-10) and m.frequency == pytest.approx(w, rel=1e-10)
    assert abs(characteristic(K, 1j * m.frequency, m.tau)) < 1e-9
    # a non-structured gain: still a root of the quasi-polynomial on the imaginary axis
    K2 = np.array([[-4.0, 0.5, -3.0, 0.2], [0.1, -2.0, 0.3, -2.5]])
    m2 = exact_constant_delay_margin(K2)
    assert abs(characteristic(K2, 1j * m2.frequency, m2.tau)) < 1e-8
    with pytest.raises(ValueError, match="not Hurwitz"):
        exact_constant_delay_margin(gain_from_pair(1.0, -1.0))


def test_simulation_decays_just_below_the_margin_and_grows_just_above():
    from cortege.runs.delayed import simulated_growth
    from cortege.reproduce import load_example_scenario

    tau = exact_constant_delay_margin(K).tau
    growth = simulated_growth(load_example_scenario("4.1"), [ConstantDelay(0.97 * tau), ConstantDelay(1.03 * tau)],
                              t_final=40.0)
    assert growth[0] < 1.0 < growth[1]


def test_delay_and_noise_together_read_the_noise_held_at_the_delayed_time():
    from cortege.signals.noise import NoiseStream, UniformNoise

    delta = np.array([1e-3, -2e-3, 0.0, 0.0])
    noise = NoiseStream(UniformNoise(delta, delta), np.random.default_rng(0), (1, 1))
    ref = Ramp(velocity=(0.4, 0.3))
    x0 = state_from_planar(np.zeros(2), np.array([0.4, 0.3]))[None, None]
    traj = simulate(TrackingLoop(ref, K), x0, dt=0.01, t_final=30.0, record_interval=1.0,
                    noise=noise, delay=ConstantDelay(0.2))
    # constant δ measured late is still constant δ: the robot settles at −(A+BK)⁻¹BKδ
    from cortege.design.noise import steady_offset

    np.testing.assert_allclose(traj.outputs["e"][-1, 0, 0], steady_offset(K, delta), atol=1e-9)
