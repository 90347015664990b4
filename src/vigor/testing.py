"""Conformance checks for a task or a method of one's own, in the spirit of gymnasium's ``check_env`` and
scikit-learn's ``check_estimator``: run them before a long experiment.

    from vigor.testing import check_task, check_method
    check_task(SPEC)             # a TaskSpec, registered or not
    check_method(MyMethod)       # a Method subclass, on the Planar Reacher by default

Each check runs the real pieces (the task's rollouts and figures, the dataset file, the driver, the
checkpoint loader) on small settings and raises :class:`ConformanceError` with one line saying what is
wrong and where; it returns the names of the checks that passed. The suite runs both on every registered
task and every method (``tests/test_conformance.py``). An exception raised inside the task's or the
method's own code is not caught: its traceback points at the bug.

Shapes: ``N`` samples, ``T`` steps, ``dof`` degrees of freedom, ``F`` descriptor features, ``c`` context
dimensions, ``P`` end-effector coordinates, ``C`` contexts (train first), ``K`` components, ``D`` ProMP
parameters.
"""

from __future__ import annotations

import copy
import inspect
import io
import json
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vigor.config import Config, build_config, parse_set
from vigor.demos import builtin_dataset, load_demos
from vigor.demos.dataset import DemoDataset, save_dataset
from vigor.evaluation import split_summary
from vigor.methods import METHODS
from vigor.methods.driver import Method, evaluate_checkpoint, method_entries, state_mismatch
from vigor.methods.driver import train as run_method
from vigor.policy.gmm import GaussianMixtures
from vigor.runner import prepare
from vigor.runs import RunDirectory
from vigor.settings import BUILTIN_TASK_FACTS, METHOD_SECTIONS, TaskFacts, check_config, packaged_layers
from vigor.tasks import TASKS, register_task, unregister_task
from vigor.tasks.base import Task, TaskSpec


class ConformanceError(AssertionError):
    """A task or a method breaks the contract its check names (one line)."""


def _require(condition: bool, what: str) -> None:
    if not condition:
        raise ConformanceError(what)


#: Settings that make a VIGOR run of any task take seconds (the task's data layout stays; the samples per
#: component are the fewest the quadratic surrogate of the task's ProMP takes).
QUICK_VIGOR = (
    "policy.num_components=2", "evaluation.samples_per_component=8",
    "discriminator.num_discriminators=2", "discriminator.channels=8", "discriminator.max_epochs=3",
)  # fmt: skip


# ------------------------------------------------------------------------------------------ tasks
def check_task(
    spec: TaskSpec, overrides: Sequence[str] = QUICK_VIGOR, workdir: str | Path | None = None
) -> tuple[str, ...]:
    """Check that ``spec`` is a task every method can run on.

    It checks the declarations (every descriptor variant makes a :class:`~vigor.tasks.base.Task` of the
    spec's name), the contexts (``[n, c]``, finite, within bounds, the same for the same seed), the
    rollouts in float64 and float32 (trajectories ``[N, T, dof]``, descriptors ``[N, T, F]`` finite, of
    ``num_features`` and of the input's precision, ``rollout`` equal to ``descriptors(trajectories)``,
    end-effector paths ``[N, T, P]``), the metrics (``[N]`` each, ``success_rate`` 0 or 1, every name in
    ``higher_is_better`` and ``headline_metrics`` present), the built-in dataset (its layout, every
    demonstration a success by the task's own metric, as raw trajectory and as ProMP fit; the ``.npz``
    file round trip; a train/test split of disjoint contexts) and a 2-iteration VIGOR run with
    ``overrides`` (``--set`` assignments) that writes the task's figures and resumes bit-identically
    after its first iteration.

    A spec that is not registered (:func:`vigor.tasks.register_task` or an entry point) is registered for
    the check's duration. ``workdir`` keeps the run directories (a temporary folder by default).
    """
    _require(isinstance(spec, TaskSpec), f"check_task expects a TaskSpec, got {type(spec).__name__}")
    tasks = _check_declarations(spec)
    for task in tasks:
        contexts = _check_contexts(task)
        _check_rollouts(task, contexts)
    task = tasks[0]
    with _registered(spec), _workdir(workdir) as root:
        dataset = _check_dataset(spec, task, root)
        D = task.promp.num_params
        fewest = [f"policy.samples_per_component={D * (D + 3) // 2 + 2}"]
        config = _config(spec.name, "vigor", METHOD_SECTIONS["vigor"], [*fewest, *overrides], iterations=2)
        _check_split(config, prepare(config)[1], dataset)
        summary = _run(config, METHODS["vigor"], RunDirectory(root / "full"))
        _check_figures(spec, root / "full")
        _check_stop_and_resume(config, root, METHODS["vigor"], summary)
    return (
        "declarations", "contexts", "rollouts", "metrics", "expert", "dataset file", "split", "resume",
        "figures",
    )  # fmt: skip


