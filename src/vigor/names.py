"""The names of the built-in tasks and of the methods, known without importing them (which imports torch
and more).

The command line's help and the sweep specs that are only read (``vigor sweep status``) need the names
alone; the registries :data:`vigor.tasks.TASKS` and :data:`vigor.methods.METHODS` hold the tasks and
methods themselves, and a test checks that both agree with the names here.
"""

from __future__ import annotations

#: The paper's three tasks, whose settings its tables give (the tests of those tables iterate these): a
#: task added to this package or registered is no paper task.
PAPER_TASKS: tuple[str, ...] = ("planar-reacher", "panda-reacher", "box-pusher")
#: The built-in tasks, in the order of :data:`vigor.tasks.BUILTIN_SPECS`: the paper's and any task added
#: as a package of :mod:`vigor.tasks`.
BUILTIN_TASKS: tuple[str, ...] = PAPER_TASKS
#: The methods, in the order of :data:`vigor.methods.METHODS`.
METHODS: tuple[str, ...] = ("vigor", "drex", "bc-t", "bcgmm-t", "bc-s", "bcgmm-s", "gail")
#: The entry-point group of the tasks of installed packages; an entry point's name is its task's name.
TASK_ENTRY_POINTS = "vigor.tasks"
