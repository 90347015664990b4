"""The ``vigor`` command line: train, evaluate, plot, demos.

Bad input (missing or malformed files, wrong shapes, unknown config keys, ...) prints one line naming the
file or option and the problem, and exits with status 2.
"""

from __future__ import annotations

import os

# One intra-op thread per process unless the user says otherwise: on 2-core machines more threads made
# small workloads up to 40x slower. Set before torch is imported so OpenMP picks it up.
os.environ.setdefault("OMP_NUM_THREADS", "1")

import functools  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Annotated  # noqa: E402

import typer  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from vigor.errors import UserError  # noqa: E402

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__.splitlines()[0])
demos_app = typer.Typer(no_args_is_help=True, help="Generate, import and inspect demonstration datasets.")
app.add_typer(demos_app, name="demos")
console = Console(stderr=True)


def user_errors(command):
    """Turn :class:`UserError` into one line on stderr and exit status 2."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except UserError as error:
            print(f"error: {error}", file=sys.stderr)
            raise typer.Exit(2) from None

    return wrapper


def _threads() -> None:
    from vigor.runtime import configure_threads, keep_freed_memory

    configure_threads()
    keep_freed_memory()


def _setup_run(config):
    """Task, demonstrations and context split of a config."""
    from vigor.demos import load_demos
    from vigor.methods.common import split_data
    from vigor.tasks import get_task

    task = get_task(config.task, config.descriptor)
    dataset = load_demos(config.data.demos, task)
    source = "built-in demonstrations" if config.data.demos == "builtin" else config.data.demos
    return task, split_data(config, task, dataset, source)


@app.command()
@user_errors
def train(
    task: Annotated[str, typer.Argument(help="The task: planar-reacher, panda-reacher, box-pusher.")],
    method: Annotated[str, typer.Option(help="Learning method.")] = "vigor",
    demos: Annotated[str, typer.Option(help="'builtin' or a dataset .npz file.")] = "builtin",
    config: Annotated[Path | None, typer.Option(help="YAML file with config overrides.")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override a config key: key=value.")] = None,
    seed: Annotated[int | None, typer.Option(help="Random seed (default 0).")] = None,
    iterations: Annotated[
        int | None, typer.Option(help="Number of iterations (default: the paper's).")
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Run directory (default runs/TASK-METHOD-seedN-TIME).")
    ] = None,
    resume: Annotated[Path | None, typer.Option(help="Continue the run in this directory.")] = None,
) -> None:
    """Train METHOD on TASK and write a run directory (config, metrics, summary, checkpoints, plots)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from vigor.config import resolve_config
    from vigor.methods import METHODS
    from vigor.runs import RunDirectory

    _threads()
    if method not in METHODS:
        raise UserError(f"--method {method!r}: choose from {sorted(METHODS)}")
    if resume is not None:
        run = RunDirectory(resume)
        resolved = run.read_config()
        if resolved.task != task or resolved.method != method:
            raise UserError(f"{resume}: is a {resolved.task}/{resolved.method} run, not {task}/{method}")
        if iterations is not None:
            resolved.iterations = iterations
    else:
        resolved = resolve_config(
            task,
            method,
            config,
            set_,
            seed=seed,
            iterations=iterations,
            data={"demos": demos} if demos != "builtin" else None,
        )
        if out is None:
            out = Path("runs") / f"{task}-{method}-seed{resolved.seed}-{time.strftime('%Y%m%d-%H%M%S')}"
        run = RunDirectory(out)
        if (run.path / "metrics.csv").exists() or (run.path / "checkpoints").exists():
            raise UserError(f"{out}: already holds a run; continue it with --resume or choose another --out")
    task_, data = _setup_run(resolved)
    run.write_config(resolved)

    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("test success {task.fields[success]}"),
    )
    with Progress(*columns, console=console, transient=False) as bar:
        job = bar.add_task(f"{method} {task}", total=resolved.iterations, success="-")

        def progress(completed: int, total: int, row: dict[str, float]) -> None:
            success = row.get("test/success_rate")
            fields = {"success": f"{success:.2f}"} if success is not None else {}
            bar.update(job, completed=completed, total=total, **fields)

        summary = METHODS[method](resolved, task_, data, run, resume=resume is not None, progress=progress)
    _print_summary(summary)
    console.print(f"run directory: {run.path}")


def _print_summary(summary: dict) -> None:
    table = Table(title=f"{summary['method']} on {summary['task']} (seed {summary['seed']})")
    table.add_column("split")
    keys = ("success_rate", "distance_to_boundary", "distance_to_target", "distinct_solutions")
    keys = tuple(k for k in keys if any(k in summary.get(split, {}) for split in ("train", "test")))
    for key in keys:
        table.add_column(key)
    for split in ("train", "test", "expert"):
        if split in summary:
            values = summary[split]
            table.add_row(split, *(f"{values[k]:.3f}" if k in values else "-" for k in keys))
    Console().print(table)


def _final_evaluation(run_dir: Path, samples: int | None = None):
    """Run directory, config, task, data and the evaluation of the final policies of a finished run."""
    from vigor.methods.common import evaluate_splits
    from vigor.methods.vigor import final_policies
    from vigor.runs import RunDirectory

    _threads()
    run = RunDirectory(run_dir)
    config = run.read_config()
    if samples is not None:
        config.evaluation.samples_per_component = samples
    task, data = _setup_run(config)
    try:
        policies = final_policies(run)
    except FileNotFoundError:
        raise UserError(f"{run_dir}: no checkpoint with policies") from None
    _, splits = evaluate_splits(config, task, policies, data, config.iterations - 1)
    return run, config, task, data, splits


