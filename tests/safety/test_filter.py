"""The safety filter on closed loops: double integrators p̈ = u integrated here (RK4, the filter
called at every stage on the unicycle state built by cortege.model.state_from_planar)."""


import numpy as np
import pytest

from cortege.model import state_from_planar
from cortege.safety import Circle, FilterStats, FilterStep, SafetyFilter, Wall, clearance
from cortege.safety.barriers import pair_barrier
from cortege.safety.neighbours import nearest

DS = 0.5  # Dₛ [m]
ACC = 1.0  # aᵢ [m/s²]
GAMMA = 1.0
V_MAX = 1.0  # the nominal law's top speed [m/s]
# the cutoff rule of SafetyFilter: above Dₛ + v_close²/(2α) + v_close/γ, v_close = 2 V_MAX, α = 2a
CUTOFF = DS + (2 * V_MAX) ** 2 / (2 * 2 * ACC) + 2 * V_MAX / GAMMA + 0.5
DT = 0.025
#: the distance a pair may lose to the time discretisation: RK4 with dt = 0.025 s and a u that is
#: only piecewise smooth (the worst case measured over these tests is 1.1e-4 m, the crowd of six)
TOL = 1e-3


def nominal(p, v, goal, kp=2.0, kd=2.0):
    """A PD law with a saturated position error: û = kp·sat₁(goal − p) − kd v (top speed kp/kd)."""
    e = goal - p
    return kp * e / np.maximum(np.linalg.norm(e, axis=-1, keepdims=True), 1.0) - kd * v


def simulate(f, p, v, goal, T, dt=DT):
    """RK4 of p̈ = u with u = filter(û) at every stage (f None: the nominal alone).  Returns the
    final (p, v), the smallest pair distance and the smallest obstacle clearance over the steps."""
    n = p.shape[1]
    iu = np.triu_indices(n, 1)

    def rhs(p, v):
        u_hat = nominal(p, v, goal)
        return v, (u_hat if f is None else f.apply(state_from_planar(p, v), u_hat)[0])

    dmin, cmin = np.inf, np.inf
    for _ in range(int(round(T / dt))):
        k1 = rhs(p, v)
        k2 = rhs(p + 0.5 * dt * k1[0], v + 0.5 * dt * k1[1])
        k3 = rhs(p + 0.5 * dt * k2[0], v + 0.5 * dt * k2[1])
        k4 = rhs(p + dt * k3[0], v + dt * k3[1])
        p = p + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        v = v + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        if n > 1:
            dmin = min(dmin, float(np.min(np.linalg.norm(p[:, :, None] - p[:, None], axis=-1)[:, iu[0], iu[1]])))
        if f is not None and f.obstacles:
            cmin = min(cmin, float(np.min(clearance(p, f.obstacles, DS / 2))))
    return p, v, dmin, cmin


def safe_starts(rng, B, n, box=2.0):
    """B random initial states of n robots with h ≥ 0 and r ≥ Dₛ for every pair."""
    iu = np.triu_indices(n, 1)
    ps, vs = [], []
    while len(ps) < B:
        p = rng.uniform(-box, box, (n, 2))
        v = rng.normal(0, 0.5, (n, 2))
        dp, dv = (p[:, None] - p[None])[iu], (v[:, None] - v[None])[iu]
        h, _, _ = pair_barrier(dp, dv, 2 * ACC, DS, GAMMA)
        if np.all(h >= 0) and np.all(np.linalg.norm(dp, axis=1) >= DS):
            ps.append(p)
            vs.append(v)
    return np.array(ps), np.array(vs)


@pytest.mark.parametrize("mode, n", [("centralised", 2), ("centralised", 4), ("decentralised", 2),
                                     ("decentralised", 3)])
def test_pairs_stay_apart_from_random_safe_starts(mode, n):
    """From random safe starts (h ≥ 0 for every pair) to antipodal goals, no pair comes closer
    than Dₛ − TOL.  (Decentralised with 4 or more robots crossing the middle, a robot's shares can
    become infeasible — see the sandwich test — and its safe stop is not certified.)"""
    rng = np.random.default_rng(100 + n)
    p, v = safe_starts(rng, 12, n)
    goal = -p + rng.normal(0, 0.05, p.shape)  # swapped through the middle
    _, _, unfiltered, _ = simulate(None, p, v, goal, T=10.0)
    assert unfiltered < DS - 0.2  # the nominal law alone collides
    f = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, mode=mode, cutoff=CUTOFF)
    pf, _, dmin, _ = simulate(f, p, v, goal, T=10.0)
    assert dmin >= DS - TOL
    s = f.stats
    assert s.filtered > 0 and s.infeasible == 0 and s.stopped == 0
    assert s.min_pair_gap >= -TOL
    assert np.median(np.linalg.norm(pf - goal, axis=-1)) < 0.1  # and most robots still get there


