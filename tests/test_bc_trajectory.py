"""BC(T) and BC-GMM(T): the hand-written gradients, multimodality on synthetic data, and end-to-end runs
through the CLI (run directory contract, determinism, resume, missing weights)."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from vigor.cli import app
from vigor.errors import UserError
from vigor.methods import METHODS, driver
from vigor.methods.bc_trajectory import (
    TrajectoryBC,
    TrajectoryBCConfig,
    TrajectoryBCTrainer,
    TrajectoryMixtureBC,
    fit_trajectory_bc,
    log_every,
)
from vigor.optim import Adam, EarlyStopping
from vigor.policy.mdn import MixtureDensityMLP
from vigor.runner import prepare, resolve_config, train
from vigor.runs import RunDirectory

D_ = torch.distributions


# ------------------------------------------------------------------------------------------ the model
@pytest.mark.parametrize(
    ("components", "train_weights", "layers"), [(1, False, 2), (5, False, 3), (4, True, 2), (3, True, 0)]
)
def test_gradient_and_loss_match_autograd_on_mixture_same_family(components, train_weights, layers):
    """The manual backward pass equals autograd of imitation's loss on torch's MixtureSameFamily with the
    "independent_gaussian" entropy sum_k w_k H(N_k) + H(w)."""
    torch.manual_seed(0)
    K, D, weight = components, 6, 0.1
    net = MixtureDensityMLP(3, D, layers, 16, K, train_weights)
    net.params.add_(0.3 * torch.randn_like(net.params))  # away from the near-zero initial heads
    x, y = torch.randn(7, 3), torch.randn(7, D)
    net.loss_and_grad(x, y, weight)

    theta = net.params.clone().requires_grad_()
    p = net._views(theta)
    h = x
    for i in range(layers):
        h = torch.tanh(h @ p[2 * i].t() + p[2 * i + 1])
    out = h @ p[2 * layers].t() + p[2 * layers + 1]
    means = out[:, : K * D].reshape(-1, K, D)
    logits = out[:, K * D :] if train_weights else torch.zeros(7, K)
    gaussians = D_.Independent(D_.Normal(means, torch.exp(p[-1]).expand(7, K, D)), 1)
    categorical = D_.Categorical(logits=logits)
    mixture = D_.MixtureSameFamily(categorical, gaussians)
    entropy = (categorical.probs * gaussians.entropy()).sum(-1) + categorical.entropy()
    loss = -mixture.log_prob(y).mean() - weight * entropy.mean()
    loss.backward()

    torch.testing.assert_close(net.grad, theta.grad, rtol=1e-5, atol=2e-6)
    terms = net.loss_terms(x, y, weight)
    assert terms["loss"] == pytest.approx(loss.item(), abs=1e-5)
    assert terms["entropy"] == pytest.approx(entropy.mean().item(), abs=1e-5)


@pytest.mark.parametrize(
    "args",
    [(2, 30, 4, 256, 1, False), (3, 12, 0, 8, 4, True), (2, 30, 2, 16, 5, False), (1, 7, 1, 3, 1, True)],
)
def test_parameter_count_without_building_the_network(args):
    """The memory estimate counts the parameters from the layout alone (a width of 8192 is 800 MB)."""
    assert MixtureDensityMLP.num_parameters(*args) == MixtureDensityMLP(*args).params.numel()


def test_initialisation_is_sb3_like():
    torch.manual_seed(0)
    net = MixtureDensityMLP(4, 25, 2, 64, 5, False)
    first, hidden = net._views(net.params)[0], net._views(net.params)[2]  # [64, 4], [64, 64]
    torch.testing.assert_close(first.t() @ first, 2.0 * torch.eye(4), atol=1e-4, rtol=0)  # gain sqrt 2
    torch.testing.assert_close(hidden @ hidden.t(), 2.0 * torch.eye(64), atol=1e-4, rtol=0)
    head = net._views(net.params)[4].reshape(5, 25, 64)
    torch.testing.assert_close(head[1] @ head[1].t(), 1e-4 * torch.eye(25), atol=1e-8, rtol=0)  # gain 0.01
    assert torch.all(net.log_std == 0)


@pytest.mark.parametrize("fused", [True, False])
def test_flat_adam_matches_torch_adam(fused, monkeypatch):
    """One flat vector with a hand-written gradient: torch's fused kernel, and without it (older torch) the
    plain tensor-op update; a state saved under the older ``step`` key still loads."""
    if not fused:
        monkeypatch.delattr(torch, "_fused_adam_", raising=False)
    params, grad = torch.randn(50), torch.zeros(50)
    ours = Adam(params, lr=1e-2, grad=grad)
    reference = params.clone().requires_grad_()
    adam = torch.optim.Adam([reference], lr=1e-2)
    for _ in range(20):
        g = torch.randn(50)
        grad.copy_(g)
        ours.step()
        reference.grad = g.clone()
        adam.step()
    torch.testing.assert_close(params, reference.detach())
    state = ours.state_dict()
    restored = Adam(params.clone(), lr=1e-2, grad=torch.zeros(50))
    state["step"] = state.pop("steps")  # the older layout
    restored.load_state_dict(state)
    assert float(restored.steps) == 20 and torch.equal(restored.exp_avg_sq, ours.exp_avg_sq)


# ------------------------------------------------------------------------------------------ multimodality
OFFSET = np.array([1.5, -1.5, 1.0])  # the two modes are f(c) +- OFFSET, 2 * |OFFSET| = 4.7 apart


def _mode_centre(c: np.ndarray) -> np.ndarray:
    return np.concatenate([c, 0.5 * c, -c], axis=-1)


def _bimodal_data(num_contexts: int = 8, demos: int = 6):
    """Contexts on [0.5, 2] (not centred at 0: the near-odd initial networks would otherwise swap modes at
    c = 0), half the demonstrations on each mode, noise 0.02."""
    rng = np.random.default_rng(0)
    contexts = np.linspace(0.5, 2.0, num_contexts)[:, None]
    sign = np.tile([1.0, -1.0], demos // 2)
    weights = _mode_centre(contexts)[:, None, :] + sign[None, :, None] * OFFSET
    weights = weights + 0.02 * rng.normal(size=weights.shape)
    held_out = (contexts[1:] + contexts[:-1]) / 2
    return contexts, weights, held_out


def test_bc_gmm_recovers_both_modes_and_bc_averages_them():
    contexts, weights, held_out = _bimodal_data()
    small = {"layers": 2, "width": 32, "epochs": 300, "learning_rate": 3e-3, "batch_size": 8}
    modes = np.stack([_mode_centre(held_out) + OFFSET, _mode_centre(held_out) - OFFSET], axis=1)  # [C, 2, D]
    # Tolerance 0.2: under 5 % of the modes' separation, ten times the noise of a mode's demonstrations
    # (3 per context, std 0.02 per coordinate); measured 0.05 (BC-GMM) and 0.08 (BC) at 300 epochs.
    tolerance = 0.2

    mixture = fit_trajectory_bc(contexts, weights, TrajectoryBCConfig(num_components=5, **small))
    means = mixture.policies(torch.as_tensor(held_out)).means.numpy()  # [C, 5, D]
    distance = np.linalg.norm(means[:, :, None] - modes[:, None], axis=-1)  # [C, K, 2]
    assert distance.min(axis=1).max() < tolerance  # every held-out context: a component on each mode

    single = fit_trajectory_bc(contexts, weights, TrajectoryBCConfig(num_components=1, **small))
    mean = single.policies(torch.as_tensor(held_out)).means.numpy()[:, 0]  # [C, D]
    assert np.linalg.norm(mean - _mode_centre(held_out), axis=-1).max() < tolerance  # between the modes
    assert np.linalg.norm(mean[:, None] - modes, axis=-1).min() > np.linalg.norm(OFFSET) - tolerance
    assert single.metrics()["bc/mean_log_std"] > 0.0  # the unimodal Gaussian covers both modes instead


def _trainer(seed: int = 0, **changes) -> TrajectoryBCTrainer:
    """A small trainer on the bimodal data (48 demonstrations, 6 minibatches per epoch), patience 3; the
    initial weights and the shuffles from ``seed``."""
    contexts, weights, _ = _bimodal_data()
    settings = {"layers": 1, "width": 8, "epochs": 100000, "patience": 3, "learning_rate": 0.3}
    bc = TrajectoryBCConfig(**{**settings, "batch_size": 8, **changes})
    inputs = torch.as_tensor(contexts, dtype=torch.float32).repeat_interleave(weights.shape[1], dim=0)
    targets = torch.as_tensor(weights.reshape(-1, weights.shape[-1]), dtype=torch.float32)
    torch.manual_seed(seed)  # the initial weights
    return TrajectoryBCTrainer(inputs, targets, bc, torch.Generator().manual_seed(seed))


def test_early_stopping_stops_and_keeps_the_best_parameters():
    contexts, weights, _ = _bimodal_data()
    bc = TrajectoryBCConfig(layers=1, width=8, epochs=100000, patience=3, learning_rate=0.3, batch_size=8)
    trainer = fit_trajectory_bc(contexts, weights, bc)
    assert trainer.stopped and trainer.epoch < bc.epochs
    loss = trainer.net.loss_terms(trainer.inputs, trainer.targets, bc.entropy_weight)["loss"]
    assert loss == pytest.approx(float(trainer.early.best_loss[0]))


def test_early_stopping_is_the_shared_one_and_stops_after_patience_epochs_without_improvement(monkeypatch):
    """The trainer's early stopping is :class:`vigor.optim.EarlyStopping` with one member and no warmup:
    on a scripted loss, the first epoch counts, only a strictly lower loss improves, and ``patience``
    epochs after the best one training stops with the best epoch's parameters back."""
    trainer = _trainer(learning_rate=0.01)
    assert isinstance(trainer.early, EarlyStopping) and trainer.early.active.shape == (1,)
    # epoch:  0    1    2    3    4    5 (best)  6    7    8: the third epoch without a better loss
    losses = iter([5.0, 4.0, 3.0, 3.5, 3.0, 2.9, 4.0, 2.95, math.nan, 1.0])
    after_epoch = []  # the parameters after every epoch, when its loss is computed

    def scripted_loss(x, y, entropy_weight):
        after_epoch.append(trainer.net.params.clone())
        return {"loss": next(losses)}

    monkeypatch.setattr(trainer.net, "loss_terms", scripted_loss)
    assert trainer.train(100) == 9  # the stopping epoch counts as run
    assert trainer.stopped and trainer.done and trainer.epoch == 9 and trainer.train(5) == 0
    early = trainer.early
    assert early.best_epoch.tolist() == [5] and early.best_loss.tolist() == [2.9]
    assert early.epochs.tolist() == [8]  # the history excludes the stopping epoch
    assert torch.equal(trainer.net.params, after_epoch[5]) and not torch.equal(after_epoch[5], after_epoch[8])


