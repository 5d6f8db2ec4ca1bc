"""The exact constant-delay margin against computations that share no code with it, and the
closed form its module docstring states."""

import math

import numpy as np
import pytest

import cortege.analysis.delay_margin as dm
from cortege.analysis.delay_margin import exact_constant_delay_margin
from cortege.design import gain_from_pair

GAINS = [(-4.0, -3.0), (-0.0007, -0.0469), (-1.6724, -0.7615), (-10.0, -0.5)]
K2 = np.array([[-4.0, 0.5, -3.0, 0.2], [0.1, -2.0, 0.3, -2.5]])  # couples the axes


def _rhp_zeros(f, radius: float, n: int = 400_001) -> int:
    """Zeros of the entire function f (vectorised over s) inside the right half-disc of this radius.

    The argument principle on the contour: the imaginary axis, then the right semicircle.
    """
    y = np.linspace(radius, -radius, n)
    phi = np.linspace(-np.pi / 2, np.pi / 2, n)
    s = np.concatenate((1j * y, radius * np.exp(1j * phi[1:])))
    values = f(s)
    return int(round(np.sum(np.diff(np.unwrap(np.angle(values)))) / (2 * np.pi)))


def _axis(k1, k2, tau):
    return lambda s: s * s - (k1 + k2 * s) * np.exp(-s * tau)


def _det(K, tau):
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    B = np.vstack((np.zeros((2, 2)), np.eye(2)))
    return lambda s: np.linalg.det(s[:, None, None] * np.eye(4) - A - (B @ K) * np.exp(-s * tau)[:, None, None])


@pytest.mark.parametrize("k1, k2", GAINS)
def test_each_crossing_is_listed_once_and_the_margin_solves_the_per_axis_equation(k1, k2):
    m = exact_constant_delay_margin(gain_from_pair(k1, k2))
    assert len(m.crossings) == 1  # x and y cross together: one crossing, not one per axis
    # |jω|² = |k₁ + jk₂ω|²: ω⁴ − k₂²ω² − k₁² = 0, its one positive root
    roots = np.roots([1.0, 0.0, -k2**2, 0.0, -k1**2])
    w = max(r.real for r in roots if abs(r.imag) < 1e-12 and r.real > 0)
    phase = np.mod(-np.angle(-w**2 / (k1 + 1j * k2 * w)), 2 * np.pi)  # e^{−jωτ} = −ω²/(k₁ + jk₂ω)
    assert m.frequency == pytest.approx(w, rel=1e-9)
    assert m.tau == pytest.approx(phase / w, rel=1e-9)
    assert m.tau == pytest.approx(math.atan2(-k2 * w, -k1) / w, rel=1e-12)  # the docstring's form


def test_the_docstring_states_the_formula_the_code_computes():
    assert "atan2(−k₂ω, −k₁)/ω" in dm.__doc__
    assert "π − atan2" not in dm.__doc__


def test_crossings_of_a_coupled_gain_are_distinct():
    m = exact_constant_delay_margin(K2)
    c = np.array(m.crossings)
    assert len(c) >= 1 and m.tau == c[:, 1].min()
    for i in range(len(c)):
        for j in range(i):
            assert not np.allclose(c[i], c[j], rtol=1e-6)


@pytest.mark.parametrize("k1, k2", [(-4.0, -3.0), (-1.6724, -0.7615)])
def test_roots_enter_the_right_half_plane_exactly_at_the_margin(k1, k2):
    tau = exact_constant_delay_margin(gain_from_pair(k1, k2)).tau
    # in Re s ≥ 0, |s|² ≤ |k₁| + |k₂||s| at a root: every right-half-plane root is inside this radius
    radius = 2 * (abs(k2) + math.sqrt(k2**2 + 4 * abs(k1))) / 2 + 1
    assert _rhp_zeros(_axis(k1, k2, 0.99 * tau), radius) == 0
    assert _rhp_zeros(_axis(k1, k2, 1.01 * tau), radius) == 2  # one conjugate pair has crossed


@pytest.mark.slow
def test_roots_of_a_coupled_gain_enter_the_right_half_plane_at_the_margin():
    tau = exact_constant_delay_margin(K2).tau
    # in Re s ≥ 0, ‖(sI − A)⁻¹BK e^{−sτ}‖ ≤ ‖K‖(1/|s| + 1/|s|²) < 1 beyond this radius: no roots there
    radius = 2 * np.linalg.norm(K2, 2) + 1
    assert _rhp_zeros(_det(K2, 0.99 * tau), radius) == 0
    assert _rhp_zeros(_det(K2, 1.01 * tau), radius) >= 2
