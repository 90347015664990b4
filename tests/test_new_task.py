"""The extension point works as documented: a task in one file outside the package (docs/new-task.md),
registered, trains VIGOR through the library and the command line."""

from __future__ import annotations

import json

import numpy as np
import pytest
from extension.one_link_reacher import SPEC, OneLinkReacher
from typer.testing import CliRunner

from vigor.cli import app
from vigor.demos import builtin_dataset
from vigor.evaluation import evaluate_expert
from vigor.runner import resolve_config, train
from vigor.tasks import TASKS, register_task, unregister_task

SMALL = [
    "data.num_train_contexts=3", "data.num_test_contexts=2", "data.demos_per_context=4",
    "policy.num_components=2", "policy.samples_per_component=64", "evaluation.samples_per_component=20",
    "discriminator.num_discriminators=2", "discriminator.max_epochs=5",
]  # fmt: skip


@pytest.fixture
def registered():
    register_task(SPEC)
    yield SPEC
    unregister_task(SPEC.name)
    assert SPEC.name not in TASKS


def test_the_expert_is_successful_and_versatile(registered):
    task = OneLinkReacher()
    dataset = builtin_dataset(task)
    result = evaluate_expert(task, dataset.trajectories, dataset.demo_contexts)
    assert result["success_rate"] == 1.0
    assert result["distinct_solutions"] == 2.0  # counter-clockwise and clockwise


def test_vigor_trains_on_a_registered_task(registered, tmp_path):
    config = resolve_config("one-link-reacher", "vigor", overrides=SMALL, iterations=3, seed=1)
    summary = train(config, tmp_path / "run")
    assert summary["task"] == "one-link-reacher" and summary["iterations"] == 3
    for split in ("train", "test"):
        assert 0.0 <= summary[split]["success_rate"] <= 1.0
        assert len(summary[split]["success_rate_per_component"]) == 2
        assert np.isfinite(summary[split]["distance_to_target"])
    assert summary["expert"]["success_rate"] == 1.0
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 and "test/distance_to_target" in rows[0]
    for plot in ("train_policies.png", "test_policies.png", "learning_curves.png"):
        assert (tmp_path / "run" / "plots" / plot).stat().st_size > 1000


def test_the_command_line_knows_a_registered_task(registered, tmp_path):
    out = tmp_path / "cli"
    args = ["train", "one-link-reacher", "--iterations", "2", "--out", str(out)]
    result = CliRunner().invoke(app, [*args, *(item for s in SMALL for item in ("--set", s))])
    assert result.exit_code == 0, result.output
    assert "ships no config for vigor" in result.output  # the defaults apply, and the user is told
    assert json.loads((out / "summary.json").read_text())["task"] == "one-link-reacher"


@pytest.mark.parametrize("method", ["vigor", "drex", "bc-t", "bcgmm-t", "bc-s", "bcgmm-s", "gail"])
def test_a_task_without_configs_runs_each_method_with_the_planar_reachers_settings(registered, method):
    """Without a packaged config a method gets its paper settings (the Planar Reacher's), not the bare
    section defaults: a BC-GMM of 5 components, BC(S) and GAIL scored on their mean actions, D-REX's
    reward network. Only the data layout and the reachers' own env option differ."""
    ours = resolve_config("one-link-reacher", method).to_dict()
    planar = resolve_config("planar-reacher", method).to_dict()
    for values in (ours, planar):
        values.pop("task"), values.pop("data")
        values.get("env", {}).pop("target_encoding", None)
    assert ours == planar
