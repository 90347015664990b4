"""The D-REX reward (Brown et al. 2019; paper B.1): an ensemble of 1d-CNN returns trained to rank samples by
their noise level with the pairwise Bradley-Terry loss.

A sample's predicted return ``R(O)`` is the network's trajectory logit (the sum over steps of the stepwise
output of :class:`~vigor.discriminator.nets.EnsembleDiscriminator`, the same network VIGOR uses, here with
batch norm). For a pair ``(i, j)`` whose noise levels differ, the loss is the two-way cross-entropy of
``softmax(R_i, R_j)`` against the lower-noise sample, i.e. ``softplus(R_worse - R_better)``; pairs at the
same level (ties) carry no ranking information and are skipped (the original labelled them "first is
better", pitfall 19).

Training (:meth:`RankingRewardEnsemble.fit`), per member and independently but with all ``E`` members in one
batched model, as :class:`~vigor.discriminator.training.DiscriminatorEnsemble`:

* every member shuffles the whole ranked data set with its own generator; its last
  ``ceil(validation_split * N)`` samples are its validation set;
* every epoch a fresh shuffle of the member's training set, minibatches of ``batch_size``; inside a
  minibatch element ``i`` is paired with element ``i + 1`` (cyclically), ties skipped, the loss is the mean
  over the remaining pairs; Adam (:class:`~vigor.discriminator.training.MaskedAdam`);
* the validation loss is the same loss over **all** non-tie pairs of the validation set (eval mode): the
  expectation the minibatch pairs estimate, without the noise of one random pairing;
* early stopping per member as VIGOR's discriminators (the first ``warmup + 1`` epochs never count, then
  ``patience``); a stopped member is frozen and gets its best snapshot back. Unlike VIGOR's warm-started
  per-iteration training, this is a one-off fit, so a member that runs out of ``max_epochs`` also gets its
  best validation snapshot back (the intended ``restore_best``).

All randomness (initial weights, shuffles, dropout masks) comes from generators derived from the seed, so a
fit is reproducible; :meth:`state_dict` stores the trained networks for a resumed run.

Shapes: ``E`` members, ``N`` samples, ``T`` steps, ``F`` descriptor features.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from copy import deepcopy

import numpy as np
import scipy.stats
import torch
import torch.nn.functional as F

from vigor.discriminator.config import DiscriminatorConfig
from vigor.discriminator.nets import DropoutMasks, EnsembleDiscriminator
from vigor.discriminator.training import (
    MaskedAdam,
    broadcast_members,
    default_device,
    derived_seed,
    gather_members,
    resolve_precision,
    seeded_generator,
    training_autocast,
)
from vigor.errors import UserError
from vigor.runtime import flush_denormals

#: Maximum validation samples per block of the all-pairs validation loss (memory only).
_PAIR_BLOCK = 2048


# --------------------------------------------------------------------------------------------- losses
def bradley_terry(
    return_i: torch.Tensor, return_j: torch.Tensor, level_i: torch.Tensor, level_j: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pair D-REX loss and validity mask (all arguments broadcast against each other).

    The lower noise level is the better sample: the loss is ``-log softmax(R_i, R_j)[better]`` =
    ``softplus(R_worse - R_better)``. Ties (equal levels) are invalid and get loss 0.

    Returns:
        ``(loss, valid)``.
    """
    valid = level_i != level_j
    sign = torch.where(level_i < level_j, 1.0, -1.0).to(return_i.dtype)  # +1: i is better
    loss = F.softplus(-sign * (return_i - return_j))
    return torch.where(valid, loss, 0.0), valid


def ranking_loss(returns: torch.Tensor, levels: torch.Tensor) -> torch.Tensor:
    """The minibatch D-REX loss: element ``i`` paired with ``i + 1`` (cyclically), ties skipped.

    Args:
        returns: ``[E, b]`` predicted returns; levels: ``[E, b]`` (or ``[b]``) noise levels, lower = better.

    Returns:
        ``[E]`` the mean loss over each member's valid pairs (0 where a minibatch has none).
    """
    levels = levels.expand_as(returns)
    loss, valid = bradley_terry(returns, returns.roll(-1, dims=-1), levels, levels.roll(-1, dims=-1))
    return loss.sum(-1) / valid.sum(-1).clamp(min=1)