def _check_declarations(spec: TaskSpec) -> list[Task]:
    name = spec.name
    _require(isinstance(name, str) and name.strip() == name and name != "", f"task name {name!r}: no name")
    _require(
        "/" not in name and " " not in name, f"{name}: a task name holds no '/' or space (run paths use it)"
    )
    first = spec.make(getattr(spec.make, "descriptor_variants", ("geometric",))[0])
    _require(isinstance(first, Task), f"{name}: make(descriptor) returns a {type(first).__name__}, no Task")
    variants = first.descriptor_variants
    _require(
        isinstance(variants, tuple) and len(variants) > 0 and all(isinstance(v, str) for v in variants),
        f"{name}: descriptor_variants {variants!r} is no non-empty tuple of names",
    )
    tasks = [first if first.descriptor == variants[0] else spec.make(variants[0])]
    tasks += [spec.make(variant) for variant in variants[1:]]
    for task, variant in zip(tasks, variants, strict=True):
        _require(task.name == name, f"{name}: make({variant!r}) makes a task named {task.name!r}")
        _require(task.descriptor == variant, f"{name}: make({variant!r}) has descriptor {task.descriptor!r}")
    task = tasks[0]
    if name in BUILTIN_TASK_FACTS:  # what configs are checked against without importing the task
        facts = TaskFacts.of(task, spec.configs)
        _require(
            facts == BUILTIN_TASK_FACTS[name],
            f"{name}: vigor.settings.BUILTIN_TASK_FACTS says {BUILTIN_TASK_FACTS[name]}, the task {facts}",
        )
    _require(
        isinstance(task.context_dim, int) and task.context_dim > 0,
        f"{name}: context_dim {task.context_dim!r} is no positive integer",
    )
    threshold = task.versatility_threshold
    _require(
        isinstance(threshold, (int, float)) and 0 < threshold < float("inf"),
        f"{name}: versatility_threshold {threshold!r} is no positive number",
    )
    return tasks


def _check_contexts(task: Task) -> np.ndarray:
    name, c = task.name, task.context_dim
    contexts = task.sample_contexts(8, np.random.default_rng(0))
    _require(isinstance(contexts, np.ndarray), f"{name}: sample_contexts returns a {type(contexts).__name__}")
    _require(
        contexts.shape == (8, c), f"{name}: sample_contexts(8) has shape {list(contexts.shape)}, not [8, {c}]"
    )
    _require(np.issubdtype(contexts.dtype, np.floating), f"{name}: contexts are {contexts.dtype}, not floats")
    try:
        task.validate_contexts(contexts)
    except ValueError as error:
        raise ConformanceError(f"{name}: sampled contexts fail the task's own bounds: {error}") from None
    again = task.sample_contexts(8, np.random.default_rng(0))
    _require(np.array_equal(contexts, again), f"{name}: sample_contexts differs for the same generator seed")
    return contexts


