"""``vigor reproduce FIGURE``: the paper's figures drawn from the runs of a sweep, with the numbers as CSV.

* ``figure6`` / ``figure11``: test success per method (mean over seeds, the spread as the standard
  deviation, every seed as a dot), one panel per task, and the panels a task adds
  (``TaskSpec.comparison_panels``: the Box Pusher's train distance to target).
* ``figure7``: end-effector traces on test contexts of VIGOR's and EM+D-REX's components (means bordered,
  samples thin) from the lowest done seed of each, per task and variant of the sweep that has a run of
  either, on the tasks whose traces it draws (``TaskSpec.trace_figure``: the reachers);
* ``figure9`` / ``figure10``: the figures a task draws itself (``TaskSpec.paper_figures``: the Box
  Pusher's final box poses against the targets, and planned against executed rod paths) of VIGOR's
  lowest done seed (of the default variant where it has one);
* ``ablations-<task>-<method>`` (Figures 12-15): one bar per variant, split into the ranked components
  (rank 1, the best component, darkest; the mean over seeds of each rank), the best component marked by
  a black line; VIGOR's own setting blue, EM+D-REX's orange, the ablations grey, as in the paper.

Every figure groups the runs by their coordinates (:data:`GROUPED_BY`: one bar, or one row of traces, per
task, method and variant) and averages over seeds only: a sweep's variants are never pooled. The labels
and colours of the methods are their declarations (:data:`vigor.names.METHOD_FACTS`).

Figures 6, 11 and 12-15 read only ``summary.json`` files; figures 7, 9 and 10 re-evaluate the final
checkpoint of the run they draw (``vigor.runner.evaluate_run``, the evaluation of its last iteration).
A run that is not done is named on the figure, in the CSV
(``missing`` rows) and in the returned list, never silently dropped. A figure whose runs differ from the
paper's settings (:func:`settings_note`) says so in a footnote, in the CSV (a ``settings_note`` row) and
in the returned :attr:`Figure.note`.
"""

from __future__ import annotations

import csv
import shutil
import statistics
import tempfile
import textwrap
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import to_rgb

from vigor import names
from vigor.errors import UserError, writing
from vigor.experiments.records import recorded_spec
from vigor.experiments.spec import SweepRun, SweepSpec, load_spec, shipped_specs
from vigor.experiments.sweep import summaries
from vigor.plots import save_figure
from vigor.runner import evaluate_run
from vigor.runs import RunDirectory
from vigor.settings import resolve_config
from vigor.tasks import PaperFigure, task_spec

#: The shipped spec whose runs a figure draws, where it is not the figure's own name.
FIGURE_SPECS = {"figure7": "figure6", "figure9": "figure11", "figure10": "figure11"}

#: The coordinates a figure groups the runs by: one bar (or row of traces) per group, the mean over its
#: seeds, never over its variants.
GROUPED_BY = ("task", "method", "variant")
#: The methods Figure 7 compares (one row of traces each, in this order).
TRACE_METHODS = ("vigor", "drex")
#: The method whose runs the figures a task draws itself show (Figures 9 and 10).
TASK_FIGURE_METHOD = "vigor"
#: The settings of the data section a figure compares with the paper's, besides the method's training
#: length (``MethodFacts.training``).
COMPARED_DATA = ("data.num_train_contexts", "data.num_test_contexts", "data.demos_per_context")
#: How many groups of runs off the paper's settings a footnote names before "and N more".
NOTE_ENTRIES = 3


@dataclass
class Figure:
    """What ``vigor reproduce`` wrote: the PNG, the CSV, the runs it misses and its footnote on the runs
    that differ from the paper's settings (empty when none does)."""

    png: Path
    csv: Path
    missing: list[str]
    note: str = ""


def figure_names() -> list[str]:
    """Every figure ``vigor reproduce`` draws (one per shipped spec it knows how to draw)."""
    return [*(name for name in shipped_specs() if _drawer(name) is not None), *FIGURE_SPECS]


