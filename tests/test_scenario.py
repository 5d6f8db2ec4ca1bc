import copy
from pathlib import Path

import numpy as np
import pytest

from cortege.errors import ScenarioError
from cortege.scenario import load_scenario, parse_scenario

SCENARIOS = sorted((Path(__file__).parents[1] / "scenarios").glob("*.toml"))

BASE = {
    "name": "t",
    "reference": {"kind": "circle"},
    "robots": [{"x": 1.9, "y": 0.1}],
    "design": {"theorem": "2.2", "alpha": 0.04, "eta": 0.04, "mu1": 4.0, "mu2": 0.3},
    "simulation": {"dt": 0.05, "t_final": 10.0},
}


NOISE = {"kind": "uniform", "position": [0.0, 2e-5], "velocity": [0.0, 1e-3]}
DELAY = {"kind": "sinusoidal", "mean": 0.15, "amplitude": 0.1, "frequency": 2.0}


def _with(**changes):
    d = copy.deepcopy(BASE)
    for path, value in changes.items():
        keys = path.split("__")
        node = d
        for k in keys[:-1]:
            node = node[int(k)] if k.isdigit() else node[k]
        if value is KeyError:
            node.pop(keys[-1])
        else:
            node[int(keys[-1]) if keys[-1].isdigit() else keys[-1]] = value
    return d


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_shipped_scenarios_load(path):
    sc = load_scenario(path)
    assert sc.simulation.n_steps > 0
    assert sc.thesis or not path.stem.startswith("example-")


def test_defaults_take_the_reference_heading_and_speed():
    sc = parse_scenario(_with())
    np.testing.assert_allclose(sc.initial_states()[0, 0], [1.9, 0.1, np.pi / 2, 0.05])


