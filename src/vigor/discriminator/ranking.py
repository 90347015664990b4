"""The D-REX reward (Brown et al. 2019; paper B.1): an ensemble of 1d-CNN returns trained to rank samples by
their noise level with the pairwise Bradley-Terry loss.

A sample's predicted return ``R(O)`` is the network's trajectory logit (the sum over steps of the stepwise
output of :class:`~vigor.discriminator.nets.EnsembleDiscriminator`, the same network VIGOR uses, here with
batch norm). For a pair ``(i, j)`` whose noise levels differ, the loss is the two-way cross-entropy of
``softmax(R_i, R_j)`` against the lower-noise sample, i.e. ``softplus(R_worse - R_better)``; pairs at the
same level (ties) carry no ranking information and are skipped (the original labelled them "first is
better").

Training (:meth:`RankingRewardEnsemble.fit`), per member and independently but with all ``E`` members in one
batched model, on the machinery VIGOR's discriminators share (:mod:`vigor.discriminator.members`):

* every member shuffles the whole ranked data set with its own generator; its last
  ``ceil(validation_split * N)`` samples are its validation set;
* every epoch a fresh shuffle of the member's training set, minibatches of ``batch_size``; inside a
  minibatch element ``i`` is paired with element ``i + 1`` (cyclically), ties skipped, the loss is the mean
  over the remaining pairs; Adam with per-member steps (:class:`vigor.optim.Adam`);
* the validation loss is the same loss over **all** non-tie pairs of the validation set (eval mode): the
  expectation the minibatch pairs estimate, without the noise of one random pairing;
* early stopping per member as VIGOR's discriminators (the first ``warmup + 1`` epochs never count, then
  ``patience``; without a non-tie pair in the validation sets all ``max_epochs`` run); a stopped member is
  frozen and gets its best snapshot back. Unlike VIGOR's warm-started per-iteration training, this is a
  one-off fit, so a member that runs out of ``max_epochs`` also gets its best validation snapshot back
  (the intended ``restore_best``).

All randomness (initial weights, shuffles, dropout masks) comes from generators derived from the seed, so a
fit is reproducible; :meth:`state_dict` stores the trained networks for a resumed run.

Shapes: ``E`` members, ``N`` samples, ``T`` steps, ``F`` descriptor features.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import scipy.stats
import torch
import torch.nn.functional as F

from vigor.discriminator.members import EarlyStopping, MemberEnsemble, gather_members
from vigor.errors import UserError
from vigor.optim import Adam
from vigor.runtime import flush_denormals, stop_requested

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


def _epoch_row(
    p: EarlyStopping, trained: torch.Tensor, train_loss: torch.Tensor, val_loss: torch.Tensor
) -> dict[str, float]:
    """What :meth:`RankingRewardEnsemble.fit`'s ``on_epoch`` receives after epoch ``p.epoch`` (means of
    empty selections are NaN)."""
    return {
        "epoch": p.epoch,
        "active_members": int(trained.sum()),
        "loss": float(train_loss[trained].mean()),
        "validation_loss": float(val_loss[trained].mean()),
        "best_validation_loss": float(p.best_loss[p.has_best].mean()),
    }


def all_pairs_ranking_loss(returns: torch.Tensor, levels: torch.Tensor) -> torch.Tensor:
    """The mean D-REX loss over all ordered non-tie pairs: ``[E, n]`` returns and levels -> ``[E]`` (NaN for
    a member without any such pair)."""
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
    return torch.where(count > 0, total / count.clamp(min=1), math.nan)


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
class RankingRewardEnsemble(MemberEnsemble):
    """``E`` D-REX return networks as one batched model, trained once on noise-ranked samples.

    Args:
        config: architecture and training hyperparameters (the run's ``discriminator`` section; its
            ``loss`` is ignored: the ranking loss always uses the summed trajectory logit).
        num_features: ``F``; num_steps: ``T`` (checked on every call).
        seed: seeds the initial weights, the shuffles and the dropout masks.
        device: where the networks live; CUDA when available if ``None``.
    """

    _checkpoint_name = "reward"
    _noun = "ranking reward networks"

    # ------------------------------------------------------------------------------------------ training
    @flush_denormals()  # subnormal gradients late in training slow every step down (see vigor.runtime)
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
        ``checkpoint`` receives the fit's whole state (networks, optimiser, early-stopping bookkeeping, data
        split, generators); passing that dict back as ``resume`` (same data, same ensemble config)
        continues after that epoch and ends bit-identically to an uninterrupted fit. The callback also
        runs right after an epoch in which a stop was requested (:func:`vigor.runtime.stop_requested`), and
        may then end the fit by raising.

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
        x, levels, num_train = self._ranked(descriptors, levels)
        N = x.shape[0]
        self._weights_changed()
        opt = self._new_optimizer()  # a one-off fit: fresh Adam moments
        p = self._early_stopping(opt, ("loss",))
        if resume is None:
            order = self._permutations(N)  # [E, N]: each member its own copy of the data set
        else:
            order = self._resume(resume, opt, p, N)
        train_index, val_index = order[:, :num_train], order[:, num_train:]
        x_train, l_train = x[train_index], levels[train_index]  # [E, n, T, F], [E, n]
        x_val, l_val = x[val_index], levels[val_index]

        # validation sets without a non-tie pair (validation_split 0, or a single level) measure nothing:
        # then, as for VIGOR's discriminators without one, every member runs all max_epochs
        validating = l_val.shape[1] > 0 and bool((l_val.amin(dim=1) < l_val.amax(dim=1)).all())
        last_saved = time.monotonic()
        while p.epoch < self.config.max_epochs and bool(p.active.any()):
            trained = p.active.clone()
            train_loss = self._train_epoch(opt, x_train, l_train, p.active)
            val_loss = torch.full_like(train_loss, math.nan)
            counts = p.counting and validating  # the first warmup + 1 epochs never count
            if counts:
                val_loss = all_pairs_ranking_loss(self._returns(x_val), l_val)
            p.update(val_loss if counts else None, {"loss": train_loss})
            if on_epoch is not None:
                on_epoch(_epoch_row(p, trained, train_loss, val_loss))
            p.epoch += 1
            due = time.monotonic() - last_saved >= checkpoint_every_s or stop_requested()  # a signal: now
            if checkpoint is not None and due:
                checkpoint({"progress": p.state_dict(), "order": order.cpu(), "optimizer": opt.state_dict(),
                            "ensemble": self.state_dict(), "num_samples": N})  # fmt: skip
                last_saved = time.monotonic()
        p.restore(p.active & p.has_best)  # ran out of epochs: back to the best validation state as well
        self.network.eval()
        # a one-off optimiser: only the weights handed on count, and a member that stopped without any
        # finite validation loss was handed back its random initial network
        self._refuse_diverged(self._non_finite(opt, opt.flat) | (~p.active & ~p.has_best))
        return self._results(p, x_val, l_val)

    def _ranked(
        self, descriptors: torch.Tensor, levels: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, int]:
        """The checked descriptors ``[N, T, F]`` and levels ``[N]`` on the device; the training set size."""
        x = self._training_input(descriptors, "descriptors", 3)
        levels = torch.as_tensor(levels, dtype=torch.int64).to(self.device).flatten()
        N = x.shape[0]
        if levels.numel() != N:
            raise ValueError(f"need one level per sample, got {levels.numel()} for {N}")
        num_train = N - math.ceil(self.config.validation_split * N)
        if num_train < 2:
            raise ValueError(f"too few ranked samples ({N}) for a training and a validation set")
        return x, levels, num_train

    def _results(self, p: EarlyStopping, x_val: torch.Tensor, l_val: torch.Tensor) -> dict[str, object]:
        """:meth:`fit`'s results: the early-stopping record and the quality on the validation sets."""
        returns = self._returns(x_val)
        val_loss = all_pairs_ranking_loss(returns, l_val)
        quality = [ranking_quality(returns[e].cpu(), l_val[e].cpu()) for e in range(self.num_members)]
        members = {
            "epochs": p.epochs.tolist(),
            "best_epoch": p.best_epoch.tolist(),
            "loss": p.last["loss"].tolist(),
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

    def _resume(self, state: dict, opt: Adam, progress: EarlyStopping, num_samples: int) -> torch.Tensor:
        """Load a fit state of :meth:`fit`'s ``checkpoint`` into the networks, ``opt``, ``progress`` and the
        generators; returns the members' data orders ``[E, N]``."""
        if state.get("num_samples") != num_samples:
            raise UserError(
                f"reward-learning checkpoint is for {state.get('num_samples')} ranked samples, "
                f"this run has {num_samples}"
            )
        self.load_state_dict(state["ensemble"])  # copies into the parameters, i.e. into ``opt.flat``
        opt.load_state_dict(state["optimizer"])
        progress.load_state_dict(state["progress"])
        return state["order"].to(self.device)

    def _train_epoch(
        self, opt: Adam, x: torch.Tensor, levels: torch.Tensor, active: torch.Tensor
    ) -> torch.Tensor:
        """One epoch of the active members on ``x`` ``[E, n, T, F]``, ``levels`` ``[E, n]``; returns the
        ``[E]`` sample-weighted mean of the minibatch losses (training mode)."""

        def minibatch(index: torch.Tensor, members: torch.Tensor) -> tuple[torch.Tensor]:
            returns = self._training_logits(x, index, members).sum(dim=-1)
            return (ranking_loss(returns.float(), gather_members(levels, index, members)),)

        (loss,) = self._run_epoch(opt, x.shape[1], active, minibatch)
        return loss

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
    def member_returns(self, descriptors: torch.Tensor) -> torch.Tensor:
        """``[N, T, F]`` -> ``[E, N]`` float64 predicted return of every member (float32 network)."""
        x = torch.as_tensor(descriptors)
        return self._returns(self._prepare(x, "descriptors")).double().to(x.device)