def test_early_stopping_state_resumes_bit_identically():
    """A checkpoint of a run that stops early, taken one epoch after its best, continues as the
    uninterrupted run."""
    uninterrupted = _trainer()
    while not uninterrupted.done:
        uninterrupted.train(1)  # in the same blocks as the interrupted run: they draw the shuffles
    (best,) = uninterrupted.early.best_epoch.tolist()
    assert uninterrupted.stopped and uninterrupted.epoch == best + 1 + 3  # patience 3
    cut = _trainer()
    for _ in range(best + 2):  # one epoch without improvement behind it
        cut.train(1)
    assert cut.early.patience.tolist() == [2]
    buffer = io.BytesIO()
    torch.save(cut.state_dict(), buffer)
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)
    resumed = _trainer(seed=123)  # everything must come from the checkpoint
    resumed.load_state_dict(state)
    while not resumed.done:
        resumed.train(1)
    assert (resumed.epoch, resumed.stopped) == (uninterrupted.epoch, uninterrupted.stopped)
    assert torch.equal(resumed.net.params, uninterrupted.net.params)
    assert resumed.early.best_loss.tolist() == uninterrupted.early.best_loss.tolist()


def test_log_blocks():
    assert log_every(30000) == 1000 and log_every(60) == 2 and log_every(5) == 1 and log_every(10**6) == 1000


