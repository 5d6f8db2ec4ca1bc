"""A platoon run with the adaptive robust gain (Section 5.2): the verdict refuses to certify it,
the followers' Chapter 3 bounds say why they do not apply, and the summary shows the thesis's law
drifting under noise where the σ-modification stays below its bound."""

from __future__ import annotations

import json

import numpy as np
import pytest

import cortege
from cortege.analysis.checks import ADAPTIVE_REASON
from cortege.scenario import load_scenario

pytestmark = pytest.mark.slow


def _run(law: str):
    d = load_scenario("adaptive-noise").model_dump()
    if law == "thesis":
        d["followers"]["robust_gain"] = {"kind": "adaptive", "law": "thesis"}
    return cortege.run(d, figures=False)


@pytest.fixture(scope="module")
def runs():
    return {law: _run(law) for law in ("sigma", "thesis")}


def test_an_adaptive_run_is_not_certified_and_says_why(runs):
    for r in runs.values():
        v = r.verdict
        assert not v.certified
        assert v.headline().startswith("NOT CERTIFIED: followers: adaptive robust gain (Section 5.2)")
        followers = [b for b in v.bounds if b.robot is not None and b.robot > 1]
        assert followers and all(b.status == "not applicable" and ADAPTIVE_REASON in b.reason for b in followers)
        leader = [b for b in v.bounds if b.robot == 1]
        assert leader and all(ADAPTIVE_REASON not in b.reason for b in leader)  # the leader has no adaptive term
        s = json.loads(json.dumps(r.summary()))
        assert s["verdict"]["headline"] == r.report_lines()[0]


def test_the_thesis_law_drifts_under_noise_and_sigma_stays_bounded(runs):
    th, sg = runs["thesis"].adaptive, runs["sigma"].adaptive
    # law "thesis": Θ̂ only grows; under noise its late slope stays near γₐ·mean‖w‖ > 0
    w = runs["thesis"].dataset["w_norm"].values
    late = runs["thesis"].dataset["time"].values >= 48.0
    for i in (1, 2):
        assert th["drift"][i] > 0.5 * float(w[late, 0, i].mean())
        theta = runs["thesis"].dataset["theta_hat"].values[:, 0, i]
        assert np.all(np.diff(theta) >= -1e-12)
    # law "sigma": bounded by max(Θ̂(0), sup‖w‖/σ), late slope a small fraction of the thesis law's
    assert sg["bounded"][1:] == [True, True]
    for i in (1, 2):
        assert sg["theta_end"][i] <= sg["bound"][i]
        assert abs(sg["drift"][i]) < 0.02 * th["drift"][i]
    assert th["theta_end"][2] > 10 * sg["theta_end"][2]


def test_sweeps_see_the_safety_quantities():
    r = cortege.run("columns-crossing", figures=False)
    sc = r.scalars()
    assert sc["min_separation"] == pytest.approx(r.safety.min_separation)
    assert sc["intervention_rate"] == pytest.approx(r.safety.intervention_rate)
    assert sc["bounds_applicable"] == 0.0  # the filter acted: console, summary and sweep agree
    bare = cortege.run("example-2.1a", figures=False).scalars()
    assert np.isnan(bare["min_separation"]) and np.isnan(bare["intervention_rate"])
