"""The state-action baselines BC(S), BC-GMM(S) and GAIL (imitation + Stable-Baselines3): the packaged
configs, what they learn in short runs, their run directories through the CLI and GAIL's resume."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

pytest.importorskip("imitation")

from vigor.cli import app  # noqa: E402
from vigor.demos.builtin import builtin_dataset  # noqa: E402
from vigor.demos.dataset import save_dataset  # noqa: E402
from vigor.methods import METHODS  # noqa: E402
from vigor.methods.state_action import imitation_logger  # noqa: E402
from vigor.runner import prepare, resolve_config, train  # noqa: E402
from vigor.runtime import PhaseTimer  # noqa: E402
from vigor.tasks import get_task  # noqa: E402

TINY = {
    "bc-s": ["bc.epochs=4", "evaluation.samples_per_component=2"],
    "bcgmm-s": ["bc.epochs=4", "evaluation.samples_per_component=2"],
    "gail": [
        "gail.total_timesteps=960",
        "gail.n_steps=60",
        "gail.num_envs=4",
        "evaluation.samples_per_component=2",
    ],
}


def _mode_dataset(tmp_path, modes):
    """The built-in planar dataset with only the demonstrations of ``modes`` (demonstration i of a
    context follows mode i % 3)."""
    dataset = builtin_dataset(get_task("planar-reacher"))
    keep = [i for i in range(dataset.trajectories.shape[1]) if i % 3 in modes]

    def cut(array):
        return None if array is None else array[:, keep]

    path = tmp_path / "modes.npz"
    save_dataset(
        dataclasses.replace(
            dataset, trajectories=cut(dataset.trajectories), weights=cut(dataset.weights),
            descriptors=cut(dataset.descriptors),
        ),
        path,
    )  # fmt: skip
    return path, len(keep)


@pytest.mark.parametrize("task", ["planar-reacher", "panda-reacher", "box-pusher"])
def test_packaged_configs_hold_tables_4_5_8(task):
    bcs = resolve_config(task, "bc-s")
    gmm = resolve_config(task, "bcgmm-s")
    gail = resolve_config(task, "gail")
    table4 = {
        "planar-reacher": (2, 64, 128, 1),
        "panda-reacher": (2, 32, 64, 1),
        "box-pusher": (3, 64, 64, 1),
    }
    assert (bcs.bc.layers, bcs.bc.width, bcs.bc.batch_size, bcs.env.frame_stack) == table4[task]
    table5 = {
        "planar-reacher": (2, 64, 64, 5, True),
        "panda-reacher": (2, 64, 64, 1, True),
        "box-pusher": (3, 64, 64, 1, False),
    }
    assert (gmm.bc.layers, gmm.bc.width, gmm.bc.batch_size, gmm.env.frame_stack,
            gmm.bc.train_mixture_weights) == table5[task]  # fmt: skip
    assert gmm.bc.num_components == 5 and bcs.bc.epochs == gmm.bc.epochs == 3000
    assert bcs.bc.entropy_weight == gmm.bc.entropy_weight == 1e-3
    g = gail.gail
    table8 = {
        "planar-reacher": (2, 32, 128, 128, 1_000_000, 5),
        "panda-reacher": (2, 64, 64, 64, 3_000_000, 5),
        "box-pusher": (3, 64, 64, 256, 1_000_000, 1),
    }
    assert (g.discriminator_layers, g.discriminator_width, g.discriminator_batch_size, g.policy_batch_size,
            g.total_timesteps, gail.env.frame_stack) == table8[task]  # fmt: skip
    assert (g.policy_layers, g.policy_width, g.n_steps) == (2, 32, 2048)
    encoding = {"planar-reacher": (False, False, True), "panda-reacher": (True, True, False)}
    if task in encoding:
        assert (bcs.env.target_encoding, gmm.env.target_encoding, gail.env.target_encoding) == encoding[task]


@pytest.mark.parametrize("method", ["bc-s", "bcgmm-s", "gail"])
def test_cli_run_directory_and_evaluate(method, tmp_path):
    out = tmp_path / method
    sets = [arg for s in TINY[method] for arg in ("--set", s)]
    result = CliRunner().invoke(
        app, ["train", "planar-reacher", "--method", method, *sets, "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    for name in ("config.yaml", "metrics.csv", "timings.csv", "summary.json", "checkpoints/state.pt"):
        assert (out / name).is_file(), name
    assert (out / "plots" / "test_policies.png").is_file() and (out / "imitation").is_dir()
    summary = json.loads((out / "summary.json").read_text())
    for split in ("train", "test"):
        assert {"success_rate", "success_rate_per_component", "distinct_solutions"} <= set(summary[split])
    components = 5 if method == "bcgmm-s" else 1
    assert len(summary["test"]["success_rate_per_component"]) == components
    header = (out / "metrics.csv").read_text().splitlines()[0]
    if method == "gail":
        assert all(
            k in header for k in ("gail/timesteps", "gail/disc_loss", "gail/disc_acc", "test/success_rate")
        )
    result = CliRunner().invoke(app, ["evaluate", str(out)])
    assert result.exit_code == 0, result.output


def test_gail_resume_after_interruption_is_bit_identical(tmp_path):
    config = resolve_config("planar-reacher", "gail", overrides=TINY["gail"])
    full = train(config, tmp_path / "full")

    def stop(done, total, row):
        if done >= 2 * 60 * 4:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(config, tmp_path / "cut", progress=stop)
    result = CliRunner().invoke(app, ["train", "--resume", str(tmp_path / "cut")])
    assert result.exit_code == 0, result.output
    resumed = json.loads((tmp_path / "cut" / "summary.json").read_text())
    assert resumed["test"] == full["test"] and resumed["train"] == full["train"]
    rows = [(tmp_path / name / "metrics.csv").read_text().splitlines() for name in ("full", "cut")]
    strip = [[",".join(line.split(",")[2:]) for line in table] for table in rows]  # without wall time
    assert strip[0] == strip[1]


def test_gail_discriminator_separates_expert_from_random_policy(tmp_path):
    """With a random (initial) generator, a short run of discriminator updates tells the expert
    transitions from the generator's with accuracy above 0.9."""
    config = resolve_config(
        "planar-reacher", "gail", overrides=[*TINY["gail"], "gail.discriminator_learning_rate=3e-3"]
    )
    task, data = prepare(config)
    method = METHODS["gail"](config, task, data)
    method.setup()
    method.gail.logger = imitation_logger(tmp_path)
    method.gail.train_gen(method.gail.gen_train_timesteps)  # random-policy transitions
    for _ in range(150):
        method.gail.train_disc()
    generated = method.gail._gen_replay_buffer.sample(len(method.transitions))
    other = {k: getattr(generated, k) for k in ("obs", "acts", "next_obs", "dones")}
    expert = {k: getattr(method.transitions, k) for k in ("obs", "acts", "next_obs", "dones")}
    assert method.discriminator_accuracy(expert, other) > 0.9