# ------------------------------------------------------------------------------------------ runs
SMALL = ["--set", "bc.epochs=60", "--set", "evaluation.samples_per_component=10", "--set", "bc.width=32"]


def _train(*args: str) -> None:
    result = CliRunner().invoke(app, ["train", "planar-reacher", *args])
    assert result.exit_code == 0, result.output


def _rows(path: Path) -> list[dict[str, str]]:
    with (path / "metrics.csv").open(newline="") as handle:
        return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in csv.DictReader(handle)]


def _summary(path: Path) -> dict:
    summary = json.loads((path / "summary.json").read_text())
    summary.pop("wall_time_s")
    return summary


def test_methods_are_registered():
    assert METHODS["bc-t"] is TrajectoryBC and METHODS["bcgmm-t"] is TrajectoryMixtureBC
    assert resolve_config("planar-reacher", "bc-t").bc.width == 256
    gmm = resolve_config("planar-reacher", "bcgmm-t").bc
    assert (gmm.layers, gmm.width, gmm.num_components, gmm.epochs) == (4, 64, 5, 30000)
    assert resolve_config("panda-reacher", "bcgmm-t").bc.layers == 3


@pytest.mark.parametrize(("method", "components"), [("bc-t", 1), ("bcgmm-t", 5)])
def test_cli_run_writes_the_run_directory(tmp_path, method, components):
    out = tmp_path / "run"
    _train("--method", method, "--out", str(out), *SMALL)
    rows = _rows(out)
    assert [int(r["iteration"]) for r in rows] == list(range(30))
    assert [int(r["bc/epochs"]) for r in rows] == list(range(2, 61, 2))
    for column in ("bc/loss", "bc/nll", "bc/entropy", "test/success_rate", "train/distinct_solutions"):
        assert rows[-1][column] != ""
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == method and summary["expert"]["success_rate"] == 1.0
    assert (summary["iterations"], summary["epochs"]) == (30, 60)  # its own loop, not config.iterations
    for split in ("train", "test"):
        assert len(summary[split]["success_rate_per_component"]) == components
        for key in ("success_rate", "distance_to_boundary", "distinct_solutions"):
            assert key in summary[split] and f"{key}_mean_weights" in summary[split]  # each component's mean
        assert len(summary[split]["success_rate_per_component_mean_weights"]) == components
    assert rows[-1]["test/success_rate_mean_weights"] != ""
    for plot in ("train_policies.png", "test_policies.png", "learning_curves.png"):
        assert (out / "plots" / plot).stat().st_size > 1000
    # `vigor evaluate` re-evaluates the checkpoint's policies with the summary's evaluation seed.
    evaluated = CliRunner().invoke(app, ["evaluate", str(out)])
    assert evaluated.exit_code == 0, evaluated.output
    assert f"{summary['test']['success_rate']:.3f}" in evaluated.output


