"""Probabilistic movement primitives (ProMPs) with a normalised Gaussian RBF basis.

A trajectory of ``T`` steps and ``dof`` degrees of freedom is ``Phi @ W + start``, where ``Phi[T, B]`` is the
basis evaluated on the phase ``z = linspace(0, 1, T)`` and ``W[B, dof]`` the weights. A parameter vector
(what the policies search over) is laid out **basis-major**, ``index = basis * dof + joint``, as in the
original code, and is multiplied by ``weight_scale`` before use.

Written by hand rather than taken from a ProMP library: the whole rollout is one matrix product against a
precomputed basis, which is what batching over 30,000 samples per iteration needs (the ProMP libraries'
batched paths are far slower; docs/decisions.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch


@dataclass(frozen=True)
class ProMP:
    """A ProMP basis and the mapping between parameter vectors and trajectories.

    Args:
        num_basis: number of free basis functions per degree of freedom.
        num_dof: degrees of freedom (joints or task-space coordinates).
        num_steps: number of time steps ``T`` of a rollout.
        centres: centres of *all* basis functions (zero bases first), in phase units; the length is
            ``num_zero_bases + num_basis``.
        width: the RBF variance ``h`` in ``exp(-(z - c)^2 / (2 h))`` (a variance, not a standard deviation).
        num_zero_bases: leading basis functions whose weights are fixed at 0, so the trajectory starts at
            ``start``.
        weight_scale: parameters are multiplied by this before the rollout (planar reacher: 0.5).
        start: start position ``[dof]`` added to every rollout (zeros when ``None``).
    """

    num_basis: int
    num_dof: int
    num_steps: int
    centres: tuple[float, ...]
    width: float
    num_zero_bases: int = 0
    weight_scale: float = 1.0
    start: tuple[float, ...] | None = None
    _basis: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.centres) != self.num_basis + self.num_zero_bases:
            raise ValueError(
                f"need {self.num_basis + self.num_zero_bases} centres (zero bases first), "
                f"got {len(self.centres)}"
            )
        if self.width <= 0:
            raise ValueError("width (an RBF variance) must be positive")
        if self.start is not None and len(self.start) != self.num_dof:
            raise ValueError(f"start must have {self.num_dof} entries, got {len(self.start)}")
        phase = np.linspace(0.0, 1.0, self.num_steps)
        rbf = np.exp(-((phase[:, None] - np.asarray(self.centres)[None, :]) ** 2) / (2.0 * self.width))
        normalised = rbf / rbf.sum(axis=1, keepdims=True)
        object.__setattr__(self, "_basis", normalised[:, self.num_zero_bases :])

    @property
    def num_params(self) -> int:
        """Length ``D = num_basis * num_dof`` of a parameter vector."""
        return self.num_basis * self.num_dof

    @property
    def basis(self) -> np.ndarray:
        """The free part of the normalised basis, ``[T, num_basis]`` (float64)."""
        return self._basis

    @property
    def start_position(self) -> np.ndarray:
        """Start position ``[dof]``."""
        return np.zeros(self.num_dof) if self.start is None else np.asarray(self.start, dtype=np.float64)

    def rollout(self, params: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """Positions of parameter vectors.

        Args:
            params: ``[..., D]`` basis-major parameters (numpy or torch; the result has the same type).

        Returns:
            ``[..., T, dof]`` positions.
        """
        shape = params.shape[:-1]
        weights = params.reshape(*shape, self.num_basis, self.num_dof) * self.weight_scale
        if isinstance(params, torch.Tensor):
            basis = torch.as_tensor(self._basis, dtype=params.dtype, device=params.device)
            start = torch.as_tensor(self.start_position, dtype=params.dtype, device=params.device)
        else:
            basis, start = self._basis, self.start_position
        return basis @ weights + start

    def rollout_dof_major(self, params: torch.Tensor) -> torch.Tensor:
        """Positions of ``[N, D]`` parameters laid out degree-of-freedom major, ``[dof, N, T]``: one matrix
        product, and the layout in which per-step sums over joints are cheap (see the planar descriptors)."""
        N = params.shape[0]
        weights = params.reshape(N, self.num_basis, self.num_dof).permute(2, 0, 1) * self.weight_scale
        basis = torch.as_tensor(self._basis, dtype=params.dtype, device=params.device)
        start = torch.as_tensor(self.start_position, dtype=params.dtype, device=params.device)
        return weights @ basis.T + start[:, None, None]

    def fit(self, trajectories: np.ndarray, ridge: float = 1e-6) -> np.ndarray:
        """Ridge fit of parameter vectors to trajectories (the inverse of :meth:`rollout`).

        Args:
            trajectories: ``[..., T, dof]`` positions; ``start`` is subtracted before the fit.
            ridge: Tikhonov regulariser on the normal equations.

        Returns:
            ``[..., D]`` basis-major parameters (already divided by ``weight_scale``).
        """
        trajectories = np.asarray(trajectories, dtype=np.float64)
        if trajectories.shape[-2:] != (self.num_steps, self.num_dof):
            raise ValueError(
                f"trajectories must end in ({self.num_steps}, {self.num_dof}), got {trajectories.shape}"
            )
        basis = self._basis
        gram = basis.T @ basis + ridge * np.eye(self.num_basis)
        weights = np.linalg.solve(gram, basis.T @ (trajectories - self.start_position))
        return weights.reshape(*trajectories.shape[:-2], self.num_params) / self.weight_scale


def linspace_centres(low: float, high: float, count: int) -> tuple[float, ...]:
    """Evenly spaced basis centres, as a hashable tuple."""
    return tuple(float(c) for c in np.linspace(low, high, count))
