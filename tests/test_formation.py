import copy

import numpy as np
import pytest

from cortege.errors import ScenarioError
from cortege.runs.platoon import certify_platoon
from cortege.scenario import parse_scenario
from cortege.signals.formation import (
    BodyFrameOffsets,
    ConstantOffsets,
    LinearOffsets,
    TransitionOffsets,
    column,
    line_abreast,
    predecessor_offsets,
    wedge,
)
from cortege.signals.references import BodyFrameUnavailable, Custom, Ramp, Waypoints, circle, figure_eight
from cortege.signals.switching import SwitchedOffsets

T = np.linspace(0.0, 8.0, 81)


def test_example_3_1_offsets_read_as_design_md_says():
    off = TransitionOffsets([[1.0, -1.0]], [[-1.0, 1.0]], rate=1.0)
    d, dd = off.evaluate(T)
    expected = (1 - 2 * (1 - np.exp(-T)))[:, None] * np.array([1.0, -1.0])
    np.testing.assert_allclose(d[:, 0], expected, atol=1e-15)
    np.testing.assert_allclose(dd[:, 0], -2 * np.exp(-T)[:, None] * np.array([1.0, -1.0]), atol=1e-15)
    assert off.rate == 1.0


def test_linear_system_form_of_assumption_3_1_matches_the_transition():
    """q = (d_B, d_A − d_B) with Γ = diag(0, −λ) is the same offset trajectory."""
    lam = 0.7
    start, end = np.array([[2.0, 0.5]]), np.array([[1.0, -1.0]])
    gamma = np.diag([0.0, 0.0, -lam, -lam])
    pi = np.array([[[1, 0, 1, 0], [0, 1, 0, 1]]], dtype=float)
    q0 = np.concatenate((end[0], start[0] - end[0]))
    lin = LinearOffsets(gamma, pi, q0)
    tr = TransitionOffsets(start, end, lam)
    for a, b in zip(lin.evaluate(T), tr.evaluate(T)):
        np.testing.assert_allclose(a, b, atol=1e-12)
    assert lin.rate == pytest.approx(lam)
    with pytest.raises(ValueError, match="Assumption 3.1"):
        LinearOffsets(np.diag([0.0, 0.1]), np.ones((1, 2, 2)), np.ones(2))


def test_shapes_and_predecessor_offsets():
    tri = wedge(3, 2.0)
    sides = [np.linalg.norm(tri[i] - tri[j]) for i, j in ((0, 1), (0, 2), (1, 2))]
    np.testing.assert_allclose(sides, 2.0)
    d = predecessor_offsets(tri)
    np.testing.assert_allclose(np.cumsum(d, axis=0), tri[1:])
    col = column(4, 1.5, heading=np.pi / 2)
    np.testing.assert_allclose(predecessor_offsets(col), [[0.0, -1.5]] * 3, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(np.diff(line_abreast(5, 0.8), axis=0), axis=1), 0.8)
    const = ConstantOffsets(d)
    dd = const.evaluate(T)[1]
    assert dd.shape == (T.size, 2, 2) and not dd.any()


def test_bad_offsets_are_rejected():
    with pytest.raises(ValueError, match="shape"):
        ConstantOffsets([1.0, 2.0])
    with pytest.raises(ValueError, match="rate"):
        TransitionOffsets([[0, 0]], [[1, 1]], 0.0)
    with pytest.raises(ValueError, match="differ in shape"):
        TransitionOffsets([[0, 0]], [[1, 1], [2, 2]], 1.0)


# --------------------------------------------------------------------------- offsets in the reference's body frame
WEDGE = predecessor_offsets(wedge(5, 1.0))  # (4, 2): a V of side 1 behind the leader, in body axes
REFERENCES = {"figure_eight": figure_eight(), "circle": circle(), "fast_figure_eight": figure_eight((3.0, 2.0), 0.5)}
BODIES = {"constant": ConstantOffsets(WEDGE),
          "transition": TransitionOffsets(predecessor_offsets(wedge(5, 2.0)), WEDGE, 0.3)}

# 8th-order central differences: first and second derivative
_D1 = np.array([1 / 280, -4 / 105, 1 / 5, -4 / 5, 0.0, 4 / 5, -1 / 5, 4 / 105, -1 / 280])
_D2 = np.array([-1 / 560, 8 / 315, -1 / 5, 8 / 5, -205 / 72, 8 / 5, -1 / 5, 8 / 315, -1 / 560])


