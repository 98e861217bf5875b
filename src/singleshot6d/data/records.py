"""Facts about reader records that need no config: reading a dataset folder by layout, and the 2D box
sizes of its objects (for k-means anchors and the datamodule).
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from singleshot6d.data.bop import read_bop
from singleshot6d.data.linemod import read_linemod
from singleshot6d.data.sample import FrameRecord
from singleshot6d.model.head import NUM_KEYPOINTS

#: Which control points span an object's 2D box: the 8 corners (label files) or all 9.
BOX_POINTS = ("corners", "all")


def box_sizes(
    points_px: np.ndarray, image_sizes: np.ndarray, grid: int = 13, points: str = "corners"
) -> np.ndarray:
    """(w, h) in grid cells (N,2) of the tight boxes of control points (N,9,2) px.

    ``image_sizes`` (N,2) or (2,) original (width, height); ``points``: ``"corners"`` (the 8 projected
    corners, as in the label files) or ``"all"`` (all 9 points, as the released multi-object code).
    Use the same choice as :class:`singleshot6d.loss.RegionLoss` ``anchor_box_points``.
    """
    if points not in BOX_POINTS:
        raise ValueError(f"points must be one of {BOX_POINTS}, got {points!r}")
    p = np.asarray(points_px, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] != (NUM_KEYPOINTS, 2):
        raise ValueError(f"control points must be (N,9,2) px, got shape {p.shape}")
    p = p[:, 1:] if points == "corners" else p
    size = np.broadcast_to(np.asarray(image_sizes, dtype=np.float64), (len(p), 2))
    extent = p.max(1) - p.min(1)
    return extent / size * grid


def record_box_sizes(records: Iterable, grid: int = 13, points: str = "corners") -> np.ndarray:
    """Box sizes (N,2) in grid cells of every object of reader records (``FrameRecord`` or ``Sample``)."""
    pts, sizes = [], []
    for rec in records:
        size = rec.size
        for obj in rec.objects:
            pts.append(obj.points)
            sizes.append(size)
    if not pts:
        return np.zeros((0, 2))
    return box_sizes(np.stack(pts), np.array(sizes), grid, points)


def read_records(root: str | Path, layout: str, split: str | None = None, objects: Sequence[str] | None = None,
                 allow_missing_masks: bool = False) -> list[FrameRecord]:
    """The frame records of a dataset folder without a config: ``layout`` ``"linemod"`` (the object
    folders ``objects``, default every folder with a ``<split>.txt``) or ``"bop"``; ``split`` default
    ``train``. ``allow_missing_masks``: as :func:`~singleshot6d.data.linemod.read_linemod`."""
    split = split or "train"
    if layout == "linemod":
        folder = Path(root)
        if not folder.is_dir():
            raise FileNotFoundError(f"LINEMOD root not found: {root}")
        names = list(objects) if objects else sorted(p.name for p in folder.iterdir() if (p / f"{split}.txt").is_file())
        if not names:
            raise FileNotFoundError(
                f"{root}: no object folder holds a {split}.txt (LINEMOD layout <root>/<obj>/{split}.txt)"
            )
        records = []
        for name in names:
            records += read_linemod(root, name, split, allow_missing_masks=allow_missing_masks)
        return records
    if layout == "bop":
        return read_bop(root, split, allow_missing_masks=allow_missing_masks)
    raise ValueError(f"layout must be 'linemod' or 'bop', got {layout!r}")
