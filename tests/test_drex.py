"""EM+D-REX (paper B.1): the ranking loss, the learned reward's ranking of held-out noise levels, and the
run directory / resume contract of ``vigor train TASK --method drex``."""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import math

import numpy as np
import pytest
import scipy.special
import scipy.stats
import sklearn.mixture
import torch
import torch.nn.functional as F
from typer.testing import CliRunner

from vigor.cli import app
from vigor.demos import load_demos
from vigor.demos.split import split_data
from vigor.discriminator.config import DiscriminatorConfig
from vigor.discriminator.ranking import (
    RankingRewardEnsemble,
    all_pairs_ranking_loss,
    bradley_terry,
    ranking_loss,
    ranking_quality,
)
from vigor.errors import UserError
from vigor.methods import drex, driver
from vigor.methods.drex import (
    Drex,
    fit_em_mixtures,
    noise_multipliers,
    noise_ranked_samples,
    ranked_descriptors,
)
from vigor.policy.gmm import GaussianMixtures
from vigor.runner import resolve_config
from vigor.runs import RunDirectory
from vigor.runtime import PhaseTimer
from vigor.tasks import get_task

torch.set_num_threads(1)


# ------------------------------------------------------------------------------------------ the loss
def test_ranking_loss_pairs_neighbours_cyclically_and_skips_ties() -> None:
    returns = torch.tensor([[2.0, 0.0, 1.0, 1.0]], requires_grad=True)
    levels = torch.tensor([[0, 1, 1, 0]])
    # pairs (0,1): 0 better; (1,2): tie; (2,3): 3 better; (3,0): tie
    loss = ranking_loss(returns, levels)
    first = F.cross_entropy(torch.tensor([[2.0, 0.0]]), torch.tensor([0]))  # softmax over (R_0, R_1)
    second = F.cross_entropy(torch.tensor([[1.0, 1.0]]), torch.tensor([1]))  # softmax over (R_2, R_3)
    torch.testing.assert_close(loss, ((first + second) / 2).view(1))
    loss.sum().backward()
    # the ties contribute no gradient: R_0 only through (0,1), R_3 only through (2,3)
    torch.testing.assert_close(returns.grad[0, 0], -torch.sigmoid(torch.tensor(-2.0)) / 2)
    torch.testing.assert_close(returns.grad[0, 3], -torch.tensor(0.5) / 2)


def test_ranking_loss_is_symmetric_and_zero_for_ties_only() -> None:
    g = torch.Generator().manual_seed(0)
    r_i, r_j = torch.randn(50, generator=g), torch.randn(50, generator=g)
    l_i, l_j = torch.randint(3, (50,), generator=g), torch.randint(3, (50,), generator=g)
    forward, valid = bradley_terry(r_i, r_j, l_i, l_j)
    backward, valid_back = bradley_terry(r_j, r_i, l_j, l_i)
    torch.testing.assert_close(forward, backward)
    assert torch.equal(valid, valid_back) and torch.equal(valid, l_i != l_j)
    assert bool((forward[~valid] == 0).all())
    ties = torch.randn(2, 6, requires_grad=True)
    loss = ranking_loss(ties, torch.full((2, 6), 4))
    loss.sum().backward()
    assert torch.equal(loss.detach(), torch.zeros(2)) and torch.equal(ties.grad, torch.zeros(2, 6))


def test_all_pairs_loss_and_ranking_quality_match_brute_force() -> None:
    g = torch.Generator().manual_seed(1)
    returns, levels = torch.randn(2, 9, generator=g), torch.randint(4, (2, 9), generator=g)
    expected = []
    for r, lv in zip(returns, levels, strict=True):
        losses = [F.softplus(r[j] - r[i]) for i in range(9) for j in range(9) if lv[i] < lv[j]]
        expected.append(torch.stack(losses).mean())  # each non-tie pair once, better sample first
    torch.testing.assert_close(all_pairs_ranking_loss(returns, levels), torch.stack(expected))
    levels = np.array([0, 0, 1, 2, 2, 3])
    scores = levels.astype(float)
    assert ranking_quality(-scores, levels) == pytest.approx({"spearman": 1, "pair_accuracy": 1})
    assert ranking_quality(scores, levels) == pytest.approx({"spearman": -1, "pair_accuracy": 0})
    assert ranking_quality(np.zeros(6), levels)["pair_accuracy"] == 0.5


