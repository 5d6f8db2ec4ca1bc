"""Figures: long lines are thinned without losing what a figure shows (cortege.plots.thin_lines); the
formation figures show the formation (in the leader's moving frame, and to scale on the path), every
legend numbers robots as the dataset does, and the reference is drawn above the paths."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import xarray as xr
from matplotlib.collections import PathCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure

import cortege
from cortege import plots
from cortege.analysis.formation_view import formation_targets, formation_view, frame_heading
from cortege.plots import thin_indices, thin_lines
from cortege.reproduce import load_example_scenario
from cortege.reproduce.beyond import column as column_scenario


def _buckets(n: int, buckets: int) -> np.ndarray:
    return np.linspace(0, n, buckets + 1).astype(np.int64)


def test_thin_indices_keep_every_buckets_extremes_and_the_ends():
    rng = np.random.default_rng(1)
    n, buckets = 200_003, 997
    t = np.arange(n) * 0.5
    y = np.cumsum(rng.standard_normal(n))
    y[12_345] = 1e3  # a one-sample spike: striding would miss it
    x = np.cos(t / 300.0) * t  # a path whose x is not monotone
    idx = thin_indices(x, y, buckets)
    assert idx[0] == 0 and idx[-1] == n - 1 and np.all(np.diff(idx) > 0)  # in order, no repeats
    assert idx.size <= 6 * buckets
    edges = _buckets(n, buckets)
    kept = np.zeros(n, bool)
    kept[idx] = True
    for lo, hi in zip(edges[:-1], edges[1:]):
        for v in (x, y):
            seg = v[lo:hi]
            assert kept[lo + np.argmin(seg)] and kept[lo + np.argmax(seg)]
    assert 12_345 in idx


def test_thin_indices_leave_short_lines_and_keep_gaps():
    x = np.arange(100.0)
    assert np.array_equal(thin_indices(x, x, 50), np.arange(100))
    y = np.sin(np.arange(10_000.0))
    y[5_000] = np.nan  # matplotlib breaks the line at a gap: the gap must survive
    idx = thin_indices(np.arange(10_000.0), y, 100)
    assert 5_000 in idx and idx.size < 10_000


def test_thin_lines_thins_only_long_lines_and_keeps_their_range():
    fig = Figure()
    ax = fig.subplots()
    t = np.linspace(0, 1e4, 10**6)
    y = np.sin(t) * np.exp(-t / 5e3)
    (long_line,) = ax.plot(t, y)
    (short_line,) = ax.plot(t[:100], y[:100])
    assert thin_lines(fig, max_points=20_000) is fig
    xs, ys = long_line.get_data()
    assert 1_000 < xs.size <= 20_000
    assert ys.max() == y.max() and ys.min() == y.min() and xs[0] == t[0] and xs[-1] == t[-1]
    assert short_line.get_data()[0].size == 100


def test_marker_only_lines_are_left_whole_and_gaps_keep_their_edges():
    fig = Figure()
    ax = fig.subplots()
    t = np.arange(50_000.0)
    (dots,) = ax.plot(t, np.sin(t), ".", ls="none")
    y = np.sin(t / 100)
    y[20_000:20_010] = np.nan
    (line,) = ax.plot(t, y)
    thin_lines(fig, max_points=6_000)
    assert dots.get_data()[0].size == t.size
    xs = line.get_data()[0]
    assert xs.size < t.size and {19_999.0, 20_010.0} <= set(xs)  # the last point before, the first after


# --------------------------------------------------------------------------- formation figures (issue 15)


def _shortened(example: str, **simulation):
    sc = load_example_scenario(example)
    return sc.model_copy(update={"simulation": sc.simulation.model_copy(update=simulation)})


@pytest.fixture(scope="module")
def triangle():
    """Example 3.2 (a 2 m wedge shrinking to 1 m on a 135 m ramp) with 2 noise realisations."""
    return cortege.run(_shortened("3.2", batch=2))


@pytest.fixture(scope="module")
def column():
    """column-50: 50 robots 1 m apart behind a leader on a 30 m straight line."""
    return cortege.run("column-50")


def _circle_platoon(deviation=None, n=4, T=401, dt=0.1, radius=5.0, omega=0.1):
    """A synthetic platoon dataset: the leader on the circle (R cos ωt, R sin ωt), the followers at
    body-frame predecessor offsets d_b (x ahead, y left) turned with the heading ψ = ωt + π/2, each
    displaced from its place by ``deviation`` (n, 2), also in the body frame."""
    t = np.arange(T) * dt
    psi = omega * t + math.pi / 2
    d_b = np.array([[0.0, 0.0], [-1.0, 0.0], [-0.5, 0.8], [0.0, -1.6]])[:n]
    q = np.cumsum(d_b, axis=0) + (np.zeros((n, 2)) if deviation is None else deviation)
    c, s = np.cos(psi)[:, None], np.sin(psi)[:, None]
    lead = radius * np.column_stack((np.cos(omega * t), np.sin(omega * t)))
    p = lead[:, None, :] + np.stack((c * q[:, 0] - s * q[:, 1], s * q[:, 0] + c * q[:, 1]), axis=-1)
    d = np.stack((c * d_b[:, 0] - s * d_b[:, 1], s * d_b[:, 0] + c * d_b[:, 1]), axis=-1)  # world frame
    dims = ("time", "batch", "robot")
    return xr.Dataset(
        {"x": (dims, p[:, None, :, 0]), "y": (dims, p[:, None, :, 1]),
         "theta": (dims, np.broadcast_to(psi[:, None, None], (T, 1, n)).copy()),
         "v": (dims, np.full((T, 1, n), radius * omega)),
         "dx": (("time", "robot"), d[..., 0]), "dy": (("time", "robot"), d[..., 1]),
         "x_ref": ("time", lead[:, 0]), "y_ref": ("time", lead[:, 1])},
        coords={"time": t, "batch": [0], "robot": np.arange(1, n + 1)})


def test_the_moving_frame_holds_a_turning_shape_still_with_its_deviations():
    """On a circle the world offsets turn a full 4 rad; in the reference's heading frame the target
    is the body shape (x ahead, y to the left) at every instant, and a robot displaced by δ from its
    place is δ away from it, in the same direction."""
    delta = np.array([[0.0, 0.0], [0.03, 0.0], [0.0, -0.02], [-0.01, 0.04]])
    ds = _circle_platoon(delta)
    psi = 0.1 * ds["time"].values + math.pi / 2
    err = np.angle(np.exp(1j * (frame_heading(ds) - psi)))
    assert np.abs(err).max() < 1e-4  # second-order differences of the recorded reference path
    view = formation_view(ds, window=1.0)
    body = np.array([[0.0, 0.0], [-1.0, 0.0], [-1.5, 0.8], [-1.5, -0.8]])  # the offsets chained
    assert np.abs(view.target - body).max() < 1e-3
    assert np.abs(view.actual - view.target - delta).max() < 1e-3
    np.testing.assert_allclose(view.deviation()[200], np.linalg.norm(delta, axis=1), atol=1e-9)  # interior: exact
    assert view.to_dict()["max_deviation_m"][3] == pytest.approx(math.hypot(0.01, 0.04), abs=1e-4)
    # the leader's heading gives the same frame here (θ₁ = ψ)
    np.testing.assert_allclose(formation_view(ds, frame="leader").target[-1], body, atol=1e-12)


def test_a_headway_target_leaves_the_gap_h_v_behind_each_follower():
    ds = _circle_platoon()
    h = 0.7
    plain, head = formation_targets(ds), formation_targets(ds, headway=h)
    th, v = ds["theta"].values[:, 0], ds["v"].values[:, 0]
    gap = h * np.stack((v * np.cos(th), v * np.sin(th)), axis=-1)
    gap[:, 0] = 0.0
    np.testing.assert_allclose(head, plain - np.cumsum(gap, axis=1), atol=1e-12)
    assert np.linalg.norm(plain[:, 1] - head[:, 1], axis=-1) == pytest.approx(np.full(ds.sizes["time"], 0.35))


@pytest.mark.parametrize("change, message", [
    ({"window": 0.0}, r"`window` is the fraction of the run shown, 0 < window ≤ 1; got 0.0"),
    ({"member": 3}, r"`member` must be in 0..0; got 3"),
    ({"frame": "world"}, r"`frame` must be 'reference' or 'leader'; got 'world'"),
    ({"target": np.zeros((5, 4, 2))}, r"`target` must have shape \(time, robot, 2\) = \(401, 4, 2\); got \(5, 4, 2\)"),
])
def test_a_bad_formation_view_request_names_the_argument(change, message):
    with pytest.raises(ValueError, match=message):
        formation_view(_circle_platoon(), **change)


def test_a_formation_view_needs_a_platoon():
    ds = _circle_platoon().drop_vars(["dx", "dy"])
    with pytest.raises(ValueError, match=r"no desired offsets `dx`, `dy`.*needs a platoon run"):
        formation_view(ds)
    with pytest.raises(ValueError, match="at least two robots; this run has 1"):
        formation_view(_circle_platoon().isel(robot=[0]))


@pytest.mark.parametrize("run", ["triangle", "column"])
def test_the_distance_from_the_target_is_the_chained_position_error(run, request):
    """(3.4): pᵢ − pᵢ₋₁ − dⁱ = e_pⁱ, so robot k's distance from its target place is ‖Σ_{j=2..k} e_pʲ‖,
    computed here from the recorded errors independently of the frame; and it stays inside the sum
    of the certified envelopes of the robots ahead (Theorem 3.1)."""
    r = request.getfixturevalue(run)
    ds = r.dataset
    view = formation_view(ds)
    keep = ds["time"].values >= view.time[0]
    ep = np.stack((ds["ex"].values[keep, 0], ds["ey"].values[keep, 0]), axis=-1)[:, 1:]
    chained = np.linalg.norm(np.cumsum(ep, axis=1), axis=-1)
    np.testing.assert_allclose(view.deviation()[:, 1:], chained, rtol=1e-9, atol=1e-12)
    assert np.all(view.deviation()[:, 0] == 0.0)
    env_p = r.design.envelopes()[1][keep]
    assert np.all(view.deviation()[:, 1:] <= np.cumsum(env_p[:, 1:], axis=1) * (1 + 1e-9))


def test_the_triangle_seen_from_the_leader_is_the_one_metre_wedge(triangle):
    """Example 3.2's wedge (half-angle 30°) has shrunk to side 1 m: in the leader's heading frame the
    followers' places are (−√3/2, ±1/2), and each robot is within the steady-state errors of the robots
    ahead of it (triangle inequality over (3.4): ‖Σ e_p‖ ≤ Σ max ‖e_p‖, from cortege's metrics)."""
    fig = plots.formation_frame(triangle.dataset, "t")
    ax, dev_ax = fig.axes
    (goal,) = [ln for ln in ax.get_lines() if ln.get_gid() == "target"]
    target = np.column_stack(goal.get_data())
    np.testing.assert_allclose(target, [[0, 0], [-math.sqrt(3) / 2, 0.5], [-math.sqrt(3) / 2, -0.5]], atol=1e-9)
    robots = np.array([np.ravel(ln.get_data()) for ln in ax.get_lines() if ln.get_gid() == "robot"])
    tol = np.concatenate(([0.0], np.cumsum(triangle.metrics["steady_state_position_error"][1:])))
    dist = np.linalg.norm(robots - target, axis=1)
    assert np.all(dist <= tol + 1e-12), (dist, tol)
    assert tol[-1] < 0.02  # the run converged: robot 3 within 2 cm of its place in a 1 m triangle
    view = formation_view(triangle.dataset)
    np.testing.assert_allclose(robots, view.actual[-1], atol=1e-12)
    (worst,) = [ln for ln in dev_ax.get_lines() if ln.get_gid() == "deviation-max"]
    np.testing.assert_array_equal(worst.get_xdata(), [2, 3])
    np.testing.assert_allclose(worst.get_ydata(), view.deviation().max(axis=0)[1:])
    assert ax.get_aspect() == 1.0  # a triangle is drawn to scale


def test_a_column_seen_from_the_leader_is_a_line_with_its_cross_axis_stretched(column):
    fig = plots.formation_frame(column.dataset, "t")
    ax = fig.axes[0]
    (goal,) = [ln for ln in ax.get_lines() if ln.get_gid() == "target"]
    np.testing.assert_allclose(np.column_stack(goal.get_data()), np.column_stack((-np.arange(50.0), np.zeros(50))),
                               atol=1e-9)
    assert ax.get_aspect() == "auto" and "not to scale" in ax.get_ylabel()
    lo, hi = ax.get_ylim()
    lateral = formation_view(column.dataset).actual[..., 1]
    assert hi - lo < 0.1 * 49 and lo <= lateral.min() and hi >= lateral.max()  # the lateral wobble fills the view


def _robot_lines(ax):
    return [ln for ln in ax.get_lines() if ln.get_gid() != "reference" and ln.get_xdata().size > 100]


def test_the_reference_is_drawn_dashed_above_every_path(triangle):
    sc = load_example_scenario("2.1a")
    short = cortege.run(sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"t_final": 100.0})}))
    figs = [triangle.plot("formation"), short.plot("path"), short.plot("x_tracking"), short.plot("y_tracking")]
    robot_colours = {to_rgba(plots.robot_colour(i)) for i in range(10)}
    for fig in figs:
        ax = fig.axes[0]
        refs = [ln for ln in ax.get_lines() if ln.get_gid() == "reference"]
        paths = _robot_lines(ax) + [c for c in ax.collections if c.get_gid() == "paths"]
        assert len(refs) == 1 and paths
        assert refs[0].get_zorder() > max(p.get_zorder() for p in paths)
        assert refs[0].get_linestyle() == "--" and to_rgba(refs[0].get_color()) not in robot_colours
        assert "reference" in refs[0].get_label()


