"""Train several methods over several seeds on one dataset and tabulate their final metrics.

    python benchmarks/compare_methods.py planar-reacher --demos human.npz --seeds 0 1 2 3 4 \\
        --methods vigor drex bc-t bcgmm-t --jobs 2 --out runs/comparison

Every (method, seed) is one ``vigor train`` process with the paper's settings of that method (its
packaged config), run ``--jobs`` at a time with one thread each; a run directory that already holds a
``summary.json`` is reused, so an interrupted comparison continues where it stopped. Prints a Markdown
table of the means over seeds (and the per-seed test success rates), and writes it to
``OUT/results.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

METRICS = ("success_rate", "distinct_solutions", "distance_to_boundary")


def _train(task: str, method: str, seed: int, demos: str, out: Path, extra: list[str]) -> dict:
    summary = out / "summary.json"
    if not summary.is_file():
        command = [sys.executable, "-m", "vigor.cli", "train", task, "--method", method, "--seed", str(seed),
                   "--demos", demos, "--out", str(out), *extra]  # fmt: skip
        if (out / "checkpoints").exists():
            command = [
                sys.executable,
                "-m",
                "vigor.cli",
                "train",
                task,
                "--method",
                method,
                "--resume",
                str(out),
            ]
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        log = (out.parent / f"{out.name}.log").open("w")
        subprocess.run(command, check=True, stdout=log, stderr=subprocess.STDOUT, env=env)
    return json.loads(summary.read_text())


def _mean(values: list[float]) -> str:
    if len(values) == 1:
        return f"{values[0]:.3f}"
    return f"{statistics.mean(values):.3f} ± {statistics.stdev(values):.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task")
    parser.add_argument("--demos", default="builtin")
    parser.add_argument("--methods", nargs="+", default=["vigor", "drex", "bc-t", "bcgmm-t"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("runs/comparison"))
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    extra = [f"--set={o}" for o in args.overrides]
    jobs = [(m, s) for m in args.methods for s in args.seeds]
    with ThreadPoolExecutor(args.jobs) as pool:
        futures = {
            job: pool.submit(
                _train, args.task, job[0], job[1], args.demos, args.out / f"{job[0]}-seed{job[1]}", extra
            )
            for job in jobs
        }
        summaries = {job: future.result() for job, future in futures.items()}

    header = ["method", *(f"test {m}" for m in METRICS), "train success_rate", "wall time (min)",
              "test success_rate per seed"]  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for method in args.methods:
        runs = [summaries[(method, s)] for s in args.seeds]
        cells = [method]
        cells += [_mean([r["test"][m] for r in runs]) for m in METRICS]
        cells.append(_mean([r["train"]["success_rate"] for r in runs]))
        cells.append(_mean([r["wall_time_s"] / 60 for r in runs]))
        cells.append(", ".join(f"{r['test']['success_rate']:.3f}" for r in runs))
        lines.append("| " + " | ".join(cells) + " |")
    expert = summaries[jobs[0]]["expert"]
    lines.append("")
    lines.append(
        f"Task {args.task}, demonstrations {args.demos}, seeds {args.seeds}; means ± standard deviations "
        f"over seeds. Experts (train contexts, seed {jobs[0][1]}): "
        f"success_rate {expert['success_rate']:.3f}, "
        f"distinct_solutions {expert['distinct_solutions']:.3f}."
    )
    table = "\n".join(lines)
    (args.out / "results.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
