"""Platoons under the spacing policies, end to end (cortege.run): the nonlinear column does what the
policy's certificate says, the verdict is honest about what Chapter 3 does not cover, and a
formation in the reference's axes keeps its shape while the reference turns."""

from __future__ import annotations

import math

import numpy as np
import pytest

import cortege
from cortege.reproduce.beyond import GAIN, chain_peaks, column, link_growth

pytestmark = pytest.mark.slow

KP, KD = 4.0, 4.5  # column()'s gain K = [−k_p I, −k_d I]
#: The headway policy's minimum time headway for ‖G‖∞ ≤ 1 with this gain, closed form h_min =
#: (√(k_d² + 2k_p) − k_d)/k_p (tests/test_spacing.py checks it against |G(jω)| at and below it): 0.2038 s.
H_MIN = (math.sqrt(KD**2 + 2 * KP) - KD) / KP
#: Constant spacing's peak |G(jω)| = |(k_d s + k_p)/(s² + k_d s + k_p)| at ω*² = k_p²(√(1 + 2k_d²/k_p) − 1)/k_d²
#: (closed form, checked in tests/test_spacing.py against certify_string): 1.127.
W2 = KP**2 * (math.sqrt(1 + 2 * KD**2 / KP) - 1) / KD**2
PEAK_CONSTANT = abs((KD * 1j * math.sqrt(W2) + KP) / (KP - W2 + KD * 1j * math.sqrt(W2)))


def test_the_closed_forms_are_of_the_columns_gain():
    assert GAIN == [-KP, -KD]
    assert f"{H_MIN:.4g}" == "0.2038" and f"{PEAK_CONSTANT:.4g}" == "1.127"
    w = np.geomspace(1e-3, 1e2, 200_001)  # and the peak on a dense grid
    assert np.abs((KD * 1j * w + KP) / (KP - w**2 + KD * 1j * w)).max() == pytest.approx(PEAK_CONSTANT, rel=1e-8)


@pytest.fixture(scope="module")
def columns():
    return {name: cortege.run(column(40, spacing, t_final=40.0))
            for name, spacing in (("constant", {"policy": "constant"}),
                                  ("headway", {"policy": "headway", "headway": 0.3}))}


def test_the_thesis_column_amplifies_and_the_headway_column_does_not(columns):
    e_const, _ = chain_peaks(columns["constant"].trajectory)
    e_head, _ = chain_peaks(columns["headway"].trajectory)
    worst_c, mean_c = link_growth(e_const)
    worst_h, _ = link_growth(e_head)
    assert mean_c > 1.01 and e_const[-1] > 2 * e_const[2]  # the transient grows down the column
    assert worst_h <= 1.0 + 1e-3  # the certified policy: no link amplifies (small numerical slack)
    assert e_head[-1] < e_head[2]
    # and the certificates in the summaries say the same
    s_c, s_h = (columns[k].summary()["string_stability"] for k in ("constant", "headway"))
    assert s_c["analysis"]["peak_gain"] > 1.1 and s_c["verdict"].startswith("STRING UNSTABLE")
    assert s_h["analysis"]["string_stable"] and s_h["verdict"].startswith("string stable")


def test_a_policy_run_is_certified_by_the_policy_and_says_what_chapter_3_does_not_cover(columns):
    v = columns["headway"].verdict
    names = [c.name for c in v.certificates]
    assert names == ["leader: Theorem 2.1", "followers: string stability of policy 'headway'",
                     "followers: decay α = 0.2 of policy 'headway' (LMI, cortege.design.string)"]
    assert v.certified and not v.bounds_applicable
    followers = [b for b in v.bounds if b.robot > 1]
    assert followers and all(b.status == "not applicable" and "assume constant spacing" in b.reason for b in followers)
    assert all(b.status == "holds" for b in v.bounds if b.robot == 1)
    lines = columns["headway"].report_lines()
    assert "followers: string stability of policy 'headway': CERTIFIED" in lines
    assert not any("Theorem 3.1" in line or line.startswith("ρ rule") for line in lines)  # not what certifies it


def test_a_headway_below_the_minimum_is_not_certified():
    r = cortege.run(column(6, {"policy": "headway", "headway": 0.1}, t_final=5.0))  # h_min = 0.2038 s
    assert not r.verdict.certified
    assert r.verdict.headline().startswith("NOT CERTIFIED: followers: string stability of policy 'headway'")
    assert f"minimum headway {H_MIN:.4g} s" in r.verdict.headline()  # the closed form H_MIN
    warning = f"followers.spacing.headway = 0.1 s is below the minimum headway {H_MIN:.4g} s of this gain"
    assert any(n.startswith(warning) for n in r.scenario.advisories())
    assert any(n.startswith(warning) for n in r.verdict.notes)


