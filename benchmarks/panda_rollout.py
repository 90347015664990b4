"""Batched Panda kinematics and descriptors at the size of one VIGOR iteration (paper settings).

    python benchmarks/panda_rollout.py

12 contexts x 5 components x 1536 samples = 92,160 ProMP rollouts of 50 steps, i.e. 4.6 million joint
configurations: the grasp-target FK alone (float32, joint-major) and the whole rollout (ProMP, FK and
the 4 geometric features) that the policy update runs. Median of ``--repeats`` calls, one thread.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from vigor.runtime import configure_threads  # noqa: E402
from vigor.tasks.panda_reacher import PandaReacher  # noqa: E402
from vigor.tasks.panda_reacher.kinematics import grasp_target_joint_major  # noqa: E402

NUM_ROLLOUTS = 12 * 5 * 1536


def _median_seconds(function, repeats: int) -> float:
    function()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    configure_threads()
    task = PandaReacher()
    generator = torch.Generator().manual_seed(0)
    weights = torch.randn(NUM_ROLLOUTS, task.promp.num_params, generator=generator)
    contexts = torch.as_tensor(task.sample_contexts(NUM_ROLLOUTS, np.random.default_rng(0)))
    joints = task.promp.rollout_dof_major(weights)  # [6, N, 50] float32
    fk = _median_seconds(lambda: grasp_target_joint_major(joints), args.repeats)
    rollout = _median_seconds(lambda: task.rollout(weights, contexts.float()), args.repeats)
    configurations = joints[0].numel()
    print(f"{configurations:,} configurations (threads: {torch.get_num_threads()})")
    print(f"grasp-target FK, float32 joint-major: {fk:.3f} s")
    print(f"ProMP rollout + FK + geometric descriptors, float32: {rollout:.3f} s")


if __name__ == "__main__":
    main()