# ----------------------------------------------------------------------------------- EM and samples
def test_em_reports_contexts_it_left_unconverged_and_components_without_weight(monkeypatch) -> None:
    distinct = np.random.default_rng(1).normal(size=(2, 5))
    em = fit_em_mixtures(distinct[[0, 0, 0, 0, 1]][None], num_components=4, seed=0)  # 5 demos, 2 distinct
    assert float(em.weights.min()) < 1e-6  # more components than distinct demonstrations

    one_step = functools.partial(sklearn.mixture.GaussianMixture, max_iter=1)  # scikit-learn's EM, cut short
    monkeypatch.setattr(sklearn.mixture, "GaussianMixture", one_step)
    em = fit_em_mixtures(np.random.default_rng(2).normal(size=(3, 30, 5)), num_components=3, seed=0)
    assert em.unconverged_contexts == 3


def test_em_mixtures_clamp_components_and_noise_levels_scale_the_spread() -> None:
    rng = np.random.default_rng(0)
    em = fit_em_mixtures(rng.normal(size=(3, 2, 5)), num_components=3, seed=0)
    assert em.weights.shape == (3, 2) and em.means.shape == em.variances.shape == (3, 2, 5)
    assert em.unconverged_contexts == 0
    em = fit_em_mixtures(rng.normal(size=(2, 40, 5)), num_components=1, seed=0)
    config = resolve_config("planar-reacher", "drex").drex
    multipliers = noise_multipliers(config)
    torch.testing.assert_close(multipliers, 0.3 * torch.linspace(1, 5, 5, dtype=torch.float64))
    samples = noise_ranked_samples(em, multipliers, 4000, torch.Generator().manual_seed(0))
    assert samples.shape == (5, 2, 4000, 5)
    ratio = samples.var(dim=2) / em.variances[:, 0]  # [L, Ct, D]: the level's covariance multiplier
    torch.testing.assert_close(ratio.mean(dim=(1, 2)), multipliers, rtol=0.05, atol=0.0)


# ------------------------------------------------------------------------------------ reward quality
def _oracle_log_density(em, samples: torch.Tensor) -> torch.Tensor:
    """``[L, Ct, n]`` log-density of ``samples`` ``[L, Ct, n, D]`` under each context's (unscaled) EM
    mixture: the best statistic to rank them by noise level (a scale family around the EM fit)."""
    diff = samples[:, :, :, None, :] - em.means[None, :, None]  # [L, Ct, n, K, D]
    variances = em.variances[None, :, None]
    component = -0.5 * (diff**2 / variances + variances.log()).sum(-1) + em.weights.log()[None, :, None]
    return torch.logsumexp(component, dim=-1)


def test_learned_reward_ranks_heldout_noise_levels() -> None:
    """Train on the noise-ranked samples of the built-in planar demonstrations, then score fresh samples
    of every level: the predicted return must fall with the noise (the whole point of D-REX).

    One EM component and noise multipliers from 1 to 10 (Table 3's Panda values; 5 levels): the built-in
    demonstrations come in tight clusters of 1-3 nearly identical demonstrations, so the paper's planar
    3-component fit leaves noise around them that hardly changes anything (even the exact weight-space
    density ranks single samples at Spearman -0.3 only), and with multipliers up to 5 single samples of
    neighbouring levels overlap so much that the density oracle itself reaches only -0.83.
    """
    config = resolve_config("planar-reacher", "drex")
    task = get_task("planar-reacher")
    data = split_data(config, task, load_demos("builtin", task), "builtin")
    em = fit_em_mixtures(data.expert_weights, num_components=1, seed=0)
    multipliers = noise_multipliers(dataclasses.replace(config.drex, max_noise_multiplier=10.0))
    generator = torch.Generator().manual_seed(0)
    # fewer samples, a smaller ensemble and a faster learning rate than the paper, to stay fast
    descriptors, levels = ranked_descriptors(
        task, noise_ranked_samples(em, multipliers, 60, generator), data.train_contexts
    )
    small = dataclasses.replace(
        config.discriminator,
        num_discriminators=2,
        channels=32,
        learning_rate=1e-3,
        max_epochs=40,
        warmup=5,
        patience=10,
        reward_precision="float32",
    )
    reward = RankingRewardEnsemble(small, task.num_features, task.num_steps, seed=0, device="cpu")
    result = reward.fit(descriptors, levels)
    L, Ct, n = multipliers.numel(), len(data.train_contexts), 40
    samples = noise_ranked_samples(em, multipliers, n, generator)  # held out: never trained on
    heldout, heldout_levels = ranked_descriptors(task, samples, data.train_contexts)
    returns = reward.reward(heldout)
    spearman = scipy.stats.spearmanr(returns.numpy(), heldout_levels.numpy()).statistic
    oracle = scipy.stats.spearmanr(_oracle_log_density(em, samples).flatten(), heldout_levels).statistic
    assert oracle < -0.8
    assert spearman < -0.8, (spearman, oracle, result)  # measured -0.845 (the density oracle: -0.897)
    assert spearman < 0.85 * oracle, (spearman, oracle, result)
    # the levels themselves: in every context the mean held-out return falls with the noise level
    level_means = returns.view(L, Ct, n).mean(-1)  # [L, Ct]
    per_context = [scipy.stats.spearmanr(level_means[:, c], np.arange(L)).statistic for c in range(Ct)]
    assert max(per_context) < -0.8, per_context
    assert result["validation_spearman"] > 0.6