def all_pairs_ranking_loss(returns: torch.Tensor, levels: torch.Tensor) -> torch.Tensor:
    """The mean D-REX loss over all ordered non-tie pairs: ``[E, n]`` returns and levels -> ``[E]``."""
    E, n = returns.shape
    total = returns.new_zeros(E)
    count = returns.new_zeros(E)
    for start in range(0, n, _PAIR_BLOCK):
        block = slice(start, start + _PAIR_BLOCK)
        loss, valid = bradley_terry(
            returns[:, block, None], returns[:, None, :], levels[:, block, None], levels[:, None, :]
        )
        total += loss.sum((1, 2))
        count += valid.sum((1, 2))
    return total / count.clamp(min=1)


def ranking_quality(
    returns: np.ndarray | torch.Tensor, levels: np.ndarray | torch.Tensor
) -> dict[str, float]:
    """How well returns ``[n]`` rank samples by their noise levels ``[n]`` (lower level = better).

    Returns:
        ``spearman``: Spearman correlation of the return with the rank target ``-level`` (1 is perfect,
        NaN for constant returns);
        ``pair_accuracy``: fraction of non-tie pairs whose better sample has the higher return (equal
        returns count half).
    """
    r = torch.as_tensor(returns, dtype=torch.float64).flatten()
    lv = torch.as_tensor(levels).flatten()
    if r.numel() < 2 or bool((lv == lv[0]).all()):
        return {"spearman": math.nan, "pair_accuracy": math.nan}
    # constant returns rank nothing: the correlation is undefined
    constant = bool((r == r[0]).all())
    spearman = math.nan if constant else float(scipy.stats.spearmanr(r.numpy(), -lv.numpy()).statistic)
    correct = total = 0.0
    for start in range(0, r.numel(), _PAIR_BLOCK):
        ri, li = r[start : start + _PAIR_BLOCK, None], lv[start : start + _PAIR_BLOCK, None]
        better = li < lv[None, :]  # i better than j
        difference = ri - r[None, :]
        correct += float((better & (difference > 0)).sum()) + 0.5 * float((better & (difference == 0)).sum())
        total += float(better.sum())
    return {"spearman": spearman, "pair_accuracy": correct / total}


# ------------------------------------------------------------------------------------------- ensemble
@dataclasses.dataclass
class _FitProgress:
    """Where a :meth:`RankingRewardEnsemble.fit` stands between two epochs (tensors: ``[E]`` per member)."""

    epoch: int  #: the next epoch to run
    warmup: int  #: epochs still to run before validation counts (negative: counting)
    active: torch.Tensor  #: members still training
    has_best: torch.Tensor  #: members with a best validation snapshot
    best_loss: torch.Tensor
    best_epoch: torch.Tensor
    patience: torch.Tensor  #: epochs left without improvement
    epochs: torch.Tensor  #: recorded epochs
    last_loss: torch.Tensor  #: training loss of the last recorded epoch
    best_params: torch.Tensor  #: ``[P_total]`` the best snapshot of ``MaskedAdam.flat``
    best_buffers: list[torch.Tensor]  #: the best snapshot of the BN statistics

    @classmethod
    def start(
        cls, E: int, cfg: DiscriminatorConfig, flat: torch.Tensor, buffers: list[torch.Tensor],
        device: torch.device,
    ) -> _FitProgress:
        def full(value, dtype=torch.float32) -> torch.Tensor:
            return torch.full((E,), value, dtype=dtype, device=device)

        return cls(
            epoch=0,
            warmup=cfg.warmup,
            active=full(True, torch.bool),
            has_best=full(False, torch.bool),
            best_loss=full(math.inf),
            best_epoch=full(-1, torch.int64),
            patience=full(cfg.patience, torch.int64),
            epochs=full(0, torch.int64),
            last_loss=full(math.nan),
            best_params=flat.clone(),
            best_buffers=[b.clone() for b in buffers],
        )

    def state_dict(self) -> dict:
        """Copies (the fit goes on changing its tensors in place) on the CPU."""
        state = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        state["best_buffers"] = [b.detach().cpu().clone() for b in self.best_buffers]
        copies = {k: v.detach().cpu().clone() if torch.is_tensor(v) else v for k, v in state.items()}
        return {"progress": copies}

    @classmethod
    def from_state_dict(cls, state: dict, device: torch.device) -> _FitProgress:
        saved = dict(state["progress"])
        saved["best_buffers"] = [b.to(device) for b in saved["best_buffers"]]
        return cls(**{k: v.to(device) if torch.is_tensor(v) else v for k, v in saved.items()})


