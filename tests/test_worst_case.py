"""Worst-case soundness of the run-time bounds: a disturbance built to drive the error to the
bound, the bound shown to hold AND to be approached within a stated factor (issue 16).

A test that only checks ``V ≤ W`` on a benign run passes for a bound several times too loose,
and for one cut by 10 %; these runs are the worst the theorem's hypotheses allow, so both
fail here.  The tight cases use a closed-form certificate that makes the Lyapunov inequality
an equality: for ``K = [k₁I, k₂I]`` with ``−k₁ > k₂²/4`` (complex closed-loop poles) and

    P = [[−k₁, −k₂/2], [−k₂/2, 1]] ⊗ I₂,        (A + BK)ᵀP + P(A + BK) = k₂ P   exactly

(the per-axis closed loop is a rotation in the P-metric, decaying at −k₂/2), so with
α = 0.99·(−k₂) Theorem 2.1's (2.9) holds with 1 % slack and no more.  Every route of
:func:`cortege.analysis.comparison.lyapunov_comparison` then loses only what its own
inequality gives away: the layer's residual and route 3 are reached to closed-form factors
(0.99 and 0.885); under noise (the worst sign pattern) and delay (the resonant disturbance at
τ ≡ h) no run can reach the bound, and the factor each is approached within is stated and
asserted (2.5× and 20×, measured 2.06× and 11×).  The last tests pin in closed form what no
single run can approach: the noisy layer's routes 2–3 and the position factor.
"""

import math

import numpy as np
import pytest

from cortege.analysis.comparison import error_from_level, lyapunov_comparison, noise_terms
from cortege.analysis.checks import tracking_checks
from cortege.design import TrackingSpec, gain_from_pair, verify_tracking
from cortege.design.platoon import design_platoon
from cortege.design.tracking import TrackingCertificate
from cortege.model import A, B, state_from_planar
from cortege.runs.delayed import run_delayed
from cortege.runs.protocol import run_dataset
from cortege.runs.tracking import run_scenario
from cortege.scenario import parse_scenario
from cortege.signals.formation import ConstantOffsets
from cortege.signals.noise import UniformNoise
from cortege.signals.references import Custom, Ramp
from cortege.simulator import PlatoonLoop, TrackingLoop, simulate

from .design import theorems

SLACK = 0.99  # α = SLACK·α₀: the certificate's 1 % slack in (2.9)


def exact_certificate(k1: float, k2: float, slack: float = SLACK) -> TrackingCertificate:
    """Theorem 2.1's certificate (K, P, α = slack·(−k₂)) with the closed-form P of the module
    doc, re-verified by cortege's own numpy check (it must pass: the slack is 1 %)."""
    K = gain_from_pair(k1, k2)
    P = np.kron(np.array([[-k1, -k2 / 2], [-k2 / 2, 1.0]]), np.eye(2))
    Acl = A + B @ K
    np.testing.assert_allclose(Acl.T @ P + P @ Acl, k2 * P, atol=1e-14)  # the equality the tests rely on
    spec = TrackingSpec(slack * -k2)
    cert = TrackingCertificate(spec=spec, K=K, P=P, origin="closed form", solver="closed form", status="optimal",
                               solver_status="closed form", solve_time=0.0, verification=verify_tracking(K, P, spec))
    assert cert.certified
    return cert


def lyapunov(e: np.ndarray, P: np.ndarray) -> np.ndarray:
    return np.einsum("...i,ij,...j->...", e, P, e)


def accelerating_leader(a: np.ndarray, v0: np.ndarray) -> Custom:
    """A straight reference with constant acceleration ``a`` along its velocity: a leader starting
    on it applies u¹ = a_r = a, a predecessor acceleration of norm exactly ‖a‖ (Assumption 3.2
    with equality) in a fixed direction."""
    return Custom(position=lambda t: np.asarray(t)[..., None] * v0 + 0.5 * np.asarray(t)[..., None] ** 2 * a,
                  velocity=lambda t: v0 + np.asarray(t)[..., None] * a,
                  acceleration=lambda t: np.broadcast_to(a, np.shape(t) + (2,)).copy(),
                  accel_bound=float(np.linalg.norm(a)))


