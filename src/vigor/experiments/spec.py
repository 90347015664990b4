"""Sweep specs: a grid of runs (tasks x methods x seeds x named variants) read from YAML.

A spec file::

    name: figure6                      # names the sweep (default: the file's stem)
    out: sweeps/figure6                # output root, relative to the working directory (--out overrides)
    set: [evaluation.every=10]         # overrides of every run
    slurm: {partition: cpu, time_min: 240, mem_gb: 8, cpus_per_task: 1}   # defaults for --launcher slurm
    grids:                             # the runs are the union of the grids' products
      - tasks: [planar-reacher, panda-reacher]
        methods: [vigor, drex]
        seeds: [0, 1, 2, 3, 4]         # or {from: 0, to: 4}
        demos: builtin                 # or a dataset file (relative to the spec file), or {task: file}
        set: [iterations=101]          # overrides of this grid's runs
        variants:                      # name -> --set overrides (default: one variant "default", none)
          default: []
          raw: [data.demonstrations=raw]

The schema, checked before anything else happens (each problem one line naming the spec file and the
field): names (the sweep's, the tasks', methods' and variants') are 1-100 letters, digits, ``_``, ``.``
and ``-``, starting with a letter or digit (they become folder names); ``out`` and the dataset files are
non-empty paths; seeds are whole numbers from 0 to 2^32 - 1; ``set`` and the variants' values are lists of
``key=value`` strings; a ``demos`` mapping names tasks of its grid only. A spec of more than
:data:`MAX_RUNS` runs (the grids' products, counted before any run is made) is refused.

A run's directory is ``OUT/<task>/<method>/<variant>/seed<seed>``: its coordinates, so the same spec always
names the same directories. The runs that differ in their seed alone form a :class:`RunGroup`, whose config
resolves (:func:`vigor.settings.resolve_config`, which imports neither torch nor the methods and tasks of
this package) once: the seed is the last layer of a resolution and no check depends on it, so a run's
config is its group's with its seed. ``load_spec`` resolves every group, so a bad key or value fails before
anything starts, naming the spec file; a spec that is only read (``load_spec(..., resolve=False)``: ``vigor
sweep status``) checks its structure and names alone, and a group resolves when one of its runs' configs is
first asked for.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vigor import names
from vigor.config import parse_set, quote, read_yaml
from vigor.errors import UserError
from vigor.settings import method_names, resolve_config

if TYPE_CHECKING:
    from vigor.config import Config

#: The Slurm settings a spec or the command line may give (submitit's ``slurm_*`` parameters).
SLURM_KEYS = {
    "partition": str,
    "time_min": int,
    "mem_gb": int,
    "cpus_per_task": int,
    "array_parallelism": int,
}
#: The most runs a spec may hold (the sum of its grids' products). A sweep of more is a mistake more often
#: than a plan (a seed range with a typo: ``to: 40000``), and the runs are kept in memory while it is read.
MAX_RUNS = 100_000
#: The seeds a run may have (``Config.seed``).
MAX_SEED = 2**32 - 1
#: The keys of a spec and of one of its grids.
SPEC_KEYS = ("name", "description", "out", "set", "slurm", "grids")
GRID_KEYS = ("tasks", "methods", "seeds", "demos", "variants", "set")
#: A name (of a sweep, task, method or variant): it becomes a folder name, so no separators, no control
#: characters, no leading dot (matched in full: ``$`` would let a trailing newline through).
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}")
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


@dataclass(eq=False)
class RunGroup:
    """The runs of a spec that differ in their seed alone; their config resolves once, for all of them.

    Attributes:
        task, method, demos, overrides: what every run of the group shares.
        label: ``task/method/variant`` of its first run (errors name it).
        source: the spec file (errors name it; "" for a group made outside a spec).
        config_texts: texts of run directories' ``config.yaml`` (the seed line masked) that were checked to
            hold this group's config (:func:`vigor.experiments.sweep.same_config` fills it).
    """

    task: str
    method: str
    demos: str
    overrides: tuple[str, ...]
    label: str
    source: str = ""
    config_texts: set[bytes] = field(default_factory=set)

    def config(self, seed: int) -> Config:
        """The resolved config of the group's run of ``seed`` (the packaged config of its method, then
        its overrides)."""
        demos = {"demos": self.demos} if self.demos != "builtin" else None
        return resolve_config(self.task, self.method, overrides=list(self.overrides), seed=seed, data=demos)

    @cached_property
    def values(self) -> dict[str, Any]:
        """The resolved config as plain values (of seed 0), resolved once: the packaged files and the spec
        do not change while a sweep runs. Shared by the group's runs: never modify it. ``UserError`` naming
        the spec file and the group when it does not resolve."""
        try:
            return self.config(0).to_dict()
        except UserError as error:
            where = f"{self.source}: {self.label}" if self.source else self.label
            raise UserError(f"{where}: {error}") from None


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: its coordinates, its overrides and where it lives.

    Attributes:
        task, method, variant, seed: the coordinates.
        demos: ``builtin`` or a dataset file.
        overrides: the ``--set`` overrides (the spec's, then the variant's).
        directory: the run directory.
        group: the runs it shares its config with (None: it resolves its own).
    """

    task: str
    method: str
    variant: str
    seed: int
    demos: str
    overrides: tuple[str, ...]
    directory: Path
    group: RunGroup | None = field(default=None, compare=False, repr=False)

    @property
    def id(self) -> str:
        """``task/method/variant/seedN``, the run's name in tables and logs."""
        return f"{self.task}/{self.method}/{self.variant}/seed{self.seed}"

    def config(self) -> Config:
        """The run's resolved config (the packaged config of its method, then its overrides)."""
        group = self.group or RunGroup(self.task, self.method, self.demos, self.overrides, self.id)
        return group.config(self.seed)

    @cached_property
    def resolved_values(self) -> dict[str, Any]:
        """The resolved config as plain values (what a run directory's config is compared with): its
        group's, resolved once for all its seeds, with its seed."""
        if self.group is None:
            return self.config().to_dict()
        return {**self.group.values, "seed": self.seed}


