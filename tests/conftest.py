"""Shared fixtures: one torch thread, and the location of the shared human data (tests skip without it)."""

from __future__ import annotations

import os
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


_FUZZ_COUNTS: dict[str, int] = {}


@pytest.fixture(scope="session")
def fuzz_counts() -> dict[str, int]:
    """Cases generated per fuzz target (reported at the end of the session)."""
    return _FUZZ_COUNTS


def pytest_terminal_summary(terminalreporter) -> None:
    if _FUZZ_COUNTS:
        cases = ", ".join(f"{name}: {count}" for name, count in _FUZZ_COUNTS.items())
        terminalreporter.write_line(f"fuzz cases generated: {cases}")
