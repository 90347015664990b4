"""What training ``E`` independent networks as one batched model needs, shared by VIGOR's discriminators
(:mod:`.training`) and D-REX's ranking reward networks (:mod:`.ranking`).

:class:`MemberEnsemble` owns the :class:`~vigor.discriminator.nets.EnsembleDiscriminator`, one generator per
member for its initial weights and its shuffles, the dropout masks, the training epoch loop (per-member
minibatch orders, masked Adam steps, frozen batch-norm statistics of stopped members), the inference network
of the reward pass, input checks and the checkpoint state; :meth:`MemberEnsemble._early_stopping` makes the
per-member early stopping of one fit (:class:`vigor.optim.EarlyStopping`, with best-weight snapshots, shared
with trajectory BC). A subclass adds its loss, its data layout and its metrics.

Every member only reads and writes its own slice of every parameter and buffer (the leading dimension), so
member ``e`` trains as it would alone (up to float rounding): its weights and shuffles come from generators
seeded by ``(seed, e)``; a stopped member is no longer computed (:func:`forward_members`), draws no
shuffles, and its parameters, Adam state and batch-norm statistics stay frozen; the ensemble's loss is the
sum of the members' losses, so each member gets its own gradient. Only the dropout masks of all members
come from one stream (the whole ensemble's masks are drawn even while some members have stopped).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Sequence
from copy import deepcopy

import numpy as np
import torch

from vigor.discriminator.config import DiscriminatorConfig
from vigor.discriminator.dropout import DropoutMasks, MemberSubsetMasks
from vigor.discriminator.nets import EnsembleDiscriminator
from vigor.errors import NumericalFailure, UserError
from vigor.optim import Adam, EarlyStopping
from vigor.runtime import exact_cuda_float32, native_bfloat16_units


# -------------------------------------------------------------------------------------------- helpers
def default_device() -> torch.device:
    """CUDA when available, else CPU (chosen once per ensemble; CUDA is never required)."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def gather_members(x: torch.Tensor, index: torch.Tensor, members: torch.Tensor | None = None) -> torch.Tensor:
    """``x[members[i], index[i]]`` for every row ``i`` of ``index``: ``x`` ``[E, n, ...]``, ``index``
    ``[E_a, b]``, ``members`` ``[E_a]`` member indices (all ``E`` members in order if ``None``) ->
    ``[E_a, b, ...]``.

    One ``index_select`` on the flattened samples (``take_along_dim`` is several times slower here).
    """
    E, n = x.shape[:2]
    if members is None:
        members = torch.arange(E, device=index.device)
    flat_index = (index + n * members.unsqueeze(1)).reshape(-1)
    return x.reshape(E * n, *x.shape[2:]).index_select(0, flat_index).view(*index.shape, *x.shape[2:])


def forward_members(
    network: EnsembleDiscriminator,
    descriptors: torch.Tensor,
    masks: DropoutMasks | None,
    members: torch.Tensor,
) -> torch.Tensor:
    """``network(descriptors, masks)`` for the ``members`` ``[E_a]`` (indices) alone:
    ``descriptors`` ``[E_a, B, T, F]`` -> ``[E_a, B, T]`` logits.

    The network runs on its parameters' rows of those members (``index_select``, so the gradients reach
    the whole parameters, zero for the other members), with the dropout masks the whole ensemble would
    draw (:class:`~vigor.discriminator.dropout.MemberSubsetMasks`); batch-norm statistics moved in training
    mode are written back to the members' rows. So the members compute what they would in the whole
    ensemble (up to float rounding: some kernels, such as the head's block matrix product, run on
    smaller shapes), and the stopped members of a fit cost no training passes (BENCHMARKS.md; the
    validation passes, 6-14 % of an epoch, still run the whole ensemble).
    """
    named = [*network.named_parameters(), *network.named_buffers()]
    state = {name: tensor.index_select(0, members) for name, tensor in named}
    if masks is not None:
        masks = MemberSubsetMasks(masks, network.num_members, members)
    logits = torch.func.functional_call(network, state, (descriptors, masks))
    with torch.no_grad():
        for name, buffer in network.named_buffers():
            buffer.index_copy_(0, members, state[name])
    return logits