def test_formation_snapshots_are_on_the_path_and_enlarged_to_scale_when_tiny(triangle, column):
    ds = triangle.dataset
    fig = plots.formation_motion(ds, "t", instants=4)
    ax = fig.axes[0]
    x, y = ds["x"].values[:, 0], ds["y"].values[:, 0]
    idx = np.linspace(0, x.shape[0] - 1, 4).round().astype(int)
    snaps = [c for c in ax.collections if isinstance(c, PathCollection) and c.get_gid() == "snapshot"]
    assert len(snaps) == 4
    for c, k in zip(snaps, idx):
        np.testing.assert_array_equal(c.get_offsets(), np.column_stack((x[k], y[k])))
    links = [ln for ln in ax.get_lines() if ln.get_gid() == "snapshot-links"]
    assert len(links) == 4 and all(ln.get_zorder() > plots.PATH_ZORDER for ln in links)
    # a ≤ 3.5 m wedge on a 96 m ramp: four panels, one scale for all, each holding its instant's robots
    panels = [a for a in fig.axes if a.get_gid() == "snapshot-panel"]
    assert len(panels) == 4
    spans = {round(a.get_xlim()[1] - a.get_xlim()[0], 9) for a in panels} | {
        round(a.get_ylim()[1] - a.get_ylim()[0], 9) for a in panels}
    assert len(spans) == 1
    span = spans.pop()
    side0 = np.ptp(np.column_stack((x[0], y[0])), axis=0).max()
    assert side0 <= span <= 1.5 * side0  # drawn enlarged: the shape fills its panel
    for a, k in zip(panels, idx):
        assert a.get_aspect() == 1.0 and a.get_title() == f"t = {ds['time'].values[k]:.4g} s"
        (lo_x, hi_x), (lo_y, hi_y) = a.get_xlim(), a.get_ylim()
        assert np.all((lo_x < x[k]) & (x[k] < hi_x) & (lo_y < y[k]) & (y[k] < hi_y))
    # a 49 m column on an 80 m path is visible as it is: no panels
    fig = plots.formation_motion(column.dataset, "t")
    assert [a for a in fig.axes if a.get_gid() == "snapshot-panel"] == []
    assert sum(c.get_gid() == "snapshot" for c in fig.axes[0].collections) == 4


