"""The protocol every task implements, and the spec object that declares a task's pieces.

A task maps ProMP parameter vectors to trajectories (``trajectories``), trajectories plus contexts to
geometric-descriptor time series (``descriptors``, what the discriminators see) and to evaluation metrics
(``metrics``), and it draws contexts. Shapes: ``N`` samples, ``T`` steps, ``dof`` degrees of freedom of the
planned trajectory, ``F`` descriptor features, ``c`` context dimensions, ``P`` end-effector coordinates.

Array methods take ``torch`` tensors (numpy arrays are converted to float64) and keep the floating-point
precision they are given: the policy update rolls out in float32 (the networks' precision), evaluation and
the tests against the original data in float64.

A :class:`TaskSpec` names everything else a task is: its synthetic expert, its built-in dataset, its
figures, its importer of the original data and its packaged configs. ``vigor.tasks`` builds its registry
from the specs; nothing in ``vigor.tasks`` imports the demos, methods or CLI layers. See
``docs/new-task.md`` for a walkthrough.
"""

from __future__ import annotations

import copy
import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vigor.promp import ProMP

ArrayLike = np.ndarray | torch.Tensor


def as_tensor(x: ArrayLike) -> torch.Tensor:
    """``x`` as a floating-point tensor: float32 and float64 tensors keep their precision (the policy
    update rolls out in float32, the discriminators' precision), everything else becomes float64."""
    if isinstance(x, torch.Tensor) and x.dtype in (torch.float32, torch.float64):
        return x
    return torch.as_tensor(x, dtype=torch.float64)


class ExpertFailure(RuntimeError):
    """A synthetic expert could not solve the contexts it was given (too few successful strategies after its
    attempts). Bad arguments are a ``ValueError``; ``vigor`` reports either in one line, and any other error
    of an expert keeps its traceback, since it is a bug."""


@dataclass
class ExpertDemonstrations:
    """Synthetic expert demonstrations for a set of contexts.

    Attributes:
        weights: ``[C, N, D]`` ProMP parameters.
        trajectories: ``[C, N, T, dof]`` trajectories as demonstrated (before any ProMP fit).
    """

    weights: np.ndarray
    trajectories: np.ndarray