def _heading_matrix(ref, t):
    """R(ψ_r)ᵀ from ψ_r = atan2(ẏ_r, ẋ_r), shape t.shape + (2, 2), computed independently of the class."""
    v = ref.evaluate(t)[1]
    psi = np.arctan2(v[..., 1], v[..., 0])
    c, s = np.cos(psi), np.sin(psi)
    return np.stack((np.stack((c, s), -1), np.stack((-s, c), -1)), -2)


@pytest.mark.parametrize("body", BODIES, ids=list(BODIES))
@pytest.mark.parametrize("ref", REFERENCES, ids=list(REFERENCES))
def test_body_frame_derivatives_match_a_high_order_difference_of_d(ref, body):
    off = BodyFrameOffsets(BODIES[body], REFERENCES[ref])
    t = np.linspace(0.05, 80.0, 97)
    d_at = lambda s: off.evaluate(s)[0]  # noqa: E731
    h1, h2 = 1e-3, 2e-2
    fd1 = sum(c * d_at(t + (k - 4) * h1) for k, c in enumerate(_D1)) / h1
    fd2 = sum(c * d_at(t + (k - 4) * h2) for k, c in enumerate(_D2)) / h2**2
    _, dd = off.evaluate(t)
    ddd = off.acceleration(t)
    assert dd.shape == ddd.shape == (t.size, 4, 2)
    err1 = np.abs(fd1 - dd).max() / np.abs(dd).max()
    err2 = np.abs(fd2 - ddd).max() / np.abs(ddd).max()
    assert err1 < 1e-7 and err2 < 1e-7, f"{ref}/{body}: ḋ error {err1:.2e}, d̈ error {err2:.2e} (relative)"


def test_a_wedge_in_the_reference_frame_keeps_its_body_shape_on_a_figure_eight():
    ref = figure_eight()
    off = BodyFrameOffsets(ConstantOffsets(WEDGE), ref)
    t = np.linspace(0.0, 2 * np.pi / 0.1, 1001)  # one period: the heading sweeps through every direction
    d, _ = off.evaluate(t)
    body = np.einsum("tij,tfj->tfi", _heading_matrix(ref, t), d)  # R(ψ)ᵀ d(t)
    np.testing.assert_allclose(body, np.broadcast_to(WEDGE, body.shape), atol=1e-12)
    # the world-frame shape turns: positions relative to the leader rotate by the heading
    psi = np.unwrap(np.arctan2(ref.evaluate(t)[1][:, 1], ref.evaluate(t)[1][:, 0]))
    lead_to_last = np.cumsum(d, axis=1)[:, -1]
    angle = np.unwrap(np.arctan2(lead_to_last[:, 1], lead_to_last[:, 0]))
    np.testing.assert_allclose(angle - psi, angle[0] - psi[0], atol=1e-12)
    assert np.ptp(psi) > np.pi  # it did turn
    # world offsets, by contrast, keep one direction while the reference turns
    world = ConstantOffsets(WEDGE).evaluate(t)[0]
    assert np.abs(np.einsum("tij,tfj->tfi", _heading_matrix(ref, t), world) - WEDGE).max() > 0.5


@pytest.mark.parametrize("body", BODIES, ids=list(BODIES))
@pytest.mark.parametrize("ref", REFERENCES, ids=list(REFERENCES))
def test_acceleration_bound_holds_on_a_dense_grid_and_is_close(ref, body):
    """Ratios bound / dense-grid max: 1.0008 for a constant wedge on a figure-eight (the grid's
    Lipschitz margin), 1 + 1e-9 on the circle (closed form); 1.18 (circle), 1.42 (fast
    figure-eight) and 3.03 (Example 2.1(b)'s figure-eight) for the transition, whose bound adds
    the shape's own sup‖d̈_b‖ + 2 sup|ψ̇| sup‖ḋ_b‖ (both at t = 0) to the turn's sup, wherever
    the reference turns fastest."""
    r = REFERENCES[ref]
    off = BodyFrameOffsets(BODIES[body], r)
    period = 2 * np.pi / abs(float(r.frequency[0]))
    t = np.linspace(0.0, 2 * period, 400_001)
    grid = np.linalg.norm(off.acceleration(t), axis=-1).max(axis=0)  # per follower
    bound = off.acceleration_bound()
    ratio = bound / grid
    assert bound.shape == (4,) and np.all(ratio >= 1.0), f"{ref}/{body}: bound {bound} below the grid max {grid}"
    assert np.all(ratio <= (1.002 if body == "constant" else 4.0)), f"{ref}/{body}: ratio {ratio}"


