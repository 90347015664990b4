"""``scripts/local-slurm.sh stop`` ends the daemons the script started, by their recorded PIDs, and never
a process that merely has a daemon's name (on a node of a real cluster, the cluster's own daemons)."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "local-slurm.sh"


def _daemon(folder: Path, name: str) -> subprocess.Popen:
    """A stand-in process whose name (``/proc/PID/comm``) is ``name``: a copy of ``sleep``."""
    binary = folder / name
    if not binary.exists():
        shutil.copy(shutil.which("sleep"), binary)
    return subprocess.Popen([str(binary), "60"])


def _alive(process: subprocess.Popen) -> bool:
    return process.poll() is None


def test_stop_ends_only_the_daemons_it_recorded(tmp_path):
    state = tmp_path / "state"
    (state / "pids").mkdir(parents=True)
    ours = _daemon(tmp_path, "slurmd")
    foreign = [_daemon(tmp_path, name) for name in ("slurmd", "slurmctld", "munged")]
    impostor = _daemon(tmp_path, "sleeper")  # a recorded PID that now belongs to another program
    (state / "pids" / "slurmd.pid").write_text(f"{ours.pid}\n")
    (state / "pids" / "slurmctld.pid").write_text(f"{impostor.pid}\n")
    try:
        time.sleep(0.2)
        result = subprocess.run(
            ["bash", str(SCRIPT), "stop"], env={**os.environ, "LOCAL_SLURM_STATE": str(state)},
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert result.returncode == 0, result.stderr
        ours.wait(timeout=10)
        assert all(_alive(process) for process in (*foreign, impostor))
        assert not list((state / "pids").iterdir())  # the records are gone
    finally:
        for process in (ours, *foreign, impostor):
            process.kill()
            process.wait()
