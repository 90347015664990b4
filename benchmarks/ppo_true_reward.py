"""An independent learnability check of a task's environment: SB3 PPO on the task's OWN reward.

    python benchmarks/ppo_true_reward.py planar-reacher                  # 3e5 steps, matched initial std
    python benchmarks/ppo_true_reward.py planar-reacher --log-std-init 0  # SB3's default std of 1

GAIL learns from a discriminator's reward; this script gives PPO the environment's own sparse reward
(0 at every step, minus the task's distance metric at the last: ``distance_to_boundary`` of the reachers,
``distance_to_target`` of the Box Pusher) on the environment GAIL uses (the task's packaged ``gail``
config: frame stack, target encoding, episodes starting at the train contexts of the built-in data, 8 x
256 steps a rollout) and prints the train and test success of the policy's mean action every
``--eval-every`` steps. If PPO with the true reward solves the train contexts, the environment and its
action scale are learnable, and a GAIL that does not is the algorithm's failure to learn from
demonstrations, not the environment's.

The initial std (``--log-std-init``, in normalised action units) defaults to the experts' per-step
scale: the log of the mean absolute normalised action of the demonstrations, per joint and step
(planar: 0.064 of the 1 rad bound, log -2.75; their RMS is 0.11, their median 0.028). SB3's default is
0 (std 1, about 16x the experts' typical increment on the planar task).
"""

from __future__ import annotations

import argparse
import math
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from vigor.evaluation import split_summary  # noqa: E402
from vigor.methods.state_action import env_options, envs, evaluate_splits_closed_loop  # noqa: E402
from vigor.runner import prepare, resolve_config  # noqa: E402
from vigor.runtime import configure_threads, seed_everything  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task")
    parser.add_argument("--timesteps", type=float, default=3e5)
    parser.add_argument("--eval-every", type=float, default=2.5e4)
    parser.add_argument("--log-std-init", type=float, default=None, help="default: matched to the experts")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--samples", type=int, default=10, help="sampled-action episodes per context")
    args = parser.parse_args()
    configure_threads()
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger

    config = resolve_config(args.task, "gail", overrides=[f"seed={args.seed}"])
    task, data = prepare(config)
    seed_everything(args.seed)
    np.random.seed(args.seed)  # noqa: NPY002 - SB3 shuffles with NumPy's global generator
    options = env_options(config.env, task)
    module = envs()
    transitions = module.experiment_transitions(task, data, **options)
    typical = float(np.mean(np.abs(transitions.acts)))
    log_std = math.log(typical) if args.log_std_init is None else args.log_std_init
    gail = config.gail
    venv = module.VigorVecEnv(task, gail.num_envs, seed=args.seed, contexts=data.train_contexts, **options)
    ppo = PPO(
        "MlpPolicy", venv, n_steps=gail.n_steps, batch_size=gail.policy_batch_size,
        n_epochs=gail.policy_epochs, learning_rate=gail.policy_learning_rate, seed=args.seed, device="cpu",
        policy_kwargs={"net_arch": {"pi": [gail.policy_width] * gail.policy_layers,
                                    "vf": [gail.policy_width] * gail.policy_layers},
                       "log_std_init": log_std},
    )  # fmt: skip
    ppo.set_logger(Logger(None, []))  # SB3's default logger makes a folder in the temp directory
    print(
        f"{args.task}: PPO on the environment's own reward, experts' mean |action| {typical:.3f} "
        f"(normalised), log_std_init {log_std:.2f} (std {math.exp(log_std):.3f}), seed {args.seed}"
    )
    print("steps     train_mean  test_mean  train_sampled  test_sampled  wall_s")
    start, steps, first_solved = time.perf_counter(), 0, None
    chunk = max(gail.n_steps * gail.num_envs, int(args.eval_every))
    while steps < args.timesteps:
        ppo.learn(total_timesteps=chunk, reset_num_timesteps=False)
        steps = ppo.num_timesteps
        _, splits = evaluate_splits_closed_loop(
            task, ppo.policy, data, args.samples, args.seed, steps, options, "mean"
        )
        result = {split: split_summary(task, evaluation) for split, evaluation in splits.items()}
        train, test = result["train"], result["test"]
        if first_solved is None and train["success_rate"] >= 0.9:
            first_solved = steps
        print(
            f"{steps:<9d} {train['success_rate']:<11.3f} {test['success_rate']:<10.3f} "
            f"{train['success_rate_sampled']:<14.3f} {test['success_rate_sampled']:<13.3f} "
            f"{time.perf_counter() - start:.0f}",
            flush=True,
        )
    solved = "never" if first_solved is None else f"at {first_solved} steps"
    print(f"train success (mean actions) >= 0.9: {solved}")


if __name__ == "__main__":
    main()