def two_robot_run(cert, rho: float, layer: float, robust: bool, t_final: float = 30.0, dt: float = 0.02):
    """Leader + one follower (both with ``cert``) behind a leader accelerating at ρ along +x from
    zero error; returns (design, follower's recorded e, leader's recorded ‖u‖)."""
    a, v0 = np.array([rho, 0.0]), np.array([0.5, 0.0])
    offsets = ConstantOffsets([[-1.0, 0.0]])
    t = np.arange(int(round(t_final / 0.1)) + 1) * 0.1
    design = design_platoon(cert, [cert], reference_acceleration=rho, initial_errors=np.zeros((2, 4)),
                            offsets=offsets, time=t, layer=layer, rule="certified", robust=robust)
    loop = PlatoonLoop(reference=accelerating_leader(a, v0), offsets=offsets, K=design.K, BtP=design.BtP,
                       rho=design.rho if robust else np.zeros(2), layer=design.layer)
    x0 = np.stack([state_from_planar(np.zeros(2), v0), state_from_planar(np.array([-1.0, 0.0]), v0)])[None]
    traj = simulate(loop, x0, dt=dt, t_final=t_final, record_interval=0.1, engine="numpy")
    np.testing.assert_allclose(traj.time, t, atol=1e-9)
    return design, traj.outputs["e"][:, 0, 1], np.linalg.norm(traj.outputs["u"][:, 0, 0], axis=-1)


# --------------------------------------------------------------------------- the layer's residual ρϑ/2
def test_the_layers_residual_is_attained_at_half_the_layer_width():
    """Inside the layer the robust term leaves V̇ ≤ −αV + 2ρ‖w‖(1 − ‖w‖/ϑ) ≤ −αV + ρϑ/2, equality
    at ‖w‖ = ϑ/2 against the predecessor acceleration s = −ρ w/‖w‖.  With ϑ = ρ(−k₂/2)/(−k₁) the
    follower's equilibrium behind a leader accelerating at ρ is e* = (a/(2k₁), 0): there
    ‖w*‖ = ϑ/2 and s = −ρŵ exactly, and V̇ = 0 gives V* = ρϑ/(2α₀) = ρ²/(4|k₁|), while route 2's
    bound tends to ρϑ/(2α) (:func:`~cortege.analysis.comparison.ultimate_level`).  So V/W → α/α₀
    = 0.99: a residual cut by 10 % (W → 0.9ρϑ/(2α)) is exceeded, one 20 % too loose misses 0.99."""
    k1, k2, rho = -1.0, -0.6, 0.05
    cert = exact_certificate(k1, k2)
    layer = rho * (-k2 / 2) / (-k1)
    design, e, u_lead = two_robot_run(cert, rho, layer, robust=True)
    V, W = lyapunov(e, cert.P), design.levels[1]
    assert np.all(V <= W * (1 + 1e-9)), np.max(V[1:] / W[1:])  # sound along the whole transient
    # the run is the worst case the hypotheses allow: ‖s‖ = ρ and ‖w‖ → ϑ/2
    np.testing.assert_allclose(u_lead, rho, rtol=1e-8)
    w = e @ (B.T @ cert.P).T
    assert np.linalg.norm(w[-1]) == pytest.approx(layer / 2, rel=1e-6)
    assert V[-1] == pytest.approx(rho**2 / (4 * -k1), rel=1e-6)  # V* = ρϑ/(2α₀), derived above
    decay = math.exp(-cert.spec.alpha * 30.0)
    assert W[-1] == pytest.approx(rho * layer / (2 * cert.spec.alpha) * (1 - decay), rel=1e-9)  # route 2 from V₀ = 0
    assert V[-1] / W[-1] == pytest.approx(SLACK, rel=1e-5)  # approached to the certificate's slack