def test_a_straight_ramp_turns_the_offsets_once_and_exactly():
    ref = Ramp((0.3, -0.4))
    body = TransitionOffsets(predecessor_offsets(wedge(4, 2.0)), predecessor_offsets(wedge(4, 1.0)), 0.5)
    off = BodyFrameOffsets(body, ref)
    t = np.linspace(0.0, 30.0, 31)
    c, s = 0.3 / 0.5, -0.4 / 0.5  # R(ψ₀), ψ₀ = atan2(−0.4, 0.3)
    R = np.array([[c, -s], [s, c]])
    d, dd = off.evaluate(t)
    d_b, dd_b = body.evaluate(t)
    # to the last bit but for the order of one sum: no trace of a turn (ψ̇ = ψ̈ = 0 exactly)
    for got, want in ((d, d_b @ R.T), (dd, dd_b @ R.T), (off.acceleration(t), body.acceleration(t) @ R.T)):
        np.testing.assert_allclose(got, want, rtol=0, atol=4 * np.finfo(float).eps * np.abs(want).max())
    still = BodyFrameOffsets(ConstantOffsets(WEDGE), ref)
    d, dd = still.evaluate(t)
    assert np.all(d == d[0]) and not dd.any() and not still.acceleration(t).any()
    h = off.heading
    assert (h.rate, h.acceleration, h.turn, h.min_speed) == (0.0, 0.0, 0.0, 0.5)
    np.testing.assert_allclose(off.acceleration_bound(), 0.25 * np.linalg.norm(body.start - body.end, axis=-1))
    assert off.feedforward and not body.feedforward and off.n_followers == 3
    np.testing.assert_array_equal(off.final(), body.end)


def test_body_frame_offsets_refuse_what_they_cannot_turn():
    with pytest.raises(BodyFrameUnavailable, match="a Custom reference has no closed-form jerk"):
        BodyFrameOffsets(ConstantOffsets(WEDGE), Custom(lambda t: np.stack((t, t), -1)))
    with pytest.raises(BodyFrameUnavailable, match=r"the Ramp reference stands still"):
        BodyFrameOffsets(ConstantOffsets(WEDGE), Ramp((0.0, 0.0)))
    with pytest.raises(BodyFrameUnavailable, match=r"the Waypoints reference stops \(speed 0 m/s at t = 0 s\)"):
        BodyFrameOffsets(ConstantOffsets(WEDGE), Waypoints([0.0, 10.0, 20.0], [[0, 0], [1, 2], [3, 0]], "clamped"))
    switched = SwitchedOffsets(WEDGE, np.stack((WEDGE, 2 * WEDGE)), [10.0], (1, 0), 1.0)
    with pytest.raises(BodyFrameUnavailable, match="switching offsets cannot turn with the reference: ḋ jumps"):
        BodyFrameOffsets(switched, figure_eight())
    with pytest.raises(TypeError, match="ConstantOffsets or TransitionOffsets"):
        BodyFrameOffsets(LinearOffsets(np.zeros((2, 2)), np.ones((4, 2, 2)), np.ones(2)), figure_eight())


# -- the scenario key ----------------------------------------------------------------------------
TURNING = {
    "name": "turning", "reference": {"kind": "figure_eight", "amplitude": [10.0, 10.0], "frequency": 0.02},
    "robots": [{"x": 0.0, "y": 0.0}],
    "design": {"theorem": "2.1", "alpha": 0.2, "gain": [-4.0, -3.0]},
    "followers": {"theorem": "3.1", "alpha": 0.2, "gain": [-4.0, -3.0], "count": 4},
    "formation": {"axes": "reference", "start": {"shape": "wedge", "spacing": 1.0}},
    "simulation": {"dt": 0.01, "t_final": 50.0},
}


def _turning(**sections):
    return copy.deepcopy(TURNING) | sections


