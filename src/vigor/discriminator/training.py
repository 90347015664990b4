"""Training the discriminator ensemble: one :meth:`DiscriminatorEnsemble.fit` call per VIGOR iteration.

Follows the original ``VIGOR_DRE.train`` (reference spec 1.2), per member and independently, but with all
``E`` members in one batched model (:class:`~vigor.discriminator.nets.EnsembleDiscriminator`):

* data: expert label 1 / weight 1, learner label 0 / weight ``Ne / Nl``; in every minibatch the weights are
  divided by their batch mean. The learner samples are shuffled (each member its own order), then
  learner and expert samples are interleaved, learner first and spread evenly, and the last
  ``ceil(validation_split * (Ne + Nl))`` slots are the validation set (30 experts / 36 learners:
  4 learners + 3 experts). The expert order is fixed, so the same experts are always held out, as in the
  original (spec pitfall 6).
* every epoch: a fresh shuffle of the training set per member, minibatches of ``batch_size``, Adam.
* warm start: the networks and the Adam moments persist across calls; only early stopping resets.
* early stopping per member: the first ``warmup + 1`` epochs never count; afterwards an improvement of the
  validation loss snapshots the member and resets its patience, anything else costs one patience; at 0 the
  member stops and gets its best snapshot back (only then: a member that runs out of epochs keeps its last
  weights, pitfall 7). A stopped member is frozen for the rest of the call, parameters and Adam state alike,
  which :class:`MaskedAdam` implements with an ``active`` mask over the leading member dimension.

All randomness (initial weights, shuffles, dropout masks) comes from generators the ensemble owns, so a run
is reproducible from its seed and resumes bit-identically from :meth:`DiscriminatorEnsemble.state_dict`.
Initial weights and shuffles come from one generator per member, so without dropout a member trains
exactly (up to float rounding) as it would alone; the dropout masks of all members come from one stream.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from copy import deepcopy

import numpy as np
import torch
import torch.nn.functional as F

from vigor.discriminator.config import DiscriminatorConfig
from vigor.discriminator.nets import DropoutMasks, EnsembleDiscriminator
from vigor.errors import UserError
from vigor.runtime import flush_denormals

LOSSES = ("stepwise", "trajectory")
ADAM_BETAS, ADAM_EPS = (0.9, 0.999), 1e-8  #: torch.optim.Adam defaults, as in the original
#: validation minibatches are twice the training batch size in the original
VALIDATION_BATCH_FACTOR = 2


def default_device() -> torch.device:
    """CUDA when available, else CPU (chosen once per ensemble; CUDA is never required)."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def broadcast_members(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """``[E]`` -> ``[E, 1, ..., 1]`` broadcastable against ``like`` (leading member dimension)."""
    return mask.view(-1, *([1] * (like.dim() - 1)))


class MaskedAdam:
    """Adam (no weight decay) for parameters whose leading dimension indexes ensemble members.

    Every member has its own step count; :meth:`step` updates only the members in ``active`` and leaves
    the others' parameters, moments and step counts bit-for-bit unchanged. With all members active, each
    member follows ``torch.optim.Adam``'s update (same formula and order of operations).

    For speed the parameters are moved into ONE flat buffer :attr:`flat` (``[P_total]``, parameter after
    parameter, each parameter a contiguous ``[E, ...]`` block, so the module's own views and reshapes stay
    free): every parameter becomes a view of its block, and gradients accumulate in place into views of
    :attr:`flat_grad`. A step is then a dozen operations whatever the number of parameter tensors; per-member
    values reach the flat buffer through :meth:`expand` (one ``index_select``). Consequently the module must
    not be moved (``.to()``) after this optimiser is built.

    Args:
        params: the parameters, all ``[E, ...]`` on one device and dtype.
        lr: learning rate.
        betas, eps: Adam's constants (torch defaults).
    """

    def __init__(
        self, params: Iterable[torch.nn.Parameter], lr: float, betas: tuple[float, float] = ADAM_BETAS,
        eps: float = ADAM_EPS,
    ) -> None:
        self.params = list(params)
        self.lr, self.betas, self.eps = lr, betas, eps
        members = {p.shape[0] for p in self.params}
        if len(members) != 1:
            raise ValueError("all parameters need the same leading member dimension")
        (E,) = members
        first = self.params[0]
        self.flat = torch.empty(sum(p.numel() for p in self.params), dtype=first.dtype, device=first.device)
        self.flat_grad = torch.zeros_like(self.flat)
        member_of = []
        offset = 0
        with torch.no_grad():
            for p in self.params:
                n = p.numel()
                self.flat[offset:offset + n].copy_(p.reshape(-1))
                p.data = self.flat[offset:offset + n].view_as(p)
                p.grad = self.flat_grad[offset:offset + n].view_as(p)  # autograd accumulates in place
                member_of.append(torch.arange(E, device=first.device).repeat_interleave(n // E))
                offset += n
        self.member_of = torch.cat(member_of)  #: ``[P_total]`` the member owning each element of ``flat``
        self.steps = torch.zeros(E, dtype=torch.int64, device=first.device)
        self.exp_avg = torch.zeros_like(self.flat)
        self.exp_avg_sq = torch.zeros_like(self.flat)

    def expand(self, per_member: torch.Tensor) -> torch.Tensor:
        """``[E]`` -> ``[P_total]``: each member's value at every element of :attr:`flat` it owns."""
        return per_member.index_select(0, self.member_of)

    def zero_grad(self) -> None:
        # zero in place (not ``None``) so that the gradients stay views of ``flat_grad``
        self.flat_grad.zero_()

    @torch.no_grad()
    def step(self, active: torch.Tensor) -> None:
        """One Adam step for the members where ``active`` (``[E]`` bool) is true."""
        beta1, beta2 = self.betas
        self.steps += active.to(self.steps.dtype)
        # bias corrections per member in float64 (torch.optim.Adam computes them as Python floats); the
        # clamp only keeps never-stepped members finite, they are masked out below anyway
        step = self.steps.clamp(min=1).to(torch.float64)
        step_size = self.expand((self.lr / (1.0 - beta1**step)).to(self.flat.dtype))
        bias2_sqrt = self.expand((1.0 - beta2**step).sqrt().to(self.flat.dtype))
        m, v, g = self.exp_avg, self.exp_avg_sq, self.flat_grad
        new_m = m.lerp(g, 1.0 - beta1)
        new_v = v * beta2 + (1.0 - beta2) * g * g
        denom = (new_v.sqrt() / bias2_sqrt).add_(self.eps)
        new_flat = self.flat - step_size * (new_m / denom)
        if bool(active.all()):
            # the usual case: the same values, without three masked selects and the mask's expansion
            m.copy_(new_m)
            v.copy_(new_v)
            self.flat.copy_(new_flat)
            return
        mask = self.expand(active)
        m.copy_(torch.where(mask, new_m, m))
        v.copy_(torch.where(mask, new_v, v))
        self.flat.copy_(torch.where(mask, new_flat, self.flat))

    def state_dict(self) -> dict:
        return {"steps": self.steps.clone(), "exp_avg": self.exp_avg.clone(),
                "exp_avg_sq": self.exp_avg_sq.clone()}

    def load_state_dict(self, state: dict) -> None:
        self.steps.copy_(state["steps"])
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])


