"""Demonstrations: the dataset file (:mod:`.dataset`), the built-in synthetic datasets (:mod:`.builtin`),
the import of the original VIGOR data (:mod:`.original`) and a run's train/test split (:mod:`.split`)."""

from __future__ import annotations

from vigor.demos.builtin import builtin_dataset
from vigor.demos.dataset import DemoDataset, load_dataset, save_dataset
from vigor.tasks.base import Task


def load_demos(spec: str, task: Task) -> DemoDataset:
    """``builtin`` -> the task's synthetic demonstrations; anything else is the path of a dataset file."""
    if spec == "builtin":
        return builtin_dataset(task)
    return load_dataset(spec, task)


__all__ = ["DemoDataset", "builtin_dataset", "load_dataset", "load_demos", "save_dataset"]
