"""Training the discriminator ensemble: one :meth:`DiscriminatorEnsemble.fit` call per VIGOR iteration.

Follows the original implementation's discriminator training (``VIGOR_DRE.train``), per member and
independently, but with all ``E`` members in one batched model (the shared machinery is
:class:`~vigor.discriminator.members.MemberEnsemble`):

* data: expert label 1 / weight 1, learner label 0 / weight ``Ne / Nl``; in every minibatch the weights are
  divided by their batch mean. The learner samples are shuffled (each member its own order), then
  learner and expert samples are interleaved, learner first and spread evenly, and the last
  ``ceil(validation_split * (Ne + Nl))`` slots are the validation set (30 experts / 36 learners:
  4 learners + 3 experts). The experts are shuffled once, by a permutation fixed by the seed, the same
  for every member and every fit: as the original shuffles its flattened expert array once, so the
  held-out experts are a random draw across the train contexts, always the same ones. (In context
  order they would all be the last context's, which would then train on fewer demonstrations than the
  others, and with many contexts the last ones would never be positives.)
* every epoch: a fresh shuffle of the training set per member, minibatches of ``batch_size``, Adam.
* warm start: the networks and the Adam moments persist across calls; only early stopping resets.
* early stopping per member (:class:`~vigor.optim.EarlyStopping`): the first
  ``warmup + 1`` epochs never count, then ``patience``; a member that stops gets its best snapshot back,
  but only then: as in the original, a member that runs out of epochs keeps its last weights. A stopped
  member is frozen for the rest of the call, parameters and Adam state alike.

All randomness (initial weights, shuffles, dropout masks) comes from generators the ensemble owns, so a run
is reproducible from its seed and resumes bit-identically from :meth:`DiscriminatorEnsemble.state_dict`.
Initial weights and shuffles come from one generator per member, so without dropout a member trains
exactly (up to float rounding) as it would alone; the dropout masks of all members come from one stream.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from vigor.discriminator.config import DiscriminatorConfig
from vigor.discriminator.members import MemberEnsemble, derived_seed, gather_members
from vigor.runtime import flush_denormals

#: validation minibatches are twice the training batch size in the original
VALIDATION_BATCH_FACTOR = 2
#: the per-member metrics of an epoch, in the order :meth:`DiscriminatorEnsemble.fit` returns them
METRICS = ("loss", "accuracy", "validation_loss", "validation_accuracy")

#: ``(samples [E, n, T, F], labels [n], weights [n])``
Split = tuple[torch.Tensor, torch.Tensor, torch.Tensor]


def interleave_order(num_first: int, num_second: int) -> torch.Tensor:
    """Slot order that spreads two arrays evenly, the first array first.

    Sample ``i`` of the first array sits at relative position ``i / num_first``, sample ``j`` of the second
    at ``j / num_second``; slots are sorted by position, ties going to the first array. Returns ``[N]``
    indices into ``cat([first, second])``. For 36 learners (first) and 30 experts the last 7 slots hold
    4 learners and 3 experts, as the original's split of its shipped data.
    """
    # exact rational comparison i/n1 < j/n2  <=>  i*n2 < j*n1 (integer keys, no float ties)
    keys = [(i * num_second, 0, i) for i in range(num_first)]
    keys += [(j * num_first, 1, num_first + j) for j in range(num_second)]
    return torch.tensor([index for *_, index in sorted(keys)], dtype=torch.int64)


class DiscriminatorEnsemble(MemberEnsemble):
    """The ``E`` discriminators of VIGOR: network, optimiser and training, warm-started across calls (the
    arguments are :class:`~vigor.discriminator.members.MemberEnsemble`'s)."""

    _checkpoint_name = "discriminator"
    _noun = "discriminators"

    def __init__(
        self,
        config: DiscriminatorConfig,
        num_features: int,
        num_steps: int,
        seed: int,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__(config, num_features, num_steps, seed, device)
        #: seeds :meth:`expert_order`; part of the checkpoint, as everything a resumed fit depends on
        self.expert_order_seed = derived_seed(seed, 3)
        #: persists across fits (warm start): the parameters are views of its flat buffer
        self.optimizer = self._new_optimizer()
        self.num_fits = 0
        #: ``[E]`` per-member values of the last :meth:`fit` (the returned metrics are their means)
        self.member_metrics: dict[str, torch.Tensor] = {}

    # ------------------------------------------------------------------------------------------ training
    @flush_denormals()  # subnormal gradients late in training slow every step down (see vigor.runtime)
    def fit(self, expert: torch.Tensor, learner: torch.Tensor) -> dict[str, float]:
        """One VIGOR iteration of discriminator training (every member continues from its current state).

        Args:
            expert: ``[Ne, T, F]`` expert descriptors, the same for all members and fits (shuffled by
                :meth:`expert_order`).
            learner: ``[E, Nl, T, F]`` learner descriptors, member ``e`` gets its own fresh samples
                ``learner[e]``.

        Returns:
            The members' means of: ``loss`` and ``accuracy`` (training loss and trajectory-level accuracy,
            summed logit > 0 <=> expert, of the last recorded epoch, over its minibatches in training
            mode, i.e. with dropout, as a training loop logs them), ``validation_loss`` and
            ``validation_accuracy`` (same epoch, eval mode; NaN without a validation set) and ``epochs``
            (history length: executed epochs minus a stopping epoch).
        """
        cfg = self.config
        train, val = self._layout(expert, learner)
        num_val = val[1].numel()
        self._weights_changed()
        stopping = self._early_stopping(self.optimizer, METRICS)
        nan = torch.full((self.num_members,), math.nan, device=self.device)
        while stopping.epoch < cfg.max_epochs and bool(stopping.active.any()):
            train_loss, train_acc = self._train_epoch(*train, stopping.active)
            # warmup epochs never count, so their validation pass is skipped (except a last epoch's,
            # whose values would be reported)
            validate = num_val and (stopping.counting or stopping.epoch == cfg.max_epochs - 1)
            val_loss, val_acc = self._evaluate(*val) if validate else (nan, nan)
            # without a validation set there is nothing to stop on, so all max_epochs run
            counts = stopping.counting and num_val > 0
            values = (train_loss, train_acc, val_loss, val_acc)
            stopping.update(val_loss if counts else None, dict(zip(METRICS, values, strict=True)))
            stopping.epoch += 1

        self.network.eval()
        # warm-started: weights and Adam moments carry over to the next fit, so a member that diverged in
        # this one (early stopping restores its weights, not its moments) would turn NaN at every later step
        opt = self.optimizer
        state = (opt.flat, opt.exp_avg, opt.exp_avg_sq)
        self._refuse_diverged(~torch.isfinite(stopping.last["loss"]) | self._non_finite(opt, *state))
        self.num_fits += 1
        last = stopping.last
        self.member_metrics = {
            **{key: value.detach().cpu() for key, value in last.items()},
            "epochs": stopping.epochs.cpu(),
        }
        metrics = {key: float(value.mean()) for key, value in last.items()}
        metrics["epochs"] = float(stopping.epochs.double().mean())
        return metrics

    def _layout(self, expert: torch.Tensor, learner: torch.Tensor) -> tuple[Split, Split]:
        """The training and validation sets of every member (see the module docstring)."""
        E, cfg = self.num_members, self.config
        expert = self._training_input(expert, "expert", 3)
        learner = self._training_input(learner, "learner", 4)
        if learner.shape[0] != E:
            raise ValueError(f"learner must be [{E}, Nl, T, F], got {list(learner.shape)}")
        Ne, Nl = expert.shape[0], learner.shape[1]
        if Ne == 0 or Nl == 0:
            raise ValueError("fit needs at least one expert and one learner sample")
        expert = expert[self.expert_order(Ne)]

        # The original shuffles the learner array every iteration (not the experts); it decides which
        # learners land in the validation slots. Each member shuffles its own samples.
        learner = gather_members(learner, self._permutations(Nl))
        slots = interleave_order(Nl, Ne).to(self.device)
        data = torch.cat([learner, expert.expand(E, *expert.shape)], dim=1)[:, slots]  # [E, N, T, F]
        labels = torch.cat([torch.zeros(Nl), torch.ones(Ne)]).to(self.device)[slots]
        weights = torch.cat([torch.full((Nl,), Ne / Nl), torch.ones(Ne)]).to(self.device)[slots]
        N = Ne + Nl
        num_train = N - math.ceil(cfg.validation_split * N)
        train = (data[:, :num_train], labels[:num_train], weights[:num_train])
        val = (data[:, num_train:], labels[num_train:], weights[num_train:])
        return train, val

    def expert_order(self, num_experts: int) -> torch.Tensor:
        """``[Ne]``: the fixed permutation of the experts every fit uses, drawn from
        :attr:`expert_order_seed` afresh each time (the same permutation for the same ``Ne``)."""
        generator = torch.Generator().manual_seed(self.expert_order_seed)
        return torch.randperm(num_experts, generator=generator).to(self.device)

    def _loss(self, logits: torch.Tensor, labels: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """Per-member weighted BCE: ``logits`` ``[E, b, T]``, ``labels``/``weights`` ``[E, b]`` -> ``[E]``."""
        weights = weights / weights.mean(dim=1, keepdim=True)  # normalised per minibatch (original)
        if self.config.loss == "stepwise":
            # every step carries its trajectory's label and weight; mean over all b*T entries
            T = logits.shape[-1]
            loss = F.binary_cross_entropy_with_logits(
                logits,
                labels.unsqueeze(-1).expand(-1, -1, T),
                weights.unsqueeze(-1).expand(-1, -1, T),
                reduction="none",
            )
            return loss.mean(dim=(1, 2))
        loss = F.binary_cross_entropy_with_logits(logits.sum(-1), labels, weights, reduction="none")
        return loss.mean(dim=1)

    def _train_epoch(
        self, x: torch.Tensor, labels: torch.Tensor, weights: torch.Tensor, active: torch.Tensor
    ) -> list[torch.Tensor]:
        """One epoch of the active members on ``x`` ``[E, n, T, F]``; returns ``[E]`` loss and accuracy."""

        def minibatch(index: torch.Tensor, members: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            yb, wb = labels[index], weights[index]
            logits = self._training_logits(x, index, members).float()
            correct = ((logits.detach().sum(-1) > 0) == (yb > 0.5)).sum(dim=1)
            return self._loss(logits, yb, wb), correct

        return self._run_epoch(self.optimizer, x.shape[1], active, minibatch)

    @torch.no_grad()
    def _evaluate(
        self, x: torch.Tensor, labels: torch.Tensor, weights: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Validation loss and accuracy ``[E]`` in eval mode: ``x`` ``[E, n, T, F]``, ``labels`` ``[n]``."""
        E, n = x.shape[:2]
        self.network.eval()
        total_loss = x.new_zeros(E)
        correct = x.new_zeros(E)
        size = VALIDATION_BATCH_FACTOR * self.config.batch_size
        for start in range(0, n, size):
            xb = x[:, start : start + size]
            yb = labels[start : start + size].expand(E, -1)
            wb = weights[start : start + size].expand(E, -1)
            with self._autocast:
                logits = self.network(xb).float()
            total_loss += self._loss(logits, yb, wb) * xb.shape[1]
            correct += ((logits.sum(-1) > 0) == (yb > 0.5)).sum(dim=1)
        return total_loss / n, correct / n

    # --------------------------------------------------------------------------------------- inference
    @torch.no_grad()
    def stepwise_logits(self, descriptors: torch.Tensor) -> torch.Tensor:
        """``[N, T, F]`` -> ``[E, N, T]`` float64 stepwise logits of every member (eval mode, chunked).

        Returned on the device of ``descriptors`` (CPU for numpy input).
        """
        x = torch.as_tensor(descriptors)
        out_device = x.device
        x = self._prepare(x, "descriptors", 3)
        self.network.eval()
        chunks = [
            self.network(x[i : i + self.config.chunk_size]).double()
            for i in range(0, x.shape[0], self.config.chunk_size)
        ]
        if not chunks:
            return torch.zeros(self.num_members, 0, self.num_steps, dtype=torch.float64, device=out_device)
        return torch.cat(chunks, dim=1).to(out_device)

    # ------------------------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue bit-identically: weights, BN statistics, Adam moments
        and step counts, generator states, the number of fits so far and the seed of the experts' order."""
        return {
            **super().state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "num_fits": self.num_fits,
            "expert_order_seed": self.expert_order_seed,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` into an ensemble built with the same config and shapes."""
        super().load_state_dict(state)
        self.optimizer.load_state_dict(state["optimizer"])
        self.num_fits = int(state["num_fits"])
        seed = state["expert_order_seed"]
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
            raise ValueError(f"discriminators.expert_order_seed: {seed!r} is no seed")
        self.expert_order_seed = seed