def _legend_entries(fig):
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is not None:
            yield from zip(leg.get_texts(), leg.legend_handles)


@pytest.mark.parametrize("run", ["triangle", "column"])
def test_every_legend_numbers_robots_as_the_dataset_does(run, request):
    """Robot k is "robot k" (robot 1 "robot 1 (leader)") in every figure, in the same colour; the
    numbers are the dataset's robot coordinate (relabelled here to 11.. to show they come from it)."""
    r = request.getfixturevalue(run)
    numbers = set(r.dataset["robot"].values.tolist())
    seen = set()
    for name, fig in r.figures().items():
        for text, handle in _legend_entries(fig):
            s = text.get_text()
            assert "follower" not in s, (name, s)
            assert "leader" not in s.replace("robot 1 (leader)", "").replace("the leader's", ""), (name, s)
            for first, last in re.findall(r"\brobots (\d+)–(\d+)", s):
                assert {int(first), int(last)} <= numbers, (name, s)
            for k in map(int, re.findall(r"\brobot (\d+)", s)):
                assert k in numbers, (name, s)
                seen.add(k)
                if hasattr(handle, "get_color") and re.match(r"^(‖u‖ |Θ̂ )?robot \d+( \(leader\))?$", s):
                    assert to_rgba(handle.get_color()) == to_rgba(plots.robot_colour(k - 1)), (name, s)
    assert {1, 2} <= seen
    relabelled = r.dataset.assign_coords(robot=r.dataset["robot"].values + 10)
    texts = [t.get_text() for t, _ in _legend_entries(plots.formation_motion(relabelled, "t"))]
    assert texts[0] == "robot 11 (leader)" and re.match(r"^robots? 12\b", texts[1])


