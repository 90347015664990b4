"""A sweep's own records under its output root (``OUT/.sweep/``): which specs ran there, each run's console
log and the failure record of its last attempt.

Every record is written atomically (a reader sees the old file or the new one), so a sweep reading while
another writes never takes a half-written record for a damaged one. :mod:`vigor.experiments.sweep` reads
them into the runs' states.
"""

from __future__ import annotations

import fcntl
import json
import time
from pathlib import Path
from typing import Any

from vigor.errors import UserError, writing
from vigor.experiments.spec import SweepRun, SweepSpec
from vigor.files import write_atomically

#: Largest failure record a reader takes (a record is an error message and a traceback).
MAX_RECORD_BYTES = 1 << 20


def bookkeeping(root: Path) -> Path:
    """The sweep's own folder under its output root (logs, failure records)."""
    return Path(root) / ".sweep"


def record_spec(spec: SweepSpec) -> None:
    """Note which spec file made a sweep under its output root (``vigor reproduce`` reads it): every spec
    that ran under the root, by file, so that two sweeps sharing a root (Figures 6 and 11, say) keep both."""
    folder = bookkeeping(spec.out)
    with writing(folder):
        folder.mkdir(parents=True, exist_ok=True)
    entry = {"spec": str(spec.file.resolve()), "name": spec.name}
    with writing(folder / "sweep.json"), open(folder / ".sweep.json.lock", "a") as guard:
        fcntl.flock(guard, fcntl.LOCK_EX)  # two sweeps starting together each add their own entry
        entries = [other for other in _spec_entries(spec.out) if other["spec"] != entry["spec"]]
        write_atomically(folder / "sweep.json", (json.dumps({"specs": [*entries, entry]}) + "\n").encode())


def _spec_entries(root: Path) -> list[dict[str, str]]:
    """The entries of ``sweep.json`` (``{"spec": file, "name": name}``; also the one-spec form of earlier
    versions), without those a damaged file or entry does not give."""
    try:
        recorded = json.loads((bookkeeping(root) / "sweep.json").read_text())
    except (OSError, ValueError, RecursionError):  # none yet, or damaged: the next record_spec rewrites it
        return []
    entries = recorded.get("specs", [recorded]) if isinstance(recorded, dict) else []
    return [
        {"spec": entry["spec"], "name": str(entry.get("name", ""))}
        for entry in (entries if isinstance(entries, list) else [])
        if isinstance(entry, dict) and isinstance(entry.get("spec"), str)
    ]


def recorded_spec(root: Path, name: str | None = None) -> Path | None:
    """The spec file that made the sweep under ``root`` (None when it noted none whose file still exists).
    Where several specs ran under ``root``, the one named ``name``; ``UserError`` when that does not tell."""
    found = {entry["spec"]: entry["name"] for entry in _spec_entries(root) if Path(entry["spec"]).is_file()}
    if len(found) > 1:
        found = {spec: named for spec, named in found.items() if named == name} or found
    if len(found) > 1:
        raise UserError(
            f"{bookkeeping(root) / 'sweep.json'}: the sweeps of {len(found)} specs ran under {root} "
            f"({', '.join(sorted(found))}), none of them named {name!r}; give each spec its own output root"
        )
    return Path(next(iter(found))) if found else None


def log_file(root: Path, run: SweepRun | str) -> Path:
    """The console log of ``run`` (or of the run with that id) under the sweep's output root."""
    return bookkeeping(root) / "logs" / f"{flat_id(run)}.log"


def failure_file(root: Path, run: SweepRun | str) -> Path:
    """The failure record of ``run`` (or of the run with that id) under the sweep's output root."""
    return bookkeeping(root) / "failed" / f"{flat_id(run)}.json"


def flat_id(run: SweepRun | str) -> str:
    return (run if isinstance(run, str) else run.id).replace("/", "__")


def record_failure(root: Path, run: SweepRun | str, error: str, returncode: int | None = None) -> None:
    """Write the failure record of ``run`` (or of the run with that id): its error, exit status and log."""
    file = failure_file(root, run)
    record = {
        "run": run if isinstance(run, str) else run.id,
        "error": error,
        "returncode": returncode,
        "log": str(log_file(root, run)),
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    with writing(file):  # atomically: a reader never takes a half-written record for a damaged one
        file.parent.mkdir(parents=True, exist_ok=True)
        write_atomically(file, (json.dumps(record, indent=1) + "\n").encode())


def read_failure(root: Path, run: SweepRun) -> dict[str, Any] | None:
    """The failure record of ``run`` (None when there is none or it is damaged, :func:`inspect_run`)."""
    record, problem = read_record(failure_file(root, run))
    return None if problem else record


def read_record(file: Path) -> tuple[dict[str, Any], str]:
    """``(record, "")`` of a failure record, or ``({}, problem)``: missing, unreadable, larger than
    :data:`MAX_RECORD_BYTES`, not JSON, or not a mapping whose ``error`` is text."""
    try:
        with open(file, "rb") as handle:
            raw = handle.read(MAX_RECORD_BYTES + 1)
    except OSError as error:
        return {}, f"{file}: cannot read ({error.strerror or type(error).__name__})"
    if len(raw) > MAX_RECORD_BYTES:
        return {}, f"{file}: damaged (larger than {MAX_RECORD_BYTES} bytes)"
    try:
        record = json.loads(raw.decode("utf-8"))
    except (ValueError, RecursionError):  # UnicodeDecodeError is a ValueError
        return {}, f"{file}: damaged (not JSON)"
    if not isinstance(record, dict) or not isinstance(record.get("error"), str):
        return {}, f"{file}: damaged (not a failure record: a mapping with an error message)"
    return record, ""
