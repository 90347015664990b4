"""Demonstrations: the dataset file (:mod:`.dataset`), built-in synthetic experts (:mod:`.builtin`) and
the import of the original VIGOR data (:mod:`.original`)."""

from __future__ import annotations

from vigor.demos.dataset import DemoDataset, load_dataset, save_dataset
from vigor.tasks.base import Task


def load_demos(spec: str, task: Task) -> DemoDataset:
    """``builtin`` -> the task's synthetic demonstrations; anything else is the path of a dataset file."""
    if spec == "builtin":
        from vigor.demos.builtin import builtin_dataset

        return builtin_dataset(task)
    return load_dataset(spec, task)


__all__ = ["DemoDataset", "load_dataset", "load_demos", "save_dataset"]
