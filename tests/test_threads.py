"""One run on several threads: the reward pass and the quadratic surrogate fit spread their chunks over
worker threads (:func:`vigor.runtime.run_concurrently`), with the result of one thread."""

from __future__ import annotations

import dataclasses
import threading
from functools import partial

import pytest
import torch

import vigor.policy.more as more
from vigor.discriminator.config import DiscriminatorConfig
from vigor.discriminator.training import DiscriminatorEnsemble
from vigor.methods import METHODS
from vigor.policy.more import _SURROGATE_CHUNK, fit_quadratic_surrogate
from vigor.runner import prepare, resolve_config
from vigor.runtime import run_concurrently

T, F_ = 30, 4


@pytest.fixture
def use_threads():
    """Sets torch's thread count inside a test; one thread again afterwards (the suite's setting)."""
    yield torch.set_num_threads
    torch.set_num_threads(1)


def _data(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    expert = torch.randn(30, T, F_, generator=g)
    learner = torch.randn(5, 36, T, F_, generator=g) + 0.5
    return expert, learner, torch.randn(700, T, F_, generator=g)


def _ensemble(**changes) -> DiscriminatorEnsemble:
    config = dataclasses.replace(DiscriminatorConfig(), chunk_size=128, **changes)
    return DiscriminatorEnsemble(config, F_, T, seed=3, device="cpu")


# -------------------------------------------------------------------------------------------- helper
def _describe(i: int) -> tuple[int, int, str, bool]:
    return i, torch.get_num_threads(), threading.current_thread().name, torch.is_grad_enabled()


def test_tasks_run_in_order_one_operator_thread_each_with_the_callers_grad_mode(use_threads):
    use_threads(2)
    with torch.no_grad():
        results = run_concurrently([partial(_describe, i) for i in range(7)])
    assert [r[0] for r in results] == list(range(7))
    assert all(r[1] == 1 and r[2].startswith("vigor-worker") and not r[3] for r in results), results
    assert torch.get_num_threads() == 2  # the caller keeps its count
    # a thread started later takes the caller's count as its default, not the workers' single thread
    later: list[int] = []
    thread = threading.Thread(target=lambda: later.append(torch.get_num_threads()))
    thread.start()
    thread.join()
    assert later == [2]
    # work for a GPU runs in order on the calling thread (tasks that only name the device here)
    caller = threading.current_thread().name
    on_gpu = run_concurrently([partial(_describe, i) for i in range(3)], torch.device("cuda"))
    assert [r[2] for r in on_gpu] == [caller] * 3 and [r[1] for r in on_gpu] == [2] * 3
    use_threads(1)
    assert [r[2] for r in run_concurrently([partial(_describe, i) for i in range(3)])] == [caller] * 3


# -------------------------------------------------------------------------------------------- reward
#: how close each precision's reward comes to the plain float32 forward pass (bfloat16 keeps 8 bits)
PLAIN_PASS_TOLERANCE = {"float32": {"rtol": 1e-5, "atol": 1e-4}, "bfloat16": {"rtol": 0.02, "atol": 0.05}}


@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
@pytest.mark.parametrize(
    "changes",
    [{}, {"architecture": "mlp", "batch_norm": True}, {"layers": 3, "channels": 64, "kernel_size": 7}],
    ids=["planar-cnn", "mlp-batch-norm", "panda-cnn"],
)
def test_the_reward_pass_is_the_same_on_any_thread_count(use_threads, changes, precision):
    """The chunks run concurrently, each on one thread: the reward of a trained ensemble is bit for bit the
    one-thread reward (a chunk size that does not divide the samples leaves a short last chunk), in either
    precision (``auto`` is bfloat16 on CPUs with bfloat16 units, float32 elsewhere)."""
    expert, learner, series = _data()
    ensemble = _ensemble(max_epochs=3, reward_precision=precision, **changes)
    ensemble.fit(expert, learner)
    rewards = []
    for threads in (1, 2, 3):
        use_threads(threads)
        rewards.append(ensemble.reward(series))
    assert rewards[0].shape == (700,) and rewards[0].dtype == torch.float64
    assert all(torch.equal(reward, rewards[0]) for reward in rewards[1:])
    stepwise = ensemble.stepwise_logits(series).sum(-1).mean(0)  # the plain forward pass, one thread
    torch.testing.assert_close(rewards[0], stepwise, **PLAIN_PASS_TOLERANCE[precision])


def test_vigors_memory_estimate_counts_one_reward_chunk_per_thread(use_threads):
    """On many threads the chunks in flight outgrow the estimate's activations of a batched pass."""
    config = resolve_config("planar-reacher", "vigor")
    task, data = prepare(config)
    method = METHODS["vigor"](config, task, data)
    disc = config.discriminator
    chunk = disc.chunk_size * disc.channels * task.num_steps * 4  # one member's activations of a chunk
    use_threads(2)
    few = method.memory_bytes()
    use_threads(64)
    assert method.memory_bytes() - few == 3 * 64 * chunk - (disc.layers + 3) * disc.num_discriminators * chunk


# ----------------------------------------------------------------------------------------- surrogate
def _surrogate_problem(B: int, S: int = 80, D: int = 5):
    """Samples of ``B`` components and the rewards of a known concave quadratic."""
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(B, D, generator=g, dtype=torch.float64)
    covariance = torch.eye(D, dtype=torch.float64) + 0.1 * torch.ones(D, D, dtype=torch.float64)
    chol = torch.linalg.cholesky(covariance).expand(B, D, D).contiguous()
    samples = mean[:, None] + torch.randn(B, S, D, generator=g, dtype=torch.float64) @ chol.transpose(1, 2)
    quadratic = torch.diag_embed(torch.rand(B, D, generator=g, dtype=torch.float64) + 0.5)
    linear = torch.randn(B, D, generator=g, dtype=torch.float64)
    rewards = -0.5 * torch.einsum("bsi,bij,bsj->bs", samples, quadratic, samples)
    rewards = rewards + torch.einsum("bsi,bi->bs", samples, linear)
    return (samples, rewards, mean, chol), quadratic, linear


@pytest.mark.parametrize("components_per_chunk", [_SURROGATE_CHUNK, 3], ids=["count-bound", "byte-bound"])
def test_the_surrogate_fit_is_the_same_on_any_thread_count(use_threads, monkeypatch, components_per_chunk):
    """The components' normal equations are solved chunk by chunk on worker threads: bit for bit the
    one-thread fit, with a short last chunk, whether the chunks are bounded by their count or their
    bytes; and the fit of a quadratic reward recovers it."""
    B, S, D = 2 * _SURROGATE_CHUNK + 3, 80, 5
    features = D * (D + 3) // 2
    monkeypatch.setattr(more, "_SURROGATE_CHUNK_BYTES", components_per_chunk * features * S * 4)
    args, quadratic, linear = _surrogate_problem(B, S, D)
    fits = []
    for threads in (1, 2, 3):
        use_threads(threads)
        fits.append(fit_quadratic_surrogate(*args))
    for fit in fits[1:]:
        assert torch.equal(fit.quadratic, fits[0].quadratic) and torch.equal(fit.linear, fits[0].linear)
        assert torch.equal(fit.ok, fits[0].ok)
    assert bool(fits[0].ok.all())
    torch.testing.assert_close(fits[0].quadratic, quadratic, rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(fits[0].linear, linear, rtol=1e-3, atol=1e-3)
    # other chunk sizes batch the same float32 products differently: the same fit up to rounding
    monkeypatch.setattr(more, "_SURROGATE_CHUNK_BYTES", 1)
    single = fit_quadratic_surrogate(*args)
    torch.testing.assert_close(single.quadratic, fits[0].quadratic, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(single.linear, fits[0].linear, rtol=1e-5, atol=1e-6)
