"""Typed settings: dataclass sections with declared ranges and choices, read from YAML and ``--set``.

A run's :class:`Config` holds what every run has (task, method, seed, iterations, descriptor, ``data``,
``evaluation``) plus the *sections of its method*: VIGOR carries ``policy`` and ``discriminator``,
EM+D-REX also ``drex``, the trajectory BC methods ``bc``. Each section is a :class:`Section` dataclass,
defined in a module that imports no torch (``vigor.policy.config``, ``vigor.discriminator.config``, the
methods' own in ``vigor.settings``), so nothing here knows any method.

Every field is checked whenever a value is set, against its annotation:

* ``Annotated[int, Range(1, 64)]``: an integer within ``[1, 64]`` (``None`` leaves a side open);
* ``Annotated[float, Range(0, 1, low_open=True)]``: a finite float in ``(0, 1]``;
* ``Literal["cnn", "mlp", "lstm"]``: one of the choices;
* ``bool``, ``str``: that type.

Non-finite floats are never valid. A section (a :class:`Section` dataclass) checks each field when it is
built and whenever the field is set, whichever path sets it (``--set``, ``--config``, a run's
``config.yaml``, a library call). A section may add checks between its fields in a ``check(where)``
method. Every failure is a :class:`~vigor.errors.UserError` naming the source and the key, so the CLI
prints one line before any work starts.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import yaml

from vigor.errors import UserError

if TYPE_CHECKING:  # the sections' types, for annotations only (they import this module)
    from vigor.discriminator.config import DiscriminatorConfig
    from vigor.policy.config import PolicyConfig
    from vigor.settings import DrexConfig, EnvConfig, GailConfig, StateBCConfig, TrajectoryBCConfig

#: Largest config file read (bytes) and longest value quoted in an error message (characters).
MAX_CONFIG_BYTES = 1_000_000
MAX_QUOTED = 60
#: The longest scalar a YAML config may hold (a path is at most 4096 bytes on Linux).
MAX_YAML_SCALAR = 4096


@dataclass(frozen=True)
class Range:
    """The valid interval of a numeric setting (``None``: unbounded on that side)."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False  #: exclude ``low`` itself

    def __contains__(self, value: float) -> bool:
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            return False
        return self.high is None or value <= self.high

    def describe(self) -> str:
        low = "-inf" if self.low is None else _number(self.low)
        high = "inf" if self.high is None else _number(self.high)
        opening = "(" if self.low_open or self.low is None else "["
        closing = "]" if self.high is not None else ")"
        return f"{opening}{low}, {high}{closing}"