@dataclass
class SweepSpec:
    """A parsed spec: its name, file, output root, runs and Slurm defaults."""

    name: str
    file: Path
    out: Path
    runs: list[SweepRun]
    slurm: dict[str, Any] = field(default_factory=dict)
    description: str = ""


@dataclass(frozen=True)
class Grid:
    """One checked grid of a spec (module docstring).

    Attributes:
        tasks, methods: names, in the spec's order.
        seeds: distinct seeds (a ``range`` for ``{from, to}``: never a list of its members).
        demos: task -> ``builtin`` or an absolute dataset path.
        overrides: the spec's and the grid's ``set``.
        variants: variant name -> its overrides.
    """

    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: Sequence[int]
    demos: dict[str, str]
    overrides: tuple[str, ...]
    variants: dict[str, tuple[str, ...]]

    @property
    def size(self) -> int:
        """How many runs the grid holds."""
        return len(self.tasks) * len(self.methods) * len(self.variants) * len(self.seeds)


def select_runs(spec: SweepSpec, patterns: Sequence[str] | None) -> SweepSpec:
    """``spec`` with only the runs whose id matches one of the shell-style ``patterns`` (``fnmatch``:
    ``box-pusher/vigor/*``, ``*/seed0``); the whole spec when there are none. A pattern that matches no
    run is an error naming the spec, so a typo never silently selects nothing."""
    if not patterns:
        return spec
    for pattern in patterns:
        if not any(fnmatch.fnmatchcase(run.id, pattern) for run in spec.runs):
            raise UserError(f"{spec.file}: --only {pattern!r} matches none of its {len(spec.runs)} runs")
    runs = [run for run in spec.runs if any(fnmatch.fnmatchcase(run.id, p) for p in patterns)]
    return dataclasses.replace(spec, runs=runs)