def test_without_the_robust_term_route_3_is_attained_up_to_the_correlation_of_P():
    """robust_term = false leaves only route 3: V̇ ≤ −αV + 2ρ‖BᵀP^{1/2}‖√V, limit
    √W∞ = 2ρ‖BᵀP^{1/2}‖/α = 2ρ/α (p_vv = 1).  Behind a leader accelerating at ρ the follower
    (u = Ke) settles at e* = (a/k₁, 0), V* = ρ²/|k₁|, so V*/W∞ = (α/α₀)²·k₂²/(4|k₁|): the factor
    k₂²/(4|k₁|) = p_vp²/(p_pp p_vv) is what Cauchy–Schwarz loses when e* is not along BᵀP's
    top direction.  Near critical damping (k₂ = −1.9) that is 0.9025, so the bound is approached
    to 0.885; a ρ‖BᵀP^{1/2}‖ term 10 % low is exceeded (0.885/0.81 > 1)."""
    k1, k2, rho = -1.0, -1.9, 0.05
    cert = exact_certificate(k1, k2)
    design, e, u_lead = two_robot_run(cert, rho, 1.0, robust=False, t_final=40.0)  # ϑ unused
    V, W = lyapunov(e, cert.P), design.levels[1]
    assert np.all(V <= W * (1 + 1e-9)), np.max(V[1:] / W[1:])
    half = math.exp(-0.5 * cert.spec.alpha * 40.0)
    assert W[-1] == pytest.approx((2 * rho / cert.spec.alpha * (1 - half)) ** 2, rel=1e-9)  # route 3 from V₀ = 0
    assert V[-1] == pytest.approx(rho**2 / -k1, rel=1e-6)
    assert V[-1] / W[-1] == pytest.approx(SLACK**2 * k2**2 / (4 * -k1), rel=1e-5)


# --------------------------------------------------------------------------- Theorem 2.1's envelope
def _ramp_scenario(extra: dict | None = None, **simulation) -> dict:
    data = {
        "name": "worst-case", "reference": {"kind": "ramp", "velocity": [1.0, 0.0]},
        "robots": [{"x": 0.1, "y": 0.0, "theta": 0.0, "v": 0.9}],  # e₀ = (0.1, 0, −0.1, 0)
        "design": {"theorem": "2.1", "alpha": 0.198, "gain": [-1.0, -0.2]},
        "simulation": {"dt": 0.02, "t_final": 40.0, "record_interval": 0.1, "engine": "numpy", **simulation},
    }
    data.update(extra or {})
    return data


@pytest.mark.slow  # the tracking front door, run_scenario (40 s of a ramp)
def test_theorem_2_1_envelope_is_exact_in_V_and_touched_at_t0_by_the_tracking_checker():
    """With the exact P, V(t) = V₀e^{−α₀t} along every solution, and the checker's envelope
    √(V₀/λ_min(P))·e^{−αt/2} is the level V₀e^{−αt} turned into a norm, so
    V(t) / (λ_min(P)·env(t)²) = e^{−(α₀−α)t} exactly.  e₀ on P's λ_min eigenvector
    ((1, −1) per axis) touches the envelope at t = 0: the row's max ratio is 1.  A decay rate
    α in place of α/2, λ_max for λ_min, or a checker that drops V₀ fails one of the three."""
    cert = exact_certificate(-1.0, -0.2)
    run = run_scenario(parse_scenario(_ramp_scenario(), "test"), certificate=cert)
    row = run.checks.robots[0].envelope
    assert row.status == "holds" and run.verdict.bounds_hold, row.to_dict()
    assert row.comparison.ratio == pytest.approx(1.0, abs=1e-7)  # touched at t = 0, never exceeded
    t = run.dataset["time"].values
    e = np.stack([run.dataset[n].values[:, 0, 0] for n in ("ex", "ey", "evx", "evy")], axis=-1)
    env = cert.error_envelope(e[0], t)
    lam_min = float(np.linalg.eigvalsh(cert.P)[0])
    alpha0 = 0.2
    np.testing.assert_allclose(lyapunov(e, cert.P) / (lam_min * env**2), np.exp(-(alpha0 - cert.spec.alpha) * t),
                               rtol=1e-7)


# --------------------------------------------------------------------------- noise: the worst sign pattern
class SampleSequence:
    """A given noise sequence in the simulator's NoiseStream protocol (one sample per step)."""

    def __init__(self, samples: np.ndarray) -> None:
        self.samples = samples  # (steps + 1, 4): the simulator also reads the sample of the last record

    def block(self, k0: int, m: int) -> np.ndarray:
        return self.samples[k0:k0 + m, None, None, :]


