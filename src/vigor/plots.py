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


def _grid(count: int, size: float = 3.2, projection: str | None = None):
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
            ax.add_collection(
                LineCollection(sample_paths[k, :max_samples], colors=[colour], alpha=0.15, linewidths=0.6)
            )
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


def plot_3d_policies(
    axes: Sequence,
    paths: Sequence[np.ndarray],
    mean_paths: np.ndarray,
    contexts: np.ndarray,
    titles: Sequence[str],
    radius: float,
    workspace: tuple[np.ndarray, np.ndarray],
    max_samples: int = 30,
) -> None:
    """End-effector traces in 3-D with the two target spheres (the Panda counterpart of
    :func:`plot_planar_policies`).

    Args:
        paths: per context ``[K, S, T, 3]`` sample paths (thin); mean_paths: ``[C, K, T, 3]`` (thick).
        contexts: ``[C, 6]`` sphere centres ``[x1, y1, z1, x2, y2, z2]``.
        workspace: ``(low, high)`` corners ``[3]`` of the drawn box.
    """
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 16), np.linspace(0, np.pi, 9))
    sphere = radius * np.stack((np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)))
    for ax, sample_paths, means, context, title in zip(
        axes, paths, mean_paths, contexts, titles, strict=True
    ):
        for k in range(means.shape[0]):
            colour = COLOURS[k % len(COLOURS)]
            ax.add_collection3d(
                Line3DCollection(sample_paths[k, :max_samples], colors=[colour], alpha=0.15, linewidths=0.5)
            )
            ax.plot(*means[k].T, color="black", linewidth=2.6)
            ax.plot(*means[k].T, color=colour, linewidth=1.6)
        for i, centre in enumerate(context.reshape(2, 3)):
            ax.plot_wireframe(*(sphere + centre[:, None, None]), color="black", linewidth=0.3, alpha=0.6)
            ax.text(*(centre + 1.6 * radius), str(i + 1), fontsize=8)
        ax.scatter([0], [0], [0], color="black", marker="s", s=12)
        low, high = workspace
        ax.set_xlim(low[0], high[0])
        ax.set_ylim(low[1], high[1])
        ax.set_zlim(low[2], high[2])
        ax.set_box_aspect((high - low).tolist())
        ax.set_title(title, fontsize=8)
        ax.tick_params(labelsize=5)


def plot_target_distances(
    mean_paths: np.ndarray, contexts: np.ndarray, radius: float, path: Path, title: str
) -> None:
    """Distance of each component's mean end-effector path to both targets over time, one panel per
    context (up to six); the shaded band is the target radius.

    Args:
        mean_paths: ``[C, K, T, P]``; contexts: ``[C, 2 P]`` the two target centres.
    """
    count = min(MAX_CONTEXTS, len(contexts))
    fig, axes = _grid(count, size=2.8)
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
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_policy_paths(task, evaluation, contexts: np.ndarray, path: Path, title: str) -> None:
    """The task figure of up to six contexts' policies (component means bordered, samples thin)."""
    count = min(MAX_CONTEXTS, len(contexts))
    fig, axes = _grid(count, projection=task.plot_projection)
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
    fig, axes = _grid(count, projection=task.plot_projection)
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
        ("distance to target (best component)", ["train/distance_to_target", "test/distance_to_target"]),
        ("distinct solutions", ["train/distinct_solutions", "test/distinct_solutions"]),
        ("discriminator", ["discriminator/loss", "discriminator/accuracy"]),
    ]
    # a method logs only some of the panels' columns (the baselines have no discriminator)
    panels = [(label, [c for c in columns if c in rows[0]]) for label, columns in panels]
    panels = [(label, columns) for label, columns in panels if columns]
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3), squeeze=False)
    iterations = np.array([float(r["iteration"]) for r in rows])
    for ax, (label, columns) in zip(axes[0], panels, strict=True):
        for column in columns:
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


# ------------------------------------------------------------------------------------------ Box Pusher
def _box_outline(pose: np.ndarray, half: float = 0.05) -> np.ndarray:
    """``[5, 2]`` closed outline of a box at ``pose`` ``(x, y, yaw)``."""
    corners = np.array([[half, half], [-half, half], [-half, -half], [half, -half], [half, half]])
    cos, sin = np.cos(pose[2]), np.sin(pose[2])
    return pose[:2] + corners @ np.array([[cos, sin], [-sin, cos]])


def _draw_box(ax, pose: np.ndarray, colour, filled: bool = False, label: str | None = None) -> None:
    outline = _box_outline(np.asarray(pose, dtype=float))
    if filled:
        ax.fill(outline[:, 0], outline[:, 1], color=colour, alpha=0.35, label=label)
        ax.plot(outline[:, 0], outline[:, 1], color=colour, linewidth=1.2)
    else:
        ax.plot(outline[:, 0], outline[:, 1], color=colour, linewidth=1.2, label=label)
    front = np.asarray(pose[:2]) + 0.05 * np.array([np.cos(pose[2]), np.sin(pose[2])])
    ax.plot([pose[0], front[0]], [pose[1], front[1]], color=colour, linewidth=0.8)  # heading mark


