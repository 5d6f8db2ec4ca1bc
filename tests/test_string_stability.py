import control
import numpy as np
import pytest
from scipy import signal

from cortege.design import gain_from_pair
from cortege.string_stability import acceleration_gain, effective_gain, peak_gain


@pytest.mark.parametrize("k1, k2", [(-0.0007, -0.042), (-1.6724, -0.7615), (-1.0, -3.0)])
def test_peak_gain_matches_an_independent_frequency_response(k1, k2):
    """Per axis the transfer a_pred → a_follower is (−k1 − k2 s)/(s² − k2 s − k1)."""
    K = gain_from_pair(k1, k2)
    pk = peak_gain(K)
    w = np.logspace(-5, 3, 200_000)
    _, h = signal.freqresp(signal.TransferFunction([-k2, -k1], [1.0, -k2, -k1]), w)
    assert pk.peak == pytest.approx(np.abs(h).max(), rel=1e-6)
    sys = control.ss(np.array([[0, 1], [k1, k2]]), np.array([[0], [-1]]), np.array([[k1, k2]]), 0)
    mag = control.frequency_response(sys, np.array([pk.frequency])).magnitude.ravel()[0]
    assert mag == pytest.approx(pk.peak, rel=1e-9)
    # predecessor following at constant spacing is never string stable for double integrators
    assert pk.peak > 1.0 and not pk.string_stable


def test_dc_gain_is_one_and_robust_layer_changes_the_gain():
    K = gain_from_pair(-0.5, -1.0)
    assert acceleration_gain(K, np.array(0.0)) == pytest.approx(1.0)
    BtP = np.hstack((0.2 * np.eye(2), 0.8 * np.eye(2)))
    K_eff = effective_gain(K, BtP, rho=0.5, layer=0.1)
    np.testing.assert_allclose(K_eff, K - 5.0 * BtP)
    assert peak_gain(K_eff).peak != pytest.approx(peak_gain(K).peak)
