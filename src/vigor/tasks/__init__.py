"""The tasks: one package per task (``vigor/tasks/<name>/``), each declaring its pieces in a
:class:`~vigor.tasks.base.TaskSpec` called ``SPEC``; the registry :data:`TASKS` is built from the specs.

A new task of this package is a new folder and one line in :data:`BUILTIN_SPECS`. A task defined
elsewhere is added with :func:`register_task`, or from an installed package through the entry-point group
``vigor.tasks`` (each entry point names a ``TaskSpec``), which makes it known to the command line too.
``docs/new-task.md`` walks through one.
"""

from __future__ import annotations

from importlib.metadata import entry_points

from vigor.errors import UserError
from vigor.tasks import box_pusher, panda_reacher, planar_reacher
from vigor.tasks.base import ExpertDemonstrations, Task, TaskSpec

#: The paper's tasks.
BUILTIN_SPECS: tuple[TaskSpec, ...] = (planar_reacher.SPEC, panda_reacher.SPEC, box_pusher.SPEC)

#: Task name (as used on the command line) -> its spec.
TASKS: dict[str, TaskSpec] = {}


def register_task(spec: TaskSpec, replace: bool = False) -> None:
    """Make ``spec`` known by its name (``replace`` allows re-registering a name)."""
    if not isinstance(spec, TaskSpec):
        raise TypeError(f"register_task expects a TaskSpec, got {type(spec).__name__}")
    if spec.name in TASKS and not replace and TASKS[spec.name] is not spec:
        raise ValueError(f"a task named {spec.name!r} is already registered")
    TASKS[spec.name] = spec


def unregister_task(name: str) -> None:
    """Forget the task ``name`` (tests of user tasks clean up with it)."""
    TASKS.pop(name, None)


def task_spec(name: str) -> TaskSpec:
    """The spec of the task called ``name`` (``UserError`` naming the known tasks when unknown)."""
    if name not in TASKS:
        raise UserError(f"unknown task {name!r}; choose from {sorted(TASKS)}")
    return TASKS[name]


def get_task(name: str, descriptor: str = "geometric") -> Task:
    """The task called ``name`` with the given descriptor variant (``UserError`` when either is unknown)."""
    spec = task_spec(name)
    try:
        return spec.make(descriptor)
    except ValueError as error:
        raise UserError(str(error)) from None


for _spec in BUILTIN_SPECS:
    register_task(_spec)
for _entry in entry_points(group="vigor.tasks"):
    register_task(_entry.load())

__all__ = [
    "BUILTIN_SPECS",
    "TASKS",
    "ExpertDemonstrations",
    "Task",
    "TaskSpec",
    "get_task",
    "register_task",
    "task_spec",
    "unregister_task",
]
