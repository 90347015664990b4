"""A run's data: train contexts with their demonstrations and test contexts without, drawn from a dataset."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import torch

from vigor.config import Config
from vigor.demos.dataset import DemoDataset
from vigor.errors import UserError
from vigor.tasks.base import Task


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

    def digest(self) -> str:
        """sha256 (hex) of the split and the demonstrations: what a checkpoint's policies, one per context
        in this order, were trained on (a dataset file regenerated at the same path changes it)."""
        content = hashlib.sha256()
        for array in (self.train_ids, self.test_ids, self.train_contexts, self.test_contexts,
                      self.expert_trajectories):  # fmt: skip
            content.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
        return content.hexdigest()


def split_data(config: Config, task: Task, dataset: DemoDataset, source: str) -> ExperimentData:
    """Draw train contexts among those with demonstrations and test contexts among the rest; the train
    contexts as even over the task's strata as the data allows, where it has strata (:func:`balanced`,
    ``Task.context_strata``: the Box Pusher's).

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
    if data.demonstrations == "promp" and dataset.weights is None:
        raise UserError(f"{source}: has no ProMP weights; use --set data.demonstrations=raw")
    order = np.stack([rng.permutation(num_demos) for _ in range(num_demo_contexts)])
    chosen = rng.choice(num_demo_contexts, data.num_train_contexts, replace=False)
    strata = task.context_strata(dataset.demo_contexts)
    if strata is not None:
        chosen = balanced(chosen, strata, rng)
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
    rollouts = None
    if weights is not None:
        rollouts = task.trajectories(weights.reshape(-1, weights.shape[-1])).numpy()
        rollouts = rollouts.reshape(*keep.shape, *rollouts.shape[1:])  # [Ct, n, T, dof]
    if data.demonstrations == "promp":
        trajectories = rollouts
    else:
        trajectories = dataset.trajectories[rows, keep]
        # a file of ProMP fits (e.g. the original data imported with --source promp) stores the rollouts
        # of its weights as its trajectories: "raw" would silently be the default setting
        if rollouts is not None and np.allclose(trajectories, rollouts, rtol=0.0, atol=1e-9):
            raise UserError(
                f"{source}: its trajectories are the ProMP rollouts of its weights, so "
                "data.demonstrations=raw would be the ProMP setting; use a file of raw demonstrations "
                "(vigor demos import-original DIR --source raw)"
            )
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


def _even_shares(available: np.ndarray, k: int, priority: np.ndarray) -> np.ndarray:
    """``k`` picks spread over strata of ``available [S]`` candidates as evenly as they allow (water
    filling: each pick to a stratum with the fewest so far and candidates left, ties by ``priority``)."""
    share = np.zeros(len(available), dtype=np.int64)
    for _ in range(k):
        open_ = np.flatnonzero(share < available)
        fewest = open_[share[open_] == share[open_].min()]
        share[fewest[np.argmin(priority[fewest])]] += 1
    return share


def balanced(chosen: np.ndarray, strata: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``chosen`` (distinct indices into ``strata [n]``) when its strata are as even as the candidates allow,
    else a draw of the same size that is: per stratum its even share (``k / S``, or all it has where it has
    fewer; which strata take the remainder drawn at random), in a random order.

    An already balanced draw is kept as it is, so a run whose draw was balanced (every run on the built-in
    Box Pusher data: its 6 contexts are one per stratum) keeps the split it always had.
    """
    labels, available = np.unique(strata, return_counts=True)
    counts = np.array([(strata[chosen] == label).sum() for label in labels])
    if np.array_equal(np.sort(counts), np.sort(_even_shares(available, len(chosen), np.arange(len(labels))))):
        return chosen
    share = _even_shares(available, len(chosen), rng.permutation(len(labels)))
    picked = [
        rng.choice(np.flatnonzero(strata == label), count, replace=False)
        for label, count in zip(labels, share, strict=True)
    ]
    return rng.permutation(np.concatenate(picked))
