"""The run directory: ``config.yaml``, ``metrics.csv``, ``timings.csv``, ``summary.json``, ``checkpoints/``
and ``plots/``.

``metrics.csv`` holds only reproducible values plus ``wall_time_s``; the per-phase timings of every
iteration go to ``timings.csv`` so that two runs with the same seed differ in no other column.

What a run directory survives (docs/decisions.md has the whole list):

* **a kill at any moment**: checkpoints are written to a temporary file, flushed to disk (file and
  folder) and renamed over the previous one, after the iteration's rows; a resumed run drops the rows
  written after its last checkpoint and a row cut off mid-write, and repeats at most one iteration;
* **a full disk**: a failed write leaves the previous checkpoint intact and ends the run with one line;
* **two processes on one directory**: a lock file (``.lock``, ``flock``) lets only one train at a time;
* **damaged files**: tables, checkpoints and configs are checked when read, and a problem is one line
  naming the file. A checkpoint carries the sha256 digest of its payload in a one-line header of the
  same file (so the digest and the payload are renamed into place together): a flipped byte anywhere is
  refused before anything is unpickled. Checkpoints load with ``torch.load(weights_only=True)``:
  tensors, numbers, strings and plain containers only, so a crafted checkpoint cannot run code; then
  every floating tensor must be finite and the iteration counter a non-negative integer.

torch is imported by the checkpoints' two methods alone: reading a run's config, tables and summary
(``vigor sweep status``) does not need it.
"""

from __future__ import annotations

import csv
import fcntl
import hashlib
import io
import json
import math
import os
import pickle
import re
import time
import warnings
import zipfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from vigor import __version__
from vigor.config import Config, read_yaml
from vigor.errors import NumericalFailure, UserError, write_problem, writing
from vigor.files import write_atomically

CHECKPOINT = "state.pt"
LOCK = ".lock"
#: The first column of every table: ``iteration`` (metrics, timings) or ``epoch`` (reward learning).
INDEX_COLUMNS = ("iteration", "epoch")
#: The tables of every run, indexed by ``iteration`` (a method's own tables may count epochs).
ITERATION_TABLES = ("metrics.csv", "timings.csv")
#: An index as ``append_row`` writes it: ASCII digits after at most one minus (``str.isdigit`` also takes
#: ``"²"``, which ``int`` refuses).
_INDEX = re.compile(r"-?[0-9]+")
_HELD_LOCKS: set[str] = set()  #: run directories whose lock this process holds


#: The first bytes of a checkpoint file: the header line is this, the payload's sha256 in hex, a newline.
CHECKPOINT_MAGIC = b"vigor-checkpoint sha256 "


#: The length of that header line (the digest is 64 hex digits).
CHECKPOINT_HEADER_BYTES = len(CHECKPOINT_MAGIC) + 64 + 1


def _digest_header(payload: bytes | memoryview) -> bytes:
    return CHECKPOINT_MAGIC + hashlib.sha256(payload).hexdigest().encode() + b"\n"


def framed_checkpoint(payload: bytes) -> bytes:
    """The file content of a checkpoint: the digest header line, then ``payload`` (torch's bytes)."""
    return _digest_header(payload) + payload


def framed_checkpoint_buffer(save: Callable[[io.BytesIO], None]) -> io.BytesIO:
    """A buffer holding a checkpoint file's content, with ``save(buffer)`` writing the payload: the header
    is reserved before the payload and filled in place, so that the payload is never copied (a checkpoint
    of a large network is held once in memory, not twice)."""
    buffer = io.BytesIO()
    buffer.write(bytes(CHECKPOINT_HEADER_BYTES))
    save(buffer)
    with buffer.getbuffer() as view:
        header = _digest_header(view[CHECKPOINT_HEADER_BYTES:])
    buffer.seek(0)
    buffer.write(header)
    return buffer


def check_checkpoint_digest(header: bytes, payload: bytes) -> None:
    """``ValueError`` unless ``header`` (a checkpoint file's first :data:`CHECKPOINT_HEADER_BYTES`) is the
    digest header line of ``payload`` (the rest of the file): a damaged, truncated or foreign file."""
    if (
        len(header) != CHECKPOINT_HEADER_BYTES
        or not header.startswith(CHECKPOINT_MAGIC)
        or header[-1:] != b"\n"
    ):
        raise ValueError("no vigor digest header")
    if _digest_header(payload) != header:
        raise ValueError("its sha256 digest does not match its content")


