"""Certificates several test modules of tests/design check, solved once per session."""

import pytest

from cortege.design import gain_from_pair
from cortege.design.delay import DelaySpec, design_delay


@pytest.fixture(scope="session")
def example_4_1_tight():
    """Theorem 4.1's tightest certificate for Example 4.1: K = (−4, −3), α = 0.2, ξ = 0.1, h = 0.25,
    b = 0.2, ρ = 0.00125 (the leader's acceleration on the circle)."""
    return design_delay(gain_from_pair(-4.0, -3.0), DelaySpec(0.2, 0.1, 0.25, 0.2, 0.00125))
