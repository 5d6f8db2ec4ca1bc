"""Animations (cortege.animation, cortege.frames, cortege.video): frame count and timing read back
from the files, robots where the run put them, the follow view, the reading plan, the writers, and
every refusal."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import xarray as xr
from matplotlib import colormaps
from PIL import Image

import cortege
from cortege import animation as A
from cortege import frames as F
from cortege import video

SMALL = (384, 288)  # frames of the tests (multiples of 16)
LEADER_RGB = np.array([214, 38, 41])  # the leader's red (0.84, 0.15, 0.16)

#: a 3-robot wedge (leader at the origin, followers at (−0.866, ±0.5) m) moving at 0.5 m/s along x for
#: 4 s, past one obstacle, with a safety filter: every layer an animation draws
TINY = """
name = "tiny-wedge"
description = "A 3-robot wedge at 0.5 m/s past one obstacle (a test run)."
[reference]
kind = "ramp"
velocity = [0.5, 0.0]
[[robots]]
x = 0.0
y = 0.0
[design]
theorem = "2.1"
alpha = 1.0
gain = [-1.0, -2.0]
[followers]
theorem = "3.1"
alpha = 1.0
gain = [-1.0, -2.0]
count = 2
robust_term = false
[formation]
frame = "leader"
start = { shape = "wedge", spacing = 1.0 }
[safety]
radius = 0.4
acceleration = 1.0
compare = false
[[obstacles]]
kind = "circle"
center = [1.5, 1.5]
radius = 0.3
[simulation]
dt = 0.01
t_final = 4.0
record_interval = 0.05
v_min = 0.05
"""


@pytest.fixture(scope="module")
def tiny():
    return cortege.run(TINY)


def _frames(path) -> list[np.ndarray]:
    with Image.open(path) as im:
        out = []
        for k in range(im.n_frames):
            im.seek(k)
            out.append(np.asarray(im.convert("RGB")).astype(int))
    return out


def _blob(rgb: np.ndarray, colour, tol: float = 25.0, close: int = 0) -> tuple[int, np.ndarray]:
    """Size and (column, row) centroid of the largest connected patch of pixels within ``tol`` of
    ``colour`` (a robot's triangle, not the legend's small marker of the same colour); ``close``:
    first close gaps of that many pixels (grid lines seen through a translucent disc)."""
    from scipy import ndimage

    mask = np.linalg.norm(rgb - np.asarray(colour), axis=-1) < tol
    if close:
        mask = ndimage.binary_closing(mask, np.ones((3, 3), bool), iterations=close)
    labels, count = ndimage.label(mask)
    if count == 0:
        return 0, np.full(2, np.nan)
    sizes = ndimage.sum(np.ones_like(labels), labels, index=np.arange(1, count + 1))
    rows, cols = np.nonzero(labels == 1 + int(np.argmax(sizes)))
    return rows.size, np.array([cols.mean(), rows.mean()])


def _centroid(rgb: np.ndarray, colour, tol: float = 25.0) -> np.ndarray:
    size, centre = _blob(rgb, colour, tol)
    assert size > 20, f"the largest patch of colour {colour} has only {size} pixels"
    return centre


# --------------------------------------------------------------------------- the files
@pytest.mark.parametrize("fps", [10, 25])
def test_a_gif_has_one_frame_per_step_of_speed_over_fps_each_shown_for_1000_over_fps_ms(tiny, tmp_path, fps):
    a = A.animate(tiny, tmp_path / "run.gif", fps=fps, speed=1.0, size=SMALL)
    expected = int(4.0 * fps) + 1  # t = 0, 1/fps, …, 4 s
    assert a.frames == expected and a.time_span == (0.0, 4.0) and a.format == "gif"
    with Image.open(tmp_path / "run.gif") as im:
        assert im.format == "GIF" and im.size == SMALL and im.n_frames == expected
        durations = []
        for k in range(im.n_frames):
            im.seek(k)
            durations.append(im.info["duration"])
        assert im.info["loop"] == 0
    assert durations == [1000 / fps] * expected
    assert a.to_dict()["frames"] == expected


def test_the_robots_are_drawn_where_the_run_put_them(tiny, tmp_path):
    """Scale-free checks in pixels: the leader moves along +x at a constant rate (0.5 m/s: equal
    steps in equal times, no vertical drift), and the wedge keeps its shape, the followers at
    (−0.866, ±0.5) m from the leader, so |Δrow| / |Δcolumn| = tan 30° with equal scales."""
    A.animate(tiny, tmp_path / "run.gif", fps=10, speed=1.0, size=SMALL)
    frames = _frames(tmp_path / "run.gif")
    assert np.abs(frames[0] - frames[-1]).sum() > 0  # the markers move
    lead = [_centroid(frames[k], LEADER_RGB) for k in (0, 20, 40)]  # t = 0, 2, 4 s
    step1, step2 = lead[1] - lead[0], lead[2] - lead[1]
    assert step1[0] > 40 and abs(step1[0] - step2[0]) < 2.0, (step1, step2)  # uniform motion to the right
    assert abs(step1[1]) < 1.5 and abs(step2[1]) < 1.5
    cmap = colormaps["viridis"]
    for k in (0, 40):
        left = _centroid(frames[k], np.array(cmap(0.45)[:3]) * 255) - _centroid(frames[k], LEADER_RGB)
        right = _centroid(frames[k], np.array(cmap(0.9)[:3]) * 255) - _centroid(frames[k], LEADER_RGB)
        assert left[0] < 0 and right[0] < 0 and left[1] < 0 < right[1]  # behind; robot 2 above (+y), 3 below
        for d in (left, right):
            assert abs(abs(d[1]) / abs(d[0]) - np.tan(np.pi / 6)) < 0.06, d
        # 1 m of spacing is the leader's 2 s of travel: the same number of pixels
        assert abs(np.hypot(*left) - step1[0]) < 0.06 * step1[0]


def test_follow_keeps_the_leader_in_the_middle_of_a_fixed_window(tiny, tmp_path):
    A.animate(tiny, tmp_path / "follow.gif", fps=10, speed=1.0, follow=True, size=SMALL)
    A.animate(tiny, tmp_path / "whole.gif", fps=10, speed=1.0, size=SMALL)
    follow = [_centroid(f, LEADER_RGB) for f in _frames(tmp_path / "follow.gif")[::10]]
    whole = [_centroid(f, LEADER_RGB) for f in _frames(tmp_path / "whole.gif")[::10]]
    assert np.ptp(np.array(follow), axis=0).max() < 1.5, follow
    assert np.ptp(np.array(whole)[:, 0]) > 100, whole  # the same leader crosses the whole view


def test_an_mp4_is_a_valid_file_with_the_frames_asked_for(tiny, tmp_path):
    import imageio_ffmpeg

    a = A.animate(tiny, tmp_path / "run.mp4", fps=10, speed=1.0, size=SMALL)
    data = (tmp_path / "run.mp4").read_bytes()
    assert data[4:8] == b"ftyp" and len(data) > 5_000  # an ISO base media file
    frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(tmp_path / "run.mp4"))
    assert frames == a.frames == 41 and seconds == pytest.approx(4.1, abs=0.01)
    assert not list(tmp_path.glob(".*part"))  # written atomically


def test_mp4_without_imageio_ffmpeg_says_what_to_install(tiny, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # `import imageio_ffmpeg` now fails
    with pytest.raises(video.VideoUnavailable, match=r"pip install 'cortege\[video\]'"):
        A.animate(tiny, tmp_path / "run.mp4")
    assert not list(tmp_path.iterdir())
    A.animate(tiny, tmp_path / "run.gif", fps=10, size=SMALL)  # a GIF needs only Pillow


def test_every_gif_frame_is_the_frame_drawn_for_its_time(tiny, tmp_path):
    """The GIF's frame k (a changed rectangle over frame k − 1, in the global palette) against a still
    drawn on its own at t_k (its own palette): the same picture to the quantisation of colours."""
    A.animate(tiny, tmp_path / "run.gif", fps=10, speed=1.0, size=SMALL)
    frames = _frames(tmp_path / "run.gif")
    for k in (0, 7, 23, 40):
        with Image.open(A.still(tiny, tmp_path / f"{k}.png", t=k / 10, fps=10, speed=1.0, size=SMALL)) as im:
            alone = np.asarray(im.convert("RGB")).astype(int)
        diff = np.abs(frames[k] - alone).max(axis=-1)
        assert diff.max() <= 60 and (diff > 30).mean() < 1e-3, (k, diff.max(), (diff > 30).mean())


def test_a_still_is_a_small_palette_png_of_one_frame(tiny, tmp_path):
    path = A.still(tiny, tmp_path / "frame.png", t=2.0, size=SMALL)
    with Image.open(path) as im:
        assert im.format == "PNG" and im.mode == "P" and im.size == SMALL
        rgb = np.asarray(im.convert("RGB")).astype(int)
    end = np.asarray(Image.open(A.still(tiny, tmp_path / "end.png", size=SMALL)).convert("RGB")).astype(int)
    assert _centroid(end, LEADER_RGB)[0] > _centroid(rgb, LEADER_RGB)[0] + 40  # 2 s later, 1 m further
    assert path.stat().st_size < 150_000


# --------------------------------------------------------------------------- sources
def test_a_run_folder_animates_like_the_result_and_reads_its_verdict(tiny, tmp_path):
    tiny.write(tmp_path / "run", figures=False)
    a = A.animate(tmp_path / "run", tmp_path / "folder.gif", fps=10, speed=1.0, size=SMALL)
    b = A.animate(tiny, tmp_path / "result.gif", fps=10, speed=1.0, size=SMALL)
    assert a.frames == b.frames == 41 and a.notes == b.notes == ()
    with A.open_scene(tmp_path / "run") as scene:  # the verdict from summary.json, the rest from run.nc
        assert scene.headline == tiny.verdict.headline() and scene.status == tiny.verdict.status
        assert scene.name == "tiny-wedge" and scene.safety_radius == 0.4
        assert scene.obstacles == tuple(o.build() for o in tiny.scenario.obstacles) and scene.notes == ()
    fa, fb = _frames(tmp_path / "folder.gif"), _frames(tmp_path / "result.gif")
    assert all(np.array_equal(x, y) for x, y in zip(fa, fb))  # the same animation, pixel for pixel
    # the obstacle: a disc of 0.35 grey at α = 0.8 on white, of radius 0.3 m against the wedge's 1 m
    # spacing: π·(0.3·spacing in pixels)² pixels, centred (1.5, 1.5) m from the leader's start
    first = fb[0]
    spacing_px = np.hypot(*(_centroid(first, LEADER_RGB)
                            - _centroid(first, np.array(colormaps["viridis"](0.45)[:3]) * 255)))
    disc, centre = _blob(first, (122, 122, 122), tol=20, close=2)
    assert disc == pytest.approx(np.pi * (0.3 * spacing_px) ** 2, rel=0.1)
    np.testing.assert_allclose((centre - _centroid(first, LEADER_RGB)) / spacing_px, [1.5, -1.5], atol=0.08)
    bare = A.animate(tiny, tmp_path / "bare.gif", fps=10, speed=1.0, size=SMALL, obstacles=())
    rows, cols = np.indices(first.shape[:2])
    inside = np.hypot(cols - centre[0], rows - centre[1]) < 0.8 * 0.3 * spacing_px
    grey = [np.linalg.norm(f[inside] - 122, axis=-1) < 20 for f in (first, _frames(bare.path)[0])]
    assert grey[0].mean() > 0.8 and grey[1].mean() < 0.05  # obstacles=() overrides: none drawn


def test_obstacles_of_a_recorded_run_come_from_its_scenario_its_summary_or_the_shipped_scenario_it_names(tiny):
    tiny_obstacles = tuple(o.build() for o in tiny.scenario.obstacles)
    assert F._recorded_safety(tiny.dataset.attrs) == (tiny_obstacles, 0.4, ())
    sc = cortege.load_scenario("wedge-obstacles")
    listed = {"safety": {"radius": 0.4, "min_obstacle_clearance_m": 0.1,
                         "obstacles": [{"kind": "circle", "center": [1.0, 2.0], "radius": 0.5},
                                       {"kind": "wall", "point": [0.0, -3.0], "normal": [0.0, 2.0]}]}}
    obstacles, radius, notes = F._recorded_safety({}, listed)
    assert [o.to_dict() for o in obstacles] == [{"kind": "circle", "center": [1.0, 2.0], "radius": 0.5},
                                                {"kind": "wall", "point": [0.0, -3.0], "normal": [0.0, 1.0]}]
    assert (radius, notes) == (0.4, ())
    # a run.nc from before scenario_toml: the shipped scenario it names, if it is that scenario
    named = {"scenario": "wedge-obstacles", "description": sc.description,
             "safety": {"radius": 0.4, "min_obstacle_clearance_m": 0.1}}
    obstacles, radius, notes = F._recorded_safety({}, named)
    assert obstacles == tuple(o.build() for o in sc.obstacles) and len(obstacles) == 5 and radius == 0.4
    assert notes == ("obstacles drawn from the shipped scenario 'wedge-obstacles' (the run recorded none)",)
    other = named | {"description": "my own wedge"}  # same name, another scenario: nothing is guessed
    assert F._recorded_safety({}, other) == ((), 0.4, ("the run had obstacles, but neither run.nc nor summary.json "
                                                       "lists them: none drawn",))
    assert F._recorded_safety({}, {"safety": {"radius": 0.4, "min_obstacle_clearance_m": None}}) == ((), 0.4, ())
    assert F._recorded_safety({}, {}) == ((), None, ())
    broken = F._recorded_safety({"scenario_toml": "name = 'x'\n"}, named)
    assert broken[0] == tuple(o.build() for o in sc.obstacles)
    assert broken[2][0].startswith("the run's recorded scenario does not load here (scenario text: robots: required "
                                   "field is missing")


def test_a_bare_dataset_and_a_batch_member(tiny):
    ds = tiny.dataset
    shifted = ds.copy(deep=True)
    shifted["x"] = shifted["x"] + 3.0
    batch = xr.concat([ds, shifted], dim="batch", data_vars="minimal", coords="minimal")
    batch = batch.assign_coords(batch=[0, 1])
    times = F.frame_times(ds["time"].values, 10, 1.0)
    f0, f1 = F.sample_frames(batch, times, 0), F.sample_frames(batch, times, 1)
    np.testing.assert_allclose(f1.x, f0.x + 3.0, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(f1.y, f0.y)
    assert f0.chain and f0.path.shape[-1] == 2
    with A.open_scene(batch) as scene:  # no verdict; the obstacles and Dₛ from the recorded scenario
        assert scene.headline is None and scene.status is None and scene.name == "tiny-wedge"
        assert scene.obstacles == tuple(o.build() for o in tiny.scenario.obstacles) and scene.safety_radius == 0.4


# --------------------------------------------------------------------------- frames (pure)
def test_frame_times_and_interpolation_against_numpy():
    t = np.linspace(0.0, 4.0, 81)
    times = F.frame_times(t, 10, 1.0)
    np.testing.assert_allclose(times, np.arange(41) * 0.1, rtol=0, atol=1e-12)
    assert F.frame_times(t, 20, 3.0).size == int(4.0 / 0.15) + 1  # 27: the last frame at 3.9 s, not past 4
    assert F.frame_times(t, 10, 0.00201).size == 19901 <= A.MAX_FRAMES  # the speed a refusal suggests fits
    rng = np.random.default_rng(7)
    x = np.cumsum(rng.normal(size=(81, 3)), axis=0)
    query = rng.uniform(0, 4, 50)
    i, w = F.bracket(t, query)
    got = F.interpolate(x[i], x[i + 1], w)
    for r in range(3):
        np.testing.assert_allclose(got[:, r], np.interp(query, t, x[:, r]), rtol=0, atol=1e-12)
    # headings along the shorter arc: halfway between 3.1 and −3.1 rad is ±π, not 0
    mid = F.interpolate(np.array([[3.1]]), np.array([[-3.1]]), np.array([0.5]), angle=True)
    assert abs(abs(mid[0, 0]) - np.pi) < 1e-12
    quarter = F.interpolate(np.array([[3.1]]), np.array([[-3.1]]), np.array([0.25]), angle=True)
    assert quarter[0, 0] == pytest.approx(3.1 + 0.25 * (2 * np.pi - 6.2), abs=1e-12)


def test_only_the_samples_around_the_frames_are_read(monkeypatch):
    """A long run (10⁵ samples) animated in 41 frames reads 2 samples per frame and variable, and a
    reference path thinned to at most REFERENCE_POINTS + 1 points."""
    T, n = 100_001, 2
    t = np.linspace(0.0, 1000.0, T)
    ds = xr.Dataset({v: (("time", "batch", "robot"), np.zeros((T, 1, n))) for v in ("x", "y", "theta")}
                    | {"x_ref": ("time", t * 0.1), "y_ref": ("time", np.zeros(T))}, coords={"time": t})
    read = []
    real = F._load

    def spy(ds_, name, member, index):
        read.append((name, index.size))
        return real(ds_, name, member, index)

    monkeypatch.setattr(F, "_load", spy)
    frames = F.sample_frames(ds, F.frame_times(t, 10, 250.0), 0)
    assert frames.x.shape == (41, n)
    sizes = dict()
    for name, size in read:
        sizes.setdefault(name, []).append(size)
    assert all(max(sizes[v]) <= 2 * 41 for v in ("x", "y", "theta"))
    assert max(sizes["x_ref"]) <= F.REFERENCE_POINTS + 1 and frames.path.shape[0] <= F.REFERENCE_POINTS + 1


def test_markers_trails_and_grid_steps():
    v = F.triangles(np.array([1.0]), np.array([2.0]), np.array([np.pi / 2]), 1.0)
    np.testing.assert_allclose(v[0, 0], [1.0, 2.6], atol=1e-12)  # the apex 0.6 L ahead, along θ = 90°
    np.testing.assert_allclose(v[0].mean(axis=0), [1.0, 2.0 - 0.2 / 3], atol=1e-12)
    x = np.arange(10.0)[:, None] * np.ones((1, 2))
    seg = F.trail_segments(x, np.zeros_like(x), k=9, stride=2, points=4, bands=2)
    assert seg.shape == (2 * 2, 3, 2)  # 2 robots × 2 bands, 3 points each
    np.testing.assert_array_equal(seg[0, :, 0], [9, 7, 5])  # robot 1, newest band
    np.testing.assert_array_equal(seg[1, :, 0], [5, 3, 1])  # its older band, joined to the newer
    early = F.trail_segments(x, np.zeros_like(x), k=1, stride=2, points=4, bands=2)
    np.testing.assert_array_equal(early[0, :, 0], [1, 0, 0])  # clipped at frame 0
    assert [A.nice_step(s) for s in (6.0, 10.0, 17.0, 100.0, 0.3)] == [1.0, 2.0, 2.5, 20.0, 0.05]


def test_the_gif_writer_round_trips_every_frame_exactly(tmp_path):
    """Frames written as changed rectangles over the previous one (and an unchanged frame as one
    pixel) decode, through Pillow's reader, to exactly the palette images written."""
    rng = np.random.default_rng(3)
    frames = []
    for k in range(12):
        f = np.full((48, 64, 4), 255, np.uint8)
        f[5:15, 3 + 4 * k: 13 + 4 * k, :3] = (200, 30, 40)
        f[30:40, 50 - 3 * k: 58 - 3 * k, :3] = (20, 120, 200)
        frames.append(f)
    frames.insert(6, frames[5].copy())  # an unchanged frame
    frames[-1][::7, ::5, :3] = rng.integers(0, 255, (7, 13, 3))  # a scattered change
    palette = video.palette_from(frames)
    writer = video.GifWriter(tmp_path / "w.gif", (64, 48), 25, palette)
    for f in frames:
        writer.write(f)
    writer.close()
    expected = [np.asarray(video._rgb_image(f).quantize(palette=palette, dither=Image.Dither.NONE).convert("RGB"))
                for f in frames]
    got = _frames(tmp_path / "w.gif")
    assert len(got) == len(frames) == writer.frames
    for k, (g, e) in enumerate(zip(got, expected)):
        np.testing.assert_array_equal(g, e, err_msg=f"frame {k}")


