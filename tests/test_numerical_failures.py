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
from vigor.runs import CHECKPOINT, RunDirectory

T, F = 30, 4
SMALL = DiscriminatorConfig(num_discriminators=3, max_epochs=3, patience=1, warmup=0)


def _data(E: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return torch.randn(12, T, F, generator=g), torch.randn(E, 12, T, F, generator=g) + 1.0


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_descriptors_are_refused_before_any_member_trains(value):
    ensemble = DiscriminatorEnsemble(SMALL, F, T, seed=0, device="cpu")
    expert, learner = _data()
    before = ensemble.optimizer.flat.clone()
    learner[2, 5, 7, 1] = value
    with pytest.raises(NumericalFailure, match=r"discriminators' inputs \(learner\) hold NaN or infinite"):
        ensemble.fit(expert, learner)
    assert torch.equal(ensemble.optimizer.flat, before)
    series = torch.zeros(4, T, F)
    series[3, 0, 0] = value
    with pytest.raises(NumericalFailure, match=r"inputs \(descriptors\)"):
        ensemble.reward(series)


def test_a_diverged_discriminator_fit_names_its_members():
    ensemble = DiscriminatorEnsemble(SMALL, F, T, seed=0, device="cpu")
    expert, learner = _data()
    ensemble.fit(expert, learner)  # a healthy fit first: the check passes
    # a member whose Adam moments went NaN (early stopping restores weights, not moments): every later
    # step of that member is NaN
    member_1 = ensemble.optimizer.member_of == 1
    ensemble.optimizer.exp_avg_sq[member_1] = math.nan
    with pytest.raises(NumericalFailure, match=r"training diverged: member\(s\) \[.*1.*\]"):
        ensemble.fit(expert, learner)


def test_a_diverged_ranking_fit_is_refused_rather_than_a_random_reward():
    config = DiscriminatorConfig(num_discriminators=2, max_epochs=4, patience=1, warmup=0)
    reward = RankingRewardEnsemble(config, F, T, seed=0, device="cpu")
    g = torch.Generator().manual_seed(1)
    descriptors, levels = torch.randn(40, T, F, generator=g), torch.arange(40) % 4
    with torch.no_grad():
        next(reward.network.parameters()).fill_(math.inf)  # every output NaN: no epoch improves
    with pytest.raises(NumericalFailure, match="ranking reward networks' training diverged"):
        reward.fit(descriptors, levels)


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
