import control
import numpy as np
import pytest
from scipy import signal

from cortege.design import gain_from_pair
from cortege.analysis.string_stability import acceleration_gain, effective_gain, peak_gain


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


# --------------------------------------------------------------------------- group delay, arrival, horizon
import math
import tomllib
from pathlib import Path
from types import SimpleNamespace

from cortege.model import B
from cortege.analysis.string_stability import disturbance_arrival, group_delay

ROOT = Path(__file__).parents[1]


@pytest.mark.parametrize("k1, k2", [(-1.0, -3.0), (-1.6724, -0.7615), (-2.506284, -17.020617), (-0.0007, -0.042)])
def test_group_delay_matches_scipy_and_python_control(k1, k2):
    """τ_g = −d arg G(jω)/dω of G(s) = (kd s + kp)/(s² + kd s + kp), kp = −k1, kd = −k2."""
    K = gain_from_pair(k1, k2)
    kp, kd = -k1, -k2
    w = peak_gain(K).frequency * np.array([0.1, 0.5, 1.0, 2.0, 10.0])
    tau = group_delay(K, w)
    # scipy.signal.group_delay on the Tustin discretisation: H_d(e^{jΩ}) = G(j·2fs·tan(Ω/2)), so
    # at Ω = 2 atan(ω/2fs) the continuous delay is the discrete one [samples] times dΩ/dω
    fs = float(w.max())  # any fs: the warping is accounted for
    bz, az = signal.bilinear([kd, kp], [1.0, kd, kp], fs)
    _, gd = signal.group_delay((bz, az), w=2 * np.arctan(w / (2 * fs)))
    np.testing.assert_allclose(tau, gd / fs / (1 + (w / (2 * fs)) ** 2), rtol=1e-6)
    # python-control: a central difference of the unwrapped phase of the state-space link
    sys = control.ss(np.array([[0, 1], [k1, k2]]), np.array([[0], [-1]]), np.array([[k1, k2]]), 0)
    h = 1e-5 * w
    ph = [np.unwrap(control.frequency_response(sys, np.array([wi - hi, wi + hi])).phase.ravel()) for wi, hi in zip(w, h)]
    np.testing.assert_allclose(tau, [-(p[1] - p[0]) / (2 * hi) for p, hi in zip(ph, h)], rtol=1e-5)
    # the closed form of the docstring
    np.testing.assert_allclose(tau, kd * (kp + w**2) / ((kp - w**2) ** 2 + kd**2 * w**2) - kd * kp / (kp**2 + kd**2 * w**2),
                               rtol=1e-10)


def test_group_delay_of_a_robust_layer_gain_is_the_same_along_any_direction():
    K = gain_from_pair(-0.5, -1.0)
    K_eff = K - 5.0 * np.hstack((0.2 * np.eye(2), 0.8 * np.eye(2)))
    w = np.array([0.3, 1.0])
    np.testing.assert_allclose(group_delay(K_eff, w, (1.0, 0.0)), group_delay(K_eff, w, (1.0, 2.0)), rtol=1e-12)
    np.testing.assert_allclose(group_delay(K_eff, w), group_delay(gain_from_pair(-1.5, -5.0), w), rtol=1e-12)


def _chain_settling(k1, k2, omega, links, t_end, tol=0.01):
    """Independent linear chain (scipy.signal.lsim): last time the output of link N is off its
    steady sinusoid by more than tol × its amplitude, for the input sin(ωt) from t = 0."""
    N = links
    Ac = np.zeros((2 * N, 2 * N))
    Bc = np.zeros((2 * N, 1))
    for i in range(N):  # link i: ë_i = u_i − u_{i−1}, u_i = k1 e_i + k2 ė_i, u_{−1} = input
        Ac[2 * i, 2 * i + 1] = 1.0
        Ac[2 * i + 1, 2 * i:2 * i + 2] = [k1, k2]
        if i == 0:
            Bc[1, 0] = -1.0
        else:
            Ac[2 * i + 1, 2 * i - 2:2 * i] = [-k1, -k2]
    Cc = np.zeros((1, 2 * N))
    Cc[0, -2:] = [k1, k2]
    t = np.arange(0.0, t_end, 2 * math.pi / omega / 400)
    _, y, _ = signal.lsim((Ac, Bc, Cc, 0.0), np.sin(omega * t), t)
    g = (-k2 * 1j * omega - k1) / (-(omega**2) - k2 * 1j * omega - k1)
    err = np.abs(y - np.imag(g**N * np.exp(1j * omega * t))) / abs(g) ** N
    bad = np.flatnonzero(err > tol)
    assert bad.size and bad[-1] < t.size - 1
    return t[bad[-1]]


