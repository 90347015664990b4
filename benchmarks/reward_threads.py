"""The reward pass of one process on several threads: torch's intra-op threads against the chunks spread
over worker threads (vigor.runtime.run_concurrently, what the library does), alternating in one process so
that both see the same machine.

    python benchmarks/reward_threads.py planar --repeats 10
    python benchmarks/reward_threads.py panda --repeats 4

Prints the medians of both ways and the median ratio (worker threads / intra-op) for the planar (30,720
series of 30 steps) or the Panda network (11,520 of its 92,160 series of 50 steps).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402

import vigor.discriminator.nets as nets  # noqa: E402
from vigor.discriminator.config import DiscriminatorConfig  # noqa: E402
from vigor.discriminator.training import DiscriminatorEnsemble  # noqa: E402

SIZES = {  # config changes, steps, series
    "planar": ({}, 30, 30720),
    "panda": ({"layers": 3, "channels": 64, "kernel_size": 7, "chunk_size": 1024}, 50, 11520),
}
CONCURRENT = nets.run_concurrently


def in_order(tasks):
    """The chunks one after the other on the calling thread, each operator on torch's intra-op threads."""
    return [task() for task in tasks]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("size", choices=sorted(SIZES))
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    changes, T, N = SIZES[args.size]
    ensemble = DiscriminatorEnsemble(DiscriminatorConfig(**changes), 4, T, seed=0, device="cpu")
    series = torch.randn(N, T, 4, generator=torch.Generator().manual_seed(0))
    times: dict[bool, list[float]] = {False: [], True: []}
    for repeat in range(args.repeats + 1):  # the first round warms up
        for concurrent in (False, True):
            nets.run_concurrently = CONCURRENT if concurrent else in_order
            start = time.perf_counter()
            ensemble.reward(series)
            if repeat:
                times[concurrent].append(time.perf_counter() - start)
    ratios = sorted(b / a for a, b in zip(times[False], times[True], strict=True))
    print(
        f"{args.size} reward pass, {args.threads} threads: intra-op {statistics.median(times[False]):.3f} s, "
        f"worker threads {statistics.median(times[True]):.3f} s, ratio {statistics.median(ratios):.3f} "
        f"({ratios[0]:.2f}-{ratios[-1]:.2f})"
    )


if __name__ == "__main__":
    main()
