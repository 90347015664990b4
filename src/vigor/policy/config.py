"""Settings of the per-context Gaussian mixtures and their VIPS/MORE updates (the ``policy`` section)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from vigor.config import Range, Section


@dataclass
class PolicyConfig(Section):
    """Per-context Gaussian mixtures over ProMP weights and their VIPS/MORE updates."""

    num_components: Annotated[int, Range(1, 256)] = 5
    #: samples per component and iteration; the quadratic surrogate needs more than its feature count
    #: (checked against the task's parameter count when the run starts)
    samples_per_component: Annotated[int, Range(2, 100_000)] = 512
    #: KL bound of every component's update (the paper's 0.2)
    kl_bound: Annotated[float, Range(0.0, 100.0, low_open=True)] = 0.2
    init_mean_std: Annotated[float, Range(0.0, 1e6)] = 1.0  #: initial means ~ N(0, init_mean_std^2 I)
    init_covariance: Annotated[float, Range(0.0, 1e6, low_open=True)] = 1.0  #: initial covariances c * I