def checkpoint_problem(state: dict[str, Any]) -> str | None:
    """What is semantically wrong with a loaded checkpoint, or None: a floating tensor that is not
    finite (named by its key path), or an ``iteration`` that is no non-negative integer."""
    import torch  # only the checkpoints need it (module docstring)

    iteration = state.get("iteration", 0)
    if isinstance(iteration, bool) or not isinstance(iteration, int) or iteration < 0:
        return f"iteration {iteration!r} is no non-negative integer"
    stack: list[tuple[str, Any]] = [("", state)]
    while stack:
        path, value = stack.pop()
        if isinstance(value, dict):
            stack.extend((f"{path}.{key}" if path else str(key), item) for key, item in value.items())
        elif isinstance(value, (list, tuple)):
            stack.extend((f"{path}[{i}]", item) for i, item in enumerate(value))
        elif (
            isinstance(value, torch.Tensor) and value.is_floating_point() and not torch.isfinite(value).all()
        ):
            return f"{path} holds NaN or infinite values"
    return None


def _is_number(text: str) -> bool:
    """Whether a table field is a number as ``append_row`` writes them (``nan`` included)."""
    if len(text) > 64:
        return False
    try:
        float(text)
    except ValueError:
        return False
    return True


class RunBusy(UserError):
    """Another process holds the run's lock (:meth:`RunDirectory.lock`)."""


def holds_lock(path: str | Path) -> bool:
    """Whether this process holds the lock of the run directory ``path``."""
    return str(Path(path).resolve()) in _HELD_LOCKS