def test_a_headway_column_is_drawn_against_its_gaps_not_the_standstill_offsets():
    """Under a constant time headway h the gap is dⁱ − h vⁱ (cortege.control.headway_error): a column
    1 m apart at standstill, at 1 m/s with h = 0.3 s, sits 1.3 m apart, and the frame view's targets
    say so; against the standstill offsets robot k would be (k − 1)·h·v = 0.3 (k − 1) m off."""
    r = cortege.run(column_scenario(8, {"policy": "headway", "headway": 0.3}, t_final=40.0))
    spacing, v = r.scenario.formation.start.spacing, r.dataset["v"].values[-1, 0]
    np.testing.assert_allclose(v, 1.0, atol=1e-9)
    ax = r.plot("formation_frame").axes[0]
    (goal,) = [ln for ln in ax.get_lines() if ln.get_gid() == "target"]
    k = np.arange(8)
    np.testing.assert_allclose(np.column_stack(goal.get_data()), np.column_stack((-k * (spacing + 0.3), 0 * k)),
                               atol=1e-9)
    robots = np.array([np.ravel(ln.get_data()) for ln in ax.get_lines() if ln.get_gid() == "robot"])
    assert np.abs(robots - np.column_stack(goal.get_data())).max() < 1e-6
    np.testing.assert_allclose(formation_view(r.dataset).deviation()[-1], 0.3 * k, atol=1e-6)


