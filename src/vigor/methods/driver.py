"""The loop every method runs in, and the base class a method implements.

The roles are those of Stable-Baselines3's ``BaseAlgorithm``: a method (a :class:`Method` subclass, one file
in ``vigor/methods/``) holds its state and its update (its config sections and
their checks are in :mod:`vigor.settings`); the driver :func:`train` owns
everything else, the same for every method:

1. the method builds its initial state from the seed (:meth:`Method.setup`); on ``--resume`` the last
   checkpoint is restored into it, and rows written after that checkpoint are dropped;
2. an optional one-off phase (:meth:`Method.prepare`, e.g. EM+D-REX's reward learning);
3. iterations of :meth:`Method.update` until :meth:`Method.finished` (or, with ``training.stop:
   converged``, until the train contexts' metrics stop improving, :mod:`~vigor.methods.stopping`), each
   followed by an evaluation of the train and test policies (every ``evaluation.every`` iterations and
   after the last), a row of ``metrics.csv`` and of ``timings.csv``, a checkpoint and a progress report;
4. ``summary.json`` and the plots of the final policies.

A checkpoint is the method's :meth:`Method.state_dict` plus the driver's own entries (:data:`DRIVER_ENTRIES`:
completed iterations, wall time, torch's global generator, the settings it was made with), which the
method never reads. Before a checkpoint is restored, its method entries are checked against the state of
the freshly set-up method (:func:`state_mismatch`): a checkpoint that does not fit the run is refused as
a damaged file, in one line, as is a ``ValueError`` of the method's own :meth:`~Method.load_state_dict`
(values that cannot be a state); any other exception there is a bug of the method (its traceback).
"""

from __future__ import annotations

import signal
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any, ClassVar

import torch

from vigor.config import Config
from vigor.demos.split import ExperimentData
from vigor.errors import RunInterrupted, UserError, writing
from vigor.evaluation import PolicyEvaluation, evaluate_expert, evaluate_splits, split_summary
from vigor.methods.stopping import converged
from vigor.plots import plot_learning_curves, plot_policy_paths
from vigor.policy.gmm import GaussianMixtures
from vigor.runs import RunDirectory
from vigor.runtime import (
    PhaseTimer,
    native_bfloat16_units,
    peak_resident_bytes,
    stop_at_safe_points,
    stop_requested,
)
from vigor.tasks import task_spec
from vigor.tasks.base import Task

#: Called after every iteration with (completed, total, metrics row), in the method's progress unit.
ProgressCallback = Callable[[int, int, dict[str, float]], None]
#: The per-iteration tables of a run directory.
ROW_FILES = ("metrics.csv", "timings.csv")


class RunClock:
    """Wall time of a run across resumes; only time inside :meth:`running` blocks counts."""

    def __init__(self, elapsed_s: float = 0.0) -> None:
        self._elapsed_s = elapsed_s
        self._started: float | None = None

    @contextmanager
    def running(self) -> Iterator[None]:
        self._started = time.perf_counter()
        try:
            yield
        finally:
            self._elapsed_s += time.perf_counter() - self._started
            self._started = None

    def __call__(self) -> float:
        """Seconds so far, including the running block's."""
        running = 0.0 if self._started is None else time.perf_counter() - self._started
        return self._elapsed_s + running


