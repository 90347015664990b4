"""What every method shares: the train/test split of contexts and demonstrations, seeding, the
iteration timer and the final evaluation that writes ``summary.json`` and the plots."""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from vigor.config import Config
from vigor.demos.dataset import DemoDataset
from vigor.errors import UserError
from vigor.evaluation import PolicyEvaluation, evaluate_expert, evaluate_policies, split_row, split_summary
from vigor.policy.gmm import GaussianMixtures
from vigor.runs import RunDirectory
from vigor.tasks.base import Task

#: Called after every iteration (or block of epochs) with (completed, total, metrics row); the units
#: are the method's own (VIGOR: iterations, BC: epochs).
ProgressCallback = Callable[[int, int, dict[str, float]], None]


@dataclass
class ExperimentData:
    """Contexts and expert demonstrations of one run.

    Attributes:
        train_contexts: ``[Ct, c]`` contexts with demonstrations; test_contexts: ``[Cs, c]`` without.
        train_ids, test_ids: their indices into the dataset's ``contexts``.
        expert_trajectories: ``[Ct, n, T, dof]`` the demonstrations the discriminators see (ProMP rollouts
            of the fitted weights, or the raw demonstrations for ``data.demonstrations=raw``).
        expert_weights: ``[Ct, n, D]`` ProMP parameters of the demonstrations (None without weights).
    """

    train_contexts: np.ndarray
    test_contexts: np.ndarray
    train_ids: np.ndarray
    test_ids: np.ndarray
    expert_trajectories: np.ndarray
    expert_weights: np.ndarray | None

    @property
    def contexts(self) -> np.ndarray:
        """All contexts, train first: ``[Ct + Cs, c]``."""
        return np.concatenate((self.train_contexts, self.test_contexts))


def split_data(config: Config, task: Task, dataset: DemoDataset, source: str) -> ExperimentData:
    """Draw train contexts among those with demonstrations and test contexts among the rest.

    Each context's demonstrations are shuffled before the first ``demos_per_context`` are kept, all from
    one generator seeded by ``config.seed`` (as in the original code, the same seed gives every method the
    same split).
    """
    data = config.data
    rng = np.random.default_rng(config.seed)
    num_demo_contexts, num_demos = dataset.trajectories.shape[:2]
    if data.num_train_contexts > num_demo_contexts:
        raise UserError(
            f"{source}: has {num_demo_contexts} contexts with demonstrations, "
            f"data.num_train_contexts={data.num_train_contexts} asks for more"
        )
    if data.demos_per_context > num_demos:
        raise UserError(
            f"{source}: has {num_demos} demonstrations per context, "
            f"data.demos_per_context={data.demos_per_context} asks for more"
        )
    if data.demonstrations not in ("promp", "raw"):
        raise UserError(f"--set data.demonstrations={data.demonstrations!r}: choose 'promp' or 'raw'")
    if data.demonstrations == "promp" and dataset.weights is None:
        raise UserError(f"{source}: has no ProMP weights; use --set data.demonstrations=raw")
    order = np.stack([rng.permutation(num_demos) for _ in range(num_demo_contexts)])
    chosen = rng.choice(num_demo_contexts, data.num_train_contexts, replace=False)
    train_ids = dataset.demo_context_ids[chosen]
    remaining = np.setdiff1d(np.arange(len(dataset.contexts)), train_ids)
    if data.num_test_contexts > len(remaining):
        raise UserError(
            f"{source}: has {len(remaining)} contexts besides the training ones, "
            f"data.num_test_contexts={data.num_test_contexts} asks for more"
        )
    test_ids = rng.choice(remaining, data.num_test_contexts, replace=False)
    keep = order[chosen, : data.demos_per_context]  # [Ct, n]
    rows = chosen[:, None]
    weights = None if dataset.weights is None else dataset.weights[rows, keep]
    if data.demonstrations == "promp":
        trajectories = task.trajectories(weights.reshape(-1, weights.shape[-1])).numpy()
        trajectories = trajectories.reshape(*keep.shape, *trajectories.shape[1:])
    else:
        trajectories = dataset.trajectories[rows, keep]
    return ExperimentData(
        train_contexts=dataset.contexts[train_ids],
        test_contexts=dataset.contexts[test_ids],
        train_ids=train_ids,
        test_ids=test_ids,
        expert_trajectories=trajectories,
        expert_weights=weights,
    )


def expert_descriptors(task: Task, data: ExperimentData) -> torch.Tensor:
    """The experts' descriptors ``[Ct * n, T, F]``, in context order."""
    Ct, n = data.expert_trajectories.shape[:2]
    flat = data.expert_trajectories.reshape(Ct * n, *data.expert_trajectories.shape[2:])
    return task.descriptors(flat, np.repeat(data.train_contexts, n, axis=0))


def seed_everything(seed: int) -> torch.Generator:
    """Seed torch's global generator (network initialisation, dropout) and return the generator of the
    policy samples."""
    torch.manual_seed(seed)
    return torch.Generator().manual_seed(seed)


def evaluation_generator(seed: int, iteration: int) -> torch.Generator:
    """A generator for the evaluation of one iteration, independent of how often evaluation runs (so the
    evaluation schedule never changes the training)."""
    state = np.random.SeedSequence([seed, iteration, 0xE7A1]).generate_state(1)[0]
    return torch.Generator().manual_seed(int(state))