def reproduce(name: str, sweep_dir: Path | None = None, out: Path | None = None) -> Figure:
    """Draw figure ``name`` from the runs a sweep made under ``sweep_dir`` (default: the shipped spec's
    output root) into ``out`` (default ``<sweep dir>/figures``). The runs are those of the spec that made
    the sweep (noted in ``<sweep dir>/.sweep/sweep.json``; e.g. a copy of ``figure6`` on human data; where
    several specs ran there, the one named ``name``), else the shipped spec's."""
    drawer = _drawer(name)
    if drawer is None:
        raise UserError(f"no figure {name!r}; choose from {', '.join(figure_names())}")
    shipped = FIGURE_SPECS.get(name, name)
    root = Path(sweep_dir) if sweep_dir is not None else load_spec(shipped, resolve=False).out
    made_by = recorded_spec(root, shipped)
    spec = load_spec(made_by, root) if made_by is not None else load_spec(shipped, sweep_dir)
    folder = Path(out) if out is not None else spec.out / "figures"
    done = summaries(spec)
    # an empty chart with exit status 0 would hide a wrong folder (looked for only when nothing is done)
    if (
        not done
        and not (spec.out / ".sweep").exists()
        and not any(run.directory.exists() for run in spec.runs)
    ):
        raise UserError(
            f"{spec.out}: holds none of the {len(spec.runs)} runs of {spec.name}, so there is nothing to "
            "draw (is it the output root of a sweep?)"
        )
    with writing(folder):
        folder.mkdir(parents=True, exist_ok=True)
    missing = [run.id for run in spec.runs if run.id not in done]
    figure = Figure(folder / f"{name}.png", folder / f"{name}.csv", missing)
    if name in FIGURE_SPECS:
        figure.missing = []
        (draw_traces_figure if name == "figure7" else draw_task_figure)(spec, done, figure, name)
    else:
        figure.note = settings_note(spec, (run for run in spec.runs if run.id in done))
        drawer(spec, done, figure)
    return figure


def _drawer(name: str) -> Callable[[SweepSpec, dict, Figure], None] | None:
    if name in ("figure6", "figure11", *FIGURE_SPECS):
        return draw_method_comparison
    if name.startswith("ablations-"):
        return draw_ablations
    return None


def _grouped(spec: SweepSpec) -> dict[tuple[str, ...], list[SweepRun]]:
    """The runs of ``spec`` by their coordinates :data:`GROUPED_BY` (``(task, method, variant)``), in the
    spec's order; a group's runs differ in their seed alone."""
    groups: dict[tuple[str, ...], list[SweepRun]] = {}
    for run in spec.runs:
        groups.setdefault(tuple(getattr(run, name) for name in GROUPED_BY), []).append(run)
    return groups


def _finish(fig, figure: Figure, title: str) -> None:  # noqa: ANN001 - a matplotlib Figure
    """Title, the missing runs at the bottom (grouped: ``task/method/variant: seeds 0 1``) and under them
    the note on the runs off the paper's settings, save, close."""
    fig.suptitle(title, fontsize=10)
    notes = [("missing runs: ", _missing_note(figure.missing), "#b00000"), ("", figure.note, "#404040")]
    height = 0.01
    for prefix, note, colour in reversed([note for note in notes if note[1]]):
        lines = textwrap.wrap(note, 150, break_on_hyphens=False)  # run ids have hyphens
        fig.text(0.01, height, prefix + "\n".join(lines), fontsize=6, color=colour, va="bottom")
        height += 0.005 + 0.025 * len(lines)
    bottom = height + 0.015 if height > 0.01 else 0.0
    fig.tight_layout(rect=(0, bottom, 1, 0.95))
    save_figure(fig, figure.png, dpi=130)


def _missing_note(missing: list[str]) -> str:
    """The missing runs grouped: ``task/method/variant: seeds 0 1; ...`` (another entry as it is)."""
    seeds: dict[str, list[str]] = {}
    for run_id in missing:
        group, seed = run_id.rsplit("/", 1)
        if seed.startswith("seed"):
            seeds.setdefault(f"{group}: seeds", []).append(seed.removeprefix("seed"))
        else:
            seeds[run_id] = []
    return "; ".join(" ".join([group, *found]) for group, found in seeds.items())