def _check_rollouts(task: Task, contexts: np.ndarray) -> None:
    name, N, T, D = task.name, len(contexts), task.num_steps, task.promp.num_params
    generator = torch.Generator().manual_seed(0)
    weights64 = torch.randn(N, D, generator=generator, dtype=torch.float64)
    for dtype, tolerance in ((torch.float64, 1e-9), (torch.float32, 1e-4)):
        where = f"{name} ({task.descriptor}, {str(dtype).removeprefix('torch.')})"
        weights, ctx = weights64.to(dtype), torch.as_tensor(contexts, dtype=dtype)
        trajectories = task.trajectories(weights)
        _expect_tensor(trajectories, (N, T, task.promp.num_dof), dtype, f"{where}: trajectories")
        descriptors = task.descriptors(trajectories, ctx)
        _expect_tensor(descriptors, (N, T, task.num_features), dtype, f"{where}: descriptors")
        rolled = task.rollout(weights, ctx)
        _expect_tensor(rolled, tuple(descriptors.shape), dtype, f"{where}: rollout")
        difference = float((rolled.double() - descriptors.double()).abs().max())
        _require(
            difference <= tolerance * max(1.0, float(descriptors.double().abs().max())),
            f"{where}: rollout(weights) differs from descriptors(trajectories(weights)) by {difference:.3g}",
        )
        paths = task.end_effector_path(trajectories)
        _require(isinstance(paths, torch.Tensor), f"{where}: end_effector_path returns no tensor")
        _require(
            paths.ndim == 3 and paths.shape[:2] == (N, T) and paths.shape[2] in (2, 3),
            f"{where}: end_effector_path has shape {list(paths.shape)}, not [{N}, {T}, 2 or 3]",
        )
        _require(
            bool(torch.isfinite(paths).all()), f"{where}: end_effector_path holds NaN or infinite values"
        )
    _check_metrics(task, task.trajectories(weights64), torch.as_tensor(contexts, dtype=torch.float64))
    from_numpy = task.descriptors(task.trajectories(weights64).numpy(), contexts)
    _require(
        isinstance(from_numpy, torch.Tensor) and from_numpy.dtype == torch.float64,
        f"{name}: descriptors of numpy arrays must be float64 tensors (vigor.tasks.base.as_tensor)",
    )


def _expect_tensor(value: Any, shape: tuple[int, ...], dtype: torch.dtype, what: str) -> None:
    _require(isinstance(value, torch.Tensor), f"{what}: a {type(value).__name__}, no tensor")
    _require(tuple(value.shape) == shape, f"{what} have shape {list(value.shape)}, not {list(shape)}")
    _require(value.dtype == dtype, f"{what} are {value.dtype}: keep the input's precision {dtype}")
    _require(bool(torch.isfinite(value).all()), f"{what} hold NaN or infinite values")


def _check_metrics(task: Task, trajectories: torch.Tensor, contexts: torch.Tensor) -> None:
    name, N = task.name, len(trajectories)
    metrics = task.metrics(trajectories, contexts)
    _require(isinstance(metrics, dict), f"{name}: metrics returns a {type(metrics).__name__}, no dict")
    _require("success_rate" in metrics, f"{name}: metrics hold no success_rate")
    for key, value in metrics.items():
        _require(
            isinstance(value, torch.Tensor) and tuple(value.shape) == (N,),
            f"{name}: metric {key!r} is not one value per trajectory ([{N}])",
        )
        _require(not bool(torch.isnan(value).any()), f"{name}: metric {key!r} holds NaN")
    success = metrics["success_rate"]
    _require(
        bool(((success == 0) | (success == 1)).all()), f"{name}: success_rate must be 0 or 1 per trajectory"
    )
    for declared, what in (
        (task.higher_is_better, "higher_is_better"),
        (task.headline_metrics, "headline_metrics"),
    ):
        missing = sorted(set(declared) - set(metrics))
        _require(not missing, f"{name}: {what} names {missing[0] if missing else ''!r}, which metrics lack")
    _require("success_rate" in task.higher_is_better, f"{name}: higher_is_better must hold success_rate")