def test_a_centralised_crowd_of_six_stays_apart():
    rng = np.random.default_rng(7)
    n = 6
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    p = 2.0 * np.stack((np.cos(ang), np.sin(ang)), -1)[None] + rng.normal(0, 0.15, (8, n, 2))
    v = rng.normal(0, 0.2, (8, n, 2))
    goal = -p
    f = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, cutoff=CUTOFF)
    _, _, dmin, _ = simulate(f, p, v, goal, T=10.0)
    assert dmin >= DS - TOL
    assert f.stats.qp_solves > 0 and f.stats.infeasible == 0  # components of several constraints


@pytest.mark.parametrize("mode", ["centralised", "decentralised"])
def test_robots_keep_off_a_circle_and_a_wall(mode):
    rng = np.random.default_rng(8)
    B = 6
    obstacles = (Circle((0.0, 0.0), 0.6), Wall((0.0, -1.5), (0.0, 1.0)))
    # robot 0 heads for a goal behind the circle, robot 1 for one beyond the wall
    p = np.array([[-3.0, 0.0], [2.0, 1.0]]) + rng.normal(0, 0.1, (B, 2, 2))
    v = np.array([[0.8, 0.0], [0.0, -0.8]]) + rng.normal(0, 0.05, (B, 2, 2))
    goal = np.array([[3.0, 0.0], [2.0, -4.0]]) + rng.normal(0, 0.02, (B, 2, 2))
    f = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, mode=mode, cutoff=CUTOFF, obstacles=obstacles)
    assert np.min(clearance(p, obstacles, DS / 2)) > 0
    _, _, _, cmin = simulate(f, p, v, goal, T=8.0)
    assert cmin >= -TOL
    p_nom, _, _, _ = simulate(None, p, v, goal, T=8.0)
    assert np.min(clearance(p_nom, obstacles, DS / 2)) < -1.0  # the nominal ends inside the wall
    assert f.stats.min_clearance < 0.05  # the filtered robots did come close


#: two discs 0.4 m apart (< Dₛ) on either side of the origin
SQUEEZE = (Circle((0.0, 1.2), 1.0), Circle((0.0, -1.2), 1.0))


@pytest.mark.parametrize("mode", ["centralised", "decentralised"])
def test_an_infeasible_robot_gets_the_safe_stop_and_is_counted(mode):
    """Robot 0 squeezed between two discs 0.4 m apart (< Dₛ): both constraints demand it
    accelerate away, in opposite directions.  Robot 1 is far away and untouched."""
    f = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, mode=mode, obstacles=SQUEEZE)
    p = np.array([[[0.0, 0.0], [10.0, 5.0]]])
    v = np.array([[[0.6, 0.0], [0.0, 0.3]]])
    u_hat = np.array([[[0.3, 0.1], [0.2, -0.1]]])
    u, step = f.apply(state_from_planar(p, v), u_hat)
    assert isinstance(step, FilterStep)
    assert step.infeasible.tolist() == [[True, False]] and step.stopped.tolist() == [[True, False]]
    np.testing.assert_allclose(u[0, 0], [-ACC, 0.0], atol=1e-12)  # −a v/‖v‖, not û
    np.testing.assert_array_equal(u[0, 1], u_hat[0, 1])
    assert f.stats.infeasible == 1 and f.stats.stopped == 1
    # at rest the safe stop is the linear brake −a v/stop_speed
    u, _ = f.apply(state_from_planar(p, np.array([[[0.01, 0.0], [0.0, 0.0]]])), u_hat)
    np.testing.assert_allclose(u[0, 0], [-ACC * 0.01 / f.stop_speed, 0.0], atol=1e-12)
    assert f.stats.infeasible == 2 and f.stats.stopped == 2 and f.stats.calls == 2