def draw_method_comparison(spec: SweepSpec, done: dict[str, dict], figure: Figure) -> None:
    """Figures 6 and 11: test success per method and variant (one bar each: a sweep's variants are never
    pooled), mean and spread over seeds, one panel per task."""
    groups = _grouped(spec)
    tasks = list(dict.fromkeys(task for task, _, _ in groups))
    panels = [(task, "success_rate", "test") for task in tasks]
    panels += [(task, *panel) for task in tasks for panel in task_spec(task).comparison_panels]
    fig, axes = plt.subplots(1, len(panels), figsize=(max(7.0, 5.2 * len(panels)), 4.8), squeeze=False)
    rows = []
    for ax, (task, metric, split) in zip(axes[0], panels, strict=True):
        labels: list[str] = []
        for method, variant in ((method, variant) for t, method, variant in groups if t == task):
            runs = groups[(task, method, variant)]
            for key, mode in _modes(done, runs, split, metric):
                labels.append(_label(method, variant) + (f"\n{mode}" if mode else ""))
                # a done run without the metric is missing from the bar too, never silently dropped
                have = {run.id: done[run.id] for run in runs if key in done.get(run.id, {}).get(split, {})}
                values = [_number(summary[split][key]) for summary in have.values()]
                row = _method_bar(ax, len(labels) - 1, values, runs, have, method, mode == "sampled")
                rows.append({"task": task, "method": method, "variant": variant, "split": split,
                             "metric": key, **row})  # fmt: skip
        ax.set_xticks(range(len(labels)), labels, rotation=35, ha="right", fontsize=8)
        ax.set_title(f"{task}: {split} {metric.replace('_', ' ')}")
        if metric == "success_rate":
            ax.set_ylim(0, 1.05)
        ax.grid(axis="y", alpha=0.3)
    title = f"{spec.name}: mean over seeds (bars), standard deviation, seeds (dots)"
    if any(str(row["metric"]).endswith(tuple(_MODE_PAIRS)) for row in rows):
        title += "\nstate-action methods: mean-action and sampled-action (hatched) episodes side by side"
    _finish(fig, figure, title)
    _write_csv(figure, rows)


def _label(method: str, variant: str) -> str:
    """A bar's label: the method's declared label (as the paper writes it), and the variant unless it is
    the default."""
    name = names.method_facts(method).label
    return name if variant == "default" else f"{name} ({variant})"


def _number(value: float | None) -> float:
    """A metric of a ``summary.json``: ``null`` where the run's value was not finite (``non_finite``),
    drawn and written as NaN (a mean over it is NaN: the figure shows the run diverged, never drops it)."""
    return float("nan") if value is None else value


def _method_bar(
    ax, x: int, values: list[float], runs: list[SweepRun], done: dict, method: str, hatched: bool
) -> dict:  # noqa: ANN001 - an Axes
    """One bar of Figures 6 and 11 at ``x``: the mean of ``values`` over seeds, their standard deviation,
    every seed as a dot, and how many of ``runs`` are missing (not in ``done``, the runs that gave a value);
    returns the CSV row's numbers."""
    absent = [run.id for run in runs if run.id not in done]
    mean = statistics.mean(values) if values else float("nan")
    spread = statistics.stdev(values) if len(values) > 1 else 0.0
    colour = names.method_facts(method).colour
    hatch = "//" if hatched else None
    ax.bar(x, mean if values else 0.0, yerr=spread, color=colour, alpha=0.85, capsize=3, hatch=hatch)
    ax.scatter(np.full(len(values), x), values, s=10, color="black", zorder=3)
    if absent:
        ax.text(x, 0.02, f"{len(absent)} missing", rotation=90, fontsize=7, ha="center", color="#b00000")
    return {"runs_done": len(values), "runs_missing": len(absent), "mean": mean, "std": spread,
            "values": " ".join(f"{v:.4f}" for v in values)}  # fmt: skip


#: The evaluation modes a state-action method reports (``vigor.methods.state_action``): the suffix of the
#: mode beside the headline, and what each of the two is.
_MODE_PAIRS = {"sampled": ("mean action", "sampled"), "mean_action": ("sampled", "mean action")}


def _modes(done: dict[str, dict], runs: list[SweepRun], split: str, metric: str) -> list[tuple[str, str]]:
    """``(summary key, mode label)`` of each bar of a method: one (no label) for a method with one
    evaluation mode; the headline and the other mode for the state-action methods, which report both."""
    entries = [done[run.id][split] for run in runs if run.id in done]
    for suffix, (headline, other) in _MODE_PAIRS.items():
        if any(f"{metric}_{suffix}" in entry for entry in entries):
            return [(metric, headline), (f"{metric}_{suffix}", other)]
    return [(metric, "")]