class PhaseTimer:
    """Accumulates wall time per named phase of an iteration."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    @contextmanager
    def __call__(self, phase: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[phase] += time.perf_counter() - start


def evaluate_splits(
    config: Config, task: Task, policies: GaussianMixtures, data: ExperimentData, iteration: int
) -> tuple[dict[str, float], dict[str, PolicyEvaluation]]:
    """Evaluate train and test policies (``policies`` holds train contexts first, then test)."""
    generator = evaluation_generator(config.seed, iteration)
    Ct = len(data.train_contexts)
    evaluation = evaluate_policies(
        task, policies, data.contexts, config.evaluation.samples_per_component, generator
    )
    row: dict[str, float] = {}
    splits = {}
    for split, part in (("train", slice(0, Ct)), ("test", slice(Ct, None))):
        splits[split] = PolicyEvaluation(
            {k: v[part] for k, v in evaluation.component_metrics.items()},
            evaluation.mean_paths[part],
            evaluation.sample_paths[part],
        )
        row.update(split_row(split, task, splits[split]))
    return row, splits


class PolicySearchState(Protocol):
    """What :func:`run_policy_iterations` needs of a policy-search method's state (VIGOR, EM+D-REX)."""

    iteration: int  #: completed iterations
    policies: GaussianMixtures  #: one mixture per context, train contexts first
    elapsed_s: float  #: wall time of the run so far, across resumes


def run_policy_iterations(
    config: Config,
    task: Task,
    data: ExperimentData,
    run: RunDirectory,
    state: PolicySearchState,
    update: Callable[[PhaseTimer], dict[str, float]],
    checkpoint: Callable[[], dict],
    progress: ProgressCallback | None = None,
    first_row: dict[str, float] | None = None,
    first_timings: dict[str, float] | None = None,
) -> dict[str, PolicyEvaluation]:
    """The driver loop VIGOR and EM+D-REX share, from ``state.iteration`` to ``config.iterations``.

    Per iteration: ``update(timer)`` (one update of every component, returning its metrics), an evaluation
    every ``evaluation.every`` iterations and at the last, one row of ``metrics.csv`` and of
    ``timings.csv``, then ``run.save_checkpoint(checkpoint())``; rows a resumed run had written after its
    last checkpoint are dropped first. ``first_row`` and ``first_timings`` add columns to iteration 0's
    ``metrics.csv`` and ``timings.csv`` rows only (the one-off reward learning of EM+D-REX).

    Returns:
        The train and test evaluations of the final policies.
    """
    for name in ("metrics.csv", "timings.csv"):
        run.truncate_rows(name, state.iteration - 1)
    splits = None
    while state.iteration < config.iterations:
        started = time.perf_counter()
        timer = PhaseTimer()
        row: dict[str, float] = {"iteration": state.iteration}
        metrics = update(timer)
        last = state.iteration == config.iterations - 1
        if last or state.iteration % config.evaluation.every == 0:
            with timer("evaluation"):
                evaluation_row, splits = evaluate_splits(config, task, state.policies, data, state.iteration)
            metrics.update(evaluation_row)
        if state.iteration == 0:
            metrics.update(first_row or {})
            timer.seconds.update(first_timings or {})
        state.elapsed_s += time.perf_counter() - started
        row["wall_time_s"] = state.elapsed_s
        row.update(metrics)
        run.append_row("metrics.csv", row)
        iteration_s = time.perf_counter() - started
        run.append_row("timings.csv", {"iteration": state.iteration, **timer.seconds, "total": iteration_s})
        state.iteration += 1
        run.save_checkpoint(checkpoint())
        if progress is not None:
            progress(state.iteration, config.iterations, row)
    if splits is None:  # resumed after the last iteration had already run
        _, splits = evaluate_splits(config, task, state.policies, data, config.iterations - 1)
    return splits


def build_summary(
    config: Config,
    task: Task,
    data: ExperimentData,
    splits: dict[str, PolicyEvaluation],
    wall_time_s: float | None = None,
) -> dict[str, object]:
    """The ``summary.json`` content: run identity, wall time (when given), each split, and the experts."""
    summary: dict[str, object] = {
        "task": config.task,
        "method": config.method,
        "seed": config.seed,
        "iterations": config.iterations,
    }
    if wall_time_s is not None:
        summary["wall_time_s"] = wall_time_s
    for split, evaluation in splits.items():
        summary[split] = split_summary(task, evaluation)
    summary["expert"] = evaluate_expert(task, data.expert_trajectories, data.train_contexts)
    return summary


def write_plots(
    run: RunDirectory, config: Config, task: Task, data: ExperimentData, splits: dict[str, PolicyEvaluation]
) -> None:
    """The task figure of each split's final policies and the learning curves, into ``run.plots``."""
    from vigor.plots import plot_learning_curves, plot_policy_paths, plot_target_distances

    run.plots.mkdir(parents=True, exist_ok=True)
    for split, contexts in (("train", data.train_contexts), ("test", data.test_contexts)):
        title = f"{config.method} on {config.task}: {split} contexts"
        plot_policy_paths(task, splits[split], contexts, run.plots / f"{split}_policies.png", title=title)
        if task.target_radius is not None:  # the two-target reachers
            plot_target_distances(
                splits[split].mean_paths,
                contexts,
                task.target_radius,
                run.plots / f"{split}_target_distances.png",
                title=f"{title}: distance to the targets (mean path per component)",
            )
        task.extra_plots(splits[split], contexts, run.plots, prefix=split)
    plot_learning_curves(run.read_rows("metrics.csv"), run.plots / "learning_curves.png")


def write_results(
    run: RunDirectory,
    config: Config,
    task: Task,
    data: ExperimentData,
    splits: dict[str, PolicyEvaluation],
    wall_time_s: float,
) -> dict[str, object]:
    """Write ``summary.json`` and the plots of the final policies; return the summary."""
    summary = build_summary(config, task, data, splits, wall_time_s)
    run.write_summary(summary)
    write_plots(run, config, task, data, splits)
    return summary
