"""The Planar Reacher's task figure: end-effector traces per component with the two target circles."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib.pyplot as plt
import numpy as np

from vigor.plots import draw_traces
from vigor.tasks.planar_reacher.task import NUM_LINKS, PlanarReacher


def draw_planar_policies(
    task: PlanarReacher,
    axes: Sequence,
    paths: Sequence[np.ndarray],
    mean_paths: np.ndarray,
    contexts: np.ndarray,
    titles: Sequence[str],
) -> None:
    """End-effector traces of each context's components on planar axes covering the arm's reach.

    Args:
        paths: per context ``[K, S, T, 2]`` sample paths (drawn thin in the component's colour).
        mean_paths: ``[C, K, T, 2]`` per component (drawn thick with a black border).
        contexts: ``[C, 4]`` targets ``[x1, y1, x2, y2]``.
    """
    reach = NUM_LINKS + 0.5
    for ax, sample_paths, means, context, title in zip(
        axes, paths, mean_paths, contexts, titles, strict=True
    ):
        draw_traces(ax, sample_paths, means)
        for i, (x, y) in enumerate(context.reshape(2, 2)):
            ax.add_patch(plt.Circle((x, y), task.target_radius, fill=False, color="black", linewidth=1.2))
            ax.annotate(str(i + 1), (x, y), ha="center", va="center", fontsize=9)
        ax.plot([0], [0], "ks", markersize=4)
        ax.set_xlim(-4.5, reach + 0.5)
        ax.set_ylim(-reach, reach)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=8)
        ax.tick_params(labelsize=6)
