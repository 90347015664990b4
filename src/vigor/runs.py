"""The run directory: ``config.yaml``, ``metrics.csv``, ``timings.csv``,
``summary.json``, ``checkpoints/`` and ``plots/``.

``metrics.csv`` holds only reproducible values plus ``wall_time_s``; the per-phase timings of every
iteration go to ``timings.csv`` so that two runs with the same seed differ in no other column.
Checkpoints are written atomically (temporary file, then rename) after the iteration's metrics row, so a
run killed at any moment resumes from its last complete iteration and loses at most that one.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

import torch
import yaml

from vigor import __version__
from vigor.config import Config, read_yaml
from vigor.errors import UserError

CHECKPOINT = "state.pt"


class RunDirectory:
    """Files of one run under ``path``."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    @property
    def plots(self) -> Path:
        return self.path / "plots"

    # ------------------------------------------------------------------ config
    def write_config(self, config: Config) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        values = {"vigor_version": __version__, **config.to_dict()}
        (self.path / "config.yaml").write_text(yaml.safe_dump(values, sort_keys=False))

    def read_config_values(self) -> dict[str, Any]:
        """The values of ``config.yaml`` (``vigor.runner.read_run_config`` builds the config)."""
        file = self.path / "config.yaml"
        if not file.is_file():
            raise UserError(f"{file}: not found (is {self.path} a run directory?)")
        return read_yaml(file)

    def damaged(self, name: str, problem: str) -> UserError:
        """The one-line error for a damaged or inconsistent file ``name`` of this run."""
        return UserError(f"{self.path / name}: {problem}")

    # ------------------------------------------------------------------ tables
    def append_row(self, name: str, row: dict[str, Any]) -> None:
        """Append ``row`` to the CSV ``name``; the first row fixes the columns, later rows may leave some
        empty (for example evaluation columns on iterations without an evaluation)."""
        file = self.path / name
        if file.exists():
            with file.open(newline="") as handle:
                columns = next(csv.reader(handle))
            unknown = set(row) - set(columns)
            if unknown:
                raise RuntimeError(f"{file}: new columns {sorted(unknown)} after the header was written")
        else:
            columns = list(row)
        with file.open("a", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=columns)
            if handle.tell() == 0:
                writer.writeheader()
            writer.writerow({k: _format(v) for k, v in row.items()})
            handle.flush()
            os.fsync(handle.fileno())

    def truncate_rows(self, name: str, last_iteration: int) -> None:
        """Drop rows of iterations after ``last_iteration`` (rows written after the last checkpoint)."""
        file = self.path / name
        if not file.exists():
            return
        with file.open(newline="") as handle:
            rows = list(csv.reader(handle))
        kept = [rows[0]] + [r for r in rows[1:] if int(r[0]) <= last_iteration]
        with file.open("w", newline="") as handle:
            csv.writer(handle).writerows(kept)

    def read_rows(self, name: str = "metrics.csv") -> list[dict[str, str]]:
        file = self.path / name
        if not file.exists():
            return []
        with file.open(newline="") as handle:
            return list(csv.DictReader(handle))

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, state: dict[str, Any]) -> None:
        self.checkpoints.mkdir(parents=True, exist_ok=True)
        target = self.checkpoints / CHECKPOINT
        temporary = target.with_suffix(".tmp")
        torch.save(state, temporary)
        os.replace(temporary, target)

    def load_checkpoint(self) -> dict[str, Any] | None:
        file = self.checkpoints / CHECKPOINT
        if not file.exists():
            return None
        try:
            return torch.load(file, weights_only=False)
        except Exception as error:  # a corrupt checkpoint is the user's input here
            raise UserError(f"{file}: cannot read checkpoint ({error.__class__.__name__})") from None

    # ------------------------------------------------------------------ summary
    def write_summary(self, summary: dict[str, Any]) -> None:
        (self.path / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")

    def read_summary(self) -> dict[str, Any]:
        file = self.path / "summary.json"
        if not file.is_file():
            raise UserError(f"{file}: not found (has the run finished?)")
        return json.loads(file.read_text())


def _format(value: Any) -> Any:
    if isinstance(value, float):
        return repr(value)
    return value