def _small_column(policy: dict) -> dict:
    return {"name": "column-3", "reference": {"kind": "ramp", "velocity": [0.5, 0.0]},
            "robots": [{"x": 0.2, "y": -0.1, "theta": 0.0, "v": 0.5}],
            "design": {"theorem": "2.1", "alpha": 0.2, "gain": [-4.0, -4.5]},
            "followers": {"theorem": "3.1", "alpha": 0.2, "gain": [-4.0, -4.5], "robust_term": False, "count": 2,
                          "spacing": policy},
            "formation": {"start": {"shape": "column", "spacing": 1.0}},
            "simulation": {"dt": 0.02, "t_final": 6.0, "record_interval": 0.1}}


def _dashed(fig) -> int:
    return sum(line.get_linestyle() == "--" for line in fig.axes[0].get_lines())


def test_figures_draw_only_the_bounds_that_apply():
    """A bound the verdict calls not applicable is never drawn as certified (RunResult.drawn_bounds):
    Chapter 3's envelopes apply to constant spacing, not to a headway policy's followers."""
    import cortege
    from cortege.analysis.checks import CHAIN_INPUT, CHAIN_POSITION

    constant = cortege.run(_small_column({"policy": "constant"}))
    headway = cortege.run(_small_column({"policy": "headway", "headway": 0.3}))
    for run in (constant, headway):
        rows = {(b.name, b.robot): b.applicable and not b.vacuous for b in run.verdict.bounds}
        assert run.drawn_bounds(CHAIN_POSITION).tolist() == [rows[(CHAIN_POSITION, r)] for r in (1, 2, 3)]
        assert run.drawn_bounds(CHAIN_INPUT).tolist() == [rows[(CHAIN_INPUT, r)] for r in (1, 2, 3)]
    # constant spacing without the robust term: robot 3's bound (186 m) exceeds the scenario's scale, vacuous
    assert constant.drawn_bounds(CHAIN_POSITION).tolist() == [True, True, False]
    assert headway.drawn_bounds(CHAIN_POSITION).tolist() == [True, False, False]
    assert _dashed(constant.plot("error_bounds")) == 2 and _dashed(headway.plot("error_bounds")) == 1
    note = [t.get_text() for t in headway.plot("error_bounds").axes[0].texts]
    assert any("no bound drawn for robot 2, robot 3" in t for t in note), note
    note = [t.get_text() for t in constant.plot("error_bounds").axes[0].texts]
    assert any("no bound drawn for robot 3:" in t for t in note), note
    assert headway.drawn_bounds("no such bound").tolist() == [False, False, False]


