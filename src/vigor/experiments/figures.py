"""``vigor reproduce FIGURE``: the paper's figures drawn from the runs of a sweep, with the numbers as CSV.

* ``figure6`` / ``figure11``: test success per method (mean over seeds, the spread as the standard
  deviation, every seed as a dot), one panel per task; the Box Pusher adds its train distance to target.
* ``figure7``: end-effector traces on test contexts of VIGOR's and EM+D-REX's components (means bordered,
  samples thin) from the lowest seed of each that is done, per reacher of the ``figure6`` sweep;
* ``figure9`` / ``figure10``: the Box Pusher's final box poses against the targets, and planned against
  executed rod paths, of VIGOR's lowest done seed of the ``figure11`` sweep (the task's own figures);
* ``ablations-<task>-<method>`` (Figures 12-15): one bar per variant, split into the ranked components
  (rank 1, the best component, darkest; the mean over seeds of each rank), the best component marked by
  a black line; VIGOR's own setting blue, EM+D-REX's orange, the ablations grey, as in the paper.

Figures 6, 11 and 12-15 read only ``summary.json`` files; figures 7, 9 and 10 re-evaluate the final
checkpoint of the run they draw (``vigor.runner.evaluate_run``, the evaluation of its last iteration).
A run that is not done is named on the figure, in the CSV
(``missing`` rows) and in the returned list, never silently dropped.
"""

from __future__ import annotations

import contextlib
import csv
import shutil
import statistics
import tempfile
import textwrap
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import to_rgb

from vigor.errors import UserError
from vigor.experiments.spec import SweepRun, SweepSpec, load_spec, shipped_specs
from vigor.experiments.sweep import recorded_spec, summaries
from vigor.runner import evaluate_run
from vigor.runs import RunDirectory
from vigor.tasks import get_task, task_spec

#: The shipped spec whose runs a figure draws, where it is not the figure's own name.
FIGURE_SPECS = {"figure7": "figure6", "figure9": "figure11", "figure10": "figure11"}

#: Method labels as the paper writes them.
LABELS = {"vigor": "VIGOR", "drex": "EM+D-REX", "bc-t": "BC(T)", "bcgmm-t": "BC-GMM(T)", "bc-s": "BC(S)",
          "bcgmm-s": "BC-GMM(S)", "gail": "GAIL"}  # fmt: skip
#: Bar colours of the paper's ablation figures: VIGOR blue, EM+D-REX orange, ablations grey.
METHOD_COLOURS = {"vigor": "#1f77b4", "drex": "#ff7f0e"}
ABLATION_GREY = "#8c8c8c"


@dataclass
class Figure:
    """What ``vigor reproduce`` wrote: the PNG, the CSV and the runs it misses."""

    png: Path
    csv: Path
    missing: list[str]


def figure_names() -> list[str]:
    """Every figure ``vigor reproduce`` draws (one per shipped spec it knows how to draw)."""
    return [*(name for name in shipped_specs() if _drawer(name) is not None), *FIGURE_SPECS]


def reproduce(name: str, sweep_dir: Path | None = None, out: Path | None = None) -> Figure:
    """Draw figure ``name`` from the runs a sweep made under ``sweep_dir`` (default: the shipped spec's
    output root) into ``out`` (default ``<sweep dir>/figures``). The runs are those of the spec that made
    the sweep (noted in ``<sweep dir>/.sweep/sweep.json``; e.g. a copy of ``figure6`` on human data), else
    the shipped spec's."""
    drawer = _drawer(name)
    if drawer is None:
        raise UserError(f"no figure {name!r}; choose from {', '.join(figure_names())}")
    made_by = recorded_spec(Path(sweep_dir)) if sweep_dir is not None else None
    spec = load_spec(made_by or FIGURE_SPECS.get(name, name), sweep_dir)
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
    with _writing(folder):
        folder.mkdir(parents=True, exist_ok=True)
    missing = [run.id for run in spec.runs if run.id not in done]
    figure = Figure(folder / f"{name}.png", folder / f"{name}.csv", missing)
    if name in FIGURE_SPECS:
        figure.missing = []
        (draw_traces_figure if name == "figure7" else draw_box_figure)(spec, done, figure, name)
    else:
        drawer(spec, done, figure)
    return figure


@contextlib.contextmanager
def _writing(target: Path) -> Iterator[None]:
    """An unwritable figure folder or file (no permission, a file in the path, a full disk) is one line."""
    try:
        yield
    except OSError as error:
        raise UserError(f"{target}: cannot write the figure there ({error.strerror or error})") from None


