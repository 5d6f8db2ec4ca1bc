"""Example 2.2 under noise: 1000 realisations in one batched simulation against Theorem 2.3's bound."""

import numpy as np
import pytest

from cortege.design.noise import steady_offset
from cortege.runs.tracking import run_scenario
from cortege.reproduce import load_example_scenario

from .design import theorems as T

pytestmark = pytest.mark.slow  # end to end: whole scenarios, CLI processes (pytest -m "not slow" skips)


@pytest.fixture(scope="module", params=["well-posed", "thesis K"])
def run(request):
    sc = load_example_scenario("2.2")
    if request.param == "thesis K":  # certified from b ≈ 1.5505 on; b = 1.6 has margin
        sc = sc.model_copy(update={"design": sc.design.model_copy(update={"gain": [-1.6724, -0.7615], "b": 1.6})})
    return run_scenario(sc)


def position_responses(K: np.ndarray, dt: float, steps: int) -> np.ndarray:
    """Position rows of Φ_k (k = 0 … steps−1), e_p(T) = Σ_k Φ_k δ_k: the exact zero-order-hold
    discretisation (:func:`tests.design.theorems.zoh_responses`).  Shape (steps, 2, 4)."""
    return T.zoh_responses(K, dt, steps)[:, :2]


def worst_position_error(rows: np.ndarray, noise) -> float:
    """sup over every noise sequence in the model's box of ‖e_p(T)‖: ``max_c Σ_k max_δ cᵀΦ_kδ``
    over unit directions c of the position plane (the L1 norm of the impulse response per
    direction).  It grows with T, so it bounds ‖e_p(t)‖ for every t ≤ T and every realisation."""
    mid, half = 0.5 * (noise.low + noise.high), 0.5 * (noise.high - noise.low)
    best = 0.0
    for phi in np.linspace(0.0, 2 * np.pi, 1441):
        g = np.einsum("i,kij->kj", np.array([np.cos(phi), np.sin(phi)]), rows)
        best = max(best, float(np.sum(g @ mid + np.abs(g) @ half)))
    return best


def test_thousand_realisations_never_exceed_the_certified_bound(run):
    mc = run.monte_carlo
    assert run.trajectory.batch >= 1000 and mc.steady_state_error["runs"] >= 1000
    assert mc.certified and run.noise_certificate.certified
    assert mc.runs_above_bound == 0
    assert mc.steady.comparison.violations == 0
    assert mc.envelope.comparison.violations == 0  # Lemma 2.1 over time, every sample of every run
    assert mc.holds and mc.status == "holds"


def bound_2_33(run) -> float:
    """Theorem 2.3's steady-state bound (2.33), written here from the thesis's statement:

        ‖e_p(∞)‖² < (bγ₁/(αβ₁))·Δ_ep + (bγ₁/(αβ₂))·Δ_ev,

    with α and b from the scenario's [design], Δ_ep = max‖δ_p‖² and Δ_ev = max‖δ_v‖² from its
    [noise] intervals (each component uniform on [lo, hi], so Δ = 2·max(lo², hi²)), and β₁, β₂, γ₁,
    K, R the certificate's own numbers, which are first checked to satisfy the theorem's
    hypotheses in numpy (tests/design/theorems.py, built from the statement, not from cortege):
    (2.28) with S = KR and (2.23a) R ≻ diag(β₁I, β₂I) at this α and b, and (2.31)
    λ_max(R_pp) ≤ γ₁.  Nothing of cortege's bound code is called."""
    sc, cert = run.scenario, run.noise_certificate
    alpha, b = sc.design.alpha, sc.design.b
    d_p = 2 * max(v**2 for v in sc.noise.position)
    d_v = 2 * max(v**2 for v in sc.noise.velocity)
    # Example 2.2: position noise uniform on (0, 2e-5) m, velocity noise on (0, 1e-3) m/s
    assert (d_p, d_v) == pytest.approx((2 * 2e-5**2, 2 * 1e-3**2), rel=1e-12)
    slacks = T.theorem_2_3(cert.K, cert.R, alpha, b, cert.beta1, cert.beta2)
    assert T.holds(slacks), slacks
    assert np.linalg.eigvalsh(cert.R[:2, :2])[-1] <= cert.gamma1 * (1 + 1e-12)
    g1, b1, b2 = cert.gamma1, cert.beta1, cert.beta2
    return float(np.sqrt(b * g1 / (alpha * b1) * d_p + b * g1 / (alpha * b2) * d_v))


