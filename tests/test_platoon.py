"""Chapter 3: the platoon loop, ρ along the chain, the certified bounds and Example 3.2."""

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
import control
from scipy.integrate import solve_ivp

from cortege.cli import main
from cortege.design import TrackingSpec, certify_gain, gain_from_pair, verify_tracking
from cortege.design.platoon import design_platoon
from cortege.signals.formation import TransitionOffsets
from cortege.model import B
from cortege.runs.platoon import run_platoon
from cortege.signals.references import circle
from cortege.reproduce import load_example_scenario
from cortege.scenario import load_scenario
from cortege.simulator import PlatoonLoop, simulate

ROOT = Path(__file__).parents[1]
SPEC = TrackingSpec(0.04, 0.04, 4.0, 0.3)


@pytest.fixture(scope="module")
def certs():
    return certify_gain(gain_from_pair(-0.0007, -0.0469), SPEC), certify_gain(gain_from_pair(-0.0007, -0.042), SPEC)


def test_thesis_rule_propagates_eta_plus_rho_along_the_chain(certs):
    lead, fol = certs
    off = TransitionOffsets([[1, -1], [1, -1], [1, -1]], [[-1, 1], [-1, 1], [-1, 1]], 1.0)
    d = design_platoon(lead, [fol] * 3, reference_acceleration=0.00125, initial_errors=np.zeros((4, 4)),
                       offsets=off, time=np.linspace(0, 100, 201), layer=0.01, rule="thesis")
    rho = [lk.rho for lk in d.links]
    assert rho[1] == pytest.approx(0.00125 + 0.04)  # ρ₂ = max‖a_r‖ + η₁
    assert rho[2] == pytest.approx(rho[1] + 0.04) and rho[3] == pytest.approx(rho[2] + 0.04)  # ρᵢ₊₁ = ηᵢ + ρᵢ
    assert all(lk.input_bound == pytest.approx(lk.rho + 0.04) for lk in d.links[1:])
    cert_rule = design_platoon(lead, [fol] * 3, reference_acceleration=0.00125, initial_errors=np.zeros((4, 4)),
                               offsets=off, time=np.linspace(0, 100, 201), layer=0.01, rule="certified")
    assert all(c.input_bound <= t.input_bound for c, t in zip(cert_rule.links, d.links))
    with pytest.raises(ValueError, match="needs η"):
        design_platoon(lead, [certify_gain(fol.K, TrackingSpec(0.04))], reference_acceleration=0.0,
                       initial_errors=np.zeros((2, 4)), offsets=TransitionOffsets([[1, 0]], [[2, 0]], 1.0),
                       time=np.linspace(0, 1, 3), layer=0.1, rule="thesis")


def _naive_platoon_rhs(X, t, loop):
    """An independent per-robot implementation of (2.7), (3.4)–(3.5) and (3.8)."""
    n = X.shape[0]
    ref_p, ref_v, ref_a = (np.asarray(a) for a in loop.reference.evaluate(t))
    d = loop.offsets.evaluate(t)[0]
    out = np.empty_like(X)
    for i in range(n):
        x, y, th, v = X[i]
        vel = np.array([v * np.cos(th), v * np.sin(th)])
        if i == 0:
            e = np.concatenate(([x, y] - ref_p, vel - ref_v))
            u = loop.K[0] @ e + ref_a
        else:
            xp, yp, thp, vp = X[i - 1]
            velp = np.array([vp * np.cos(thp), vp * np.sin(thp)])
            e = np.concatenate(([x - xp, y - yp] - d[i - 1], vel - velp))
            w = loop.BtP[i] @ e
            u = loop.K[i] @ e - loop.rho[i] * w / max(np.linalg.norm(w), loop.layer[i])
        a = np.cos(th) * u[0] + np.sin(th) * u[1]
        om = (-np.sin(th) * u[0] + np.cos(th) * u[1]) / v
        out[i] = [vel[0], vel[1], om, a]
    return out


