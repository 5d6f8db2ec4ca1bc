"""Example 2.2 under noise: 1000 realisations in one batched simulation against Theorem 2.3's bound."""

import numpy as np
import pytest

from cortege.design.noise import steady_offset
from cortege.runs.tracking import run_scenario
from cortege.reproduce import load_example_scenario

pytestmark = pytest.mark.slow  # end to end: whole scenarios, CLI processes (pytest -m "not slow" skips)


@pytest.fixture(scope="module", params=["well-posed", "thesis K"])
def run(request):
    sc = load_example_scenario("2.2")
    if request.param == "thesis K":  # certified from b ≈ 1.5505 on; b = 1.6 has margin
        sc = sc.model_copy(update={"design": sc.design.model_copy(update={"gain": [-1.6724, -0.7615], "b": 1.6})})
    return run_scenario(sc)


def test_thousand_realisations_never_exceed_the_certified_bound(run):
    mc = run.monte_carlo
    assert run.trajectory.batch >= 1000 and mc.steady_state_error["runs"] >= 1000
    assert mc.certified and run.noise_certificate.certified
    assert mc.runs_above_bound == 0
    assert mc.steady.comparison.violations == 0
    assert mc.envelope.comparison.violations == 0  # Lemma 2.1 over time, every sample of every run
    assert mc.holds and mc.status == "holds"
    # the measured conservatism (ratio of the worst run to the bound): ~0.06 (thesis K), ~0.1 (cortege K)
    assert 0.02 < mc.ratio_max_to_bound < 0.2


def test_realisations_differ_and_centre_on_the_mean_noise_offset(run):
    e = run.dataset[["ex", "ey"]].isel(time=slice(-100, None), robot=0)
    mean_err = np.array([float(e["ex"].mean()), float(e["ey"].mean())])
    offset = steady_offset(run.certificate.K, run.scenario.noise.build().mean)[:2]
    # non-zero-mean noise: the error settles around the exact offset −(A+BK)⁻¹BKδ̄
    np.testing.assert_allclose(mean_err, offset, rtol=0.02)
    spread = run.monte_carlo.steady_state_error
    assert spread["max"] > spread["min"]  # independent realisations along the batch axis
