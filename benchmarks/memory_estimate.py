"""Each method's memory estimate against the peak resident memory of a short run (issue 24, item 6).

    python benchmarks/memory_estimate.py            # the whole grid, a markdown table
    python benchmarks/memory_estimate.py --only gail

Every case runs in a fresh process: the settings are resolved, the method is built on its data, its
estimate taken exactly as ``vigor train`` checks it (:func:`vigor.runner.estimated_peak_bytes`: resident
memory now + :meth:`Method.memory_bytes`), then the run trains to the end and the process's peak resident
memory (``getrusage``) is read. The estimate must be at least the peak / 1.5.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

os.environ.setdefault("OMP_NUM_THREADS", "1")

#: (method, settings) on the Planar Reacher: the defaults cut short, then the settings that grow each
#: method's working memory (the issue's examples, scaled to finish in seconds).
SHORT = {
    "vigor": ["discriminator.max_epochs=3"],
    "drex": ["discriminator.max_epochs=3", "drex.num_samples=200"],
    "bc-t": ["bc.epochs=3"],
    "bcgmm-t": ["bc.epochs=3"],
    "bc-s": ["bc.epochs=3"],
    "bcgmm-s": ["bc.epochs=3"],
    "gail": ["gail.total_timesteps=4096", "gail.n_steps=256"],
}
GROWN = {
    "vigor": [
        ["policy.num_components=32"],
        ["policy.samples_per_component=4000"],
        ["discriminator.channels=512"],
        ["evaluation.samples_per_component=5000"],
    ],
    "drex": [["drex.num_samples=5000"], ["policy.samples_per_component=4000"]],
    "bc-t": [["bc.width=8192"], ["bc.layers=8", "bc.width=2048"], ["evaluation.samples_per_component=5000"]],
    "bcgmm-t": [["bc.num_components=64", "bc.width=2048"]],
    "bc-s": [["bc.width=8192"], ["bc.noisy_replays=200"]],
    "bcgmm-s": [["bc.num_components=64", "bc.width=2048"], ["bc.noisy_replays=200"]],
    "gail": [["gail.num_envs=256"], ["gail.policy_width=4096"], ["gail.n_steps=4096"]],
}
ITERATIONS = 2

CASE = """
import json, sys
from vigor.methods import method_class
from vigor.runner import estimated_peak_bytes, prepare, resolve_config, train
from vigor.runtime import configure_threads, keep_freed_memory, peak_resident_bytes
configure_threads(); keep_freed_memory()
method_name, out, overrides = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
config = resolve_config("planar-reacher", method_name, overrides=overrides, iterations={iterations})
estimate = estimated_peak_bytes(method_class(method_name)(config, *prepare(config)))
train(config, out, max_memory_gib=1000)
print(json.dumps({{"estimate": estimate, "peak": peak_resident_bytes()}}))
"""


def measure(method: str, overrides: list[str]) -> dict[str, int]:
    with tempfile.TemporaryDirectory() as out:
        program = CASE.format(iterations=ITERATIONS)
        result = subprocess.run(
            [sys.executable, "-c", program, method, f"{out}/run", json.dumps(overrides)],
            capture_output=True, text=True, check=False,
        )  # fmt: skip
    if result.returncode != 0:
        raise SystemExit(f"{method} {overrides}: failed\n{result.stderr[-2000:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="methods to measure (default: all)")
    args = parser.parse_args()
    print("| method | settings | estimate (MiB) | peak RSS (MiB) | peak / estimate |")
    print("|---|---|---:|---:|---:|")
    worst = 0.0
    for method, short in SHORT.items():
        if args.only and method not in args.only:
            continue
        for grown in [[], *GROWN[method]]:
            numbers = measure(method, [*short, *grown])
            ratio = numbers["peak"] / numbers["estimate"]
            worst = max(worst, ratio)
            shown = " ".join(grown) or "defaults"
            print(
                f"| {method} | {shown} | {numbers['estimate'] / 2**20:.0f} | {numbers['peak'] / 2**20:.0f} "
                f"| {ratio:.2f} |",
                flush=True,
            )
    print(f"\nworst peak / estimate: {worst:.2f} (must be <= 1.5)")


if __name__ == "__main__":
    main()