def _box_axes(ax, title: str) -> None:
    ax.set_xlim(0.3, 0.85)
    ax.set_ylim(-0.25, 0.25)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=8)
    ax.tick_params(labelsize=6)


def plot_box_pusher_policies(
    axes: Sequence,
    paths: Sequence[np.ndarray],
    mean_paths: np.ndarray,
    contexts: np.ndarray,
    titles: Sequence[str],
    max_samples: int = 100,
) -> None:
    """Planned rod paths of each context's components with the start box (grey) and the target box
    (green), on planar axes (metres, world frame).

    Args:
        paths: per context ``[K, S, T, 2]`` sample paths (thin); mean_paths: ``[C, K, T, 2]`` (thick).
        contexts: ``[C, 3]`` target poses relative to the start pose.
    """
    from vigor.tasks.box_pusher.scene import BOX_START

    outline = [path_effects.Stroke(linewidth=3.2, foreground="black"), path_effects.Normal()]
    for ax, sample_paths, means, context, title in zip(
        axes, paths, mean_paths, contexts, titles, strict=True
    ):
        _draw_box(ax, BOX_START, "grey")
        _draw_box(ax, BOX_START + context, "green", filled=True)
        for k in range(means.shape[0]):
            colour = COLOURS[k % len(COLOURS)]
            ax.add_collection(
                LineCollection(sample_paths[k, :max_samples], colors=[colour], alpha=0.2, linewidths=0.6)
            )
            ax.plot(means[k, :, 0], means[k, :, 1], color=colour, linewidth=2.0, path_effects=outline)
            ax.plot(means[k, 0, 0], means[k, 0, 1], "o", color=colour, markersize=3)
        _box_axes(ax, title)


def plot_box_final_poses(
    final_poses: np.ndarray, contexts: np.ndarray, path: Path, paths: np.ndarray | None = None
) -> None:
    """The paper's Figure 9: final box poses (red) against the target poses (green), one panel per
    context (up to six), with the start box (grey) and optionally the planned rod path.

    Args:
        final_poses: ``[C, 3]`` simulated final poses (world); contexts: ``[C, 3]`` targets relative to the
            start; paths: ``[C, T, 2]`` planned paths that produced them.
    """
    from vigor.tasks.box_pusher.scene import BOX_START
    from vigor.tasks.box_pusher.task import corner_distance

    count = min(MAX_CONTEXTS, len(contexts))
    fig, axes = _grid(count, size=2.8)
    distances = corner_distance(final_poses[:count], BOX_START + contexts[:count]).numpy()
    for i, ax in enumerate(axes):
        _draw_box(ax, BOX_START, "grey")
        _draw_box(ax, BOX_START + contexts[i], "green", filled=True, label="target")
        _draw_box(ax, final_poses[i], "red", label="final")
        if paths is not None:
            ax.plot(paths[i, :, 0], paths[i, :, 1], color="black", linewidth=0.8)
        _box_axes(ax, f"context {i}: corner distance {100 * distances[i]:.1f} cm")
        if i == 0:
            ax.legend(fontsize=6, loc="upper left")
    fig.suptitle("final box poses (red) and targets (green)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_executed_paths(
    planned: np.ndarray,
    executed: np.ndarray,
    final_poses: np.ndarray,
    context: np.ndarray,
    path: Path,
    mode: str,
) -> None:
    """The paper's Figure 10: planned (solid) and executed (dotted) rod paths of a few component means on
    one context, with each one's final box pose (its colour) and the target (green).

    Args:
        planned, executed: ``[K, T, 2]``; final_poses: ``[K, 3]``; context: ``[3]``; mode: the execution
            mode named in the title (``stage`` or ``panda``).
    """
    from vigor.tasks.box_pusher.scene import BOX_START

    fig, ax = plt.subplots(figsize=(4.2, 3.8))
    _draw_box(ax, BOX_START, "grey")
    _draw_box(ax, BOX_START + context, "green", filled=True, label="target")
    for k in range(len(planned)):
        colour = COLOURS[k % len(COLOURS)]
        ax.plot(planned[k, :, 0], planned[k, :, 1], "-", color=colour, linewidth=1.6, label=f"plan {k}")
        ax.plot(executed[k, :, 0], executed[k, :, 1], ":", color=colour, linewidth=2.0)
        _draw_box(ax, final_poses[k], colour)
    _box_axes(ax, f"planned (solid) vs executed (dotted), {mode} mode")
    ax.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
