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

from imitation.util import networks  # noqa: E402

from vigor.cli import app  # noqa: E402
from vigor.demos.builtin import builtin_dataset  # noqa: E402
from vigor.demos.dataset import save_dataset  # noqa: E402
from vigor.errors import UserError  # noqa: E402
from vigor.evaluation import split_summary  # noqa: E402
from vigor.methods import METHODS  # noqa: E402
from vigor.methods.state_action import imitation_logger  # noqa: E402
from vigor.runner import evaluate_run, prepare, resolve_config, train  # noqa: E402
from vigor.runs import RunDirectory  # noqa: E402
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
    context follows mode i % 3); returns its file, the demonstrations per context and the dataset."""
    dataset = builtin_dataset(get_task("planar-reacher"))
    keep = [i for i in range(dataset.trajectories.shape[1]) if i % 3 in modes]

    def cut(array):
        return None if array is None else array[:, keep]

    path = tmp_path / "modes.npz"
    kept = dataclasses.replace(
        dataset, trajectories=cut(dataset.trajectories), weights=cut(dataset.weights),
        descriptors=cut(dataset.descriptors),
    )  # fmt: skip
    save_dataset(kept, path)
    return path, len(keep), kept, np.array(keep) % 3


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
    # the paper's code's round: 2048 generator steps (1 environment there, 8 x 256 here), 2 discriminator
    # updates with Adam at imitation's default 1e-3, VecNormalize on observations and rewards
    assert (g.policy_layers, g.policy_width, g.n_steps * g.num_envs) == (2, 32, 2048)
    assert (g.discriminator_updates, g.discriminator_learning_rate, g.normalize) == (2, 1e-3, "obs_reward")
    assert gail.gail.actions == bcs.bc.actions == "mean" and gmm.bc.actions == "sample"
    rounds = {"planar-reacher": 488, "panda-reacher": 1464, "box-pusher": 488}
    assert METHODS["gail"](gail, get_task(task), None).num_iterations == rounds[task]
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
    # both evaluation modes of the paper's code: BC(S) and GAIL headline the mean action, BC-GMM(S) the
    # samples of each fixed component; the other mode beside it
    other = "mean_action" if method == "bcgmm-s" else "sampled"
    components = 5 if method == "bcgmm-s" else 1
    for split in ("train", "test"):
        for suffix in ("", f"_{other}"):
            keys = {
                f"{key}{suffix}"
                for key in ("success_rate", "success_rate_per_component", "distinct_solutions")
            }
            assert keys <= set(summary[split])
            assert len(summary[split][f"success_rate_per_component{suffix}"]) == components
    assert f"test/success_rate_{other}" in (out / "metrics.csv").read_text().splitlines()[0]
    lines = (out / "metrics.csv").read_text().splitlines()
    header = lines[0]
    # the method's own loop length (config.iterations, which it ignores, is 301)
    assert summary["iterations"] == len(lines) - 1 < 301
    assert (summary["time-steps"] == 960) if method == "gail" else (summary["epochs"] == 4)
    if method == "gail":
        assert all(
            k in header for k in ("gail/timesteps", "gail/disc_loss", "gail/disc_acc", "test/success_rate")
        )
    result = CliRunner().invoke(app, ["evaluate", str(out)])
    assert result.exit_code == 0, result.output


@pytest.mark.parametrize("normalize", ["none", "obs_reward"])
def test_gail_resume_after_interruption_is_bit_identical(tmp_path, normalize):
    # 4 x 45 steps a round: every round ends mid-episode (30 steps), so the next one must start afresh
    # in the interrupted and the uninterrupted run alike
    overrides = [*TINY["gail"], "gail.n_steps=45", "gail.total_timesteps=900", f"gail.normalize={normalize}"]
    config = resolve_config("planar-reacher", "gail", overrides=overrides)
    full = train(config, tmp_path / "full")

    def stop(done, total, row):
        if done >= 2 * 45 * 4:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(config, tmp_path / "cut", progress=stop)
    result = CliRunner().invoke(app, ["train", "--resume", str(tmp_path / "cut")])
    assert result.exit_code == 0, result.output
    resumed = json.loads((tmp_path / "cut" / "summary.json").read_text())
    assert resumed["test"] == full["test"] and resumed["train"] == full["train"]
    rows = [(tmp_path / name / "metrics.csv").read_text().splitlines() for name in ("full", "cut")]
    strip = [[",".join(line.split(",")[2:]) for line in table] for table in rows]  # without wall time
    assert strip[0] == strip[1] and len(strip[0]) == 1 + 5


@pytest.mark.parametrize("normalize", ["none", "obs", "obs_reward"])
def test_gail_normalisation_is_part_of_the_run(tmp_path, normalize):
    """Each ``gail.normalize`` setting trains; the observation statistics it learnt are in the checkpoint,
    so re-evaluating the final checkpoint (``vigor evaluate``) gives the summary of training itself."""
    overrides = [*TINY["gail"], f"gail.normalize={normalize}"]
    config = resolve_config("planar-reacher", "gail", overrides=overrides)
    summary = train(config, tmp_path / "run")
    _, _, _, splits = evaluate_run(RunDirectory(tmp_path / "run"))
    task = get_task("planar-reacher")
    for split in ("train", "test"):
        assert split_summary(task, splits[split]) == summary[split]
        assert {"success_rate", "success_rate_sampled", "distinct_solutions_sampled"} <= set(summary[split])
    state = RunDirectory(tmp_path / "run").load_checkpoint()
    assert (state["observation_stats"] is None) == (normalize == "none")
    assert (state["return_stats"] is None) == (normalize != "obs_reward")
    if normalize != "none":
        assert state["observation_stats"]["count"] > 960  # every generator step (and reset) updated them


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
    with networks.training(method.gail.reward_train):
        for _ in range(150):
            method.train_discriminator()
    generated = method.gail._gen_replay_buffer.sample(len(method.transitions))
    other = {k: getattr(generated, k) for k in ("obs", "acts", "next_obs", "dones")}
    expert = {k: getattr(method.transitions, k) for k in ("obs", "acts", "next_obs", "dones")}
    # the generator's transitions are stored normalised (gail.normalize): the experts' as the discriminator
    # sees them
    expert["obs"], expert["next_obs"] = method.observe(expert["obs"]), method.observe(expert["next_obs"])
    assert method.discriminator_accuracy(expert, other) > 0.9


#: Settings of the behaviour tests: the observation holds q_t and the context (a Markov state), 20 noisy
#: replays per demonstration (DART), evaluation with the components' means; docs/decisions.md says why.
CLOSED_LOOP = [
    "bc.epochs=100", "bc.batch_size=256", "bc.learning_rate=3e-3", "bc.log_std_init=-4",
    "env.joint_state=true", "bc.noisy_replays=20", "bc.noise_std=0.1", "bc.actions=mean",
    "evaluation.samples_per_component=4",
]  # fmt: skip
#: How far (in link lengths, the largest distance over the steps) a closed-loop end-effector path may lie
#: from the nearest demonstration of its mode; two demonstrations of one mode lie 0.26-1.18 apart.
PATH_TOLERANCE = 0.75


def _closed_loop(tmp_path, method, modes, overrides=()):
    """Train ``method`` on the built-in planar demonstrations of ``modes``; returns the task, the run's
    data, the train split's evaluation and the mode of each of its demonstrations ``[Ct, n]``."""
    path, demos, dataset, modes_kept = _mode_dataset(tmp_path, modes)
    config = resolve_config(
        "planar-reacher", method, overrides=[f"data.demos={path}", f"data.demos_per_context={demos}",
                                             *CLOSED_LOOP, *overrides],
    )  # fmt: skip
    task, data = prepare(config)
    trained = METHODS[method](config, task, data)
    trained.setup()
    while not trained.finished(0):
        trained.update(0, PhaseTimer())
    row, splits = trained.evaluate(0)
    # the split shuffles each context's demonstrations: find each one's mode by its ProMP weights
    rows = [int(np.flatnonzero(dataset.demo_context_ids == i)[0]) for i in data.train_ids]
    found = [[int(np.flatnonzero((dataset.weights[r] == w).all(-1))[0]) for w in ws]
             for r, ws in zip(rows, data.expert_weights, strict=True)]  # fmt: skip
    return task, data, row, splits["train"], modes_kept[np.array(found)]  # modes [Ct, n]