# Each malformed case and the error it documents (docs/scenarios.md).
CASES = [
    (_with(simulaton={}), r"simulaton: unknown key 'simulaton'; did you mean 'simulation'\?"),
    (_with(reference__radus=3.0), r"reference\.radus: unknown key 'radus'; did you mean 'radius'\?"),
    (_with(robots__0__thta=1.0), r"robots\[0\]\.thta: unknown key 'thta'; did you mean 'theta'\?"),
    (_with(design__alpah=1.0), r"design\.alpah: unknown key 'alpah'; did you mean 'alpha'\?"),
    (_with(simulation__dt=-0.1), r"simulation\.dt: Input should be greater than 0 \(got -0\.1\)"),
    (_with(simulation__dt=float("nan")), r"simulation\.dt: Input should be a finite number"),
    (_with(simulation__dt=0.03), r"simulation: t_final \(10\) must be a whole multiple of dt \(0\.03\)"),
    (_with(simulation__record_interval=0.07), r"record_interval \(0\.07\) must be a whole multiple of dt"),
    (_with(reference__kind="squre"), r"reference: unknown kind 'squre'; use one of circle"),
    (_with(design__eta=KeyError), r"design: theorem 2\.2 needs eta, mu1 and mu2; missing eta"),
    (_with(design__theorem="2.1"), r"theorem 2\.1 does not take eta, mu1, mu2"),
    (_with(design__gain=[1.0, 2.0, 3.0]), r"design: `gain` must be \[k1, k2\]"),
    (_with(design__theorem="3.1"), r"design\.theorem: Input should be '2\.1', '2\.2' or '2\.3'"),
    (_with(simulation__t_final=1e9), r"steps exceeds the limit"),
    (_with(simulation__engine="fast"), r"simulation\.engine: Input should be 'auto', 'numpy' or 'numba'"),
    (_with(simulation__t_final=1e5, simulation__dt=0.001), r"recorded samples would need .* GiB; raise simulation\.record_interval"),
    (_with(robots=[]), r"robots: List should have at least 1 item"),
    (_with(robots__0__x="abc"), r"robots\[0\]\.x: must be a number, not a string \('abc'\)$"),
    (_with(simulation=KeyError), r"simulation: required field is missing"),
    (_with(name="bad name!"), r"name: String should match pattern"),
    (_with(saturation={"u_max": 0.0}), r"saturation\.u_max: Input should be greater than 0"),
    (
        _with(reference={"kind": "waypoints", "times": [0, 1], "points": [[0, 0], [1, 1]]}),
        r"t_final \(10\) is past the last waypoint time \(1\)",
    ),
    (_with(reference={"kind": "waypoints", "times": [0, 10, 20], "points": [[0, 0], [1, 1]]}), r"one point per time"),
    # measurement noise (Theorem 2.3)
    (_with(design={"theorem": "2.3", "alpha": 0.04, "b": 1.55}), r"theorem 2\.3 designs for measurement noise; add a \[noise\]"),
    (_with(noise={"kind": "unifrom"}), r"noise: unknown kind 'unifrom'; use one of uniform, gaussian, disc"),
    (_with(noise={**NOISE, "positon": [0, 1]}), r"noise\.positon: unknown key 'positon'; did you mean 'position'\?"),
    (_with(noise={**NOISE, "position": [1e-5, 0.0]}), r"position must be an interval \[low, high\] with low ≤ high"),
    (_with(noise={**NOISE, "hold": 0.07}), r"noise\.hold \(0\.07\) must be a whole multiple of simulation\.dt"),
    (_with(noise={"kind": "gaussian", "std": [-1.0, 0.0]}), r"noise\.std\[0\]: Input should be greater than or equal to 0 \(got -1\.0\)"),
    (_with(noise=NOISE, design__b=1.5), r"b belong to theorem 2\.3"),
    (_with(noise=NOISE, design={"theorem": "2.3", "alpha": 0.04, "b": 1.5, "b_range": [1, 2]}), r"give b .* or b_range .*, not both"),
    (_with(noise=NOISE, design={"theorem": "2.3", "alpha": 0.04, "b_range": [2, 1]}), r"b_range must be \[low, high\] with low < high"),
    (_with(noise=NOISE, design={"theorem": "2.3", "alpha": 0.04, "weights": [1, -2, 1]}), r"weights are \(Ω_β1, Ω_β2, Ω_γ1\)"),
    (_with(noise={"kind": "uniform", "position": [0, 0], "velocity": [0, 0]}, design={"theorem": "2.3", "alpha": 0.04}),
     r"the noise is identically zero"),
    # delay and switching (Chapter 4)
    (_with(delay=DELAY), r"\[delay\] is Chapter 4's delayed platoon; it needs \[followers\]"),
    (_with(delay={**DELAY, "amplitude": 0.3, "frequency": 5.0}), r"\|amplitude\| \(0\.3\) exceeds mean"),
    (_with(delay={**DELAY, "frequency": 20.0}), r"b = 2 ≥ 1, outside Theorem 4\.1's 0 < b < 1"),
    (_with(delay={**DELAY, "xi": 0.5}), r"needs 0 < xi < alpha"),
    (_with(delay={"kind": "sinus"}), r"delay: unknown kind 'sinus'; use one of constant, sinusoidal"),
    (_with(delay={**DELAY, "freqency": 2.0}), r"delay\.freqency: unknown key 'freqency'; did you mean 'frequency'\?"),
]



@pytest.mark.parametrize("data, message", CASES, ids=[m[:40] for _, m in CASES])
def test_malformed_scenarios_give_their_documented_error(data, message):
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(data)


def test_file_level_errors(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path)


def test_batch_members_are_seeded_perturbations():
    d = _with(simulation__batch=4, simulation__initial_spread=0.1, simulation__seed=7)
    a = parse_scenario(d).initial_states()
    b = parse_scenario(d).initial_states()
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a[0, 0], [1.9, 0.1, np.pi / 2, 0.05])
    assert np.all(a[1:, 0, :2] != a[0, 0, :2])


PLATOON = {
    "name": "p", "reference": {"kind": "circle"}, "robots": [{"x": 2.0, "y": 0.0}],
    "design": {"theorem": "2.1", "alpha": 0.2, "gain": [-4.0, -3.0]},
    "followers": {"theorem": "3.1", "alpha": 0.2, "gain": [-4.0, -3.0], "robust_term": False, "count": 1},
    "formation": {"start": [[1.0, -1.0]], "targets": [[[-1.0, 1.0]], [[1.0, 1.0]]], "dwell": 20.0, "rate": 1.0},
    "simulation": {"dt": 0.01, "t_final": 100.0},
}


