"""The Planar Reacher (paper C.1): task, synthetic expert, figure, importer of the original data and the
paper's configs (``configs/<method>.yaml``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from vigor.tasks.base import BuiltinData, TaskSpec
from vigor.tasks.planar_reacher.expert import planar_expert
from vigor.tasks.planar_reacher.figures import draw_planar_policies
from vigor.tasks.planar_reacher.original import IMPORTER
from vigor.tasks.planar_reacher.task import NUM_LINKS, TARGET_RADIUS, PlanarReacher, forward_kinematics
from vigor.tasks.two_target import target_distance_figure

SPEC = TaskSpec(
    name="planar-reacher",
    make=PlanarReacher,
    expert=planar_expert,
    # mirrors the human data: 200 contexts, the first 12 with 10 demonstrations each
    builtin=BuiltinData(layout=(200, 12, 10)),
    draw_policies=draw_planar_policies,
    figures=(target_distance_figure,),
    importer=IMPORTER,
    configs=Path(str(resources.files(__name__) / "configs")),
)

__all__ = ["NUM_LINKS", "SPEC", "TARGET_RADIUS", "PlanarReacher", "forward_kinematics"]