def test_axes_reference_builds_turning_offsets_and_world_is_the_default():
    off = parse_scenario(_turning()).build_offsets()
    assert isinstance(off, BodyFrameOffsets) and off.feedforward
    np.testing.assert_allclose(off.body.offsets, WEDGE, atol=1e-15)
    world = parse_scenario(_turning(formation={"start": {"shape": "wedge", "spacing": 1.0}})).build_offsets()
    assert isinstance(world, ConstantOffsets)
    change = parse_scenario(_turning(formation={**TURNING["formation"], "end": {"shape": "wedge", "spacing": 2.0},
                                                "rate": 0.5})).build_offsets()
    assert isinstance(change.body, TransitionOffsets)


@pytest.mark.parametrize("sections, message", [
    ({"formation": {**TURNING["formation"], "axes": "body"}},
     "scenario: formation.axes: Input should be 'world' or 'reference' (got 'body')"),
    ({"formation": {"frame": "reference", "start": {"shape": "wedge", "spacing": 1.0}}},
     "scenario: formation.frame: `frame` says which robot a row is measured from (\"predecessor\" or \"leader\"); for "
     "offsets along the reference's axes write axes = \"reference\" (got 'reference')"),
    ({"formation": {**TURNING["formation"], "targets": [[[1.0, 0.0]] * 4, [[0.0, 1.0]] * 4], "dwell": 10.0,
                    "rate": 1.0}},
     "scenario: formation: axes = \"reference\" cannot turn switching `targets` with the reference: ḋ jumps at every "
     "switch, and the follower's velocity error with it; use one change (`end` and `rate`) or constant offsets, or "
     "keep axes = \"world\""),
    ({"reference": {"kind": "ramp", "velocity": [0.0, 0.0]}},
     "scenario: formation.axes = \"reference\" (reference.kind = 'ramp'): the Ramp reference stands still (velocity 0), "
     "so it has no heading; give it a velocity; or keep axes = \"world\""),
    ({"reference": {"kind": "figure_eight", "amplitude": [0.0, 1.0]}},
     "scenario: formation.axes = \"reference\" (reference.kind = 'figure_eight'): the Harmonic reference stops (speed 0 "
     "m/s at t = 7.85398 s (and every 31.4159 s)), where its heading atan2(ẏ_r, ẋ_r) is undefined; give a reference "
     "that keeps moving; or keep axes = \"world\""),
    ({"reference": {"kind": "waypoints", "times": [0.0, 25.0, 50.0], "points": [[0, 0], [5, 5], [10, 0]],
                    "bc_type": "clamped"}},
     "scenario: formation.axes = \"reference\" (reference.kind = 'waypoints'): the Waypoints reference stops (speed 0 "
     "m/s at t = 0 s), where its heading atan2(ẏ_r, ẋ_r) is undefined; give a reference that keeps moving; or keep "
     "axes = \"world\""),
    ({"reference": {"kind": "harmonic", "amplitude": [1.0, 1.0], "frequency": [0.1, 0.1414]}},
     "scenario: formation.axes = \"reference\" (reference.kind = 'harmonic'): the Harmonic reference's frequencies 0.1, "
     "0.1414 rad/s are not in a ratio of small integers (denominator ≤ 64), so it has no period over which its heading "
     "can be bounded; make each frequency a whole multiple of a common one; or keep axes = \"world\""),
])
def test_axes_reference_validation_names_the_field_and_the_fix(sections, message):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(_turning(**sections))
    assert str(info.value) == message


def test_the_feedforward_share_is_added_along_the_rho_chain():
    scenario = parse_scenario(_turning())
    design = certify_platoon(scenario).design
    ff = scenario.build_offsets().acceleration_bound()
    for i, lk in enumerate(design.links[1:]):
        assert lk.feedforward == pytest.approx(ff[i], rel=1e-15)
        assert lk.input_bound == pytest.approx(lk.feedback_bound + lk.rho + ff[i], rel=1e-15)
        assert lk.to_dict()["offset_feedforward_bound"] == lk.feedforward
    for prev, nxt in zip(design.links, design.links[1:]):
        assert nxt.rho == prev.input_bound  # the next follower's ρ includes the predecessor's feedforward
    world = certify_platoon(parse_scenario(_turning(formation={"start": {"shape": "wedge", "spacing": 1.0}}))).design
    assert all(lk.feedforward is None and "offset_feedforward_bound" not in lk.to_dict() for lk in world.links)
