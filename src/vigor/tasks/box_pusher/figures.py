"""The Box Pusher's figures: planned rod paths per component with the start and target boxes, final box
poses against the targets (the paper's Figure 9) and planned vs executed paths (Figure 10)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from vigor.plots import MAX_CONTEXTS, colour, draw_traces, grid, save_figure
from vigor.tasks.box_pusher.scene import BOX_START
from vigor.tasks.box_pusher.task import BoxPusher, corner_distance


def _box_outline(pose: np.ndarray, half: float = 0.05) -> np.ndarray:
    """``[5, 2]`` closed outline of a box at ``pose`` ``(x, y, yaw)``."""
    corners = np.array([[half, half], [-half, half], [-half, -half], [half, -half], [half, half]])
    cos, sin = np.cos(pose[2]), np.sin(pose[2])
    return pose[:2] + corners @ np.array([[cos, sin], [-sin, cos]])


def _draw_box(ax, pose: np.ndarray, color, filled: bool = False, label: str | None = None) -> None:
    outline = _box_outline(np.asarray(pose, dtype=float))
    if filled:
        ax.fill(outline[:, 0], outline[:, 1], color=color, alpha=0.35, label=label)
        ax.plot(outline[:, 0], outline[:, 1], color=color, linewidth=1.2)
    else:
        ax.plot(outline[:, 0], outline[:, 1], color=color, linewidth=1.2, label=label)
    front = np.asarray(pose[:2]) + 0.05 * np.array([np.cos(pose[2]), np.sin(pose[2])])
    ax.plot([pose[0], front[0]], [pose[1], front[1]], color=color, linewidth=0.8)  # heading mark


def _box_axes(ax, title: str) -> None:
    ax.set_xlim(0.3, 0.85)
    ax.set_ylim(-0.25, 0.25)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=8)
    ax.tick_params(labelsize=6)


def draw_box_pusher_policies(
    task: BoxPusher,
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
    for ax, sample_paths, means, context, title in zip(
        axes, paths, mean_paths, contexts, titles, strict=True
    ):
        _draw_box(ax, BOX_START, "grey")
        _draw_box(ax, BOX_START + context, "green", filled=True)
        draw_traces(ax, sample_paths, means, alpha=0.2, max_samples=max_samples)
        for k in range(means.shape[0]):
            ax.plot(means[k, 0, 0], means[k, 0, 1], "o", color=colour(k), markersize=3)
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
    count = min(MAX_CONTEXTS, len(contexts))
    fig, axes = grid(count, size=2.8)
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
    save_figure(fig, path)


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
    fig, ax = plt.subplots(figsize=(4.2, 3.8))
    _draw_box(ax, BOX_START, "grey")
    _draw_box(ax, BOX_START + context, "green", filled=True, label="target")
    for k in range(len(planned)):
        ax.plot(planned[k, :, 0], planned[k, :, 1], "-", color=colour(k), linewidth=1.6, label=f"plan {k}")
        ax.plot(executed[k, :, 0], executed[k, :, 1], ":", color=colour(k), linewidth=2.0)
        _draw_box(ax, final_poses[k], colour(k))
    _box_axes(ax, f"planned (solid) vs executed (dotted), {mode} mode")
    ax.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    save_figure(fig, path)


def final_pose_figures(
    task: BoxPusher, evaluation, contexts: np.ndarray, directory: Path, prefix: str
) -> list[Path]:
    """Figures 9 and 10 of a split's final policies (a :data:`~vigor.tasks.base.Figure`).

    * ``{prefix}_final_poses.png``: final box poses (red) of each context's best component mean path
      against the target (green), up to 6 contexts, simulated in the ``stage`` mode;
    * ``{prefix}_executed_{mode}.png`` for ``stage`` and ``panda``: planned (solid) and executed (dotted)
      rod paths of the 3 best component means on the first context.

    Args:
        evaluation: a :class:`vigor.evaluation.PolicyEvaluation` (``mean_paths [C, K, T, 2]``: the planned
            paths of each component's samples, averaged).
        contexts: ``[C, 3]``.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    count = min(MAX_CONTEXTS, len(contexts))
    distance = evaluation.component_metrics["distance_to_target"]
    best = np.argmin(distance[:count], axis=1)
    means = evaluation.mean_paths[np.arange(count), best]  # [count, T, 2]
    final = task.simulate(means, mode="stage").final_pose
    written = [directory / f"{prefix}_final_poses.png"]
    plot_box_final_poses(final, contexts[:count], written[0], paths=means)
    planned = evaluation.mean_paths[0, np.argsort(distance[0])[:3]]
    for mode in ("stage", "panda"):
        result = task.simulate(planned, mode=mode)
        file = directory / f"{prefix}_executed_{mode}.png"
        plot_executed_paths(planned, result.rod_path, result.final_pose, contexts[0], file, mode)
        written.append(file)
    return written