def _check_dataset(spec: TaskSpec, task: Task, root: Path) -> DemoDataset:
    """The built-in dataset: layout, the expert's success, the ``.npz`` round trip."""
    name = spec.name
    dataset = builtin_dataset(task)
    C_demo, N, T, dof = dataset.trajectories.shape
    _require(
        (T, dof) == (task.num_steps, task.promp.num_dof),
        f"{name}: built-in demonstrations have {T} steps x {dof} dof, the task "
        f"{task.num_steps} x {task.promp.num_dof}",
    )
    if spec.builtin.packaged is None:
        layout = (len(dataset.contexts), C_demo, N)
        _require(
            layout == spec.builtin.layout,
            f"{name}: built-in dataset has layout {layout}, the spec says {spec.builtin.layout}",
        )
    contexts = np.repeat(dataset.demo_contexts, N, axis=0)
    demonstrated = [("raw trajectories", torch.as_tensor(dataset.trajectories.reshape(-1, T, dof)))]
    if dataset.weights is not None:
        demonstrated.append(("ProMP fits", task.trajectories(dataset.weights.reshape(C_demo * N, -1))))
    for what, trajectories in demonstrated:
        success = task.metrics(trajectories, contexts)["success_rate"]
        _require(
            bool((success == 1).all()),
            f"{name}: the expert's demonstrations ({what}) succeed {float(success.mean()):.3f} of the "
            "time by the task's own metrics, not every time",
        )
    path = root / "demos.npz"
    save_dataset(dataset, path)
    loaded = load_demos(str(path), task)
    for field in ("contexts", "demo_context_ids", "trajectories", "weights", "start_position"):
        ours, theirs = getattr(dataset, field), getattr(loaded, field)
        same = (ours is None and theirs is None) or (
            ours is not None and theirs is not None and np.array_equal(ours, theirs)
        )
        _require(same, f"{name}: the dataset's {field} changes through its .npz file")
    return dataset


def _check_split(config: Config, data: Any, dataset: DemoDataset) -> None:
    name, layout = config.task, config.data
    train, test = set(data.train_ids.tolist()), set(data.test_ids.tolist())
    _require(not train & test, f"{name}: the train and test contexts share {sorted(train & test)[:3]}")
    _require(
        (len(train), len(test)) == (layout.num_train_contexts, layout.num_test_contexts),
        f"{name}: the split has {len(train)} train and {len(test)} test contexts, data asks for "
        f"{layout.num_train_contexts} and {layout.num_test_contexts}",
    )
    _require(
        train <= set(dataset.demo_context_ids.tolist()), f"{name}: a train context has no demonstrations"
    )


def _check_figures(spec: TaskSpec, run: Path) -> None:
    for figure in ("train_policies.png", "test_policies.png", "learning_curves.png"):
        file = run / "plots" / figure
        _require(file.is_file() and file.stat().st_size > 1000, f"{spec.name}: the run drew no {figure}")
    drawn = sorted(path.name for path in (run / "plots").glob("*.png"))
    _require(
        len(drawn) >= 3 + len(spec.figures), f"{spec.name}: its {len(spec.figures)} figures drew only {drawn}"
    )