def test_vectorised_platoon_agrees_with_a_naive_per_robot_integration(certs):
    lead, fol = certs
    P = fol.P
    loop = PlatoonLoop(
        reference=circle(), offsets=TransitionOffsets([[1.0, -1.0], [0.5, 0.5]], [[-1.0, 1.0], [0.0, 1.0]], 0.5),
        K=np.stack([gain_from_pair(-0.5, -1.0)] * 3), BtP=np.stack([np.zeros((2, 4)), B.T @ P, B.T @ P]),
        rho=np.array([0.0, 0.05, 0.08]), layer=np.array([1.0, 0.01, 0.02]),
    )
    x0 = np.array([[1.9, 0.1, np.pi / 2, 0.3], [2.8, -0.8, np.pi / 2, 0.3], [3.2, -0.4, 1.4, 0.35]])
    traj = simulate(loop, x0[None], dt=0.005, t_final=10.0, record_interval=0.5)
    ref = solve_ivp(lambda t, s: _naive_platoon_rhs(s.reshape(3, 4), t, loop).ravel(), (0, 10), x0.ravel(),
                    t_eval=traj.time, rtol=1e-11, atol=1e-12, method="DOP853")
    # RK4 loses order locally where ‖w‖ crosses ϑ (the layer's kink), hence 2e-6 rather than round-off.
    np.testing.assert_allclose(traj.state[:, 0].reshape(len(traj.time), -1), ref.y.T, atol=2e-6)


def _ex32(noisy: bool, batch: int = 1):
    sc = load_example_scenario("3.2")
    if noisy:
        return sc.model_copy(update={"string_stability": None,
                                     "simulation": sc.simulation.model_copy(update={"batch": batch})})
    design = sc.design.model_copy(update={"theorem": "2.1", "b": None})
    followers = sc.followers.model_copy(update={"theorem": "3.1", "b": None})
    return sc.model_copy(update={"string_stability": None, "noise": None, "design": design, "followers": followers,
                                 "simulation": sc.simulation.model_copy(update={"batch": 1})})


@pytest.fixture(scope="module")
def ex32():
    """Example 3.2 without its noise: Theorem 3.1 followers, exact convergence."""
    return run_platoon(_ex32(noisy=False))


@pytest.fixture(scope="module")
def ex32_noisy():
    return run_platoon(_ex32(noisy=True, batch=40))


@pytest.mark.slow
def test_example_3_2_inputs_stay_below_their_guaranteed_bounds(ex32):
    for row, lk in zip(ex32.checks.robots, ex32.design.links):
        assert row.input.comparison.measured_max <= lk.input_bound + 1e-9, row
        assert row.input.status == "holds"
    assert not ex32.checks.saturation_active
    assert ex32.checks.min_speed > 10 * ex32.scenario.simulation.v_min  # linearisation exact


@pytest.mark.slow
def test_example_3_2_followers_converge_inside_their_certified_envelopes(ex32):
    m = ex32.metrics
    assert max(m["final_position_error"][1:]) < 1e-5
    assert ex32.checks.all_envelopes_respected
    # the triangle's final side is 1 m
    x = np.stack([ex32.dataset[a].isel(batch=0, time=-1).values for a in ("x", "y")], -1)
    np.testing.assert_allclose([np.linalg.norm(x[1] - x[0]), np.linalg.norm(x[2] - x[0]), np.linalg.norm(x[2] - x[1])],
                               1.0, atol=1e-5)
    for lk in ex32.design.links:
        c = lk.certificate
        assert c.certified and verify_tracking(c.K, c.P, c.spec).passed


@pytest.mark.slow
def test_level_bound_dominates_the_simulated_lyapunov_function(ex32):
    e = ex32.trajectory.outputs["e"][:, 0]  # (T, n, 4)
    for i, lk in enumerate(ex32.design.links):
        V = np.einsum("ti,ij,tj->t", e[:, i], lk.certificate.P, e[:, i])
        W = ex32.design.levels[i]
        assert np.all(V <= W * (1 + 1e-9) + 1e-18), (i, np.max(V / np.maximum(W, 1e-300)))


