"""The Panda Reacher (paper C.2): task and kinematics, synthetic expert, figure, importer of the original
data and the paper's configs (``configs/<method>.yaml``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from vigor.tasks.base import BuiltinData, TaskSpec
from vigor.tasks.panda_reacher.expert import panda_expert
from vigor.tasks.panda_reacher.figures import draw_3d_policies
from vigor.tasks.panda_reacher.original import IMPORTER
from vigor.tasks.panda_reacher.task import (
    NUM_LINK_POINTS,
    TARGET_CENTRES,
    TARGET_RADIUS,
    WORKSPACE,
    PandaReacher,
    panda_promp,
)
from vigor.tasks.two_target import target_distance_figure

SPEC = TaskSpec(
    name="panda-reacher",
    make=PandaReacher,
    expert=panda_expert,
    # the original data's layout: 101 contexts, the first 6 with 10 demonstrations each
    builtin=BuiltinData(layout=(101, 6, 10)),
    draw_policies=draw_3d_policies,
    plot_projection="3d",
    figures=(target_distance_figure,),
    importer=IMPORTER,
    configs=Path(str(resources.files(__name__) / "configs")),
)

__all__ = [
    "NUM_LINK_POINTS",
    "SPEC",
    "TARGET_CENTRES",
    "TARGET_RADIUS",
    "WORKSPACE",
    "PandaReacher",
    "panda_promp",
]