class _Interrupt(Exception):
    pass


def test_same_seed_same_run_and_resume_continues_bit_identically(tmp_path):
    args = ["--method", "bcgmm-t", "--seed", "3", *SMALL]
    _train(*args, "--out", str(tmp_path / "a"))
    _train(*args, "--out", str(tmp_path / "b"))
    assert _rows(tmp_path / "a") == _rows(tmp_path / "b")
    assert _summary(tmp_path / "a") == _summary(tmp_path / "b")

    # Interrupt a third run after 4 logging blocks, then continue it with `vigor train --resume`.
    config = resolve_config("planar-reacher", "bcgmm-t", overrides=SMALL[1::2], seed=3)
    run = RunDirectory(tmp_path / "cut")
    blocks = []

    def interrupt(iteration, total, row):
        blocks.append(iteration)
        if len(blocks) == 5:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        train(config, run, progress=interrupt)
    assert blocks == [0, 2, 4, 6, 8]  # epochs completed, the progress units of the BC methods
    assert not (run.path / "summary.json").exists()
    _train("--method", "bcgmm-t", "--resume", str(run.path))
    assert _rows(run.path) == _rows(tmp_path / "a")
    assert _summary(run.path) == _summary(tmp_path / "a")
    # The training core alone, with the same seed and data, gives the run's network.
    _, data = prepare(config)
    trainer = fit_trajectory_bc(data.train_contexts, data.expert_weights, config.bc, seed=3)
    assert torch.equal(trainer.net.params, run.load_checkpoint()["trainer"]["params"])


def test_missing_weights_is_a_user_error(tmp_path):
    config = resolve_config("planar-reacher", "bc-t", overrides=SMALL[1::2])
    task, data = prepare(config)
    without = dataclasses.replace(data, expert_weights=None)
    with pytest.raises(UserError, match="has no ProMP weights") as error:
        driver.train(TrajectoryBC(config, task, without), RunDirectory(tmp_path / "run"))
    assert "\n" not in str(error.value)


def test_bad_batch_size_is_a_user_error(tmp_path):
    result = CliRunner().invoke(
        app,
        [
            "train",
            "planar-reacher",
            "--method",
            "bc-t",
            "--out",
            str(tmp_path / "r"),
            "--set",
            "bc.batch_size=31",
        ],
    )
    assert result.exit_code == 2
    assert "bc.batch_size=31" in result.output


def test_the_policies_are_the_networks_gaussians():
    """The mixtures handed to evaluation have the network's means and its standard deviations (std 2,
    set here: covariance 4 on the diagonal, none off it)."""
    trainer = _trainer()
    with torch.no_grad():
        trainer.net.log_std.fill_(math.log(2.0))
    contexts = torch.as_tensor(_bimodal_data()[0][:3], dtype=torch.float32)
    mixtures = trainer.policies(contexts)
    K, D = trainer.net.log_std.shape
    means = trainer.net.distribution(contexts)[0]
    torch.testing.assert_close(mixtures.means, means.double())
    expected = 4.0 * torch.eye(D, dtype=torch.float64).expand(3, K, D, D)
    torch.testing.assert_close(mixtures.covariances, expected)
