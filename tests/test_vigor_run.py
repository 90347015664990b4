"""End-to-end VIGOR runs: the run directory contract, determinism, resume after SIGKILL, ablation switches."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from vigor.runtime import native_bfloat16_units

# Small but complete runs: every phase of Algorithm 1 runs, with fewer samples and contexts.
SMALL = [
    "--set",
    "policy.samples_per_component=400",
    "--set",
    "evaluation.samples_per_component=20",
    "--set",
    "data.num_train_contexts=3",
    "--set",
    "data.num_test_contexts=2",
    "--set",
    "policy.num_components=2",
    "--set",
    "discriminator.num_discriminators=2",
]


def vigor(*args: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "vigor.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=timeout
    )


def rows_without_wall_time(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in csv.DictReader(handle)]


def summary_without_wall_time(path: Path) -> dict:
    summary = json.loads(path.read_text())
    summary.pop("wall_time_s")
    return summary


@pytest.mark.parametrize("threads", ["1", "2"])
def test_run_directory_contract_and_same_seed_same_metrics(tmp_path, threads):
    """Same seed and same thread count, same numbers (two threads sum some products in another order than
    one, so across thread counts the numbers differ in the last bits and then drift: docs/decisions.md)."""
    for name in ("a", "b"):
        result = vigor(
            "train", "planar-reacher", "--iterations", "3", "--seed", "7", "--out", name,
            "--threads", threads, *SMALL, cwd=tmp_path,
        )  # fmt: skip
        assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["threads"] == int(threads)
    assert summary["bfloat16_units"] == native_bfloat16_units()
    # the GPU the discriminators ran on (default_device picks CUDA whenever torch sees it)
    assert summary["cuda_device"] == (torch.cuda.get_device_name(0) if torch.cuda.is_available() else None)
    assert rows_without_wall_time(tmp_path / "a" / "metrics.csv") == rows_without_wall_time(
        tmp_path / "b" / "metrics.csv"
    )
    run = tmp_path / "a"
    config = yaml.safe_load((run / "config.yaml").read_text())
    assert config["seed"] == 7 and config["task"] == "planar-reacher" and config["method"] == "vigor"
    assert "vigor_version" in config and config["policy"]["num_components"] == 2
    rows = rows_without_wall_time(run / "metrics.csv")
    assert [r["iteration"] for r in rows] == ["0", "1", "2"]
    for column in (
        "test/success_rate",
        "test/distance_to_boundary",
        "discriminator/loss",
        "discriminator/accuracy",
        "train/success_rate",
        "policy/failed_duals",
    ):
        assert column in rows[0]
    assert rows == rows_without_wall_time(tmp_path / "b" / "metrics.csv")
    summary = json.loads((run / "summary.json").read_text())
    for key in ("task", "method", "seed", "iterations", "wall_time_s", "train", "test", "expert"):
        assert key in summary
    for split in ("train", "test"):
        assert len(summary[split]["success_rate_per_component"]) == 2
        for key in ("success_rate", "distance_to_boundary", "distinct_solutions"):
            assert key in summary[split]
    assert summary["expert"]["success_rate"] == 1.0
    assert (run / "checkpoints" / "state.pt").is_file()
    evaluated = vigor("evaluate", "a", cwd=tmp_path)
    assert evaluated.returncode == 0, evaluated.stderr
    assert "success_rate" in evaluated.stdout
    (run / "plots" / "test_policies.png").unlink()
    plotted = vigor("plot", "a", cwd=tmp_path)
    assert plotted.returncode == 0, plotted.stderr
    for plot in ("train_policies.png", "test_policies.png", "learning_curves.png"):
        assert (run / "plots" / plot).stat().st_size > 1000
    assert summary_without_wall_time(run / "summary.json") == summary_without_wall_time(
        tmp_path / "b" / "summary.json"
    )


def test_resume_after_sigkill_matches_uninterrupted_run(tmp_path):
    args = ["train", "planar-reacher", "--iterations", "8", "--seed", "3", *SMALL]
    reference = vigor(*args, "--out", "full", cwd=tmp_path)
    assert reference.returncode == 0, reference.stderr

    env = dict(os.environ, OMP_NUM_THREADS="1")
    process = subprocess.Popen(
        [sys.executable, "-m", "vigor.cli", *args, "--out", "killed"],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    metrics = tmp_path / "killed" / "metrics.csv"
    deadline = time.time() + 240
    while time.time() < deadline:  # kill once a few iterations are done, mid-way through the run
        if metrics.exists() and len(metrics.read_text().splitlines()) >= 4:
            break
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert not (tmp_path / "killed" / "summary.json").exists()

    resumed = vigor("train", "planar-reacher", "--resume", "killed", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    assert summary_without_wall_time(tmp_path / "killed" / "summary.json") == summary_without_wall_time(
        tmp_path / "full" / "summary.json"
    )
    assert rows_without_wall_time(metrics) == rows_without_wall_time(tmp_path / "full" / "metrics.csv")


@pytest.mark.parametrize(
    "switch",
    [
        "descriptor=angles",
        "descriptor=linkwise",
        "discriminator.architecture=mlp",
        "discriminator.architecture=lstm",
        "discriminator.loss=trajectory",
        "discriminator.layers=3",
        "discriminator.channels=16",
        "discriminator.num_discriminators=1",
        "policy.num_components=1",
        "data.num_train_contexts=2",
        "data.demos_per_context=2",
        "data.demonstrations=raw",
    ],
)
def test_ablation_switches_run(tmp_path, switch):
    result = vigor(
        "train", "planar-reacher", "--iterations", "2", "--out", "run", *SMALL, "--set", switch, cwd=tmp_path
    )
    assert result.returncode == 0, result.stderr
    key, value = switch.split("=")
    config = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    node = config
    for part in key.split(".")[:-1]:
        node = node[part]
    assert str(node[key.split(".")[-1]]) == value
    assert (tmp_path / "run" / "summary.json").is_file()