def step_responses(K: np.ndarray, dt: float, n: int) -> np.ndarray:
    """Φ_k (k = 0 … n−1), e(n·dt) = Σ_k Φ_k δ_k for ė = (A+BK)e + BKδ with δ held over each step
    (the exact zero-order-hold discretisation, :func:`tests.design.theorems.zoh_responses`)."""
    return theorems.zoh_responses(K, dt, n)


def worst_sequence(Phi: np.ndarray, c: np.ndarray, noise) -> tuple[np.ndarray, float]:
    """The sequence in the noise's box maximising cᵀe(T) (each sample the vertex with the sign of
    cᵀΦ_k) and that maximum, Σ_k max_δ cᵀΦ_kδ (the L1 norm of the impulse response for c)."""
    g = np.einsum("i,kij->kj", c, Phi)
    mid, half = 0.5 * (noise.low + noise.high), 0.5 * (noise.high - noise.low)
    return mid + np.sign(g) * half, float(np.sum(g @ mid + np.abs(g) @ half))


def test_the_noisy_comparison_bound_holds_under_the_worst_sign_pattern_within_2_5x_in_sqrt_V():
    """Example 2.2's noise box and the thesis's Remark 3.3 gain, with the exact P.  The noise
    sequence that maximises √V(T) = max_{‖z‖=1} zᵀP^{1/2}e(T) takes, at every step, the box vertex
    with the sign of zᵀP^{1/2}Φ_k (computed here from the zero-order-hold responses, over a grid
    of directions z).  The simulator reproduces that worst value (a check of how it applies the
    noise), the tracking checker's comparison envelope holds, and √(V(T)/W(T)) ≥ 0.4: route 2's
    √W∞ = 2·sup‖P^{1/2}BKδ‖/α is within 2.5× of what the noise can do (measured 2.06×: Cauchy–
    Schwarz loses the rotation of e^{(A+BK)s}BKδ away from e).  A noise term dropped or halved
    breaks the bound, one 25 % too loose the factor."""
    k1, k2 = -1.6724, -0.7615
    cert = exact_certificate(k1, k2)
    noise = UniformNoise([0.0, 0.0, 0.0, 0.0], [2e-5, 2e-5, 1e-3, 1e-3])
    dt, T = 0.02, 30.0
    n = int(round(T / dt))
    Phi = step_responses(cert.K, dt, n)
    root = np.kron(np.linalg.cholesky(np.array([[-k1, -k2 / 2], [-k2 / 2, 1.0]])).T, np.eye(2))  # ‖root e‖² = V
    best = None
    for phi in np.linspace(0.0, 2 * np.pi, 721):  # z = (cos φ, sin φ) per axis, both axes alike
        z = np.array([np.cos(phi), np.cos(phi), np.sin(phi), np.sin(phi)]) / math.sqrt(2)
        seq, value = worst_sequence(Phi, root.T @ z, noise)
        if best is None or value > best[1]:
            best = (seq, value)
    seq, sqrt_V_worst = best
    sc = parse_scenario(_ramp_scenario({"robots": [{"x": 0.0, "y": 0.0}],  # on the reference: e(0) = 0
                                        "design": {"theorem": "2.1", "alpha": cert.spec.alpha, "gain": [k1, k2]}},
                                       t_final=T, record_interval=dt), "test")
    loop = TrackingLoop(Ramp(velocity=(1.0, 0.0)), cert.K)
    traj = simulate(loop, sc.initial_states(), dt=dt, t_final=T, record_interval=dt, engine="numpy",
                    noise=SampleSequence(np.vstack([seq, seq[-1:]])))
    e = traj.outputs["e"][:, 0, 0]
    assert math.sqrt(lyapunov(e[-1], cert.P)) == pytest.approx(sqrt_V_worst, rel=1e-6)
    checks = tracking_checks(run_dataset(sc, traj), sc, cert, [], noise=noise)
    row = checks.robots[0].envelope
    assert row.status == "holds", row.to_dict()
    W = lyapunov_comparison(traj.time, 0.0, cert.spec.alpha, cert.P, noise=noise_terms(cert.K, cert.P, noise))
    assert row.comparison.bound_max == pytest.approx(float(error_from_level(W, cert.P)[0].max()), rel=1e-12)
    assert np.all(lyapunov(e, cert.P) <= W * (1 + 1e-9))
    ratio = sqrt_V_worst / math.sqrt(W[-1])
    assert 0.4 <= ratio <= 1.0, ratio


