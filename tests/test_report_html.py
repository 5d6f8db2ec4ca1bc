"""report.html: one self-contained page per run and per reproduction (cortege.report_html), checked
as text and, in headless Chromium, as a browser renders it."""

from __future__ import annotations

import base64
import html
import os
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path

import pytest
from matplotlib.figure import Figure

import cortege
from cortege import report_html as R
from cortege.analysis import verdict as V
from cortege.plots import save_figure
from cortege.reproduce import load_example_scenario
from cortege.reproduce.report import VERDICTS, Comparison, ExampleReport, write_report

PNG = b"\x89PNG\r\n\x1a\n"
GIF_SIZE = (64, 48)


class _Tags(HTMLParser):
    """Every start tag with its attributes, and the text of the page."""

    def __init__(self, text: str):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.text: list[str] = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))

    def handle_data(self, data):
        self.text.append(data)

    def all(self, tag: str) -> list[dict]:
        return [a for t, a in self.tags if t == tag]


def _decoded(uri: str, mime: str) -> bytes:
    prefix = f"data:{mime};base64,"
    assert uri.startswith(prefix), uri[:40]
    return base64.b64decode(uri[len(prefix):], validate=True)


def _gif(path: Path, frames: int = 3) -> Path:
    from PIL import Image

    images = [Image.new("RGB", GIF_SIZE, (40 * k, 120, 200 - 40 * k)) for k in range(frames)]
    images[0].save(path, save_all=True, append_images=images[1:], duration=100, loop=0)
    return path


@pytest.fixture(scope="module")
def short_run():
    """Example 2.1(a) over 100 s instead of 500 (the thesis gain, Theorem 2.2)."""
    sc = load_example_scenario("2.1a")
    return cortege.run(sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"t_final": 100.0})}))


# --------------------------------------------------------------------------- the verdict's colour
def _verdicts():
    ok = V.CertificateCheck("Theorem 2.1", True)
    bad = V.CertificateCheck("Theorem 2.1", False, "solver status infeasible")
    holds = V.check("‖e‖ within the envelope", 1, [0.1, 0.2], [1.0, 1.0])
    broken = V.check("‖e‖ within the envelope", 1, [0.1, 2.0], [1.0, 1.0])
    idle = V.check("‖e‖ within the envelope", 2, [0.1], [1.0], reasons=["an input limit was active"])
    vacuous = V.check("‖e‖ within the envelope", 3, [0.1], [50.0], scale=1.0)
    return {
        "ok": [V.Verdict.build([ok], [holds]), V.Verdict.build([ok], [holds, vacuous])],
        "warn": [V.Verdict.build([ok], [holds, idle])],
        "fail": [V.Verdict.build([bad], [holds]), V.Verdict.build([ok], [broken]),
                 V.Verdict.build([ok], [holds], alarms=["COLLISION: two robots came 0.1 m inside Dₛ = 0.5 m"]),
                 V.Verdict.build([ok], [holds], alarms=["DEADLOCK: 2 robot(s) stuck away from their goals"])],
    }


def test_the_verdict_colour_is_one_rule_read_from_the_verdict_or_its_headline():
    for status, verdicts in _verdicts().items():
        for v in verdicts:
            assert v.status == status, v.headline()
            block = R.verdict_block(v.headline(), status)
            fg, bg = R.VERDICT_COLOURS[status]
            assert f"color:{fg};background:{bg}" in block and f"data-status='{status}'" in block


# --------------------------------------------------------------------------- a run's page
def test_a_run_report_is_one_self_contained_page(short_run):
    page = R.run_report_html(short_run)
    tags = _Tags(page)
    assert not tags.all("script") and not tags.all("link") and "@import" not in page and "url(" not in page
    for tag, attrs in tags.tags:
        for key in ("src", "href"):
            assert key not in attrs or attrs[key].startswith(("data:", "#")), (tag, attrs[key][:60])
    imgs = tags.all("img")
    assert [a["alt"] for a in imgs] == list(short_run.figure_makers()) == ["x_tracking", "y_tracking", "velocity_error",
                                                                          "path", "u_norm", "error_envelope"]
    for a in imgs:
        png = _decoded(a["src"], "image/png")
        w, h = R.png_size(png)
        assert png.startswith(PNG) and (w, h) == (640, 400)  # 6.4 × 4.0 in at the report's 100 dpi
    (verdict,) = [a for t, a in tags.tags if a.get("id") == "verdict"]
    assert verdict["data-status"] == "ok" and short_run.verdict.headline() in page
    assert page.index("id='verdict'") < page.index("<h2>Certificates")  # the verdict is first


