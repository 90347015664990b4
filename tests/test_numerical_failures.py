"""Values that turn NaN or infinite where a run cannot go on stop it with a NumericalFailure that names
them, instead of flowing into the next fits, the rewards or a checkpoint no resume could load."""

from __future__ import annotations

import math

import pytest
import torch
import typer

from vigor.cli import user_errors
from vigor.discriminator.config import DiscriminatorConfig
from vigor.discriminator.ranking import RankingRewardEnsemble
from vigor.discriminator.training import DiscriminatorEnsemble
from vigor.errors import NumericalFailure
from vigor.methods.bc_trajectory import TrajectoryBCTrainer
from vigor.runs import CHECKPOINT, RunDirectory, checkpoint_problem
from vigor.settings import TrajectoryBCConfig

T, F = 30, 4
SMALL = DiscriminatorConfig(num_discriminators=3, max_epochs=3, patience=1, warmup=0)


def _data(E: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return torch.randn(12, T, F, generator=g), torch.randn(E, 12, T, F, generator=g) + 1.0


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_training_data_are_refused_and_a_non_finite_reward_stays_in_its_sample(value):
    ensemble = DiscriminatorEnsemble(SMALL, F, T, seed=0, device="cpu")
    expert, learner = _data()
    before = ensemble.optimizer.flat.clone()
    learner[2, 5, 7, 1] = value
    with pytest.raises(NumericalFailure, match=r"discriminators' training data \(learner\) hold NaN or inf"):
        ensemble.fit(expert, learner)
    assert torch.equal(ensemble.optimizer.flat, before)
    # scoring: the other samples' rewards are untouched (the MORE step skips the component whose sample
    # has the NaN reward as a failed surrogate)
    series = torch.randn(4, T, F, generator=torch.Generator().manual_seed(3))
    clean = ensemble.reward(series)
    series[3, 0, 0] = value
    rewards = ensemble.reward(series)
    assert not math.isfinite(rewards[3]) and torch.equal(rewards[:3], clean[:3])


def test_a_diverged_discriminator_fit_names_its_members():
    ensemble = DiscriminatorEnsemble(SMALL, F, T, seed=0, device="cpu")
    expert, learner = _data()
    ensemble.fit(expert, learner)  # a healthy fit first: the check passes
    # a member whose Adam moments went NaN (early stopping restores weights, not moments): every later
    # step of that member is NaN
    member_1 = ensemble.optimizer.member_of == 1
    ensemble.optimizer.exp_avg_sq[member_1] = math.nan
    with pytest.raises(NumericalFailure, match=r"training diverged: member\(s\) \[(\d, )*1(, \d)*\]"):
        ensemble.fit(expert, learner)


RANKING = DiscriminatorConfig(num_discriminators=2, max_epochs=8, patience=2, warmup=0)


def _ranked() -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    levels = torch.arange(60) % 4
    return torch.randn(60, T, F, generator=g) + levels.view(-1, 1, 1) * 0.5, levels


def test_a_ranking_fit_without_any_finite_validation_loss_is_refused_rather_than_a_random_reward():
    reward = RankingRewardEnsemble(RANKING, F, T, seed=0, device="cpu")
    with torch.no_grad():
        next(reward.network.parameters()).fill_(math.inf)  # every output NaN: no epoch improves
    with pytest.raises(NumericalFailure, match="ranking reward networks' training diverged"):
        reward.fit(*_ranked())


def test_a_ranking_fit_that_early_stopping_rescued_hands_on_its_best_weights():
    reward = RankingRewardEnsemble(RANKING, F, T, seed=0, device="cpu")

    def diverge_after_epoch_1(row: dict) -> None:
        if row["epoch"] == 1:  # a member's weights go NaN after both had a best epoch; the NaN then
            with torch.no_grad():  # reaches every member through the shared head
                next(reward.network.parameters())[1].fill_(math.nan)

    result = reward.fit(*_ranked(), on_epoch=diverge_after_epoch_1)
    assert result["members"]["best_epoch"] == [1, 1]
    assert all(torch.isfinite(p).all() for p in reward.network.parameters())
    assert torch.isfinite(reward.reward(_ranked()[0])).all()


def test_a_non_finite_state_does_not_replace_the_last_checkpoint(tmp_path):
    run = RunDirectory(tmp_path / "run")
    good = {"iteration": 3, "weights": torch.ones(4)}
    run.save_checkpoint(good)
    written = (run.checkpoints / CHECKPOINT).read_bytes()
    bad = {"iteration": 4, "weights": torch.tensor([1.0, math.nan, 1.0, 1.0])}
    with pytest.raises(NumericalFailure, match=r"state\.pt: not replaced, .*weights holds NaN or infinite"):
        run.save_checkpoint(bad)
    assert (run.checkpoints / CHECKPOINT).read_bytes() == written
    assert run.load_checkpoint()["iteration"] == 3


def test_the_cli_reports_a_numerical_failure_in_one_line_with_status_1(capsys):
    @user_errors
    def diverging() -> None:
        raise NumericalFailure("the discriminators' training diverged: member(s) [1] have NaN")

    with pytest.raises(typer.Exit) as stop:
        diverging()
    assert stop.value.exit_code == 1
    assert capsys.readouterr().err == "error: the discriminators' training diverged: member(s) [1] have NaN\n"


def test_a_trajectory_bc_fit_that_stopped_after_diverging_checkpoints_finite_values():
    g = torch.Generator().manual_seed(0)
    inputs, targets = torch.randn(16, 3, generator=g), torch.randn(16, 5, generator=g)
    bc = TrajectoryBCConfig(layers=1, width=16, batch_size=4, epochs=200, patience=3)
    trainer = TrajectoryBCTrainer(inputs, targets, bc, torch.Generator().manual_seed(1))
    trainer.train(20)
    trainer.optimizer.exp_avg_sq.fill_(math.nan)  # the next step's loss diverges
    trainer.train(20)
    assert trainer.stopped and torch.isfinite(trainer.net.params).all()
    assert checkpoint_problem({"iteration": 1, "trainer": trainer.state_dict()}) is None


@pytest.mark.parametrize("validation_split", [0.0, 0.01])  # no validation set; one sample: no pair
def test_a_ranking_fit_without_validation_pairs_runs_every_epoch(validation_split):
    config = DiscriminatorConfig(
        num_discriminators=2, max_epochs=6, patience=1, warmup=0, validation_split=validation_split
    )
    result = RankingRewardEnsemble(config, F, T, seed=0, device="cpu").fit(*_ranked())
    assert result["members"]["epochs"] == [6, 6]  # not stopped on a constant validation loss of 0
    assert all(math.isnan(loss) for loss in result["members"]["validation_loss"])