@pytest.mark.parametrize("change, message", [
    ({"formation": {**PLATOON["formation"], "end": [[0.0, 1.0]]}}, r"give `end` .* or `targets` .*, not both"),
    ({"formation": {**PLATOON["formation"], "times": [10.0]}}, r"exactly one schedule"),
    ({"formation": {k: v for k, v in PLATOON["formation"].items() if k != "dwell"} | {"times": [10.0, 5.0], "order": [0, 1, 0]}},
     r"strictly increasing"),
    ({"formation": {k: v for k, v in PLATOON["formation"].items() if k != "dwell"} | {"average_dwell": 20.0}},
     r"`average_dwell` needs `chatter`"),
    ({"formation": {"start": [[1.0, -1.0]], "dwell": 20.0}}, r"dwell belong to switching offsets"),
    ({"delay": {"kind": "constant", "tau": 0.2}, "followers": {**PLATOON["followers"], "gain": None}},
     r"Theorem 4\.1 certifies a given gain"),
])
def test_malformed_chapter_4_scenarios(change, message):
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(copy.deepcopy(PLATOON) | change)


def test_switching_scenario_builds_a_continuous_schedule():
    sc = parse_scenario(copy.deepcopy(PLATOON))
    d = sc.build_offsets()
    assert d.times.tolist() == [20.0, 40.0, 60.0, 80.0] and d.order == (0, 1, 0, 1, 0)


# -- numbers are numbers: strings and booleans are refused, naming the field ----------------
@pytest.mark.parametrize("data, message", [
    (_with(design__alpha="0.04"), "design.alpha: must be a number, not a string ('0.04'); remove the quotes"),
    (_with(design__alpha=True), "design.alpha: must be a number, not a boolean (true)"),
    (_with(robots__0__theta="1.5"), "robots[0].theta: must be a number, not a string ('1.5'); remove the quotes"),
    (_with(reference__center=["1", 0]), "reference.center[0]: must be a number, not a string ('1'); remove the quotes"),
    (_with(design__gain=[-4, "-3"]), "design.gain[1]: must be a number, not a string ('-3'); remove the quotes"),
    (_with(design__gain=[[-4, 0, "-3", 0], [0, -4, 0, -3]]),
     "design.gain[0][2]: must be a number, not a string ('-3'); remove the quotes"),
    (_with(simulation__batch="2"), "simulation.batch: must be a number, not a string ('2'); remove the quotes"),
    (_with(simulation__seed=False), "simulation.seed: must be a number, not a boolean (false)"),
    (_with(noise={"kind": "gaussian", "std": ["1e-5", 0.0]}),
     "noise.std[0]: must be a number, not a string ('1e-5'); remove the quotes"),
    (_with(delay={**DELAY, "mean": "0.15"}), "delay.mean: must be a number, not a string ('0.15'); remove the quotes"),
])
def test_numbers_written_as_text_are_refused_with_one_message(data, message):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data)
    assert str(info.value) == f"scenario: {message}"  # no "(got …)" and no noise from the other union branch


def test_formation_shape_numbers_written_as_text_name_the_field():
    bad = copy.deepcopy(PLATOON) | {"formation": {"start": {"shape": "column", "spacing": "1"}, "dwell": 20.0,
                                                   "targets": PLATOON["formation"]["targets"], "rate": 1.0}}
    with pytest.raises(ScenarioError, match=r"^scenario: formation\.start\.spacing: must be a number, not a string \('1'\); "
                                            r"remove the quotes$"):
        parse_scenario(bad)


def test_ints_for_floats_integral_floats_for_ints_and_lists_for_pairs_are_accepted():
    sc = parse_scenario(_with(design__alpha=1, simulation__batch=3.0, simulation__seed=2.0, reference__center=[1, 0]))
    assert sc.design.alpha == 1.0 and isinstance(sc.design.alpha, float)
    assert sc.simulation.batch == 3 and isinstance(sc.simulation.batch, int) and sc.simulation.seed == 2
    assert sc.reference.center == (1.0, 0.0)
    assert parse_scenario(copy.deepcopy(PLATOON) | {"followers": {**PLATOON["followers"], "count": 1.0}}).followers.count == 1
    with pytest.raises(ScenarioError, match=r"simulation\.batch: Input should be a valid integer, got a number with a fractional"):
        parse_scenario(_with(simulation__batch=2.5))