@pytest.mark.slow
def test_column_50_summary_reports_rho_bounds_and_string_stability(tmp_path):
    out = tmp_path / "col"
    res = CliRunner().invoke(main, ["run", str(ROOT / "scenarios" / "column-50.toml"), "--out", str(out)],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.output
    s = json.loads((out / "summary.json").read_text())
    robots = s["bound_check"]["robots"]
    assert len(robots) == 50
    for row in robots:
        assert {"rho", "guaranteed_max_u_norm", "measured_max_u_norm"} <= set(row)
        assert row["input_bound_respected"]
    assert [r["rho"] for r in s["platoon"]["robots"]][1:] == sorted(r["rho"] for r in s["platoon"]["robots"][1:])
    st = s["string_stability"]
    assert st["analysis"]["peak_gain"] > 1 and "STRING UNSTABLE" in st["verdict"]
    sim = st["simulation"]
    assert [r["n"] for r in sim["amplification"]] == [10, 50, 200]
    for row in sim["amplification"]:
        assert row["simulated_amplification"] == pytest.approx(row["linear_prediction"], rel=0.05)
    # the peak in the summary agrees with scipy.signal for the same K_eff
    sc = load_scenario(ROOT / "scenarios" / "column-50.toml")
    fol = s["follower_certificate"]
    K, P = np.array(fol["K"]), np.array(fol["P"])
    lk = s["platoon"]["robots"][1]
    K_eff = K - lk["rho"] / lk["boundary_layer"] * (B.T @ P)
    A_eff = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 0], [0, 0, 0, 0.0]]) + B @ K_eff
    w = np.logspace(-3, 2, 50000)
    mag = control.frequency_response(control.ss(A_eff, -B[:, :1], K_eff[:1], 0), w).magnitude.ravel()
    assert st["analysis"]["peak_gain"] == pytest.approx(mag.max(), rel=1e-5)
    assert sc.n_robots == 50 and {p.name for p in out.glob("*.png")} >= {"formation.png", "amplification.png"}
    # per-follower peaks (computed once per distinct ρ/ϑ) equal a direct computation for each link
    from cortege.analysis.string_stability import effective_gain, peak_gain

    peaks = st["analysis"]["per_follower_peak"]
    assert len(peaks) == 49
    for i in (1, 25, 49):
        link = s["platoon"]["robots"][i]
        direct = peak_gain(effective_gain(K, B.T @ P, link["rho"], link["boundary_layer"])).peak
        assert peaks[i - 1] == pytest.approx(direct, rel=1e-9)


def test_a_certified_rho_that_overflows_along_the_chain_is_a_named_error():
    import tomllib
    import warnings

    from cortege.scenario import parse_scenario

    data = tomllib.loads((ROOT / "scenarios" / "column-50.toml").read_text())
    data["followers"]["count"] = 2999
    del data["string_stability"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the overflow on the way is not shown to the user
        with pytest.raises(ValueError, match=r"unbounded after robot \d+: .*the certified ρ grows link by link"):
            run_platoon(parse_scenario(data))


@pytest.mark.slow
def test_noisy_level_bound_dominates_every_realisation(ex32_noisy):
    # the noise-aware comparison bound W (cortege.analysis.comparison) holds for each realisation's V
    e = ex32_noisy.trajectory.outputs["e"]  # (T, batch, n, 4)
    for i, lk in enumerate(ex32_noisy.design.links):
        V = np.einsum("tbi,ij,tbj->tb", e[:, :, i], lk.certificate.P, e[:, :, i])
        W = ex32_noisy.design.levels[i][:, None]
        assert np.all(V <= W * (1 + 1e-9) + 1e-18), (i, np.max(V / np.maximum(W, 1e-300)))
    assert ex32_noisy.checks.all_envelopes_respected
    assert all(r.input.comparison.holds for r in ex32_noisy.checks.robots)


@pytest.mark.slow
def test_remark_3_3_bound_fails_where_the_robust_term_meets_biased_noise(ex32_noisy):
    mc = ex32_noisy.monte_carlo.to_dict()  # as summary.json writes it
    assert mc["all_bounds_respected"]  # cortege's corrected bounds hold in steady state
    leader, f1, f2 = mc["robots"]
    assert leader["runs_above_certified_bound"] == 0
    assert f1["runs_above_thesis_bound"] == 0  # small ρ: the thesis's (2.33) still holds
    # follower 2 has ρ/ϑ ≈ 190: the biased noise becomes an offset far above (2.33) ...
    assert f2["runs_above_thesis_bound"] == f2["steady_state_error"]["runs"]
    # ... and that offset is the equilibrium of the linear layer regime, −(A+BK_eff)⁻¹BK_eff δ̄
    lk = ex32_noisy.design.links[2]
    from cortege.design.noise import steady_offset
    from cortege.analysis.string_stability import effective_gain

    K_eff = effective_gain(lk.certificate.K, B.T @ lk.certificate.P, lk.rho, lk.layer)
    offset = np.linalg.norm(steady_offset(K_eff, ex32_noisy.scenario.noise.build().mean)[:2])
    assert f2["steady_state_error"]["quantiles"]["q50"] == pytest.approx(offset, rel=0.1)