# --------------------------------------------------------------------------- refusals
@pytest.mark.parametrize("kwargs, message", [
    ({"path": "run.avi"}, r"`path` \S+/run.avi: an animation is a .gif \(Pillow\) or an .mp4 \(pip install "
                          r"'cortege\[video\]'\); got the suffix '.avi'"),
    ({"path": "run"}, "got no suffix"),
    ({"fps": 30}, r"`fps` = 30: a GIF cannot play that exactly .*; choose `fps` in 1, 2, 4, 5, 10, 20, 25, 50, or "
                  r"write an .mp4"),
    ({"fps": 0}, r"`fps` must be finite and > 0; got 0 \(frames per second, e.g. 20\)"),
    ({"fps": float("nan")}, "`fps` must be finite and > 0"),
    ({"path": "run.mp4", "fps": 500}, "`fps` = 500: an MP4 here plays at most 120 frames per second"),
    ({"speed": -1.0}, "`speed` must be finite and > 0; got -1.0 \\(simulated seconds per second"),
    ({"member": 1}, r"`member` = 1, but the run has 1 batch member \(0\)"),
    ({"member": True}, r"`member` = True, but the run has 1 batch member"),
    ({"speed": 1e-4}, r"400001 frames \(4 s shown at `speed` = 0.0001 and `fps` = 10\); at most 20000: raise `speed` "
                      r"\(e.g. to 0.00201\) or lower `fps`"),
    ({"window": 0.0, "follow": True}, "`window` must be finite and > 0"),
    ({"window": 5.0}, "`window` sets the width of the view that follows the formation; give `follow` with it"),
    ({"trail": -1.0}, "`trail` must be finite and ≥ 0"),
    ({"size": (400, 300)}, r"`size` must be \(width, height\) in whole pixels, each a multiple of 16"),
])
def test_bad_arguments_are_refused_naming_the_argument_before_anything_is_written(tiny, tmp_path, kwargs, message):
    kwargs = {"path": "run.gif", "fps": 10} | kwargs
    path = tmp_path / kwargs.pop("path")
    with pytest.raises(A.AnimationError, match=message) as info:
        A.animate(tiny, path, **kwargs)
    assert isinstance(info.value, ValueError) and isinstance(info.value, cortege.CortegeError)
    assert not list(tmp_path.iterdir())