def derived_seed(seed: int, *stream: int) -> int:
    """An independent seed per purpose, all derived from ``seed``: (0, e) initial weights of member ``e``,
    (1, e) shuffles of member ``e``, (2,) dropout masks, (3,) the order of a discriminator fit's experts."""
    state = np.random.SeedSequence([int(seed) % 2**64, *stream]).generate_state(1, dtype=np.uint64)[0]
    return int(state) & 0x7FFF_FFFF_FFFF_FFFF


def seeded_generator(seed: int, *stream: int) -> torch.Generator:
    return torch.Generator().manual_seed(derived_seed(seed, *stream))


def resolve_precision(precision: str, device: torch.device, option: str = "reward_precision") -> torch.dtype:
    """The dtype of a precision setting (``reward_precision``, ``training_precision``): ``float32``,
    ``bfloat16``, or ``auto``: bfloat16 on CPUs with native bfloat16 matrix units (AMX, or AVX-512's
    bfloat16 dot products: :func:`~vigor.runtime.native_bfloat16_units`), where the reward pass ran
    1.1-2.3x faster than in float32 (AVX-512 bfloat16) and, with AMX and the fused convolutions, 8x
    (BENCHMARKS.md); float32 elsewhere (emulated bfloat16 is slow). ``option`` names the setting in the
    error message."""
    if precision == "float32":
        return torch.float32
    if precision == "bfloat16":
        return torch.bfloat16
    if precision != "auto":
        raise UserError(f"--set discriminator.{option}={precision!r}: choose auto, float32 or bfloat16")
    native = device.type == "cpu" and native_bfloat16_units() is not None
    return torch.bfloat16 if native else torch.float32


def training_autocast(config: DiscriminatorConfig, device: torch.device) -> torch.autocast:
    """The autocast context of the training forward passes: bfloat16 mixed precision where
    ``config.training_precision`` resolves to it (weights, gradients, Adam and the loss stay float32),
    a no-op otherwise. It speeds up the training steps of the large Box Pusher networks (BENCHMARKS.md)."""
    dtype = resolve_precision(config.training_precision, device, "training_precision")
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=dtype == torch.bfloat16)


