"""``vigor reproduce FIGURE``: the paper's figures drawn from the runs of a sweep, with the numbers as CSV.

* ``figure6`` / ``figure11``: test success per method (mean over seeds, the spread as the standard
  deviation, every seed as a dot), one panel per task; the Box Pusher adds its train distance to target.
* ``ablations-<task>-<method>`` (Figures 12-15): one bar per variant, split into the ranked components
  (rank 1, the best component, darkest; the mean over seeds of each rank), the best component marked by
  a black line; VIGOR's own setting blue, EM+D-REX's orange, the ablations grey, as in the paper.

Every figure reads only ``summary.json`` files. A run that is not done is named on the figure, in the CSV
(``missing`` rows) and in the returned list, never silently dropped.
"""

from __future__ import annotations

import csv
import statistics
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from vigor.errors import UserError
from vigor.experiments.spec import SweepRun, SweepSpec, load_spec, shipped_specs
from vigor.experiments.sweep import recorded_spec, summaries
from vigor.tasks import get_task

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
    return [name for name in shipped_specs() if _drawer(name) is not None]


def reproduce(name: str, sweep_dir: Path | None = None, out: Path | None = None) -> Figure:
    """Draw figure ``name`` from the runs a sweep made under ``sweep_dir`` (default: the shipped spec's
    output root) into ``out`` (default ``<sweep dir>/figures``). The runs are those of the spec that made
    the sweep (noted in ``<sweep dir>/.sweep/sweep.json``; e.g. a copy of ``figure6`` on human data), else
    the shipped spec's."""
    drawer = _drawer(name)
    if drawer is None:
        raise UserError(f"no figure {name!r}; choose from {', '.join(figure_names())}")
    made_by = recorded_spec(Path(sweep_dir)) if sweep_dir is not None else None
    spec = load_spec(made_by or name, sweep_dir)
    folder = Path(out) if out is not None else spec.out / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    done = summaries(spec)
    missing = [run.id for run in spec.runs if run.id not in done]
    figure = Figure(folder / f"{name}.png", folder / f"{name}.csv", missing)
    drawer(spec, done, figure)
    return figure


def _drawer(name: str) -> Callable[[SweepSpec, dict, Figure], None] | None:
    if name in ("figure6", "figure11"):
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
        seeds.setdefault(group, []).append(seed.removeprefix("seed"))
    note = "; ".join(f"{group}: seeds {' '.join(found)}" for group, found in seeds.items())
    bottom = 0.0
    if note:
        lines = [note[i : i + 150] for i in range(0, len(note), 150)]
        fig.text(0.01, 0.01, "missing runs: " + "\n".join(lines), fontsize=6, color="#b00000", va="bottom")
        bottom = 0.03 + 0.025 * len(lines)
    fig.tight_layout(rect=(0, bottom, 1, 0.95))
    fig.savefig(figure.png, dpi=130)
    plt.close(fig)


def draw_method_comparison(spec: SweepSpec, done: dict[str, dict], figure: Figure) -> None:
    """Figures 6 and 11: test success per method, mean and spread over seeds, one panel per task."""
    groups = _grouped(spec, lambda run: (run.task, run.method))
    tasks = list(dict.fromkeys(task for task, _ in groups))
    panels = [(task, "success_rate", "test") for task in tasks]
    if "box-pusher" in tasks:
        panels.append(("box-pusher", get_task("box-pusher").headline_metrics[0], "train"))
    fig, axes = plt.subplots(1, len(panels), figsize=(max(7.0, 5.2 * len(panels)), 4.8), squeeze=False)
    rows = []
    for ax, (task, metric, split) in zip(axes[0], panels, strict=True):
        methods = [method for t, method in groups if t == task]
        for x, method in enumerate(methods):
            runs = groups[(task, method)]
            values = [done[run.id][split][metric] for run in runs if run.id in done]
            absent = [run.id for run in runs if run.id not in done]
            mean = statistics.mean(values) if values else float("nan")
            spread = statistics.stdev(values) if len(values) > 1 else 0.0
            colour = METHOD_COLOURS.get(method, ABLATION_GREY)
            ax.bar(x, mean if values else 0.0, yerr=spread, color=colour, alpha=0.85, capsize=3)
            ax.scatter(np.full(len(values), x), values, s=10, color="black", zorder=3)
            if absent:
                ax.text(
                    x, 0.02, f"{len(absent)} missing", rotation=90, fontsize=7, ha="center", color="#b00000"
                )
            rows.append({"task": task, "method": method, "split": split, "metric": metric,
                         "runs_done": len(values), "runs_missing": len(absent), "mean": mean, "std": spread,
                         "values": " ".join(f"{v:.4f}" for v in values)})  # fmt: skip
        ax.set_xticks(range(len(methods)), [LABELS.get(m, m) for m in methods], rotation=35, ha="right")
        ax.set_title(f"{task}: {split} {metric.replace('_', ' ')}")
        if metric == "success_rate":
            ax.set_ylim(0, 1.05)
        ax.grid(axis="y", alpha=0.3)
    _finish(fig, figure, f"{spec.name}: mean over seeds (bars), standard deviation, seeds (dots)")
    _write_csv(figure, rows)


def draw_ablations(spec: SweepSpec, done: dict[str, dict], figure: Figure) -> None:
    """Figures 12-15: per variant, the ranked components' test success (mean over seeds of each rank)."""
    groups = _grouped(spec, lambda run: (run.task, run.method, run.variant))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.55 * len(groups) + 2), 4.4))
    rows = []
    labels = []
    for x, ((task, method, variant), runs) in enumerate(groups.items()):
        ranked = [sorted(done[run.id]["test"]["success_rate_per_component"], reverse=True)
                  for run in runs if run.id in done]  # fmt: skip
        labels.append(variant)
        colour = METHOD_COLOURS.get(method, ABLATION_GREY) if variant == "default" else ABLATION_GREY
        absent = len(runs) - len(ranked)
        if ranked:
            depth = min(len(r) for r in ranked)
            per_rank = np.array([r[:depth] for r in ranked]).mean(axis=0)  # [K] best first
            for rank in range(depth - 1, -1, -1):  # the best drawn last, on top and darkest
                ax.bar(x, per_rank[rank], color=colour, alpha=0.25 + 0.75 * (1 - rank / max(depth, 1)),
                       edgecolor="white", linewidth=0.5)  # fmt: skip
            ax.hlines(per_rank[0], x - 0.4, x + 0.4, color="black", linewidth=1.5)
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


def _write_csv(figure: Figure, rows: list[dict]) -> None:
    columns = list(dict.fromkeys(key for row in rows for key in row))
    with figure.csv.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=[*columns, "missing_run"], restval="")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: f"{v:.4f}" if isinstance(v, float) else v for k, v in row.items()})
        for run_id in figure.missing:
            writer.writerow({"missing_run": run_id})