class RankingRewardEnsemble:
    """``E`` D-REX return networks as one batched model, trained once on noise-ranked samples.

    Args:
        config: architecture and training hyperparameters (the run's ``discriminator`` section; its
            ``loss`` is ignored: the ranking loss always uses the summed trajectory logit).
        num_features: ``F``; num_steps: ``T`` (checked on every call).
        seed: seeds the initial weights, the shuffles and the dropout masks.
        device: where the networks live; CUDA when available if ``None``.
    """

    def __init__(
        self,
        config: DiscriminatorConfig,
        num_features: int,
        num_steps: int,
        seed: int,
        device: torch.device | str | None = None,
    ) -> None:
        if config.batch_size < 2 or config.chunk_size < 1:
            raise UserError("discriminator.batch_size must be at least 2 (pairs) and chunk_size positive")
        if not 0.0 < config.validation_split < 1.0:
            raise UserError(
                f"discriminator.validation_split must be in (0, 1) for D-REX, got {config.validation_split}"
            )
        self.config = dataclasses.replace(config)
        self.num_features, self.num_steps = num_features, num_steps
        self.device = torch.device(device) if device is not None else default_device()
        E = config.num_discriminators
        initial = [seeded_generator(seed, 0, e) for e in range(E)]
        self.network = EnsembleDiscriminator.from_config(config, num_features, initial).to(self.device)
        self.network.eval()
        self.num_members = self.network.num_members
        self.shuffle_generators = [seeded_generator(seed, 1, e) for e in range(E)]
        self.dropout_masks = DropoutMasks(derived_seed(seed, 2), self.device)
        self._autocast = training_autocast(config, self.device)
        self._bf16_copy: torch.nn.Module | None = None

    # ------------------------------------------------------------------------------------------ training
    @flush_denormals()  # subnormal gradients late in training cost 3-4x (see vigor.runtime)
    def fit(
        self,
        descriptors: torch.Tensor,
        levels: torch.Tensor,
        checkpoint: Callable[[dict], None] | None = None,
        checkpoint_every_s: float = 300.0,
        resume: dict | None = None,
        on_epoch: Callable[[dict[str, float]], None] | None = None,
    ) -> dict[str, object]:
        """Train every member from its current weights on ranked samples.

        A fit of the paper's sizes runs for hours on a CPU (BENCHMARKS.md), so it can be interrupted and
        resumed: after an epoch, once ``checkpoint_every_s`` seconds have passed since the last call,
        ``checkpoint`` receives the fit's whole state (networks, optimiser, early-stopping bookkeeping,
        data split, generators); passing that dict back as ``resume`` (same data, same ensemble config)
        continues after that epoch and ends bit-identically to an uninterrupted fit.

        Args:
            descriptors: ``[N, T, F]`` descriptors of the ranked samples.
            levels: ``[N]`` integer noise levels (0 = least noise = ranked highest).
            checkpoint: called with the resumable state; checkpoint_every_s: seconds between calls.
            resume: a state ``checkpoint`` received.
            on_epoch: called after every epoch (before its checkpoint) with ``epoch`` (0-based),
                ``active_members`` (members that trained in it), their mean training ``loss`` and mean
                ``validation_loss`` (NaN during the warmup), and ``best_validation_loss`` (mean over the
                members with a best snapshot, NaN before).

        Returns:
            Means over the members of ``epochs`` (recorded epochs, a stopping epoch excluded),
            ``best_epoch`` (0-based; -1 while no epoch after the warmup ran), ``loss`` (training loss of
            the last recorded epoch), ``validation_loss`` (of the restored weights), ``validation_spearman``
            and ``validation_pair_accuracy`` (see :func:`ranking_quality`, each member on its own
            validation set), and ``members``: the same per member as lists.
        """
        cfg, E, dev = self.config, self.num_members, self.device
        x = self._prepare(descriptors, "descriptors")
        levels = torch.as_tensor(levels, dtype=torch.int64).to(dev).flatten()
        N = x.shape[0]
        if levels.numel() != N:
            raise ValueError(f"need one level per sample, got {levels.numel()} for {N}")
        num_val = math.ceil(cfg.validation_split * N)
        num_train = N - num_val
        if num_train < 2:
            raise ValueError(f"too few ranked samples ({N}) for a training and a validation set")
        opt = MaskedAdam(self.network.parameters(), cfg.learning_rate)
        buffers = list(self.network.buffers())
        if resume is None:
            order = self._permutations(N)  # [E, N]: each member its own copy of the data set
            p = _FitProgress.start(E, cfg, opt.flat, buffers, dev)
        else:
            order, p = self._resume(resume, opt, N)
        train_index, val_index = order[:, :num_train], order[:, num_train:]
        x_train, l_train = x[train_index], levels[train_index]  # [E, n, T, F], [E, n]
        x_val, l_val = x[val_index], levels[val_index]

        def restore(members: torch.Tensor) -> None:
            opt.flat.copy_(torch.where(opt.expand(members), p.best_params, opt.flat))
            for snapshot, b in zip(p.best_buffers, buffers, strict=True):
                b.copy_(torch.where(broadcast_members(members, b), snapshot, b))

        last_saved = time.monotonic()
        while p.epoch < cfg.max_epochs and bool(p.active.any()):
            trained = p.active.clone()
            train_loss = self._train_epoch(opt, x_train, l_train, p.active)
            val_loss = torch.full_like(train_loss, math.nan)
            if p.warmup >= 0:  # the first warmup + 1 epochs never count (no validation pass needed)
                p.warmup -= 1
                stop = torch.zeros_like(p.active)
            else:
                val_loss = all_pairs_ranking_loss(self._returns(x_val), l_val)
                improved = p.active & (val_loss < p.best_loss)
                p.best_loss = torch.where(improved, val_loss, p.best_loss)
                p.best_epoch = torch.where(improved, p.epoch, p.best_epoch)
                p.has_best |= improved
                if bool(improved.any()):
                    p.best_params.copy_(torch.where(opt.expand(improved), opt.flat, p.best_params))
                    for snapshot, b in zip(p.best_buffers, buffers, strict=True):
                        snapshot.copy_(torch.where(broadcast_members(improved, b), b, snapshot))
                p.patience = torch.where(improved, cfg.patience, p.patience - p.active.long())
                stop = p.active & ~improved & (p.patience <= 0)
            recorded = p.active & ~stop  # the epoch that triggers a stop is not part of the history
            p.epochs += recorded.long()
            p.last_loss = torch.where(recorded, train_loss, p.last_loss)
            if bool(stop.any()):
                restore(stop)
            p.active &= ~stop
            if on_epoch is not None:  # (means of empty selections are NaN)
                on_epoch({
                    "epoch": p.epoch,
                    "active_members": int(trained.sum()),
                    "loss": float(train_loss[trained].mean()),
                    "validation_loss": float(val_loss[trained].mean()),
                    "best_validation_loss": float(p.best_loss[p.has_best].mean()),
                })  # fmt: skip
            p.epoch += 1
            if checkpoint is not None and time.monotonic() - last_saved >= checkpoint_every_s:
                checkpoint({**p.state_dict(), "order": order.cpu(), "optimizer": opt.state_dict(),
                            "ensemble": self.state_dict(), "num_samples": N})  # fmt: skip
                last_saved = time.monotonic()
        restore(p.active & p.has_best)  # ran out of epochs: back to the best validation state as well

        self.network.eval()
        self._bf16_copy = None
        returns = self._returns(x_val)
        val_loss = all_pairs_ranking_loss(returns, l_val)
        quality = [ranking_quality(returns[e].cpu(), l_val[e].cpu()) for e in range(E)]
        members = {
            "epochs": p.epochs.tolist(),
            "best_epoch": p.best_epoch.tolist(),
            "loss": p.last_loss.tolist(),
            "validation_loss": val_loss.tolist(),
            "validation_spearman": [q["spearman"] for q in quality],
            "validation_pair_accuracy": [q["pair_accuracy"] for q in quality],
        }
        result: dict[str, object] = {key: float(np.mean(values)) for key, values in members.items()}
        result["members"] = members
        return result

    @staticmethod
    def completed_epochs(fit_state: dict) -> int:
        """The number of epochs a fit state of :meth:`fit`'s ``checkpoint`` has behind it."""
        return int(fit_state["progress"]["epoch"])

    def _resume(self, state: dict, opt: MaskedAdam, num_samples: int) -> tuple[torch.Tensor, _FitProgress]:
        """Load a fit state of :meth:`fit`'s ``checkpoint`` into the networks, ``opt`` and the generators."""
        if state.get("num_samples") != num_samples:
            raise UserError(
                f"reward-learning checkpoint is for {state.get('num_samples')} ranked samples, "
                f"this run has {num_samples}"
            )
        self.load_state_dict(state["ensemble"])  # copies into the parameters, i.e. into ``opt.flat``
        opt.load_state_dict(state["optimizer"])
        return state["order"].to(self.device), _FitProgress.from_state_dict(state, self.device)

    def _permutations(self, n: int, active: torch.Tensor | None = None) -> torch.Tensor:
        """``[E, n]`` one permutation per member from its generator (identity, no draw, when stopped)."""
        flags = [True] * self.num_members if active is None else active.tolist()
        identity = torch.arange(n)
        return torch.stack(
            [
                torch.randperm(n, generator=g) if flag else identity
                for g, flag in zip(self.shuffle_generators, flags, strict=True)
            ]
        ).to(self.device)

    def _train_epoch(
        self, opt: MaskedAdam, x: torch.Tensor, levels: torch.Tensor, active: torch.Tensor
    ) -> torch.Tensor:
        """One epoch of the active members on ``x`` ``[E, n, T, F]``, ``levels`` ``[E, n]``; returns the
        ``[E]`` sample-weighted mean of the minibatch losses (training mode)."""
        E, n = x.shape[:2]
        self.network.train()
        buffers = list(self.network.buffers())
        order = self._permutations(n, active)
        total = x.new_zeros(E)
        for start in range(0, n, self.config.batch_size):
            index = order[:, start : start + self.config.batch_size]
            xb = gather_members(x, index)
            lb = torch.gather(levels, 1, index)
            saved = [b.clone() for b in buffers]  # BN statistics of stopped members must not move
            with self._autocast:
                returns = self.network.trajectory_logits(xb, self.dropout_masks)
            returns = returns.float()
            loss = ranking_loss(returns, lb)
            opt.zero_grad()
            torch.where(active, loss, 0.0).sum().backward()
            opt.step(active)
            with torch.no_grad():
                for b, old in zip(buffers, saved, strict=True):
                    b.copy_(torch.where(broadcast_members(active, b), b, old))
                total += loss.detach() * index.shape[1]
        return total / n

    @torch.no_grad()
    def _returns(self, x: torch.Tensor) -> torch.Tensor:
        """``[E, n, T, F]`` (member-wise) or ``[n, T, F]`` (shared) -> ``[E, n]`` float32, eval mode."""
        self.network.eval()
        size = self.config.chunk_size
        n = x.shape[-3]
        if n == 0:
            return x.new_zeros(self.num_members, 0)
        part = (lambda i: x[:, i : i + size]) if x.dim() == 4 else (lambda i: x[i : i + size])
        return torch.cat([self.network.trajectory_logits(part(i)) for i in range(0, n, size)], dim=1)

    # --------------------------------------------------------------------------------------- inference
    def _prepare(self, x: torch.Tensor, name: str) -> torch.Tensor:
        x = torch.as_tensor(x)
        if x.dim() != 3 or tuple(x.shape[-2:]) != (self.num_steps, self.num_features):
            raise ValueError(
                f"{name}: expected [N, T={self.num_steps}, F={self.num_features}], got {list(x.shape)}"
            )
        return x.to(device=self.device, dtype=torch.float32)

    def member_returns(self, descriptors: torch.Tensor) -> torch.Tensor:
        """``[N, T, F]`` -> ``[E, N]`` float64 predicted return of every member (float32 network)."""
        x = torch.as_tensor(descriptors)
        return self._returns(self._prepare(x, "descriptors")).double().to(x.device)

    @torch.no_grad()
    def reward(self, descriptors: torch.Tensor) -> torch.Tensor:
        """``R(O)``: the mean over members of the predicted returns, ``[N, T, F]`` -> ``[N]`` float64, in
        the configured ``reward_precision`` (as VIGOR's reward pass)."""
        x = torch.as_tensor(descriptors)
        out_device = x.device
        x = self._prepare(x, "descriptors")
        network = self._inference_network()
        dtype = next(network.parameters()).dtype
        return network.mean_trajectory_logits(x.to(dtype), self.config.chunk_size).to(out_device)

    def _inference_network(self) -> torch.nn.Module:
        if resolve_precision(self.config.reward_precision, self.device) == torch.float32:
            self.network.eval()
            return self.network
        if self._bf16_copy is None:
            self._bf16_copy = deepcopy(self.network).to(torch.bfloat16).eval()
        return self._bf16_copy

    # ------------------------------------------------------------------------------------ checkpoints
    def _shape(self) -> dict:
        return {
            "num_members": self.num_members,
            "num_features": self.num_features,
            "num_steps": self.num_steps,
            "architecture": self.config.architecture,
        }

    def state_dict(self) -> dict:
        """The trained networks (weights and BN statistics) and the generator states."""
        return {
            "network": {k: v.detach().clone() for k, v in self.network.state_dict().items()},
            "shuffle_generators": [g.get_state() for g in self.shuffle_generators],
            "dropout_masks": self.dropout_masks.get_state(),
            "shape": self._shape(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` into an ensemble built with the same config and shapes."""
        if state.get("shape") != self._shape():
            raise UserError(f"reward checkpoint is for {state.get('shape')}, this run needs {self._shape()}")
        self.network.load_state_dict(state["network"])
        for g, g_state in zip(self.shuffle_generators, state["shuffle_generators"], strict=True):
            g.set_state(g_state)
        self.dropout_masks.set_state(state["dropout_masks"])
        self._bf16_copy = None
