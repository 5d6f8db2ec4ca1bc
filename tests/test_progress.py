import io
import logging

import pytest

from cortege.progress import PlainProgress, progress


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _run(total, steps, clock, stream, per_step, **kw):
    """Report ``total`` units in ``steps`` updates, the clock advancing ``per_step`` s per update."""
    with progress(total, "simulate", stream=stream, clock=clock, tty=False, **kw) as bar:
        for _ in range(steps):
            clock.t += per_step
            bar.update(total // steps)
    return stream.getvalue().splitlines()


def test_off_a_terminal_a_plain_line_every_interval_and_a_last_one():
    clock, out = FakeClock(), io.StringIO()
    lines = _run(10_000_000, 100, clock, out, per_step=0.3)  # 30 s in all: a line every 5 s
    assert all(line.startswith("simulate: ") and "\r" not in line for line in lines)
    assert len(lines) == 6  # at 5.1, 10.2, … 25.5 s (each ≥ 5 s after the last), then "done"
    assert lines[0] == "simulate: 17 % (1.7e6/1.0e7 steps, 5 s elapsed, ~25 s left)"
    assert lines[-1] == "simulate: done (1.0e7 steps in 30 s)"


def test_a_short_run_writes_nothing():
    clock, out = FakeClock(), io.StringIO()
    assert _run(10_000, 10, clock, out, per_step=0.4) == []  # 4 s < the 5 s interval


def test_the_interval_is_a_parameter_and_small_counts_are_integers():
    clock, out = FakeClock(), io.StringIO()
    lines = _run(40, 4, clock, out, per_step=1.0, unit="point", interval=2.0)
    assert lines == ["simulate: 50 % (20/40 points, 2 s elapsed, ~2 s left)",
                     "simulate: 100 % (40/40 points, 4 s elapsed)", "simulate: done (40 points in 4 s)"]


def test_a_run_that_stops_early_says_where():
    clock, out = FakeClock(), io.StringIO()
    bar = PlainProgress(1000, "simulate", stream=out, clock=clock, interval=1.0)
    clock.t += 90
    bar.update(250)
    clock.t += 60
    bar.close()
    bar.close()  # closing twice writes once
    # no estimate yet: the rate is measured from the first update on
    assert out.getvalue().splitlines() == ["simulate: 25 % (250/1000 steps, 90 s elapsed)",
                                           "simulate: stopped at 25 % (250/1000 steps, 2 min 30 s elapsed)"]


def test_a_slow_start_does_not_inflate_the_estimate():
    """A first block that included a compilation (16 steps in 9 s) must not make the estimate of
    what is left hours long: it is the rate since the first update."""
    clock, out = FakeClock(), io.StringIO()
    bar = PlainProgress(480_000, "simulate", stream=out, clock=clock, interval=5.0)
    clock.t += 9
    bar.update(16)
    clock.t += 5
    bar.update(100_000)  # 20 000 steps/s since the first update
    lines = out.getvalue().splitlines()
    assert lines[0] == "simulate: 0 % (16/4.8e5 steps, 9 s elapsed)"
    assert lines[1] == "simulate: 20 % (1.0e5/4.8e5 steps, 14 s elapsed, ~19 s left)"


def test_with_real_time_and_a_small_interval(capsys):
    import time

    bar = progress(100, "simulate", interval=0.01)  # pytest's stderr is not a terminal
    for _ in range(3):
        time.sleep(0.02)
        bar.update(10)
    bar.close()
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("simulate: 10 % (10/100 steps, ") and err[-1].startswith("simulate: stopped at 30 %")


def test_on_a_terminal_it_is_tqdm():
    from tqdm import tqdm

    out = io.StringIO()
    bar = progress(50, "simulate", stream=out, tty=True)
    assert isinstance(bar, tqdm)
    bar.update(50)
    bar.close()
    assert "50/50" in out.getvalue() and "simulate" in out.getvalue()


def test_show_false_reports_nothing_anywhere():
    out, clock = io.StringIO(), FakeClock()
    assert _run(10_000_000, 10, clock, out, per_step=100.0, show=False) == []
    bar = progress(10, "simulate", show=False, stream=out, tty=True)
    bar.update(10)
    bar.close()
    assert out.getvalue() == ""


def test_a_stream_without_isatty_counts_as_not_a_terminal():
    class Sink:
        def __init__(self):
            self.text = ""

        def write(self, s):
            self.text += s

        def flush(self):
            pass

    assert isinstance(progress(10, "x", stream=Sink()), PlainProgress)


def test_the_library_logger_is_quiet_by_default():
    import cortege  # noqa: F401

    handlers = logging.getLogger("cortege").handlers
    assert any(isinstance(h, logging.NullHandler) for h in handlers)


@pytest.mark.parametrize("scenario, expected", [("example-2.2", True), ("example-2.1a", False)])
def test_the_cli_turns_progress_on_for_long_runs_off_a_terminal(monkeypatch, tmp_path, scenario, expected):
    # example-2.2 is 6000 steps × 1000 members × 1 robot > 5e6 robot-steps; CliRunner's stderr is no tty
    from click.testing import CliRunner

    import cortege.runs
    from cortege.cli import main
    from cortege.simulator.integrate import SHOW_PROGRESS

    seen = {}

    class Result:
        timings = {"simulate": 0.0}

        def report_lines(self):
            return ["stub"]

    def fake_run(sc, out=None, figures=True):
        seen["show"] = SHOW_PROGRESS.get()
        return Result()

    monkeypatch.setattr(cortege.runs, "run", fake_run)
    res = CliRunner().invoke(main, ["run", scenario, "--out", str(tmp_path / "out")], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert seen["show"] is expected