def test_the_bound_table_shows_each_certified_bound_beside_the_simulated_value(short_run):
    v = short_run.verdict
    rows = R.bound_rows(v)
    assert len(rows) == len(v.bounds) == 2
    for row, b in zip(rows, v.bounds):
        assert row[0] == str(b.robot) and row[1] == html.escape(b.name) and b.status in row[2]
        assert row[4].startswith(f"{b.comparison.bound_max:.4g}") and row[5].startswith(f"{b.comparison.measured_max:.4g}")
        assert row[6].startswith(f"{b.comparison.allowance:.2g}")  # the comparison's own allowance
        assert float(row[7]) == pytest.approx(b.comparison.ratio, rel=1e-2) and float(row[7]) <= 1.0
    page = R.run_report_html(short_run, figures={})
    for row in rows:
        assert "".join(f"<td class='num'>{c}</td>" if j in (3, 4, 5, 6, 7) else f"<td>{c}</td>"
                       for j, c in enumerate(row[:8])) in page
    # every section of summary.json but the header and the verdict, folded
    sections = [k for k in short_run.summary() if k not in ("cortege_version", "scenario", "thesis", "description",
                                                             "verdict")]
    assert re.findall(r"<details><summary>([^<]+)</summary>", page) == sections
    assert "<img" not in page  # figures={} shows none


def test_written_figures_are_embedded_as_written_and_an_animation_is_found(short_run, tmp_path):
    written = short_run.write_figures(tmp_path)
    _gif(tmp_path / "animation.gif")
    assert R.written_figures(tmp_path, short_run) == written
    path = R.write_run_report(tmp_path, short_run, figures=R.written_figures(tmp_path, short_run))
    assert path == tmp_path / "report.html" and not list(tmp_path.glob(".report.html.*"))  # atomic: no part left
    tags = _Tags(path.read_text(encoding="utf-8"))
    figures = {a["alt"]: _decoded(a["src"], "image/png") for a in tags.all("img") if a.get("id") != "animation"}
    assert figures == {n: p.read_bytes() for n, p in written.items()}
    (anim,) = [a for a in tags.all("img") if a.get("id") == "animation"]
    assert _decoded(anim["src"], "image/gif") == (tmp_path / "animation.gif").read_bytes()


def test_an_mp4_is_a_video_and_a_huge_animation_is_linked_not_embedded(short_run, tmp_path, monkeypatch):
    mp4 = tmp_path / "animation.mp4"
    mp4.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(64))
    page = R.run_report_html(short_run, mp4, figures={})
    (video,) = _Tags(page).all("video")
    assert _decoded(video["src"], "video/mp4") == mp4.read_bytes() and "controls" in video
    monkeypatch.setattr(R, "MAX_EMBED_BYTES", 10)
    gif = _gif(tmp_path / "animation.gif")
    (anim,) = _Tags(R.run_report_html(short_run, gif, figures={}, base=tmp_path)).all("img")
    assert anim["src"] == "animation.gif"  # next to the report: a file, never a network address


@pytest.mark.parametrize("name, error, message", [
    ("animation.avi", ValueError, r"animation = '.*animation\.avi': cannot show a \.avi file; give a \.gif, \.mp4, "
                                  r"\.webm file"),
    ("missing.gif", FileNotFoundError, r"animation = '.*missing\.gif': no such file; write it first"),
])
def test_a_bad_animation_names_the_argument(short_run, tmp_path, name, error, message):
    if name.endswith(".avi"):
        (tmp_path / name).write_bytes(b"x")
    with pytest.raises(error, match=message):
        R.run_report_html(short_run, tmp_path / name, figures={})


