"""The string-stable LMI design (cortege.design.string): headway/cacc synthesis, the proofs of
infeasibility, the numpy re-verification, and independent checks of what it certifies."""

import dataclasses

import numpy as np
import pytest
from scipy.linalg import expm

from cortege.design import (
    StringDesignCertificate,
    certify_string_gain,
    design_string,
    verify_string,
)
from cortege.design import _lmi
from cortege.design.string import CONSTANT_SPACING_MESSAGE, STRING_TOLERANCE
from cortege.design.tracking import TrackingSpec
from cortege.errors import InfeasibleDesign
from cortege.model import A, B
from cortege.spacing import SpacingPolicy

from . import theorems

I2, Z2 = np.eye(2), np.zeros((2, 2))
HEADWAY = SpacingPolicy("headway", headway=1.0)
CACC = SpacingPolicy("cacc", headway=0.5)
OMEGA = np.concatenate(([0.0], np.logspace(-5, 4, 40001)))  # dense grid [rad/s]


# --------------------------------------------------------------------------- independent models
def sigma_max(Acl, Bw, C, omega=OMEGA):
    n = Acl.shape[0]
    M = 1j * omega[:, None, None] * np.eye(n) - Acl
    T = C @ np.linalg.solve(M, np.broadcast_to(Bw, (omega.size,) + Bw.shape).astype(complex))
    return np.linalg.svd(T, compute_uv=False)[:, 0], T


def inv_sqrt(P):
    w, V = np.linalg.eigh(P)
    return V @ np.diag(w**-0.5) @ V.T


def chain_l2_norms(Acl, Bw, C, n_followers=25, t_end=80.0, dt=0.01):
    """‖uᵢ‖_L2 along a cascade of identical followers (exact discretisation, linear coupling
    wᵢ = uᵢ₋₁), the first one driven by a 2 s acceleration pulse of the predecessor."""
    n = Acl.shape[0]
    N = n * n_followers
    Abig = np.zeros((N, N))
    for i in range(n_followers):
        Abig[i * n:(i + 1) * n, i * n:(i + 1) * n] = Acl
        if i:
            Abig[i * n:(i + 1) * n, (i - 1) * n:i * n] = Bw @ C
    Bbig = np.zeros((N, 2))
    Bbig[:n] = Bw
    aug = expm(np.block([[Abig, Bbig], [np.zeros((2, N + 2))]]) * dt)
    Ad, Bd = aug[:N, :N], aug[:N, N:]
    steps = int(t_end / dt)
    x = np.zeros(N)
    energy = np.zeros(n_followers + 1)
    for k in range(steps):
        w = np.array([1.0, 0.5]) if k * dt < 2.0 else np.zeros(2)
        energy[0] += dt * w @ w
        u = np.array([C @ x[i * n:(i + 1) * n] for i in range(n_followers)])
        energy[1:] += dt * np.sum(u**2, axis=1)
        x = Ad @ x + Bd @ w
    return np.sqrt(energy)


# --------------------------------------------------------------------------- headway synthesis
@pytest.fixture(scope="module")
def headway_cert():
    return design_string(HEADWAY, 0.1)


def test_headway_synthesis_is_certified_and_really_string_stable(headway_cert):
    cert = headway_cert
    assert isinstance(cert, StringDesignCertificate)
    assert cert.status == "optimal" and cert.certified, cert.report_lines()
    assert cert.gamma == 1.0 and cert.alpha == 0.1 and cert.policy == HEADWAY
    Acl, Bw, C = theorems.headway_loop(1.0, cert.K)
    gains, _ = sigma_max(Acl, Bw, C)
    assert gains.max() <= 1.0 + 1e-9, (gains.max(), OMEGA[gains.argmax()])
    assert abs(gains[0] - 1.0) < 1e-9  # T(0) = I: the peak sits at DC, no margin below 1 exists
    eig = np.linalg.eigvals(Acl)
    assert eig.real.max() <= -cert.alpha / 2, eig  # V̇ ≤ −αV ⇒ every mode decays at ≥ α/2


