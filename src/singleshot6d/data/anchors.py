"""``python -m singleshot6d.data.anchors ROOT [--layout linemod|bop] [--num 5] [--grid 13]``: the k-means
anchors (:func:`singleshot6d.model.anchors.kmeans_anchors`) of a dataset's 2D boxes, ready to paste into the
loss/model config."""
from __future__ import annotations

import argparse
import sys
from typing import Sequence

from singleshot6d.data.records import open_dataset, record_box_sizes
from singleshot6d.model.anchors import BOX_POINTS, kmeans_anchors, mean_iou


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m singleshot6d.data.anchors",
        description="k-means (1 - IoU) anchors in grid cells from a dataset's 2D boxes",
    )
    parser.add_argument("root", help="dataset root (LINEMOD folder or BOP dataset folder)")
    parser.add_argument("--layout", choices=("linemod", "bop"), default="linemod")
    parser.add_argument("--split", default=None, help="split to read (default: train)")
    parser.add_argument("--objects", nargs="*", default=None,
                        help="LINEMOD object folders (default: every folder with a <split>.txt)")
    parser.add_argument("--num", type=int, default=5, help="number of anchors")
    parser.add_argument("--grid", type=int, default=13, help="grid size S (input size / 32)")
    parser.add_argument("--points", choices=BOX_POINTS, default="corners", help="points spanning each box")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    records, _ = open_dataset(args.root, args.layout, args.split, args.objects,
                              allow_missing_masks=True)  # boxes need no masks
    sizes = record_box_sizes(records, args.grid, args.points)
    if len(sizes) == 0:
        print(f"error: no objects found in {args.root} ({args.layout}, split {args.split or 'train'})", file=sys.stderr)
        return 1
    anchors = kmeans_anchors(sizes, args.num, seed=args.seed)
    print(f"# {len(sizes)} boxes from {len(records)} images, grid {args.grid}, mean IoU {mean_iou(sizes, anchors):.4f}")
    print("anchors: [" + ", ".join(f"[{w:.4f}, {h:.4f}]" for w, h in anchors) + "]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
