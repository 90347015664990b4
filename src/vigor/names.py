"""The names of the built-in tasks and of the methods, known without importing them (which imports torch
and more), and how the figures write and colour each method (:class:`MethodFacts`).

The command line's help and the sweep specs that are only read (``vigor sweep status``) need the names
alone; the registries :data:`vigor.tasks.TASKS` and :data:`vigor.methods.METHODS` hold the tasks and
methods themselves, and a test checks that both agree with the names here.
"""

from __future__ import annotations

from dataclasses import dataclass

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
#: The entry-point group of the methods of installed packages: an entry point's name is its method's name,
#: its object the method's class (a :class:`vigor.methods.Method` subclass).
METHOD_ENTRY_POINTS = "vigor.methods"
#: The colour of a method without its own (and of the ablations in Figures 12-15).
GREY = "#8c8c8c"


@dataclass(frozen=True)
class MethodFacts:
    """How the figures show a method (``vigor reproduce``).

    Attributes:
        label: its name as the paper writes it (``EM+D-REX``), on the axes and in the titles.
        colour: its bars' colour (the paper's ablation figures: VIGOR blue, EM+D-REX orange, others grey).
        training: the config key of its training length, which a figure compares with the paper's
            (``iterations``; the behaviour cloning methods train ``bc.epochs``, GAIL
            ``gail.total_timesteps``).
    """

    label: str
    colour: str = GREY
    training: str = "iterations"


#: Method name -> its facts; a method without an entry is shown by its name, in grey (:func:`method_facts`).
METHOD_FACTS: dict[str, MethodFacts] = {
    "vigor": MethodFacts("VIGOR", "#1f77b4"),
    "drex": MethodFacts("EM+D-REX", "#ff7f0e"),
    "bc-t": MethodFacts("BC(T)", training="bc.epochs"),
    "bcgmm-t": MethodFacts("BC-GMM(T)", training="bc.epochs"),
    "bc-s": MethodFacts("BC(S)", training="bc.epochs"),
    "bcgmm-s": MethodFacts("BC-GMM(S)", training="bc.epochs"),
    "gail": MethodFacts("GAIL", training="gail.total_timesteps"),
}


def method_facts(method: str) -> MethodFacts:
    """The facts of ``method``: its entry of :data:`METHOD_FACTS`, else its name as the label in grey."""
    return METHOD_FACTS.get(method) or MethodFacts(method)