def test_the_notebook_fragment_keeps_what_the_notebook_showed(short_run):
    page = R.run_fragment(short_run)
    assert page.count("<img ") == len(short_run.figure_makers()) == 6
    assert short_run.verdict.headline() in page and "max_u_norm" in page and "id=" not in page


# --------------------------------------------------------------------------- the reproduction page
def _tiny_png(path: Path, text: str) -> Path:
    fig = Figure(figsize=(2, 1.5))
    fig.subplots().set_title(text)
    return save_figure(fig, path)


def _reports(out: Path) -> list[ExampleReport]:
    _tiny_png(out / "9.1" / "path.png", "path")
    _tiny_png(out / "9.1" / "formation_frame.png", "frame")  # written but not listed
    _tiny_png(out / "9.2" / "u.png", "u")
    rows = (Comparison("decay rate", "0.04", "0.04", "matched"),
            Comparison("steady-state error", "1e-5", "2.3e-6", "differs", "the printed value does not follow"),
            Comparison("margin", "—", "0.36 s", "beyond"))
    return [ExampleReport("9.1", "Example 9.1", rows, {"the path": "path.png", "a lost figure": "lost.png"},
                          ("a note",), verdict="CERTIFIED — every bound applies and holds", status="ok"),
            ExampleReport("9.2", "Example 9.2", rows[:1], {"input": "u.png"},
                          verdict="CERTIFIED, but a certified bound was VIOLATED: robot 2: ‖u‖ …", status="fail")]


def test_the_reproduction_page_shows_every_example_row_and_figure(tmp_path):
    assert R.VERDICTS == VERDICTS
    reports = _reports(tmp_path)
    write_report(tmp_path, reports)  # report.md, report.json and report.html together
    assert {p.name for p in tmp_path.iterdir() if p.is_file()} == {"report.md", "report.json", "report.html"}
    page = (tmp_path / "report.html").read_text(encoding="utf-8")
    tags = _Tags(page)
    (top,) = [a for t, a in tags.tags if a.get("id") == "verdict"]
    assert top["data-status"] == "fail"  # example 9.2 violated a bound
    assert [a["data-status"] for t, a in tags.tags if a.get("id", "").startswith("verdict-")] == ["ok", "fail"]
    assert "2 examples: 2 matched, 1 differs, 1 beyond" in page
    imgs = {a["alt"]: _decoded(a["src"], "image/png") for a in tags.all("img")}
    assert imgs == {"path.png": (tmp_path / "9.1" / "path.png").read_bytes(),
                    "formation_frame.png": (tmp_path / "9.1" / "formation_frame.png").read_bytes(),
                    "u.png": (tmp_path / "9.2" / "u.png").read_bytes()}
    assert "<figcaption>the path</figcaption>" in page and "1 more figures this example wrote" in page
    assert "figure file missing: " in page and "lost.png" in page
    for v, colour in R.ROW_COLOURS.items():
        assert f"color:{colour}'>{v}</span>" in page
    assert "the printed value does not follow" in page and "<p>a note</p>" in page


# --------------------------------------------------------------------------- in a browser
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def browser():
    """Debian's Chromium driven by playwright (never a downloaded browser); skipped when either is
    missing, unless CORTEGE_REQUIRE_BROWSER=1 (CI), where that fails."""
    required = os.environ.get("CORTEGE_REQUIRE_BROWSER") == "1"
    exe = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    missing = ("no chromium on PATH nor /usr/bin/chromium: install Debian's chromium (apt-get install chromium)"
               if exe is None else "playwright is not installed: pip install 'cortege[test]' (playwright drives "
                                    "the system chromium; do not download a browser)" if sync_playwright is None else "")
    if missing:
        if required:
            pytest.fail(f"CORTEGE_REQUIRE_BROWSER=1 but {missing}")
        pytest.skip(missing)
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        yield b
        b.close()


