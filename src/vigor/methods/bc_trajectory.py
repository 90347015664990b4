"""Trajectory-based behavioural cloning: BC(T) and BC-GMM(T) (paper appendix B.3, Tables 6 and 7;
reference spec sections 6.2 and 9.4).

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

Speed: the examples fit in a few kilobytes, so every cost is per-step overhead. The parameters live in one
flat float32 tensor, the forward and backward passes are written out by hand (about 40 small tensor ops
per step, no autograd graph; ``tests/test_bc_trajectory.py`` checks the gradient against autograd on
torch's ``MixtureSameFamily``), Adam is one fused kernel over the flat tensor, and subnormal floats are
flushed to zero while training. A logging block's minibatches are gathered in one indexing op from a
``[epochs, N]`` tensor of permutations drawn from a dedicated generator.

Unused mixture components (no responsibility for any demonstration) only feel the entropy bonus, so Adam
raises their log-std by about the learning rate per step (about +60 over the paper's schedule), as in the
original; evaluation picks the best component per metric, so they do not hide the useful ones.

The run writes what VIGOR's does: a ``metrics.csv`` row per logging block (about 1000 epochs; column
``iteration`` = epochs completed) with the full-data ``bc/loss``, ``bc/nll``, ``bc/entropy`` and the
evaluation of the current policies every ``evaluation.every`` blocks; a checkpoint per block (network,
Adam, shuffle generator, early-stopping state, and the ``policies`` that ``vigor evaluate`` and ``vigor
plot`` read); and at the end ``summary.json`` and the plots from the network's Gaussians at every train and
test context, evaluated per component (the original always evaluated component 0, spec 6.2). When the
mixture weights are trained, evaluation still treats every component as one solution, as for VIGOR.
``config.iterations`` does not set the length of training (``bc.epochs`` does; progress is reported in
epochs); the final evaluation uses the evaluation seed of iteration ``config.iterations - 1``, as
``vigor evaluate`` does.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from vigor.config import Config, TrajectoryBCConfig
from vigor.errors import UserError
from vigor.methods.common import (
    ExperimentData,
    PhaseTimer,
    ProgressCallback,
    evaluate_splits,
    seed_everything,
    write_results,
)
from vigor.optim import Adam
from vigor.policy.gmm import GaussianMixtures
from vigor.runs import RunDirectory
from vigor.runtime import flush_denormals
from vigor.tasks.base import Task

#: Metrics rows per run (at most ``MAX_LOG_EPOCHS`` epochs per block).
LOG_BLOCKS = 30
MAX_LOG_EPOCHS = 1000

_LOG_2PI = math.log(2.0 * math.pi)


class MixtureDensityMLP:
    """Context -> mixture of ``K`` diagonal Gaussians over ``D`` weights, with hand-written gradients.

    Shapes: ``B`` examples, ``c`` context dimensions.

    Attributes:
        params: the flat float32 parameter vector; ``grad`` its gradient (filled by :meth:`loss_and_grad`).
    """

    def __init__(
        self,
        context_dim: int,
        dim: int,
        layers: int,
        width: int,
        num_components: int,
        train_weights: bool,
    ) -> None:
        self.dim, self.num_components = dim, num_components
        self.train_weights = train_weights and num_components > 1
        shapes: list[tuple[int, ...]] = []
        fan_in = context_dim
        for _ in range(layers):
            shapes += [(width, fan_in), (width,)]
            fan_in = width
        self.num_layers = layers
        self.head_outputs = num_components * dim + (num_components if self.train_weights else 0)
        shapes += [(self.head_outputs, fan_in), (self.head_outputs,), (num_components, dim)]
        self.shapes = shapes
        self.params = torch.zeros(sum(math.prod(s) for s in shapes))
        self.grad = torch.zeros_like(self.params)
        self._p = self._views(self.params)
        self._g = self._views(self.grad)
        self.initialize()

    def _views(self, flat: torch.Tensor) -> list[torch.Tensor]:
        views, offset = [], 0
        for shape in self.shapes:
            size = math.prod(shape)
            views.append(flat[offset : offset + size].view(shape))
            offset += size
        return views

    def initialize(self) -> None:
        """SB3's orthogonal initialisation from torch's global generator; biases and log-stds 0."""
        with torch.no_grad():
            self.params.zero_()
            for i in range(self.num_layers):
                torch.nn.init.orthogonal_(self._p[2 * i], gain=math.sqrt(2.0))
            head = self._p[2 * self.num_layers]
            K, D = self.num_components, self.dim
            for k in range(K):  # one linear head per component, as separately initialised modules
                torch.nn.init.orthogonal_(head[k * D : (k + 1) * D], gain=0.01)
            if self.train_weights:
                torch.nn.init.orthogonal_(head[K * D :], gain=0.01)

    @property
    def log_std(self) -> torch.Tensor:
        """``[K, D]``."""
        return self._p[-1]

    def _forward(self, x: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor | None]:
        """Hidden activations (input first), means ``[B, K, D]`` and logits ``[B, K]`` (None if uniform)."""
        hidden = [x]
        h = x
        p = self._p
        for i in range(self.num_layers):
            h = torch.tanh(torch.addmm(p[2 * i + 1], h, p[2 * i].t()))
            hidden.append(h)
        out = torch.addmm(p[2 * self.num_layers + 1], h, p[2 * self.num_layers].t())
        KD = self.num_components * self.dim
        means = out[:, :KD].view(-1, self.num_components, self.dim)
        logits = out[:, KD:] if self.train_weights else None
        return hidden, means, logits

    def distribution(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Means ``[B, K, D]``, standard deviations ``[K, D]``, mixture weights ``[B, K]`` at ``x [B, c]``."""
        with torch.no_grad():
            _, means, logits = self._forward(x)
            if logits is None:
                weights = torch.full((len(x), self.num_components), 1.0 / self.num_components)
            else:
                weights = torch.softmax(logits, -1)
            return means.clone(), torch.exp(self.log_std).clone(), weights

    def _terms(self, x: torch.Tensor, y: torch.Tensor):
        hidden, means, logits = self._forward(x)
        s = self.log_std
        inv_std = torch.exp(-s)
        z = (y[:, None, :] - means) * inv_std  # [B, K, D] whitened residuals
        zz = z * z
        component_entropy = s.sum(-1) + 0.5 * self.dim * (1.0 + _LOG_2PI)  # [K]
        # log N_k(y) = -zz/2 - sum(s) - D/2 log 2pi = -zz/2 - H_k + D/2
        component_log_prob = -0.5 * zz.sum(-1) - component_entropy + 0.5 * self.dim  # [B, K]
        if logits is None:
            log_weights = torch.full((1, self.num_components), -math.log(self.num_components))
        else:
            log_weights = torch.log_softmax(logits, -1)
        joint = component_log_prob + log_weights  # [B, K]
        return hidden, z, zz, inv_std, component_entropy, log_weights, joint

    def loss_terms(self, x: torch.Tensor, y: torch.Tensor, entropy_weight: float) -> dict[str, float]:
        """Mean NLL, mean (approximate) entropy and the loss ``nll - entropy_weight * entropy``."""
        with torch.no_grad():
            _, _, _, _, component_entropy, log_weights, joint = self._terms(x, y)
            nll = -float(torch.logsumexp(joint, -1).mean())
            weights = torch.exp(log_weights)
            entropy = float(((weights * (component_entropy - log_weights)).sum(-1)).mean())
        return {"loss": nll - entropy_weight * entropy, "nll": nll, "entropy": entropy}

    def loss_and_grad(self, x: torch.Tensor, y: torch.Tensor, entropy_weight: float) -> None:
        """Write the gradient of ``mean NLL - entropy_weight * mean entropy`` over the batch into ``grad``.

        With responsibilities ``r = softmax_k(log w_k + log N_k(y))`` and ``z = (y - mu) / sigma``:
        d(-log p)/d mu_k = -r_k z_k / sigma_k, d(-log p)/d s_k = -r_k (z_k^2 - 1) for the log-std ``s``,
        d(-log p)/d logits = w - r; the entropy ``sum_k w_k (H_k - log w_k)`` has dH/ds_k = w_k and
        dH/d logits_j = w_j (g_j - sum_k w_k g_k) with ``g = H - log w``.
        """
        B = x.shape[0]
        hidden, z, zz, inv_std, component_entropy, log_weights, joint = self._terms(x, y)
        g = self._g
        L = self.num_layers
        responsibility = torch.softmax(joint, -1)  # [B, K]
        d_clp = responsibility.mul_(-1.0 / B)  # d loss / d log N_k(y_b)
        grad_mean = (d_clp[..., None] * z) * inv_std  # [B, K, D]
        torch.sum(d_clp[..., None] * (zz - 1.0), 0, out=g[-1])
        if self.train_weights:
            weights = torch.exp(log_weights)
            gain = component_entropy - log_weights
            d_entropy = weights * (gain - (weights * gain).sum(-1, keepdim=True))
            d_logits = weights / B + d_clp - (entropy_weight / B) * d_entropy
            g[-1].sub_(weights.sum(0)[:, None], alpha=entropy_weight / B)
            d_out = torch.cat((grad_mean.view(B, -1), d_logits), 1)
        else:
            g[-1].sub_(entropy_weight / self.num_components)
            d_out = grad_mean.view(B, -1)
        torch.mm(d_out.t(), hidden[L], out=g[2 * L])
        torch.sum(d_out, 0, out=g[2 * L + 1])
        d_h = d_out @ self._p[2 * L]
        for i in range(L - 1, -1, -1):
            h = hidden[i + 1]
            d_pre = d_h * (1.0 - h * h)
            torch.mm(d_pre.t(), hidden[i], out=g[2 * i])
            torch.sum(d_pre, 0, out=g[2 * i + 1])
            if i > 0:
                d_h = d_pre @ self._p[2 * i]