# ------------------------------------------------------------------------------------------- ensemble
class MemberEnsemble:
    """``E`` networks as one batched model, trained member by member (the base of the two ensembles).

    Args:
        config: architecture and training hyperparameters (``E = config.num_discriminators``).
        num_features: ``F``, descriptor features per step; num_steps: ``T``, steps per descriptor time
            series (checked on every call).
        seed: seeds the initial weights, the shuffles and the dropout masks.
        device: where the networks live; CUDA when available if ``None``.
    """

    #: what a checkpoint holds, for the error message of a mismatching one
    _checkpoint_name = "ensemble"
    _noun = "members"  #: what the errors call the networks

    def __init__(
        self,
        config: DiscriminatorConfig,
        num_features: int,
        num_steps: int,
        seed: int,
        device: torch.device | str | None = None,
    ) -> None:
        self.config = dataclasses.replace(config)
        self.num_features, self.num_steps = num_features, num_steps
        self.device = torch.device(device) if device is not None else default_device()
        if self.device.type == "cuda":
            exact_cuda_float32()  # float32 means float32 there too, and the same seed the same numbers
        E = config.num_discriminators
        # per-member generators: member e's weights and shuffles depend on (seed, e) only, not on E; the
        # weights are drawn on the CPU so that an ensemble starts from the same weights on every device
        initial = [seeded_generator(seed, 0, e) for e in range(E)]
        self.network = EnsembleDiscriminator.from_config(config, num_features, initial).to(self.device)
        self.network.eval()
        self.num_members = self.network.num_members
        # CPU generators: the permutations are tiny and moved to the device
        self.shuffle_generators = [seeded_generator(seed, 1, e) for e in range(E)]
        self.dropout_masks = DropoutMasks(derived_seed(seed, 2))
        self._autocast = training_autocast(config, self.device)
        self._bf16_copy: torch.nn.Module | None = None

    # ------------------------------------------------------------------------------------------ training
    def _new_optimizer(self) -> Adam:
        """Adam over the network's parameters with per-member steps (they become views of its buffer)."""
        return Adam(self.network.parameters(), self.config.learning_rate, num_members=self.num_members)

    def _early_stopping(self, optimizer: Adam, metrics: Iterable[str]) -> EarlyStopping:
        cfg = self.config
        return EarlyStopping(optimizer, list(self.network.buffers()), cfg.warmup, cfg.patience, metrics)

    def _permutations(self, n: int, active: torch.Tensor | None = None) -> torch.Tensor:
        """``[E, n]``: a random permutation of ``range(n)`` per member, from that member's generator.

        Stopped members (``active`` false) get the identity without drawing, so that every member's random
        stream, and hence its training, is the same as if it were trained alone.
        """
        flags = [True] * self.num_members if active is None else active.tolist()
        identity = torch.arange(n)
        return torch.stack(
            [
                torch.randperm(n, generator=g) if flag else identity
                for g, flag in zip(self.shuffle_generators, flags, strict=True)
            ]
        ).to(self.device)

    def _run_epoch(
        self,
        optimizer: Adam,
        n: int,
        active: torch.Tensor,
        minibatch: Callable[[torch.Tensor, torch.Tensor], Sequence[torch.Tensor]],
    ) -> list[torch.Tensor]:
        """One training epoch of the ``active`` members over their ``n >= 1`` training samples.

        Every member visits its samples in a fresh order of its own, in minibatches of ``batch_size``; only
        the active members are computed. ``minibatch(index, members)`` gets the ``[E_a, b]`` sample indices
        of the ``[E_a]`` active members, runs their forward pass (the network is in training mode, see
        :meth:`_training_logits`) and returns their ``[E_a]`` losses, then any further ``[E_a]``
        per-member sums (such as correct predictions). Returns the epoch's ``[E]`` mean loss per sample,
        then each sum over the epoch divided by ``n`` (zeros for the stopped members).
        """
        self.network.train()
        members = active.nonzero().squeeze(1)
        order = self._permutations(n, active).index_select(0, members)
        totals: list[torch.Tensor] = []
        for start in range(0, n, self.config.batch_size):
            index = order[:, start : start + self.config.batch_size]  # [E_a, b]
            loss, *sums = minibatch(index, members)
            optimizer.zero_grad()
            loss.sum().backward()  # members are independent: the gradient of the sum is each one's own
            optimizer.step(active)
            with torch.no_grad():
                values = [loss.detach() * index.shape[1], *sums]
                if not totals:
                    totals = [
                        torch.zeros(self.num_members, dtype=torch.float32, device=self.device) for _ in values
                    ]
                for total, value in zip(totals, values, strict=True):
                    total.index_add_(0, members, value.to(total.dtype))
        return [total / n for total in totals]

    def _training_logits(self, x: torch.Tensor, index: torch.Tensor, members: torch.Tensor) -> torch.Tensor:
        """``[E_a, b, T]`` training-mode logits of the ``members`` ``[E_a]`` on their minibatches
        ``x[members[i], index[i]]`` (``x`` ``[E, n, T, F]``): the whole batched model while every member
        trains, :func:`forward_members` once some have stopped."""
        inputs = gather_members(x, index, members)
        with self._autocast:
            if members.numel() == self.num_members:
                return self.network(inputs, self.dropout_masks)
            return forward_members(self.network, inputs, self.dropout_masks, members)

    # --------------------------------------------------------------------------------------- inference
    def _prepare(self, x: torch.Tensor, name: str, dim: int = 3) -> torch.Tensor:
        """Check ``[..., T, F]`` and convert to the networks' float32 on their device."""
        x = torch.as_tensor(x)
        if x.dim() != dim or tuple(x.shape[-2:]) != (self.num_steps, self.num_features):
            raise ValueError(
                f"{name}: expected {dim} dimensions ending in [T={self.num_steps}, "
                f"F={self.num_features}], got {list(x.shape)}"
            )
        return x.to(device=self.device, dtype=torch.float32)

    def _training_input(self, x: torch.Tensor, name: str, dim: int) -> torch.Tensor:
        """:meth:`_prepare` for a fit's data, which must be finite: the shared head computes all members in
        one product, so one member's NaN in training would reach every member's logits and weights (in the
        reward pass a NaN stays in its own sample's reward, which the MORE step skips as a failed
        surrogate, docs/decisions.md)."""
        x = self._prepare(x, name, dim)
        if not bool(torch.isfinite(x).all()):
            raise NumericalFailure(
                f"the {self._noun}' training data ({name}) hold NaN or infinite values: the task's "
                "descriptors of those trajectories are not finite"
            )
        return x

    def _refuse_diverged(self, failed: torch.Tensor) -> None:
        """Raise :class:`~vigor.errors.NumericalFailure` naming the members where ``failed`` (``[E]``)."""
        if bool(failed.any()):
            members = failed.nonzero().flatten().tolist()
            raise NumericalFailure(
                f"the {self._noun}' training diverged: member(s) {members} ended with NaN or infinite "
                "values (losses, weights or optimiser state) or without any finite validation loss"
            )

    def _non_finite(self, optimizer: Adam, *flat: torch.Tensor) -> torch.Tensor:
        """``[E]``: the members with a NaN or infinite element in any of the ``[P_total]`` tensors."""
        return ~torch.stack([self._member_all(torch.isfinite(t), optimizer) for t in flat]).all(dim=0)

    def _member_all(self, values: torch.Tensor, optimizer: Adam) -> torch.Tensor:
        """``[P_total]`` bool -> ``[E]``: whether every element of each member is true."""
        if optimizer.member_of is None:
            return values.all().expand(self.num_members)
        bad = torch.zeros(self.num_members, dtype=torch.int64, device=values.device)
        return bad.index_add_(0, optimizer.member_of, (~values).long()) == 0

    @torch.no_grad()
    def reward(self, descriptors: torch.Tensor) -> torch.Tensor:
        """The mean over members of the trajectory logits (the summed stepwise outputs: VIGOR's reward
        ``phi``, D-REX's predicted return ``R(O)``), in the configured ``reward_precision`` (eval mode,
        chunked).

        Args:
            descriptors: ``[N, T, F]`` (float64 or float32; numpy accepted).

        Returns:
            ``[N]`` float64 on the device of ``descriptors``.
        """
        x = torch.as_tensor(descriptors)
        out_device = x.device
        x = self._prepare(x, "descriptors")
        network = self._inference_network()
        dtype = next(network.parameters()).dtype
        return network.mean_trajectory_logits(x.to(dtype), self.config.chunk_size).to(out_device)

    def _inference_network(self) -> torch.nn.Module:
        """The network in eval mode, in the reward precision: a bfloat16 copy (cached until the weights
        change) where ``reward_precision`` asks for it, else the float32 network itself."""
        if resolve_precision(self.config.reward_precision, self.device) == torch.float32:
            self.network.eval()
            return self.network
        if self._bf16_copy is None:
            self._bf16_copy = deepcopy(self.network).to(torch.bfloat16).eval()
        return self._bf16_copy

    def _weights_changed(self) -> None:
        """Drop the cached bfloat16 copy (called before training and when a checkpoint is loaded)."""
        self._bf16_copy = None

    # ------------------------------------------------------------------------------------ checkpoints
    def _shape(self) -> dict:
        return {
            "num_members": self.num_members,
            "num_features": self.num_features,
            "num_steps": self.num_steps,
            "architecture": self.config.architecture,
        }

    def state_dict(self) -> dict:
        """The networks (weights and BN statistics), the generator states and the shapes."""
        return {
            "network": {k: v.detach().clone() for k, v in self.network.state_dict().items()},
            "shuffle_generators": [g.get_state() for g in self.shuffle_generators],
            "dropout_masks": self.dropout_masks.get_state(),
            "shape": self._shape(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` into an ensemble built with the same config and shapes."""
        if state.get("shape") != self._shape():
            raise UserError(
                f"{self._checkpoint_name} checkpoint is for {state.get('shape')}, "
                f"this run needs {self._shape()}"
            )
        self.network.load_state_dict(state["network"])
        for g, g_state in zip(self.shuffle_generators, state["shuffle_generators"], strict=True):
            g.set_state(g_state)
        self.dropout_masks.set_state(state["dropout_masks"])
        self._weights_changed()
