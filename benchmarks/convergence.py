"""The ``training.stop: converged`` rule judged on runs that ran their fixed iterations.

A converged run is the prefix of the fixed run of its seed (tests/test_convergence.py), so the rule's
stop and the test metrics it would have reported are read off a fixed run's ``metrics.csv``: for each
run, the iteration the rule stops after, the test success and distinct solutions there, and the fixed
run's final ones. The rule reads train-context metrics only; the test columns here only judge it.

    python benchmarks/convergence.py RUN_DIR [RUN_DIR ...] [--window 40] [--min-iterations 60]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from vigor.config import TrainingConfig
from vigor.methods.stopping import converged_at
from vigor.runs import RunDirectory


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "runs", nargs="+", type=Path, help="run directories (metrics.csv evaluated every iteration)"
    )
    defaults = TrainingConfig()
    parser.add_argument("--window", type=int, default=defaults.window)
    parser.add_argument("--min-iterations", type=int, default=defaults.min_iterations)
    parser.add_argument("--tolerance", type=float, default=defaults.tolerance)
    args = parser.parse_args()
    rule = TrainingConfig("converged", args.window, args.min_iterations, args.tolerance)
    print(f"rule: window {rule.window}, min_iterations {rule.min_iterations}, tolerance {rule.tolerance}")
    print(f"{'run':36s} iterations  stop   test success fixed/stop   distinct fixed/stop")
    saved = []
    for path in args.runs:
        rows = RunDirectory(path).read_rows("metrics.csv")
        stop = converged_at(rows, rule)
        last = rows[-1]
        at = rows[stop] if stop is not None else last
        saved.append(0 if stop is None else len(rows) - (stop + 1))
        print(
            f"{str(path)[-36:]:36s} {len(rows):10d} {'-' if stop is None else stop:>5}   "
            f"{float(last['test/success_rate']):.3f} / {float(at['test/success_rate']):.3f}          "
            f"{float(last['test/distinct_solutions']):.3f} / {float(at['test/distinct_solutions']):.3f}"
        )
    total = sum(len(RunDirectory(p).read_rows("metrics.csv")) for p in args.runs)
    print(f"iterations saved: {sum(saved)} of {total} (median per run {statistics.median(saved):.0f})")


if __name__ == "__main__":
    main()
