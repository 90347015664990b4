"""Learning methods: one file each, a :class:`~vigor.methods.driver.Method` subclass holding its config
sections, state and update; the shared driver (:mod:`.driver`) runs them all. A new method is a module
here, its name in :data:`vigor.names.METHODS` and one case in :func:`_import_method`.

:data:`METHODS` imports a method's module when the method is first looked up: a module imports what its
method computes with (EM+D-REX's scikit-learn), which a run of another method, or ``vigor settings`` of
one, never needs.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping

from vigor import names
from vigor.errors import UserError
from vigor.methods.driver import Method


def _import_method(name: str) -> type[Method]:
    """The class of the method called ``name`` (one of :data:`vigor.names.METHODS`), its module imported."""
    if name == "vigor":
        from vigor.methods.vigor import Vigor

        return Vigor
    if name == "drex":
        from vigor.methods.drex import Drex

        return Drex
    if name in ("bc-t", "bcgmm-t"):
        from vigor.methods.bc_trajectory import TrajectoryBC, TrajectoryMixtureBC

        return TrajectoryBC if name == "bc-t" else TrajectoryMixtureBC
    if name in ("bc-s", "bcgmm-s"):
        from vigor.methods.bc_state import StateBC, StateMixtureBC

        return StateBC if name == "bc-s" else StateMixtureBC
    if name == "gail":
        from vigor.methods.gail import Gail

        return Gail
    raise KeyError(name)


class _Methods(Mapping[str, type[Method]]):
    """Method name -> its class, in the order of :data:`vigor.names.METHODS`; a class's module is imported
    when the class is first looked up (names and membership need no import)."""

    def __init__(self) -> None:
        self._classes: dict[str, type[Method]] = {}

    def __getitem__(self, name: str) -> type[Method]:
        if name not in names.METHODS:
            raise KeyError(name)
        if name not in self._classes:
            self._classes[name] = _import_method(name)
        return self._classes[name]

    def __contains__(self, name: object) -> bool:
        return name in names.METHODS

    def __iter__(self) -> Iterator[str]:
        return iter(names.METHODS)

    def __len__(self) -> int:
        return len(names.METHODS)


#: Method name (as used on the command line) -> its class.
METHODS: Mapping[str, type[Method]] = _Methods()


def method_class(name: str) -> type[Method]:
    """The method called ``name`` (``UserError`` naming the known methods when unknown)."""
    if name not in METHODS:
        raise UserError(f"--method {name!r}: choose from {sorted(METHODS)}")
    return METHODS[name]


__all__ = ["METHODS", "Method", "method_class"]
