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

A run's directory is ``OUT/<task>/<method>/<variant>/seed<seed>``: its coordinates, so the same spec always
names the same directories. Every run's config resolves (:func:`vigor.runner.resolve_config`) when the spec
loads, so a bad key or value fails before anything starts, naming the spec file. A spec that is only read
(``load_spec(..., resolve=False)``: ``vigor sweep status``) checks its structure and names alone, and a
run's config resolves when it is first asked for: resolving imports the methods and tasks (torch and
more), which the runs' states mostly do not need.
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
from vigor.config import parse_set, read_yaml
from vigor.errors import UserError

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
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: its coordinates, its overrides and where it lives.

    Attributes:
        task, method, variant, seed: the coordinates.
        demos: ``builtin`` or a dataset file.
        overrides: the ``--set`` overrides (the spec's, then the variant's).
        directory: the run directory.
    """

    task: str
    method: str
    variant: str
    seed: int
    demos: str
    overrides: tuple[str, ...]
    directory: Path

    @property
    def id(self) -> str:
        """``task/method/variant/seedN``, the run's name in tables and logs."""
        return f"{self.task}/{self.method}/{self.variant}/seed{self.seed}"

    def config(self) -> Config:
        """The run's resolved config (the packaged config of its method, then its overrides)."""
        from vigor.runner import resolve_config  # the methods and tasks: only when a config is needed

        demos = {"demos": self.demos} if self.demos != "builtin" else None
        return resolve_config(
            self.task, self.method, overrides=list(self.overrides), seed=self.seed, data=demos
        )

    @cached_property
    def resolved_values(self) -> dict[str, Any]:
        """The resolved config as plain values, resolved once (what a run directory's config is compared
        with; the spec's and the packaged files do not change while a sweep runs)."""
        return self.config().to_dict()