def test_a_stopped_robot_is_a_constant_for_its_neighbours():
    """Centralised: robot 0 is infeasible (squeezed) and frozen at its safe stop; robot 1,
    approaching it, still satisfies the pair constraint with robot 0's u held fixed."""
    f = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, obstacles=SQUEEZE, bias=0.0)
    p = np.array([[[0.0, 0.0], [0.9, 0.0]]])
    v = np.array([[[0.5, 0.0], [-0.8, 0.0]]])
    u_hat = np.array([[[0.0, 0.0], [-1.0, 0.0]]])
    u, step = f.apply(state_from_planar(p, v), u_hat)
    assert step.stopped.tolist() == [[True, False]]
    np.testing.assert_allclose(u[0, 0], [-ACC, 0.0])
    _, n, b = pair_barrier(p[0, 1] - p[0, 0], v[0, 1] - v[0, 0], 2 * ACC, DS, GAMMA)
    assert n @ (u[0, 1] - u[0, 0]) >= b - 1e-9  # robot 1 as the pair's i
    assert n @ (u_hat[0, 1] - u[0, 0]) < b - 0.1  # and it had to act: its nominal violates it
    assert f.stats.infeasible == 1 and f.stats.iterations >= 2


def test_a_sandwiched_robot_is_infeasible_only_for_the_decentralised_filter():
    """Robots 0 and 2 close in on robot 1 from both sides.  Centralised: the outer robots brake,
    feasible.  Decentralised: robot 1's shares of both pair constraints point in opposite
    directions with positive bounds, so it has no feasible u and gets the safe stop."""
    p = np.array([[[-0.8, 0.0], [0.0, 0.0], [0.8, 0.0]]])
    v = np.array([[[0.6, 0.0], [0.02, 0.0], [-0.6, 0.0]]])
    u_hat = np.zeros((1, 3, 2))
    X = state_from_planar(p, v)
    h, _, b = pair_barrier(p[0, :2] - p[0, 1:], v[0, :2] - v[0, 1:], 2 * ACC, DS, GAMMA)
    assert np.all(h >= 0) and np.all(b > 0)  # safe, and both pairs must accelerate apart
    central, step = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, bias=0.0).apply(X, u_hat)
    assert not step.infeasible.any()
    assert central[0, 0, 0] < 0 < central[0, 2, 0]
    dec = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, bias=0.0, mode="decentralised")
    u, step = dec.apply(X, u_hat)
    assert step.infeasible.tolist() == [[False, True, False]] and step.stopped.tolist() == [[False, True, False]]
    np.testing.assert_allclose(u[0, 1], [-ACC * 0.02 / dec.stop_speed, 0.0])  # below stop_speed: linear
    assert dec.stats.infeasible == 1 and dec.stats.stopped == 1


@pytest.mark.parametrize("mode", ["centralised", "decentralised"])
def test_the_right_hand_rule_breaks_the_symmetric_deadlock(mode):
    p = np.array([[[-2.0, 0.0], [2.0, 0.0]]])
    v = np.zeros_like(p)
    goal = p[:, ::-1].copy()
    stuck = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, mode=mode, cutoff=CUTOFF, bias=0.0)
    pf, vf, dmin, _ = simulate(stuck, p, v, goal, T=15.0)
    assert dmin >= DS - TOL
    assert np.all(np.linalg.norm(pf - goal, axis=-1) > 2.0)  # stopped face to face: a deadlock
    assert np.max(np.abs(vf)) < 0.01 and np.all(pf[..., 1] == 0.0)
    passing = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, mode=mode, cutoff=CUTOFF, bias=0.05)
    pf, _, dmin, _ = simulate(passing, p, v, goal, T=15.0)
    assert dmin >= DS - TOL
    assert np.all(np.linalg.norm(pf - goal, axis=-1) < 0.01)  # they passed each other


def test_the_bias_pushes_each_robot_to_its_right():
    f = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, bias=0.1)
    p = np.array([[[-0.4, 0.0], [0.4, 0.0]]])
    v = np.zeros_like(p)
    # both pushed towards each other hard enough to violate the pair's condition: the filter acts,
    # and the push (perpendicular to the line of centres, which the projection does not touch) shows
    u_hat = np.array([[[5.0, 0.0], [-5.0, 0.0]]])
    u, step = f.apply(state_from_planar(p, v), u_hat)
    h0 = np.sqrt(2 * 2 * ACC * DS)
    h = np.sqrt(2 * 2 * ACC * (0.8 - DS))
    push = 0.1 * ACC * (1 - h / h0)
    np.testing.assert_allclose(u[0, :, 1], [-push, push], atol=1e-12)  # robot 1 faces +x to robot 2: right is −y
    assert step.active.all()  # against the unperturbed û
    f0 = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, bias=0.0)
    u, step = f0.apply(state_from_planar(p, v), u_hat)
    np.testing.assert_allclose(u[0, :, 1], 0.0, atol=1e-15)
    # a nominal that keeps the barrier is never perturbed: a formation at rest stays as it is
    still = np.zeros((1, 2, 2))
    u, step = f.apply(state_from_planar(p, v), still)
    assert not step.active.any() and np.all(u == 0)