def test_bad_sources_are_refused(tmp_path):
    with pytest.raises(A.AnimationError, match=r"`source` .*missing does not exist; write a run folder with "
                                               r"`cortege run SCENARIO --out"):
        A.animate(tmp_path / "missing", tmp_path / "x.gif")
    (tmp_path / "empty").mkdir()
    with pytest.raises(A.AnimationError, match="empty has no run.nc"):
        A.animate(tmp_path / "empty", tmp_path / "x.gif")
    with pytest.raises(A.AnimationError, match="animate takes a run's result .*; got int"):
        A.animate(42, tmp_path / "x.gif")
    with pytest.raises(A.AnimationError, match="has no `theta`"):
        A.animate(xr.Dataset({"x": (("time",), [0.0]), "y": (("time",), [0.0])}, coords={"time": [0.0]}),
                  tmp_path / "x.gif")
    with pytest.raises(A.AnimationError, match="a still is a .png"):
        A.still(tmp_path / "missing", tmp_path / "x.gif")


# --------------------------------------------------------------------------- the CLI
@pytest.mark.slow
def test_cortege_run_animate_and_cortege_animate_on_its_folder(tmp_path):
    from click.testing import CliRunner

    from cortege.cli import main

    scenario = tmp_path / "tiny.toml"
    scenario.write_text(TINY, encoding="utf-8")
    out = tmp_path / "run"
    res = CliRunner().invoke(main, ["run", str(scenario), "--out", str(out), "--no-figures", "--animate"])
    assert res.exit_code == 0, res.output
    assert f"wrote {out / 'animation.gif'}: 81 frames at 20 fps, 1× real time, t = 0–4 s" in res.output
    with Image.open(out / "animation.gif") as im:  # 4 s in real time at 20 fps, 768 × 576
        assert (im.n_frames, im.size, im.info["duration"]) == (81, A.SIZE, 50)
    assert {p.name for p in out.iterdir()} >= {"run.nc", "summary.json", "animation.gif"}
    assert not list(out.glob("*.png")) and not list(out.glob(".*part"))  # --no-figures kept; nothing half-written

    res = CliRunner().invoke(main, ["animate", str(out), "--out", str(tmp_path / "a.mp4"), "--fps", "10", "--follow"])
    assert res.exit_code == 0, res.output
    assert "41 frames at 10 fps" in res.output
    assert (tmp_path / "a.mp4").read_bytes()[4:8] == b"ftyp"

    for args, message in [
        (["animate", str(tmp_path / "nowhere"), "--out", "x.gif"], "`RUN_DIR` "),
        (["animate", str(out), "--out", str(tmp_path / "a.webm")], "`--out` "),
        (["animate", str(out), "--out", str(tmp_path / "a.gif"), "--fps", "30"], "choose `--fps` in 1, 2, 4"),
        (["animate", str(out), "--out", str(tmp_path / "a.gif"), "--member", "2"], "`--member` = 2"),
        (["animate", str(out), "--out", str(tmp_path / "a.gif"), "--speed", "0"], "`--speed` must be"),
    ]:
        res = CliRunner().invoke(main, args)
        assert res.exit_code == 2 and message in res.output and "Traceback" not in res.output, res.output
    assert not (tmp_path / "a.gif").exists() and not (tmp_path / "a.webm").exists()