@dataclass
class SweepSpec:
    """A parsed spec: its name, file, output root, runs and Slurm defaults."""

    name: str
    file: Path
    out: Path
    runs: list[SweepRun]
    slurm: dict[str, Any] = field(default_factory=dict)
    description: str = ""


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
    ``resolve`` every run's config resolves now (a bad value is an error naming the file); without, the
    tasks and methods are checked by name only (the built-in and installed ones, :mod:`vigor.names`: a task
    registered at run time with :func:`vigor.tasks.register_task` is unknown to that check)."""
    file = spec_file(name_or_path)
    values = read_yaml(file)
    where = str(file)
    unknown = set(values) - {"name", "description", "out", "set", "slurm", "grids"}
    if unknown:
        raise UserError(
            f"{where}: unknown key {sorted(unknown)[0]!r} (name, description, out, set, slurm, grids)"
        )
    name = _text(values.get("name", file.stem), f"{where}: name")
    root = Path(out if out is not None else str(values.get("out", f"sweeps/{name}"))).expanduser()
    common = _overrides(values.get("set", []), f"{where}: set")
    grids = values.get("grids")
    if not isinstance(grids, list) or not grids:
        raise UserError(f"{where}: grids must be a non-empty list of grids")
    runs: dict[Path, SweepRun] = {}
    for number, grid in enumerate(grids):
        for run in _grid_runs(grid, f"{where}: grids[{number}]", file.parent, root, common, resolve):
            runs.setdefault(run.directory, run)  # a run in two grids runs once
    for run in runs.values() if resolve else ():
        try:
            run.resolved_values  # noqa: B018 - resolves (and checks) every run's config once
        except UserError as error:
            raise UserError(f"{where}: {run.id}: {error}") from None
    slurm = parse_slurm(values.get("slurm", {}) or {}, f"{where}: slurm")
    return SweepSpec(name, file, root, list(runs.values()), slurm, str(values.get("description", "")))


def parse_slurm(values: Any, where: str) -> dict[str, Any]:
    """Checked Slurm settings (:data:`SLURM_KEYS`)."""
    if not isinstance(values, dict):
        raise UserError(f"{where}: must be a mapping of {', '.join(SLURM_KEYS)}")
    checked: dict[str, Any] = {}
    for key, value in values.items():
        kind = SLURM_KEYS.get(key)
        if kind is None:
            raise UserError(f"{where}: unknown key {key!r} ({', '.join(SLURM_KEYS)})")
        if value is None:
            continue
        if kind is int and (not isinstance(value, int) or isinstance(value, bool) or value < 1):
            raise UserError(f"{where}.{key}: expected a positive integer, got {value!r}")
        checked[key] = kind(value)
    return checked


def _grid_runs(
    grid: Any, where: str, base: Path, root: Path, common: list[str], resolve: bool
) -> list[SweepRun]:
    if not isinstance(grid, dict):
        raise UserError(f"{where}: must be a mapping with tasks, methods, seeds (demos, variants)")
    unknown = set(grid) - {"tasks", "methods", "seeds", "demos", "variants", "set"}
    if unknown:
        raise UserError(
            f"{where}: unknown key {sorted(unknown)[0]!r} (tasks, methods, seeds, demos, variants, set)"
        )
    common = [*common, *_overrides(grid.get("set", []), f"{where}: set")]
    tasks = [_text(t, f"{where}: tasks") for t in _list(grid.get("tasks"), f"{where}: tasks")]
    methods = [_text(m, f"{where}: methods") for m in _list(grid.get("methods"), f"{where}: methods")]
    if not resolve:  # resolving checks them against the registries, which hold the tasks themselves
        _known(tasks, _task_names(), f"{where}: tasks", "task")
        _known(methods, names.METHODS, f"{where}: methods", "method")
    seeds = _seeds(grid.get("seeds", [0]), f"{where}: seeds")
    variants = grid.get("variants", {"default": []})
    if not isinstance(variants, dict) or not variants:
        raise UserError(f"{where}: variants must map names to lists of key=value overrides")
    demos = grid.get("demos", "builtin")
    runs = []
    for task in tasks:
        task_demos = _demos(demos, task, base, f"{where}: demos")
        for method in methods:
            for variant, overrides in variants.items():
                variant = _text(variant, f"{where}: variants")
                extra = _overrides(overrides, f"{where}: variants.{variant}")
                for seed in seeds:
                    directory = root / task / method / variant / f"seed{seed}"
                    runs.append(
                        SweepRun(task, method, variant, seed, task_demos, (*common, *extra), directory)
                    )
    return runs


def _demos(demos: Any, task: str, base: Path, where: str) -> str:
    if isinstance(demos, dict):
        demos = demos.get(task, "builtin")
    if not isinstance(demos, str) or not demos:
        raise UserError(f"{where}: expected 'builtin', a dataset file or a mapping task -> either")
    if demos == "builtin":
        return demos
    path = Path(demos).expanduser()
    return str(path if path.is_absolute() else (base / path).resolve())


def _task_names() -> tuple[str, ...]:
    """The built-in tasks and the installed packages' (their entry points' names), none imported."""
    installed = (entry.name for entry in entry_points(group=names.TASK_ENTRY_POINTS))
    return tuple(dict.fromkeys((*names.BUILTIN_TASKS, *installed)))


def _known(given: list[str], known: Sequence[str], where: str, kind: str) -> None:
    for name in given:
        if name not in known:
            raise UserError(f"{where}: unknown {kind} {name!r}; choose from {sorted(known)}")


def _seeds(value: Any, where: str) -> list[int]:
    if isinstance(value, dict) and set(value) == {"from", "to"}:
        value = list(range(int(value["from"]), int(value["to"]) + 1))
    seeds = _list(value, where)
    if not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        raise UserError(f"{where}: expected non-negative integers or {{from: A, to: B}}")
    return list(dict.fromkeys(seeds))


def _overrides(value: Any, where: str) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise UserError(f"{where}: expected a list of key=value strings")
    parse_set(value)  # one line naming the bad assignment
    return list(value)


def _list(value: Any, where: str) -> list[Any]:
    if isinstance(value, (str, int)) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, list) or not value:
        raise UserError(f"{where}: expected a non-empty list")
    return value


def _text(value: Any, where: str) -> str:
    if not isinstance(value, str) or not _NAME.match(value):
        raise UserError(f"{where}: expected a name of letters, digits, '_', '.', '-', got {value!r}")
    return value
