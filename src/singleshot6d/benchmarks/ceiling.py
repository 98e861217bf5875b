"""What this CPU's float32 and int8 kernels deliver alone: ``python -m singleshot6d.benchmarks.ceiling``.

The inference benchmark (:mod:`singleshot6d.benchmarks.inference`) reports each backend's GFLOP/s
against a peak computed from ``lscpu``; this one measures the ceiling that PyTorch's own kernels reach
on the machine, so that a backend can be judged against what the hardware delivers:

* a square float32 matrix product and a float32 3×3 convolution (oneDNN / BLAS);
* the same in int8 through PyTorch's x86 quantized engine (``torch.ops.quantized.linear`` and a
  quantized ``Conv2d``; uint8 activations × int8 weights, as both int8 backends of this project).

``--size`` is the matrix side (2048), ``--channels`` and ``--spatial`` the convolution's input
channels (256; output twice that) and side (26: the full-width network's stride-16 layers at 416).
Operations count 2 per multiply-add. Uses all the threads torch uses (``--threads`` to set them).
"""
from __future__ import annotations

import argparse
import warnings

import torch

from singleshot6d.benchmarks import results
from singleshot6d.benchmarks.timing import time_ms
from singleshot6d.core.hardware import cpu_info, peak_gflops


def measure(size: int = 2048, channels: int = 256, spatial: int = 26, repeats: int = 5) -> list[tuple[str, float]]:
    """(what, G operations/s) for the four kernels; the best of ``repeats`` timed calls each."""
    gen = torch.Generator().manual_seed(0)
    a, b = torch.randn(size, size, generator=gen), torch.randn(size, size, generator=gen)
    x = torch.randn(1, channels, spatial, spatial, generator=gen)
    w = torch.randn(2 * channels, channels, 3, 3, generator=gen)
    matmul_ops = 2.0 * size**3
    conv_ops = 2.0 * w.numel() * spatial * spatial

    previous = torch.backends.quantized.engine
    torch.backends.quantized.engine = "x86"
    try:
        with warnings.catch_warnings():  # the quantized-tensor API is deprecated; it is what is measured
            warnings.simplefilter("ignore")
            qa = torch.quantize_per_tensor(a, 0.05, 64, torch.quint8)
            qb = torch.ops.quantized.linear_prepack(torch.quantize_per_tensor(b.t().contiguous(), 0.05, 0, torch.qint8), None)
            qx = torch.quantize_per_tensor(x, 0.05, 64, torch.quint8)
            qconv = torch.ao.nn.quantized.Conv2d(channels, 2 * channels, 3, padding=1)
            qconv.set_weight_bias(torch.quantize_per_channel(
                w, torch.full((2 * channels,), 0.01), torch.zeros(2 * channels, dtype=torch.long), 0, torch.qint8), None)
            kernels = [
                ("float32 matmul", matmul_ops, lambda: a @ b),
                ("float32 conv 3x3", conv_ops, lambda: torch.nn.functional.conv2d(x, w, padding=1)),
                ("int8 matmul (u8 x s8, quantized engine x86)", matmul_ops, lambda: torch.ops.quantized.linear(qa, qb, 0.1, 64)),
                ("int8 conv 3x3 (u8 x s8, quantized engine x86)", conv_ops, lambda: qconv(qx)),
            ]
            return [(name, ops / (time_ms(fn, repeats, warmup=2)[0].best * 1e-3) / 1e9) for name, ops, fn in kernels]
    finally:
        torch.backends.quantized.engine = previous


def main(argv: list[str] | None = None) -> list[tuple[str, float]]:
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.benchmarks.ceiling", description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=2048)
    parser.add_argument("--channels", type=int, default=256)
    parser.add_argument("--spatial", type=int, default=26)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None)
    results.add_option(parser)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    rows = measure(args.size, args.channels, args.spatial, args.repeats)
    info = cpu_info()
    peak, how = peak_gflops(info)
    out = results.Printer()
    out(f"Processor: {info.describe()}; {torch.get_num_threads()} threads; float32 peak: {how}")
    out(f"matmul {args.size}^3, conv {args.channels} -> {2 * args.channels} channels at {args.spatial}x{args.spatial}, "
        f"best of {args.repeats}")
    out("| kernel | G operations/s | % of the nominal float32 peak |\n|---|---:|---:|")
    for name, rate in rows:
        share = f"{100 * rate / peak:.0f} %" if peak else "–"
        out(f"| {name} | {rate:.1f} | {share} |")
    results.write(args.results, "ceiling", "What this CPU's float32 and int8 kernels deliver alone", out.lines, argv)
    return rows


if __name__ == "__main__":
    main()
