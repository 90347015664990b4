"""Seconds and GFLOP/s of a task's VIGOR reward pass (the discriminator ensemble over every policy sample
of an iteration), next to the same core's float32 matrix-product rate.

    python benchmarks/reward_pass.py planar-reacher --repeats 5
    OMP_NUM_THREADS=2 python benchmarks/reward_pass.py panda-reacher --samples 11520
    python benchmarks/reward_pass.py planar-reacher --chunk-size 256

Builds the task's packaged discriminator ensemble (``discriminator`` section of ``TASK/vigor.yaml``) and
scores ``contexts x components x samples_per_component`` random descriptor series (the cost does not depend
on the values or the weights). Uses only ``DiscriminatorEnsemble.reward``, so it runs against older
checkouts too (``PYTHONPATH=OTHER/src``) for before/after figures.

Every repeat of the pass is followed by a measurement of the matrix product, and the share is the median
of the repeats' own ratios: on a VM whose speed drifts from minute to minute (BENCHMARKS.md), a rate
measured once after all the repeats says little about the rate during them.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

from vigor.discriminator.training import DiscriminatorEnsemble  # noqa: E402
from vigor.runner import resolve_config  # noqa: E402
from vigor.runtime import configure_threads, keep_freed_memory  # noqa: E402
from vigor.tasks import get_task  # noqa: E402


def matmul_rate(size: int = 2048, repeats: int = 7) -> float:
    """Median GFLOP/s of a float32 ``size x size`` matrix product."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - start)
    return 2 * size**3 / statistics.median(times) / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task")
    parser.add_argument("--samples", type=int, help="series to score (default: one iteration's)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--precision", default="float32", choices=["float32", "bfloat16", "auto"])
    parser.add_argument("--chunk-size", type=int, help="series per chunk (default: the config's)")
    args = parser.parse_args()
    configure_threads()
    keep_freed_memory()  # as the CLI does
    overrides = [f"discriminator.reward_precision={args.precision}"]
    if args.chunk_size:
        overrides.append(f"discriminator.chunk_size={args.chunk_size}")
    config = resolve_config(args.task, "vigor", None, overrides)
    task = get_task(args.task)
    data, policy, cfg = config.data, config.policy, config.discriminator
    contexts = data.num_train_contexts + data.num_test_contexts
    N = args.samples or contexts * policy.num_components * policy.samples_per_component
    T, F = task.num_steps, task.num_features
    ensemble = DiscriminatorEnsemble(cfg, F, T, seed=0, device="cpu")
    series = torch.randn(N, T, F, generator=torch.Generator().manual_seed(0))
    ensemble.reward(series[: cfg.chunk_size])  # warm-up: oneDNN builds its kernels once
    C, k = cfg.channels, cfg.kernel_size if cfg.architecture == "cnn" else 1
    # the convolutions (the head is a few per cent and counted as the issue counted it: not at all)
    macs = (C * (F + 1) * k + (cfg.layers - 1) * C * C * k) * T * N * cfg.num_discriminators
    times, rates, shares = [], [], []
    for _ in range(args.repeats):
        start = time.perf_counter()
        ensemble.reward(series)
        times.append(time.perf_counter() - start)
        rates.append(matmul_rate())
        shares.append(2 * macs / times[-1] / 1e9 / rates[-1])
    median = statistics.median(times)
    print(
        f"{args.task}: {N} series x {T} steps, {cfg.num_discriminators} members, {args.precision}, "
        f"chunks of {cfg.chunk_size}, {torch.get_num_threads()} thread(s), "
        f"{torch.backends.cpu.get_cpu_capability()}\n"
        f"  reward pass  median {median:.3f} s (min {min(times):.3f}, max {max(times):.3f}), "
        f"{2 * macs / median / 1e9:.1f} GFLOP/s\n"
        f"  float32 matrix product 2048 x 2048 after each repeat: median {statistics.median(rates):.1f} "
        f"GFLOP/s (min {min(rates):.1f}, max {max(rates):.1f})\n"
        f"  the pass's rate over the matrix product's, per repeat: median {statistics.median(shares):.0%} "
        f"(min {min(shares):.0%}, max {max(shares):.0%})"
    )


if __name__ == "__main__":
    main()
