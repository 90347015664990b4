"""Seconds per process when several processes, each with some torch threads, share the machine: three
planar discriminator fits (50 epochs) and reward passes (30,720 series) per process.

    python benchmarks/threads.py --processes 2 --threads 2 --wait-policy PASSIVE

Starts the processes at once and prints each one's time. OpenMP reads its wait policy when torch loads,
so it is passed in the environment (``--wait-policy default`` leaves it unset; ``GOMP_SPINCOUNT`` and
the like pass through from the caller's environment).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

WORK = """
import sys, time, torch
torch.set_num_threads(int(sys.argv[1]))
from vigor.discriminator.config import DiscriminatorConfig
from vigor.discriminator.training import DiscriminatorEnsemble
ensemble = DiscriminatorEnsemble(DiscriminatorConfig(patience=1000), 4, 30, seed=0, device="cpu")
g = torch.Generator().manual_seed(0)
expert, learner = torch.randn(30, 30, 4, generator=g), torch.randn(5, 36, 30, 4, generator=g) + 0.3
series = torch.randn(30720, 30, 4, generator=g)
start = time.perf_counter()
for _ in range(3):
    ensemble.fit(expert, learner)
    ensemble.reward(series)
print(f"{time.perf_counter() - start:.2f}")
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--wait-policy", default="PASSIVE", choices=["PASSIVE", "ACTIVE", "default"])
    args = parser.parse_args()
    env = {key: value for key, value in os.environ.items() if key != "OMP_WAIT_POLICY"}
    if args.wait_policy != "default":
        env["OMP_WAIT_POLICY"] = args.wait_policy
    command = [sys.executable, "-c", WORK, str(args.threads)]
    processes = [
        subprocess.Popen(command, stdout=subprocess.PIPE, text=True, env=env) for _ in range(args.processes)
    ]
    times = [process.communicate()[0].strip() for process in processes]
    print(
        f"{args.processes} process(es) x {args.threads} thread(s), wait policy {args.wait_policy}: "
        f"{', '.join(times)} s each"
    )


if __name__ == "__main__":
    main()
