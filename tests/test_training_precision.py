"""bfloat16 mixed-precision training (``training_precision``) and the subnormal flush around training."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from vigor.discriminator.config import DiscriminatorConfig
from vigor.discriminator.training import DiscriminatorEnsemble
from vigor.errors import UserError
from vigor.runtime import flush_denormals

torch.set_num_threads(1)

T, F_ = 50, 19
SUBNORMAL = 1e-39  # below float32's smallest normal number, 1.18e-38


def _ensemble(precision: str, seed: int = 0) -> DiscriminatorEnsemble:
    config = DiscriminatorConfig(
        num_discriminators=3,
        layers=3,
        channels=32,
        kernel_size=7,
        max_epochs=15,
        warmup=3,
        patience=3,
        training_precision=precision,
        reward_precision="float32",
    )
    return DiscriminatorEnsemble(config, F_, T, seed, device="cpu")


def _data(seed: int, shift: float = 0.5):
    """Experts around 0, learners shifted in every feature (separable, but not at once)."""
    g = torch.Generator().manual_seed(seed)
    return torch.randn(18, T, F_, generator=g), torch.randn(3, 24, T, F_, generator=g) + shift


def test_flush_denormals_is_scoped_to_the_block() -> None:
    tiny = torch.tensor([SUBNORMAL])
    with flush_denormals():
        assert float(tiny * 1.0) == 0.0  # flushed inside
    assert float(tiny * 1.0) == pytest.approx(SUBNORMAL, rel=1e-3)  # torch's default again afterwards


def test_bfloat16_training_learns_what_float32_learns() -> None:
    """Same seed and data: the bfloat16-trained rewards rank held-out samples like the float32-trained ones,
    and the master weights, the Adam moments and the returned metrics stay float32."""
    if not torch.backends.mkldnn.is_available():
        pytest.skip("bfloat16 convolutions need oneDNN")
    rewards = {}
    for precision in ("float32", "bfloat16"):
        ensemble = _ensemble(precision)
        for fit in range(3):  # warm-started fits as in VIGOR, learners moving towards the experts
            expert, learner = _data(fit, shift=0.5 / (fit + 1))
            metrics = ensemble.fit(expert, learner)
            assert metrics["accuracy"] > 0.8, (precision, fit, metrics)
        assert all(p.dtype == torch.float32 for p in ensemble.network.parameters())
        assert ensemble.optimizer.exp_avg.dtype == torch.float32
        held_out = torch.cat(
            [torch.randn(50, T, F_, generator=torch.Generator().manual_seed(99)) + s for s in (0.0, 0.3, 0.6)]
        )
        rewards[precision] = ensemble.reward(held_out)
    # both separate experts (shift 0) from learners (shift 0.6), and agree sample by sample
    for r in rewards.values():
        assert r[:50].mean() > r[100:].mean()
    assert torch.corrcoef(torch.stack(list(rewards.values())))[0, 1] > 0.95
    assert not torch.equal(*rewards.values())  # but they are not the float32 run itself


@pytest.mark.parametrize(("precision", "dtype"), [("bfloat16", torch.bfloat16), ("float32", torch.float32)])
def test_the_training_forward_pass_runs_in_the_training_precision(precision, dtype) -> None:
    """bfloat16 training is autocast: the convolutions of every training minibatch compute in bfloat16
    (the losses, weights and moments stay float32, above)."""
    if precision == "bfloat16" and not torch.backends.mkldnn.is_available():
        pytest.skip("bfloat16 convolutions need oneDNN")
    ensemble, seen = _ensemble(precision), []

    def record(module, inputs, output):
        if module.training:  # a minibatch (validation runs in eval mode, there the fused float32 call)
            seen.append(output.dtype)

    ensemble.network.body.register_forward_hook(record)
    ensemble.fit(*_data(0))
    assert seen and set(seen) == {dtype}


def test_training_precision_is_reproducible() -> None:
    expert, learner = _data(0)
    a, b = _ensemble("bfloat16", seed=3), _ensemble("bfloat16", seed=3)
    assert a.fit(expert, learner) == b.fit(expert, learner)
    torch.testing.assert_close(a.optimizer.flat, b.optimizer.flat, rtol=0, atol=0)


def test_unknown_training_precision_is_a_user_error() -> None:
    with pytest.raises(UserError, match="training_precision"):
        DiscriminatorEnsemble(dataclasses.replace(DiscriminatorConfig(), training_precision="fp8"), 4, 30, 0)
