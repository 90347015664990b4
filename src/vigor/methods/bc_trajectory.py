"""Trajectory-based behavioural cloning: BC(T) and BC-GMM(T) (paper appendix B.3, Tables 6 and 7).

One training example per demonstration: the input is its (flattened) train context, the target its ProMP
weight vector. An MLP (``bc.layers`` x ``bc.width``, Tanh, SB3-style orthogonal initialisation: gain
sqrt(2) in the hidden layers, 0.01 in the heads, zero biases) maps the context to a mixture of
``K = bc.num_components`` diagonal Gaussians over the weights:

* per-component linear mean heads on the shared latent;
* a state-independent log-std per component ``[K, D]``, initialised at 0;
* uniform, fixed mixture weights, unless ``bc.train_mixture_weights``: then a linear head on the shared
  latent gives context-dependent logits (as the original's state-action MBC; gain 0.01, so the weights
  start almost uniform).

``K = 1`` is BC(T) (SB3's ``ActorCriticPolicy`` with a diagonal Gaussian), ``K > 1`` BC-GMM(T) (the
original's ``MixtureSameFamily`` policy). The loss is imitation's BC loss, the mean negative log-likelihood
minus ``bc.entropy_weight`` times the entropy, where the mixture entropy is the "independent_gaussian"
approximation ``sum_k w_k H(N_k) + H(w)``. Minibatches of ``bc.batch_size`` come from a fresh shuffle of
the examples every epoch with the last incomplete batch dropped (imitation's data loader: 30
demonstrations and batch 4 give 7 steps per epoch, 210,000 Adam steps in the paper's 30,000 epochs).

Speed: the network (:class:`~vigor.policy.mdn.MixtureDensityMLP`) has hand-written gradients on one flat
parameter tensor, Adam is one kernel over it, and subnormal floats are flushed to zero while training. A
logging block's minibatches are gathered in one indexing op from a ``[epochs, N]`` tensor of permutations
drawn from a dedicated generator.

Unused mixture components (no responsibility for any demonstration) only feel the entropy bonus, so Adam
raises their log-std by about the learning rate per step (about +60 over the paper's schedule), as in the
original; evaluation picks the best component per metric, so they do not hide the useful ones.

In the shared driver, one iteration is a logging block of about ``LOG_BLOCKS``-th of the epochs (at most
``MAX_LOG_EPOCHS``): a ``metrics.csv`` row with the full-data ``bc/loss``, ``bc/nll``, ``bc/entropy``,
``bc/epochs`` and the evaluation of the current policies every ``evaluation.every`` blocks, and a
checkpoint (network, Adam, shuffle generator, early-stopping state). The policies are the network's
Gaussians at every train and test context, evaluated per component (the original always evaluated
component 0). When the mixture weights are trained, evaluation still treats every component as one
solution, as for VIGOR. ``config.iterations`` does not set the length of training (``bc.epochs`` does;
progress is reported in epochs).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from vigor.demos.split import ExperimentData
from vigor.errors import UserError
from vigor.evaluation import evaluation_bytes
from vigor.methods.driver import Method
from vigor.optim import Adam, EarlyStopping
from vigor.policy.gmm import GaussianMixtures
from vigor.policy.mdn import MixtureDensityMLP
from vigor.runtime import PhaseTimer, flush_denormals, seed_everything
from vigor.settings import TrajectoryBCConfig

#: Metrics rows per run (at most ``MAX_LOG_EPOCHS`` epochs per block).
LOG_BLOCKS = 30
MAX_LOG_EPOCHS = 1000


def check_bc_config(bc: TrajectoryBCConfig, num_examples: int) -> None:
    """One-line error when the minibatch is larger than the demonstrations (the ranges of every other
    setting are checked when the config is resolved)."""
    if not 1 <= bc.batch_size <= num_examples:
        raise UserError(
            f"bc.batch_size={bc.batch_size}: must be between 1 and the {num_examples} demonstrations"
        )


class TrajectoryBCTrainer:
    """Minibatch training of a :class:`MixtureDensityMLP` on ``(context, weights)`` examples.

    Args:
        inputs: ``[N, c]`` contexts, one row per demonstration; targets: ``[N, D]`` its ProMP weights.
        generator: draws the per-epoch shuffles (the network is initialised from torch's global generator).
    """

    def __init__(
        self, inputs: torch.Tensor, targets: torch.Tensor, bc: TrajectoryBCConfig, generator: torch.Generator
    ) -> None:
        check_bc_config(bc, len(inputs))
        self.bc = bc
        self.inputs = inputs.float().contiguous()
        self.targets = targets.float().contiguous()
        self.net = MixtureDensityMLP(
            self.inputs.shape[1], self.targets.shape[1], bc.layers, bc.width, bc.num_components,
            bc.train_mixture_weights,
        )  # fmt: skip
        self.optimizer = Adam(self.net.params, bc.learning_rate, grad=self.net.grad)
        self.generator = generator
        self.epoch = 0  #: completed epochs
        self.stopped = False  #: early stopping ended the training
        #: with ``bc.patience``: on the full-data training loss (a Python float, hence float64), no warmup
        self.early = (
            EarlyStopping(self.optimizer, (), warmup=-1, patience=bc.patience, loss_dtype=torch.float64)
            if bc.patience
            else None
        )

    @property
    def steps_per_epoch(self) -> int:
        return len(self.inputs) // self.bc.batch_size

    @property
    def done(self) -> bool:
        return self.stopped or self.epoch >= self.bc.epochs

    def train(self, num_epochs: int) -> int:
        """Run up to ``num_epochs`` epochs (fewer at the end or on early stopping); return how many ran."""
        num_epochs = min(num_epochs, self.bc.epochs - self.epoch)
        if self.stopped or num_epochs <= 0:
            return 0
        N, B, S = len(self.inputs), self.bc.batch_size, self.steps_per_epoch
        order = torch.rand(num_epochs, N, generator=self.generator).argsort(dim=1)[:, : S * B].reshape(-1, B)
        batches = zip(self.inputs[order].unbind(0), self.targets[order].unbind(0), strict=True)
        step, weight = self.net.loss_and_grad, self.bc.entropy_weight
        update = self.optimizer.step
        ran = 0
        # Adam's moments of near-zero gradients become subnormal floats late in training, which the CPU
        # handles in slow microcode
        with flush_denormals(), torch.no_grad():
            for i, (x, y) in enumerate(batches, start=1):
                step(x, y, weight)
                update()
                if i % S == 0:
                    ran += 1
                    if self.early is not None and self._stop_early():
                        break
        self.epoch += ran
        return ran

    def _stop_early(self) -> bool:
        """After an epoch: :attr:`early` (one member) tracks the best full-data training loss; after
        ``patience`` epochs without a strictly better one it restores the best parameters (those at the
        start if none was finite) and training stops. Running out of epochs keeps the last parameters."""
        loss = self.net.loss_terms(self.inputs, self.targets, self.bc.entropy_weight)["loss"]
        early = self.early
        early.update(torch.tensor([loss], dtype=torch.float64), {})
        early.epoch += 1  # the completed epochs, as :attr:`epoch` counts them
        self.stopped = not bool(early.active[0])
        if self.stopped:  # training is over: moments that a diverged epoch left NaN are never used again,
            for moment in (self.optimizer.exp_avg, self.optimizer.exp_avg_sq):  # and a checkpoint holds
                moment.nan_to_num_(nan=0.0, posinf=0.0, neginf=0.0)  # finite values only (vigor.runs)
        return self.stopped

    def metrics(self) -> dict[str, float]:
        terms = self.net.loss_terms(self.inputs, self.targets, self.bc.entropy_weight)
        row = {f"bc/{k}": v for k, v in terms.items()}
        # Components without responsibility only feel the entropy bonus, so Adam raises their log-std at
        # about the learning rate per step (as in the original): report log-stds, not stds.
        log_std = self.net.log_std
        row["bc/mean_log_std"] = float(log_std.mean())
        row["bc/max_log_std"] = float(log_std.max())
        return row

    def policies(self, contexts: torch.Tensor) -> GaussianMixtures:
        """The network's mixtures at ``contexts [C, c]`` as float64 :class:`GaussianMixtures`."""
        means, stds, _ = self.net.distribution(contexts.reshape(len(contexts), -1).float())
        chols = torch.diag_embed(stds.double()).expand(len(contexts), -1, -1, -1).clone()
        return GaussianMixtures(means.double(), chols)

    def mixture_weights(self, contexts: torch.Tensor) -> torch.Tensor:
        """``[C, K]``."""
        return self.net.distribution(contexts.reshape(len(contexts), -1).float())[2]

    def state_dict(self) -> dict:
        return {
            "epoch": self.epoch,
            "stopped": self.stopped,
            "params": self.net.params.clone(),
            "adam": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "early_stopping": None if self.early is None else self.early.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        if state["params"].shape != self.net.params.shape:
            raise UserError("checkpoint: its network does not match the run's bc settings")
        self.epoch, self.stopped = state["epoch"], state["stopped"]
        self.net.params.copy_(state["params"])
        self.optimizer.load_state_dict(state["adam"])
        self.generator.set_state(state["generator"])
        if self.early is not None:
            self.early.load_state_dict(state["early_stopping"])


def demonstration_examples(data: ExperimentData, source: str) -> tuple[torch.Tensor, torch.Tensor]:
    """``[Ct * n, c]`` contexts (each train context once per demonstration), ``[Ct * n, D]`` weights."""
    if data.expert_weights is None:
        raise UserError(f"{source}: has no ProMP weights, which trajectory BC imitates")
    weights = np.asarray(data.expert_weights)
    Ct, n, D = weights.shape
    contexts = np.repeat(np.asarray(data.train_contexts).reshape(Ct, -1), n, axis=0)
    return torch.as_tensor(contexts, dtype=torch.float32), torch.as_tensor(
        weights.reshape(Ct * n, D), dtype=torch.float32
    )


def fit_trajectory_bc(
    contexts: np.ndarray | torch.Tensor,
    weights: np.ndarray | torch.Tensor,
    bc: TrajectoryBCConfig,
    seed: int = 0,
) -> TrajectoryBCTrainer:
    """Train on ``contexts [Ct, c]`` with demonstrations ``weights [Ct, n, D]`` for all ``bc.epochs`` (or
    until early stopping) and return the trainer; no run directory. The same network as
    :class:`TrajectoryBC` trains with the same seed and data."""
    generator = seed_everything(seed)
    weights = torch.as_tensor(weights, dtype=torch.float32)
    Ct, n, D = weights.shape
    inputs = torch.as_tensor(contexts, dtype=torch.float32).reshape(Ct, -1).repeat_interleave(n, dim=0)
    trainer = TrajectoryBCTrainer(inputs, weights.reshape(Ct * n, D), bc, generator)
    every = log_every(bc.epochs)  # the run's blocks, so both draw the same shuffles
    while not trainer.done:
        trainer.train(every)
    return trainer


def log_every(epochs: int) -> int:
    """Epochs per logging block: about ``LOG_BLOCKS`` rows, at most ``MAX_LOG_EPOCHS`` epochs each."""
    return max(1, min(MAX_LOG_EPOCHS, math.ceil(epochs / LOG_BLOCKS)))


class TrajectoryBC(Method):
    """BC(T): per context one Gaussian over ProMP weights from an MLP of the context (module docstring)."""

    name = "bc-t"
    progress_unit = "epochs"
    # As the original logged: beside the sampled headline, each component's mean weights, since a wide
    # fitted Gaussian can hide a mean that works (docs/decisions.md, "Trajectory BC: what is evaluated").
    component_means = True

    def setup(self) -> None:
        config, task = self.config, self.task
        generator = seed_everything(config.seed)
        source = "built-in demonstrations" if config.data.demos == "builtin" else config.data.demos
        inputs, targets = demonstration_examples(self.data, source)
        if targets.shape[1] != task.promp.num_params:
            raise UserError(
                f"{source}: weights have {targets.shape[1]} parameters, "
                f"the task's ProMP {task.promp.num_params}"
            )
        self.trainer = TrajectoryBCTrainer(inputs, targets, config.bc, generator)
        self.contexts = torch.as_tensor(self.data.contexts, dtype=torch.float32)
        self.block_epochs = log_every(config.bc.epochs)

    @property
    def num_iterations(self) -> int:
        return math.ceil(self.config.bc.epochs / self.block_epochs)

    def memory_bytes(self) -> int:
        """The network's float32 parameters with their gradient and Adam's two moments (4 copies; a fifth,
        the early-stopping snapshot, with ``bc.patience``), and while a checkpoint is written two more of
        parameters, moments and snapshot each (the state's clones and the file's content, built in
        place), and the evaluation of every context's components (small unless
        ``evaluation.samples_per_component`` is large). The demonstrations are small. Measured against
        peaks in benchmarks/memory_estimate.py."""
        bc, task = self.config.bc, self.task
        context_dim = math.prod(self.data.contexts.shape[1:])
        parameters = MixtureDensityMLP.num_parameters(
            context_dim,
            task.promp.num_params,
            bc.layers,
            bc.width,
            bc.num_components,
            bc.train_mixture_weights,
        )
        snapshot = 1 if bc.patience else 0
        samples = self.config.evaluation.samples_per_component
        evaluation = evaluation_bytes(task, len(self.data.contexts), bc.num_components, samples)
        return 4 * parameters * (4 + snapshot + 2 * (3 + snapshot)) + evaluation

    def finished(self, iteration: int) -> bool:
        return self.trainer.done

    def progress(self, iteration: int) -> tuple[int, int]:
        return self.trainer.epoch, self.config.bc.epochs

    def update(self, iteration: int, timer: PhaseTimer) -> dict[str, float]:
        with timer("training"):
            self.trainer.train(self.block_epochs)
        return {**self.trainer.metrics(), "bc/epochs": self.trainer.epoch}

    def policies(self) -> GaussianMixtures:
        return self.trainer.policies(self.contexts)

    def state_dict(self) -> dict:
        return {
            "trainer": self.trainer.state_dict(),
            "mixture_weights": self.trainer.mixture_weights(self.contexts),
        }

    def load_state_dict(self, state: dict) -> None:
        self.trainer.load_state_dict(state["trainer"])


class TrajectoryMixtureBC(TrajectoryBC):
    """BC-GMM(T): per context a mixture of ``bc.num_components`` Gaussians (module docstring)."""

    name = "bcgmm-t"
