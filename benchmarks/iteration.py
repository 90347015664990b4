"""Median time of one VIGOR iteration and its phases, with the paper's settings for a task.

    python benchmarks/iteration.py planar-reacher --iterations 30

Runs `vigor train` in-process into a temporary run directory and reads back `timings.csv`; the first
iterations (warm-up: imports, allocator, first discriminator fits) are skipped.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import tempfile

from vigor.machine import wait_briefly

os.environ.setdefault("OMP_NUM_THREADS", "1")
wait_briefly()  # OpenMP's idle threads wait as under `vigor train`, unless the caller chose

import torch  # noqa: E402

from vigor.runner import resolve_config, train  # noqa: E402
from vigor.runs import RunDirectory  # noqa: E402
from vigor.runtime import configure_threads, keep_freed_memory  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task")
    parser.add_argument("--iterations", type=int, default=30)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args()
    configure_threads()
    keep_freed_memory()  # as the CLI does
    config = resolve_config(
        args.task, "vigor", None, args.overrides, iterations=args.iterations + args.warmup
    )
    with tempfile.TemporaryDirectory() as directory:
        train(config, RunDirectory(directory))
        with open(os.path.join(directory, "timings.csv"), newline="") as handle:
            rows = list(csv.DictReader(handle))[args.warmup :]
    print(
        f"{args.task}: median of {len(rows)} iterations (after {args.warmup} warm-up), "
        f"{torch.get_num_threads()} torch thread(s)"
    )
    for row in rows:  # Algorithm 1's loop body alone, as the original's iteration time is quoted
        row["total without evaluation"] = str(float(row["total"]) - float(row.get("evaluation") or 0.0))
    for column in rows[0]:
        if column == "iteration":
            continue
        values = [float(r[column]) for r in rows if r[column] != ""]
        median = statistics.median(values)
        print(f"  {column:24s} {median:7.3f} s   (min {min(values):.3f}, max {max(values):.3f})")


if __name__ == "__main__":
    main()