# -- advisories: valid, but probably not meant -----------------------------------------------
PLATOON_32 = copy.deepcopy(PLATOON) | {
    "followers": {"theorem": "3.2", "alpha": 0.04, "eta": 0.04, "mu1": 4.0, "mu2": 0.3, "count": 1},
    "formation": {"start": {"shape": "column", "spacing": 1.0}},
}


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_shipped_scenarios_have_no_advisories(path):
    assert load_scenario(path).advisories() == ()


@pytest.mark.parametrize("data, advisory", [
    (_with(robots__0__theta=90), "robots[0].theta = 90 rad looks like degrees (angles are in radians: 90° = 1.571)"),
    (_with(robots__0__theta=-180.0), "robots[0].theta = -180 rad looks like degrees (angles are in radians: -180° = -3.142)"),
    (_with(reference__phase=45), "reference.phase = 45 rad looks like degrees"),
    (_with(reference={"kind": "harmonic", "amplitude": [1, 1], "frequency": [0.1, 0.1], "phase": [0, 90]}),
     "reference.phase[1] = 90 rad looks like degrees"),
    (PLATOON_32 | {"formation": {"start": {"shape": "column", "spacing": 1.0, "heading": 45}}},
     "formation.start.heading = 45 rad looks like degrees (angles are in radians: 45° = 0.7854)"),
    # the circle's speed is rΩ = 0.05 m/s and its acceleration rΩ² = 0.00125 m/s²
    (_with(design__mu2=0.04), "design.mu2 = 0.04 m/s is below the reference's top speed 0.05 m/s on [0, 10] s: a robot at "
                              "rest or given a different initial speed then starts outside Theorem 2.2's velocity envelope"),
    (PLATOON_32 | {"followers": {**PLATOON_32["followers"], "mu2": 0.01}},
     "followers.mu2 = 0.01 m/s is below the reference's top speed 0.05 m/s on [0, 100] s: a robot at rest or given a "
     "different initial speed then starts outside Theorem 3.2's velocity envelope"),
    (_with(saturation={"u_max": 0.001}), "saturation.u_max = 0.001 m/s² is below the reference's own acceleration "
                                         "(up to 0.00125 m/s²): the limit will be active and the certified bounds will not apply"),
])
def test_advisories_name_the_field_and_the_fix(data, advisory):
    notes = parse_scenario(data).advisories()
    assert len(notes) == 1 and notes[0].startswith(advisory), notes
    assert "\n" not in notes[0]


def test_advisories_are_absent_for_plausible_values():
    ok = _with(robots__0__theta=6.0, reference__phase=-6.0, design__mu2=0.05, saturation={"u_max": 0.00125})  # equal is fine
    assert parse_scenario(ok).advisories() == ()
    assert parse_scenario(PLATOON_32).advisories() == ()
    # a reference speeding up past μ₂ later in the run (0.15 m/s at t = 0, 0.75 at t_final) is caught
    ramp_up = _with(reference={"kind": "waypoints", "times": [0, 5, 10], "points": [[0, 0], [0.01, 0], [3, 0]]},
                    design__mu2=0.3)
    assert any(n.startswith("design.mu2 = 0.3 m/s") for n in parse_scenario(ramp_up).advisories())


def _numeric_leaves(tp, meta=()):
    """(type, metadata) of every float or int an annotation can hold."""
    import typing

    if typing.get_origin(tp) is typing.Annotated:
        base, *extra = typing.get_args(tp)
        yield from _numeric_leaves(base, (*meta, *extra))
    elif tp is float or tp is int:
        yield tp, meta
    else:
        for arg in typing.get_args(tp):
            yield from _numeric_leaves(arg)


def test_every_numeric_field_refuses_text():
    from pydantic import BaseModel, BeforeValidator

    import cortege.scenario as sc_module

    models = [m for m in vars(sc_module).values() if isinstance(m, type) and issubclass(m, BaseModel)]
    unguarded = [f"{m.__name__}.{name}" for m in models for name, f in m.model_fields.items()
                 for _, meta in _numeric_leaves(f.annotation, tuple(f.metadata))
                 if not any(isinstance(x, BeforeValidator) and x.func is sc_module._no_text for x in meta)]
    assert len(models) > 15 and unguarded == []