def test_headway_design_agrees_with_the_frequency_domain_certifier(headway_cert):
    spacing = pytest.importorskip("cortege.analysis.spacing")
    freq = spacing.certify_string(HEADWAY, headway_cert.K)
    assert freq.string_stable and freq.peak_gain <= 1 + 1e-9, freq.report_lines()


def test_headway_chain_does_not_amplify_and_the_thesis_chain_does(headway_cert):
    norms = chain_l2_norms(*theorems.headway_loop(1.0, headway_cert.K))
    ratios = norms[1:] / norms[:-1]
    assert ratios.max() <= 1.0 + 1e-3, ratios  # discretisation slack only
    # the same K at constant spacing (h = 0) amplifies along the chain (Seiler, Pant & Hedrick)
    growth = chain_l2_norms(*theorems.headway_loop(0.0, headway_cert.K))
    assert growth[-1] > growth[1] * 1.05, growth


@pytest.mark.parametrize("h, alpha", [(0.3, 0.5), (0.5, 0.1), (1.0, 1.5), (2.0, 0.05)])
def test_headway_synthesis_over_headways(h, alpha):
    policy = SpacingPolicy("headway", headway=h)
    cert = design_string(policy, alpha)
    assert cert.certified, cert.report_lines()
    Acl, Bw, C = theorems.headway_loop(h, cert.K)
    assert sigma_max(Acl, Bw, C)[0].max() <= 1 + 1e-9
    assert np.linalg.eigvals(Acl).real.max() <= -alpha / 2


def test_the_bounded_real_lemma_vanishes_on_the_steady_state_direction_for_every_storage():
    """The lemma behind the design: vᵀM(Q, Y)v = 0 for v = (−Bζ, ζ, ζ), whatever Q and Y;
    M ⪯ 0 therefore needs Mv = 0, i.e. Q₂₂ = hI and YB = −I (h = 0: Q₂₂ = 0, impossible)."""
    rng = np.random.default_rng(12)
    h = 0.7
    Bh = np.vstack((h * I2, I2))
    V = np.vstack((-B, I2, I2))
    for _ in range(20):
        X = rng.normal(size=(4, 4))
        Q = X @ X.T + 0.1 * np.eye(4)
        Y = rng.normal(size=(2, 4))
        AQ = A @ Q + Bh @ Y
        M = np.block([[AQ + AQ.T, -B, Y.T], [-B.T, -I2, Z2], [Y, Z2, -I2]])
        assert np.abs(V.T @ M @ V).max() < 1e-12
        Q[2:, 2:] = h * I2
        Y[:, 2:] = -I2
        AQ = A @ Q + Bh @ Y
        M = np.block([[AQ + AQ.T, -B, Y.T], [-B.T, -I2, Z2], [Y, Z2, -I2]])
        assert np.abs(M @ V).max() < 1e-12


# --------------------------------------------------------------------------- constant spacing
def test_constant_spacing_is_refused_without_calling_the_solver(monkeypatch):
    def no_solver(*args, **kwargs):
        raise AssertionError("the solver was called")

    monkeypatch.setattr(_lmi.LMIProblem, "solve", no_solver)
    with pytest.raises(InfeasibleDesign) as err:
        design_string(SpacingPolicy(), 0.1)
    assert str(err.value) == CONSTANT_SPACING_MESSAGE
    assert "\n" not in str(err.value)
    cert = certify_string_gain(SpacingPolicy(), [-4.0, -3.0], 0.1)
    assert not cert.certified and cert.status == "infeasible" and cert.reason == CONSTANT_SPACING_MESSAGE


def test_constant_spacing_gains_always_peak_above_one(thesis_K):
    rng = np.random.default_rng(3)
    for K in [thesis_K] + [np.hstack((-a * I2, -b * I2)) for a, b in rng.uniform(0.05, 20.0, size=(20, 2))]:
        Acl, Bw, C = theorems.headway_loop(0.0, K)
        assert sigma_max(Acl, Bw, C, np.logspace(-4, 3, 4001))[0].max() > 1.0
        assert not verify_string(SpacingPolicy(), K, np.eye(4), TrackingSpec(1e-3)).passed