@pytest.mark.xfail(
    reason="open (docs/decisions.md, 'BC(S) closed loop'): BC(S) fits the expert actions (median error 15 % "
    "after 1500 epochs, also with the joint configuration and context observed) but compounding errors take "
    "it off the demonstrations: deviations of 0.01 rad at step 0 grow to 0.5 rad by step 9, also for an MLP "
    "regressed on normalised inputs to a median error of 0.0016 rad; success 0.0-0.67 on the train contexts",
    strict=False,
)
def test_bc_s_reproduces_single_mode_demonstrations_closed_loop(tmp_path):
    path, demos = _mode_dataset(tmp_path, {0})
    config = resolve_config(
        "planar-reacher", "bc-s",
        overrides=[f"data.demos={path}", f"data.demos_per_context={demos}", "bc.epochs=300",
                   "bc.batch_size=32", "bc.learning_rate=3e-3", "evaluation.samples_per_component=4",
                   "bc.actions=mean", "env.joint_state=true", "bc.log_std_init=-4"],
    )  # fmt: skip
    task, data = prepare(config)
    method = METHODS["bc-s"](config, task, data)
    method.setup()
    while not method.finished(0):
        method.update(0, PhaseTimer())
    policy = method.trainer.policy
    with torch.no_grad():
        means = policy.get_distribution(torch.tensor(method.transitions.obs)).distribution.mean.numpy()
    error = np.abs(means - method.transitions.acts)
    print("median action error", np.median(error), "of actions", np.median(np.abs(method.transitions.acts)))
    row, splits = method.evaluate(0)
    print("closed loop, train contexts", {k: v for k, v in row.items() if k.startswith("train/")})
    assert row["train/success_rate"] == 1.0


def test_log_std_init_sets_the_initial_spread_of_both_policies(tmp_path):
    for method in ("bc-s", "bcgmm-s"):
        config = resolve_config("planar-reacher", method, overrides=["bc.log_std_init=-3", "bc.epochs=1"])
        task, data = prepare(config)
        trained = METHODS[method](config, task, data)
        trained.setup()
        log_std = trained.trainer.policy.log_std.detach()
        assert torch.equal(log_std, torch.full_like(log_std, -3.0)), method