def _drawer(name: str) -> Callable[[SweepSpec, dict, Figure], None] | None:
    if name in ("figure6", "figure11", *FIGURE_SPECS):
        return draw_method_comparison
    if name.startswith("ablations-"):
        return draw_ablations
    return None


def _grouped(spec: SweepSpec, key: Callable[[SweepRun], tuple]) -> dict[tuple, list[SweepRun]]:
    groups: dict[tuple, list[SweepRun]] = {}
    for run in spec.runs:
        groups.setdefault(key(run), []).append(run)
    return groups


def _finish(fig, figure: Figure, title: str) -> None:  # noqa: ANN001 - a matplotlib Figure
    """Title, the missing runs at the bottom (grouped: ``task/method/variant: seeds 0 1``), save, close."""
    fig.suptitle(title, fontsize=10)
    seeds: dict[str, list[str]] = {}
    for run_id in figure.missing:
        group, seed = run_id.rsplit("/", 1)
        if seed.startswith("seed"):
            seeds.setdefault(f"{group}: seeds", []).append(seed.removeprefix("seed"))
        else:
            seeds[run_id] = []
    note = "; ".join(" ".join([group, *found]) for group, found in seeds.items())
    bottom = 0.0
    if note:
        lines = textwrap.wrap(note, 150, break_on_hyphens=False)  # run ids have hyphens
        fig.text(0.01, 0.01, "missing runs: " + "\n".join(lines), fontsize=6, color="#b00000", va="bottom")
        bottom = 0.03 + 0.025 * len(lines)
    fig.tight_layout(rect=(0, bottom, 1, 0.95))
    with _writing(figure.png):
        fig.savefig(figure.png, dpi=130)
    plt.close(fig)


def draw_method_comparison(spec: SweepSpec, done: dict[str, dict], figure: Figure) -> None:
    """Figures 6 and 11: test success per method and variant (one bar each: a sweep's variants are never
    pooled), mean and spread over seeds, one panel per task."""
    groups = _grouped(spec, lambda run: (run.task, run.method, run.variant))
    tasks = list(dict.fromkeys(task for task, _, _ in groups))
    panels = [(task, "success_rate", "test") for task in tasks]
    if "box-pusher" in tasks:
        panels.append(("box-pusher", get_task("box-pusher").headline_metrics[0], "train"))
    fig, axes = plt.subplots(1, len(panels), figsize=(max(7.0, 5.2 * len(panels)), 4.8), squeeze=False)
    rows = []
    for ax, (task, metric, split) in zip(axes[0], panels, strict=True):
        labels: list[str] = []
        for method, variant in ((method, variant) for t, method, variant in groups if t == task):
            runs = groups[(task, method, variant)]
            for key, mode in _modes(done, runs, split, metric):
                labels.append(_label(method, variant) + (f"\n{mode}" if mode else ""))
                values = [
                    _number(done[run.id][split][key])
                    for run in runs
                    if key in done.get(run.id, {}).get(split, {})
                ]
                row = _method_bar(ax, len(labels) - 1, values, runs, done, method, mode == "sampled")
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
    """A bar's label: the method as the paper writes it, and the variant unless it is the default."""
    name = LABELS.get(method, method)
    return name if variant == "default" else f"{name} ({variant})"


def _number(value: float | None) -> float:
    """A metric of a ``summary.json``: ``null`` where the run's value was not finite (``non_finite``),
    drawn and written as NaN (a mean over it is NaN: the figure shows the run diverged, never drops it)."""
    return float("nan") if value is None else value


def _method_bar(
    ax, x: int, values: list[float], runs: list[SweepRun], done: dict, method: str, hatched: bool
) -> dict:  # noqa: ANN001 - an Axes
    """One bar of Figures 6 and 11 at ``x``: the mean of ``values`` over seeds, their standard deviation,
    every seed as a dot, and how many of ``runs`` are missing; returns the CSV row's numbers."""
    absent = [run.id for run in runs if run.id not in done]
    mean = statistics.mean(values) if values else float("nan")
    spread = statistics.stdev(values) if len(values) > 1 else 0.0
    colour = METHOD_COLOURS.get(method, ABLATION_GREY)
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
    groups = _grouped(spec, lambda run: (run.task, run.method, run.variant))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.55 * len(groups) + 2), 4.4))
    rows = []
    labels = []
    several_methods = len({method for _, method, _ in groups}) > 1
    for x, ((task, method, variant), runs) in enumerate(groups.items()):
        ranked = [sorted(map(_number, done[run.id]["test"]["success_rate_per_component"]), reverse=True)
                  for run in runs if run.id in done]  # fmt: skip
        labels.append(f"{LABELS.get(method, method)} {variant}" if several_methods else variant)
        colour = METHOD_COLOURS.get(method, ABLATION_GREY) if variant == "default" else ABLATION_GREY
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


