"""Reproducible dropout masks from a generator the ensemble owns (its state is part of a checkpoint)."""

from __future__ import annotations

import numpy as np
import torch


class DropoutMasks:
    """Reproducible element-wise dropout masks from a generator the owner controls.

    ``F.dropout`` uses the global RNG, and ``bernoulli_(generator=...)`` is slow on the CPU: 4.0-4.4 ms per
    mask of a planar training minibatch on the 2-core Zen 3 EPYC (14-15 ns per element). The masks
    therefore come from numpy's SFC64 as raw 32-bit integers compared with ``round(keep * 2^32)``
    (0.75-0.81 ms there, 5.4x faster; keep probability exact to 2e-10; ``benchmarks/dropout_masks.py``),
    on every device: a mask for a CUDA network is drawn on the CPU and copied over. So the generator's
    state is the same whatever the device (a checkpoint of a GPU run resumes, evaluates and plots on a
    CPU-only machine and the other way round), and so are the masks: a CUDA generator's would depend on
    the GPU's kernel launch geometry, and drawn into a bfloat16 tensor they would round the threshold.

    Args:
        seed: seeds the generator.
    """

    def __init__(self, seed: int) -> None:
        self._numpy = np.random.Generator(np.random.SFC64(seed))

    def mask(self, like: torch.Tensor, p: float) -> torch.Tensor:
        """A float mask shaped and laid out (strides) like ``like``, on its device: 0 with probability
        ``p``, else ``1 / (1 - p)`` (``nn.Dropout`` semantics)."""
        n = like.numel()
        threshold = min(round((1.0 - p) * 2**32), 2**32)
        raw = self._numpy.bit_generator.random_raw((n + 1) // 2).view(np.uint32)[:n]
        # scaled in numpy, straight to float32 (torch's bool/uint8 -> float copy costs more than the draw)
        mask = torch.from_numpy(np.multiply(raw < threshold, np.float32(1.0 / (1.0 - p)), dtype=np.float32))
        # the mask is i.i.d., so its storage in memory order can take a channels-last ``like``'s strides
        # as it is (a mixed-layout product is slow)
        if like.dim() == 4 and like.is_contiguous(memory_format=torch.channels_last):
            mask = mask.as_strided(like.shape, like.stride())
        else:
            mask = mask.view(like.shape)
        return mask.to(device=like.device, dtype=like.dtype)

    def get_state(self) -> dict:
        """The generator state, as plain Python values (loadable with ``weights_only=True``)."""
        state = self._numpy.bit_generator.state
        return {"numpy": {**state, "state": {"state": [int(v) for v in state["state"]["state"]]}}}

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state` (``ValueError`` when ``state`` is not such a state)."""
        try:
            numpy_state = state["numpy"]
            words = np.array(numpy_state["state"]["state"], dtype=np.uint64)
            self._numpy.bit_generator.state = {**numpy_state, "state": {"state": words}}
        except (KeyError, TypeError, ValueError, OverflowError) as error:
            raise ValueError(f"not a dropout-mask generator state: {error}") from error


class MemberSubsetMasks:
    """The masks of a :class:`DropoutMasks` drawn for all ``E`` members, restricted to some of them.

    While some members of an ensemble have stopped training, only the others are computed
    (:func:`vigor.discriminator.members.forward_members`); their masks are still cut from the masks the whole
    ensemble would draw, so that a member's masks, and hence its training, do not depend on when the other
    members stop.

    Args:
        masks: the ensemble's generator.
        num_members: ``E``.
        members: ``[E_a]`` indices of the members computed.
    """

    def __init__(self, masks: DropoutMasks, num_members: int, members: torch.Tensor) -> None:
        self.masks, self.num_members, self.members = masks, num_members, members

    def mask(self, like: torch.Tensor, p: float) -> torch.Tensor:
        """The mask of :meth:`DropoutMasks.mask` for ``like`` ``[B, E_a*C, 1, T]`` (channels-last, member
        ``members[i]`` owning channel block ``i``)."""
        B, channels, _, T = like.shape
        C = channels // self.members.numel()
        shape = (B, self.num_members * C, 1, T)
        whole = torch.empty(shape, dtype=like.dtype, device=like.device, memory_format=torch.channels_last)
        mask = self.masks.mask(whole, p)  # [B, E*C, 1, T] channels-last: [B, 1, T, E, C] in memory
        part = mask.permute(0, 2, 3, 1).view(B, 1, T, self.num_members, C).index_select(3, self.members)
        return part.view(B, 1, T, channels).permute(0, 3, 1, 2)
