"""Box Pusher (paper appendix C.3): a vertical rod pushes a heavy box on a table to a target pose. Task,
scene and physics, the CEM expert with its shipped demonstrations, the paper's Figures 9 and 10 and the
paper's configs (``configs/<method>.yaml``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from vigor.tasks.base import BuiltinData, PaperFigure, TaskSpec
from vigor.tasks.box_pusher.expert import box_pusher_expert, expert_contexts_and_demos
from vigor.tasks.box_pusher.figures import draw_box_pusher_policies, final_pose_figures
from vigor.tasks.box_pusher.task import BoxPusher, box_pusher_promp, corner_distance, packaged_dataset_path

SPEC = TaskSpec(
    name="box-pusher",
    make=BoxPusher,
    expert=box_pusher_expert,
    builtin=BuiltinData(
        # 36 contexts, all with 3 demonstrations (paper Table 1), six balanced blocks of 6. Every context
        # has demonstrations because that is what proves it reachable by one smooth push: the expert's
        # search fails on some fresh draws of `sample_contexts` (large sideways shifts with large
        # rotations), so a context without demonstrations is not known to be solvable, and test contexts
        # must be.
        layout=(36, 36, 3),
        # generating takes about a core-minute per block of 6, so the dataset ships as a file
        packaged=packaged_dataset_path(),
        # `builtin` exposes the first balanced block of 6; the other 30 become test contexts with their
        # demonstrations hidden. For 24 training contexts (the paper's Figure 9) pass the file itself:
        # --demos <packaged_dataset_path()> --set data.num_train_contexts=24
        packaged_demo_contexts=6,
        contexts_and_demos=expert_contexts_and_demos,
    ),
    draw_policies=draw_box_pusher_policies,
    figures=(final_pose_figures,),
    configs=Path(str(resources.files(__name__) / "configs")),
    # Figure 11 adds the train distance to target (the task's headline metric) beside the test success
    comparison_panels=((BoxPusher.headline_metrics[0], "train"),),
    trace_figure=False,  # its policies are Figures 9 (final box poses) and 10 (planned and executed paths)
    paper_figures=(
        PaperFigure("figure9", (("_final_poses", ""),)),
        PaperFigure("figure10", (("_executed_stage", ""), ("_executed_panda", "-panda"))),
    ),
)

__all__ = ["SPEC", "BoxPusher", "box_pusher_promp", "corner_distance", "packaged_dataset_path"]