def _wedge(axes: str) -> dict:
    return {
        "name": f"wedge-{axes}",
        "reference": {"kind": "figure_eight", "amplitude": [5.0, 5.0], "frequency": 0.1},
        "robots": [{"x": 0.0, "y": 0.0}],
        "design": {"theorem": "2.1", "alpha": 0.2, "gain": [-4.0, -4.5]},
        "followers": {"theorem": "3.1", "alpha": 0.2, "gain": [-4.0, -4.5], "count": 3},  # robust term (3.8): ρ
        "formation": {"start": {"shape": "wedge", "spacing": 0.5}, "axes": axes},
        "simulation": {"dt": 0.01, "t_final": 60.0, "record_interval": 0.1},
    }


def test_a_wedge_in_the_references_axes_keeps_its_shape_on_a_figure_eight():
    sc = cortege.load_scenario(_wedge("reference"))
    body = sc.formation.start.relative(sc.n_robots)  # positions relative to the leader, in its axes
    shapes = {}
    for axes in ("reference", "world"):
        r = cortege.run(_wedge(axes))
        assert r.verdict.certified and r.verdict.bounds_hold, r.verdict.headline()  # feed-forward: ρ grows by sup‖d̈‖
        ds = r.dataset.isel(batch=0)
        t = ds["time"].values
        _, vel, _ = r.scenario.build_reference().evaluate(t)
        psi = np.arctan2(vel[:, 1], vel[:, 0])
        rel = np.stack([ds["x"].values, ds["y"].values], axis=-1) - np.stack([ds["x"].values[:, :1],
                                                                              ds["y"].values[:, :1]], axis=-1)
        c, s = np.cos(psi)[:, None], np.sin(psi)[:, None]
        in_axes = np.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]], axis=-1)
        shapes[axes] = np.abs(in_axes - body[None]).max()
    # the V stays a V while the reference turns (to the followers' tracking error, ~1e-2 m) ...
    assert shapes["reference"] < 0.05 * 0.5
    assert shapes["world"] > 0.2 * 0.5  # in the world's axes it does not (the test can fail)


def test_the_reproduction_section_beyond_the_thesis(tmp_path):
    """`cortege reproduce --only string`, smaller: the thesis's column grows, every policy's does not."""
    from cortege.reproduce.beyond import example_string

    rep = example_string(tmp_path, n=30, n_large=400, large_horizon=30.0)
    text = {r.quantity: r.cortege for r in rep.rows}
    assert f"certified peak gain {PEAK_CONSTANT:.4g}" in text["30-robot column, constant (thesis): amplification down the column"]
    for label in ("headway h = 0.3 s", "cacc h = 0.5 s, θ = 0.1 s"):
        row = text[f"30-robot column, {label}: amplification down the column"]
        assert "certified peak gain 1 " in row
        largest = float(row.split("largest ")[1].split(",")[0])
        assert largest <= 1.0 + 2e-3, row
    assert text["400-robot column, headway h = 0.3 s"].startswith("bounded")
    assert all((tmp_path / f).stat().st_size > 10_000 for f in rep.figures.values())


def _cli(*args):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "cortege.cli", "design", "string", *args], capture_output=True,
                          text=True)


def test_cortege_design_string_certifies_refuses_and_synthesises():
    import json

    ok = _cli("--policy", "headway", "--gain=-4,-4.5", "--headway", "0.3", "--json")
    assert ok.returncode == 0, ok.stderr
    d = json.loads(ok.stdout)
    assert {"peak_gain", "peak_frequency", "impulse_l1", "string_stable", "min_headway"} <= set(d)
    assert d["string_stable"] and abs(d["min_headway"] - H_MIN) < 1e-9
    bad = _cli("--policy", "constant", "--gain=-4,-4.5")
    assert bad.returncode == 1 and "NOT STRING STABLE" in bad.stdout and "peak gain" in bad.stdout
    syn = _cli("--policy", "headway", "--headway", "1", "--synthesise", "--alpha", "0.1", "--json")
    assert syn.returncode == 0, syn.stderr
    s = json.loads(syn.stdout)
    assert s["string_stable"] and s["design"]["certified"]
    none = _cli("--policy", "constant", "--synthesise", "--alpha", "0.1")
    assert none.returncode == 2 and "never string stable" in none.stderr and len(none.stderr.splitlines()) == 1
    usage = _cli("--policy", "headway", "--headway", "1")
    assert usage.returncode == 2 and "give --gain K to certify it, or --synthesise" in usage.stderr
