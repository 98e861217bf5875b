"""Training-step speed of the demo network: images/s, ms per step, GFLOP/s and % of this CPU's peak.

``python -m singleshot6d.benchmarks.train [--sizes 224 256 288] [--batch 8] [--width 0.25]
[--repeats 10] [--warmup 3] [--variants fp32 fp32_cl bf16]`` times one optimisation step (forward,
region loss, backward, Adam) of a ``width``-wide :class:`~singleshot6d.model.YoloPose` on random images
with one object each, per input size and variant:

* ``fp32`` — float32, NCHW (what ``trainer.precision=32`` trains with);
* ``fp32_cl`` — float32 with the network and the batch in channels_last;
* ``bf16`` — bf16 autocast (``trainer.precision=bf16-mixed``); only where the CPU has native bf16
  unless named with ``--variants`` (emulated bf16 is ~10× slower).

FLOPs are counted once per size with ``torch.utils.flop_counter`` (forward + backward, 2 per
multiply-add); the peak is :func:`singleshot6d.core.hardware.peak_gflops`, printed with how it was computed.
Variants are timed in interleaved rounds so that a change of the machine's load hits all alike.
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from singleshot6d.benchmarks import results
from singleshot6d.benchmarks.loss import _targets
from singleshot6d.geometry import LINEMOD_IMAGE_SIZE
from singleshot6d.core.hardware import cpu_info, peak_gflops
from singleshot6d.training.loss import RegionLoss
from singleshot6d.training.targets import LossWeights
from singleshot6d.model import YoloPose

VARIANTS = ("fp32", "fp32_cl", "bf16")


def make_step(width: float, batch: int, size: int, variant: str, seed: int = 0):
    """A closure running one training step of the given variant."""
    torch.manual_seed(seed)
    model = YoloPose(num_classes=1, num_anchors=1, width=width).train()
    channels_last = variant == "fp32_cl"
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    criterion = RegionLoss(num_classes=1, num_anchors=1)
    images = torch.rand(batch, 3, size, size, generator=torch.Generator().manual_seed(seed))
    if channels_last:
        images = images.contiguous(memory_format=torch.channels_last)
    targets = _targets(np.random.default_rng(seed), batch, 1, 1)
    weights = LossWeights()

    def step():
        optimizer.zero_grad(set_to_none=True)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=variant == "bf16"):
            output = model(images)
        loss = criterion(output.float(), targets, LINEMOD_IMAGE_SIZE, weights)["loss"]
        loss.backward()
        optimizer.step()
        return loss

    return step


def step_flops(width: float, batch: int, size: int) -> float:
    """FLOPs of one forward + backward pass of the network (the loss is negligible)."""
    model = YoloPose(num_classes=1, num_anchors=1, width=width).train()
    x = torch.rand(batch, 3, size, size)
    with FlopCounterMode(display=False) as counter:
        model(x).sum().backward()
    return float(counter.get_total_flops())


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.benchmarks.train",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[224, 256, 288])
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--width", type=float, default=0.25)
    parser.add_argument("--repeats", type=int, default=10, help="timed steps per variant and size")
    parser.add_argument("--warmup", type=int, default=3, help="untimed steps first")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds the repeats are split into")
    parser.add_argument("--variants", nargs="+", choices=VARIANTS, default=None,
                        help="default: fp32 and fp32_cl, plus bf16 where the CPU has native bf16")
    parser.add_argument("--threads", type=int, default=None)
    results.add_option(parser)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    info = cpu_info()
    variants = args.variants or ["fp32", "fp32_cl"] + (["bf16"] if info.native_bf16 else [])
    peak, how = peak_gflops(info)
    out = results.Printer()
    out(f"{info.describe()}; torch {torch.__version__}, {torch.get_num_threads()} threads, "
        f"load average {', '.join(f'{v:.1f}' for v in os.getloadavg())}")
    out(f"float32 peak: {how}")
    out(f"width {args.width}, batch {args.batch}; median of {args.repeats} steps after {args.warmup} "
        f"warm-up steps, {args.rounds} interleaved rounds")
    out("| size | variant | ms / step (min) | images/s | GFLOP / step | GFLOP/s | % of fp32 peak |")
    out("|---:|---|---:|---:|---:|---:|---:|")
    for size in args.sizes:
        flops = step_flops(args.width, args.batch, size)
        steps = {v: make_step(args.width, args.batch, size, v) for v in variants}
        times: dict[str, list[float]] = {v: [] for v in variants}
        for step in steps.values():
            for _ in range(args.warmup):
                step()
        per_round = max(1, args.repeats // args.rounds)
        for _ in range(args.rounds):
            for v, step in steps.items():
                for _ in range(per_round):
                    start = time.perf_counter()
                    step()
                    times[v].append(time.perf_counter() - start)
        for v in variants:
            med, best = statistics.median(times[v]), min(times[v])
            gflops = flops / 1e9 / med
            share = f"{100 * gflops / peak:.0f} %" if peak else "–"
            out(f"| {size} | {v} | {1e3 * med:.0f} ({1e3 * best:.0f}) | {args.batch / med:.1f} | "
                f"{flops / 1e9:.1f} | {gflops:.0f} | {share} |")
    results.write(args.results, "train", "One training step of the demo's network", out.lines, argv)


if __name__ == "__main__":
    main()
