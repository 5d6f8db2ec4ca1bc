"""Example 2.2 under noise: 1000 realisations in one batched simulation against Theorem 2.3's bound."""

import numpy as np
import pytest
from scipy.linalg import expm

from cortege.design.noise import steady_offset
from cortege.model import A, B
from cortege.runs.tracking import run_scenario
from cortege.reproduce import load_example_scenario

pytestmark = pytest.mark.slow  # end to end: whole scenarios, CLI processes (pytest -m "not slow" skips)


@pytest.fixture(scope="module", params=["well-posed", "thesis K"])
def run(request):
    sc = load_example_scenario("2.2")
    if request.param == "thesis K":  # certified from b ≈ 1.5505 on; b = 1.6 has margin
        sc = sc.model_copy(update={"design": sc.design.model_copy(update={"gain": [-1.6724, -0.7615], "b": 1.6})})
    return run_scenario(sc)


def position_responses(K: np.ndarray, dt: float, steps: int) -> np.ndarray:
    """Position rows of Φ_k (k = 0 … steps−1), e_p(T) = Σ_k Φ_k δ_k for ė = (A+BK)e + BKδ from
    e(0) = 0 with δ_k held over step k, T = steps·dt: the exact zero-order-hold discretisation
    (scipy's expm), independent of cortege's integrator.  Shape (steps, 2, 4)."""
    M = np.zeros((8, 8))
    M[:4, :4], M[:4, 4:] = A + B @ K, B @ K
    E = expm(M * dt)
    Ad, Gd = E[:4, :4], E[:4, 4:]
    rows, X = np.empty((steps, 2, 4)), Gd.copy()
    for k in range(steps - 1, -1, -1):
        rows[k] = X[:2]
        X = Ad @ X
    return rows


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


def test_the_worst_realisation_sits_in_the_band_the_noise_statistics_give(run):
    """Where the theory puts the Monte Carlo's worst run, relative to (2.33), computed here from
    the noise model and K alone (not from cortege's bounds).  Per step the noise is independent
    and uniform, so e_p(T) = offset + f, offset = Σ_kΦ_kδ̄ (= [−(A+BK)⁻¹BKδ̄]_p), f a sum of
    thousands of independent bounded terms with covariance C = Σ_k Φ_k diag(var δ) Φ_kᵀ: Gaussian
    to the CLT's accuracy, with tails lighter than Gaussian (Hoeffding).
    Lower: the worst of the 1000 runs' ‖e_p(T)‖ exceeds ûᵀoffset + 2σ_û (û along the offset) unless
    all 1000 independent projections stay below +2σ (probability 0.977¹⁰⁰⁰ ≈ 10⁻¹⁰).
    Upper: no run's ‖e_p‖ in the window exceeds ‖offset‖ + 7√λ_max(C) (P(‖f‖ > 7√λ_max) ≤ e^{−24.5}
    per sample, ≤ 10⁻⁴ over the 3·10⁶ samples); and never the worst case over all sequences in the
    box (:func:`worst_position_error`, deterministic: 0.16 and 0.20 of the bound).  The band is
    [0.053, 0.063] of the bound for the thesis's K (measured 0.059) and [0.089, 0.104] for
    cortege's (measured 0.098), so a (2.33) 20 % too loose or too tight fails."""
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
    lo = (float(u @ offset) + 2.0 * float(np.sqrt(u @ C @ u))) / mc.bound
    hi = (float(np.linalg.norm(offset)) + 7.0 * float(np.sqrt(np.linalg.eigvalsh(C)[-1]))) / mc.bound
    worst = worst_position_error(rows, noise) / mc.bound
    assert worst < 1.0  # (2.33) is sound against every noise sequence, not only against these runs
    assert hi / lo < 1.3, (lo, hi)  # a band, not a bracket
    assert lo <= mc.ratio_max_to_bound <= min(hi, worst * (1 + 1e-6)), (lo, mc.ratio_max_to_bound, hi, worst)


def test_realisations_differ_and_centre_on_the_mean_noise_offset(run):
    e = run.dataset[["ex", "ey"]].isel(time=slice(-100, None), robot=0)
    mean_err = np.array([float(e["ex"].mean()), float(e["ey"].mean())])
    offset = steady_offset(run.certificate.K, run.scenario.noise.build().mean)[:2]
    # non-zero-mean noise: the error settles around the exact offset −(A+BK)⁻¹BKδ̄
    np.testing.assert_allclose(mean_err, offset, rtol=0.02)
    spread = run.monte_carlo.steady_state_error
    assert spread["max"] > spread["min"]  # independent realisations along the batch axis