@app.command()
@user_errors
def evaluate(
    run_dir: Annotated[Path, typer.Argument(help="A run directory.")],
    samples: Annotated[int | None, typer.Option(help="Evaluation samples per component.")] = None,
) -> None:
    """Re-evaluate the final policies of a run and print the summary (summary.json is not changed)."""
    from vigor.methods.common import build_summary

    _, config, task, data, splits = _final_evaluation(run_dir, samples)
    _print_summary(build_summary(config, task, data, splits))


@app.command()
@user_errors
def plot(run_dir: Annotated[Path, typer.Argument(help="A run directory.")]) -> None:
    """Redraw the plots of a run from its last checkpoint into RUN_DIR/plots."""
    from vigor.methods.common import write_plots

    run, config, task, data, splits = _final_evaluation(run_dir)
    write_plots(run, config, task, data, splits)
    console.print(f"plots written to {run.plots}")


@demos_app.command("generate")
@user_errors
def demos_generate(
    task: Annotated[str, typer.Argument(help="planar-reacher, panda-reacher, box-pusher")],
    out: Annotated[Path, typer.Option(help="Dataset file to write (.npz).")],
    contexts: Annotated[
        int | None, typer.Option(help="Number of contexts (default: the built-in dataset's).")
    ] = None,
    demo_contexts: Annotated[int | None, typer.Option(help="Contexts with demonstrations.")] = None,
    demos: Annotated[int | None, typer.Option(help="Demonstrations per context.")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed (default: the built-in dataset's).")] = None,
) -> None:
    """Generate synthetic expert demonstrations for TASK (the built-in dataset with the defaults)."""
    from vigor.demos import save_dataset
    from vigor.demos.builtin import BUILTIN_SEED, builtin_dataset
    from vigor.tasks import get_task

    _threads()
    task_ = get_task(task)
    layout = task_.builtin_layout
    contexts = layout[0] if contexts is None else contexts
    demo_contexts = layout[1] if demo_contexts is None else demo_contexts
    demos = layout[2] if demos is None else demos
    if demo_contexts > contexts or min(contexts, demo_contexts, demos) < 1:
        raise UserError("--demo-contexts must be between 1 and --contexts, --demos at least 1")
    dataset = builtin_dataset(task_, contexts, demo_contexts, demos, BUILTIN_SEED if seed is None else seed)
    save_dataset(dataset, out)
    console.print(f"wrote {out}: {demo_contexts} contexts x {demos} demonstrations of {task}")


@demos_app.command("import-original")
@user_errors
def demos_import_original(
    directory: Annotated[Path, typer.Argument(help="The original repository's data folder of the task.")],
    task: Annotated[str, typer.Option(help="planar-reacher, panda-reacher")],
    out: Annotated[Path, typer.Option(help="Dataset file to write (.npz).")],
    source: Annotated[
        str, typer.Option(help="'promp' (ProMP fits) or 'raw' (raw demonstrations).")
    ] = "promp",
) -> None:
    """Import the original VIGOR data layout (promp_fits/, raw_demonstrations/) into a dataset file."""
    from vigor.demos import save_dataset
    from vigor.demos.original import import_original
    from vigor.tasks import get_task

    if source not in ("promp", "raw"):
        raise UserError(f"--source {source!r}: choose 'promp' or 'raw'")
    dataset = import_original(directory, get_task(task), source)
    save_dataset(dataset, out)
    C, N = dataset.trajectories.shape[:2]
    console.print(f"wrote {out}: {C} contexts x {N} demonstrations ({source}) of {task}")


@demos_app.command("show")
@user_errors
def demos_show(
    file: Annotated[Path, typer.Argument(help="A dataset .npz file.")],
    plot_file: Annotated[
        Path | None, typer.Option("--plot", help="Where to draw the demonstrations.")
    ] = None,
) -> None:
    """Summarise a dataset (shapes, expert metrics, versatility) and plot its demonstrations."""
    from vigor.demos.dataset import load_dataset
    from vigor.evaluation import evaluate_expert
    from vigor.plots import plot_demonstrations
    from vigor.tasks import get_task

    _threads()
    dataset = load_dataset(file)
    task = get_task(dataset.task)
    dataset = load_dataset(file, task)
    contexts = dataset.demo_contexts
    table = Table(title=f"{file} ({dataset.task})")
    table.add_column("field")
    table.add_column("value")
    table.add_row("source", dataset.source)
    table.add_row("contexts", str(list(dataset.contexts.shape)))
    table.add_row("contexts with demonstrations", str(len(dataset.demo_context_ids)))
    for name in ("trajectories", "weights", "descriptors"):
        value = getattr(dataset, name)
        table.add_row(name, "-" if value is None else str(list(value.shape)))
    for key, value in evaluate_expert(task, dataset.trajectories, contexts).items():
        table.add_row(f"expert {key}", f"{value:.4f}")
    Console().print(table)
    plot_file = plot_file or file.with_suffix(".png")
    flat = dataset.trajectories.reshape(-1, *dataset.trajectories.shape[2:])
    paths = task.end_effector_path(flat).numpy().reshape(*dataset.trajectories.shape[:2], task.num_steps, -1)
    plot_demonstrations(task, paths, contexts, plot_file, title=f"{dataset.task}: {dataset.source}")
    console.print(f"plot: {plot_file}")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