def gather_members(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``x[e, index[e]]`` for every member: ``x`` ``[E, n, ...]``, ``index`` ``[E, b]`` -> ``[E, b, ...]``.

    One ``index_select`` on the flattened samples (``take_along_dim`` is several times slower here).
    """
    E, n = x.shape[:2]
    flat_index = (index + n * torch.arange(E, device=index.device).unsqueeze(1)).reshape(-1)
    return x.reshape(E * n, *x.shape[2:]).index_select(0, flat_index).view(*index.shape, *x.shape[2:])


def interleave_order(num_first: int, num_second: int) -> torch.Tensor:
    """Slot order that spreads two arrays evenly, the first array first.

    Sample ``i`` of the first array sits at relative position ``i / num_first``, sample ``j`` of the second
    at ``j / num_second``; slots are sorted by position, ties going to the first array. Returns ``[N]``
    indices into ``cat([first, second])``. For 36 learners (first) and 30 experts the last 7 slots hold
    4 learners and 3 experts, as the original's split (spec 1.2, verified against the shipped data).
    """
    # exact rational comparison i/n1 < j/n2  <=>  i*n2 < j*n1 (integer keys, no float ties)
    keys = [(i * num_second, 0, i) for i in range(num_first)]
    keys += [(j * num_first, 1, num_first + j) for j in range(num_second)]
    return torch.tensor([index for *_, index in sorted(keys)], dtype=torch.int64)


def derived_seed(seed: int, *stream: int) -> int:
    """An independent seed per purpose, all derived from ``seed``: (0, e) initial weights of member ``e``,
    (1, e) shuffles of member ``e``, (2,) dropout masks."""
    state = np.random.SeedSequence([int(seed) % 2**64, *stream]).generate_state(1, dtype=np.uint64)[0]
    return int(state) & 0x7FFF_FFFF_FFFF_FFFF


def seeded_generator(seed: int, *stream: int) -> torch.Generator:
    return torch.Generator().manual_seed(derived_seed(seed, *stream))


def resolve_precision(
    precision: str, device: torch.device, option: str = "reward_precision"
) -> torch.dtype:
    """The dtype of a precision setting (``reward_precision``, ``training_precision``): ``float32``,
    ``bfloat16``, or ``auto``: bfloat16 on CPUs with native bfloat16 matrix units (AMX), where it makes
    the reward pass about 3x faster; float32 elsewhere (emulated bfloat16 is slow). ``option`` names the
    setting in the error message."""
    if precision == "float32":
        return torch.float32
    if precision == "bfloat16":
        return torch.bfloat16
    if precision != "auto":
        raise UserError(f"--set discriminator.{option}={precision!r}: choose auto, float32 or bfloat16")
    native = device.type == "cpu" and getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)()
    return torch.bfloat16 if native else torch.float32


def training_autocast(config: DiscriminatorConfig, device: torch.device) -> torch.autocast:
    """The autocast context of the training forward passes: bfloat16 mixed precision where
    ``config.training_precision`` resolves to it (weights, gradients, Adam and the loss stay float32),
    a no-op otherwise. Measured 2.7x faster per Box Pusher training step (BENCHMARKS.md)."""
    dtype = resolve_precision(config.training_precision, device, "training_precision")
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=dtype == torch.bfloat16)


class DiscriminatorEnsemble:
    """The ``E`` discriminators of VIGOR: network, optimiser and training, warm-started across calls.

    Args:
        config: architecture and training hyperparameters (``E = config.num_discriminators``).
        num_features: ``F``, descriptor features per step.
        num_steps: ``T``, steps per descriptor time series (checked on every call).
        seed: seeds the initial weights, the shuffles and the dropout masks.
        device: where the networks live; CUDA when available if ``None``.
    """

    def __init__(
        self, config: DiscriminatorConfig, num_features: int, num_steps: int, seed: int,
        device: torch.device | str | None = None,
    ) -> None:
        if config.loss not in LOSSES:
            raise UserError(f"discriminator.loss must be one of {', '.join(LOSSES)}, got {config.loss!r}")
        if config.batch_size < 1 or config.chunk_size < 1:
            raise UserError("discriminator.batch_size and discriminator.chunk_size must be positive")
        if not 0.0 <= config.validation_split < 1.0:
            raise UserError(
                f"discriminator.validation_split must be in [0, 1), got {config.validation_split}"
            )
        self.config = dataclasses.replace(config)
        self.num_features, self.num_steps = num_features, num_steps
        self.device = torch.device(device) if device is not None else default_device()
        E = config.num_discriminators
        # per-member generators: member e's weights and shuffles depend on (seed, e) only, not on E; the
        # weights are drawn on the CPU so that an ensemble starts from the same weights on every device
        initial = [seeded_generator(seed, 0, e) for e in range(E)]
        network = EnsembleDiscriminator.from_config(config, num_features, initial)
        self.network = network.to(self.device)
        self.network.eval()
        self.num_members = self.network.num_members
        self.optimizer = MaskedAdam(self.network.parameters(), config.learning_rate)
        # CPU generators: the permutations are tiny and moved to the device
        self.shuffle_generators = [seeded_generator(seed, 1, e) for e in range(E)]
        self.dropout_masks = DropoutMasks(derived_seed(seed, 2), self.device)
        self.num_fits = 0
        self._autocast = training_autocast(config, self.device)
        self._bf16_copy: tuple[int, torch.nn.Module] | None = None
        #: ``[E]`` per-member values of the last :meth:`fit` (the returned metrics are their means)
        self.member_metrics: dict[str, torch.Tensor] = {}

    # ------------------------------------------------------------------------------------------ training
    @flush_denormals()  # subnormal gradients late in training cost 3-4x (see vigor.runtime)
    def fit(self, expert: torch.Tensor, learner: torch.Tensor) -> dict[str, float]:
        """One VIGOR iteration of discriminator training (every member continues from its current state).

        Args:
            expert: ``[Ne, T, F]`` expert descriptors, the same for all members (in a fixed order).
            learner: ``[E, Nl, T, F]`` learner descriptors, member ``e`` gets its own fresh samples
                ``learner[e]``.

        Returns:
            The members' means of: ``loss`` and ``accuracy`` (training loss and trajectory-level accuracy,
            summed logit > 0 <=> expert, of the last recorded epoch, over its minibatches in training
            mode, i.e. with dropout, as a training loop logs them), ``validation_loss`` and
            ``validation_accuracy`` (same epoch, eval mode; NaN without a validation set) and ``epochs``
            (history length: executed epochs minus a stopping epoch).
        """
        E, cfg = self.num_members, self.config
        expert = self._prepare(expert, "expert", 3)
        learner = self._prepare(learner, "learner", 4)
        if learner.shape[0] != E:
            raise ValueError(f"learner must be [{E}, Nl, T, F], got {list(learner.shape)}")
        Ne, Nl = expert.shape[0], learner.shape[1]
        if Ne == 0 or Nl == 0:
            raise ValueError("fit needs at least one expert and one learner sample")

        # The original shuffles the learner array every iteration (not the experts); it decides which
        # learners land in the validation slots. Each member shuffles its own samples.
        learner = gather_members(learner, self._permutations(Nl))
        slots = interleave_order(Nl, Ne).to(self.device)
        data = torch.cat([learner, expert.expand(E, *expert.shape)], dim=1)[:, slots]  # [E, N, T, F]
        labels = torch.cat([torch.zeros(Nl), torch.ones(Ne)]).to(self.device)[slots]
        weights = torch.cat([torch.full((Nl,), Ne / Nl), torch.ones(Ne)]).to(self.device)[slots]
        N = Ne + Nl
        num_val = math.ceil(cfg.validation_split * N)
        num_train = N - num_val
        train = (data[:, :num_train], labels[:num_train], weights[:num_train])
        val = (data[:, num_train:], labels[num_train:], weights[num_train:])

        opt = self.optimizer
        best_params = opt.flat.clone()  # early-stopping snapshots (parameters, and BN statistics if any)
        buffers = list(self.network.buffers())
        best_buffers = [b.clone() for b in buffers]
        dev = self.device
        active = torch.ones(E, dtype=torch.bool, device=dev)
        best_loss = torch.full((E,), math.inf, device=dev)
        patience = torch.full((E,), cfg.patience, dtype=torch.int64, device=dev)
        warmup = cfg.warmup
        epochs = torch.zeros(E, dtype=torch.int64, device=dev)
        nan = torch.full((E,), math.nan, device=dev)
        last = {"loss": nan, "accuracy": nan, "validation_loss": nan, "validation_accuracy": nan}

        for epoch in range(cfg.max_epochs):
            if not bool(active.any()):
                break
            train_loss, train_acc = self._train_epoch(*train, active)
            # warmup epochs never count, so their validation pass is skipped (except a last epoch's,
            # whose values would be reported)
            validate = num_val and (warmup < 0 or epoch == cfg.max_epochs - 1)
            val_loss, val_acc = self._evaluate(*val) if validate else (nan, nan)
            if warmup >= 0 or not num_val:
                # warmup counts down to -1: the first warmup + 1 epochs never count; without a
                # validation set there is nothing to stop on, so all max_epochs run
                warmup -= 1
                stop = torch.zeros_like(active)
            else:
                improved = active & (val_loss < best_loss)
                best_loss = torch.where(improved, val_loss, best_loss)
                if bool(improved.any()):
                    best_params.copy_(torch.where(opt.expand(improved), opt.flat, best_params))
                    for snapshot, b in zip(best_buffers, buffers, strict=True):
                        snapshot.copy_(torch.where(broadcast_members(improved, b), b, snapshot))
                patience = torch.where(improved, cfg.patience, patience - active.long())
                stop = active & ~improved & (patience <= 0)
            # the epoch that triggers a stop is not part of the history (as in the original)
            recorded = active & ~stop
            epochs += recorded.long()
            new = {"loss": train_loss, "accuracy": train_acc, "validation_loss": val_loss,
                   "validation_accuracy": val_acc}
            last = {key: torch.where(recorded, new[key], last[key]) for key in last}
            if bool(stop.any()):
                opt.flat.copy_(torch.where(opt.expand(stop), best_params, opt.flat))
                for snapshot, b in zip(best_buffers, buffers, strict=True):
                    b.copy_(torch.where(broadcast_members(stop, b), snapshot, b))
            active = active & ~stop

        self.network.eval()
        self.num_fits += 1
        self.member_metrics = {**{key: value.detach().cpu() for key, value in last.items()},
                               "epochs": epochs.cpu()}
        metrics = {key: float(value.mean()) for key, value in last.items()}
        metrics["epochs"] = float(epochs.double().mean())
        return metrics

    def _permutations(self, n: int, active: torch.Tensor | None = None) -> torch.Tensor:
        """``[E, n]``: a random permutation of ``range(n)`` per member, from that member's generator.

        Stopped members (``active`` false) get the identity without drawing, so that every member's random
        stream, and hence its training, is the same as if it were trained alone.
        """
        flags = [True] * self.num_members if active is None else active.tolist()
        identity = torch.arange(n)
        return torch.stack([
            torch.randperm(n, generator=g) if flag else identity
            for g, flag in zip(self.shuffle_generators, flags, strict=True)
        ]).to(self.device)

    def _loss(self, logits: torch.Tensor, labels: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """Per-member weighted BCE: ``logits`` ``[E, b, T]``, ``labels``/``weights`` ``[E, b]`` -> ``[E]``."""
        weights = weights / weights.mean(dim=1, keepdim=True)  # normalised per minibatch (original)
        if self.config.loss == "stepwise":
            # every step carries its trajectory's label and weight; mean over all b*T entries
            T = logits.shape[-1]
            loss = F.binary_cross_entropy_with_logits(
                logits, labels.unsqueeze(-1).expand(-1, -1, T), weights.unsqueeze(-1).expand(-1, -1, T),
                reduction="none",
            )
            return loss.mean(dim=(1, 2))
        loss = F.binary_cross_entropy_with_logits(logits.sum(-1), labels, weights, reduction="none")
        return loss.mean(dim=1)

    def _train_epoch(
        self, x: torch.Tensor, labels: torch.Tensor, weights: torch.Tensor, active: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One epoch of the active members on ``x`` ``[E, n, T, F]``; returns ``[E]`` loss and accuracy."""
        E, n = x.shape[:2]
        self.network.train()
        buffers = list(self.network.buffers())  # BN statistics; none without batch norm
        # every member its own shuffle (each original DRE had its own DataLoader)
        order = self._permutations(n, active)
        total_loss = x.new_zeros(E)
        correct = x.new_zeros(E)
        for start in range(0, n, self.config.batch_size):
            index = order[:, start:start + self.config.batch_size]  # [E, b]
            xb = gather_members(x, index)
            yb, wb = labels[index], weights[index]
            saved = [b.clone() for b in buffers]  # BN running stats of stopped members must not move
            with self._autocast:
                logits = self.network(xb, self.dropout_masks)
            logits = logits.float()
            loss = self._loss(logits, yb, wb)
            self.optimizer.zero_grad()
            # members are independent, so the gradient of the sum is each member's own gradient; where()
            # rather than a product keeps a stopped member's NaN loss from poisoning the others
            torch.where(active, loss, 0.0).sum().backward()
            self.optimizer.step(active)
            with torch.no_grad():
                for b, old in zip(buffers, saved, strict=True):
                    b.copy_(torch.where(broadcast_members(active, b), b, old))
                b_size = index.shape[1]
                total_loss += loss.detach() * b_size
                correct += ((logits.detach().sum(-1) > 0) == (yb > 0.5)).sum(dim=1)
        return total_loss / n, correct / n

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
            xb = x[:, start:start + size]
            yb = labels[start:start + size].expand(E, -1)
            wb = weights[start:start + size].expand(E, -1)
            with self._autocast:
                logits = self.network(xb).float()
            total_loss += self._loss(logits, yb, wb) * xb.shape[1]
            correct += ((logits.sum(-1) > 0) == (yb > 0.5)).sum(dim=1)
        return total_loss / n, correct / n

    # --------------------------------------------------------------------------------------- inference
    def _prepare(self, x: torch.Tensor, name: str, dim: int) -> torch.Tensor:
        """Check ``[..., T, F]`` and convert to the networks' float32 on their device."""
        x = torch.as_tensor(x)
        if x.dim() != dim or tuple(x.shape[-2:]) != (self.num_steps, self.num_features):
            raise ValueError(f"{name}: expected {dim} dimensions ending in [T={self.num_steps}, "
                             f"F={self.num_features}], got {list(x.shape)}")
        return x.to(device=self.device, dtype=torch.float32)

    @torch.no_grad()
    def stepwise_logits(self, descriptors: torch.Tensor) -> torch.Tensor:
        """``[N, T, F]`` -> ``[E, N, T]`` float64 stepwise logits of every member (eval mode, chunked).

        Returned on the device of ``descriptors`` (CPU for numpy input).
        """
        x = torch.as_tensor(descriptors)
        out_device = x.device
        x = self._prepare(x, "descriptors", 3)
        self.network.eval()
        chunks = [self.network(x[i:i + self.config.chunk_size]).double()
                  for i in range(0, x.shape[0], self.config.chunk_size)]
        if not chunks:
            return torch.zeros(self.num_members, 0, self.num_steps, dtype=torch.float64, device=out_device)
        return torch.cat(chunks, dim=1).to(out_device)

    @torch.no_grad()
    def reward(self, descriptors: torch.Tensor) -> torch.Tensor:
        """The VIGOR reward ``phi``: mean over members of the summed stepwise logits (eval mode, chunked).

        Args:
            descriptors: ``[N, T, F]`` (float64 or float32; numpy accepted).

        Returns:
            ``[N]`` float64 on the device of ``descriptors``.
        """
        x = torch.as_tensor(descriptors)
        out_device = x.device
        x = self._prepare(x, "descriptors", 3)
        network = self._inference_network()
        dtype = next(network.parameters()).dtype
        return network.mean_trajectory_logits(x.to(dtype), self.config.chunk_size).to(out_device)

    def _inference_network(self) -> torch.nn.Module:
        """The network in eval mode, in the reward precision: a bfloat16 copy (cached until the next fit)
        where ``reward_precision`` asks for it, else the float32 network itself."""
        if resolve_precision(self.config.reward_precision, self.device) == torch.float32:
            self.network.eval()
            return self.network
        if self._bf16_copy is None or self._bf16_copy[0] != self.num_fits:
            copy = deepcopy(self.network).to(torch.bfloat16).eval()
            self._bf16_copy = (self.num_fits, copy)
        return self._bf16_copy[1]

    # ------------------------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue bit-identically: weights, BN statistics, Adam moments
        and step counts, generator states, and the number of fits so far."""
        return {
            "network": {k: v.detach().clone() for k, v in self.network.state_dict().items()},
            "optimizer": self.optimizer.state_dict(),
            "shuffle_generators": [g.get_state() for g in self.shuffle_generators],
            "dropout_masks": self.dropout_masks.get_state(),
            "num_fits": self.num_fits,
            "shape": {"num_members": self.num_members, "num_features": self.num_features,
                      "num_steps": self.num_steps, "architecture": self.config.architecture},
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` into an ensemble built with the same config and shapes."""
        expected = {"num_members": self.num_members, "num_features": self.num_features,
                    "num_steps": self.num_steps, "architecture": self.config.architecture}
        if state.get("shape") != expected:
            raise UserError(
                f"discriminator checkpoint is for {state.get('shape')}, this run needs {expected}"
            )
        self.network.load_state_dict(state["network"])
        self.optimizer.load_state_dict(state["optimizer"])
        for g, g_state in zip(self.shuffle_generators, state["shuffle_generators"], strict=True):
            g.set_state(g_state)
        self.dropout_masks.set_state(state["dropout_masks"])
        self.num_fits = int(state["num_fits"])