def shipped_specs() -> dict[str, Path]:
    """The specs shipped under ``vigor/experiments/sweeps/`` by name."""
    folder = resources.files("vigor.experiments") / "sweeps"
    return {
        Path(entry.name).stem: Path(str(entry)) for entry in folder.iterdir() if entry.name.endswith(".yaml")
    }


def spec_file(name_or_path: str | Path) -> Path:
    """A spec file from a path or the name of a shipped spec."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = shipped_specs()
    if str(name_or_path) in shipped:
        return shipped[str(name_or_path)]
    raise UserError(f"{name_or_path}: no such spec file, nor a shipped spec ({', '.join(sorted(shipped))})")


def load_spec(name_or_path: str | Path, out: Path | str | None = None, resolve: bool = True) -> SweepSpec:
    """The spec of a file or shipped name (module docstring); ``out`` replaces its output root. With
    ``resolve`` every run's config resolves now (one resolution per :class:`RunGroup`; a bad value is an
    error naming the file); without, the tasks and methods are checked by name only (the built-in and
    installed ones, :mod:`vigor.names`: a task registered at run time with
    :func:`vigor.tasks.register_task` is unknown to that check). ``UserError`` for anything outside the
    schema (module docstring), and for more than :data:`MAX_RUNS` runs before any run is made."""
    file = spec_file(name_or_path)
    values = read_yaml(file)
    where = str(file)
    _known_keys(values, SPEC_KEYS, where)
    name = _name(values.get("name", file.stem), f"{where}: name")
    description = values.get("description", "")
    if not isinstance(description, str):
        raise UserError(f"{where}: description: expected text, got {quote(description)}")
    spec_out = _path(values.get("out", f"sweeps/{name}"), f"{where}: out")  # checked even when replaced
    root = _expand_user(Path(out) if out is not None else Path(spec_out), f"{where}: out")
    common = _overrides(values.get("set", []), f"{where}: set")
    slurm = parse_slurm(values.get("slurm", {}) or {}, f"{where}: slurm")
    listed = values.get("grids")
    if not isinstance(listed, list) or not listed:
        raise UserError(f"{where}: grids: expected a non-empty list of grids")
    grids = [
        parse_grid(grid, f"{where}: grids[{number}]", file.parent, common, check_names=not resolve)
        for number, grid in enumerate(listed)
    ]
    total = sum(grid.size for grid in grids)
    if total > MAX_RUNS:
        raise UserError(
            f"{where}: {total} runs, more than the {MAX_RUNS} a sweep may hold; split it into several specs"
        )
    runs, groups = expand(grids, root, where)
    for group in groups if resolve else ():
        group.values  # noqa: B018 - resolves (and checks) the config of the group's runs once
    if resolve:
        _one_split_per_variant(runs, where)
    return SweepSpec(name, file, root, runs, slurm, description)


def _one_split_per_variant(runs: Sequence[SweepRun], where: str) -> None:
    """The methods of one variant of a task are compared on one train/test split per seed: their resolved
    ``data`` sections must agree (a variant that changes the data, an ablation of the number of
    demonstrations, does so for every method in it)."""
    seen: dict[tuple[str, str, str], tuple[SweepRun, dict[str, Any]]] = {}
    for run in runs:
        if run.group is None:
            continue
        data = run.group.values["data"]
        first, first_data = seen.setdefault((run.task, run.variant, run.demos), (run, data))
        differing = sorted(key for key in {*data, *first_data} if data.get(key) != first_data.get(key))
        if differing:
            raise UserError(
                f"{where}: {first.id} and {run.id} would train on different train/test splits "
                f"(data.{', data.'.join(differing)}); the methods of a variant share one split per seed"
            )


def expand(grids: Sequence[Grid], root: Path, source: str = "") -> tuple[list[SweepRun], list[RunGroup]]:
    """The runs of ``grids`` (of the spec file ``source``) under ``root`` (a run in two grids once, as the
    first defines it) and their groups. Nothing is resolved: a run is its coordinates and a reference to
    its group."""
    runs: dict[str, SweepRun] = {}
    groups: dict[tuple[str, str, str, tuple[str, ...]], RunGroup] = {}
    for grid in grids:
        for task in grid.tasks:
            for method in grid.methods:
                for variant, extra in grid.variants.items():
                    key = (task, method, grid.demos[task], (*grid.overrides, *extra))
                    group = groups.get(key)
                    if group is None:
                        group = groups[key] = RunGroup(
                            *key, label=f"{task}/{method}/{variant}", source=source
                        )
                    folder = root / task / method / variant  # one path per group, not per run
                    for seed in grid.seeds:
                        run = SweepRun(
                            task, method, variant, seed, key[2], key[3], folder / f"seed{seed}", group
                        )
                        runs.setdefault(run.id, run)
    return list(runs.values()), list(groups.values())


def parse_grid(grid: Any, where: str, base: Path, common: Sequence[str], check_names: bool = True) -> Grid:
    """One grid of a spec, checked (module docstring); dataset paths relative to ``base``. With
    ``check_names`` the tasks and methods must be known by name (without: resolving checks them)."""
    if not isinstance(grid, dict):
        raise UserError(f"{where}: expected a mapping with tasks, methods, seeds (demos, variants, set)")
    _known_keys(grid, GRID_KEYS, where)
    tasks = tuple(
        dict.fromkeys(_name(t, f"{where}: tasks") for t in _list(grid.get("tasks"), f"{where}: tasks"))
    )
    methods = tuple(
        dict.fromkeys(_name(m, f"{where}: methods") for m in _list(grid.get("methods"), f"{where}: methods"))
    )
    if check_names:  # resolving checks them against the registries, which hold the tasks themselves
        _known(tasks, _task_names(), f"{where}: tasks", "task")
        _known(methods, method_names(), f"{where}: methods", "method")
    overrides = (*common, *_overrides(grid.get("set", []), f"{where}: set"))
    variants = grid.get("variants", {"default": []})
    if not isinstance(variants, dict) or not variants:
        raise UserError(f"{where}: variants: expected a mapping of names to lists of key=value overrides")
    checked = {}
    for variant, values in variants.items():
        variant = _name(variant, f"{where}: variants")
        checked[variant] = tuple(_overrides(values, f"{where}: variants.{variant}"))
    seeds = _seeds(grid.get("seeds", [0]), f"{where}: seeds")
    return Grid(tasks, methods, seeds, _demos(grid.get("demos", "builtin"), tasks, base, f"{where}: demos"),
                overrides, checked)  # fmt: skip


def parse_slurm(values: Any, where: str) -> dict[str, Any]:
    """Checked Slurm settings (:data:`SLURM_KEYS`)."""
    if not isinstance(values, dict):
        raise UserError(f"{where}: must be a mapping of {', '.join(SLURM_KEYS)}")
    checked: dict[str, Any] = {}
    for key, value in values.items():
        kind = SLURM_KEYS.get(key) if isinstance(key, str) else None
        if kind is None:
            raise UserError(f"{where}: unknown key {quote(key)} ({', '.join(SLURM_KEYS)})")
        if value is None:
            continue
        if kind is int and (not isinstance(value, int) or isinstance(value, bool) or value < 1):
            raise UserError(f"{where}.{key}: expected a positive integer, got {quote(value)}")
        if kind is str and (not isinstance(value, str) or not value or _CONTROL.search(value)):
            raise UserError(f"{where}.{key}: expected a name, got {quote(value)}")
        checked[key] = value
    return checked


def _known_keys(values: dict[Any, Any], keys: Sequence[str], where: str) -> None:
    unknown = [key for key in values if key not in keys]
    if unknown:
        raise UserError(f"{where}: unknown key {quote(unknown[0])} ({', '.join(keys)})")


def _demos(demos: Any, tasks: Sequence[str], base: Path, where: str) -> dict[str, str]:
    """Each task's ``builtin`` or absolute dataset path, from one value or a mapping task -> value."""
    if isinstance(demos, dict):
        for task in demos:
            if task not in tasks:
                raise UserError(f"{where}: {quote(task)} is no task of this grid ({', '.join(tasks)})")
        given = {task: demos.get(task, "builtin") for task in tasks}
    else:
        given = dict.fromkeys(tasks, demos)
    checked = {}
    for task, value in given.items():
        place = f"{where}.{task}" if isinstance(demos, dict) else where
        if value == "builtin":
            checked[task] = value
            continue
        path = _expand_user(
            Path(_path(value, place, "'builtin', a dataset file or a mapping task -> either")), place
        )
        checked[task] = str(path if path.is_absolute() else (base / path).resolve())
    return checked


