"""Time the evaluation of all test policies of a Box Pusher run (every sample simulated).

    vigor train box-pusher --out runs/box
    python benchmarks/box_pusher_evaluation.py runs/box

Evaluates the run's final test policies (6 contexts x 5 components x 5 samples = 150 simulated episodes,
the metrics and the paths) as the run's evaluation does, a few times; prints each time and the median.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

from vigor.evaluation import evaluate_policies, split_summary  # noqa: E402
from vigor.policy.gmm import GaussianMixtures  # noqa: E402
from vigor.runner import prepare, read_run_config  # noqa: E402
from vigor.runs import RunDirectory  # noqa: E402
from vigor.runtime import configure_threads  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="a box-pusher run directory")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    configure_threads()
    run = RunDirectory(args.run)
    config = read_run_config(run)
    task, data = prepare(config)
    policies = GaussianMixtures.from_state_dict(run.load_checkpoint()["policies"])
    Ct = len(data.train_contexts)
    test = GaussianMixtures(policies.means[Ct:], policies.chols[Ct:])
    samples = config.evaluation.samples_per_component
    times = []
    for repeat in range(args.repeats):
        start = time.perf_counter()
        generator = torch.Generator().manual_seed(repeat)
        evaluation = evaluate_policies(task, test, data.test_contexts, samples, generator)
        summary = split_summary(task, evaluation)
        times.append(time.perf_counter() - start)
    C, K = test.means.shape[:2]
    print(
        f"{C} contexts x {K} components x {samples} samples: "
        f"{', '.join(f'{t:.2f}' for t in times)} s; median {statistics.median(times):.2f} s "
        f"(test success_rate {summary['success_rate']:.2f})"
    )


if __name__ == "__main__":
    main()