class Method(ABC):
    """A learning method. The constructor only stores; :meth:`setup` builds the state (scikit-learn's
    rule), and :func:`train` runs it.

    Class attributes:
        name: the method's name on the command line.
        progress_unit: what :meth:`progress` counts (``iterations``, ``epochs``).
        tables: the CSV tables the method writes into the run directory beside ``metrics.csv`` and
            ``timings.csv`` (EM+D-REX's ``reward_learning.csv``); the driver checks them, with those two,
            before the run starts.
        component_means: whether the default :meth:`evaluate` also rolls out every component's mean
            weights (the ``*_mean_weights`` variant beside the sampled headline).
        sections: a method from outside this package: its config sections, name -> a ``Section``
            dataclass (``config.section(name)``), besides ``data``, ``evaluation`` and ``training``
            (the built-in ones declare theirs in :data:`vigor.settings.METHOD_SECTIONS`, read without
            torch); ``defaults``: what it changes from their defaults (``METHOD_DEFAULTS`` there).
    """

    name: ClassVar[str]
    progress_unit: ClassVar[str] = "iterations"
    tables: ClassVar[tuple[str, ...]] = ()
    component_means: ClassVar[bool] = False
    sections: ClassVar[Mapping[str, type]] = {}
    defaults: ClassVar[Mapping[str, Any]] = {}

    def __init__(self, config: Config, task: Task, data: ExperimentData) -> None:
        self.config, self.task, self.data = config, task, data

    # ------------------------------------------------------------------ what every method writes
    @abstractmethod
    def setup(self) -> None:
        """Build the initial state from ``config.seed`` (also before a checkpoint is restored into it)."""

    @abstractmethod
    def update(self, iteration: int, timer: PhaseTimer) -> dict[str, float]:
        """One iteration (0-based ``iteration``); returns its metrics (``metrics.csv`` columns)."""

    def policies(self) -> GaussianMixtures | None:
        """The current policies over ProMP weights: one mixture per context, the train contexts first,
        then the test ones (None for a method whose policy acts step by step; it overrides
        :meth:`evaluate`)."""
        return None

    def evaluate(self, iteration: int) -> tuple[dict[str, float], dict[str, PolicyEvaluation]]:
        """The ``metrics.csv`` columns and the per-split evaluation of the current policies, with the
        evaluation generator of ``iteration`` (the policies' mixtures by default)."""
        policies = self.policies()
        if policies is None:
            raise NotImplementedError(f"{self.name} has no ProMP policies: it must override evaluate")
        samples, seed = self.config.evaluation.samples_per_component, self.config.seed
        return evaluate_splits(self.task, policies, self.data, samples, seed, iteration, self.component_means)

    @abstractmethod
    def state_dict(self) -> dict[str, Any]:
        """Everything :meth:`load_state_dict` needs to continue bit-identically (tensors, numbers, strings
        and plain containers only; torch loads checkpoints with ``weights_only=True``). The same keys from
        :meth:`setup` on, and a tensor keeps its shape and dtype: the driver checks a checkpoint against
        the fresh state before it restores it (:func:`state_mismatch`)."""

    @abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned (after :meth:`setup`; keys, tensor shapes and finite
        floats are checked). ``ValueError`` (naming the entry): values that cannot be a state, reported
        as a damaged checkpoint; any other exception raised here is a bug of the method."""

    # ------------------------------------------------------------------ what a method may change
    def prepare(
        self, run: RunDirectory, checkpoint: dict | None, clock: RunClock, save: Callable[[], None]
    ) -> None:
        """A one-off phase before the first iteration, skipped when its result is in the restored state.

        Args:
            checkpoint: the checkpoint found on resume (also one written inside this phase), else None.
            clock: the run's clock (running during this call); ``save`` writes a full checkpoint.
        """
        return None

    @property
    def num_iterations(self) -> int:
        return self.config.iterations

    def finished(self, iteration: int) -> bool:
        """Whether training is over after ``iteration`` completed iterations."""
        return iteration >= self.num_iterations

    def progress(self, iteration: int) -> tuple[int, int]:
        """``(done, total)`` in :attr:`progress_unit` after ``iteration`` completed iterations."""
        return iteration, self.num_iterations

    def memory_bytes(self) -> int:
        """Estimated peak memory of the run (checked against the machine before it starts)."""
        return 0

    def summary_extras(self) -> dict[str, Any]:
        """Entries the method adds to ``summary.json``."""
        return {}


# ---------------------------------------------------------------------------------------------- driver
#: Settings a resumed run may change: they do not shape its state (length, evaluation, chunking for speed).
RESUMABLE_CHANGES = ("iterations", "evaluation.", "training.", "discriminator.chunk_size", "data.demos")


def provenance(config: Config, data: ExperimentData) -> dict[str, Any]:
    """What a checkpoint records about the run that made it: task, method and every setting that shapes
    its state (``config.yaml``'s values except :data:`RESUMABLE_CHANGES`), flattened to ``key: value``,
    and the digest of its split and demonstrations (``data.digest``: the file may move, not change)."""
    flat: dict[str, Any] = {"data.digest": data.digest}

    def walk(values: dict[str, Any], prefix: str) -> None:
        for key, value in values.items():
            if isinstance(value, dict):
                walk(value, f"{prefix}{key}.")
            elif not any(f"{prefix}{key}".startswith(skip) for skip in RESUMABLE_CHANGES):
                flat[f"{prefix}{key}"] = value

    walk(config.to_dict(), "")
    return flat


def check_checkpoint(run: RunDirectory, method: Method, checkpoint: dict[str, Any]) -> None:
    """Refuse, with one line, a checkpoint made by another run than ``config.yaml`` describes (or from
    other demonstrations), or one whose rows are missing."""
    recorded = checkpoint.get("made_from")
    if not isinstance(recorded, dict):
        raise run.damaged("checkpoints/state.pt", "records no run it was made from (another vigor version?)")
    ours = provenance(method.config, method.data)
    if "data.digest" not in recorded:  # made before checkpoints recorded it: the settings still must agree
        ours.pop("data.digest")
        if method.data.rebalanced:  # and before the train contexts were balanced, so from the plain draw
            raise run.damaged(
                "checkpoints/state.pt",
                "predates the balanced train contexts (another vigor version): its split is not the one "
                f"{method.config.data.demos} gives now",
            )
    elif recorded["data.digest"] != ours["data.digest"]:
        raise run.damaged(
            "checkpoints/state.pt",
            f"was made from other demonstrations or another split than {method.config.data.demos} gives now",
        )
    for key in sorted(set(recorded) | set(ours)):
        if recorded.get(key) != ours.get(key):
            raise run.damaged(
                "checkpoints/state.pt",
                f"was made with {key}={recorded.get(key)!r}, config.yaml says {ours.get(key)!r}",
            )
    iteration = checkpoint.get("iteration")
    if iteration is not None:
        _, rows = run.read_table("metrics.csv")
        last = max((int(row[0]) for row in rows), default=-1)
        if last < iteration - 1:
            raise run.damaged(
                "metrics.csv",
                f"ends at iteration {last}, the checkpoint at {iteration - 1}: rows are missing",
            )


def train(
    method: Method,
    run: RunDirectory,
    resume: bool = False,
    progress: ProgressCallback | None = None,
    memory_limit: int | None = None,
    plots: bool = True,
) -> dict[str, Any]:
    """Run ``method`` to the end in ``run`` (module docstring); returns the summary. Holds the run's lock;
    SIGTERM and SIGINT end it at the next safe point with :class:`~vigor.errors.RunInterrupted`; a peak
    resident memory above ``memory_limit`` bytes ends it after the iteration's checkpoint with a
    ``UserError``. ``plots=False`` leaves out the plots (``vigor plot`` draws them later)."""
    with run.lock(), stop_at_safe_points():
        return _train(method, run, resume, progress, memory_limit, plots)


def _start(method: Method, run: RunDirectory, resume: bool) -> dict[str, Any] | None:
    """Set ``method`` up and return the checkpoint it resumes from (None for a fresh start), checked
    against the run, with ``config.yaml`` written: before the setup for a new run, after the check for a
    resume that lengthens it (``--iterations``), so that a later plain ``--resume`` (the hint a stopped run
    prints) continues to the new length, and a refused resume changes nothing."""
    if not resume:
        run.write_config(method.config)
    method.setup()
    checkpoint = run.load_checkpoint() if resume else None
    if checkpoint is not None:
        check_checkpoint(run, method, checkpoint)
    if resume and not run.holds_config(method.config):
        run.write_config(method.config)
    return checkpoint


def _train(
    method: Method,
    run: RunDirectory,
    resume: bool,
    progress: ProgressCallback | None,
    memory_limit: int | None,
    plots: bool,
) -> dict[str, Any]:
    config = method.config
    checkpoint = _start(method, run, resume)
    elapsed_s = checkpoint.get("elapsed_s", 0.0) if checkpoint is not None else 0.0
    if not isinstance(elapsed_s, (int, float)) or not 0 <= elapsed_s < float("inf"):
        raise run.damaged("checkpoints/state.pt", f"damaged state (elapsed_s={elapsed_s!r})")
    clock = RunClock(float(elapsed_s))
    iteration = 0
    if checkpoint is not None and "iteration" in checkpoint:
        iteration = restore(method, run, checkpoint)
    training = config.training

    def save() -> None:
        run.save_checkpoint(
            {
                **method.state_dict(),
                "iteration": iteration,
                "elapsed_s": clock(),
                "torch_rng": torch.get_rng_state(),
                "made_from": provenance(config, method.data),
            }
        )

    for name in method.tables:  # a damaged table is one error line before any progress is shown
        run.read_table(name)
    for name in ROW_FILES:  # the rows after the checkpoint go (read and checked, as above)
        run.truncate_rows(name, iteration - 1)
    if progress is not None:  # the run's inputs are read and checked: from here on it runs
        progress(*method.progress(iteration), {})
    with clock.running():
        method.prepare(run, checkpoint, clock, save)
    # the rows so far, which the convergence rule reads (on resume: those kept in metrics.csv)
    history: list[dict[str, Any]] = (
        run.read_rows("metrics.csv") if iteration and training.stop != "fixed" else []
    )
    splits = None
    while not method.finished(iteration) and not converged(history, training):
        started = time.perf_counter()
        timer = PhaseTimer()
        with clock.running():
            metrics = method.update(iteration, timer)
            if method.finished(iteration + 1) or iteration % config.evaluation.every == 0:
                with timer("evaluation"):
                    evaluation_row, splits = method.evaluate(iteration)
                metrics.update(evaluation_row)
        row: dict[str, float] = {"iteration": iteration, "wall_time_s": clock(), **metrics}
        run.append_row("metrics.csv", row)
        history.append(row)
        run.append_row(
            "timings.csv", {"iteration": iteration, **timer.seconds, "total": time.perf_counter() - started}
        )
        iteration += 1
        save()
        if progress is not None:
            progress(*method.progress(iteration), row)
        if stop_requested() and not method.finished(iteration) and not converged(history, training):
            raise interrupted(run, f"after iteration {iteration - 1}")
        if memory_limit is not None and (peak := peak_resident_bytes()) > memory_limit:
            raise over_memory(run, iteration - 1, peak, memory_limit)
    if splits is None:  # resumed after the last iteration had already run
        _, splits = method.evaluate(iteration - 1)
    summary = _final_summary(method, splits, iteration, clock())
    run.write_summary(summary)
    if plots:
        write_plots(run, config, method.task, method.data, splits)
    return summary


def _final_summary(
    method: Method, splits: dict[str, PolicyEvaluation], iteration: int, wall_time_s: float
) -> dict[str, Any]:
    """The ``summary.json`` of a run that ended after ``iteration`` completed iterations."""
    # a method's own loop length (BC's epochs, GAIL's rounds) is not config.iterations, which it ignores
    run_length = {"iterations": iteration}
    if method.progress_unit != "iterations":
        run_length[method.progress_unit] = method.progress(iteration)[0]
    summary = build_summary(method.config, method.task, method.data, splits, run_length, wall_time_s)
    if method.config.training.stop == "converged":  # whether the rule ended it before its maximum
        summary["converged"] = not method.finished(iteration)
    summary.update(method.summary_extras())
    return summary


def over_memory(run: RunDirectory, iteration: int, peak: int, limit: int) -> UserError:
    """The error of a run whose peak memory passed its limit (its checkpoint is written)."""
    return UserError(
        f"{run.path}: used {peak / 2**30:.2f} GiB by iteration {iteration}, more than the "
        f"{limit / 2**30:.2f} GiB it may use (--max-memory); checkpoint written; {run.resume_hint()} "
        "--max-memory GIB"
    )


def interrupted(run: RunDirectory, where: str) -> RunInterrupted:
    """The exception of a run stopped by a signal at a safe point (its checkpoint is written)."""
    number = stop_requested()
    name = signal.Signals(number).name if number else "a signal"
    return RunInterrupted(
        f"{run.path}: stopped by {name} {where}, checkpoint written; {run.resume_hint()}", number
    )


#: What the driver adds to a method's :meth:`~Method.state_dict` in a checkpoint (a method never reads them).
DRIVER_ENTRIES = ("iteration", "elapsed_s", "torch_rng", "made_from")


def method_entries(checkpoint: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint without :data:`DRIVER_ENTRIES`: what the method's :meth:`~Method.state_dict` returned."""
    return {key: value for key, value in checkpoint.items() if key not in DRIVER_ENTRIES}


def state_mismatch(expected: Any, found: Any, path: str = "") -> str | None:
    """How a checkpoint's method ``found`` state does not fit the fresh ``expected`` one, or None.

    Dictionaries must hold every key of the expected one (the top level: exactly those keys; below it a
    container that starts empty, such as a torch optimiser's ``state``, may gain keys), tensors must keep
    their shape and dtype. Lists and scalars are the method's to check."""
    if isinstance(expected, dict):
        if not isinstance(found, dict):
            return f"{path or 'the state'} is a {type(found).__name__}, not a mapping"
        missing = [key for key in expected if key not in found]
        if missing:
            return f"holds no {'.'.join(filter(None, (path, str(missing[0]))))!r}"
        if not path and (extra := [key for key in found if key not in expected]):
            return f"holds {str(extra[0])!r}, which this run's method does not have"
        for key, value in expected.items():
            if problem := state_mismatch(value, found[key], f"{path}.{key}" if path else str(key)):
                return problem
        return None
    if isinstance(expected, torch.Tensor):
        if not isinstance(found, torch.Tensor):
            return f"{path} is a {type(found).__name__}, not a tensor"
        if found.shape != expected.shape or found.dtype != expected.dtype:
            return (
                f"{path} is {found.dtype} {list(found.shape)}, this run's is {expected.dtype} "
                f"{list(expected.shape)}"
            )
    return None


def restore(method: Method, run: RunDirectory, checkpoint: dict[str, Any]) -> int:
    """Load a checked checkpoint into ``method`` (after its :meth:`~Method.setup`) and torch's global
    generator; returns the number of completed iterations. A state that does not fit the run's method is
    one line (the module docstring), and so is a ``ValueError`` of the method's own ``load_state_dict``."""
    state = method_entries(checkpoint)
    if problem := state_mismatch(method.state_dict(), state):
        raise run.damaged(
            "checkpoints/state.pt", f"does not fit this {method.name} run: {problem} (another vigor version?)"
        )
    generator = checkpoint.get("torch_rng")
    if not isinstance(generator, torch.Tensor) or generator.shape != torch.get_rng_state().shape:
        raise run.damaged("checkpoints/state.pt", "damaged state (torch_rng)")
    try:
        method.load_state_dict(state)
    except ValueError as error:
        raise run.damaged("checkpoints/state.pt", f"damaged checkpoint ({error})") from None
    torch.set_rng_state(generator)
    return int(checkpoint["iteration"])


def evaluate_checkpoint(method: Method, run: RunDirectory) -> dict[str, PolicyEvaluation]:
    """The evaluation of the policies in a run's last checkpoint, with the evaluation generator of the
    iteration that produced them (``vigor evaluate`` and ``vigor plot``)."""
    method.setup()
    checkpoint = run.load_checkpoint()
    # a checkpoint of iteration 0 is one before any (EM+D-REX writes one when its reward learning ends)
    if checkpoint is None or not checkpoint.get("iteration"):
        raise UserError(f"{run.checkpoints}: no checkpoint after an iteration (has the run completed one?)")
    check_checkpoint(run, method, checkpoint)
    iteration = restore(method, run, checkpoint)
    return method.evaluate(iteration - 1)[1]


# ---------------------------------------------------------------------------------------------- results
def build_summary(
    config: Config,
    task: Task,
    data: ExperimentData,
    splits: dict[str, PolicyEvaluation],
    run_length: dict[str, int] | None = None,
    wall_time_s: float | None = None,
) -> dict[str, Any]:
    """The ``summary.json`` content: run identity, how long it ran and its wall time with the torch threads,
    the CPU's instruction set and the GPU it ran on (when given: a re-evaluation has none of these), each
    split, and the experts.

    Args:
        run_length: ``{"iterations": rows of metrics.csv}``, and for a method that counts its progress
            in another unit (BC's epochs, GAIL's time-steps) also that count.
    """
    summary: dict[str, Any] = {"task": config.task, "method": config.method, "seed": config.seed}
    summary.update(run_length or {})
    if wall_time_s is not None:
        summary["wall_time_s"] = wall_time_s
        # what the wall time and the numbers depend on (docs/decisions.md: threads and CPU classes)
        summary["threads"] = torch.get_num_threads()
        summary["cpu_capability"] = torch.backends.cpu.get_cpu_capability()
        summary["bfloat16_units"] = native_bfloat16_units()  # which the ``auto`` precisions follow
        # the discriminators run on the GPU whenever torch sees one (vigor.discriminator.members)
        summary["cuda_device"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    for split, evaluation in splits.items():
        summary[split] = split_summary(task, evaluation)
    summary["expert"] = evaluate_expert(task, data.expert_trajectories, data.train_contexts)
    return summary


def write_plots(
    run: RunDirectory, config: Config, task: Task, data: ExperimentData, splits: dict[str, PolicyEvaluation]
) -> None:
    """The task figures of each split's final policies and the learning curves, into ``run.plots``."""
    spec = task_spec(task.name)
    with writing(run.plots):  # the figures themselves are saved by vigor.plots.save_figure, one line too
        run.plots.mkdir(parents=True, exist_ok=True)
    for split, contexts in (("train", data.train_contexts), ("test", data.test_contexts)):
        title = f"{config.method} on {config.task}: {split} contexts"
        plot_policy_paths(
            spec, task, splits[split], contexts, run.plots / f"{split}_policies.png", title=title
        )
        for figure in spec.figures:
            figure(task, splits[split], contexts, run.plots, split)
    metrics = ("success_rate", *task.headline_metrics)
    plot_learning_curves(run.read_rows("metrics.csv"), run.plots / "learning_curves.png", metrics)
