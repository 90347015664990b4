"""Environment steps per second of the state-action environments: a single gymnasium environment and the
batched vector environment, with random actions.

    python benchmarks/env_steps.py --tasks planar-reacher panda-reacher --num-envs 1 16 64 --steps 20000

For each task and each number of environments, times ``--steps`` environment steps (vector env: steps
summed over its environments, automatic resets included) after a warm-up episode, and prints steps/s.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from vigor.envs import VigorEnv, VigorVecEnv  # noqa: E402


def single_rate(task: str, steps: int) -> float:
    env = VigorEnv(task)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    done, count, start = False, 0, 0.0
    while count < steps + env.batch.episodes.num_steps:  # the first episode warms up
        if count == env.batch.episodes.num_steps:
            start = time.perf_counter()
        action = rng.uniform(-0.1, 0.1, env.action_space.shape).astype(env.action_space.dtype)
        _, _, done, _, _ = env.step(action)
        count += 1
        if done:
            env.reset()
    return steps / (time.perf_counter() - start)


def vector_rate(task: str, num_envs: int, steps: int) -> float:
    env = VigorVecEnv(task, num_envs, seed=0)
    rng = np.random.default_rng(0)
    env.reset()
    shape = (num_envs, *env.action_space.shape)
    calls = max(1, steps // num_envs)
    for _ in range(env.batch.episodes.num_steps):  # a warm-up episode
        env.step(rng.uniform(-0.1, 0.1, shape).astype(env.action_space.dtype))
    start = time.perf_counter()
    for _ in range(calls):
        env.step(rng.uniform(-0.1, 0.1, shape).astype(env.action_space.dtype))
    return calls * num_envs / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["planar-reacher", "panda-reacher"])
    parser.add_argument("--num-envs", nargs="+", type=int, default=[1, 16, 64])
    parser.add_argument("--steps", type=int, default=20000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"| task | environment | steps/s (one thread, {args.steps} steps) |")
    print("|---|---|---|")
    for task in args.tasks:
        print(f"| {task} | single (gymnasium.Env) | {single_rate(task, args.steps):,.0f} |")
        for n in args.num_envs:
            print(f"| {task} | vector, {n} environments | {vector_rate(task, n, args.steps):,.0f} |")


if __name__ == "__main__":
    main()
