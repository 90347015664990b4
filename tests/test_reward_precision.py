"""The bfloat16 reward pass leaves the policy update unaffected (what justifies ``reward_precision=auto``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from vigor import runtime
from vigor.discriminator import nets
from vigor.discriminator.config import DiscriminatorConfig
from vigor.discriminator.members import resolve_precision
from vigor.discriminator.training import DiscriminatorEnsemble
from vigor.policy.gmm import GaussianMixtures
from vigor.policy.more import fit_quadratic_surrogate, more_step
from vigor.tasks import get_task, task_spec


def gaussian_kl(mean_a, chol_a, mean_b, chol_b) -> torch.Tensor:
    """KL(a || b) per component."""
    dim = mean_a.shape[-1]
    cov_a = chol_a @ chol_a.mT
    precision_b = torch.cholesky_inverse(chol_b)
    diff = mean_b - mean_a
    log_det = lambda chol: 2 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)  # noqa: E731
    return 0.5 * (
        log_det(chol_b)
        - log_det(chol_a)
        - dim
        + torch.einsum("bij,bji->b", precision_b, cov_a)
        + torch.einsum("bi,bij,bj->b", diff, precision_b, diff)
    )


#: (task, contexts, samples per component, discriminator): each task's paper settings (Table 2).
SETTINGS = [
    ("planar-reacher", 4, 512, DiscriminatorConfig(reward_precision="float32")),
    pytest.param(
        "panda-reacher",
        2,
        1536,
        DiscriminatorConfig(
            layers=3, channels=64, kernel_size=7, chunk_size=1024, reward_precision="float32"
        ),
        # the planar case runs the unfused bfloat16 path everywhere; the Panda's 92,160 series take
        # 100 s in ATen's emulated bfloat16 on such a CPU, where ``auto`` resolves to float32 anyway
        marks=pytest.mark.skipif(
            not runtime.onednn_bfloat16_supported(),
            reason="this CPU has no oneDNN bfloat16 convolutions (needs AVX-512 BW/VL/DQ or AVX-NE-CONVERT)",
        ),
    ),
]


@pytest.mark.parametrize(
    ("task_name", "num_contexts", "num_samples", "config"), SETTINGS, ids=lambda v: str(v)[:14]
)
def test_bfloat16_rewards_give_the_same_more_step(task_name, num_contexts, num_samples, config):
    torch.manual_seed(0)
    task = get_task(task_name)
    T, D = task.num_steps, task.promp.num_params
    rng = np.random.default_rng(0)
    contexts = task.sample_contexts(num_contexts, rng)
    demos = task_spec(task_name).expert(task, contexts, 5, rng)
    flat = demos.trajectories.reshape(-1, T, task.promp.num_dof)
    expert = task.descriptors(flat, np.repeat(contexts, 5, 0)).float()
    generator = torch.Generator().manual_seed(0)
    C, K = num_contexts, 5
    policies = GaussianMixtures.initial(C, K, D, 1.0, 1.0, generator)
    ensemble = DiscriminatorEnsemble(config, 4, T, seed=0)
    for _ in range(5):  # a few VIGOR-like fits so the networks are trained, not random
        learner = policies.sample(10, generator).reshape(-1, D)
        descriptors = task.rollout(
            learner.float(), torch.as_tensor(contexts).float().repeat_interleave(10, 0)
        )
        ensemble.fit(expert, descriptors.reshape(1, C * 10, T, 4).expand(5, -1, -1, -1).contiguous())

    samples = policies.sample_per_component(num_samples, generator)  # [C, K, S, D]
    repeated = torch.as_tensor(contexts).float().repeat_interleave(K * num_samples, 0)
    descriptors = task.rollout(samples.reshape(-1, D).float(), repeated)
    rewards32 = ensemble.reward(descriptors)
    ensemble.config = dataclasses.replace(config, reward_precision="bfloat16")
    rewards16 = ensemble.reward(descriptors)
    assert torch.corrcoef(torch.stack((rewards32, rewards16)))[0, 1] > 0.999

    B = C * K
    means, chols = policies.means.reshape(B, D), policies.chols.reshape(B, D, D)
    steps = [
        more_step(
            means,
            chols,
            fit_quadratic_surrogate(
                samples.reshape(B, num_samples, D), r.reshape(B, num_samples), means, chols
            ),
            0.2,
        )
        for r in (rewards32, rewards16)
    ]
    assert all((step.status == 0).all() for step in steps)
    # Both steps move each component by KL 0.2 from the old one; they land within a small fraction of that.
    kl_between = gaussian_kl(steps[1].mean, steps[1].chol, steps[0].mean, steps[0].chol)
    assert kl_between.max() < 1e-3, kl_between  # measured: planar 5e-6, Panda 2e-6


@pytest.mark.parametrize("precision", ["float32", "bfloat16", "auto"])
def test_reward_precision_option(precision):
    ensemble = DiscriminatorEnsemble(DiscriminatorConfig(reward_precision=precision), 4, 30, seed=1)
    rewards = ensemble.reward(torch.randn(100, 30, 4))
    assert rewards.shape == (100,) and rewards.dtype == torch.float64 and torch.isfinite(rewards).all()


@pytest.mark.parametrize("grouped", [True, False], ids=["amx", "no-amx"])
@pytest.mark.parametrize("native", [True, False])
def test_the_fused_bfloat16_convolution_runs_only_where_onednn_supports_it(monkeypatch, native, grouped):
    """Both branches of the capability check, on any CPU: with native oneDNN bfloat16 the reward pass's
    convolutions take the fused call, without it the unfused pair (which runs everywhere); float32 takes
    the fused call either way (per member). bfloat16 runs the members' grouped convolutions on AMX, one
    convolution per member elsewhere. The result is the same convolution."""
    calls = []

    def fused(h, weight, bias, padding, groups):  # stands in for the oneDNN call this CPU may refuse
        calls.append(h.dtype)
        out = torch.nn.functional.conv2d(h, weight, bias, padding=(0, padding), groups=groups)
        return torch.nn.functional.leaky_relu(out, nets.NEGATIVE_SLOPE)

    monkeypatch.setattr(nets, "_FUSED_CONV", True)
    monkeypatch.setattr(nets, "_FUSED_CONV_BFLOAT16", native)
    monkeypatch.setattr(nets, "_fused_conv_leaky_relu", fused)
    monkeypatch.setattr(nets, "_GROUPED_BFLOAT16_REWARD", grouped)
    assert nets.fused_conv_supported(torch.bfloat16) is native
    assert nets.fused_conv_supported(torch.float32)
    # on the CPU: the oneDNN calls counted here are the CPU's (a CUDA ensemble runs cuDNN's)
    config = DiscriminatorConfig(reward_precision="bfloat16")
    ensemble = DiscriminatorEnsemble(config, 4, 30, seed=1, device="cpu")
    x = torch.randn(64, 30, 4)
    rewards16 = ensemble.reward(x)
    calls_per_layer = 1 if grouped else ensemble.num_members
    assert calls == ([torch.bfloat16] * 2 * calls_per_layer if native else [])
    calls.clear()
    ensemble.config = dataclasses.replace(ensemble.config, reward_precision="float32")
    rewards32 = ensemble.reward(x)
    # float32 runs member by member: one fused call per layer and member
    assert calls == [torch.float32] * 2 * ensemble.num_members
    assert torch.corrcoef(torch.stack((rewards32, rewards16)))[0, 1] > 0.999


@pytest.mark.parametrize(
    ("onednn", "amx", "avx512_bf16", "units"),
    [
        (True, True, True, "amx"),
        (True, False, True, "avx512_bf16"),
        (True, False, False, None),  # AVX-512 without its bfloat16 instructions: emulated
        (False, True, True, None),  # oneDNN capped below them, e.g. ONEDNN_MAX_CPU_ISA=AVX2
    ],
)
def test_auto_precision_follows_the_cpus_bfloat16_units(monkeypatch, onednn, amx, avx512_bf16, units):
    """Every branch of the capability check, on any CPU (torch reads the real CPU's flags): ``auto``
    is bfloat16 with AMX or AVX-512 bfloat16 dot products, for the reward pass and training alike."""
    monkeypatch.setattr(runtime, "onednn_bfloat16_supported", lambda: onednn)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16, raising=False)
    assert runtime.native_bfloat16_units() == units
    cpu = torch.device("cpu")
    expected = torch.bfloat16 if units else torch.float32
    assert resolve_precision("auto", cpu) == expected
    assert resolve_precision("auto", cpu, "training_precision") == expected
    assert resolve_precision("auto", torch.device("cuda")) == torch.float32
    assert resolve_precision("float32", cpu) == torch.float32
    assert resolve_precision("bfloat16", cpu) == torch.bfloat16