# --------------------------------------------------------------------------- delay: the resonant disturbance at τ ≡ h
def delayed_peak(k1: float, k2: float, tau: float) -> tuple[float, float]:
    """(Ω, ω|G(jω)| at Ω): the frequency at which a sinusoidal predecessor acceleration of unit
    amplitude gives the largest velocity error, G(s) = −1/(s² − e^{−sτ}(k₁ + k₂s)) the per-axis
    transfer s → e_p of ė = Ae + BKe(t − τ) − Bs (the characteristic equation of
    :mod:`cortege.analysis.delay_margin`), on a grid of step 1e-4 rad/s."""
    w = np.arange(0.5, 10.0, 1e-4)
    s = 1j * w
    gain = w * np.abs(-1.0 / (s**2 - np.exp(-s * tau) * (k1 + k2 * s)))
    i = int(np.argmax(gain))
    return float(w[i]), float(gain[i])


@pytest.mark.slow
def test_theorem_4_1_radius_holds_against_the_resonant_disturbance_at_the_largest_delay_within_20x():
    """Example 4.1's gain and rates with a constant delay τ ≡ h = 0.25 (allowed by every b; the
    resonant peak of the delayed loop grows with τ, so h is the worst constant delay) and a
    leader whose y-acceleration is a sinusoid of amplitude ρ at the peak frequency Ω of
    ω|G(jω)| (its x-motion, 1 m/s with ‖a‖ ≤ 10⁻³, keeps the speed away from 0).  The follower's
    steady ‖e‖ then oscillates up to ρ|G(jΩ)|Ω, computed here from the characteristic equation
    (a check of the delay line against the frequency response), the checker's envelope holds,
    and Theorem 4.1's radius (4.14) is sound and within 20× of that worst sinusoid (measured
    11×: the Lyapunov–Krasovskii bound is conservative, and no run gets closer).  A radius
    made 2× looser fails the factor; one below the resonance amplitude fails soundness."""
    k1, k2, h, rho = -4.0, -3.0, 0.25, 0.1
    peaks = [delayed_peak(k1, k2, tau)[1] for tau in (0.0, h / 2, h)]
    assert peaks[0] < peaks[1] < peaks[2]  # h is the worst constant delay for this disturbance
    omega, gain = delayed_peak(k1, k2, h)
    data = {"name": "resonant-delay",
            "reference": {"kind": "harmonic", "amplitude": [1000.0, rho / omega**2], "frequency": [1e-3, omega],
                          "phase": [-math.pi / 2, 0.0]},
            "robots": [{"x": 0.0, "y": rho / omega**2}],  # on the reference: zero initial error
            "design": {"theorem": "2.1", "alpha": 0.2, "gain": [k1, k2]},
            "followers": {"theorem": "3.1", "alpha": 0.2, "gain": [k1, k2], "robust_term": False, "count": 1},
            "formation": {"start": [[-1.0, 0.0]]},
            "delay": {"kind": "constant", "tau": h, "alpha": 0.2, "xi": 0.1},
            "simulation": {"dt": 0.01, "t_final": 30.0, "record_interval": 0.01,
                           "steady_state_fraction": 0.3}}
    run = run_delayed(parse_scenario(data, "test"), margins=False)
    assert run.rho[1] == pytest.approx(math.hypot(rho, 1e-3), rel=1e-12)  # ρ₂ = the reference's ‖a‖ bound
    follower = run.checks.robots[1]
    assert follower.steady_state_error == pytest.approx(rho * gain, rel=2e-3)  # the resonance, reproduced
    assert follower.envelope.status == "holds" and run.verdict.bounds_hold, run.verdict.headline()
    radius = follower.radius_that_applies()[1]
    assert radius == pytest.approx(run.certificate.radius_for(run.rho[1]), rel=1e-12)
    assert 1.0 <= radius / follower.steady_state_error <= 20.0, radius / follower.steady_state_error


