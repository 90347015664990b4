"""The reward pass (or the quadratic surrogate fit) of one process on several threads: torch's intra-op
threads against the chunks spread over worker threads (vigor.runtime.run_concurrently, what the library
does), alternating in one process so that both see the same machine.

    python benchmarks/reward_threads.py planar --repeats 10
    python benchmarks/reward_threads.py panda --repeats 4
    python benchmarks/reward_threads.py planar --phase surrogate --repeats 20
    python benchmarks/reward_threads.py panda --phase surrogate --chunk-bytes 1099511627776   # chunks of 8

Prints the medians of both ways and the median ratio (worker threads / intra-op) for the planar (30,720
series of 30 steps) or the Panda network (11,520 of its 92,160 series of 50 steps); with ``--phase
surrogate``, for the surrogate fits of an iteration's 60 components (planar: 512 samples of 25 weights,
Panda: 1536 of 48).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from functools import partial

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402

import vigor.discriminator.nets as nets  # noqa: E402
import vigor.policy.more as more  # noqa: E402
from vigor.discriminator.config import DiscriminatorConfig  # noqa: E402
from vigor.discriminator.training import DiscriminatorEnsemble  # noqa: E402

SIZES = {  # config changes, steps, series
    "planar": ({}, 30, 30720),
    "panda": ({"layers": 3, "channels": 64, "kernel_size": 7, "chunk_size": 1024}, 50, 11520),
}
SURROGATE_SIZES = {"planar": (60, 512, 25), "panda": (60, 1536, 48)}  # components, samples, weights
CONCURRENT = nets.run_concurrently


def in_order(tasks, device=None):
    """The chunks one after the other on the calling thread, each operator on torch's intra-op threads."""
    return [task() for task in tasks]


def reward_pass(size: str) -> Callable[[], object]:
    changes, T, N = SIZES[size]
    ensemble = DiscriminatorEnsemble(DiscriminatorConfig(**changes), 4, T, seed=0, device="cpu")
    series = torch.randn(N, T, 4, generator=torch.Generator().manual_seed(0))
    return partial(ensemble.reward, series)


def surrogate_fit(size: str) -> Callable[[], object]:
    B, S, D = SURROGATE_SIZES[size]
    g = torch.Generator().manual_seed(0)
    samples = torch.randn(B, S, D, generator=g, dtype=torch.float64)
    rewards = torch.randn(B, S, generator=g, dtype=torch.float64)
    mean = torch.zeros(B, D, dtype=torch.float64)
    chol = torch.eye(D, dtype=torch.float64).expand(B, D, D).contiguous()
    return partial(more.fit_quadratic_surrogate, samples, rewards, mean, chol)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("size", choices=sorted(SIZES))
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--phase", choices=["reward", "surrogate"], default="reward")
    parser.add_argument("--chunk-bytes", type=int, help="the surrogate's chunk bound in bytes")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.chunk_bytes:
        more._SURROGATE_CHUNK_BYTES = args.chunk_bytes
    run = surrogate_fit(args.size) if args.phase == "surrogate" else reward_pass(args.size)
    times: dict[bool, list[float]] = {False: [], True: []}
    for repeat in range(args.repeats + 1):  # the first round warms up
        for concurrent in (False, True):
            nets.run_concurrently = more.run_concurrently = CONCURRENT if concurrent else in_order
            start = time.perf_counter()
            run()
            if repeat:
                times[concurrent].append(time.perf_counter() - start)
    ratios = sorted(b / a for a, b in zip(times[False], times[True], strict=True))
    name = "surrogate fit" if args.phase == "surrogate" else "reward pass"
    print(
        f"{args.size} {name}, {args.threads} threads: intra-op {statistics.median(times[False]):.3f} s, "
        f"worker threads {statistics.median(times[True]):.3f} s, ratio {statistics.median(ratios):.3f} "
        f"({ratios[0]:.2f}-{ratios[-1]:.2f})"
    )


if __name__ == "__main__":
    main()
