"""Numerics of VIGOR across seeds: non-finite values, failed surrogates and duals, the KL bound.

    python benchmarks/numerics.py --demos builtin human.npz --seeds 0 1 2 3 4 5 6 7 8 9 --jobs 2 \\
        --out runs/numerics

Runs ``vigor train planar-reacher --seed S`` for every dataset and seed (the paper's settings, 301
iterations, ``--jobs`` processes with one thread each; finished runs are reused and interrupted ones
resumed), then reads every ``metrics.csv`` and reports per dataset: non-finite values anywhere in the
table, failed surrogate fits and duals and constant-reward skips summed over all iterations, the largest KL
of any accepted component update against the bound, and the spread of the final test success.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

KL_BOUND = 0.2
COUNTS = ("policy/failed_surrogates", "policy/failed_duals", "policy/skipped_constant_reward")


def _run(demos: str, seed: int, out: Path) -> Path:
    if not (out / "summary.json").is_file():
        resume = ["--resume", str(out)] if (out / "checkpoints").exists() else []
        start = ["planar-reacher", "--seed", str(seed), "--demos", demos, "--out", str(out)]
        command = [sys.executable, "-m", "vigor.cli", "train", *(resume or start)]
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        subprocess.run(command, check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return out


def _scan(run: Path) -> dict[str, float]:
    with (run / "metrics.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    values = [value for row in rows for key, value in row.items() if key != "wall_time_s" and value != ""]
    non_finite = sum(not math.isfinite(float(value)) for value in values)
    result = {"rows": len(rows), "non_finite": non_finite}
    for column in COUNTS:
        result[column] = sum(int(float(row[column])) for row in rows)
    result["max_kl"] = max(float(row["policy/max_kl"]) for row in rows)
    result["test_success"] = json.loads((run / "summary.json").read_text())["test"]["success_rate"]
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", nargs="+", default=["builtin"])
    parser.add_argument("--seeds", nargs="+", type=int, default=list(range(10)))
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/numerics"))
    args = parser.parse_args()
    jobs = [(demos, seed) for demos in args.demos for seed in args.seeds]
    with ThreadPoolExecutor(args.jobs) as pool:
        runs = list(pool.map(lambda job: _run(*job, args.out / Path(job[0]).stem / f"seed{job[1]}"), jobs))
    print(
        "| demonstrations | runs | non-finite values | failed surrogates | failed duals | constant-reward "
        "skips | largest accepted KL (bound 0.2) | test success: mean ± sd (min-max) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for demos in args.demos:
        scans = [_scan(run) for (d, _), run in zip(jobs, runs, strict=True) if d == demos]
        success = [s["test_success"] for s in scans]
        mean, sd = statistics.mean(success), statistics.pstdev(success)
        spread = f"{mean:.3f} ± {sd:.3f} ({min(success):.3f}-{max(success):.3f})"
        print(
            f"| {Path(demos).stem} | {len(scans)} x {scans[0]['rows']} iterations | "
            f"{sum(s['non_finite'] for s in scans)} | "
            + " | ".join(str(sum(s[c] for s in scans)) for c in COUNTS)
            + f" | {max(s['max_kl'] for s in scans):.7f} | {spread} |"
        )
        violations = [s for s in scans if s["max_kl"] > KL_BOUND + 1e-6]
        print(f"KL-bound violations ({Path(demos).stem}): {len(violations)}")


if __name__ == "__main__":
    main()