@pytest.mark.parametrize("k1, k2, omega, links", [(-1.0, -3.0, None, 9), (-1.0, -3.0, None, 29),
                                                   (-1.6724, -0.7615, None, 10), (-1.0, -3.0, 2.0, 20)])
def test_arrival_bound_covers_the_settling_of_an_independent_linear_chain(k1, k2, omega, links):
    K = gain_from_pair(k1, k2)
    omega = omega or peak_gain(K).frequency
    arr = disturbance_arrival(K, omega, np.array([links]))
    settled = float(arr.settled[0])
    measured = _chain_settling(k1, k2, omega, links, 1.5 * settled)
    assert arr.front[0] == pytest.approx(links * arr.group_delay)
    assert measured <= settled <= 3.0 * measured  # conservative, but not by much


def _amplification(string_stability: dict, k1: float = -1.0, k2: float = -3.0) -> dict:
    """The [string_stability] experiment for a homogeneous chain of bare gains K = [k1 I, k2 I]
    (ρ = 0, so K_eff = K) in column-50's setting (ramp at 0.5 m/s, 1 m spacing)."""
    from cortege.runs.platoon import simulated_amplification
    from cortege.scenario import parse_scenario

    data = tomllib.loads((ROOT / "src" / "cortege" / "scenarios" / "column-50.toml").read_text())
    data["string_stability"] = string_stability
    K = gain_from_pair(k1, k2)
    cert = SimpleNamespace(K=K, P=np.eye(4))
    return simulated_amplification(parse_scenario(data), cert, cert, peak_gain(K), 0.0, 1.0)


def test_horizon_is_extended_until_the_far_robot_is_reached():
    # K = [−I, −3I]: peak 1.078 at 0.611 rad/s, τ_g = 0.41 s per link.  The base horizon of two
    # periods (20.75 s) opens its window at 10.4 s, before the front even reaches robot 30 (11.9 s).
    sim = _amplification({"robots": [10, 30], "amplitude": 0.01, "periods": 2.0, "dt": 0.05})
    far = sim["amplification"][-1]
    assert far["n"] == 30 and far["front_arrival_s"] > sim["base_horizon_s"] / 2
    assert sim["t_final"] > sim["base_horizon_s"] and not sim["horizon_capped"]
    assert sim["measurement_window_s"][0] >= far["arrival_time_s"]
    for row in sim["amplification"]:
        assert row["reached"] and row["reason"] is None and not row["diverged"]
        # the linear chain: simulated within 1 % of |G(jω)|^(n−2)
        assert row["simulated_amplification"] == pytest.approx(row["linear_prediction"], rel=0.01)
    assert sim["linear_regime_until_robot"] == sim["reached_until_robot"] == 30


def test_robots_beyond_the_capped_horizon_are_not_reached_rather_than_tiny():
    # Above the peak (ω = 2 rad/s, |G| = 0.907) the start-up transient's content near the peak
    # outgrows the disturbance along the chain: robot 120 settles only after ≈ 137 s, past the
    # window of the capped horizon (20 × 6.32 s).
    sim = _amplification({"robots": [10, 120], "amplitude": 1e-6, "periods": 2.0, "dt": 0.02, "frequency": 2.0})
    assert sim["horizon_capped"] and sim["t_final"] == pytest.approx(sim["horizon_cap_s"])
    assert sim["horizon_cap_s"] == pytest.approx(20 * sim["base_horizon_s"])
    near, far = sim["amplification"]
    assert near["reached"] and near["simulated_amplification"] == pytest.approx(near["linear_prediction"], rel=0.01)
    assert not far["reached"] and far["simulated_amplification"] is None and not far["diverged"]
    assert far["arrival_time_s"] > sim["t_final"] / 2
    assert far["reason"].startswith("not reached: the disturbance arrives at robot 120 at t ≈")
    assert far["linear_prediction"] == pytest.approx(sim["gain_at_frequency"] ** 118)
    assert 10 <= sim["reached_until_robot"] < 120 and sim["linear_regime_until_robot"] <= sim["reached_until_robot"]
    assert len(sim["per_robot_amplitude"]) == 120


def test_a_diverging_long_chain_still_measures_the_near_robots():
    # Example 3.2's gain: peak 2.02, so 60 robots run long enough diverge; the chain is cut at 6.
    sim = _amplification({"robots": [6, 60], "amplitude": 0.01, "periods": 2.0, "dt": 0.02}, -1.6724, -0.7615)
    assert sim["diverged"] and "diverged" in sim["message"] and sim["robots_simulated"] == 6
    near, far = sim["amplification"]
    assert near["reached"] and near["simulated_amplification"] == pytest.approx(near["linear_prediction"], rel=0.02)
    assert far["diverged"] and not far["reached"] and far["simulated_amplification"] is None
    assert far["reason"].startswith("diverged: the chain of 60 robots diverged at t =")
