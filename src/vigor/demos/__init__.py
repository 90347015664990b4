"""Demonstrations: the dataset file (:mod:`.dataset`), the built-in synthetic datasets (:mod:`.builtin`),
the import of the original VIGOR data (:mod:`.original`) and a run's train/test split (:mod:`.split`)."""

from __future__ import annotations

from vigor.demos.builtin import builtin_dataset
from vigor.demos.dataset import DemoDataset, load_dataset, save_dataset
from vigor.tasks.base import Task


def load_demos(spec: str, task: Task) -> DemoDataset:
    """``builtin`` -> the task's synthetic demonstrations; anything else is the path of a dataset file.

    A run computes the experts' descriptors from the trajectories in its own descriptor variant
    (:func:`vigor.demos.split.expert_descriptors`), so a file's stored descriptors, of whichever variant
    made them (the original data's are geometric), never stop a run of another variant: descriptors whose
    feature count is not ``task``'s are left out of the returned dataset.
    """
    if spec == "builtin":
        return builtin_dataset(task)
    dataset = load_dataset(spec, task, check_descriptor_features=False)
    if dataset.descriptors is not None and dataset.descriptors.shape[-1] != task.num_features:
        dataset.descriptors = None  # another variant's: nothing of this run could use them
    return dataset


__all__ = ["DemoDataset", "builtin_dataset", "load_dataset", "load_demos", "save_dataset"]
