"""A run folder describes one run: RunResult.write never leaves a previous run's summary.json or
report.html beside new files, and report.html embeds no animation it did not make."""

import pytest

import cortege
from cortege import report_html


@pytest.fixture(scope="module")
def result():
    return cortege.run({"name": "short", "reference": {"kind": "circle", "radius": 2.0, "angular_rate": 0.2},
                        "robots": [{"x": 2.5, "y": 0.0, "theta": 1.5, "v": 0.3}],
                        "design": {"theorem": "2.1", "alpha": 0.2, "gain": [-1.0, -1.5]},
                        "simulation": {"dt": 0.05, "t_final": 4.0, "record_interval": 0.1}})


def test_an_earlier_runs_animation_is_not_embedded(result, tmp_path):
    stale = tmp_path / "animation.gif"
    stale.write_bytes(b"GIF89a" + b"\0" * 64)  # left by another run
    result.write(tmp_path, figures=False)
    text = (tmp_path / "report.html").read_text(encoding="utf-8")
    assert "data:image/gif" not in text and "animation.gif" not in text
    # asked for explicitly (cortege run --animate does), it is embedded
    report_html.write_run_report(tmp_path, result, stale, figures={})
    assert "data:image/gif" in (tmp_path / "report.html").read_text(encoding="utf-8")


def test_a_failed_report_leaves_no_summary_of_another_run(result, tmp_path, monkeypatch):
    (tmp_path / "summary.json").write_text('{"scenario": "an earlier run"}')
    (tmp_path / "report.html").write_text("<p>an earlier run</p>")

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(report_html, "write_run_report", fail)
    with pytest.raises(OSError, match="disk full"):
        result.write(tmp_path, figures=False)
    assert (tmp_path / "run.nc").is_file()  # this run's data, but not marked complete
    assert not (tmp_path / "summary.json").exists() and not (tmp_path / "report.html").exists()
    monkeypatch.undo()
    paths = result.write(tmp_path, figures=False)
    assert [p.name for p in paths] == ["run.nc", "report.html", "summary.json"]
