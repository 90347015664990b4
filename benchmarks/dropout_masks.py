"""Milliseconds per dropout mask of a planar training minibatch: ``DropoutMasks.mask`` against torch's
``bernoulli_`` with a generator (the alternative it replaces), with the CLI's allocator settings.

    OMP_NUM_THREADS=1 python benchmarks/dropout_masks.py
"""

from __future__ import annotations

import os
import timeit

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

from vigor.discriminator.dropout import DropoutMasks  # noqa: E402
from vigor.runtime import configure_threads, keep_freed_memory  # noqa: E402


def main() -> None:
    configure_threads()
    keep_freed_memory()  # as the CLI does: without it every mask's fresh pages dominate the cost
    # the planar discriminators' hidden activations: 59 samples, 5 members x 32 channels, 30 steps
    like = torch.empty(59, 160, 1, 30).to(memory_format=torch.channels_last)
    masks, generator = DropoutMasks(0), torch.Generator().manual_seed(0)
    runs = {
        "DropoutMasks.mask (numpy SFC64)": lambda: masks.mask(like, 0.2),
        "bernoulli_ with a generator": lambda: torch.empty_like(like).bernoulli_(0.8, generator=generator),
    }
    for name, run in runs.items():
        seconds = min(timeit.repeat(run, number=100, repeat=5)) / 100
        per_element = seconds / like.numel() * 1e9
        print(f"{name:32s} {seconds * 1e3:6.3f} ms per mask, {per_element:5.2f} ns per element")


if __name__ == "__main__":
    main()
