"""Tasks behind one protocol (:class:`vigor.tasks.base.Task`). A new task is a module here plus one line in
``TASKS``."""

from __future__ import annotations

from collections.abc import Callable

from vigor.errors import UserError
from vigor.tasks.base import ExpertDemonstrations, Task
from vigor.tasks.planar_reacher import PlanarReacher


def _panda_reacher(descriptor: str = "geometric") -> Task:
    from vigor.tasks.panda_reacher import PandaReacher

    return PandaReacher(descriptor=descriptor)


def _box_pusher(descriptor: str = "geometric") -> Task:
    from vigor.tasks.box_pusher.task import BoxPusher

    return BoxPusher(descriptor=descriptor)


#: Task name (as used on the command line) -> constructor taking the descriptor variant.
TASKS: dict[str, Callable[..., Task]] = {
    "planar-reacher": PlanarReacher,
    "panda-reacher": _panda_reacher,
    "box-pusher": _box_pusher,
}


def get_task(name: str, descriptor: str = "geometric") -> Task:
    """The task called ``name`` with the given descriptor variant (``UserError`` when unknown)."""
    if name not in TASKS:
        raise UserError(f"unknown task {name!r}; choose from {sorted(TASKS)}")
    try:
        return TASKS[name](descriptor=descriptor)
    except ValueError as error:
        raise UserError(str(error)) from None


__all__ = ["TASKS", "ExpertDemonstrations", "Task", "get_task"]