def test_the_decentralised_neighbours_are_the_k_nearest():
    rng = np.random.default_rng(9)
    p = rng.uniform(0, 3, (1, 120, 2))
    f = SafetyFilter(radius=0.1, acceleration=ACC, mode="decentralised", cutoff=0.6, max_neighbours=3)
    owner, other = f._nearest(p)
    idx, truncated = nearest(p[0], 3, 0.6)
    got = {(int(i), int(j)) for i, j in zip(owner, other)}
    ref = {(i, int(j)) for i in range(120) for j in idx[i] if j >= 0}
    assert got == ref and truncated > 0
    assert f.stats.truncated == truncated


def test_constraint_diagnostics_and_stats():
    f = SafetyFilter(radius=DS, acceleration=(1.0, 2.0), gain=GAMMA, cutoff=2.0, obstacles=(Circle((0, 5), 1.0),))
    p = np.array([[[0.0, 0.0], [1.8, 0.0]]])
    v = np.array([[[1.5, 0.0], [-1.5, 0.0]]])  # closing fast near the cutoff
    u, step = f.apply(state_from_planar(p, v), np.zeros((1, 2, 2)))
    s = f.stats
    assert isinstance(s, FilterStats)
    assert s.calls == 1 and s.constraints == 1 and s.closed_form == 1 and s.far_active == 1
    assert s.min_pair_gap == pytest.approx(1.8 - DS)
    assert s.min_clearance == pytest.approx(5.0 - 1.0 - DS / 2)
    assert len(s.wall_times) == 1 and s.wall_times[0] > 0
    # least squares splits the pair's correction equally; the bias push scales with aᵢ
    np.testing.assert_allclose(u[0, 0, 0], -u[0, 1, 0])
    np.testing.assert_allclose(u[0, :, 1] / np.array([1.0, 2.0]), [-0.05, 0.05])  # h < 0: the full push
    d = s.to_dict()
    assert d["calls"] == 1 and d["min_clearance"] == pytest.approx(3.75) and isinstance(d["wall_times"], list)
    assert step.to_dict() == {"shape": [1, 2], "active": 2, "infeasible": 0, "stopped": 0}
    assert f.to_dict()["obstacles"] == [{"kind": "circle", "center": [0.0, 5.0], "radius": 1.0}]
    f.reset()
    assert f.stats.calls == 0 and f.stats.wall_times == () and f.stats.min_pair_gap == np.inf
    assert f == SafetyFilter(radius=DS, acceleration=(1.0, 2.0), gain=GAMMA, cutoff=2.0,
                             obstacles=(Circle((0, 5), 1.0),))
    with pytest.raises(ValueError, match="3 robots"):
        f.apply(np.zeros((1, 3, 4)), np.zeros((1, 3, 2)))


@pytest.mark.parametrize("kwargs, field", [
    ({"radius": 0.0}, "radius"), ({"radius": float("nan")}, "radius"),
    ({"acceleration": -1.0}, "acceleration"), ({"acceleration": [1.0, 0.0]}, "acceleration"),
    ({"gain": 0.0}, "gain"), ({"cutoff": 0.3}, "cutoff"), ({"mode": "central"}, "mode"),
    ({"obstacles": [(0, 0)]}, "obstacles"), ({"max_neighbours": 0}, "max_neighbours"),
    ({"stop_speed": 0.0}, "stop_speed"), ({"bias": -0.1}, "bias"),
])
def test_validation_names_the_field(kwargs, field):
    args = {"radius": DS, "acceleration": ACC, **kwargs}
    with pytest.raises(ValueError, match=f"`{field}"):
        SafetyFilter(**args)


def test_obstacle_validation_and_clearance():
    with pytest.raises(ValueError, match="`radius`"):
        Circle((0, 0), 0.0)
    with pytest.raises(ValueError, match="`center`"):
        Circle((0, float("inf")), 1.0)
    with pytest.raises(ValueError, match="`normal`.*non-zero"):
        Wall((0, 0), (0, 0))
    w = Wall((0, 1), (0, -2))
    assert w.normal == (0.0, -1.0) and w.to_dict()["kind"] == "wall"
    p = np.array([[[0.0, -1.0], [3.0, 0.5]]])
    got = clearance(p, (Circle((3, 0), 0.2), w), 0.25)
    np.testing.assert_allclose(got, [[min(np.hypot(3, 1) - 0.45, 2 - 0.25), min(0.5 - 0.45, 0.5 - 0.25)]])
    assert np.all(clearance(p, (), 0.25) == np.inf)


