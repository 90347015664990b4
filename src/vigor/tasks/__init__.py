"""The tasks: one package per task (``vigor/tasks/<name>/``), each declaring its pieces in a
:class:`~vigor.tasks.base.TaskSpec` called ``SPEC``; the registry :data:`TASKS` holds the specs by name.

A new task of this package is a new folder, its name in :data:`vigor.names.BUILTIN_TASKS` and one case in
:func:`_import_builtin`. A task defined elsewhere is added with :func:`register_task`, or from an
installed package through the entry-point group ``vigor.tasks`` (each entry point, named by its task's
name, names a ``TaskSpec``), which makes it known to the command line too. ``docs/new-task.md`` walks
through one.

A built-in or entry-point task's package is imported when its spec is first looked up: a package imports
what its task computes with (the Box Pusher's MuJoCo and scipy), which another task never needs.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from importlib.metadata import EntryPoint, entry_points

from vigor import names
from vigor.errors import UserError
from vigor.tasks.base import ExpertDemonstrations, PaperFigure, Task, TaskSpec


def _import_builtin(name: str) -> TaskSpec:
    """The spec of the built-in task called ``name`` (one of :data:`vigor.names.BUILTIN_TASKS`)."""
    if name == "planar-reacher":
        from vigor.tasks.planar_reacher import SPEC

        return SPEC
    if name == "panda-reacher":
        from vigor.tasks.panda_reacher import SPEC

        return SPEC
    if name == "box-pusher":
        from vigor.tasks.box_pusher import SPEC

        return SPEC
    raise KeyError(name)


class _Tasks(Mapping[str, TaskSpec]):
    """Task name -> spec: the built-in tasks, the entry points' and the registered ones, in that order; a
    built-in or entry-point spec is imported when first looked up (names and membership need no import)."""

    def __init__(self) -> None:
        self._specs: dict[str, TaskSpec | None] = {}  # None: not imported yet
        self._entry_points: dict[str, EntryPoint] = {}

    def __getitem__(self, name: str) -> TaskSpec:
        spec = self._specs[name]
        if spec is None:
            spec = self._specs[name] = self._import(name)
        return spec

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._specs))

    def __len__(self) -> int:
        return len(self._specs)

    def _import(self, name: str) -> TaskSpec:
        if name not in self._entry_points:
            return _import_builtin(name)
        entry = self._entry_points.pop(name)
        spec = entry.load()
        if not isinstance(spec, TaskSpec):
            raise TypeError(f"entry point {entry.value}: expects a TaskSpec, got {type(spec).__name__}")
        if spec.name != name:
            raise ValueError(
                f"entry point {name} = {entry.value}: names the task {spec.name!r}, not {name!r}"
            )
        return spec

    def _add_later(self, name: str, entry: EntryPoint | None = None) -> None:
        if name in self._specs:
            raise ValueError(f"a task named {name!r} is already registered")
        self._specs[name] = None
        if entry is not None:
            self._entry_points[name] = entry

    def _set(self, spec: TaskSpec) -> None:
        self._specs[spec.name] = spec
        self._entry_points.pop(spec.name, None)

    def _forget(self, name: str) -> None:
        self._specs.pop(name, None)
        self._entry_points.pop(name, None)


_REGISTRY = _Tasks()
#: Task name (as used on the command line) -> its spec.
TASKS: Mapping[str, TaskSpec] = _REGISTRY


def register_task(spec: TaskSpec, replace: bool = False) -> None:
    """Make ``spec`` known by its name (``replace`` allows re-registering a name)."""
    if not isinstance(spec, TaskSpec):
        raise TypeError(f"register_task expects a TaskSpec, got {type(spec).__name__}")
    if spec.name in TASKS and not replace and TASKS[spec.name] is not spec:
        raise ValueError(f"a task named {spec.name!r} is already registered")
    _REGISTRY._set(spec)


def unregister_task(name: str) -> None:
    """Forget the task ``name`` (tests of user tasks clean up with it)."""
    _REGISTRY._forget(name)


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


def __getattr__(name: str) -> tuple[TaskSpec, ...]:
    if name == "BUILTIN_SPECS":  # the paper's tasks (imports all three)
        return tuple(TASKS[task] for task in names.BUILTIN_TASKS)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


for _name in names.BUILTIN_TASKS:
    _REGISTRY._add_later(_name)
for _entry in entry_points(group=names.TASK_ENTRY_POINTS):
    _REGISTRY._add_later(_entry.name, _entry)

__all__ = [
    "BUILTIN_SPECS",
    "TASKS",
    "ExpertDemonstrations",
    "PaperFigure",
    "Task",
    "TaskSpec",
    "get_task",
    "register_task",
    "task_spec",
    "unregister_task",
]
