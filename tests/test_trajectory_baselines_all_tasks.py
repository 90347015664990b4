"""The trajectory baselines (EM+D-REX, BC(T), BC-GMM(T)) run end to end on the Panda Reacher and the Box
Pusher with their packaged configs (the planar runs are tested in test_drex.py / test_bc_trajectory.py):
each writes the run directory contract, with per-component results for the mixture methods."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from vigor.cli import app

#: Small enough for the suite; the policy samples stay the configs' (a full-rank surrogate per component).
SHRINK = {
    "drex": [
        "drex.num_samples=40", "discriminator.num_discriminators=2", "discriminator.channels=8",
        "discriminator.max_epochs=2", "discriminator.warmup=0", "policy.num_components=2",
    ],
    "bc-t": ["bc.epochs=8", "bc.width=16"],
    "bcgmm-t": ["bc.epochs=8", "bc.width=16"],
}  # fmt: skip
COMPONENTS = {"drex": 2, "bc-t": 1, "bcgmm-t": 5}


@pytest.mark.parametrize("method", ["drex", "bc-t", "bcgmm-t"])
@pytest.mark.parametrize("task", ["panda-reacher", "box-pusher"])
def test_trajectory_baseline_runs_on_task(tmp_path, task, method):
    overrides = [
        "data.num_train_contexts=2", "data.num_test_contexts=1", "evaluation.samples_per_component=2",
        *SHRINK[method],
    ]  # fmt: skip
    args = ["train", task, "--method", method, "--out", str(tmp_path / "run"), "--seed", "1"]
    if method == "drex":
        args += ["--iterations", "1"]
    result = CliRunner().invoke(app, [*args, *[part for o in overrides for part in ("--set", o)]])
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["task"] == task and summary["method"] == method
    for split in ("train", "test"):
        assert len(summary[split]["success_rate_per_component"]) == COMPONENTS[method]
        assert 0.0 <= summary[split]["success_rate"] <= 1.0
        assert summary[split]["distinct_solutions"] >= 0.0
    if method == "drex":
        learning = summary["reward_learning"]
        assert learning["em_components"] == 1 and len(learning["members"]["epochs"]) == 2
        assert learning["samples_per_level_and_context"] == 40 // (len(learning["noise_multipliers"]) * 2)
    for plot in ("train_policies.png", "test_policies.png", "learning_curves.png"):
        assert (tmp_path / "run" / "plots" / plot).is_file()