@pytest.mark.parametrize("n", [10, 100, 1000])
def test_on_a_swarm_every_condition_holds_at_the_returned_u(n):
    """A jittered grid (spacing 2Dₛ) moving in a common direction with random nominals: at the
    filter's u every pair condition within the cutoff holds (rebuilt here from all pairs by brute
    force, not from the filter's lists), and robots whose conditions û already kept are untouched."""
    from cortege.safety.neighbours import pairs_brute

    rng = np.random.default_rng(n)
    side = int(np.ceil(np.sqrt(n)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n] * 2.0 * DS
    p = grid + rng.uniform(-0.4, 0.4, (n, 2)) * DS
    v = np.array([1.0, 0.3]) + rng.normal(0, 0.15, (n, 2))
    u_hat = rng.normal(0, 3.0, (n, 2))
    f = SafetyFilter(radius=DS, acceleration=ACC, cutoff=1.5, bias=0.0)
    u, step = f.apply(state_from_planar(p, v)[None], u_hat[None])
    u = u[0]
    i, j = pairs_brute(p, 1.5)
    _, nv, b = pair_barrier(p[i] - p[j], v[i] - v[j], 2 * ACC, DS, f.gain)
    slack = np.sum(nv * (u[i] - u[j]), axis=-1) - b
    assert not step.infeasible.any()
    assert slack.min() >= -1e-7 * (1 + np.abs(b).max())
    before = np.sum(nv * (u_hat[i] - u_hat[j]), axis=-1) - b
    assert (before < 0).any() and step.active[0].sum() > 0  # the nominals did violate some
    # a robot in no violated pair may still move (its neighbours' solution reaches it), but one with no
    # pair at all within the cutoff is returned unchanged
    alone = ~np.isin(np.arange(n), np.concatenate((i, j)))
    np.testing.assert_array_equal(u[alone], u_hat[alone])


@pytest.mark.parametrize("mode", ["centralised", "decentralised"])
def test_coincident_robots_are_pushed_apart_deterministically(mode):
    X = np.zeros((1, 3, 4))
    f = SafetyFilter(radius=DS, acceleration=ACC, gain=GAMMA, mode=mode, bias=0.0)
    u1, step = f.apply(X, np.zeros((1, 3, 2)))
    u2, _ = f.apply(X, np.zeros((1, 3, 2)))
    np.testing.assert_array_equal(u1, u2)
    assert np.all(np.isfinite(u1)) and step.active.all() and not step.infeasible.any()
    # every pair separates along its fallback direction at least as fast as the barrier asks
    from cortege.safety.filter import coincident_direction

    for i, j in ((0, 1), (0, 2), (1, 2)):
        n = coincident_direction(np.array(i), np.array(j))
        b = GAMMA * np.sqrt(2 * 2 * ACC * DS)  # h = −√(2αDₛ), no motion
        assert n @ (u1[0, i] - u1[0, j]) >= b - 1e-9


def test_a_filter_without_a_cutoff_sees_pairs_as_far_as_their_speeds_need():
    # head-on at 1 m/s each, 2 m apart: h = √(2·2·1.6) − 2 > 0 but the barrier binds; the fixed 4·Dₛ
    # = 1.6 m would not even see the pair
    X = np.array([[[-1.0, 0.0, 0.0, 1.0], [1.0, 0.0, np.pi, 1.0]]])
    fixed = SafetyFilter(radius=0.4, acceleration=1.0, cutoff=1.6)
    u, step = fixed.apply(X, np.zeros((1, 2, 2)))
    assert not step.active.any()
    grown = SafetyFilter(radius=0.4, acceleration=1.0)
    u, step = grown.apply(X, np.zeros((1, 2, 2)))
    closing = 2.0
    need = 0.4 + max(1.2, closing ** 2 / 4.0 + closing / 1.0)
    assert grown.effective_cutoff == pytest.approx(need)
    assert step.active.all() and u[0, 0, 0] < 0 < u[0, 1, 0]
    # b = −γh − α nᵀΔv/s: the pair's correction, split evenly, closes the constraint exactly
    s = np.sqrt(2 * 2.0 * (2.0 - 0.4))
    b = -(s - 2.0) + 2.0 * 2.0 / s
    assert u[0, 1, 0] - u[0, 0, 0] == pytest.approx(b, rel=1e-9)
    # it never shrinks: slower robots later keep the larger cutoff
    grown.apply(X * np.array([1, 1, 1, 0.1]), np.zeros((1, 2, 2)))
    assert grown.effective_cutoff == pytest.approx(need)