def test_reward_learning_resumes_bit_identically_from_an_in_fit_checkpoint(tmp_path) -> None:
    """A fit interrupted after any epoch and resumed from the state its checkpoint received ends with the
    same networks, generators and results as the uninterrupted fit (reward learning takes hours at the
    paper's Panda and Box Pusher sizes). The state goes through a run directory's checkpoint file, whose
    load refuses non-finite floats: during the warmup no member has a best loss yet (``inf``)."""
    config = dataclasses.replace(
        DiscriminatorConfig(), num_discriminators=2, channels=8, batch_norm=True, dropout=0.2,
        learning_rate=1e-2, batch_size=16, max_epochs=12, warmup=1, patience=2, validation_split=0.2,
    )  # fmt: skip
    g = torch.Generator().manual_seed(3)
    levels = torch.arange(4).repeat_interleave(20)
    descriptors = torch.randn(80, 30, 4, generator=g) + 0.3 * levels.view(-1, 1, 1)
    full = RankingRewardEnsemble(config, 4, 30, seed=1, device="cpu")
    saved: list[dict] = []
    expected = full.fit(descriptors, levels, checkpoint=saved.append, checkpoint_every_s=0.0)
    assert [RankingRewardEnsemble.completed_epochs(s) for s in saved] == list(range(1, len(saved) + 1))
    epochs = expected["members"]["epochs"]
    assert max(epochs) < 11 and min(epochs) < max(epochs)  # both stopped early, at different epochs
    for cut in (1, 4, len(saved) - 1):  # during the warmup, after it, and with a member already stopped
        run = RunDirectory(tmp_path / f"cut{cut}")
        run.save_checkpoint({"iteration": 0, "reward_fit": saved[cut - 1]})
        state = run.load_checkpoint()["reward_fit"]
        resumed = RankingRewardEnsemble(config, 4, 30, seed=1, device="cpu")
        assert resumed.fit(descriptors, levels, resume=state) == expected
        for key, value in full.state_dict()["network"].items():
            torch.testing.assert_close(resumed.state_dict()["network"][key], value, rtol=0, atol=0)
        for mine, theirs in zip(resumed.shuffle_generators, full.shuffle_generators, strict=True):
            assert torch.equal(mine.get_state(), theirs.get_state())
    with pytest.raises(UserError, match="80 ranked samples, this run has 40"):
        fresh = RankingRewardEnsemble(config, 4, 30, seed=1, device="cpu")
        fresh.fit(descriptors[:40], levels[:40], resume=state)


# ------------------------------------------------------------------------------------ run directory
TINY = [
    "data.num_train_contexts=3", "data.num_test_contexts=2", "policy.num_components=2",
    "policy.samples_per_component=360", "evaluation.samples_per_component=10", "drex.num_samples=600",
    "discriminator.num_discriminators=2", "discriminator.channels=8", "discriminator.max_epochs=4",
    "discriminator.warmup=0", "discriminator.patience=2", "discriminator.learning_rate=1e-3",
]  # fmt: skip


