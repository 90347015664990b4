"""The vigor command line: train, settings, evaluate, plot, demos, sweep, reproduce.

Bad input (missing or malformed files, wrong shapes, unknown config keys, ...) prints one line naming the
file or option and the problem, and exits with status 2.
"""

from __future__ import annotations

import functools
import sys
import time
import unicodedata
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.table import Table

from vigor import interrupts, names
from vigor.errors import ONE_LINE_ERRORS, RunInterrupted, UserError, exit_status
from vigor.progress import BarProgress, PlainProgress

if TYPE_CHECKING:
    from vigor.config import Config
    from vigor.experiments.spec import SweepSpec
    from vigor.runs import RunDirectory

# Each command imports the parts of the library it runs, in its body: the library imports torch,
# scikit-learn, matplotlib and MuJoCo at the top of its modules, which `vigor --help`, `vigor sweep status`
# and the like never need (tests/test_cli_startup.py). The help names the tasks and methods without
# importing them (vigor.names), and the installed packages' tasks without looking them up (importlib.metadata
# would add about 0.05 s, BENCHMARKS.md); an unknown task's error lists them.
TASK_NAMES = ", ".join(names.BUILTIN_TASKS) + " or an installed task"
METHOD_NAMES = "|".join(names.METHODS) + " or an installed method"

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__.splitlines()[0])
demos_app = typer.Typer(no_args_is_help=True, help="Generate, import and inspect demonstration datasets.")
app.add_typer(demos_app, name="demos")
#: a note is one line, however long; no markup: paths and values are the user's ("runs/[x]" stays as typed)
console = Console(stderr=True, soft_wrap=True, markup=False)


def printable(text: str) -> str:
    """``text`` with control and format characters (terminal escapes, bidirectional overrides such as
    U+202E) escaped, so that a value echoed in an error cannot rewrite the user's terminal."""
    return "".join(
        char.encode("unicode_escape").decode("ascii") if unicodedata.category(char) in ("Cc", "Cf") else char
        for char in text
    )