class Task(ABC):
    """A task: contexts, the ProMP, descriptors, metrics and end-effector paths.

    A subclass's constructor takes the descriptor variant only (``Subclass(descriptor="geometric")``) and
    builds its own :class:`~vigor.promp.ProMP`, passing both to ``Task.__init__``.

    **Metrics conventions.** :meth:`metrics` returns one value per trajectory for each metric, and must
    include ``success_rate`` (0 or 1). Evaluation averages each metric over a component's samples and
    reports the *best component* per metric and context: the largest value for the names in
    ``higher_is_better``, the smallest for every other metric (distances, penalties).
    ``headline_metrics`` are printed in the summary table and drawn as learning curves.
    """

    name: str
    context_dim: int
    descriptor_variants: tuple[str, ...]
    #: Mean point-wise end-effector distance above which two solutions count as distinct (versatility).
    versatility_threshold: float
    #: Metrics where a larger value is better (all others: smaller is better).
    higher_is_better: frozenset[str] = frozenset({"success_rate"})
    #: Metrics shown in the summary table and the learning curves, besides the success rate.
    headline_metrics: tuple[str, ...] = ()
    #: The largest absolute value of each context coordinate (one bound, or one per coordinate) that the
    #: task accepts: far beyond its sampler's range, a guard against nonsense (1e300) rather than a prior.
    context_limit: float | tuple[float, ...] = float("inf")
    #: The options of the ``env`` section that the task's gymnasium environment takes (``vigor.envs``).
    env_options: tuple[str, ...] = ()
    #: The bound of the state-action environments' actions (``vigor.envs``): a reacher's largest joint
    #: increment per step (rad). Keep the demonstrations well inside it: their replays are refused
    #: otherwise, as the environment would clip the actions they are labelled with.
    action_bound: float = 1.0

    def __init__(self, promp: ProMP, descriptor: str = "geometric") -> None:
        if descriptor not in self.descriptor_variants:
            raise ValueError(
                f"unknown descriptor {descriptor!r} for {self.name}; "
                f"choose from {list(self.descriptor_variants)}"
            )
        self.promp = promp
        self.descriptor = descriptor

    def context_strata(self, contexts: np.ndarray) -> np.ndarray | None:
        """The stratum of each context ``[n, c]`` (``[n]`` integers) whose training contexts a run keeps
        balanced (:func:`vigor.demos.split.split_data`), or None (the default: no strata)."""
        return None

    # ------------------------------------------------------------------ required
    @abstractmethod
    def sample_contexts(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draw ``n`` contexts, ``[n, c]``."""

    @abstractmethod
    def descriptors(self, trajectories: ArrayLike, contexts: ArrayLike) -> torch.Tensor:
        """Geometric descriptors ``[N, T, F]`` of trajectories ``[N, T, dof]`` in contexts ``[N, c]``."""

    @abstractmethod
    def metrics(self, trajectories: ArrayLike, contexts: ArrayLike) -> dict[str, torch.Tensor]:
        """Evaluation metrics, each ``[N]``; must contain ``success_rate`` (0 or 1 per trajectory)."""

    @abstractmethod
    def end_effector_path(self, trajectories: ArrayLike) -> torch.Tensor:
        """End-effector positions ``[N, T, P]`` (for plots and the versatility measure)."""

    # ------------------------------------------------------------------ shared
    @property
    def num_features(self) -> int:
        """``F``: descriptor features per step."""
        probe = self.descriptors(
            self.trajectories(torch.zeros(1, self.promp.num_params, dtype=torch.float64)),
            torch.zeros(1, self.context_dim, dtype=torch.float64),
        )
        return int(probe.shape[-1])

    @property
    def num_steps(self) -> int:
        return self.promp.num_steps

    def trajectories(self, weights: ArrayLike) -> torch.Tensor:
        """Planned trajectories ``[N, T, dof]`` of ProMP parameters ``[N, D]``."""
        return self.promp.rollout(as_tensor(weights))

    def rollout(self, weights: ArrayLike, contexts: ArrayLike) -> torch.Tensor:
        """Descriptors ``[N, T, F]`` of ProMP parameters ``[N, D]`` in contexts ``[N, c]``."""
        return self.descriptors(self.trajectories(weights), contexts)

    def evaluation_bytes_per_sample(self) -> int:
        """Working memory of evaluating one ProMP sample, when a batch of them is evaluated at once
        (``vigor.evaluation.evaluate_policies``): the sample, its trajectory twice, the forward kinematics
        of its path (about ``dof + 1`` points per step) and its end-effector path, in float64. Measured on
        the reachers: 5.7 and 14.1 kB against this formula's 6.0 and 14.8 kB; a task whose metrics
        simulate each episode overrides it with its own measurement."""
        steps, dof = self.num_steps, self.promp.num_dof
        coordinates = self.end_effector_path(torch.zeros(1, steps, dof, dtype=torch.float64)).shape[-1]
        return 8 * (self.promp.num_params + steps * (2 * dof + (dof + 2) * coordinates))

    def with_start(self, start: ArrayLike) -> Task:
        """A copy of this task whose ProMP rollouts start at ``start [dof]`` (a dataset's own start
        configuration, e.g. the original Panda data's)."""
        start = tuple(float(value) for value in np.asarray(start, dtype=np.float64).reshape(-1))
        if len(start) != self.promp.num_dof:
            raise ValueError(f"start must have {self.promp.num_dof} entries, got {len(start)}")
        moved = copy.copy(self)
        moved.promp = dataclasses.replace(self.promp, start=start)
        return moved

    def validate_contexts(self, contexts: np.ndarray) -> None:
        """Raise ``ValueError`` when contexts are not ``[n, c]`` finite values within
        :attr:`context_limit`."""
        if contexts.ndim != 2 or contexts.shape[1] != self.context_dim:
            raise ValueError(f"contexts must have shape [n, {self.context_dim}], got {list(contexts.shape)}")
        if not np.isfinite(contexts).all():
            raise ValueError("contexts contain NaN or infinite values")
        limit = np.broadcast_to(np.asarray(self.context_limit, dtype=np.float64), (self.context_dim,))
        outside = np.abs(contexts) > limit
        if outside.any():
            row, column = np.argwhere(outside)[0]
            raise ValueError(
                f"context {row} coordinate {column} = {contexts[row, column]:.6g} lies outside "
                f"{self.name}'s bound +-{limit[column]:g}"
            )


# ------------------------------------------------------------------------------------------ the spec
#: ``expert(task, contexts [C, c], num_demos, rng) -> ExpertDemonstrations``: synthetic demonstrations.
Expert = Callable[[Any, np.ndarray, int, np.random.Generator], ExpertDemonstrations]
#: ``draw(task, axes, sample_paths, mean_paths, contexts, titles)``: one panel per context; sample paths
#: per context ``[K, S, T, P]``, mean paths ``[C, K, T, P]`` per component.
DrawPolicies = Callable[[Any, Sequence, Sequence[np.ndarray], np.ndarray, np.ndarray, Sequence[str]], None]
#: ``figure(task, evaluation, contexts, directory, prefix) -> files``: a task figure of one split's final
#: policies (``evaluation`` a :class:`vigor.evaluation.PolicyEvaluation`), files named ``{prefix}_*.png``.
Figure = Callable[[Any, Any, np.ndarray, Path, str], list[Path]]


@dataclass(frozen=True)
class PaperFigure:
    """A figure of the paper that a task's own ``figures`` draw (the Box Pusher's Figures 9 and 10):
    ``vigor reproduce NAME`` runs them on VIGOR's lowest done seed and keeps the files named here.

    Attributes:
        name: the figure's name on the command line (``figure9``).
        files: ``(part, suffix)`` pairs: the file whose name holds ``part`` (``_final_poses``) becomes
            ``NAME<suffix>.png`` (``figure9.png``).
    """

    name: str
    files: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class BuiltinData:
    """How ``--demos builtin`` is made: generated from the expert with a fixed seed, or a shipped file.

    Attributes:
        layout: ``(contexts, contexts with demonstrations, demonstrations per context)`` generated.
        packaged: a shipped dataset file used instead of generating (for slow experts).
        packaged_demo_contexts: expose only this many of the packaged file's demonstration contexts
            (the others become contexts without demonstrations, i.e. test contexts).
        contexts_and_demos: ``(task, num_contexts, num_demo_contexts, num_demos, rng) -> (contexts,
            ExpertDemonstrations)`` replacing "``sample_contexts`` then the expert" when the two depend on
            each other (e.g. only contexts the expert solves are kept).
    """

    layout: tuple[int, int, int]
    packaged: Path | None = None
    packaged_demo_contexts: int | None = None
    contexts_and_demos: Callable[..., tuple[np.ndarray, ExpertDemonstrations]] | None = None


@dataclass(frozen=True)
class ImportedDemonstrations:
    """What an importer of a task's original data reads (``demos.original`` turns it into a dataset).

    Attributes:
        contexts: ``[C_all, c]``; the first ``C_demo`` have the demonstrations.
        trajectories: ``[C_demo, N, T, dof]``; weights: ``[C_demo, N, D]``.
        folder: the folder the arrays came from (named in the dataset's provenance).
        start_position: ``[dof]`` the start the data's ProMP rollouts use, when the folder stores one.
    """

    contexts: np.ndarray
    trajectories: np.ndarray
    weights: np.ndarray
    folder: Path
    start_position: np.ndarray | None = None


@dataclass(frozen=True)
class OriginalImporter:
    """How to read a task's folder of the original VIGOR repository.

    Attributes:
        sources: the data sources the folder offers (e.g. ``("promp", "raw")``), the first the default.
        load: ``load(directory, task, source) -> ImportedDemonstrations``; raises ``UserError`` naming the
            file on bad input.
    """

    sources: tuple[str, ...]
    load: Callable[[Path, Any, str], ImportedDemonstrations]


@dataclass(frozen=True)
class TaskSpec:
    """Everything one task is, declared in its package's ``__init__.py`` as ``SPEC``.

    Attributes:
        name: the task's name on the command line (``planar-reacher``).
        make: ``make(descriptor) -> Task`` (usually the task class itself).
        expert: the synthetic expert (:data:`Expert`).
        builtin: the built-in dataset (:class:`BuiltinData`).
        draw_policies: the task figure's panels (:data:`DrawPolicies`).
        plot_projection: matplotlib projection of those panels (``"3d"`` for 3-D paths).
        figures: further figures of a split's final policies (:data:`Figure`).
        importer: the importer of the original repository's data, if there is one.
        configs: folder of the packaged ``<method>.yaml`` files (the paper's settings per method) and of
            ``data.yaml``, the task's data layout (its ``data`` section, the paper's Table 1 values), which
            every method of the task uses (:func:`vigor.settings.packaged_layers`).
        comparison_panels: ``(metric, split)`` of the panels that Figures 6 and 11 add for the task beside
            its test success rate (the Box Pusher: ``("distance_to_target", "train")``).
        trace_figure: whether Figure 7 draws the task's traces of VIGOR and EM+D-REX (the paper's draws
            the reachers; the Box Pusher's policies are its own Figures 9 and 10, ``paper_figures``).
        paper_figures: the paper's figures that ``figures`` draw (:class:`PaperFigure`).
    """

    name: str
    make: Callable[[str], Task]
    expert: Expert
    builtin: BuiltinData
    draw_policies: DrawPolicies
    plot_projection: str | None = None
    figures: tuple[Figure, ...] = field(default_factory=tuple)
    importer: OriginalImporter | None = None
    configs: Path | None = None
    comparison_panels: tuple[tuple[str, str], ...] = ()
    trace_figure: bool = True
    paper_figures: tuple[PaperFigure, ...] = ()
