"""Learning methods: one file each, a :class:`~vigor.methods.driver.Method` subclass holding its config
sections, state and update; the shared driver (:mod:`.driver`) runs them all. A new method is a module
here plus one entry in :data:`METHODS`."""

from __future__ import annotations

from vigor.errors import UserError
from vigor.methods.bc_state import StateBC, StateMixtureBC
from vigor.methods.bc_trajectory import TrajectoryBC, TrajectoryMixtureBC
from vigor.methods.drex import Drex
from vigor.methods.driver import Method
from vigor.methods.gail import Gail
from vigor.methods.vigor import Vigor

#: Method name (as used on the command line) -> its class.
METHODS: dict[str, type[Method]] = {
    cls.name: cls for cls in (Vigor, Drex, TrajectoryBC, TrajectoryMixtureBC, StateBC, StateMixtureBC, Gail)
}


def method_class(name: str) -> type[Method]:
    """The method called ``name`` (``UserError`` naming the known methods when unknown)."""
    if name not in METHODS:
        raise UserError(f"--method {name!r}: choose from {sorted(METHODS)}")
    return METHODS[name]


__all__ = ["METHODS", "Method", "method_class"]
