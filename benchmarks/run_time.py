"""Hours of a finished run from its ``timings.csv``, for runs that were paused now and then.

    python benchmarks/run_time.py RUN_DIR [RUN_DIR ...] --paused-above 3

A run resumed across sessions has no single wall time, so its hours are the sum of its iterations' times.
An iteration during which the process was stopped (``kill -STOP``, to time something else on its core)
is inflated by the pause; iterations longer than ``--paused-above`` times the run's median are
therefore also counted at the median, in a second total. Both totals are printed, with how many
iterations were replaced.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--paused-above", type=float, default=3.0)
    args = parser.parse_args()
    for run in args.runs:
        with open(os.path.join(run, "timings.csv"), newline="") as handle:
            seconds = [float(row["total"]) for row in csv.DictReader(handle)]
        median = statistics.median(seconds)
        limit = args.paused_above * median
        paused = sum(s > limit for s in seconds)
        corrected = sum(median if s > limit else s for s in seconds)
        print(
            f"{run}: {len(seconds)} iterations, median {median:.1f} s; sum {sum(seconds) / 3600:.2f} h; "
            f"with the {paused} iterations above {args.paused_above:g}x the median counted at the "
            f"median: {corrected / 3600:.2f} h"
        )


if __name__ == "__main__":
    main()