def _path_gaps(task, data, evaluation):
    """``[C, K, n]`` the largest distance over the steps between each component's mean end-effector path
    and each demonstration's, per train context."""
    C, n = data.expert_trajectories.shape[:2]
    demos = task.end_effector_path(
        torch.as_tensor(data.expert_trajectories.reshape(C * n, *data.expert_trajectories.shape[2:]))
    )
    demos = demos.numpy().reshape(C, 1, n, task.num_steps, -1)
    return np.linalg.norm(evaluation.mean_paths[:, :, None] - demos, axis=-1).max(-1)


def test_bc_s_reproduces_single_mode_demonstrations_closed_loop(tmp_path):
    """BC(S) on one mode, with noise injection: closed loop, it solves every train context and its path
    stays next to a demonstration. (Without the noisy replays the same run solves none: docs/decisions.md.)"""
    task, data, row, train, _ = _closed_loop(tmp_path, "bc-s", {0})
    assert row["train/success_rate"] == 1.0
    gaps = _path_gaps(task, data, train)  # [C, 1, n]
    assert gaps.min(-1).max() < PATH_TOLERANCE, gaps.min(-1)


def test_bcgmm_s_on_bimodal_demonstrations_evaluates_to_both_modes(tmp_path):
    """BC-GMM(S) (one fixed component per trajectory) on two modes: at every train context one component
    reproduces each mode closed loop, so the two are distinct solutions."""
    # 150 epochs: with the paper's observation timing 100 left one context's mode-0 component just short
    # of target 1 on one thread (docs/decisions.md)
    overrides = ["bc.num_components=2", "bc.train_mixture_weights=false", "bc.epochs=150"]
    task, data, row, train, mode_of = _closed_loop(tmp_path, "bcgmm-s", {0, 1}, overrides)
    assert row["train/success_rate"] == 1.0 and row["train/distinct_solutions"] == 2.0
    gaps = _path_gaps(task, data, train)  # [C, 2, n]
    success = train.component_metrics["success_rate"] >= 0.5  # [C, 2]
    for mode in (0, 1):
        closest = np.where(mode_of[:, None] == mode, gaps, np.inf).min(-1)  # [C, 2]
        assert ((closest < PATH_TOLERANCE) & success).any(axis=1).all(), (mode, closest)