# --------------------------------------------------------------------------- the closed forms the routes rest on
def test_the_noisy_layer_bound_is_the_minimum_of_routes_2_and_3_in_closed_form():
    """With noise and the robust term no run drives both residuals to their bounds at once (the
    noise's 2eᵀPBKδ and the layer's 2wᵀ(r − s) peak in different directions), so the noisy route 2
    is pinned by its closed form instead: from V₀ = 0 with constant offsets,
    √W₂(t) = (2g/α)(1 − e^{−αt/2}) + √(c′/α), c′ = ρϑ/2 + 4ρM, and route 3's
    √W₃(t) = (2(ρ‖BᵀP^{1/2}‖ + g)/α)(1 − e^{−αt/2}) + √(2ρM/α) — g = max‖P^{1/2}BKδ‖ and
    M = max‖BᵀPδ‖ over the box's 16 vertices, computed here — and W = min(W₂, W₃) at every t
    (route 2 the smaller here, route 3 early on)."""
    k1, k2, rho, layer = -1.0, -0.6, 0.05, 0.015
    cert = exact_certificate(k1, k2)
    noise = UniformNoise([-1e-3, -1e-3, -5e-3, -5e-3], [2e-3, 1e-3, 5e-3, 4e-3])
    P, K, alpha = cert.P, cert.K, cert.spec.alpha
    w, U = np.linalg.eigh(P)
    root = U @ np.diag(np.sqrt(w)) @ U.T  # the symmetric P^{1/2}
    vertices = np.array(np.meshgrid(*zip(noise.low, noise.high), indexing="ij")).reshape(4, -1).T
    g = max(np.linalg.norm(root @ B @ K @ d) for d in vertices)
    M = max(np.linalg.norm(B.T @ P @ d) for d in vertices)
    terms = noise_terms(K, P, noise)
    assert (terms.gain, terms.robust) == pytest.approx((g, M), rel=1e-12)
    t = np.linspace(0.0, 60.0, 601)
    W = lyapunov_comparison(t, 0.0, alpha, P, rho=rho, layer=layer, noise=terms)
    rise = 1.0 - np.exp(-0.5 * alpha * t)
    route2 = (2 * g / alpha * rise + math.sqrt((rho * layer / 2 + 4 * rho * M) / alpha)) ** 2
    route3 = (2 * (rho * np.linalg.norm(B.T @ root, 2) + g) / alpha * rise + math.sqrt(2 * rho * M / alpha)) ** 2
    np.testing.assert_allclose(W, np.minimum(route2, route3), rtol=1e-12)
    assert route2[-1] < route3[-1] and route2[0] > route3[0]  # both routes matter on this grid


def test_the_position_factor_is_the_largest_generalised_eigenvalue_for_an_anisotropic_P():
    """‖e_p‖² ≤ λ_max([P⁻¹]_pp)·eᵀPe is the position envelope of every platoon and noise check.
    The thesis's structured gains give [P⁻¹]_pp ∝ I, where the largest and smallest eigenvalues
    coincide; a general 2×4 gain's P does not.  The factor equals max ‖e_p‖²/eᵀPe, the largest
    eigenvalue of the pencil (diag(I₂, 0), P) (scipy's generalised eigh), and its eigenvector
    attains it."""
    from scipy.linalg import eigh

    from cortege.analysis.comparison import position_factor
    from cortege.design import TrackingSpec, certify_gain

    K = np.array([[-4.0, 0.5, -3.0, 0.2], [0.1, -2.0, 0.3, -2.5]])
    cert = certify_gain(K, TrackingSpec(0.5))
    assert cert.certified
    E = np.diag([1.0, 1.0, 0.0, 0.0])
    vals, vecs = eigh(E, cert.P)
    fac = position_factor(cert.P)
    assert fac == pytest.approx(vals[-1], rel=1e-9)
    pp = np.linalg.eigvalsh(np.linalg.inv(cert.P)[:2, :2])
    assert pp[-1] > 1.05 * pp[0]  # anisotropic: the smallest eigenvalue would be a wrong factor
    v = vecs[:, -1]
    assert v[:2] @ v[:2] / (v @ cert.P @ v) == pytest.approx(fac, rel=1e-9)
    e = np.random.default_rng(1).normal(size=(20000, 4))
    assert np.max(np.sum(e[:, :2] ** 2, 1) / lyapunov(e, cert.P)) <= fac * (1 + 1e-12)
    _, ep = error_from_level(np.array([2.0]), cert.P)
    assert ep[0] == pytest.approx(math.sqrt(2.0 * vals[-1]), rel=1e-9)