def test_an_output_that_cannot_be_written_is_refused_before_drawing(tmp_path):
    from cortege.animation import check_path
    from cortege.errors import CortegeError

    (tmp_path / "afile").write_text("")
    with pytest.raises(CortegeError, match=r"`--out` .*afile is a file, not a folder; choose another `--out`"):
        check_path(tmp_path / "afile" / "x.gif", name="--out")
    assert check_path(tmp_path / "new" / "x.gif", name="--out")[1] == "gif"  # a folder yet to be made is fine
    assert not (tmp_path / "new").exists()


def test_the_verdict_colour_of_an_older_summary_is_derived_by_the_same_rule():
    from cortege.analysis.verdict import status_of
    from cortege.frames import _older_status

    assert _older_status({}) is None
    for v in ({"certified": False, "bounds_hold": None, "bounds": [], "bounds_applicable": True},
              {"certified": True, "bounds_hold": True, "bounds": [1], "bounds_applicable": False},
              {"certified": True, "bounds_hold": False, "bounds": [1], "bounds_applicable": True},
              {"certified": True, "bounds_hold": True, "bounds": [1], "bounds_applicable": True, "alarms": ["x"]},
              {"certified": True, "bounds_hold": True, "bounds": [1], "bounds_applicable": True}):
        assert _older_status(v) == status_of(v["certified"], v["bounds_hold"], bool(v.get("alarms")), bool(v["bounds"]),
                                             v["bounds_applicable"])
    assert [_older_status({"certified": c, "bounds_hold": h, "bounds": [1], "bounds_applicable": a})
            for c, h, a in ((False, None, True), (True, True, False), (True, False, True), (True, True, True))] \
        == ["fail", "warn", "fail", "ok"]
