"""Learning methods: one file each, a :class:`~vigor.methods.driver.Method` subclass holding its config
sections, state and update; the shared driver (:mod:`.driver`) runs them all. A new method of this package
is a module here, its name in :data:`vigor.names.METHODS`, its sections in
:data:`vigor.settings.METHOD_SECTIONS` and one case in :func:`_import_method`. A method defined elsewhere
is added with :func:`register_method`, or from an installed package through the entry-point group
``vigor.methods`` (each entry point, named by its method's name, names the class), which makes it known
to the command line and to sweeps too; it declares its config sections on the class
(``docs/new-method.md``).

:data:`METHODS` imports a method's module when the method is first looked up: a module imports what its
method computes with (EM+D-REX's scikit-learn), which a run of another method, or ``vigor settings`` of
one, never needs.
"""

from __future__ import annotations

import inspect
from collections.abc import Iterator, Mapping
from importlib.metadata import EntryPoint

from vigor import names
from vigor.errors import UserError
from vigor.methods.driver import Method
from vigor.settings import (
    declare_method,
    forget_method,
    installed_methods,
    method_entry_point,
    method_sections,
)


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


def _installed_method(entry: EntryPoint) -> type[Method]:
    """The class an installed package's entry point names, checked, its sections declared."""
    cls = entry.load()
    if not (inspect.isclass(cls) and issubclass(cls, Method)):
        raise TypeError(f"entry point {entry.value}: expects a vigor.methods.Method subclass, got {cls!r}")
    if getattr(cls, "name", None) != entry.name:
        raise ValueError(
            f"entry point {entry.name} = {entry.value}: names the method {getattr(cls, 'name', None)!r}, "
            f"not {entry.name!r}"
        )
    method_sections(entry.name)  # declares its sections and defaults for config resolution
    return cls


class _Methods(Mapping[str, type[Method]]):
    """Method name -> its class: the built-in methods in the order of :data:`vigor.names.METHODS`, then the
    installed packages' (entry points) and the registered ones. A built-in or installed method's module is
    imported when its class is first looked up (names and membership need no import)."""

    def __init__(self) -> None:
        self._classes: dict[str, type[Method]] = {}
        self._registered: dict[str, type[Method]] = {}

    def __getitem__(self, name: str) -> type[Method]:
        if name in self._registered:
            return self._registered[name]
        if name not in self._classes:
            if name in names.METHODS:
                self._classes[name] = _import_method(name)
            elif (entry := method_entry_point(name)) is not None:
                self._classes[name] = _installed_method(entry)
            else:
                raise KeyError(name)
        return self._classes[name]

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and (
            name in names.METHODS or name in self._registered or method_entry_point(name) is not None
        )

    def _names(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys((*names.METHODS, *installed_methods(), *self._registered)))

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())


_REGISTRY = _Methods()
#: Method name (as used on the command line) -> its class.
METHODS: Mapping[str, type[Method]] = _REGISTRY


def register_method(cls: type[Method], replace: bool = False) -> None:
    """Make the method ``cls`` known by its ``name`` in this process: to :data:`METHODS`, to config
    resolution (its class attributes ``sections`` and ``defaults``) and so to :func:`vigor.runner.train`
    and :func:`vigor.testing.check_method`. The command line and a sweep's worker processes know a method
    of an installed package's ``vigor.methods`` entry point instead (``docs/new-method.md``).
    ``replace`` allows re-registering a name; a built-in method's name cannot be taken."""
    if not (inspect.isclass(cls) and issubclass(cls, Method)):
        raise TypeError(f"register_method expects a vigor.methods.Method subclass, got {cls!r}")
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise TypeError(f"{cls.__name__}: declares no name (a class attribute)")
    if name in names.METHODS:
        raise ValueError(f"{name!r} is a built-in method's name")
    if name in _REGISTRY._registered and not replace and _REGISTRY._registered[name] is not cls:
        raise ValueError(f"a method named {name!r} is already registered")
    declare_method(name, cls.sections, cls.defaults)
    _REGISTRY._registered[name] = cls


def unregister_method(name: str) -> None:
    """Forget the registered method ``name`` (tests of user methods clean up with it)."""
    if _REGISTRY._registered.pop(name, None) is not None:
        forget_method(name)


def method_class(name: str) -> type[Method]:
    """The method called ``name`` (``UserError`` naming the known methods when unknown)."""
    if name not in METHODS:
        raise UserError(f"--method {name!r}: choose from {sorted(METHODS)}")
    return METHODS[name]


__all__ = ["METHODS", "Method", "method_class", "register_method", "unregister_method"]