def test_an_epoch_that_left_the_fit_non_finite_keeps_the_last_in_fit_checkpoint(
    tmp_path, monkeypatch
) -> None:
    """A member diverging mid-fit, which early stopping undoes: the in-fit checkpoints of the NaN epochs
    are skipped (a resume could not load them), and the run goes on to its summary."""
    monkeypatch.setattr(drex, "REWARD_CHECKPOINT_EVERY_S", 0.0)  # an in-fit checkpoint after every epoch
    train_epoch, epochs = RankingRewardEnsemble._train_epoch, []

    def diverge_in_epoch_2(self, *args):
        loss = train_epoch(self, *args)
        if len(epochs) == 2:  # epoch 1 is the first that counts (warmup 0): both members have a best
            with torch.no_grad():
                next(self.network.parameters())[1].fill_(math.nan)
        epochs.append(loss)
        return loss

    monkeypatch.setattr(RankingRewardEnsemble, "_train_epoch", diverge_in_epoch_2)
    config = resolve_config("planar-reacher", "drex", overrides=TINY, seed=2, iterations=1)
    task = get_task("planar-reacher")
    run = RunDirectory(tmp_path / "run")
    run.write_config(config)
    driver.train(Drex(config, task, split_data(config, task, load_demos("builtin", task), "builtin")), run)
    assert not torch.isfinite(epochs[3]).any()  # the fit did diverge
    learning = json.loads((run.path / "summary.json").read_text())["reward_learning"]
    assert learning["members"]["best_epoch"] == [1, 1]
    assert run.load_checkpoint()["iteration"] == 1


def _set(assignments: list[str]) -> list[str]:
    return [part for assignment in assignments for part in ("--set", assignment)]


def _rows(path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in csv.DictReader(handle)]


def _summary(path) -> dict:
    summary = json.loads(path.read_text())
    summary.pop("wall_time_s")
    summary["reward_learning"].pop("wall_time_s")
    return summary