def draw_ablations(spec: SweepSpec, done: dict[str, dict], figure: Figure) -> None:
    """Figures 12-15: per variant, the ranked components' test success (mean over seeds of each rank)."""
    groups = _grouped(spec)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.55 * len(groups) + 2), 4.4))
    rows = []
    labels = []
    several_methods = len({method for _, method, _ in groups}) > 1
    for x, ((task, method, variant), runs) in enumerate(groups.items()):
        ranked = [sorted(map(_number, done[run.id]["test"]["success_rate_per_component"]), reverse=True)
                  for run in runs if run.id in done]  # fmt: skip
        labels.append(f"{names.method_facts(method).label} {variant}" if several_methods else variant)
        colour = names.method_facts(method).colour if variant == "default" else names.GREY
        absent = len(runs) - len(ranked)
        if ranked:
            depth = min(len(r) for r in ranked)
            per_rank = np.array([r[:depth] for r in ranked]).mean(axis=0)  # [K] best first
            draw_ranked_bar(ax, x, per_rank, colour)
            rows.append({"task": task, "method": method, "variant": variant, "runs_done": len(ranked),
                         "runs_missing": absent, "best": per_rank[0],
                         "ranked_components": " ".join(f"{v:.4f}" for v in per_rank)})  # fmt: skip
        else:
            rows.append({"task": task, "method": method, "variant": variant, "runs_done": 0,
                         "runs_missing": absent, "best": float("nan"), "ranked_components": ""})  # fmt: skip
        if absent:
            ax.text(x, 0.02, f"{absent} missing", rotation=90, fontsize=7, ha="center", color="#b00000")
    ax.set_xticks(range(len(labels)), labels, rotation=45, ha="right")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("test success rate")
    ax.grid(axis="y", alpha=0.3)
    _finish(fig, figure, f"{spec.name}: ranked components (best: black line), mean over seeds")
    _write_csv(figure, rows)


def draw_ranked_bar(ax, x: float, per_rank: np.ndarray, colour: str) -> None:  # noqa: ANN001 - an Axes
    """One bar of Figures 12-15 at ``x``: the ranked components' success rates ``per_rank`` [K] (best
    first) as segments, the best one marked by a black line.

    The segments are overlapping bars from 0: the best (tallest) at the back in the full colour, each
    lower rank in front of it in a lighter shade, so that the segment of rank k spans the success rates
    of ranks k+1 to k.
    """
    depth = len(per_rank)
    for rank in range(depth):
        ax.bar(x, per_rank[rank], color=_lighter(colour, rank / depth), edgecolor="white", linewidth=0.5)
    ax.hlines(per_rank[0], x - 0.4, x + 0.4, color="black", linewidth=1.5)


def _lighter(colour: str, amount: float) -> tuple[float, float, float]:
    """``colour`` mixed with white: 0 is the colour itself, 1 white (opaque, unlike alpha, whose
    overlapping bars would blend)."""
    rgb = np.array(to_rgb(colour))
    return tuple(rgb + (1.0 - rgb) * amount)


def _lowest_done_seed(
    spec: SweepSpec, done: dict, task: str, method: str, variant: str | None = None
) -> SweepRun | None:
    """The done run of ``task``/``method``/``variant`` with the lowest seed (None: none is done); without
    a variant, of the default variant where one of it is done, else of the first such variant of the spec."""
    runs = [run for run in spec.runs if (run.task, run.method) == (task, method) and run.id in done]
    runs = [run for run in runs if variant in (None, run.variant)]
    order = {name: number for number, name in enumerate(dict.fromkeys(run.variant for run in runs))}
    return min(runs, key=lambda run: (run.variant != "default", order[run.variant], run.seed), default=None)


def _component_rows(run: SweepRun, evaluation, count: int) -> list[dict]:  # noqa: ANN001
    metrics = evaluation.component_metrics
    return [{"run": run.id, "context": c, "component": k,
             **{name: float(values[c, k]) for name, values in metrics.items()}}
            for c in range(count) for k in range(metrics["success_rate"].shape[1])]  # fmt: skip


