"""Reading a dataset folder by layout (:func:`open_dataset`) and the 2D box sizes of its objects (for
k-means anchors and the datamodule)."""
from __future__ import annotations

from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from singleshot6d.data.bop import read_bop
from singleshot6d.data.linemod import read_linemod
from singleshot6d.data.sample import FrameRecord
from singleshot6d.geometry import ObjectModel
from singleshot6d.model.anchors import box_sizes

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


def open_dataset(root: str | Path, layout: str, split: str | None = None, objects: Sequence[str] | None = None, *,
                 models: Mapping[int, ObjectModel] | None = None, K: np.ndarray | None = None,
                 scenes: list[int] | None = None, targets: str | None = None,
                 allow_missing_masks: bool = False) -> tuple[list[FrameRecord], list[tuple[str, int]]]:
    """The frame records of one split of a dataset folder, and where they came from (file or folder,
    number of records): the one way both the datamodule and the anchors read a dataset.

    ``layout`` ``"linemod"``: the object folders ``models`` (class → model: records carry its class),
    else the folders named ``objects``, else every folder with a ``<split>.txt``; ``K`` (3,3) the
    camera of every image (default the LINEMOD camera). ``"bop"``: ``root/split`` (``scenes``, the
    ``targets`` file; ``models`` for the classes). ``split`` default ``train``; ``allow_missing_masks``:
    as :func:`~singleshot6d.data.linemod.read_linemod`.
    """
    split = split or "train"
    root = Path(root)
    if layout == "bop":
        records = read_bop(root, split, dict(models) if models else None, scenes, targets=targets,
                           allow_missing_masks=allow_missing_masks)
        return records, [(str(root / split), len(records))]
    if layout != "linemod":
        raise ValueError(f"layout must be 'linemod' or 'bop', got {layout!r}")
    if not root.is_dir():
        raise FileNotFoundError(f"LINEMOD root not found: {root}")
    folders = ([(m.name, m) for m in models.values()] if models else
               [(name, None) for name in (objects or sorted(p.name for p in root.iterdir()
                                                             if (p / f"{split}.txt").is_file()))])
    if not folders:
        raise FileNotFoundError(f"{root}: no object folder holds a {split}.txt (LINEMOD layout <root>/<obj>/{split}.txt)")
    records, sources = [], []
    camera = {} if K is None else {"K": K}
    for name, model in folders:
        read = read_linemod(root, name, split, model, allow_missing_masks=allow_missing_masks, **camera)
        sources.append((str(root / name / f"{split}.txt"), len(read)))
        records += read
    return records, sources
