"""Batched Gaussian mixtures: one mixture per context, ``K`` full-covariance components over ``D`` ProMP
parameters. Shapes: ``C`` contexts, ``K`` components, ``N``/``S`` samples, ``D`` parameters.

The mixture weights stay uniform (the paper never trains them), so only means and Cholesky factors are
state. Everything is float64: the policy update inverts 25x25 to 48x48 precisions every iteration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass
class GaussianMixtures:
    """``C`` independent mixtures of ``K`` Gaussians with uniform weights.

    Attributes:
        means: ``[C, K, D]``.
        chols: ``[C, K, D, D]`` lower Cholesky factors of the covariances.
    """

    means: torch.Tensor
    chols: torch.Tensor

    @classmethod
    def initial(
        cls,
        num_contexts: int,
        num_components: int,
        dim: int,
        mean_std: float,
        covariance: float,
        generator: torch.Generator,
    ) -> GaussianMixtures:
        """The paper's initialisation: means ~ N(0, mean_std^2 I), covariances ``covariance * I``."""
        means = mean_std * torch.randn(
            num_contexts, num_components, dim, generator=generator, dtype=torch.float64
        )
        eye = torch.eye(dim, dtype=torch.float64)
        chols = math.sqrt(covariance) * eye.expand(num_contexts, num_components, dim, dim).clone()
        return cls(means, chols)

    @property
    def num_contexts(self) -> int:
        return self.means.shape[0]

    @property
    def num_components(self) -> int:
        return self.means.shape[1]

    @property
    def dim(self) -> int:
        return self.means.shape[2]

    @property
    def covariances(self) -> torch.Tensor:
        """``[C, K, D, D]``."""
        return self.chols @ self.chols.transpose(-1, -2)

    def sample_per_component(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """``n`` samples from every component: ``[C, K, n, D]``."""
        noise = torch.randn(*self.means.shape[:2], n, self.dim, generator=generator, dtype=torch.float64)
        return self.means[:, :, None, :] + noise @ self.chols.transpose(-1, -2)

    def sample(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """``n`` samples from every mixture (component drawn uniformly per sample): ``[C, n, D]``."""
        components = torch.randint(self.num_components, (self.num_contexts, n), generator=generator)
        noise = torch.randn(self.num_contexts, n, self.dim, generator=generator, dtype=torch.float64)
        index = components[..., None]
        means = torch.gather(self.means, 1, index.expand(-1, -1, self.dim))
        chols = torch.gather(self.chols, 1, index[..., None].expand(-1, -1, self.dim, self.dim))
        return means + (chols @ noise[..., None])[..., 0]

    def component_log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """Log-densities of every component, ``[C, K, N]``, at points ``x [C, N, D]``."""
        diff = x[:, None, :, :] - self.means[:, :, None, :]  # [C, K, N, D]
        white = torch.linalg.solve_triangular(self.chols, diff.transpose(-1, -2), upper=False)  # [C, K, D, N]
        log_det = 2.0 * torch.log(torch.diagonal(self.chols, dim1=-2, dim2=-1)).sum(-1)  # [C, K]
        mahalanobis = (white**2).sum(-2)
        return -0.5 * (self.dim * math.log(2 * math.pi) + log_det[..., None] + mahalanobis)

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """Mixture log-density ``[C, N]`` at ``x [C, N, D]`` (uniform weights)."""
        return torch.logsumexp(self.component_log_prob(x), dim=1) - math.log(self.num_components)

    def component_entropy(self) -> torch.Tensor:
        """Differential entropy of every component, ``[C, K]``."""
        log_det = 2.0 * torch.log(torch.diagonal(self.chols, dim1=-2, dim2=-1)).sum(-1)
        return 0.5 * (self.dim * (1.0 + math.log(2 * math.pi)) + log_det)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"means": self.means.clone(), "chols": self.chols.clone()}

    @classmethod
    def from_state_dict(cls, state: dict[str, torch.Tensor]) -> GaussianMixtures:
        """The mixtures of :meth:`state_dict`; ``ValueError`` when ``chols`` holds a matrix that is no
        Cholesky factor (lower triangular with a positive diagonal), which no update ever writes."""
        chols = state["chols"]
        if not bool((chols.diagonal(dim1=-2, dim2=-1) > 0).all()):
            raise ValueError("chols: a covariance factor has a diagonal entry <= 0 (no Cholesky factor)")
        if not torch.equal(chols, chols.tril()):
            raise ValueError("chols: a covariance factor is not lower triangular (no Cholesky factor)")
        return cls(state["means"].clone(), chols.clone())