def _trace_runs(spec: SweepSpec, done: dict, name: str) -> tuple[list[SweepRun], list[str]]:
    """Figure 7's runs and what it lacks: per ``(task, variant)`` of the sweep that has a run of one of
    :data:`TRACE_METHODS` on a task whose traces it draws (``TaskSpec.trace_figure``), the lowest done
    seed of each of those methods, else ``task/method/variant (no seed done)`` (or ``(not in the
    sweep)``). ``UserError`` when there is no such ``(task, variant)``, or no run of one is done."""
    methods = " or ".join(names.method_facts(method).label for method in TRACE_METHODS)
    candidates = dict.fromkeys((r.task, r.variant) for r in spec.runs if r.method in TRACE_METHODS)
    pairs = [(task, variant) for task, variant in candidates if task_spec(task).trace_figure]
    if not pairs:
        own = sorted({task for task, _ in candidates})
        reason = f" ({', '.join(own)}: drawn in the task's own figures)" if own else ""
        raise UserError(f"{name}: {spec.name} has no {methods} run on a task whose traces it draws{reason}")
    present = {(run.task, run.method, run.variant) for run in spec.runs}
    runs, missing = [], []
    for task, variant in pairs:
        for method in TRACE_METHODS:
            run = _lowest_done_seed(spec, done, task, method, variant)
            if run is not None:
                runs.append(run)
            else:
                why = "no seed done" if (task, method, variant) in present else "not in the sweep"
                missing.append(f"{task}/{method}/{variant} ({why})")
    if not runs:
        raise UserError(f"{name}: no {methods} run of {spec.name} is done yet")
    return runs, missing


def draw_traces_figure(spec: SweepSpec, done: dict, figure: Figure, name: str) -> None:
    """Figure 7: per task and variant (:func:`_trace_runs`), a row of test contexts for VIGOR and one
    for EM+D-REX."""
    runs, figure.missing = _trace_runs(spec, done, name)
    figure.note = settings_note(spec, runs)
    columns, rows = 3, []
    fig = plt.figure(figsize=(3.3 * columns, 3.3 * len(runs)))
    for row, run in enumerate(runs):
        config, task_object, data, splits = evaluate_run(RunDirectory(run.directory))
        count = min(columns, len(data.test_contexts))
        spec_of_task = task_spec(run.task)
        projection = spec_of_task.plot_projection
        axes = [fig.add_subplot(len(runs), columns, row * columns + i + 1, projection=projection)
                for i in range(count)]  # fmt: skip
        evaluation = splits["test"]
        success = evaluation.component_metrics["success_rate"]
        label = _label(run.method, run.variant)
        titles = [f"{label}, {run.task}, seed {run.seed}\ntest context {i}: success "
                  + " ".join(f"{s:.2f}" for s in success[i]) for i in range(count)]  # fmt: skip
        paths = list(evaluation.sample_paths[:count])
        spec_of_task.draw_policies(
            task_object, axes, paths, evaluation.mean_paths[:count], data.test_contexts[:count], titles
        )
        rows += [{"method": run.method, **r} for r in _component_rows(run, evaluation, count)]
    _finish(fig, figure, "end-effector traces: component means (bordered) and their samples")
    _write_csv(figure, rows)


def _task_figure_run(spec: SweepSpec, done: dict, name: str) -> tuple[SweepRun, PaperFigure]:
    """The run a task's own figure ``name`` draws (:data:`TASK_FIGURE_METHOD`'s lowest done seed, of the
    default variant where it has one) and the task's declaration of it (``TaskSpec.paper_figures``)."""
    declared = [(task, paper) for task in dict.fromkeys(run.task for run in spec.runs)
                for paper in task_spec(task).paper_figures if paper.name == name]  # fmt: skip
    if not declared:
        raise UserError(f"{name}: no task of {spec.name} draws it (a task's TaskSpec.paper_figures)")
    for task, paper in declared:
        run = _lowest_done_seed(spec, done, task, TASK_FIGURE_METHOD)
        if run is not None:
            return run, paper
    wanted = ", ".join(f"{task}/{TASK_FIGURE_METHOD}" for task, _ in declared)
    raise UserError(f"{name}: no {wanted} run of {spec.name} is done yet")