def test_the_reported_bound_is_2_33_recomputed_from_the_thesis(run):
    """The Monte Carlo's bound (the number every run is compared with) is (2.33) of the
    certificate that certifies K, to 1e-9 relative (:func:`bound_2_33`), and the certificate's
    γ₁ and β's are the tightest this R admits, so that (2.33) is not loosened through them: γ₁
    within 0.1 % of λ_max(R_pp), and R ⪰ 1.001·diag(β₁I, β₂I) fails (the β's at R's limit, as
    the minimisation of Δ_ep/β₁ + Δ_ev/β₂ leaves them).  Measured: 5.836e-3 m for cortege's K
    (b = 1.55), 6.863e-3 m for the thesis's (b = 1.6)."""
    cert, mc = run.noise_certificate, run.monte_carlo
    recomputed = bound_2_33(run)
    assert mc.bound == pytest.approx(recomputed, rel=1e-9)
    assert cert.gamma1 <= 1.001 * np.linalg.eigvalsh(cert.R[:2, :2])[-1]
    Rl = np.diag([cert.beta1] * 2 + [cert.beta2] * 2)
    assert np.linalg.eigvalsh(cert.R - 1.001 * Rl)[0] < 0.0


def test_the_worst_realisation_sits_in_the_band_the_noise_statistics_give(run):
    """Where the theory puts the Monte Carlo's worst run, in metres, computed here from the
    noise model and K alone (not from cortege's bounds).  Per step the noise is independent
    and uniform, so e_p(T) = offset + f, offset = Σ_kΦ_kδ̄ (= [−(A+BK)⁻¹BKδ̄]_p), f a sum of
    thousands of independent bounded terms with covariance C = Σ_k Φ_k diag(var δ) Φ_kᵀ: Gaussian
    to the CLT's accuracy, with tails lighter than Gaussian (Hoeffding).
    Lower: the worst of the 1000 runs' ‖e_p(T)‖ exceeds lo = ûᵀoffset + 2σ_û (û along the
    offset) unless all 1000 independent projections stay below +2σ (probability
    0.977¹⁰⁰⁰ ≈ 10⁻¹⁰).  Upper: no run's ‖e_p‖ in the window exceeds hi = ‖offset‖ + 7√λ_max(C)
    (P(‖f‖ > 7√λ_max) ≤ e^{−24.5} per sample, ≤ 10⁻⁴ over the 3·10⁶ samples), nor the worst case
    over all sequences in the box (:func:`worst_position_error`, deterministic).  Measured [m]:
    band [3.64e-4, 4.33e-4], worst run 4.06e-4, worst case 1.08e-3 for the thesis's K;
    [5.22e-4, 6.06e-4], 5.74e-4, 1.16e-3 for cortege's.
    Against (2.33) recomputed from the thesis (:func:`bound_2_33`): the worst case over the box
    is below it (0.16 and 0.20 of it: (2.33) is sound against every noise sequence), and the
    Monte Carlo's reported max/bound ratio lies in the band over that bound ([0.053, 0.063],
    measured 0.059, for the thesis's K; [0.089, 0.104], measured 0.098, for cortege's), so a
    reported bound more than 12 % too loose or 6 % too tight fails here too."""
    mc = run.monte_carlo
    sc = run.scenario
    assert sc.noise_hold_steps == 1  # one independent sample per step, as the statistics assume
    noise = sc.noise.build()
    rows = position_responses(run.certificate.K, sc.simulation.dt, int(round(sc.simulation.t_final / sc.simulation.dt)))
    offset = np.sum(rows @ noise.mean, axis=0)
    np.testing.assert_allclose(offset, steady_offset(run.certificate.K, noise.mean)[:2], rtol=1e-6)
    var = (noise.high - noise.low) ** 2 / 12.0
    C = np.einsum("kij,j,klj->il", rows, var, rows)
    u = offset / np.linalg.norm(offset)
    lo = float(u @ offset) + 2.0 * float(np.sqrt(u @ C @ u))  # [m]
    hi = float(np.linalg.norm(offset)) + 7.0 * float(np.sqrt(np.linalg.eigvalsh(C)[-1]))  # [m]
    worst = worst_position_error(rows, noise)  # [m]
    measured = mc.steady_state_error["max"]  # [m]
    assert hi / lo < 1.3, (lo, hi)  # a band, not a bracket
    assert lo <= measured <= min(hi, worst * (1 + 1e-6)), (lo, measured, hi, worst)
    bound = bound_2_33(run)
    assert worst < bound  # (2.33) is sound against every noise sequence, not only against these runs
    ratio = mc.ratio_max_to_bound  # the worst run over the bound cortege reports
    assert lo / bound <= ratio <= min(hi, worst) / bound, (lo / bound, ratio, hi / bound)


def test_realisations_differ_and_centre_on_the_mean_noise_offset(run):
    e = run.dataset[["ex", "ey"]].isel(time=slice(-100, None), robot=0)
    mean_err = np.array([float(e["ex"].mean()), float(e["ey"].mean())])
    offset = steady_offset(run.certificate.K, run.scenario.noise.build().mean)[:2]
    # non-zero-mean noise: the error settles around the exact offset −(A+BK)⁻¹BKδ̄
    np.testing.assert_allclose(mean_err, offset, rtol=0.02)
    spread = run.monte_carlo.steady_state_error
    assert spread["max"] > spread["min"]  # independent realisations along the batch axis
