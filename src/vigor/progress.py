"""Progress of a run on stderr: rich's bar on a terminal (:class:`BarProgress`), plain lines where stderr
is no terminal (:class:`PlainProgress`: a Slurm log, ``2> log``), where a live bar would reach the file only
when the run ends. Each is the ``progress(completed, total, metrics row)`` callback of a run.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any

#: Seconds between the plain progress lines (``VIGOR_PROGRESS_INTERVAL_S`` sets it; the tests use 1).
PROGRESS_INTERVAL_S = float(os.environ.get("VIGOR_PROGRESS_INTERVAL_S", "30"))


class BarProgress:
    """rich's progress bar: done of total, elapsed and remaining time, the last test success. It starts
    with the first report, once the run's inputs have been read and checked, so that a bad input ends in
    its one error line alone."""

    def __init__(self, console: Any, name: str, unit: str) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn(unit), TimeElapsedColumn(), TextColumn("remaining"), TimeRemainingColumn(),
                   TextColumn("test success {task.fields[success]}"))  # fmt: skip
        self.bar = Progress(*columns, console=console, transient=False)
        self.name = name
        self.job: Any = None

    def __call__(self, completed: int, total: int, row: dict[str, float]) -> None:
        if self.job is None:
            self.bar.start()
            self.job = self.bar.add_task(self.name, total=total, success="-", completed=completed)
        success = row.get("test/success_rate")
        fields = {"success": f"{success:.2f}"} if success is not None else {}
        self.bar.update(self.job, completed=completed, total=total, **fields)

    def stop(self) -> None:
        self.bar.stop()


class PlainProgress:
    """A run's progress callback ``(completed, total, metrics row)`` that prints a line on stderr every
    :data:`PROGRESS_INTERVAL_S` seconds and at the end: done of total, elapsed and remaining time (at the
    rate of this process, so a resumed run counts from where it resumed), the last test success."""

    def __init__(self, name: str, unit: str) -> None:
        self.name, self.unit = name, unit
        self.started = self.last = time.monotonic()
        self.first: int | None = None
        self.success = "-"

    def __call__(self, completed: int, total: int, row: dict[str, float]) -> None:
        now = time.monotonic()
        if self.first is None:
            self.first = completed
        if (success := row.get("test/success_rate")) is not None:
            self.success = f"{success:.2f}"
        if now - self.last < PROGRESS_INTERVAL_S and completed < total:
            return
        self.last = now
        elapsed = now - self.started
        done = completed - self.first
        remaining = clock(elapsed / done * (total - completed)) if done > 0 else "-"
        print(
            f"progress: {self.name} {completed}/{total} {self.unit}, elapsed {clock(elapsed)}, remaining "
            f"{remaining}, test success {self.success}",
            file=sys.stderr, flush=True,
        )  # fmt: skip

    def stop(self) -> None:
        """Nothing to close (the lines are written as they come)."""


def clock(seconds: float) -> str:
    """``H:MM:SS`` of ``seconds``."""
    minutes, second = divmod(int(seconds), 60)
    return f"{minutes // 60}:{minutes % 60:02d}:{second:02d}"