# ------------------------------------------------------------------------------------------ methods
def check_method(
    cls: type[Method],
    task: str = "planar-reacher",
    overrides: Sequence[str] = (),
    iterations: int = 2,
    sections: dict[str, type] | None = None,
    workdir: str | Path | None = None,
) -> tuple[str, ...]:
    """Check that ``cls`` is a method the driver can run, stop, resume and evaluate.

    On ``task`` with ``overrides`` (``--set`` assignments on top of the task's packaged configs for the
    method's name) and ``iterations``: the class implements the contract (:class:`Method`: ``name``,
    ``setup``, ``update``, ``state_dict``, ``load_state_dict``; ``policies`` or ``evaluate``), its state
    passes torch's ``weights_only`` loader, ``policies()`` are ``C`` mixtures of ``[C, K, D]`` means or
    None, the state keeps its keys and tensor shapes from ``setup`` on (the driver checks a checkpoint
    against the fresh state), a run stopped after its first iteration and resumed equals an uninterrupted
    run (every row of ``metrics.csv`` and the summary, wall times aside), and the last checkpoint
    evaluates to the summary's numbers (``vigor evaluate``).

    ``sections``: the method's config sections (default: its entry of
    :data:`vigor.settings.METHOD_SECTIONS` when it is built in, registered or installed, else its class's
    ``sections``, with its ``defaults``).
    """
    _require(
        inspect.isclass(cls) and issubclass(cls, Method),
        f"check_method expects a Method subclass, got {cls!r}",
    )
    name = getattr(cls, "name", None)
    _require(isinstance(name, str) and name != "", f"{cls.__name__}: declares no name (a class attribute)")
    missing = sorted(getattr(cls, "__abstractmethods__", ()))
    _require(not missing, f"{name}: implements no {', '.join(missing)} (vigor.methods.driver.Method)")
    declared = name in METHOD_SECTIONS
    if sections is None:
        sections = METHOD_SECTIONS[name] if declared else dict(cls.sections)
    own_defaults = [] if declared else [(copy.deepcopy(dict(cls.defaults)), f"{name}'s defaults")]
    config = _config(task, name, sections, overrides, own_defaults, iterations=iterations)
    task_, data = prepare(config)
    method = cls(config, task_, data)
    method.setup()
    fresh = method.state_dict()
    _check_weights_only(name, fresh, "its state after setup")
    _check_policies(name, method, len(data.contexts), task_.promp.num_params)
    with _workdir(workdir) as root:
        summary = _run(config, cls, RunDirectory(root / "full"))
        after = RunDirectory(root / "full").load_checkpoint()
        _require(after is not None, f"{name}: the run wrote no checkpoint")
        if problem := state_mismatch(fresh, method_entries(after)):
            raise ConformanceError(
                f"{name}: its state after the run does not fit its state after setup: {problem}"
            )
        _check_stop_and_resume(config, root, cls, summary)
        again = cls(config, task_, data)
        splits = evaluate_checkpoint(again, RunDirectory(root / "full"))
        for split in ("train", "test"):
            evaluated = _without_wall_time(split_summary(task_, splits[split]))
            _require(
                evaluated == _without_wall_time(summary[split]),
                f"{name}: its last checkpoint evaluates to other {split} numbers than the run's summary",
            )
    return ("contract", "weights_only state", "policies", "state layout", "resume", "evaluation")


def _check_weights_only(name: str, state: dict[str, Any], what: str) -> None:
    buffer = io.BytesIO()
    try:
        torch.save(state, buffer)
        buffer.seek(0)
        torch.load(buffer, weights_only=True)
    except Exception as error:  # the unpickler's refusal names the type; any type is the method's problem
        first = str(error).strip().splitlines()[-1][:200]
        raise ConformanceError(
            f"{name}: {what} holds what torch's weights_only loader refuses: {first}"
        ) from None


def _check_policies(name: str, method: Method, num_contexts: int, num_params: int) -> None:
    policies = method.policies()
    if policies is None:
        _require(
            type(method).evaluate is not Method.evaluate,
            f"{name}: policies() is None, so the method must override evaluate",
        )
        return
    _require(
        isinstance(policies, GaussianMixtures), f"{name}: policies() returns a {type(policies).__name__}"
    )
    C, K, D = policies.means.shape
    _require(
        (C, D) == (num_contexts, num_params) and policies.chols.shape == (C, K, D, D),
        f"{name}: policies() has means {list(policies.means.shape)}, not [{num_contexts}, K, {num_params}] "
        "(one mixture per context, the train contexts first)",
    )
    dtypes = {policies.means.dtype, policies.chols.dtype}
    _require(
        dtypes == {torch.float64},
        f"{name}: policies() holds {sorted(map(str, dtypes))} tensors; the mixtures are float64",
    )