def _open(browser, path: Path, shot: Path):
    """Open ``path`` as a user would (file://), and return what happened: the page's images
    (complete, natural size), console errors, page errors, every URL requested; a full-page
    screenshot is saved to ``shot``."""
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    errors, requests = [], []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("request", lambda r: requests.append(r.url))
    page.goto(path.resolve().as_uri(), wait_until="load")
    images = page.evaluate("Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth, i.naturalHeight])")
    verdict = page.locator("#verdict")
    colour = verdict.evaluate("e => getComputedStyle(e).color")
    visible = verdict.is_visible()
    page.screenshot(path=str(shot), full_page=True)
    page.close()
    return images, errors, requests, visible, colour


def _rgb(hex_colour: str) -> str:
    return "rgb({}, {}, {})".format(*(int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)))


def _screenshot_ok(shot: Path, min_kb: int) -> None:
    data = shot.read_bytes()
    assert data.startswith(PNG) and len(data) > min_kb * 1024, len(data)


@pytest.mark.slow
def test_a_run_report_renders_in_chromium_with_nothing_fetched(browser, tmp_path):
    sc = load_example_scenario("3.2")  # a platoon with noise: the bounds table, the formation figures
    run = cortege.run(sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"batch": 2})}))
    out = tmp_path / "run"
    run.write_figures(out)
    _gif(out / "animation.gif")
    report = R.write_run_report(out, run, figures=R.written_figures(out, run))
    images, errors, requests, visible, colour = _open(browser, report, tmp_path / "run.png")
    names = list(run.figure_makers())
    assert [i[0] for i in images] == ["animation.gif"] + names and "formation_frame" in names
    assert all(complete and w > 0 and h > 0 for _, complete, w, h in images), images
    assert images[0][2:] == list(GIF_SIZE)
    assert errors == []
    assert requests and all(u.startswith(("data:", "file:")) for u in requests), requests
    assert visible and colour == _rgb(R.VERDICT_COLOURS[run.verdict.status][0])
    _screenshot_ok(tmp_path / "run.png", 200)


@pytest.mark.slow
def test_the_reproduction_report_of_example_2_1a_renders_in_chromium(browser, tmp_path):
    from click.testing import CliRunner

    from cortege.cli import main

    res = CliRunner().invoke(main, ["reproduce", "--only", "2.1a", "--out", str(tmp_path / "repro")],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.output
    report = tmp_path / "repro" / "report.html"
    written = sorted(p.name for p in (tmp_path / "repro" / "2.1a").glob("*.png"))
    images, errors, requests, visible, colour = _open(browser, report, tmp_path / "repro.png")
    assert sorted(i[0] for i in images) == written and len(written) >= 8  # every figure reproduce wrote
    assert all(complete and w > 0 and h > 0 for _, complete, w, h in images), images
    assert errors == [] and all(u.startswith(("data:", "file:")) for u in requests), (errors, requests)
    assert visible and colour == _rgb(R.VERDICT_COLOURS["ok"][0])
    _screenshot_ok(tmp_path / "repro.png", 200)


def test_a_long_run_folds_its_notes_and_bound_checks_under_their_counts():
    run = cortege.run("column-50")  # 50 robots: 150 bound checks, 53 of them vacuous, each a note
    v = run.verdict
    page = R.run_report_html(run, figures={})
    notes = page[page.index("<h2>Notes</h2>"):page.index("<h2>Certificates</h2>")]
    assert len(v.notes) > R.NOTES_SHOWN
    shown, folded = notes.split("<details>")
    assert shown.count("<li>") == R.NOTES_SHOWN and folded.count("<li>") == len(v.notes) - R.NOTES_SHOWN
    assert f"<summary>{len(v.notes) - R.NOTES_SHOWN} more notes</summary>" in notes
    counts: dict[str, int] = {}
    for b in v.bounds:
        counts[b.status] = counts.get(b.status, 0) + 1
    assert counts["vacuous"] == 53
    summary = f"{len(v.bounds)} bound checks: " + ", ".join(f"{n} {s}" for s, n in counts.items())
    assert f"<details open><summary>{summary}</summary>" in page
    assert page.count("<tr><td>") >= len(v.bounds) + 50  # the bound rows, and one row per robot in summary.json's tables
