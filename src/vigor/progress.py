"""Progress of a run on stderr: rich's bar on a terminal (:class:`BarProgress`), plain lines where stderr
is no terminal (:class:`PlainProgress`: a Slurm log, ``2> log``), where a live bar would reach the file only
when the run ends. Each is the ``progress(completed, total, metrics row)`` callback of a run, and both
show the remaining time of :class:`RemainingTime`.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from vigor.errors import UserError

#: Seconds between the plain progress lines, unless ``VIGOR_PROGRESS_INTERVAL_S`` says otherwise (the tests
#: use 1; :func:`progress_interval_s`).
PROGRESS_INTERVAL_S = 30.0
INTERVAL_VARIABLE = "VIGOR_PROGRESS_INTERVAL_S"


def progress_interval_s() -> float:
    """Seconds between the plain progress lines: ``VIGOR_PROGRESS_INTERVAL_S`` (read when a run starts, so a
    bad value is one line of the command that needs it, never of ``vigor --help``), else
    :data:`PROGRESS_INTERVAL_S`."""
    text = os.environ.get(INTERVAL_VARIABLE, "").strip()
    if not text:
        return PROGRESS_INTERVAL_S
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 <= value < math.inf:
        raise UserError(
            f"{INTERVAL_VARIABLE}={text[:20]!r}: give the seconds between progress lines (0 or more)"
        )
    return value


class RemainingTime:
    """The time a run has left: the units to go times the median seconds per unit over the last
    ``window`` reports of this process (a resumed run counts from where it resumed).

    A median, so that one iteration stretched by a pause (a suspended job or laptop, a stopped process)
    or by an evaluation does not swing the estimate for the rest of the run; over a window, so that it
    follows a run whose iterations get shorter (a planar run's later discriminator fits stop early). Not
    rich's own remaining-time column: it estimates from the reports of the last 30 seconds only, so for
    iterations longer than that (Panda, Box Pusher) it never shows a time.

    Args:
        window: reports the median is taken over.
    """

    def __init__(self, window: int = 20) -> None:
        self.paces: deque[float] = deque(maxlen=window)
        self.last: tuple[int, float] | None = None

    def update(self, completed: int, now: float) -> None:
        """Record that ``completed`` units are done at time ``now`` (seconds, monotonic)."""
        if self.last is not None and completed > self.last[0]:
            self.paces.append((now - self.last[1]) / (completed - self.last[0]))
        if self.last is None or completed != self.last[0]:
            self.last = (completed, now)

    def seconds(self, completed: int, total: int) -> float | None:
        """Seconds left for ``total - completed`` units; ``None`` before a unit was timed (0 when done)."""
        if completed >= total:
            return 0.0
        if not self.paces:
            return None
        paces = sorted(self.paces)  # by hand: the statistics module would add 8 ms to the CLI's start-up
        middle = len(paces) // 2
        median = paces[middle] if len(paces) % 2 else (paces[middle - 1] + paces[middle]) / 2
        return median * (total - completed)

    def text(self, completed: int, total: int) -> str:
        """:meth:`seconds` as ``H:MM:SS``, ``-`` while unknown."""
        seconds = self.seconds(completed, total)
        return "-" if seconds is None else clock(seconds)


class BarProgress:
    """rich's progress bar: done of total, elapsed and remaining time (:class:`RemainingTime`), the last
    test success. It starts with the first report, once the run's inputs have been read and checked, so
    that a bad input ends in its one error line alone."""

    def __init__(self, console: Any, name: str, unit: str, now: Callable[[], float] = time.monotonic) -> None:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn(unit), TimeElapsedColumn(),
                   TextColumn("remaining [progress.remaining]{task.fields[remaining]}"),
                   TextColumn("test success {task.fields[success]}"))  # fmt: skip
        self.bar = Progress(*columns, console=console, transient=False, get_time=now)
        self.name, self.now = name, now
        self.remaining = RemainingTime()
        self.job: Any = None

    def __call__(self, completed: int, total: int, row: dict[str, float]) -> None:
        self.remaining.update(completed, self.now())
        if self.job is None:
            self.bar.start()
            self.job = self.bar.add_task(
                self.name, total=total, success="-", remaining="-", completed=completed
            )
        success = row.get("test/success_rate")
        fields = {"success": f"{success:.2f}"} if success is not None else {}
        remaining = self.remaining.text(completed, total)
        self.bar.update(self.job, completed=completed, total=total, remaining=remaining, **fields)

    def stop(self) -> None:
        self.bar.stop()


class PlainProgress:
    """A run's progress callback ``(completed, total, metrics row)`` that prints a line on stderr every
    :func:`progress_interval_s` seconds and at the end: done of total, elapsed and remaining time
    (:class:`RemainingTime`), the last test success."""

    def __init__(self, name: str, unit: str, now: Callable[[], float] = time.monotonic) -> None:
        self.name, self.unit, self.now = name, unit, now
        self.interval = progress_interval_s()
        self.started = self.last = now()
        self.remaining = RemainingTime()
        self.success = "-"

    def __call__(self, completed: int, total: int, row: dict[str, float]) -> None:
        now = self.now()
        self.remaining.update(completed, now)
        if (success := row.get("test/success_rate")) is not None:
            self.success = f"{success:.2f}"
        if now - self.last < self.interval and completed < total:
            return
        self.last = now
        print(
            f"progress: {self.name} {completed}/{total} {self.unit}, elapsed {clock(now - self.started)}, "
            f"remaining {self.remaining.text(completed, total)}, test success {self.success}",
            file=sys.stderr, flush=True,
        )  # fmt: skip

    def stop(self) -> None:
        """Nothing to close (the lines are written as they come)."""


def clock(seconds: float) -> str:
    """``H:MM:SS`` of ``seconds``."""
    minutes, second = divmod(int(seconds), 60)
    return f"{minutes // 60}:{minutes % 60:02d}:{second:02d}"