# ------------------------------------------------------------------------------------------ shared
def _config(
    task: str,
    method: str,
    sections: dict[str, type],
    overrides: Sequence[str],
    first: Sequence[tuple[dict[str, Any], str]] = (),
    **flags: Any,
) -> Config:
    layers = [*first, *packaged_layers(task, method)]
    layers.append((parse_set(list(overrides)), "--set"))
    layers.append((flags, "check"))
    config = build_config(task, method, sections, layers)
    check_config(config, "check")
    return config


class _StopAfterFirst(Exception):
    """Raised from the progress callback once the first iteration's checkpoint is written."""


def _run(config: Config, cls: type[Method], run: RunDirectory, **options: Any) -> dict[str, Any]:
    """Run ``cls`` in ``run`` through the driver (``options``: its keywords); returns the summary."""
    task, data = prepare(config)
    if not options.get("resume"):
        run.write_config(config)
    return run_method(cls(config, task, data), run, **options)


def _check_stop_and_resume(config: Config, root: Path, cls: type[Method], summary: dict[str, Any]) -> None:
    """Run ``cls`` in ``root/resumed``, stopped after its first iteration, then resumed: it must agree with
    the uninterrupted run in ``root/full`` whose summary is ``summary`` (rows and summary, wall times
    aside)."""
    runs = {label: RunDirectory(root / label) for label in ("full", "resumed")}

    def stop_after_first(done: int, total: int, row: dict[str, float]) -> None:
        if row and done < total:
            raise _StopAfterFirst

    try:
        _run(config, cls, runs["resumed"], progress=stop_after_first, plots=False)
    except _StopAfterFirst:
        pass
    else:
        raise ConformanceError(f"{config.method}: the run had only one iteration, so nothing was resumed")
    resumed = _run(config, cls, runs["resumed"], resume=True, plots=False)
    name = config.method
    full_rows, resumed_rows = (_without_wall_time(runs[label].read_rows("metrics.csv")) for label in runs)
    _require(
        len(full_rows) == len(resumed_rows),
        f"{name}: the resumed run wrote {len(resumed_rows)} rows, the uninterrupted {len(full_rows)}",
    )
    for full_row, resumed_row in zip(full_rows, resumed_rows, strict=True):
        if full_row != resumed_row:
            key = next(
                k for k in sorted(set(full_row) | set(resumed_row)) if full_row.get(k) != resumed_row.get(k)
            )
            raise ConformanceError(
                f"{name}: resumed after its first iteration, iteration {full_row.get('iteration')} has {key}="
                f"{resumed_row.get(key)}, the uninterrupted run {full_row.get(key)} (does state_dict miss "
                "something?)"
            )
    _require(
        _without_wall_time(summary) == _without_wall_time(resumed),
        f"{name}: the resumed run's summary differs from the uninterrupted run's",
    )


def _without_wall_time(value: Any) -> Any:
    """``value`` without the entries and columns of wall time (they differ between two runs)."""
    if isinstance(value, dict):
        return {k: _without_wall_time(v) for k, v in value.items() if "wall_time" not in str(k)}
    if isinstance(value, list):
        return [_without_wall_time(item) for item in value]
    return json.loads(json.dumps(value)) if isinstance(value, float) else value


@contextmanager
def _registered(spec: TaskSpec) -> Iterator[None]:
    """``spec`` known by its name for the block (the registry as before afterwards)."""
    before = TASKS[spec.name] if spec.name in TASKS else None
    if before is spec:
        yield
        return
    register_task(spec, replace=True)
    try:
        yield
    finally:
        unregister_task(spec.name)
        if before is not None:
            register_task(before)


@contextmanager
def _workdir(workdir: str | Path | None) -> Iterator[Path]:
    if workdir is not None:
        Path(workdir).mkdir(parents=True, exist_ok=True)
        yield Path(workdir)
        return
    with tempfile.TemporaryDirectory(prefix="vigor-check-") as folder:
        yield Path(folder)


__all__ = ["QUICK_VIGOR", "ConformanceError", "check_method", "check_task"]
