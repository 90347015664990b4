"""Figures: per-component end-effector traces (the paper's Figure 7), learning curves, demonstrations.

Matplotlib with the non-interactive Agg backend, so plots work on machines without a display.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.patheffects as path_effects  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

COLOURS = plt.get_cmap("tab10").colors
MAX_CONTEXTS = 6


def _grid(count: int, size: float = 3.2):
    columns = min(3, count)
    rows = math.ceil(count / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(size * columns, size * rows), squeeze=False)
    for ax in axes.flat[count:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:count])


def plot_planar_policies(
    axes: Sequence,
    paths: Sequence[np.ndarray],
    mean_paths: np.ndarray,
    contexts: np.ndarray,
    titles: Sequence[str],
    radius: float,
    max_samples: int = 100,
) -> None:
    """End-effector traces of each context's components on planar axes.

    Args:
        paths: per context ``[K, S, T, 2]`` sample paths (drawn thin in the component's colour).
        mean_paths: ``[C, K, T, 2]`` per component (drawn thick with a black border).
        contexts: ``[C, 4]`` targets ``[x1, y1, x2, y2]``.
    """
    outline = [path_effects.Stroke(linewidth=3.2, foreground="black"), path_effects.Normal()]
    for ax, sample_paths, means, context, title in zip(
        axes, paths, mean_paths, contexts, titles, strict=True
    ):
        for k in range(means.shape[0]):
            colour = COLOURS[k % len(COLOURS)]
            # one collection per component: thousands of separate lines make plotting take seconds
            ax.add_collection(LineCollection(sample_paths[k, :max_samples], colors=[colour], alpha=0.15,
                                             linewidths=0.6))
            ax.plot(means[k, :, 0], means[k, :, 1], color=colour, linewidth=2.0, path_effects=outline)
        for i, (x, y) in enumerate(context.reshape(2, 2)):
            ax.add_patch(plt.Circle((x, y), radius, fill=False, color="black", linewidth=1.2))
            ax.annotate(str(i + 1), (x, y), ha="center", va="center", fontsize=9)
        ax.plot([0], [0], "ks", markersize=4)
        ax.set_xlim(-4.5, 6.0)
        ax.set_ylim(-5.5, 5.5)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=8)
        ax.tick_params(labelsize=6)


def plot_policy_paths(task, evaluation, contexts: np.ndarray, path: Path, title: str) -> None:
    """The task figure of up to six contexts' policies (component means bordered, samples thin)."""
    count = min(MAX_CONTEXTS, len(contexts))
    fig, axes = _grid(count)
    success = evaluation.component_metrics["success_rate"]
    titles = [
        f"context {i}\nsuccess per component: " + " ".join(f"{s:.2f}" for s in success[i])
        for i in range(count)
    ]
    task.plot_policies(
        axes, list(evaluation.sample_paths[:count]), evaluation.mean_paths[:count], contexts[:count], titles
    )
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_demonstrations(task, paths: np.ndarray, contexts: np.ndarray, path: Path, title: str) -> None:
    """Demonstrations of up to six contexts; each demonstration drawn as its own "component".

    Args:
        paths: ``[C, N, T, P]`` end-effector paths of the demonstrations.
    """
    count = min(MAX_CONTEXTS, len(contexts))
    fig, axes = _grid(count)
    task.plot_policies(
        axes,
        [p[:, None] for p in paths[:count]],
        paths[:count],
        contexts[:count],
        [f"context {i}" for i in range(count)],
    )
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_learning_curves(rows: list[dict[str, str]], path: Path) -> None:
    """Success rates, distances and discriminator metrics over iterations from ``metrics.csv`` rows."""
    if not rows:
        return
    panels = [
        ("success rate (best component)", ["train/success_rate", "test/success_rate"]),
        (
            "distance to boundary (best component)",
            ["train/distance_to_boundary", "test/distance_to_boundary"],
        ),
        ("distinct solutions", ["train/distinct_solutions", "test/distinct_solutions"]),
        ("discriminator", ["discriminator/loss", "discriminator/accuracy"]),
    ]
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3))
    iterations = np.array([float(r["iteration"]) for r in rows])
    for ax, (label, columns) in zip(axes, panels, strict=True):
        for column in columns:
            if column not in rows[0]:
                continue
            values = np.array([float(r[column]) if r.get(column, "") != "" else np.nan for r in rows])
            keep = ~np.isnan(values)
            ax.plot(
                iterations[keep],
                values[keep],
                label=column.split("/")[0] if column.startswith(("train", "test")) else column.split("/")[-1],
            )
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("iteration", fontsize=8)
        ax.legend(fontsize=7)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