@pytest.mark.parametrize("method", ["bc-s", "bcgmm-s"])
def test_minibatches_are_imitations_own_bit_for_bit(method):
    """The whole-tensor minibatches (ShuffledBatches) train exactly as imitation's DataLoader over the
    Transitions (set through its public set_demonstrations): the same orders, the same weights. A batch
    size that does not divide the transitions checks the dropped rest."""
    config = resolve_config("planar-reacher", method, overrides=["bc.epochs=3", "bc.batch_size=128"])
    task, data = prepare(config)
    weights = []
    for imitations_loader in (False, True):
        trained = METHODS[method](config, task, data)
        trained.setup()
        if imitations_loader:
            trained.trainer.set_demonstrations(trained.transitions.to_imitation())
        assert len(trained.transitions) % 128
        trained.update(0, PhaseTimer())
        weights.append(trained.trainer.policy.state_dict())
    assert all(torch.equal(weights[0][key], weights[1][key]) for key in weights[0])


def test_noisy_replays_need_noise():
    with pytest.raises(UserError, match="bc.noisy_replays=3 with bc.noise_std=0"):
        resolve_config("planar-reacher", "bc-s", overrides=["bc.noisy_replays=3", "bc.noise_std=0"])


def test_log_std_init_sets_the_initial_spread_of_both_policies(tmp_path):
    for method in ("bc-s", "bcgmm-s"):
        config = resolve_config("planar-reacher", method, overrides=["bc.log_std_init=-3", "bc.epochs=1"])
        task, data = prepare(config)
        trained = METHODS[method](config, task, data)
        trained.setup()
        log_std = trained.trainer.policy.log_std.detach()
        assert torch.equal(log_std, torch.full_like(log_std, -3.0)), method