def _lowest_done_seed(spec: SweepSpec, done: dict, task: str, method: str) -> SweepRun | None:
    runs = sorted((r for r in spec.runs if (r.task, r.method, r.variant) == (task, method, "default")),
                  key=lambda r: r.seed)  # fmt: skip
    return next((r for r in runs if r.id in done), None)


def _component_rows(run: SweepRun, evaluation, count: int) -> list[dict]:  # noqa: ANN001
    metrics = evaluation.component_metrics
    return [{"run": run.id, "context": c, "component": k,
             **{name: float(values[c, k]) for name, values in metrics.items()}}
            for c in range(count) for k in range(metrics["success_rate"].shape[1])]  # fmt: skip


def draw_traces_figure(spec: SweepSpec, done: dict, figure: Figure, name: str) -> None:
    """Figure 7: per reacher, a row of test contexts for VIGOR and one for EM+D-REX."""
    tasks = [t for t in dict.fromkeys(r.task for r in spec.runs) if t != "box-pusher"]
    picks = [(task, method, _lowest_done_seed(spec, done, task, method)) for task in tasks
             for method in ("vigor", "drex")]  # fmt: skip
    figure.missing = [f"{task}/{method}/default (no seed done)" for task, method, run in picks if run is None]
    picks = [(task, method, run) for task, method, run in picks if run is not None]
    if not picks:
        raise UserError(f"{name}: no VIGOR or EM+D-REX run of {spec.name} is done yet")
    columns, rows = 3, []
    fig = plt.figure(figsize=(3.3 * columns, 3.3 * len(picks)))
    for row, (task, method, run) in enumerate(picks):
        config, task_object, data, splits = evaluate_run(RunDirectory(run.directory))
        count = min(columns, len(data.test_contexts))
        spec_of_task = task_spec(task)
        projection = spec_of_task.plot_projection
        axes = [fig.add_subplot(len(picks), columns, row * columns + i + 1, projection=projection)
                for i in range(count)]  # fmt: skip
        evaluation = splits["test"]
        success = evaluation.component_metrics["success_rate"]
        titles = [f"{LABELS[method]}, {task}, seed {run.seed}\ntest context {i}: success "
                  + " ".join(f"{s:.2f}" for s in success[i]) for i in range(count)]  # fmt: skip
        paths = list(evaluation.sample_paths[:count])
        spec_of_task.draw_policies(
            task_object, axes, paths, evaluation.mean_paths[:count], data.test_contexts[:count], titles
        )
        rows += [{"method": method, **r} for r in _component_rows(run, evaluation, count)]
    _finish(fig, figure, "end-effector traces: component means (bordered) and their samples")
    _write_csv(figure, rows)


def draw_box_figure(spec: SweepSpec, done: dict, figure: Figure, name: str) -> None:
    """Figures 9 and 10: the Box Pusher's own figures of VIGOR's test policies (lowest done seed)."""
    run = _lowest_done_seed(spec, done, "box-pusher", "vigor")
    if run is None:
        raise UserError(f"{name}: no box-pusher/vigor run of {spec.name} is done yet")
    config, task, data, splits = evaluate_run(RunDirectory(run.directory))
    with tempfile.TemporaryDirectory() as scratch:  # the task's figures, of which this figure keeps its own
        written = []
        for draw in task_spec("box-pusher").figures:
            written += draw(task, splits["test"], data.test_contexts, Path(scratch), name)
        kept = (
            {"_final_poses": ""}
            if name == "figure9"
            else {"_executed_stage": "", "_executed_panda": "-panda"}
        )
        for part, suffix in kept.items():
            source = next(path for path in written if part in path.name)
            with _writing(figure.png.with_name(f"{name}{suffix}.png")):
                shutil.move(source, figure.png.with_name(f"{name}{suffix}.png"))
    _write_csv(figure, _component_rows(run, splits["test"], len(data.test_contexts)))


def _write_csv(figure: Figure, rows: list[dict]) -> None:
    columns = list(dict.fromkeys(key for row in rows for key in row))
    with _writing(figure.csv), figure.csv.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=[*columns, "missing_run"], restval="")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: f"{v:.4f}" if isinstance(v, float) else v for k, v in row.items()})
        for run_id in figure.missing:
            writer.writerow({"missing_run": run_id})