def check_bc_config(bc: TrajectoryBCConfig, num_examples: int) -> None:
    """One-line errors for settings that cannot train."""
    if bc.num_components < 1 or bc.layers < 0 or bc.width < 1:
        raise UserError(
            f"bc.num_components={bc.num_components}, bc.layers={bc.layers}, bc.width={bc.width}: "
            "need at least 1 component, 0 layers and width 1"
        )
    if not 1 <= bc.batch_size <= num_examples:
        raise UserError(
            f"bc.batch_size={bc.batch_size}: must be between 1 and the {num_examples} demonstrations"
        )
    if bc.epochs < 1 or bc.patience < 0:
        raise UserError(
            f"bc.epochs={bc.epochs}, bc.patience={bc.patience}: need epochs >= 1 and patience >= 0"
        )
    if bc.learning_rate <= 0 or bc.entropy_weight < 0:
        raise UserError(
            f"bc.learning_rate={bc.learning_rate}, bc.entropy_weight={bc.entropy_weight}: "
            "need a positive learning rate and a non-negative entropy weight"
        )


@dataclass
class _EarlyStopping:
    best_loss: float = math.inf
    best_params: torch.Tensor | None = None
    bad_epochs: int = 0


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
        self.early = _EarlyStopping()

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
        step, weight, patience = self.net.loss_and_grad, self.bc.entropy_weight, self.bc.patience
        update = self.optimizer.step
        ran = 0
        # Adam's moments of near-zero gradients become subnormal floats late in training, which made the
        # steps up to 3x slower
        with flush_denormals(), torch.no_grad():
            for i, (x, y) in enumerate(batches, start=1):
                step(x, y, weight)
                update()
                if i % S == 0:
                    ran += 1
                    if patience and self._stop_early():
                        break
        self.epoch += ran
        return ran

    def _stop_early(self) -> bool:
        """After an epoch: track the best full-data training loss; on ``patience`` epochs without a better
        one, restore the best parameters and stop."""
        loss = self.net.loss_terms(self.inputs, self.targets, self.bc.entropy_weight)["loss"]
        early = self.early
        if loss < early.best_loss:
            early.best_loss, early.best_params, early.bad_epochs = loss, self.net.params.clone(), 0
            return False
        early.bad_epochs += 1
        if early.bad_epochs < self.bc.patience:
            return False
        self.net.params.copy_(early.best_params)
        self.stopped = True
        return True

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
        early = self.early
        return {
            "epoch": self.epoch,
            "stopped": self.stopped,
            "params": self.net.params.clone(),
            "adam": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "early_stopping": {
                "best_loss": early.best_loss,
                "best_params": None if early.best_params is None else early.best_params.clone(),
                "bad_epochs": early.bad_epochs,
            },
        }

    def load_state_dict(self, state: dict) -> None:
        if state["params"].shape != self.net.params.shape:
            raise UserError("checkpoint: its network does not match the run's bc settings")
        self.epoch, self.stopped = state["epoch"], state["stopped"]
        self.net.params.copy_(state["params"])
        self.optimizer.load_state_dict(state["adam"])
        self.generator.set_state(state["generator"])
        self.early = _EarlyStopping(**state["early_stopping"])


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
    :func:`train_bc_trajectory` trains with the same seed and data."""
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


def _checkpoint(trainer: TrajectoryBCTrainer, contexts: torch.Tensor, elapsed_s: float, block: int) -> dict:
    return {
        "trainer": trainer.state_dict(),
        "block": block,
        "policies": trainer.policies(contexts).state_dict(),
        "mixture_weights": trainer.mixture_weights(contexts),
        "torch_rng": torch.get_rng_state(),
        "elapsed_s": elapsed_s,
    }


def train_bc_trajectory(
    config: Config,
    task: Task,
    data: ExperimentData,
    run: RunDirectory,
    resume: bool = False,
    progress: ProgressCallback | None = None,
) -> dict[str, object]:
    """Train BC(T) (``bc.num_components = 1``) or BC-GMM(T) (``> 1``), write the run directory and return
    the summary (see the module docstring)."""
    bc = config.bc
    generator = seed_everything(config.seed)
    source = "built-in demonstrations" if config.data.demos == "builtin" else config.data.demos
    inputs, targets = demonstration_examples(data, source)
    if targets.shape[1] != task.promp.num_params:
        raise UserError(
            f"{source}: weights have {targets.shape[1]} parameters, the task's ProMP {task.promp.num_params}"
        )
    trainer = TrajectoryBCTrainer(inputs, targets, bc, generator)
    contexts = torch.as_tensor(data.contexts, dtype=torch.float32)
    every = log_every(bc.epochs)
    block, elapsed_s = 0, 0.0
    checkpoint = run.load_checkpoint() if resume else None
    if checkpoint is not None:
        trainer.load_state_dict(checkpoint["trainer"])
        torch.set_rng_state(checkpoint["torch_rng"])
        block, elapsed_s = checkpoint["block"], checkpoint["elapsed_s"]
    for name in ("metrics.csv", "timings.csv"):
        run.truncate_rows(name, trainer.epoch)

    final_key = config.iterations - 1  # the evaluation seed of `vigor evaluate`
    splits = None
    while not trainer.done:
        started = time.perf_counter()
        timer = PhaseTimer()
        with timer("training"):
            trainer.train(every)
        row: dict[str, float] = {"iteration": trainer.epoch}
        metrics = trainer.metrics()
        if trainer.done or block % config.evaluation.every == 0:
            with timer("evaluation"):
                key = final_key if trainer.done else trainer.epoch
                evaluation_row, splits = evaluate_splits(config, task, trainer.policies(contexts), data, key)
            metrics.update(evaluation_row)
        block += 1
        elapsed_s += time.perf_counter() - started
        row["wall_time_s"] = elapsed_s
        row.update(metrics)
        run.append_row("metrics.csv", row)
        run.append_row(
            "timings.csv",
            {"iteration": trainer.epoch, **timer.seconds, "total": time.perf_counter() - started},
        )
        run.save_checkpoint(_checkpoint(trainer, contexts, elapsed_s, block))
        if progress is not None:
            progress(trainer.epoch, bc.epochs, row)

    if splits is None:  # resumed after training had finished
        _, splits = evaluate_splits(config, task, trainer.policies(contexts), data, final_key)
    return write_results(run, config, task, data, splits, elapsed_s)
