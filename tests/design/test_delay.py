"""Theorem 4.1 (LMI 4.12): certificates, the tightest radius, the printed tuple, the LMI margin."""

import numpy as np
import pytest

from cortege.design import gain_from_pair
from cortege.design.delay import DelaySpec, check_given, design_delay, max_delay_bound, radius, verify_delay
from cortege.errors import InfeasibleDesign, SolverFailure

from . import theorems as T

K = gain_from_pair(-4.0, -3.0)
SPEC = DelaySpec(0.2, 0.1, 0.25, 0.2, 0.00125)  # Example 4.1
P_THESIS = np.array([[227.3297, 0, 71.2285, 0], [0, 227.3297, 0, 71.2285],
                     [71.2285, 0, 78.0058, 0], [0, 71.2285, 0, 78.0058]])


@pytest.fixture(scope="module")
def tight(example_4_1_tight):
    assert example_4_1_tight.spec == SPEC
    return example_4_1_tight


def test_radius_formula_reproduces_the_thesis_arithmetic():
    # 0.0286: printed in the thesis (Example 4.1); (4.14) redone from its printed P, ς₁, δ₁ in plain math
    # in tests/design/test_pinned.py::test_tightest_theorem_4_1_radius_by_bisection (theorems.radius_4_14)
    assert radius(SPEC, P_THESIS, 1.7269e3, 3.4201e3) == pytest.approx(0.0286, abs=1e-4)


def test_certificate_re_verifies_and_reports_rate_and_radius(tight):
    assert tight.certified and tight.verification.passed and tight.rate == pytest.approx(SPEC.xi / 2)  # Theorem 4.1: rate ξ/2
    # re-checked by (4.12) rebuilt from the statement, not by verify_delay (which shares the solver's builder)
    again = T.theorem_4_1(K, tight.P, tight.Q, tight.Z1, tight.Z2, tight.N, tight.delta1, tight.delta2,
                          tight.varsigma1, alpha=0.2, xi=0.1, h=0.25, b=0.2)
    assert T.holds(again), again
    d = tight.to_dict()
    assert {"status", "radius", "rate", "verification"} <= set(d)


def test_homogeneity_scaling_keeps_the_certificate_and_its_radius(tight):
    c = 7.5
    scaled = verify_delay(K, c * tight.P, c * tight.Q, c * tight.Z1, c * tight.Z2, c * tight.N, c * tight.delta1,
                          c * tight.delta2, c * tight.varsigma1, SPEC)
    assert scaled.passed
    assert radius(SPEC, c * tight.P, c * tight.varsigma1, c * tight.delta1) == pytest.approx(tight.radius)


def test_tightest_radius_beats_any_feasible_point_and_the_printed_one(tight):
    feasible = design_delay(K, SPEC, tightest=False)
    assert feasible.certified and tight.radius <= feasible.radius
    # the printed P, ς1, δ1 are feasible with some δ2 (below), so their radius bounds the optimum
    assert tight.radius <= radius(SPEC, P_THESIS, 1.7269e3, 3.4201e3)
    assert tight.radius == pytest.approx(0.01528, rel=5e-3)  # derived by bisection in test_pinned.py


def test_printed_tuple_violates_4_12_with_delta2_9_but_not_with_delta2_free():
    assert not check_given(K, SPEC, P_THESIS, 1.7269e3, 3.4201e3, 9.0)["satisfies_4_12"]
    free = check_given(K, SPEC, P_THESIS, 1.7269e3, 3.4201e3, None)
    assert free["satisfies_4_12"] and free["delta2"] > 9.0


def test_a_perturbed_solution_fails_verification(tight):
    bad = verify_delay(K, tight.P, tight.Q, tight.Z1, tight.Z2, tight.N, tight.delta1, tight.delta2,
                       0.01 * tight.varsigma1, SPEC)
    assert not bad.passed and not bad.checks[0].passed


def test_lmi_delay_margin_brackets_feasibility():
    h = max_delay_bound(K, 0.2, 0.1, 0.2)
    assert 0.25 < h < 0.364  # feasible at Example 4.1's h, below the exact constant-delay margin
    assert design_delay(K, DelaySpec(0.2, 0.1, 0.98 * h, 0.2), tightest=False).certified
    with pytest.raises((InfeasibleDesign, SolverFailure)):
        design_delay(K, DelaySpec(0.2, 0.1, 1.05 * h, 0.2), tightest=False, fallback=False)


@pytest.mark.parametrize("kwargs, match", [
    ({"xi": 0.3}, "0 < ξ < α"), ({"b": 1.0}, "b < 1"), ({"h": 0.0}, "`h`"), ({"rho": -1.0}, "`rho`"),
])
def test_bad_delay_specs_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DelaySpec(**({"alpha": 0.2, "xi": 0.1, "h": 0.25, "b": 0.2} | kwargs))