# --------------------------------------------------------------------------- the numpy re-verification
@pytest.mark.parametrize("scale", [0.999, 1.001, 0.5, 2.0])
def test_a_rescaled_storage_is_refused_by_the_numpy_verification(headway_cert, scale):
    cert = headway_cert
    assert verify_string(HEADWAY, cert.K, cert.P, cert.spec).passed
    bad = verify_string(HEADWAY, cert.K, scale * cert.P, cert.spec)
    failed = {c.name for c in bad.checks if not c.passed}
    assert "BRL γ = 1" in failed, bad.to_dict()
    # the rescaled P still proves the decay rate: only the string-gain inequality catches it
    assert "decay rate" not in failed
    planted = dataclasses.replace(cert, P=scale * cert.P, verification=bad)
    assert not planted.certified and planted.guarantees() == {}


def test_a_perturbed_storage_makes_the_brl_indefinite_and_is_refused(headway_cert):
    cert = headway_cert
    P = cert.P.copy()
    P[0, 2] += 1e-3
    P[2, 0] += 1e-3
    Acl, _, K = theorems.headway_loop(1.0, cert.K)
    Mp = np.block([[Acl.T @ P + P @ Acl + K.T @ K, P @ np.vstack((Z2, -I2))], [np.vstack((Z2, -I2)).T @ P, -I2]])
    assert np.linalg.eigvalsh(Mp).max() > 0  # indefinite: no longer a BRL certificate
    assert not verify_string(HEADWAY, cert.K, P, cert.spec).passed


def test_certifying_a_given_headway_gain():
    # kp = 1, kd = 2: h_min = √6 − 2 ≈ 0.449 < 1 — certified; kd = 0.3: h_min ≈ 1.146 > 1 — not.
    good = certify_string_gain(HEADWAY, [-1.0, -2.0], 0.1)
    assert good.certified and good.origin == "given", good.report_lines()
    bad = certify_string_gain(HEADWAY, [-1.0, -0.3], 0.1)
    assert not bad.certified and bad.status == "infeasible"
    Acl, Bw, C = theorems.headway_loop(1.0, bad.K)
    assert sigma_max(Acl, Bw, C)[0].max() > 1.0  # and indeed it amplifies
    unstable = certify_string_gain(HEADWAY, [1.0, -2.0], 0.1)
    assert not unstable.certified and "not Hurwitz" in unstable.reason


def test_the_synthesised_gain_is_certified_again_as_a_given_gain(headway_cert):
    again = certify_string_gain(HEADWAY, headway_cert.K, 0.1)
    assert again.certified


# --------------------------------------------------------------------------- Theorem 2.2's input bound
def test_headway_input_bound_variant():
    eta, mu1, mu2 = 1.0, 0.5, 0.3
    cert = design_string(HEADWAY, 0.1, eta=eta, mu1=mu1, mu2=mu2)
    assert cert.certified and cert.theorem == "2.2", cert.report_lines()
    assert np.linalg.norm(cert.K @ inv_sqrt(cert.P), 2) <= eta
    corners = np.array([[s1 * mu1, s2 * mu1, s3 * mu2, s4 * mu2]
                        for s1 in (-1, 1) for s2 in (-1, 1) for s3 in (-1, 1) for s4 in (-1, 1)])
    assert np.all(cert.admits_initial_error(corners))
    Acl, Bw, C = theorems.headway_loop(1.0, cert.K)
    assert sigma_max(Acl, Bw, C)[0].max() <= 1 + 1e-9
    # the bound along the unforced transients from every corner (uᵢ₋₁ ≡ 0)
    step = expm(Acl * 0.05)
    x = corners.T.copy()
    peak = 0.0
    for _ in range(2000):
        peak = max(peak, np.linalg.norm(C @ x, axis=0).max())
        x = step @ x
    assert peak < eta
    assert cert.guarantees()["input_bound"] == eta


