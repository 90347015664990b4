"""The Panda Reacher's task figure: grasp-target traces per component in 3-D with the two target spheres."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from mpl_toolkits.mplot3d.art3d import Line3DCollection

from vigor.plots import colour
from vigor.tasks.panda_reacher.task import WORKSPACE, PandaReacher


def draw_3d_policies(
    task: PandaReacher,
    axes: Sequence,
    paths: Sequence[np.ndarray],
    mean_paths: np.ndarray,
    contexts: np.ndarray,
    titles: Sequence[str],
    max_samples: int = 30,
) -> None:
    """End-effector traces in 3-D with the two target spheres, inside the task's workspace box.

    Args:
        paths: per context ``[K, S, T, 3]`` sample paths (thin); mean_paths: ``[C, K, T, 3]`` (thick).
        contexts: ``[C, 6]`` sphere centres ``[x1, y1, z1, x2, y2, z2]``.
    """
    radius = task.target_radius
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 16), np.linspace(0, np.pi, 9))
    sphere = radius * np.stack((np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)))
    low, high = WORKSPACE
    for ax, sample_paths, means, context, title in zip(
        axes, paths, mean_paths, contexts, titles, strict=True
    ):
        for k in range(means.shape[0]):
            ax.add_collection3d(
                Line3DCollection(
                    sample_paths[k, :max_samples], colors=[colour(k)], alpha=0.15, linewidths=0.5
                )
            )
            ax.plot(*means[k].T, color="black", linewidth=2.6)
            ax.plot(*means[k].T, color=colour(k), linewidth=1.6)
        for i, centre in enumerate(context.reshape(2, 3)):
            ax.plot_wireframe(*(sphere + centre[:, None, None]), color="black", linewidth=0.3, alpha=0.6)
            ax.text(*(centre + 1.6 * radius), str(i + 1), fontsize=8)
        ax.scatter([0], [0], [0], color="black", marker="s", s=12)
        ax.set_xlim(low[0], high[0])
        ax.set_ylim(low[1], high[1])
        ax.set_zlim(low[2], high[2])
        ax.set_box_aspect((high - low).tolist())
        ax.set_title(title, fontsize=8)
        ax.tick_params(labelsize=5)
