"""GFLOP/s of the kernels that bound a VIGOR iteration on this core, next to its 2048 x 2048 matrix product.

    OMP_NUM_THREADS=1 python benchmarks/kernel_rates.py --repeats 15

Shapes of the packaged configs: the planar discriminator's training step (5 members, a 59-sample minibatch of
30 steps, 32 channels, kernel 5: the second layer's grouped convolution forward and backward, and the same
products as plain batched matrix products over the members), and one Panda member's 64-channel, kernel-7
convolution over a 1024-series reward chunk of 50 steps, with the matrix product a Winograd F(2, 7) form of
it would run (8 products of [1024 x 25 tiles, 64] x [64, 64], stacked). Every figure is the median of
``--repeats`` timings, the kernels timed in turn within each repeat.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402


def channels_last(batch: int, steps: int, channels: int) -> torch.Tensor:
    """``[batch, channels, 1, steps]`` in channels-last memory, as the discriminators lay it out."""
    return torch.randn(batch, steps, channels).unsqueeze(1).permute(0, 3, 1, 2)


def kernels() -> dict[str, tuple[Callable[[], object], float]]:
    """Name -> (callable, floating-point operations of one call)."""
    E, B, C, T, k = 5, 59, 32, 30, 5
    x = channels_last(B, T, E * C)
    w = torch.randn(E * C, C, 1, k)
    grad = channels_last(B, T, E * C)
    conv_flops = 2.0 * E * B * T * C * C * k

    def backward(mask: list[bool]) -> Callable[[], object]:
        args = (grad, x, w, [E * C], [1, 1], [0, k // 2], [1, 1], False, [0, 0], E, mask)
        return lambda: torch.ops.aten.convolution_backward(*args)

    cols, out = torch.randn(E, B * T, C * k), torch.randn(E, B * T, C)
    weight = torch.randn(E, C * k, C)
    big = torch.randn(2048, 2048)
    N, Cp, Tp, kp = 1024, 64, 50, 7
    panda_x, panda_w = channels_last(N, Tp, Cp), torch.randn(Cp, Cp, 1, kp)
    tiles, tile_w = torch.randn(8, N * 25, Cp), torch.randn(8, Cp, Cp)
    return {
        "matrix product 2048 x 2048": (lambda: big @ big, 2.0 * 2048**3),
        "planar training conv, forward": (
            lambda: F.conv2d(x, w, None, padding=(0, k // 2), groups=E),
            conv_flops,
        ),
        "planar training conv, input gradient": (backward([True, False, False]), conv_flops),
        "planar training conv, weight gradient": (backward([False, True, False]), conv_flops),
        "planar training, the same as bmm (forward)": (lambda: torch.bmm(cols, weight), conv_flops),
        "planar training, the same as bmm (weight gradient)": (
            lambda: torch.bmm(cols.transpose(1, 2), out),
            conv_flops,
        ),
        "Panda reward conv, one member": (
            lambda: F.conv2d(panda_x, panda_w, None, padding=(0, kp // 2)),
            2.0 * N * Tp * Cp * Cp * kp,
        ),
        "Panda Winograd F(2,7) tile products": (lambda: torch.bmm(tiles, tile_w), 2.0 * 8 * N * 25 * Cp * Cp),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    table = kernels()
    times: dict[str, list[float]] = {name: [] for name in table}
    with torch.no_grad():
        for _ in range(3):  # warm-up: oneDNN builds its kernels on the first call
            for run, _flops in table.values():
                run()
        for _ in range(args.repeats):
            for name, (run, _flops) in table.items():
                start = time.perf_counter()
                run()
                times[name].append(time.perf_counter() - start)
    print(f"{torch.get_num_threads()} torch thread(s), median of {args.repeats}")
    for name, (_run, flops) in table.items():
        median = statistics.median(times[name])
        print(f"  {name:52s} {median * 1e3:8.2f} ms  {flops / median / 1e9:6.1f} GFLOP/s")


if __name__ == "__main__":
    main()
