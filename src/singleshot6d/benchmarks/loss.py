"""Speed of the loss (targets + forward + backward) and of decoding + PnP.

``python -m singleshot6d.benchmarks.loss [--repeats 50] [--warmup 20] [--batch 32] [--objects 8]
[--threads N]`` prints a table of median milliseconds after ``warmup`` untimed calls:

* targets + loss of a batch of raw multi-object outputs at 416 (13×13, 5 anchors, 13 classes; and the
  single-object head), the loss only — no network. Target: ≤ 5 ms for batch 32.
* decoding (3×3 averaging on, and off) + PnP of 13 objects from one multi-object output. Target:
  ≤ 2 ms; the released decoder (a Python loop over 845 anchors) takes ~89 ms on this machine.

The raw outputs are random except at the objects' cells, which predict the projections of a 10×8×6 cm
box under random poses 0.5–0.8 m away (+ 1 px noise), so PnP sees what a trained network gives.
Timings on a shared machine vary with its load; the table prints the load average and, beside the
wall-clock medians, the process CPU-time medians and the fastest run (steadier under load).
"""
from __future__ import annotations

import argparse
import os

import numpy as np
import torch

from singleshot6d.benchmarks import results
from singleshot6d.benchmarks.timing import Timing, time_ms
from singleshot6d.pose.decode import decode, estimate_poses
from singleshot6d.geometry import LINEMOD_IMAGE_SIZE, LINEMOD_K, PNP_METHODS, control_points, project, random_rotation
from singleshot6d.training.loss import RegionLoss
from singleshot6d.training.targets import LossWeights

GRID = 13  # 416 / 32
BOX = control_points(np.array([[-0.05, -0.04, -0.03], [0.05, 0.04, 0.03]]))


def _object_points(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n,9,2) px projections of the box under random poses inside the 640×480 image, + 1 px noise."""
    out = []
    while len(out) < n:
        t = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1), rng.uniform(0.5, 0.8)])
        pts = project(BOX, LINEMOD_K, random_rotation(rng), t) + rng.normal(0, 1, (9, 2))
        if (pts[0] > 0).all() and pts[0, 0] < LINEMOD_IMAGE_SIZE[0] and pts[0, 1] < LINEMOD_IMAGE_SIZE[1]:
            out.append(pts)
    return np.stack(out)


def _targets(rng, batch: int, objects: int, num_classes: int) -> torch.Tensor:
    rows = np.full((batch, objects, 19), -1.0, dtype=np.float32)
    size = np.array(LINEMOD_IMAGE_SIZE, dtype=np.float64)
    for b in range(batch):
        pts = _object_points(rng, objects) / size
        rows[b, :, 0] = rng.integers(num_classes, size=objects)
        rows[b, :, 1:] = pts.reshape(objects, 18)
    return torch.from_numpy(rows)


def _multi_output_with_objects(rng, num_objects: int = 13, num_anchors: int = 5, num_classes: int = 13):
    """A raw multi-object head (1, A·(19+C), 13, 13) with ``num_objects`` objects of distinct classes."""
    per = 19 + num_classes
    raw = torch.randn(num_anchors, per, GRID, GRID, generator=torch.Generator().manual_seed(0)) * 0.5
    raw[:, 18] -= 4.0  # background: low confidence
    size = np.array(LINEMOD_IMAGE_SIZE, dtype=np.float64)
    used = set()
    for c, pts in enumerate(_object_points(rng, 4 * num_objects)):
        g = pts / size * GRID
        i, j = int(g[0, 0]), int(g[0, 1])
        if (j, i) in used or len(used) == num_objects:
            continue
        used.add((j, i))
        a = int(rng.integers(num_anchors))
        off = g - [i, j]
        off[0] = np.clip(off[0], 1e-3, 1 - 1e-3)
        raw[a, 0:2, j, i] = torch.tensor(np.log(off[0] / (1 - off[0])), dtype=torch.float32)
        raw[a, 2:18, j, i] = torch.tensor(off[1:].reshape(-1), dtype=torch.float32)
        raw[a, 18, j, i] = 3.0
        raw[a, 19 + len(used) - 1, j, i] = 8.0
    return raw.reshape(1, num_anchors * per, GRID, GRID)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.benchmarks.loss", description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--warmup", type=int, default=20,
                        help="untimed calls before timing each row: a training loop's steady state (the first "
                             "~20 calls of a fresh process are up to 1.5x slower)")
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--objects", type=int, default=8, help="objects per image in the loss batch")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    results.add_option(parser)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    rows = []

    def timing(fn) -> Timing:
        return time_ms(fn, args.repeats, args.warmup)[0]

    for label, A, C, n_obj in (("multi A=5 C=13", 5, 13, args.objects), ("single A=1 C=1", 1, 1, 1)):
        loss = RegionLoss(num_classes=C, num_anchors=A)
        targets = _targets(rng, args.batch, n_obj, C)
        raw = torch.randn(args.batch, A * (19 + C), GRID, GRID, generator=torch.Generator().manual_seed(1))
        raw.requires_grad_(True)

        def step():
            raw.grad = None
            loss(raw, targets, LINEMOD_IMAGE_SIZE, LossWeights())["loss"].backward()

        rows.append((f"targets only, {label}, batch {args.batch} x {n_obj} obj, 416",
                     timing(lambda: loss.build_targets(raw, targets, LINEMOD_IMAGE_SIZE))))
        rows.append((f"targets + loss fwd+bwd, {label}, batch {args.batch} x {n_obj} obj, 416",
                     timing(step)))

    out = _multi_output_with_objects(rng)
    dets = decode(out, 13, 5, LINEMOD_IMAGE_SIZE)
    n = len(dets[0])
    object_points = {c: BOX for c in range(13)}
    for nb in (True, False):
        rows.append((f"decode, 13 classes, 3x3 averaging {'on' if nb else 'off'} ({n} objects)",
                     timing(lambda: decode(out, 13, 5, LINEMOD_IMAGE_SIZE, neighbourhood=nb))))
    for method in PNP_METHODS:
        pnp = timing(lambda: estimate_poses(dets, object_points, LINEMOD_K, method=method))
        total = timing(lambda: estimate_poses(decode(out, 13, 5, LINEMOD_IMAGE_SIZE), object_points, LINEMOD_K,
                                              method=method))
        rows.append((f"PnP ({method}) of {n} objects", pnp))
        rows.append((f"decode + PnP ({method}), {n} objects", total))

    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    out = results.Printer()
    out(f"torch {torch.__version__}, {torch.get_num_threads()} threads, load average {load}, "
        f"medians of {args.repeats} after {args.warmup} warm-up calls")
    width = max(len(r[0]) for r in rows)
    out(f"| {'what'.ljust(width)} | wall ms | CPU ms | min wall ms |")
    out(f"|{'-' * (width + 2)}|--------:|-------:|------------:|")
    for what, t in rows:
        out(f"| {what.ljust(width)} | {t.median:7.2f} | {t.cpu:6.2f} | {t.best:11.2f} |")
    results.write(args.results, "loss", "Targets, region loss, decoding and PnP", out.lines, argv)


if __name__ == "__main__":
    main()
