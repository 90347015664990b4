"""Shared fixtures: one torch thread, the location of the shared human data (tests skip without it), and a
command run with its peak memory measured; the fuzz counts of pytest-xdist's workers summed for the report."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

torch.set_num_threads(1)

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
HUMAN_PLANAR = SHARED / "datasets" / "vigor-human-demos" / "planar_reacher"


@pytest.fixture
def human_planar() -> Path:
    """The original repository's planar data folder, or a skip when ../shared is absent."""
    if not HUMAN_PLANAR.is_dir():
        pytest.skip(f"human planar data not found at {HUMAN_PLANAR} (../shared is absent)")
    return HUMAN_PLANAR


#: runs the command given as its arguments, then prints the peak resident memory of that child alone (MB)
_PEAK_WRAPPER = (
    "import resource, subprocess, sys\n"
    "code = subprocess.call(sys.argv[1:], stdout=subprocess.DEVNULL)\n"
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024)\n"
    "sys.exit(code)\n"
)


def _vigor_with_peak(
    *args: str, cwd: Path, env: dict[str, str] | None = None
) -> tuple[int, str, float, float]:
    started = time.monotonic()
    result = subprocess.run(
        [sys.executable, "-c", _PEAK_WRAPPER, sys.executable, "-m", "vigor", *args], capture_output=True,
        text=True, cwd=cwd, timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1", **(env or {})},
    )  # fmt: skip
    return result.returncode, result.stderr, time.monotonic() - started, float(result.stdout)


@pytest.fixture
def vigor_with_peak():
    """``vigor_with_peak(*args, cwd=..., env=None)`` runs ``vigor ARGS`` as the child of a fresh interpreter
    and returns its exit status, its stderr, its wall time (s) and its peak resident memory (MB, the child's
    alone, start-up included)."""
    return _vigor_with_peak


_FUZZ_COUNTS: dict[str, int] = {}


@pytest.fixture(scope="session")
def fuzz_counts() -> dict[str, int]:
    """Cases generated per fuzz target (reported at the end of the session)."""
    return _FUZZ_COUNTS


def pytest_sessionfinish(session) -> None:
    """An xdist worker hands its fuzz counts to the controller, which reports them."""
    if hasattr(session.config, "workeroutput"):
        session.config.workeroutput["fuzz_counts"] = dict(_FUZZ_COUNTS)


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error) -> None:
    for name, count in getattr(node, "workeroutput", {}).get("fuzz_counts", {}).items():
        _FUZZ_COUNTS[name] = _FUZZ_COUNTS.get(name, 0) + count


def pytest_terminal_summary(terminalreporter) -> None:
    if _FUZZ_COUNTS:
        cases = ", ".join(f"{name}: {count}" for name, count in _FUZZ_COUNTS.items())
        terminalreporter.write_line(f"fuzz cases generated: {cases}")