def draw_task_figure(spec: SweepSpec, done: dict, figure: Figure, name: str) -> None:
    """Figures 9 and 10: a task's own figures of VIGOR's test policies (:func:`_task_figure_run`), the
    files it declares kept as ``NAME<suffix>.png``. Its note on the settings is in the CSV alone (the
    task draws the PNGs)."""
    run, paper = _task_figure_run(spec, done, name)
    config, task, data, splits = evaluate_run(RunDirectory(run.directory))
    figure.note = settings_note(spec, [run])
    with tempfile.TemporaryDirectory() as scratch:  # the task's figures, of which this figure keeps its own
        written = []
        for draw in task_spec(run.task).figures:
            written += draw(task, splits["test"], data.test_contexts, Path(scratch), name)
        for part, suffix in paper.files:
            source = next((path for path in written if part in path.name), None)
            if source is None:
                raise UserError(f"{name}: {run.task}'s figures wrote no file named *{part}*")
            with writing(figure.png.with_name(f"{name}{suffix}.png")):
                shutil.move(source, figure.png.with_name(f"{name}{suffix}.png"))
    _write_csv(figure, _component_rows(run, splits["test"], len(data.test_contexts)))


def settings_note(spec: SweepSpec, runs: Iterable[SweepRun]) -> str:
    """The footnote of a figure whose ``runs`` differ from the paper's settings, empty when none does.

    The settings compared are the method's training length (``MethodFacts.training``: ``iterations``,
    ``bc.epochs``) and :data:`COMPARED_DATA`, of each run's ``config.yaml`` against the packaged config of
    its task and method (:func:`vigor.settings.resolve_config` without overrides). One ``config.yaml`` per
    ``task/method/variant`` is read: a done run holds its group's config, the seed aside. A setting that
    the sweep's variants of a method set differently is what they vary (an ablation of the number of train
    contexts), shown by their labels, not a difference. Example: ``runs differ from the paper's settings:
    planar-reacher/vigor iterations 100 (paper 301); and 2 more``.
    """
    varied, papers, entries = _varied_settings(spec), {}, []
    for run in {(run.task, run.method, run.variant): run for run in runs}.values():
        values = RunDirectory(run.directory).read_config_values()
        if (run.task, run.method) not in papers:
            papers[(run.task, run.method)] = resolve_config(run.task, run.method).to_dict()
        paper = papers[(run.task, run.method)]
        keys = [names.method_facts(run.method).training, *COMPARED_DATA]
        keys = [key for key in keys if key not in varied[(run.task, run.method)]]
        differ = [f"{key} {_setting(values, key)} (paper {_setting(paper, key)})"
                  for key in keys if _setting(values, key) != _setting(paper, key)]  # fmt: skip
        if differ:
            where = f"{run.task}/{run.method}" + ("" if run.variant == "default" else f"/{run.variant}")
            entries.append(f"{where} {', '.join(differ)}")
    if not entries:
        return ""
    more = len(entries) - NOTE_ENTRIES
    return (
        "runs differ from the paper's settings: "
        + "; ".join(entries[:NOTE_ENTRIES])
        + (f"; and {more} more" if more > 0 else "")
    )


def _varied_settings(spec: SweepSpec) -> dict[tuple[str, str], set[str]]:
    """Per ``(task, method)`` of the sweep, the keys that its variants' overrides set to different values
    (or that some of its variants set and others not)."""
    overrides: dict[tuple[str, str], list[dict[str, str]]] = {}
    for run in spec.runs:
        pairs = (override.partition("=") for override in run.overrides)
        overrides.setdefault((run.task, run.method), []).append(
            {key.strip(): value.strip() for key, _, value in pairs}
        )
    varied = {}
    for group, variants in overrides.items():
        keys = {key for settings in variants for key in settings}
        varied[group] = {key for key in keys if len({settings.get(key) for settings in variants}) > 1}
    return varied


def _setting(values: dict, key: str) -> object:
    """The value of a dotted ``key`` (``data.num_train_contexts``) in a config's values (None: absent)."""
    for part in key.split("."):
        values = values.get(part) if isinstance(values, dict) else None
    return values


def _write_csv(figure: Figure, rows: list[dict]) -> None:
    """The figure's numbers: its ``rows``, then a ``missing_run`` row per missing run and, for runs off
    the paper's settings, a ``settings_note`` row with the figure's footnote."""
    columns = list(dict.fromkeys(key for row in rows for key in row))
    notes = ["settings_note"] if figure.note else []
    with writing(figure.csv), figure.csv.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=[*columns, "missing_run", *notes], restval="")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: f"{v:.4f}" if isinstance(v, float) else v for k, v in row.items()})
        for run_id in figure.missing:
            writer.writerow({"missing_run": run_id})
        if figure.note:
            writer.writerow({"settings_note": figure.note})