def _shipped(name: str, **changes) -> dict:
    """A shipped scenario as a dict, with ``changes`` (``section={key: value}``) merged in."""
    import tomllib

    from cortege.scenario import shipped_path

    d = tomllib.loads(shipped_path(name).read_text(encoding="utf-8"))
    for section, values in changes.items():
        d.setdefault(section, {}).update(values)
    return d


def _labels(fig) -> list[str]:
    return [line.get_label() for line in fig.axes[0].get_lines()]


def test_the_noise_figure_draws_no_bound_the_verdict_calls_not_applicable():
    """v_min = 1 m/s makes the speed floor act: every bound of Example 2.2 is not applicable, so
    the Monte-Carlo figure draws neither (2.33) nor Lemma 2.1's envelope, and says so."""
    import cortege
    from cortege.analysis.checks import LEMMA_2_1, STEADY_2_33

    run = cortege.run(_shipped("example-2.2", simulation={"v_min": 1.0, "batch": 20, "t_final": 20.0}))
    assert not any(b.applicable for b in run.verdict.bounds)
    assert run.drawn_bounds(STEADY_2_33.format("x"), LEMMA_2_1).tolist() == [False]
    fig = run.plot("noise_monte_carlo")
    assert not any(("(2.33)" in lab or "Lemma 2.1" in lab or "noise support" in lab) for lab in _labels(fig))
    assert any("no bound drawn for robot 1" in t.get_text() for t in fig.axes[0].texts)
    shipped = cortege.run(_shipped("example-2.2", simulation={"batch": 20, "t_final": 20.0}))
    assert sum(("(2.33)" in lab or "Lemma 2.1" in lab) for lab in _labels(shipped.plot("noise_monte_carlo"))) == 2


def test_a_switching_delayed_run_draws_the_dwell_radius_not_4_14():
    """Under switching offsets Theorem 4.1's (4.14) does not hold across switches: the figure draws
    the radius that applies, (4.29) (dwell 100 s, jumps of 2 cm so that it is not vacuous), the
    scalars' bound is the same number, and none is drawn where it is vacuous (jumps of 2√2 m);
    without switching, (4.14) is drawn."""
    import cortege

    small = [[[1.0, -1.0]], [[1.02, -1.0]], [[1.0, -1.02]]]
    run = cortege.run(_shipped("example-4.2", formation={"dwell": 100.0, "targets": small, "start": [[1.0, -1.0]]},
                               simulation={"t_final": 300.0}))
    row = run.checks.robots[1]
    eq, value = row.radius_that_applies()
    assert eq == "(4.29)" and not row.radius_vacuous and run.scalars()["bound"] == value
    labels = _labels(run.plot("error_envelope"))
    assert f"robot 2: radius (4.29) = {value:.3g}" in labels and not any("(4.14)" in lab for lab in labels)

    big = cortege.run(_shipped("example-4.2", formation={"dwell": 100.0}, simulation={"t_final": 300.0}))
    assert big.checks.robots[1].radius_vacuous
    assert not any("radius" in lab for lab in _labels(big.plot("error_envelope")))

    plain = cortege.run("example-4.1")
    eq, value = plain.checks.robots[1].radius_that_applies()
    assert eq == "(4.14)" and f"robot 2: radius (4.14) = {value:.3g}" in _labels(plain.plot("error_envelope"))


def test_a_noisy_delayed_run_draws_the_leaders_noisy_envelope():
    import cortege
    from cortege.analysis.checks import NOISY_LEADER_ENVELOPE

    run = cortege.run(_shipped("example-4.1", noise={"kind": "uniform", "position": [0.0, 1e-4],
                                                     "velocity": [0.0, 1e-3]}, simulation={"t_final": 20.0}))
    leader = [b for b in run.verdict.bounds if b.robot == 1]
    assert [b.name for b in leader] == [NOISY_LEADER_ENVELOPE]
    assert leader[0].applicable and not leader[0].vacuous and run.drawn_bounds(NOISY_LEADER_ENVELOPE)[0]
    assert any(lab.startswith("robot 1 (leader): certified") for lab in _labels(run.plot("error_envelope"))) \
        == bool(run.drawn_bounds(NOISY_LEADER_ENVELOPE)[0])