def _task_names() -> tuple[str, ...]:
    """The built-in tasks and the installed packages' (their entry points' names), none imported."""
    installed = (entry.name for entry in entry_points(group=names.TASK_ENTRY_POINTS))
    return tuple(dict.fromkeys((*names.BUILTIN_TASKS, *installed)))


def _known(given: Sequence[str], known: Sequence[str], where: str, kind: str) -> None:
    for name in given:
        if name not in known:
            raise UserError(f"{where}: unknown {kind} {name!r}; choose from {sorted(known)}")


def _seeds(value: Any, where: str) -> Sequence[int]:
    """Distinct seeds: a list (or one seed), or ``{from: A, to: B}`` as a ``range`` (however wide, it holds
    no list: the run count is checked before any run is made)."""
    if isinstance(value, dict):
        if set(value) != {"from", "to"}:
            raise UserError(
                f"{where}: expected a list of seeds or {{from: A, to: B}}, got keys {quote(list(value))}"
            )
        start, stop = _seed(value["from"], f"{where}.from"), _seed(value["to"], f"{where}.to")
        if stop < start:
            raise UserError(f"{where}: from {start} is above to {stop}")
        return range(start, stop + 1)
    return tuple(dict.fromkeys(_seed(seed, where) for seed in _list(value, where)))


