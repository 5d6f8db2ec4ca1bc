"""Switching offsets, dwell-time schedules and Theorems 4.2/4.3's radii."""

import math

import numpy as np
import pytest

from cortege.analysis.dwell import constants, sigma_corrected, sigma_thesis
from cortege.signals.switching import SwitchedOffsets, average_dwell_schedule, check_schedule, dwell_schedule

P_THESIS = np.array([[227.3297, 0, 71.2285, 0], [0, 227.3297, 0, 71.2285],
                     [71.2285, 0, 78.0058, 0], [0, 71.2285, 0, 78.0058]])
ARGS = dict(h=0.25, alpha=0.2, xi=0.1, rho=0.00125, epsilon=3.0, lam=1.0)


def _offsets():
    targets = np.array([[[-1.0, 1.0]], [[1.0, 1.0]], [[1.0, -1.0]]])
    times, order = dwell_schedule(100.0, 20.0, 3)
    return SwitchedOffsets(np.array([[1.0, -1.0]]), targets, times, order, 1.0)


def test_switched_offsets_are_continuous_and_their_epsilon_bounds_phi():
    d = _offsets()
    for tk in d.times:
        before, _ = d.evaluate(tk - 1e-9)
        after, _ = d.evaluate(tk + 1e-9)
        np.testing.assert_allclose(before, after, atol=1e-8)
    t = np.linspace(0, 99.9, 20001)
    dd, ddot = d.evaluate(t)
    fd = np.gradient(dd[:, 0, 0], t)
    inside = np.all(np.abs(t[:, None] - d.times[None]) > 0.05, axis=1)
    inside[[0, -1]] = False  # one-sided differences at the ends
    np.testing.assert_allclose(ddot[inside, 0, 0], fd[inside], atol=1e-3)
    starts = np.concatenate(([0.0], d.times))[np.searchsorted(d.times, t, side="right")]
    assert np.all(np.linalg.norm(ddot[:, 0], axis=-1) <= d.epsilon * np.exp(-(t - starts)) + 1e-12)
    assert d.epsilon == pytest.approx(2 * math.sqrt(2))


def test_schedules_and_the_checker():
    times, _ = dwell_schedule(100.0, 20.0, 3)
    assert check_schedule(times, dwell=20.0)["satisfies_dwell_time"]
    assert not check_schedule(times, dwell=25.0)["satisfies_dwell_time"]
    t2, order = average_dwell_schedule(2000.0, 20.0, 2, 3, seed=4)
    res = check_schedule(t2, average_dwell=20.0, chatter=2)
    assert res["satisfies_average_dwell_time"] and res["min_spacing"] < 20.0  # fast switches are allowed
    assert all(a != b for a, b in zip(order, order[1:]))
    burst = np.array([10.0, 10.5, 11.0, 11.5])  # four switches in 1.5 s
    assert check_schedule(burst, average_dwell=20.0)["needed_chatter_bound"] == pytest.approx(4 - 1.5 / 20)
    assert not check_schedule(burst, average_dwell=20.0, chatter=3)["satisfies_average_dwell_time"]


def test_theorem_4_2_reproduces_the_thesis_arithmetic():
    # 0.1350 and 0.3951 (T̄ = 20 s): printed in the thesis, Example 4.2, from its printed σ = 0.5789 and
    # ς = 3.873e-4; redone in plain math in tests/design/test_pinned.py::
    # test_example_4_2_printed_arithmetic_is_the_thesis_not_the_theorem
    c = constants(P_THESIS, 1.7269e3, 3.4201e3, 9.0, sigma=0.5789, varsigma=3.8730e-4, **ARGS)
    assert c.level / c.lam_min == pytest.approx(0.1350, abs=2e-4)
    assert c.dwell_radius(20.0) == pytest.approx(0.3951, abs=2e-4)


def test_corrected_sigma_is_smaller_and_the_radius_larger():
    lam_min, lam_max = np.linalg.eigvalsh(P_THESIS)[[0, -1]]
    s1 = 0.1 * lam_min
    assert sigma_corrected(s1, lam_max, 0.25, 9.0, 1.0) < sigma_thesis(s1, lam_min, 0.25, 9.0) < 1 / (0.25 * 9.0)
    thesis = constants(P_THESIS, 1.7269e3, 3.4201e3, 9.0, rule="thesis", **ARGS)
    fixed = constants(P_THESIS, 1.7269e3, 3.4201e3, 9.0, **ARGS)
    assert fixed.dwell_radius(20.0) > thesis.dwell_radius(20.0) > 0.3951  # the thesis's printed radius (Example 4.2)


def test_inverse_dwell_questions_solve_4_29_and_4_34_in_closed_form():
    """The smallest T_d with radius (4.29) ≤ r: λ_min r²(1 − e^{−ξT_d}) = C, so
    T_d = −ln(1 − C/(λ_min r²))/ξ; for (4.34), 1/(1 − e^{−ξT_a}) = λ_min r²/C − N₀.  C is computed here
    from (4.24a) corrected, (4.28) and ζ_f at t* = ln(ξ/2λ)/(ξ − 2λ), not read from the constants."""
    c = constants(P_THESIS, 1.7269e3, 3.4201e3, 9.0, **ARGS)
    lam_min, lam_max = np.linalg.eigvalsh(P_THESIS)[[0, -1]]
    xi, lam, h = ARGS["xi"], ARGS["lam"], ARGS["h"]
    s1 = (1 - 1e-9) * (ARGS["alpha"] - xi) * lam_min
    sigma = s1 / (lam_max**2 + h * 9.0 * s1 * math.exp(2 * lam * h))
    t_star = math.log(xi / (2 * lam)) / (xi - 2 * lam)
    C = (ARGS["epsilon"] ** 2 / (sigma * (2 * lam - xi)) * (math.exp(-xi * t_star) - math.exp(-2 * lam * t_star))
         + ARGS["rho"] ** 2 * (1.7269e3 + h * 3.4201e3) / xi)
    assert c.level == pytest.approx(C, rel=1e-10)
    for r in (100.0, 200.0):
        Td = -math.log(1 - C / (lam_min * r**2)) / xi
        assert c.dwell_for_radius(r) == pytest.approx(Td, rel=1e-10)
        assert math.sqrt(C / (lam_min * (1 - math.exp(-xi * Td)))) == pytest.approx(r, rel=1e-12)
        Ta = -math.log(1 - 1 / (lam_min * r**2 / C - 2.0)) / xi
        assert c.average_dwell_for_radius(r, 2.0) == pytest.approx(Ta, rel=1e-10)
        assert Ta > Td  # the chatter bound's N₀ fast switches cost a longer average spacing
    limit = math.sqrt(C / lam_min)
    assert c.dwell_for_radius(0.99 * limit) is None
    assert c.average_dwell_for_radius(math.sqrt(C * 3.0 / lam_min) * 0.99, 2.0) is None


@pytest.mark.parametrize("call, match", [
    (lambda c: c.dwell_radius(-1.0), "`dwell` must be finite and > 0"),
    (lambda c: c.dwell_for_radius(float("nan")), "`radius` must be finite"),
    (lambda c: c.average_dwell_radius(20.0, -2.0), "`chatter` must be finite and ≥ 0"),
])
def test_bad_dwell_arguments_are_named(call, match):
    c = constants(P_THESIS, 1.7269e3, 3.4201e3, 9.0, **ARGS)
    with pytest.raises(ValueError, match=match):
        call(c)
