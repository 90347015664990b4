"""Figures every task and method shares: the grid of per-context panels, the policy figure (a task draws
its panels), demonstrations, target distances and learning curves; plus the drawing helpers the tasks'
own figures use. Nothing here knows a task: tasks pass their drawing function and metric names in.

Matplotlib with the non-interactive Agg backend, so plots work on machines without a display.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.patheffects as path_effects  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backend_bases import FigureCanvasBase  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from vigor.errors import UserError, writing  # noqa: E402

COLOURS = plt.get_cmap("tab10").colors
MAX_CONTEXTS = 6


def check_figure_path(path: Path) -> None:
    """``UserError`` when matplotlib cannot write a figure in the format of ``path``'s suffix (no suffix
    is PNG)."""
    suffix = Path(path).suffix.lstrip(".").lower()
    if suffix and suffix not in FigureCanvasBase.get_supported_filetypes():
        raise UserError(f"{path}: cannot write a figure as .{suffix} (write .png, .pdf or .svg)")


def save_figure(fig, path: Path, dpi: int = 120) -> None:
    """Save ``fig`` to ``path`` and close it. A format matplotlib cannot write (:func:`check_figure_path`)
    or a path that cannot be written is one line (:class:`~vigor.errors.UserError`) naming the file."""
    try:
        check_figure_path(path)
        with writing(path):
            fig.savefig(path, dpi=dpi)
    finally:
        plt.close(fig)


def grid(count: int, size: float = 3.2, projection: str | None = None):
    columns = min(3, count)
    rows = math.ceil(count / columns)
    fig, axes = plt.subplots(
        rows,
        columns,
        figsize=(size * columns, size * rows),
        squeeze=False,
        subplot_kw={} if projection is None else {"projection": projection},
    )
    for ax in axes.flat[count:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:count])


def plot_target_distances(
    mean_paths: np.ndarray, contexts: np.ndarray, radius: float, path: Path, title: str
) -> None:
    """Distance of each component's mean end-effector path to both targets over time, one panel per
    context (up to six); the shaded band is the target radius.

    Args:
        mean_paths: ``[C, K, T, P]``; contexts: ``[C, 2 P]`` the two target centres.
    """
    count = min(MAX_CONTEXTS, len(contexts))
    fig, axes = grid(count, size=2.8)
    P = mean_paths.shape[-1]
    for i, ax in enumerate(axes):
        targets = contexts[i].reshape(2, P)
        for k in range(mean_paths.shape[1]):
            colour = COLOURS[k % len(COLOURS)]
            for t, style in enumerate(("-", "--")):
                distance = np.linalg.norm(mean_paths[i, k] - targets[t], axis=-1)
                ax.plot(
                    distance, style, color=colour, linewidth=1.0, label=f"target {t + 1}" if k == 0 else None
                )
        ax.axhspan(0, radius, color="green", alpha=0.15)
        ax.set_ylim(bottom=0)
        ax.set_title(f"context {i}", fontsize=8)
        ax.set_xlabel("step", fontsize=7)
        ax.tick_params(labelsize=6)
        if i == 0:
            ax.legend(fontsize=6)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)


def plot_policy_paths(spec, task, evaluation, contexts: np.ndarray, path: Path, title: str) -> None:
    """The task figure of up to six contexts' policies (component means bordered, samples thin), drawn
    by the task spec's ``draw_policies``."""
    count = min(MAX_CONTEXTS, len(contexts))
    fig, axes = grid(count, projection=spec.plot_projection)
    success = evaluation.component_metrics["success_rate"]
    titles = [
        f"context {i}\nsuccess per component: " + " ".join(f"{s:.2f}" for s in success[i])
        for i in range(count)
    ]
    spec.draw_policies(
        task,
        axes,
        list(evaluation.sample_paths[:count]),
        evaluation.mean_paths[:count],
        contexts[:count],
        titles,
    )
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)


def plot_demonstrations(spec, task, paths: np.ndarray, contexts: np.ndarray, path: Path, title: str) -> None:
    """Demonstrations of up to six contexts; each demonstration drawn as its own "component".

    Args:
        paths: ``[C, N, T, P]`` end-effector paths of the demonstrations.
    """
    count = min(MAX_CONTEXTS, len(contexts))
    fig, axes = grid(count, projection=spec.plot_projection)
    spec.draw_policies(
        task,
        axes,
        [p[:, None] for p in paths[:count]],
        paths[:count],
        contexts[:count],
        [f"context {i}" for i in range(count)],
    )
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)


#: the largest magnitude a learning curve draws (see :func:`plot_learning_curves`)
PLOTTABLE = 1e300


def plot_learning_curves(
    rows: list[dict[str, str]], path: Path, metrics: tuple[str, ...] = ("success_rate",)
) -> None:
    """Learning curves from ``metrics.csv`` rows: one panel per split metric in ``metrics`` (best
    component, train and test), the versatility and the discriminator's loss and accuracy."""
    if not rows:
        return
    panels = [
        (f"{name.replace('_', ' ')} (best component)", [f"train/{name}", f"test/{name}"]) for name in metrics
    ]
    panels += [
        ("distinct solutions", ["train/distinct_solutions", "test/distinct_solutions"]),
        ("discriminator", ["discriminator/loss", "discriminator/accuracy"]),
    ]
    # a method logs only some of the panels' columns (the baselines have no discriminator)
    panels = [(label, [c for c in columns if c in rows[0]]) for label, columns in panels]
    panels = [(label, columns) for label, columns in panels if columns]
    if not panels:  # a table of none of these columns (a damaged header) has no curve to draw
        return
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3), squeeze=False)
    iterations = np.array([float(r["iteration"]) for r in rows])
    for ax, (label, columns) in zip(axes[0], panels, strict=True):
        left_out = 0
        for column in columns:
            values = np.array([float(r[column]) if r.get(column, "") != "" else np.nan for r in rows])
            # matplotlib cannot lay out an axis whose span overflows a float (1e308 beside -1e308): such
            # values (a diverged run, a damaged table) are left out of the curve and counted in the title
            keep = np.isfinite(values) & (np.abs(values) <= PLOTTABLE)
            left_out += int((~np.isnan(values) & ~keep).sum())
            ax.plot(
                iterations[keep],
                values[keep],
                label=column.split("/")[0] if column.startswith(("train", "test")) else column.split("/")[-1],
            )
        ax.set_title(
            label + (f" ({left_out} value(s) beyond +-1e300 not drawn)" if left_out else ""), fontsize=9
        )
        ax.set_xlabel("iteration", fontsize=8)
        ax.legend(fontsize=7)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def colour(k: int) -> tuple[float, float, float]:
    """The colour of component ``k`` in every figure."""
    return COLOURS[k % len(COLOURS)]


def draw_traces(
    ax, sample_paths: np.ndarray, means: np.ndarray, alpha: float = 0.15, max_samples: int = 100
) -> None:
    """A context's components on planar axes: each one's sample paths ``[K, S, T, 2]`` thin, its mean path
    ``[K, T, 2]`` thick with a black border, all in the component's colour."""
    outline = [path_effects.Stroke(linewidth=3.2, foreground="black"), path_effects.Normal()]
    for k in range(means.shape[0]):
        # one collection per component: thousands of separate lines would make plotting slow
        ax.add_collection(
            LineCollection(sample_paths[k, :max_samples], colors=[colour(k)], alpha=alpha, linewidths=0.6)
        )
        ax.plot(means[k, :, 0], means[k, :, 1], color=colour(k), linewidth=2.0, path_effects=outline)
