"""The remaining time that the progress bar and the plain progress lines show (vigor.progress)."""

from __future__ import annotations

import io

import pytest
from rich.console import Console

from vigor import progress as progress_module
from vigor.progress import BarProgress, PlainProgress, RemainingTime


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_remaining_time_is_the_units_left_at_the_median_pace():
    remaining = RemainingTime()
    remaining.update(0, 0.0)
    assert remaining.seconds(0, 301) is None  # nothing timed yet
    remaining.update(1, 60.0)
    assert remaining.seconds(1, 301) == pytest.approx(300 * 60.0)
    remaining.update(2, 130.0)  # paces 60, 70: the median of two is their mean
    assert remaining.seconds(2, 301) == pytest.approx(299 * 65.0)
    assert remaining.text(2, 301) == "5:23:55"
    assert remaining.seconds(301, 301) == 0.0


def test_a_paused_iteration_does_not_swing_the_estimate():
    """A suspended job or laptop stretches one iteration; the mean pace would take it into every
    iteration left, the median does not."""
    remaining, now = RemainingTime(), 0.0
    remaining.update(0, now)
    for completed, seconds in enumerate([60.0, 61.0, 900.0, 59.0, 60.0], start=1):
        now += seconds
        remaining.update(completed, now)
    assert remaining.seconds(5, 301) == pytest.approx(296 * 60.0)


def test_the_estimate_follows_a_changing_pace_and_counts_reports_of_several_units():
    remaining, now = RemainingTime(window=4), 0.0
    remaining.update(0, now)
    for completed in range(1, 11):  # 2 s per unit, then 1 s: the window forgets the slow ones
        now += 2.0 if completed <= 5 else 1.0
        remaining.update(completed, now)
    assert remaining.seconds(10, 20) == pytest.approx(10.0)
    remaining.update(10, now + 5.0)  # a repeated report of the same count times nothing
    remaining.update(15, now + 10.0)  # five units in the 10 s since the count was last new: 2 s each
    assert list(remaining.paces) == [1.0, 1.0, 1.0, 2.0]
    assert remaining.seconds(15, 20) == pytest.approx(5 * 1.0)


def test_the_bar_shows_the_remaining_time_of_iterations_longer_than_half_a_minute():
    """rich's own remaining-time column estimates from the last 30 s of reports, so a Panda run's
    one-minute iterations never got a remaining time on a terminal."""
    clock = FakeClock()
    output = io.StringIO()
    console = Console(file=output, force_terminal=True, color_system=None, width=200)
    bar = BarProgress(console, "vigor panda-reacher", "iterations", now=clock)
    bar(0, 301, {})
    for completed in range(1, 4):
        clock.now += 60.0
        bar(completed, 301, {"test/success_rate": 0.5})
    bar.bar.refresh()
    bar.stop()
    assert "remaining 4:58:00" in output.getvalue()
    assert "test success 0.50" in output.getvalue()


def test_a_plain_line_shows_the_remaining_time(monkeypatch, capsys):
    monkeypatch.setattr(progress_module, "PROGRESS_INTERVAL_S", 0.0)
    clock = FakeClock()
    lines = PlainProgress("vigor planar-reacher", "iterations", now=clock)
    lines(10, 301, {})  # a resumed run: its first report times nothing
    assert "remaining -," in capsys.readouterr().err
    clock.now += 3661.0
    lines(11, 301, {})
    assert capsys.readouterr().err.strip() == (
        "progress: vigor planar-reacher 11/301 iterations, elapsed 1:01:01, remaining 294:54:50, "
        "test success -"
    )