def test_headway_input_bound_needs_eta_at_least_two_mu2_over_h(monkeypatch):
    monkeypatch.setattr(_lmi.LMIProblem, "solve", lambda *a, **k: (_ for _ in ()).throw(AssertionError("solved")))
    with pytest.raises(InfeasibleDesign, match="2μ₂/h"):
        design_string(HEADWAY, 0.1, eta=0.5, mu1=0.5, mu2=0.3)
    with pytest.raises(InfeasibleDesign, match="below 2/h"):
        design_string(HEADWAY, 2.0)


# --------------------------------------------------------------------------- cacc
def test_cacc_without_delay_is_certified_by_the_closed_form():
    cert = design_string(CACC, 0.1)
    assert cert.certified and "closed form" in cert.string_basis, cert.report_lines()
    assert cert.P.shape == (6, 6)
    Acl, Bw, C = theorems.cacc_loop(0.5, cert.K)
    gains, T = sigma_max(Acl, Bw, C)
    expected = 1.0 / (1.0 + 1j * 0.5 * OMEGA)
    assert np.abs(T - expected[:, None, None] * I2).max() < 1e-9  # Γ = 1/(hs + 1)·I for this K
    assert gains.max() <= 1 + 1e-12
    assert np.linalg.eigvals(Acl).real.max() <= -0.05


def test_cacc_input_bound_variant_bounds_the_applied_acceleration():
    eta = 1.0
    cert = design_string(CACC, 0.1, eta=eta, mu1=0.5, mu2=0.3)
    assert cert.certified, cert.report_lines()
    C = np.hstack((Z2, Z2, I2))
    assert np.linalg.norm(C @ inv_sqrt(cert.P), 2) <= eta


def test_cacc_with_delay_is_certified_only_by_the_frequency_grid():
    spacing = pytest.importorskip("cortege.analysis.spacing")
    short = design_string(SpacingPolicy("cacc", headway=0.5, comm_delay=0.1), 0.1)
    assert "not an LMI" in short.string_basis and short.frequency is not None
    assert isinstance(short.frequency, spacing.StringCertificate)
    assert short.certified == short.frequency.string_stable
    long = design_string(SpacingPolicy("cacc", headway=0.5, comm_delay=0.5), 0.1)
    assert long.verification.passed and not long.certified  # decay certified, string stability not
    assert long.frequency.peak_gain > 1 and "θ = 0.5" in long.reason


def test_leader_predecessor_is_not_synthesised():
    with pytest.raises(ValueError, match="certify_string"):
        design_string(SpacingPolicy("leader-predecessor", c1=0.5), 0.1)


def test_to_dict_and_summary(headway_cert):
    d = headway_cert.to_dict()
    for key in ("policy", "K", "P", "gamma", "string_stable", "status", "certified", "verification", "guarantees"):
        assert key in d
    assert d["certified"] and d["string_stable"] and d["guarantees"]["string_gain_bound"] == 1 + STRING_TOLERANCE
    assert "CERTIFIED" in headway_cert.summary_line()


@pytest.mark.parametrize("policy", [SpacingPolicy(), HEADWAY, CACC, SpacingPolicy("cacc", headway=0.5, comm_delay=0.2)])
def test_the_loop_models_agree_with_the_closed_forms_of_the_spacing_conventions(policy):
    """follower_loop's state space (used by the verification) against the certifier's per-axis
    closed forms, e.g. Γ = (k_p + k_d s + s²e^{−θs})/((hs + 1)(s² + k_d s + k_p)) for cacc."""
    spacing = pytest.importorskip("cortege.analysis.spacing")
    from cortege.design import follower_loop

    s = 1j * np.logspace(-3, 3, 301)
    K = [-1.3, -0.8]
    T = follower_loop(policy, K).transfer(s)
    expected = spacing.scalar_transfer(policy, K, s)[:, None, None] * I2
    assert np.abs(T - expected).max() < 1e-10