class RunDirectory:
    """Files of one run under ``path``."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._made: Path | None = None  # the highest folder :meth:`create` made

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    @property
    def plots(self) -> Path:
        return self.path / "plots"

    def damaged(self, name: str, problem: str) -> UserError:
        """The one-line error for a damaged or inconsistent file ``name`` of this run."""
        return UserError(f"{self.path / name}: {problem}")

    def resume_hint(self) -> str:
        return f"resume with: vigor train --resume {self.path}"

    def create(self, option: str = "--out") -> None:
        """Make the directory of a new run (it may be there already, holding no run), remembering the
        highest folder it made for :meth:`remove_if_unused`. A file in its place, an earlier run's files,
        or a place it cannot be made is one line (``option`` names where the path came from)."""
        if self.path.exists() and not self.path.is_dir():
            raise UserError(f"{option} {self.path}: is a file, not a run directory")
        if (self.path / "metrics.csv").exists() or self.checkpoints.exists():
            raise UserError(
                f"{self.path}: already holds a run; continue it with --resume or choose another {option}"
            )
        missing = [folder for folder in (*reversed(self.path.parents), self.path) if not folder.exists()]
        self._made = missing[0] if missing else None  # the highest folder this makes
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise UserError(
                f"{option} {self.path}: cannot create the run directory ({error.strerror})"
            ) from None

    def remove_if_unused(self) -> None:
        """Remove the directory :meth:`create` made, and the folders it made above it, when no iteration ran
        in it (it holds at most its lock and ``config.yaml``): what a refused run leaves. Nothing when
        ``create`` made no folder (the user's own, or a resumed run's). Under the run's lock, so a process
        that started in the same directory meanwhile keeps it."""
        if self._made is None:
            return
        try:
            with self.lock():
                files = list(self.path.iterdir())
                if not all(file.name in (LOCK, "config.yaml") and file.is_file() for file in files):
                    return
                for file in files:
                    file.unlink()
            self.path.rmdir()
            folder = self.path
            while folder != self._made:
                folder = folder.parent
                folder.rmdir()
        except (OSError, UserError):  # another process's (RunBusy), or not ours to remove: leave it
            pass

    # ------------------------------------------------------------------ lock
    @contextmanager
    def lock(self, patience_s: float = 0.0) -> Iterator[None]:
        """Hold the run's lock while the block runs (re-entrant within a process); :class:`RunBusy` when
        another process holds it for longer than ``patience_s`` seconds (a sweep's status test holds it
        for microseconds, :func:`vigor.experiments.sweep.is_locked`)."""
        with writing(self.path):
            self.path.mkdir(parents=True, exist_ok=True)
        key = str(self.path.resolve())
        if key in _HELD_LOCKS:
            yield
            return
        with writing(self.path / LOCK):
            handle = open(self.path / LOCK, "a")
        with handle:
            give_up = time.monotonic() + patience_s
            while True:
                try:
                    fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except OSError:
                    if time.monotonic() >= give_up:
                        raise RunBusy(
                            f"{self.path}: another vigor process is running in this directory"
                        ) from None
                    time.sleep(0.02)
            _HELD_LOCKS.add(key)
            try:
                yield
            finally:
                _HELD_LOCKS.discard(key)
                fcntl.flock(handle, fcntl.LOCK_UN)

    # ------------------------------------------------------------------ config
    def write_config(self, config: Config) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        values = {"vigor_version": __version__, **config.to_dict()}
        self._write_atomically(self.path / "config.yaml", yaml.safe_dump(values, sort_keys=False).encode())

    def holds_config(self, config: Config) -> bool:
        """Whether ``config.yaml`` holds ``config``'s values (whichever vigor version wrote them)."""
        values = {key: value for key, value in self.read_config_values().items() if key != "vigor_version"}
        return values == yaml.safe_load(yaml.safe_dump(config.to_dict(), sort_keys=False))

    def read_config_values(self) -> dict[str, Any]:
        """The values of ``config.yaml`` (``vigor.runner.read_run_config`` builds the config)."""
        file = self.path / "config.yaml"
        if not file.is_file():
            raise UserError(f"{file}: not found (is {self.path} a run directory?)")
        return read_yaml(file)

    # ------------------------------------------------------------------ tables
    def read_table(self, name: str) -> tuple[list[str], list[list[str]]]:
        """Header and rows of the CSV ``name`` (empty when absent); a last row cut off mid-write is
        dropped, any other damage is a ``UserError``."""
        file = self.path / name
        if not file.exists():
            return [], []
        try:
            text = file.read_bytes().decode("utf-8")
        except (OSError, UnicodeDecodeError) as error:
            raise self.damaged(name, f"cannot read ({error.__class__.__name__})") from None
        if text and not text.endswith("\n"):  # the last write was cut off
            text = text[: text.rfind("\n") + 1]
        try:
            lines = list(csv.reader(io.StringIO(text)))
        except csv.Error as error:  # a stray carriage return, a field beyond the csv module's limit
            raise self.damaged(name, f"damaged table ({error})") from None
        if not lines:
            return [], []
        header, rows = lines[0], lines[1:]
        # every table starts with its integer index (iteration, or epoch for reward learning)
        index = ("iteration",) if name in ITERATION_TABLES else INDEX_COLUMNS
        if not header or header[0] not in index or not all(header) or len(set(header)) != len(header):
            raise self.damaged(name, "damaged header (delete the file to start the table anew)")
        for number, row in enumerate(rows, start=2):
            if len(row) != len(header) or not _INDEX.fullmatch(row[0]):
                raise self.damaged(name, f"line {number} is damaged (expected {len(header)} fields)")
            for column, value in zip(header[1:], row[1:], strict=True):
                if value and not _is_number(value):  # every table holds numbers (empty: not evaluated)
                    raise self.damaged(name, f"line {number}: {column} is no number")
        return header, rows

    def append_row(self, name: str, row: dict[str, Any]) -> None:
        """Append ``row`` to the CSV ``name``; the first row fixes the columns, later rows may leave some
        empty (for example evaluation columns on iterations without an evaluation)."""
        file = self.path / name
        header, _ = self.read_table(name)
        if header:
            unknown = set(row) - set(header)
            if unknown:
                raise self.damaged(
                    name, f"has no columns {sorted(unknown)[:3]} (written by another version?)"
                )
        columns = header or list(row)
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=columns)
        if not header:
            writer.writeheader()
        writer.writerow({k: _format(v) for k, v in row.items()})
        try:
            with file.open("w" if not header else "a", newline="") as handle:
                handle.write(buffer.getvalue())
                handle.flush()
                os.fsync(handle.fileno())
        except OSError as error:
            raise self._write_failed(file, error) from None

    def truncate_rows(self, name: str, last_iteration: int) -> None:
        """Keep the rows up to ``last_iteration`` (drop those written after the last checkpoint)."""
        header, rows = self.read_table(name)
        if not header:
            (self.path / name).unlink(missing_ok=True)
            return
        kept = [header] + [r for r in rows if int(r[0]) <= last_iteration]
        buffer = io.StringIO()
        csv.writer(buffer).writerows(kept)
        self._write_atomically(self.path / name, buffer.getvalue().encode())

    def read_rows(self, name: str = "metrics.csv") -> list[dict[str, str]]:
        header, rows = self.read_table(name)
        return [dict(zip(header, row, strict=True)) for row in rows]

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, state: dict[str, Any]) -> None:
        """Write ``state`` atomically, behind the digest header; on failure the previous checkpoint stays
        as it was. A state that :func:`checkpoint_problem` refuses (a NaN that diverged) is not written:
        :meth:`load_checkpoint` would refuse it, so it must not replace the last one a resume can use."""
        import torch  # only the checkpoints need it (module docstring)

        problem = checkpoint_problem(state)
        if problem:
            raise NumericalFailure(
                f"{self.checkpoints / CHECKPOINT}: not replaced, the run's state: {problem}"
            )
        buffer = framed_checkpoint_buffer(lambda into: torch.save(state, into))
        with writing(self.checkpoints):
            self.checkpoints.mkdir(parents=True, exist_ok=True)
        with buffer.getbuffer() as content:
            self._write_atomically(self.checkpoints / CHECKPOINT, content)

    def load_checkpoint(self) -> dict[str, Any] | None:
        """The last checkpoint (None when there is none), its digest verified; only tensors and plain
        values are loaded, and they are checked (module docstring)."""
        import torch  # only the checkpoints need it (module docstring)

        file = self.checkpoints / CHECKPOINT
        if not file.exists():
            return None
        try:
            with open(file, "rb") as handle:  # two reads: the payload is held once
                header, payload = handle.read(CHECKPOINT_HEADER_BYTES), handle.read()
            check_checkpoint_digest(header, payload)
        except ValueError as error:
            raise UserError(f"{file}: damaged checkpoint ({error})") from None
        except OSError as error:
            raise UserError(f"{file}: cannot read ({error.strerror or error})") from None
        try:
            with warnings.catch_warnings():  # torch warns about what it refuses: the error says it
                warnings.simplefilter("ignore")
                state = torch.load(io.BytesIO(payload), weights_only=True, map_location="cpu")
        except pickle.UnpicklingError as error:
            if "weights_only" in str(error) or "Unsupported global" in str(error):
                problem = "holds objects other than tensors and plain values; refusing to load it"
                raise UserError(f"{file}: {problem}") from None
            raise UserError(f"{file}: damaged checkpoint (not a torch checkpoint)") from None
        except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile, KeyError, AttributeError,
                TypeError, IndexError, UnicodeDecodeError) as error:  # fmt: skip
            raise UserError(f"{file}: damaged checkpoint ({error.__class__.__name__})") from None
        if not isinstance(state, dict):
            raise UserError(f"{file}: damaged checkpoint (holds a {type(state).__name__}, not a mapping)")
        problem = checkpoint_problem(state)
        if problem:
            raise UserError(f"{file}: damaged checkpoint ({problem})")
        return state

    # ------------------------------------------------------------------ summary
    def write_summary(self, summary: dict[str, Any]) -> None:
        """Write ``summary.json``, always valid JSON: a non-finite number (a diverged metric) is written as
        ``null`` and its dotted path listed under ``non_finite``."""
        paths: list[str] = []
        finite = _finite_json(summary, "", paths)
        if paths:
            finite["non_finite"] = paths
        text = json.dumps(finite, indent=2, allow_nan=False) + "\n"
        self._write_atomically(self.path / "summary.json", text.encode())

    def read_summary(self) -> dict[str, Any]:
        """The run's ``summary.json``, refused in one line when it is missing, larger than
        :data:`MAX_SUMMARY_BYTES`, not JSON, holds NaN or infinity, or is not a mapping."""
        file = self.path / "summary.json"
        if not file.is_file():
            raise UserError(f"{file}: not found (has the run finished?)")
        if file.stat().st_size > MAX_SUMMARY_BYTES:
            raise self.damaged("summary.json", f"damaged (larger than {MAX_SUMMARY_BYTES} bytes)")
        try:
            summary = json.loads(file.read_text(), parse_constant=_refuse_constant)
        except OSError as error:  # no permission, for one
            raise UserError(f"{file}: cannot read ({error.strerror or error})") from None
        except (ValueError, UnicodeDecodeError, RecursionError):
            raise self.damaged("summary.json", "damaged (not JSON)") from None
        if not isinstance(summary, dict):
            raise self.damaged("summary.json", f"damaged (a JSON {type(summary).__name__}, not a mapping)")
        return summary

    # ------------------------------------------------------------------ writing
    def _write_atomically(self, target: Path, data: bytes | memoryview) -> None:
        try:
            write_atomically(target, data)
        except OSError as error:
            raise self._write_failed(target, error) from None

    def _write_failed(self, file: Path, error: OSError) -> UserError:
        intact = f"the last checkpoint is intact, {self.resume_hint()}"
        return UserError(f"{file}: cannot write ({write_problem(error)}); {intact}")


def _format(value: Any) -> Any:
    if isinstance(value, float):
        return repr(value)
    return value


#: Largest ``summary.json`` a reader takes (a finished run's is a few kilobytes).
MAX_SUMMARY_BYTES = 10 << 20


def _refuse_constant(name: str) -> None:
    raise ValueError(f"{name} is not JSON")


def _finite_json(value: Any, path: str, non_finite: list[str]) -> Any:
    """``value`` with NaN and infinities (Python or NumPy floats) as ``None``, their paths collected."""
    if isinstance(value, dict):
        return {
            key: _finite_json(item, f"{path}.{key}" if path else str(key), non_finite)
            for key, item in value.items()
        }
    if isinstance(value, (list, tuple)):
        return [_finite_json(item, f"{path}[{index}]", non_finite) for index, item in enumerate(value)]
    if isinstance(value, (float, np.floating)):
        if not math.isfinite(value):
            non_finite.append(path)
            return None
        return float(value)
    if isinstance(value, np.integer):
        return int(value)
    return value