def user_errors(command):
    """Turn :class:`UserError` into one line on stderr and exit status 2, :class:`NumericalFailure` into one
    line and 1, and a run stopped by a signal into one line and 128 + the signal's number (the shell's)."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except ONE_LINE_ERRORS as error:
            print(f"error: {printable(str(error))}", file=sys.stderr)
            raise typer.Exit(exit_status(error)) from None
        except RunInterrupted as stop:
            print(f"stopped: {stop}", file=sys.stderr)
            raise typer.Exit(128 + stop.signal_number) from None
        except KeyboardInterrupt:  # Ctrl-C outside a run's safe points: start-up, reading, evaluation
            interrupts.report()
            raise typer.Exit(interrupts.EXIT_STATUS) from None

    return wrapper


def _threads(threads: int | None = None) -> None:
    """torch's threads (``--threads``, else OMP_NUM_THREADS, else every core) and a malloc that keeps freed
    memory, for the commands that compute."""
    from vigor.machine import thread_count, wait_briefly

    # before torch loads OpenMP, which reads (and complains about) the variables
    count = thread_count(threads)
    wait_briefly()
    from vigor.runtime import configure_threads, keep_freed_memory

    configure_threads(count)
    keep_freed_memory()


@app.command()
@user_errors
def train(
    task: Annotated[
        str | None, typer.Argument(help=f"The task: {TASK_NAMES} (not needed with --resume).")
    ] = None,
    method: Annotated[
        str | None, typer.Option(help=f"Learning method: {METHOD_NAMES} (default vigor).")
    ] = None,
    demos: Annotated[str | None, typer.Option(help="'builtin' (default) or a dataset .npz file.")] = None,
    config: Annotated[Path | None, typer.Option(help="YAML file with config overrides.")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override a config key: key=value.")] = None,
    seed: Annotated[int | None, typer.Option(help="Random seed (default 0).")] = None,
    iterations: Annotated[
        int | None, typer.Option(help="Iterations (the paper's by default; not BC's epochs, GAIL's steps).")
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Run directory (default runs/TASK-METHOD-seedN-TIME).")
    ] = None,
    resume: Annotated[Path | None, typer.Option(help="Continue the run in this directory.")] = None,
    max_memory: Annotated[
        float | None, typer.Option(help="GiB the run may use (default: 80% of the memory available).")
    ] = None,
    threads: Annotated[
        int | None, typer.Option(help="torch threads (default: OMP_NUM_THREADS, else every core).")
    ] = None,
) -> None:
    """Train METHOD on TASK and write a run directory (config, metrics, summary, checkpoints, plots)."""
    _threads(threads)
    from vigor.config import apply_overrides
    from vigor.runs import RunDirectory
    from vigor.settings import packaged_config, read_run_config, resolve_config, task_facts

    _check_arguments(method=method, demos=demos, out=out, resume=resume)
    if resume is not None:
        fixed = {"--config": config, "--set": set_, "--seed": seed, "--demos": demos, "--out": out}
        # `is not None`: --seed 0 is given too (typer gives a --set never used as None or [])
        given = [name for name, value in fixed.items() if value is not None and value != []]
        if given:
            raise UserError(
                f"--resume {resume}: {given[0]} cannot change a run on resume (it continues as configured; "
                "only --iterations, --max-memory and --threads can be given)"
            )
        run = RunDirectory(resume)
        resolved = read_run_config(run)
        for name, given, recorded in (("task", task, resolved.task), ("method", method, resolved.method)):
            if given is not None and given != recorded:
                raise UserError(f"{resume}: is a {resolved.task}/{resolved.method} run, not {name} {given}")
        _check_length(resolved.method, iterations)
        if iterations is not None:
            apply_overrides(resolved, {"iterations": iterations}, "--iterations")
        if not (run.checkpoints / "state.pt").exists():
            console.print(f"note: {resume} has no checkpoint yet; the run starts from its first iteration")
    else:
        if task is None:
            raise UserError("name the TASK to train on, or --resume a run directory")
        method = "vigor" if method is None else method
        _check_length(method, iterations)
        resolved = resolve_config(
            task_facts(task).name, method, config, set_, seed=seed, iterations=iterations,
            data={"demos": demos} if demos not in (None, "builtin") else None,
        )  # fmt: skip
        if resolved.data.demos != "builtin":  # resume, evaluate and plot may run elsewhere (as a spec's)
            absolute = str(Path(resolved.data.demos).expanduser().absolute())
            apply_overrides(resolved, {"data": {"demos": absolute}}, "--demos")
        if packaged_config(task, method) is None:
            paper = " (the Planar Reacher's paper values)" if method in names.METHODS else ""
            console.print(f"note: {task} ships no config for {method}; the method's defaults apply{paper}")
        if out is None:
            out = Path("runs") / f"{task}-{method}-seed{resolved.seed}-{time.strftime('%Y%m%d-%H%M%S')}"
        run = RunDirectory(out)
        run.create()
    _train_with_progress(resolved, run, resume is not None, max_memory)


def _check_length(method: str, iterations: int | None) -> None:
    """``--iterations`` of a method whose length is another setting (BC's epochs, GAIL's steps)."""
    length = names.method_facts(method).training
    if iterations is not None and length != "iterations":  # it would be ignored
        raise UserError(f"--iterations: {method} trains for {length} (a new run takes --set {length}=N)")


def _check_arguments(**values: str | Path | None) -> None:
    """An option given as an empty string is one line naming it (an empty ``--method`` used to train VIGOR),
    and so is an ``--out`` of the working directory itself (an empty ``--out`` is one: typer reads "" as
    ".", which wrote the run's files among the user's)."""
    for name, value in values.items():
        if isinstance(value, str) and not value.strip():
            raise UserError(f"--{name}: empty")
        if name == "out" and isinstance(value, Path) and value == Path("."):
            raise UserError("--out: empty or the working directory itself; name a run directory")


def _train_with_progress(resolved: Config, run: RunDirectory, resume: bool, max_memory: float | None) -> None:
    """Train with a progress bar on stderr (plain lines when stderr is no terminal), then print the
    summary table. A refused run leaves no directory behind that this command made for it."""
    from vigor.methods import METHODS
    from vigor.runner import train as train_run

    unit = METHODS[resolved.method].progress_unit
    name = f"{resolved.method} {resolved.task}"
    progress = None
    try:
        progress = BarProgress(console, name, unit) if console.is_terminal else PlainProgress(name, unit)
        summary = train_run(resolved, run, resume=resume, progress=progress, max_memory_gib=max_memory)
    except ONE_LINE_ERRORS:
        run.remove_if_unused()
        raise
    finally:
        if progress is not None:
            progress.stop()
    _print_summary(summary)
    console.print(f"run directory: {run.path}")


def _print_summary(summary: dict) -> None:
    from vigor.runner import summary_table

    header, rows = summary_table(summary)
    table = Table(
        "split", *header, title=f"{summary['method']} on {summary['task']} (seed {summary['seed']})"
    )
    for row in rows:
        table.add_row(*row)
    Console().print(table)


@app.command()
@user_errors
def settings(
    task: Annotated[str, typer.Argument(help=f"The task: {TASK_NAMES}.")] = "planar-reacher",
    method: Annotated[str, typer.Option(help=f"Learning method: {METHOD_NAMES}.")] = "vigor",
) -> None:
    """List every setting of METHOD on TASK: its type, the values it accepts, and the resolved value."""
    from vigor.config import settings_table
    from vigor.settings import resolve_config, task_facts

    table = Table(title=f"settings of {method} on {task} (--set key=value)")
    for column in ("key", "type", "valid values", "value"):
        table.add_column(column)
    resolved = resolve_config(task, method)
    for key, kind, valid, value in settings_table(resolved):
        if key == "descriptor":
            kind, valid = "choice", ", ".join(task_facts(task).descriptors)
        table.add_row(key, kind, valid, value)
    Console(width=None if sys.stdout.isatty() else 160).print(table)


@app.command()
@user_errors
def evaluate(
    run_dir: Annotated[Path, typer.Argument(help="A run directory.")],
    samples: Annotated[int | None, typer.Option(help="Evaluation samples per component.")] = None,
) -> None:
    """Re-evaluate the final policies of a run and print the summary (summary.json is not changed)."""
    _threads()
    from vigor.methods.driver import build_summary
    from vigor.runner import evaluate_run
    from vigor.runs import RunDirectory

    config, task, data, splits = evaluate_run(RunDirectory(run_dir), samples)
    _print_summary(build_summary(config, task, data, splits))


@app.command()
@user_errors
def plot(run_dir: Annotated[Path, typer.Argument(help="A run directory.")]) -> None:
    """Redraw the plots of a run from its last checkpoint into RUN_DIR/plots."""
    _threads()
    from vigor.methods.driver import write_plots
    from vigor.runner import evaluate_run
    from vigor.runs import RunDirectory

    run = RunDirectory(run_dir)
    config, task, data, splits = evaluate_run(run)
    write_plots(run, config, task, data, splits)
    console.print(f"plots written to {run.plots}")


@demos_app.command("generate")
@user_errors
def demos_generate(
    task: Annotated[str, typer.Argument(help=f"The task: {TASK_NAMES}.")],
    out: Annotated[Path, typer.Option(help="Dataset file to write (.npz).")],
    contexts: Annotated[
        int | None, typer.Option(help="Number of contexts (default: the built-in dataset's).")
    ] = None,
    demo_contexts: Annotated[int | None, typer.Option(help="Contexts with demonstrations.")] = None,
    demos: Annotated[int | None, typer.Option(help="Demonstrations per context.")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed (default: the built-in dataset's).")] = None,
) -> None:
    """Generate synthetic expert demonstrations for TASK (the built-in dataset with the defaults)."""
    _threads()
    from vigor.demos import save_dataset
    from vigor.demos.builtin import BUILTIN_SEED, builtin_dataset, check_generated_counts
    from vigor.tasks import get_task, task_spec

    task_, given = get_task(task), (contexts, demo_contexts, demos)
    layout = task_spec(task).builtin.layout
    check_generated_counts(task_, *(d if g is None else g for g, d in zip(given, layout, strict=True)), seed)
    # the counts not given stay None: with none given and no seed, the built-in dataset itself (which may
    # be a packaged file: the Box Pusher's six demonstration contexts of it), as --demos builtin reads it
    dataset = builtin_dataset(task_, *given, BUILTIN_SEED if seed is None else seed)
    save_dataset(dataset, out)
    shown, count = dataset.trajectories.shape[:2]
    console.print(f"wrote {out}: {shown} contexts x {count} demonstrations of {task}")


@demos_app.command("import-original")
@user_errors
def demos_import_original(
    directory: Annotated[Path, typer.Argument(help="The original repository's data folder of the task.")],
    task: Annotated[str, typer.Option(help="The task whose original data the folder holds.")],
    out: Annotated[Path, typer.Option(help="Dataset file to write (.npz).")],
    source: Annotated[
        str, typer.Option(help="'promp' (ProMP fits) or 'raw' (raw demonstrations).")
    ] = "promp",
) -> None:
    """Import the original VIGOR data layout (promp_fits/, raw_demonstrations/) into a dataset file."""
    from vigor.demos import save_dataset
    from vigor.demos.original import import_original
    from vigor.tasks import get_task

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
    _threads()
    from vigor.plots import check_figure_path
    from vigor.runner import describe_dataset, plot_dataset

    if plot_file is not None:
        check_figure_path(plot_file)  # before the work, not after the table
    dataset, task, rows = describe_dataset(file)
    table = Table("field", "value", title=f"{file} ({dataset.task})")
    for row in rows:
        table.add_row(*row)
    Console().print(table)
    plot_file = plot_file or file.with_suffix(".png")
    plot_dataset(dataset, task, plot_file)
    console.print(f"plot: {plot_file}")


@app.command()
@user_errors
def sweep(
    spec: Annotated[
        str, typer.Argument(help="A sweep spec file or shipped name; 'status SPEC' for its table.")
    ],
    status_of: Annotated[
        str | None, typer.Argument(metavar="[SPEC]", help="With 'status': the spec.")
    ] = None,
    jobs: Annotated[int | None, typer.Option(help="Local worker processes (default: the cores).")] = None,
    launcher: Annotated[str, typer.Option(help="local (a process pool) or slurm (submitit).")] = "local",
    out: Annotated[Path | None, typer.Option(help="Output root (default: the spec's out).")] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="List the runs to do; start none.")] = False,
    only: Annotated[
        list[str] | None,
        typer.Option(
            help="Only the runs whose id matches this glob (e.g. 'box-pusher/vigor/*'); repeatable."
        ),
    ] = None,
    partition: Annotated[str | None, typer.Option(help="Slurm partition.")] = None,
    time_min: Annotated[int | None, typer.Option(help="Slurm time limit per job, minutes.")] = None,
    mem_gb: Annotated[int | None, typer.Option(help="Slurm memory per job, GB.")] = None,
    cpus_per_task: Annotated[int | None, typer.Option(help="Slurm CPUs per job.")] = None,
) -> None:
    """Run a sweep (tasks x methods x seeds x variants): skip done runs, resume killed ones, record failures.

    `vigor sweep status SPEC` prints every run's state: done, running, resumable, failed, damaged, stale,
    pending.
    """
    from vigor.experiments import sweep as sweeps
    from vigor.experiments.spec import load_spec, select_runs

    if spec == "status":
        if status_of is None:
            raise UserError("vigor sweep status: name the SPEC")
        # the states need only the runs' files: a run's config resolves when its state needs it (done or
        # stale), so a fresh sweep's table never imports a method
        _sweep_status(select_runs(load_spec(status_of, out, resolve=False), only))
        return
    if status_of is not None:
        raise UserError(
            f"vigor sweep: unexpected argument {status_of!r} (did you mean 'status {status_of}'?)"
        )
    if launcher not in ("local", "slurm"):
        raise UserError(f"--launcher {launcher}: expected local or slurm")
    slurm_options = {"--partition": partition, "--time-min": time_min, "--mem-gb": mem_gb,
                     "--cpus-per-task": cpus_per_task}  # fmt: skip
    given = [name for name, value in slurm_options.items() if value is not None]
    if launcher == "local" and given:  # a forgotten --launcher slurm would run the grid on this machine
        raise UserError(f"{given[0]}: a Slurm option; add --launcher slurm (or drop it to run here)")
    if launcher == "slurm" and jobs is not None:
        raise UserError("--jobs: a local option; Slurm runs each run as its own job (--cpus-per-task)")
    if jobs is not None and jobs < 1:
        raise UserError(f"--jobs {jobs}: must be at least 1")
    loaded = select_runs(load_spec(spec, out), only)
    states = sweeps.states(loaded)
    todo = sweeps.todo(loaded, states)
    console.print(f"{loaded.name}: {len(loaded.runs)} runs, {len(todo)} to do, output {loaded.out}")
    if dry_run:  # one write: a console.print per run takes seconds for thousands of runs
        print("".join(f"  {run.id}  ({states[run.id]})\n" for run in todo), end="", file=sys.stderr)
        return
    if launcher == "slurm":
        from vigor.experiments import slurm
        from vigor.experiments.spec import parse_slurm

        given = {
            "partition": partition,
            "time_min": time_min,
            "mem_gb": mem_gb,
            "cpus_per_task": cpus_per_task,
        }
        settings = slurm.slurm_settings(loaded, parse_slurm(given, "--launcher slurm"))
        submitted = slurm.submit_slurm(loaded, settings, todo)
        console.print(f"submitted {len(submitted)} jobs: " + " ".join(job.job_id for job in submitted))
        return
    outcomes = sweeps.run_local(loaded, jobs, lambda run, event: console.print(f"{run.id}: {event}"))
    failed = [run_id for run_id, outcome in outcomes.items() if outcome.startswith("failed")]
    _sweep_status(loaded)
    if failed:
        raise UserError(
            f"{len(failed)} of {len(outcomes)} runs failed (logs in {sweeps.bookkeeping(loaded.out)})"
        )


@app.command()
@user_errors
def reproduce(
    figure: Annotated[
        str, typer.Argument(help="figure6, figure7, figure9-11 or ablations-<planar|panda>-<vigor|drex>.")
    ],
    sweep_dir: Annotated[
        Path | None, typer.Option(help="The sweep's output root (default: the spec's).")
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Folder for the PNG and CSV (default SWEEP_DIR/figures).")
    ] = None,
) -> None:
    """Draw one of the paper's figures from a sweep's runs (PNG, and its numbers as CSV)."""
    if sweep_dir is not None and not sweep_dir.is_dir():  # a typo would otherwise draw an empty figure
        problem = "is not a folder" if sweep_dir.exists() else "no such folder"
        raise UserError(f"--sweep-dir {sweep_dir}: {problem} (the output root of a sweep)")
    if out is not None and out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: is not a folder (where the PNG and CSV go)")
    from vigor.experiments import figures  # matplotlib and the methods: after the checks of the arguments

    drawn = figures.reproduce(figure, sweep_dir, out)
    console.print(f"figure: {drawn.png}\nnumbers: {drawn.csv}")
    if drawn.missing:
        count = len(drawn.missing)
        runs = "1 run is" if count == 1 else f"{count} runs are"
        console.print(f"note: {runs} not done: {', '.join(drawn.missing)}")
    if drawn.note:
        console.print(f"note: {drawn.note}")


def _sweep_status(spec: SweepSpec) -> None:
    """Print every run's state, test success and note: a table, or plain columns for a sweep of more than
    ``sweeps.TABLE_ROWS`` runs (rich measures every cell: 4 s for 10,000 runs)."""
    from rich.text import Text

    from vigor.experiments import sweep as sweeps

    reports = sweeps.reports(spec)
    counts = {state: sum(r.state == state for r in reports.values()) for state in sweeps.STATES}
    title = f"{spec.name}: " + ", ".join(f"{n} {state}" for state, n in counts.items() if n)
    rows = [[printable(cell) for cell in sweeps.status_row(spec, run, reports[run.id])] for run in spec.runs]
    if len(rows) > sweeps.TABLE_ROWS:
        print(title, sweeps.columns(["run", "state", "test success", "note"], rows), sep="\n")
        return
    table = Table("run", "state", "test success", "note", title=title)
    for row in rows:
        table.add_row(*(Text(cell) for cell in row))  # Text: a note's brackets are no markup
    Console(width=None if sys.stdout.isatty() else 160).print(table)


def main() -> None:
    """The ``vigor`` command: the typer app, with a Ctrl-C outside a run's safe points (start-up, reading
    files, evaluation) as one line and exit status 130 whenever it comes (vigor.interrupts)."""
    interrupts.install()
    try:
        app()
    except KeyboardInterrupt:
        interrupts.report()
        raise SystemExit(interrupts.EXIT_STATUS) from None
    except SystemExit as end:  # typer turns an interrupt outside the commands into a silent exit 130
        if end.code == interrupts.EXIT_STATUS and interrupts.interrupted():
            interrupts.report()
        raise
    finally:
        interrupts.finish()


if __name__ == "__main__":
    main()