def _seed(value: Any, where: str) -> int:
    # a float is refused even when whole (2.0): int() would truncate 1.5 silently
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= MAX_SEED:
        raise UserError(f"{where}: expected a whole number from 0 to {MAX_SEED}, got {quote(value)}")
    return value


def _overrides(value: Any, where: str) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise UserError(f"{where}: expected a list of key=value strings, got {quote(value)}")
    try:
        parse_set(value)
    except UserError as error:  # it names the assignment as an option: "--set 'x': expected key=value"
        raise UserError(f"{where}: {str(error).removeprefix('--set ')}") from None
    return list(value)


def _list(value: Any, where: str) -> list[Any]:
    if isinstance(value, (str, int)) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, list) or not value:
        raise UserError(f"{where}: expected a non-empty list, got {quote(value)}")
    return value


def _name(value: Any, where: str) -> str:
    if not isinstance(value, str) or not _NAME.fullmatch(value):
        raise UserError(
            f"{where}: expected a name of 1-100 letters, digits, '_', '.', '-' (starting with a letter or "
            f"digit), got {quote(value)}"
        )
    return value


def _path(value: Any, where: str, expected: str = "a folder path") -> str:
    """A path given in a spec: non-empty text without control characters (``~`` and ``null`` are YAML's
    None, a list is no path, and an empty path would be the working directory)."""
    if not isinstance(value, str) or not value.strip() or _CONTROL.search(value):
        raise UserError(f"{where}: expected {expected}, got {quote(value)}")
    return value


def _expand_user(path: Path, where: str) -> Path:
    try:
        return path.expanduser()
    except RuntimeError:  # ~name of no user
        raise UserError(f"{where}: {quote(str(path))}: no such user's home folder") from None