def _number(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else f"{value:g}"


def quote(value: Any) -> str:
    """``repr(value)``, cut to :data:`MAX_QUOTED` characters (a message never prints a huge value)."""
    text = repr(value)
    return text if len(text) <= MAX_QUOTED else text[: MAX_QUOTED - 3] + "..."


# ------------------------------------------------------------------------------------------ core sections
@functools.cache
def _field_hints(cls: type) -> dict[str, Any]:
    return {f.name: typing.get_type_hints(cls, include_extras=True)[f.name] for f in dataclasses.fields(cls)}


class Section:
    """The base of every config section (a dataclass): each field is checked against its annotation
    (module docstring) when the section is built and whenever it is set, so no path can give a method an
    out-of-range or mistyped setting (``PolicyConfig(num_components=0)`` is a ``UserError``)."""

    def __setattr__(self, name: str, value: Any) -> None:
        hints = _field_hints(type(self))
        if name in hints:
            value = _check_value(value, hints[name], name, type(self).__name__)
        object.__setattr__(self, name, value)


Positive = Annotated[int, Range(1)]
Count = Annotated[int, Range(0)]


@dataclass
class DataConfig(Section):
    """Which demonstrations and contexts a run uses."""

    demos: str = "builtin"  #: ``builtin`` (synthetic expert) or the path of a dataset ``.npz``
    num_train_contexts: Annotated[int, Range(1, 10_000)] = 6
    num_test_contexts: Annotated[int, Range(1, 10_000)] = 6
    demos_per_context: Annotated[int, Range(1, 10_000)] = 5
    #: ``promp``: expert descriptors from the ProMP fits (``weights``); ``raw``: from the demonstrated
    #: ``trajectories`` themselves (the paper's "Raw" ablation).
    demonstrations: Literal["promp", "raw"] = "promp"


@dataclass
class EvaluationConfig(Section):
    samples_per_component: Annotated[int, Range(1, 100_000)] = 100
    #: evaluate the policies every this many iterations (and always after the last)
    every: Annotated[int, Range(1)] = 1


@dataclass
class TrainingConfig(Section):
    """When a run stops: after ``iterations`` (``fixed``, the packaged default), or once the train
    contexts' metrics have stopped improving (``converged``; the paper trains "until convergence").

    ``converged`` reads only train-context metrics of the evaluated iterations (``train/success_rate``,
    ``train/distinct_solutions``, each larger-is-better): the run stops after iteration ``i`` when neither
    reached a new best by more than ``tolerance`` in the last ``window`` iterations, and ``i + 1 >=
    min_iterations``; ``iterations`` stays the maximum (:mod:`vigor.methods.stopping`).
    """

    stop: Literal["fixed", "converged"] = "fixed"
    window: Annotated[int, Range(1, 1_000_000)] = 40
    min_iterations: Annotated[int, Range(1, 1_000_000)] = 60
    tolerance: Annotated[float, Range(0.0, 1e6)] = 0.0


@dataclass
class Config(Section):
    """A whole run: the settings every run has and, in ``sections``, those of its method.

    A method's sections read as typed attributes: ``config.policy``, ``config.discriminator``, ``config.drex``
    (an ``AttributeError`` for a section the method does not have).
    """

    task: str = "planar-reacher"
    method: str = "vigor"
    seed: Annotated[int, Range(0, 2**32 - 1)] = 0
    iterations: Annotated[int, Range(1, 1_000_000)] = 301
    descriptor: str = "geometric"
    data: DataConfig = field(default_factory=DataConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    #: the method's sections by name (``policy``, ``discriminator``, ...), each a dataclass
    sections: dict[str, Any] = field(default_factory=dict)

    def section(self, name: str) -> Any:
        """The method's section ``name``; ``AttributeError`` when the method has none of that name."""
        sections = self.__dict__.get("sections", {})
        if name in sections:
            return sections[name]
        raise AttributeError(
            f"{type(self).__name__} of method {self.__dict__.get('method')!r} has no {name!r}"
        )

    # the methods' sections, typed (vigor.settings.METHOD_SECTIONS says which method has which)
    @property
    def policy(self) -> PolicyConfig:
        return self.section("policy")

    @property
    def discriminator(self) -> DiscriminatorConfig:
        return self.section("discriminator")

    @property
    def drex(self) -> DrexConfig:
        return self.section("drex")

    @property
    def bc(self) -> TrajectoryBCConfig | StateBCConfig:
        return self.section("bc")

    @property
    def env(self) -> EnvConfig:
        return self.section("env")

    @property
    def gail(self) -> GailConfig:
        return self.section("gail")

    def to_dict(self) -> dict[str, Any]:
        """The config as plain values, the method's sections at the top level (``config.yaml``)."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "sections"}
        values = {k: dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v for k, v in values.items()}
        return {**values, **{name: dataclasses.asdict(section) for name, section in self.sections.items()}}


# ------------------------------------------------------------------------------------------ checking
def _check_value(value: Any, annotation: Any, key: str, source: str) -> Any:
    """``value`` checked against ``annotation`` (module docstring); ints are accepted for floats."""
    bounds = None
    if typing.get_origin(annotation) is Annotated:
        annotation, *extras = typing.get_args(annotation)
        bounds = next((extra for extra in extras if isinstance(extra, Range)), None)
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(annotation)
        if value is None and type(None) in options:
            return None
        annotation = next(t for t in options if t is not type(None))
        origin = typing.get_origin(annotation)
    if origin is Literal:
        choices = typing.get_args(annotation)
        if not isinstance(value, str) or value not in choices:
            raise UserError(f"{source}: {key}={quote(value)}: choose from {list(choices)}")
        return value
    if annotation is float and isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            pass
    if annotation is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if isinstance(annotation, type) and (
        not isinstance(value, annotation) or (annotation in (int, float) and isinstance(value, bool))
    ):
        raise UserError(f"{source}: {key} must be {annotation.__name__}, got {quote(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise UserError(f"{source}: {key}={quote(value)}: must be a finite number")
    if bounds is not None and value not in bounds:
        raise UserError(f"{source}: {key}={quote(value)}: must be in {bounds.describe()}")
    return value


def apply_overrides(section: Any, values: dict[str, Any], source: str, prefix: str = "") -> None:
    """Set fields of a config dataclass from a (nested) mapping, checking each; unknown keys are errors.

    For a :class:`Config`, the method's sections are reached by their names like any other field.
    """
    hints = typing.get_type_hints(type(section), include_extras=True)
    sections = section.sections if isinstance(section, Config) else {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if not isinstance(key, str) or key == "sections" or (key not in hints and key not in sections):
            known = ", ".join(sorted((set(hints) | set(sections)) - {"sections"}))
            where = f"the keys of {prefix[:-1]}" if prefix else "the keys"
            raise UserError(f"{source}: unknown config key {quote(name)} ({where}: {known})")
        current = sections[key] if key in sections else getattr(section, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise UserError(f"{source}: {name} must be a mapping, got {quote(value)}")
            apply_overrides(current, value, source, prefix=f"{name}.")
        else:
            setattr(section, key, _check_value(value, hints[key], name, source))


def check_sections(config: Config, source: str) -> None:
    """Run every section's own ``check(where)`` (constraints between fields)."""
    common = (("data", config.data), ("evaluation", config.evaluation), ("training", config.training))
    for name, section in (*common, *config.sections.items()):
        check = getattr(section, "check", None)
        if check is not None:
            check(f"{source}: {name}")


def settings_table(config: Config) -> list[tuple[str, str, str, str]]:
    """``(key, type, valid values, value)`` of every setting of ``config`` (``vigor settings``, the fuzz
    tests)."""
    rows: list[tuple[str, str, str, str]] = []

    def walk(section: Any, prefix: str) -> None:
        hints = typing.get_type_hints(type(section), include_extras=True)
        for f in dataclasses.fields(section):
            if f.name == "sections":
                continue
            value = getattr(section, f.name)
            if dataclasses.is_dataclass(value):
                walk(value, f"{prefix}{f.name}.")
                continue
            annotation, bounds = hints[f.name], None
            if typing.get_origin(annotation) is Annotated:
                annotation, *extras = typing.get_args(annotation)
                bounds = next((e for e in extras if isinstance(e, Range)), None)
            if typing.get_origin(annotation) is Literal:
                rows.append((prefix + f.name, "choice", ", ".join(typing.get_args(annotation)), str(value)))
            else:
                kind = getattr(annotation, "__name__", str(annotation))
                rows.append((prefix + f.name, kind, bounds.describe() if bounds else "any", str(value)))

    walk(config, "")
    for name, section in config.sections.items():
        walk(section, f"{name}.")
    return rows


# ------------------------------------------------------------------------------------------ reading
def parse_set(assignments: list[str]) -> dict[str, Any]:
    """Turn ``["a.b=1", "c=x"]`` into ``{"a": {"b": 1}, "c": "x"}`` (values parsed as YAML scalars)."""
    nested: dict[str, Any] = {}
    for assignment in assignments:
        if "=" not in assignment:
            raise UserError(f"--set {quote(assignment)}: expected key=value")
        key, raw = assignment.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise UserError(f"--set {quote(assignment)}: empty key")
        value = _safe_yaml(raw, f"--set {quote(assignment)}") if raw != "" else ""
        if isinstance(value, (dict, list)):
            raise UserError(
                f"--set {quote(assignment)}: expected a single value, not a {type(value).__name__}"
            )
        node = nested
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise UserError(f"--set {quote(assignment)}: {part} is also set to a value")
            node = child
        if isinstance(node.get(parts[-1]), dict):
            raise UserError(f"--set {quote(assignment)}: {key} is a section, not a value")
        node[parts[-1]] = value
    return nested


class _BoundedLoader(yaml.SafeLoader):
    """A safe loader that refuses aliases (a config never needs them, and nested aliases expand
    exponentially: the "billion laughs"), a key twice in one mapping (YAML would keep the last silently)
    and scalars longer than :data:`MAX_YAML_SCALAR` characters."""

    def compose_node(self, parent, index):  # noqa: ANN001 - PyYAML's signature
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(None, None, "aliases (*name) are not allowed", event.start_mark)
        return super().compose_node(parent, index)

    def construct_scalar(self, node):  # noqa: ANN001, ANN201 - PyYAML's signature
        if isinstance(node.value, str) and len(node.value) > MAX_YAML_SCALAR:
            raise yaml.constructor.ConstructorError(
                None, None, f"a value longer than {MAX_YAML_SCALAR} characters", node.start_mark
            )
        return super().construct_scalar(node)

    def construct_mapping(self, node, deep=False):  # noqa: ANN001, ANN201 - PyYAML's signature
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if isinstance(key, (str, int, float, bool)) or key is None:
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"the key {str(key)[:MAX_QUOTED]!r} appears twice", key_node.start_mark
                    )
                seen.add(key)
        return super().construct_mapping(node, deep)


def _safe_yaml(text: str, where: str) -> Any:
    try:
        return yaml.load(text, Loader=_BoundedLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as error:
        first = str(error).splitlines()[0] if str(error) else error.__class__.__name__
        raise UserError(f"{where}: not valid YAML ({first[: MAX_QUOTED * 2]})") from None
    except (RecursionError, ValueError, TypeError) as error:
        raise UserError(f"{where}: not valid YAML ({error.__class__.__name__})") from None


def read_yaml(path: Path) -> dict[str, Any]:
    """A YAML mapping from ``path``: at most :data:`MAX_CONFIG_BYTES`, UTF-8, no aliases."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: config file not found")
    try:
        with path.open("rb") as handle:
            raw = handle.read(MAX_CONFIG_BYTES + 1)
    except OSError as error:
        raise UserError(f"{path}: cannot read ({error.strerror})") from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise UserError(f"{path}: larger than {MAX_CONFIG_BYTES} bytes, not a config file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as error:
        raise UserError(f"{path}: not UTF-8 text (byte {error.start})") from None
    values = _safe_yaml(text, str(path))
    if values is None:
        return {}
    if not isinstance(values, dict):
        raise UserError(f"{path}: a config file must hold a mapping")
    return values


def build_config(
    task: str,
    method: str,
    sections: dict[str, type],
    layers: list[tuple[dict[str, Any], str]],
) -> Config:
    """A config of ``task`` x ``method`` with fresh ``sections``, then each ``(values, source)`` layer
    applied in order (later wins); ``task`` and ``method`` themselves cannot be overridden."""
    config = Config(task=task, method=method, sections={name: cls() for name, cls in sections.items()})
    for values, source in layers:
        for key in ("task", "method"):
            if key in values and values[key] != getattr(config, key):
                raise UserError(
                    f"{source}: {key}={quote(values[key])} cannot change the run's {key} "
                    f"({getattr(config, key)}); "
                    f"use {'the TASK argument' if key == 'task' else '--method'}"
                )
        apply_overrides(config, {k: v for k, v in values.items() if k not in ("task", "method")}, source)
    return config
