"""An ensemble of ``E`` independent sequence discriminators, evaluated and trained as ONE batched model.

Shapes: ``E`` members, ``B`` samples, ``T`` steps, ``F`` descriptor features, ``C`` channels (CNN channels,
MLP width or LSTM hidden size), ``k`` kernel size. Every network sees the ``F`` features plus a normalised
timestamp ``linspace(0, 1, T)``, i.e. ``F + 1`` inputs per step, and returns one logit per step;
the trajectory logit is the sum over the steps.

**Every parameter and buffer has the member index as its leading dimension** (a convolution weight is
``[E, C_out, C_in, k]``, a bias ``[E, C_out]``). That is what makes the members independent inside one
model: member ``e`` only ever reads and writes slice ``e``, so per-member optimiser steps, early-stopping
snapshots and restores are slicing operations (see :mod:`vigor.discriminator.members`). The forward pass
takes ``E`` from the parameters, so the rows of some members run as the ensemble of those members
(:func:`vigor.discriminator.members.forward_members`).

Batching over members:

* ``cnn`` and ``mlp`` (an MLP applied at every step is a CNN with kernel size 1) stack the members'
  channels and run each layer as one grouped convolution (``groups=E``). When all members see the same
  input ``[B, T, F]``, the first layer is one ordinary convolution with ``E * C`` outputs instead, so the
  input is never repeated ``E`` times. Convolutions run as ``conv2d`` on ``[B, channels, 1, T]`` tensors in
  the channels-last memory format, which is exactly the memory layout of a ``[B, T, channels]`` tensor
  (no transposes of the input) and the layout oneDNN's fast CPU kernels want (faster than ``conv1d``
  on one core). Without autograd (reward and validation passes) on the CPU, each
  convolution runs with its LeakyReLU fused into the oneDNN kernel (see :func:`_conv_leaky_relu`). The
  1-output head is one matmul of the ``[B*T, E*C]`` activations (a free view of channels-last) with a
  block-diagonal ``[E*C, E*k]`` matrix of the members' taps, plus ``k`` shifted adds: a grouped
  convolution with one output channel per group is slow on CPU, and a per-member ``bmm`` would need a
  strided member-major view that oneDNN copies first. That is the training route. The reward pass
  (:meth:`EnsembleDiscriminator.mean_trajectory_logits`) keeps the grouped, fused convolutions only for
  bfloat16 on AMX; everywhere else it runs each member's layers as ordinary convolutions, chunk by chunk
  on worker threads, with the head summed over the steps beforehand (one matrix-vector product per
  member), which is faster there (BENCHMARKS.md).
* ``lstm``: a per-step encoder block (Linear -> LeakyReLU -> [BN] -> [Dropout], run as the 1x1-conv stack
  above), a single-layer LSTM with stacked member weights (a hand-written cell, one ``bmm`` per step,
  identical in its equations and initialisation to ``torch.nn.LSTM``), and a per-step Linear decoder.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import partial

import torch
import torch.nn.functional as F
from torch import nn

from vigor.discriminator.config import DiscriminatorConfig
from vigor.discriminator.dropout import DropoutMasks
from vigor.errors import UserError
from vigor.runtime import native_bfloat16_units, onednn_bfloat16_supported, run_concurrently

ARCHITECTURES = ("cnn", "mlp", "lstm")
NEGATIVE_SLOPE = 0.01  #: LeakyReLU slope of every hidden layer (as the original)
BN_MOMENTUM, BN_EPS = 0.1, 1e-5  #: torch.nn.BatchNorm1d defaults


Generators = Sequence[torch.Generator] | None


def _uniform(shape: tuple[int, ...], bound: float, generators: Generators) -> nn.Parameter:
    """``U(-bound, bound)``: PyTorch's default init for Conv/Linear (kaiming_uniform a=sqrt(5)) and LSTM.

    ``shape[0]`` is the member; with ``generators`` (one per member) member ``e``'s slice is drawn from
    ``generators[e]``, so a member's initial weights do not depend on how many members there are.
    """
    weight = torch.empty(shape)
    for e in range(shape[0]):
        weight[e].uniform_(-bound, bound, generator=None if generators is None else generators[e])
    return nn.Parameter(weight)


def _fused_conv_available() -> bool:
    try:
        return torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_convolution_pointwise")
    except (AttributeError, RuntimeError):  # an unusual build without the mkldnn operator namespace
        return False


_FUSED_CONV = _fused_conv_available()
_FUSED_CONV_BFLOAT16 = _FUSED_CONV and onednn_bfloat16_supported()
#: the reward pass runs the members' grouped convolutions only in bfloat16 on AMX, where that was measured
#: fastest; everywhere else, a CUDA network too whatever its host CPU, member by member
#: (:meth:`EnsembleDiscriminator._member_by_member_mean_logits`)
_GROUPED_BFLOAT16_REWARD = native_bfloat16_units() == "amx"


def fused_conv_supported(dtype: torch.dtype) -> bool:
    """Whether :func:`_conv_leaky_relu` can run as one fused oneDNN call in ``dtype`` on this CPU. In
    bfloat16 oneDNN refuses CPUs without :func:`onednn_bfloat16_supported` (a ``RuntimeError``), so there
    the unfused ``conv2d`` + ``leaky_relu_`` pair runs instead (ATen's bfloat16 kernels: correct, slow)."""
    return _FUSED_CONV_BFLOAT16 if dtype == torch.bfloat16 else _FUSED_CONV


def _fused_conv_leaky_relu(
    h: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, padding: int, groups: int
) -> torch.Tensor:
    return torch.ops.mkldnn._convolution_pointwise(
        h, weight, bias, [0, padding], [1, 1], [1, 1], groups, "leaky_relu", [NEGATIVE_SLOPE], ""
    )


def _conv_leaky_relu(
    h: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, padding: int, groups: int
) -> torch.Tensor:
    """``leaky_relu(conv2d(h, weight, bias))`` over ``[B, c, 1, T]`` with padding ``(0, padding)``.

    Without autograd on the CPU this is ONE oneDNN call with the activation as a post-op (the operator
    inductor uses; it has no backward, hence only without autograd): the activation is applied to the
    float32 accumulators before the result is stored, which saves a pass over the output (in bfloat16,
    where element-wise ops are slow, the fused pair is much faster than conv2d + leaky_relu_) and
    rounds to bfloat16 only once. In float32 the result is the same as the unfused pair. Where oneDNN
    cannot run the dtype on this CPU (:func:`fused_conv_supported`), the unfused pair runs.
    """
    if h.device.type == "cpu" and not torch.is_grad_enabled() and fused_conv_supported(h.dtype):
        return _fused_conv_leaky_relu(h, weight, bias, padding, groups)
    h = F.conv2d(h, weight, bias, padding=(0, padding), groups=groups)
    # in place: the conv output is not needed by its backward, and a fresh tensor costs a pass
    return F.leaky_relu_(h, NEGATIVE_SLOPE)


def _dropout(h: torch.Tensor, p: float, masks: DropoutMasks | None) -> torch.Tensor:
    """Element-wise dropout with probability ``p`` (``nn.Dropout`` semantics).

    ``masks`` is the owner's mask generator (reproducible, resumable); ``F.dropout`` with the global RNG
    when ``None``.
    """
    if masks is None:
        return F.dropout(h, p, training=True)
    return h * masks.mask(h, p)


class _ConvStack(nn.Module):
    """``layers`` x (conv -> LeakyReLU -> [BN] -> [Dropout]) per member, members stacked along channels.

    Output: ``[B, E * C, 1, T]`` (channels-last), member ``e`` owning channels ``e*C .. (e+1)*C - 1``.
    """

    def __init__(
        self,
        num_members: int,
        in_features: int,
        layers: int,
        channels: int,
        kernel_size: int,
        dropout: float,
        batch_norm: bool,
        generators: Generators,
    ) -> None:
        super().__init__()
        E, C, k = num_members, channels, kernel_size
        self.num_members, self.channels, self.kernel_size = E, C, k
        self.padding = (k + 1) // 2 - 1  # the original's "same" padding (odd k only, checked by the caller)
        # as the original's config processing: dropout is "off" unless 0 < p < 1
        self.dropout = dropout if 0.0 < dropout < 1.0 else 0.0
        self.batch_norm = batch_norm
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        self.bn_weights = nn.ParameterList()
        self.bn_biases = nn.ParameterList()
        for layer in range(layers):
            c_in = in_features if layer == 0 else C
            bound = 1.0 / math.sqrt(c_in * k)
            self.weights.append(_uniform((E, C, c_in, k), bound, generators))
            self.biases.append(_uniform((E, C), bound, generators))
            if batch_norm:
                self.bn_weights.append(nn.Parameter(torch.ones(E, C)))
                self.bn_biases.append(nn.Parameter(torch.zeros(E, C)))
                self.register_buffer(f"running_mean_{layer}", torch.zeros(E, C))
                self.register_buffer(f"running_var_{layer}", torch.ones(E, C))

    def forward(self, x: torch.Tensor, shared: bool, masks: DropoutMasks | None) -> torch.Tensor:
        """``x``: ``[B, T, F+1]`` (shared by all members) or ``[B, T, E*(F+1)]`` (member-major features)."""
        E = self.weights[0].shape[0]  # the parameters', which may be a subset's (members.forward_members)
        # [B, T, c] contiguous *is* [B, c, 1, T] in channels-last: a view, no copy
        h = x.unsqueeze(1).permute(0, 3, 1, 2)
        for layer, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
            groups = 1 if layer == 0 and shared else E
            w = weight.reshape(E * weight.shape[1], weight.shape[2], 1, weight.shape[3])
            h = _conv_leaky_relu(h, w, bias.reshape(-1), self.padding, groups)
            if self.batch_norm:
                # per channel over (B, T): channel block e only sees member e's samples, so the statistics
                # are per member even though the members share one batch_norm call
                h = F.batch_norm(
                    h,
                    getattr(self, f"running_mean_{layer}").view(-1),
                    getattr(self, f"running_var_{layer}").view(-1),
                    self.bn_weights[layer].reshape(-1),
                    self.bn_biases[layer].reshape(-1),
                    self.training,
                    BN_MOMENTUM,
                    BN_EPS,
                )
            if self.dropout and self.training:
                h = _dropout(h, self.dropout, masks)
        return h


def _member_major(h: torch.Tensor, num_members: int) -> torch.Tensor:
    """``[B, E*C, 1, T]`` -> ``[E, B*T, C]`` (a strided view when ``h`` is channels-last)."""
    B, EC, _, T = h.shape
    return h.permute(0, 2, 3, 1).reshape(B * T, num_members, EC // num_members).transpose(0, 1)


class EnsembleDiscriminator(nn.Module):
    """``E`` independent discriminators over descriptor time series, as one batched module.

    Args:
        num_members: ``E``.
        num_features: ``F`` descriptor features per step (the timestamp is added internally).
        architecture: ``cnn`` (the paper's 1d-CNN), ``mlp`` (one MLP shared by all steps) or ``lstm``.
        layers: hidden blocks of the CNN / MLP (ignored by ``lstm``, which has one encoder layer and one
            LSTM layer).
        channels: CNN channels, MLP width, LSTM hidden size (and encoder width).
        kernel_size: CNN kernel size, odd (``mlp`` and ``lstm`` are per-step: kernel 1).
        dropout: element-wise dropout after every hidden block; off unless ``0 < dropout < 1``.
        batch_norm: BatchNorm after every hidden block's activation.
        generators: one per member, each drawing its member's initial weights (PyTorch's default
            distributions); the global RNG when ``None``.

    Sizes per member with ``F = 4``: planar CNN (k5, C32, 2 layers) 6,145; Panda CNN (k7, C64, 3 layers)
    60,225; MLP (C32, 2 layers) 1,281; LSTM with hidden ``C``: ``8C^2 + (F+11)C + 1``, i.e. 8,673 for C32
    (1.4x the planar CNN) and 33,729 for C64 (0.56x the Panda CNN) -- the same ballpark, so the
    config's ``channels`` is used as the hidden size directly.
    """

    def __init__(
        self,
        num_members: int,
        num_features: int,
        architecture: str = "cnn",
        layers: int = 2,
        channels: int = 32,
        kernel_size: int = 5,
        dropout: float = 0.2,
        batch_norm: bool = False,
        generators: Generators = None,
    ) -> None:
        super().__init__()
        if architecture not in ARCHITECTURES:
            raise UserError(
                f"discriminator.architecture must be one of {', '.join(ARCHITECTURES)}, got {architecture!r}"
            )
        if architecture == "cnn" and kernel_size % 2 == 0:
            # the original padding (k+1)//2-1 shortens the sequence for even k
            raise UserError(f"discriminator.kernel_size must be odd, got {kernel_size}")
        if num_members < 1 or channels < 1 or (architecture != "lstm" and layers < 1):
            raise UserError("discriminator: num_discriminators, channels and layers must be positive")
        if generators is not None and len(generators) != num_members:
            raise ValueError(f"need one generator per member ({num_members}), got {len(generators)}")
        E, C = num_members, channels
        self.num_members, self.num_features, self.architecture = E, num_features, architecture
        if architecture == "lstm":
            self.body = _ConvStack(E, num_features + 1, 1, C, 1, dropout, batch_norm, generators)
            bound = 1.0 / math.sqrt(C)  # torch.nn.LSTM's init for every weight and bias
            self.weight_ih = _uniform((E, 4 * C, C), bound, generators)
            self.weight_hh = _uniform((E, 4 * C, C), bound, generators)
            self.bias_ih = _uniform((E, 4 * C), bound, generators)
            self.bias_hh = _uniform((E, 4 * C), bound, generators)
            head_kernel = 1
        else:
            head_kernel = kernel_size if architecture == "cnn" else 1
            self.body = _ConvStack(
                E, num_features + 1, layers, C, head_kernel, dropout, batch_norm, generators
            )
        self.head_kernel = head_kernel
        bound = 1.0 / math.sqrt(C * head_kernel)
        # the head conv weight [E, 1, C, k] without its singleton output dimension
        self.head_weight = _uniform((E, C, head_kernel), bound, generators)
        self.head_bias = _uniform((E, 1), bound, generators)

    @classmethod
    def from_config(
        cls, config: DiscriminatorConfig, num_features: int, generators: Generators = None
    ) -> EnsembleDiscriminator:
        """The ensemble described by ``config`` for ``num_features`` descriptor features."""
        return cls(
            config.num_discriminators,
            num_features,
            config.architecture,
            config.layers,
            config.channels,
            config.kernel_size,
            config.dropout,
            config.batch_norm,
            generators,
        )

    def parameters_per_member(self) -> int:
        """Trainable parameters of one member (all parameters have the member as leading dimension)."""
        return sum(p.numel() for p in self.parameters()) // self.num_members

    def forward(self, descriptors: torch.Tensor, masks: DropoutMasks | None = None) -> torch.Tensor:
        """Stepwise logits.

        Args:
            descriptors: ``[E, B, T, F]`` (member ``e`` scores its own batch ``descriptors[e]``) or
                ``[B, T, F]`` (every member scores the same batch), in the parameters' dtype and device.
            masks: draws the dropout masks in training mode (``F.dropout`` and the global RNG when
                ``None``).

        Returns:
            ``[E, B, T]`` one logit per member, sample and step.
        """
        h = self._features(descriptors, masks)
        T = descriptors.shape[-2]
        if self.architecture == "lstm":
            return self._lstm_head(_member_major(h, self.head_weight.shape[0]), T)
        # head: per member C -> 1 conv with kernel k as y[..., j] = h @ w[:, :, j] followed by a shifted sum
        # out[t] = sum_j y[t + j - p, j] (zero padding)
        E, B, k = self.head_weight.shape[0], h.shape[0], self.head_kernel
        y = self._head_taps(h, self._head_block()).view(B, T, E, k)
        p = self.body.padding
        if p:
            y = F.pad(y, (0, 0, 0, 0, p, p))
        # k slices rather than unfold().diagonal(): the same forward cost, a faster backward
        logits = y[:, 0:T, :, 0]
        for j in range(1, k):
            logits = logits + y[:, j : j + T, :, j]
        return logits.permute(2, 0, 1) + self.head_bias.view(E, 1, 1)  # [B, T, E] -> [E, B, T] (a view)

    def _features(self, descriptors: torch.Tensor, masks: DropoutMasks | None) -> torch.Tensor:
        """The body's output ``[B, E*C, 1, T]`` for the input of :meth:`forward`."""
        return self.body(self._inputs(descriptors), descriptors.dim() == 3, masks)

    def _inputs(self, descriptors: torch.Tensor) -> torch.Tensor:
        """Checks the input of :meth:`forward` and adds the timestamp: ``[B, T, F+1]`` (shared input) or
        ``[B, T, E*(F+1)]`` (member-major features)."""
        E = self.head_weight.shape[0]
        shared = descriptors.dim() == 3
        if descriptors.dim() not in (3, 4) or (not shared and descriptors.shape[0] != E):
            raise ValueError(
                f"descriptors must be [B, T, F] or [{E}, B, T, F], got {list(descriptors.shape)}"
            )
        if descriptors.shape[-1] != self.num_features:
            raise ValueError(f"expected {self.num_features} descriptor features, got {descriptors.shape[-1]}")
        T = descriptors.shape[-2]
        time = torch.linspace(0.0, 1.0, T, dtype=descriptors.dtype, device=descriptors.device)
        x = torch.cat([descriptors, time.view(T, 1).expand(*descriptors.shape[:-1], 1)], dim=-1)
        if not shared:
            # [E, B, T, F+1] -> [B, T, E*(F+1)]: member e's features in channel block e, as groups=E needs
            x = x.permute(1, 2, 0, 3).reshape(x.shape[1], T, -1)
        return x

    def _head_block(self) -> torch.Tensor:
        """``[E*C, E*k]`` block-diagonal: member ``e``'s tap ``j`` at rows ``e*C ..``, column ``e*k + j``
        (zeros elsewhere), so that one matmul applies every member's head taps."""
        E, C, k = self.head_weight.shape
        eye = torch.eye(E, dtype=self.head_weight.dtype, device=self.head_weight.device)
        # [E, C, 1, k] * [E, 1, E, 1] -> [E, C, E, k]: differentiable, and only E*C*E*k elements
        return (self.head_weight.unsqueeze(2) * eye.view(E, 1, E, 1)).reshape(E * C, E * k)

    @staticmethod
    def _head_taps(h: torch.Tensor, block: torch.Tensor) -> torch.Tensor:
        """``[B, E*C, 1, T]`` channels-last body output -> ``[B*T, E*k]``: ``h_e[b, t] @ w_e[:, j]`` at
        column ``e*k + j``."""
        B, EC, _, T = h.shape
        # channels-last [B, E*C, 1, T] is [B, T, E*C] in memory: the reshape is a view
        return h.permute(0, 2, 3, 1).reshape(B * T, EC) @ block

    @torch.no_grad()
    def mean_trajectory_logits(self, descriptors: torch.Tensor, chunk_size: int) -> torch.Tensor:
        """``[N, T, F]`` -> ``[N]`` float64: the mean over members of the summed stepwise logits, i.e.
        ``trajectory_logits(descriptors).mean(0)`` (the VIGOR reward), in chunks of ``chunk_size`` samples
        and without ever building the stepwise logits.

        Summed over the steps, tap ``j`` of the head reaches the sum through every step ``s`` whose
        shifted position ``s - j + p`` lies inside the sequence, so the sum is a masked sum of the tap
        products ``y[b, s, e, j]``: one float32 matrix-vector product per chunk instead of ``k`` shifted
        adds and a sum (in bfloat16 the adds would also round). Everything that does not depend on the
        samples is built once, outside the chunk loop (at 512 samples a chunk is only a few ms). The LSTM
        (not a convolution head) takes the stepwise route.
        """
        N, T = descriptors.shape[0], descriptors.shape[-2]
        if self.architecture == "lstm":
            chunks = [
                self.trajectory_logits(descriptors[i : i + chunk_size]).double().mean(0)
                for i in range(0, N, chunk_size)
            ]
            return torch.cat(chunks) if chunks else descriptors.new_zeros(0, dtype=torch.float64)
        x = self._inputs(descriptors)
        if x.dtype != torch.bfloat16 or not _GROUPED_BFLOAT16_REWARD or x.device.type != "cpu":
            return self._member_by_member_mean_logits(x, chunk_size)
        E, C, k = self.head_weight.shape
        block = self._head_block()
        # [s, e, j] in the column order of the tap products, with the member mean's 1/E folded in
        window = self._taps_inside(T).view(T, 1, k).expand(T, E, k).reshape(-1).float() / E
        total = torch.empty(N, device=x.device)
        for i in range(0, N, chunk_size):
            h = self.body(x[i : i + chunk_size], True, None)
            y = self._head_taps(h, block).view(h.shape[0], T * E * k).float()
            torch.mv(y, window, out=total[i : i + h.shape[0]])
        return total.double() + T * self.head_bias.double().mean()

    def _taps_inside(self, T: int) -> torch.Tensor:
        """``[T, k]`` bool: whether input step ``s`` reaches the zero-padded output through head tap ``j``,
        i.e. whether the output step ``s - j + padding`` lies inside ``[0, T)``."""
        k = self.head_weight.shape[2]
        device = self.head_weight.device
        out_step = (
            torch.arange(T, device=device).view(T, 1) - torch.arange(k, device=device) + self.body.padding
        )
        return (out_step >= 0) & (out_step < T)

    def _step_summed_head(self, T: int) -> torch.Tensor:
        """``[E, T*C]``: member ``e``'s head taps summed per input step, ``V[e, s*C + c] = sum_j inside(s, j)
        w_e[c, j]`` over the taps ``j`` through which step ``s`` reaches the output (:meth:`_taps_inside`).
        The summed trajectory logit of member ``e`` is then ``h_e.view(B, T*C) @ V[e] + T * head_bias[e]``:
        one matrix-vector product instead of the head convolution and the sum over steps."""
        E, C, _ = self.head_weight.shape
        # in float32 whatever the network's dtype: the taps' sums are not rounded to bfloat16
        inside = self._taps_inside(T).float()
        return torch.einsum("sj,ecj->esc", inside, self.head_weight.float()).reshape(E, T * C)

    def _member_by_member_mean_logits(self, x: torch.Tensor, chunk_size: int) -> torch.Tensor:
        """:meth:`mean_trajectory_logits` of the CNN / MLP, the chunks spread over the threads
        (:func:`~vigor.runtime.run_concurrently`): every member's layers run as ordinary
        (ungrouped) convolutions on that member's own contiguous activations, and the head as one float32
        matrix-vector product (:meth:`_step_summed_head`). On AVX2 CPUs oneDNN's float32 kernels run a
        32-channel convolution at about the core's matrix-product rate, but the grouped convolution of
        all members at less than half of it, and with AVX-512 bfloat16 dot products (no AMX) the members'
        own bfloat16 convolutions beat the grouped ones too (BENCHMARKS.md), so ``E`` small convolutions
        beat one grouped one. Only bfloat16 on AMX keeps the grouped, fused convolutions.

        ``x``: ``[N, T, F+1]`` inputs with the timestamp. Returns ``[N]`` float64.
        """
        N, T, _ = x.shape
        body, E = self.body, self.num_members
        head = self._step_summed_head(T) / E  # the member mean's 1/E folded in
        layers = []
        for layer, (weight, bias) in enumerate(zip(body.weights, body.biases, strict=True)):
            members = []
            for e in range(E):
                norm = None
                if body.batch_norm:
                    norm = tuple(
                        t[e]
                        for t in (
                            getattr(body, f"running_mean_{layer}"),
                            getattr(body, f"running_var_{layer}"),
                            body.bn_weights[layer],
                            body.bn_biases[layer],
                        )
                    )
                members.append((weight[e].unsqueeze(2), bias[e], norm))
            layers.append(members)
        total = torch.zeros(N, dtype=torch.float32, device=x.device)

        def chunk(i: int) -> None:
            # [B, T, F+1] contiguous is [B, F+1, 1, T] channels-last (a view)
            inputs = x[i : i + chunk_size].unsqueeze(1).permute(0, 3, 1, 2)
            out = total[i : i + inputs.shape[0]]
            for e in range(E):
                h = inputs
                for members in layers:
                    weight, bias, norm = members[e]
                    h = _conv_leaky_relu(h, weight, bias, body.padding, 1)
                    if norm is not None:
                        h = F.batch_norm(h, *norm, False, BN_MOMENTUM, BN_EPS)
                # channels-last [B, C, 1, T] is [B, T*C] in memory
                out.addmv_(h.permute(0, 2, 3, 1).reshape(h.shape[0], -1).float(), head[e])

        # each chunk writes its own part of the total; on the CPU one chunk per worker thread at a time,
        # each single-threaded: with two threads the pass is 28-34 % shorter than on torch's intra-op
        # threads (BENCHMARKS.md, "Threads"), and the reward does not depend on the thread count
        run_concurrently([partial(chunk, i) for i in range(0, N, chunk_size)], x.device)
        return total.double() + T * self.head_bias.double().mean()

    def _lstm_head(self, z: torch.Tensor, T: int) -> torch.Tensor:
        """``z`` ``[E, B*T, C]`` encoder output (rows ordered ``(b, t)``) -> ``[E, B, T]`` logits, with
        torch.nn.LSTM's equations."""
        E, BT, C = z.shape
        B = BT // T
        # input projections of all steps at once (bias fused); only the recurrence is sequential
        bias = (self.bias_ih + self.bias_hh).unsqueeze(1)
        gates_x = torch.baddbmm(bias, z, self.weight_ih.transpose(1, 2)).view(E, B, T, 4 * C)
        w_hh = self.weight_hh.transpose(1, 2)  # [E, C, 4C]
        h = z.new_zeros(E, B, C)
        c = z.new_zeros(E, B, C)
        outputs = []
        for t in range(T):
            gates = torch.bmm(h, w_hh) + gates_x[:, :, t]
            # torch.nn.LSTM's gate order i, f, g, o; one sigmoid over all four (g's part unused) is cheaper
            # than three separate ones
            act = torch.sigmoid(gates)
            i, f, o = act[..., :C], act[..., C : 2 * C], act[..., 3 * C :]
            c = f * c + i * torch.tanh(gates[..., 2 * C : 3 * C])
            h = o * torch.tanh(c)
            outputs.append(h)
        hs = torch.stack(outputs, dim=2).view(E, B * T, C)
        logits = torch.baddbmm(self.head_bias.unsqueeze(1), hs, self.head_weight)  # [E, B*T, 1]
        return logits.view(E, B, T)

    def trajectory_logits(self, descriptors: torch.Tensor, masks: DropoutMasks | None = None) -> torch.Tensor:
        """``[E, B]``: the sum over steps of :meth:`forward` (the reward the policy update uses)."""
        return self(descriptors, masks).sum(dim=-1)