def test_cli_run_directory_and_resume_after_interruption(tmp_path, monkeypatch) -> None:
    args = ["train", "planar-reacher", "--method", "drex", "--iterations", "3", "--seed", "4", *_set(TINY)]
    result = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "full")])
    assert result.exit_code == 0, result.output
    full = tmp_path / "full"
    summary = json.loads((full / "summary.json").read_text())
    assert summary["method"] == "drex" and summary["iterations"] == 3 and summary["seed"] == 4
    for split in ("train", "test"):
        assert len(summary[split]["success_rate_per_component"]) == 2
        for key in ("success_rate", "distance_to_boundary", "distinct_solutions"):
            assert key in summary[split]
    learning = summary["reward_learning"]
    assert learning["em_components"] == 3 and learning["samples_per_level_and_context"] == 40
    assert learning["em_unconverged_contexts"] == 0 and 0 < learning["em_smallest_weight"] <= 1 / 3
    assert len(learning["members"]["validation_spearman"]) == 2 and -1 <= learning["heldout_spearman"] <= 1
    rows = _rows(full / "metrics.csv")
    assert [r["iteration"] for r in rows] == ["0", "1", "2"]
    for column in (
        "test/success_rate",
        "train/distinct_solutions",
        "reward/mean",
        "policy/failed_duals",
        "policy/failed_surrogates",
        "policy/skipped_constant_reward",
        "reward_learning/validation_spearman",
    ):
        assert column in rows[0]
    assert rows[0]["reward_learning/validation_spearman"] != "" and rows[1]["reward_learning/epochs"] == ""
    assert "reward_learning" in _rows(full / "timings.csv")[0]
    epochs = _rows(full / "reward_learning.csv")  # TINY: 4 epochs, the first is the warmup
    assert [int(r["epoch"]) for r in epochs] == list(range(len(epochs))) and 2 < len(epochs) <= 4
    assert epochs[0]["validation_loss"] == "nan" and float(epochs[-1]["best_validation_loss"]) > 0
    stops = sum(int(r["active_members"]) for r in epochs) - sum(learning["members"]["epochs"])
    assert 0 <= stops <= 2  # a member's stopping epoch trains but is not recorded
    for plot in ("train_policies.png", "test_policies.png", "learning_curves.png"):
        assert (full / "plots" / plot).is_file()

    # interrupted after its second iteration's checkpoint, then resumed from the command line
    config = resolve_config("planar-reacher", "drex", overrides=TINY, seed=4, iterations=3)
    task = get_task("planar-reacher")
    data = split_data(config, task, load_demos("builtin", task), "builtin")
    run = RunDirectory(tmp_path / "cut")
    run.write_config(config)

    def interrupt(iteration: int, total: int, row: dict) -> None:
        if iteration == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        driver.train(Drex(config, task, data), run, progress=interrupt)
    assert not (run.path / "summary.json").exists()
    resume = ["train", "planar-reacher", "--method", "drex", "--resume", str(run.path)]
    resumed = CliRunner().invoke(app, resume)
    assert resumed.exit_code == 0, resumed.output
    assert _rows(run.path / "metrics.csv") == rows
    assert _summary(run.path / "summary.json") == _summary(full / "summary.json")

    # interrupted inside reward learning (an in-fit checkpoint after every epoch), then resumed
    monkeypatch.setattr(drex, "REWARD_CHECKPOINT_EVERY_S", 0.0)
    cut = RunDirectory(tmp_path / "cut_in_fit")
    cut.write_config(config)
    save = cut.save_checkpoint

    def save_then_interrupt(state: dict) -> None:
        save(state)
        if "reward_fit" in state and RankingRewardEnsemble.completed_epochs(state["reward_fit"]) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(cut, "save_checkpoint", save_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        driver.train(Drex(config, task, data), cut)
    assert "reward_fit" in cut.load_checkpoint() and not (cut.path / "metrics.csv").exists()
    resumed = CliRunner().invoke(app, [*resume[:-1], str(cut.path)])
    assert resumed.exit_code == 0, resumed.output
    assert _rows(cut.path / "metrics.csv") == rows
    assert _rows(cut.path / "reward_learning.csv") == _rows(full / "reward_learning.csv")
    assert _summary(cut.path / "summary.json") == _summary(full / "summary.json")
    evaluated = CliRunner().invoke(app, ["evaluate", str(full)])
    assert evaluated.exit_code == 0, evaluated.output


def test_missing_weights_is_a_user_error(tmp_path) -> None:
    config = resolve_config("planar-reacher", "drex", overrides=TINY, iterations=1)
    task = get_task("planar-reacher")
    data = dataclasses.replace(
        split_data(config, task, load_demos("builtin", task), "builtin"), expert_weights=None
    )
    with pytest.raises(UserError, match="ProMP weights") as error:
        driver.train(Drex(config, task, data), RunDirectory(tmp_path / "run"))
    assert "\n" not in str(error.value)


@pytest.mark.parametrize(
    ("setting", "problem"),
    [("discriminator.validation_split=0", "held-out pairs"), ("discriminator.batch_size=1", "ranks pairs"),
     ("drex.num_samples=29", "fewer than one sample per noise level")],
)  # fmt: skip
def test_settings_the_ranking_cannot_learn_from_are_refused_when_resolved(setting, problem) -> None:
    with pytest.raises(UserError, match=problem):  # 5 noise levels x 6 train contexts: 30 samples at least
        resolve_config("planar-reacher", "drex", overrides=[setting])
    resolve_config("planar-reacher", "drex", overrides=["drex.num_samples=30"])


def test_ranking_quality_of_constant_predictions() -> None:
    assert math.isnan(ranking_quality(np.ones(3), np.zeros(3))["spearman"])


@pytest.mark.parametrize("alpha", [1.0, 100.0])
def test_the_policy_step_scores_alpha_times_the_learned_return_minus_the_mixtures_log_density(alpha):
    """EM+D-REX's score of a sample is ``alpha * R(O(w)) - log q(w)``, ``q`` the context's whole mixture
    (uniform weights): against scipy's densities, with a stand-in for the ranking networks' return."""
    C, K, S, D = 2, 3, 4, 3
    g = torch.Generator().manual_seed(8)
    means = torch.randn(C, K, D, generator=g, dtype=torch.float64)
    chols = torch.linalg.cholesky(torch.eye(D, dtype=torch.float64) * 0.5 + 0.1).expand(C, K, D, D).clone()
    policies = GaussianMixtures(means, chols)
    samples = policies.sample_per_component(S, g)
    descriptors = torch.randn(C * K * S, 5, 2, generator=g)
    returns = descriptors[:, 0, 0].double()
    stand_in = type("Returns", (), {"reward": staticmethod(lambda d: d[:, 0, 0].double())})()
    rewards, _ = drex.ranking_score(policies, stand_in, alpha, PhaseTimer())(samples, descriptors)
    flat = samples.reshape(C, K * S, D).numpy()
    covariance = (chols[0, 0] @ chols[0, 0].T).numpy()

    def log_q(c: int) -> np.ndarray:
        normals = [scipy.stats.multivariate_normal(means[c, k].numpy(), covariance) for k in range(K)]
        return scipy.special.logsumexp([normal.logpdf(flat[c]) for normal in normals], axis=0) - math.log(K)

    expected = alpha * returns.numpy().reshape(C, K * S) - np.stack([log_q(c) for c in range(C)])
    np.testing.assert_allclose(rewards.numpy(), expected.reshape(C * K, S), rtol=1e-10, atol=1e-10)
