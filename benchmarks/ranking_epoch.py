"""Seconds per epoch of a task's EM+D-REX reward learning (the 5 ranking networks), per training precision.

    python benchmarks/ranking_epoch.py box-pusher --epochs 3

Trains the task's packaged D-REX ranking ensemble (``discriminator`` section of ``TASK_drex.yaml``) for a
few epochs on ``drex.num_samples`` random ranked descriptor series (the cost does not depend on the
values), once per precision, and prints the mean time per epoch.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

from vigor.machine import wait_briefly

os.environ.setdefault("OMP_NUM_THREADS", "1")
wait_briefly()  # OpenMP's idle threads wait as under `vigor train`, unless the caller chose

import torch  # noqa: E402

from vigor.discriminator.ranking import RankingRewardEnsemble  # noqa: E402
from vigor.runner import resolve_config  # noqa: E402
from vigor.runtime import configure_threads  # noqa: E402
from vigor.tasks import get_task  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task")
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--precisions", nargs="+", default=["float32", "bfloat16"])
    args = parser.parse_args()
    configure_threads()
    config = resolve_config(args.task, "drex")
    task = get_task(args.task)
    L, N = config.drex.noise_levels, config.drex.num_samples
    levels = torch.arange(L).repeat_interleave(N // L)
    generator = torch.Generator().manual_seed(0)
    series = torch.randn(len(levels), task.num_steps, task.num_features, generator=generator)
    for precision in args.precisions:
        network = dataclasses.replace(
            config.discriminator,
            max_epochs=args.epochs,
            warmup=0,
            patience=args.epochs + 1,
            training_precision=precision,
        )
        ensemble = RankingRewardEnsemble(network, task.num_features, task.num_steps, seed=0)
        start = time.perf_counter()
        ensemble.fit(series, levels)
        seconds = (time.perf_counter() - start) / args.epochs
        print(f"{args.task}: {len(levels)} ranked series, {precision}: {seconds:.1f} s per epoch")


if __name__ == "__main__":
    main()
