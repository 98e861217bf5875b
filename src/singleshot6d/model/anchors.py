"""Anchor shapes for multi-object models: k-means over the training set's 2D boxes (docs/method.md).

Distance between a box and a cluster centre is ``1 − IoU`` of the two shapes aligned at their
centres (YOLOv2), so clusters do not favour large boxes. Sizes are (w, h) in grid cells of an S×S
grid over the squashed image: ``w = box_width_px / image_width · S``.

Command: ``python -m singleshot6d.model.anchors ROOT [--layout linemod|bop] [--num 5] [--grid 13]``
prints the anchors of a dataset, ready to paste into the loss/model config.
"""
from __future__ import annotations

import numpy as np
import torch

from singleshot6d.model.head import NUM_KEYPOINTS

#: Anchor shapes (w, h) in grid cells of the released Occlusion model (docs/method.md).
OCCLUSION_ANCHORS: tuple[tuple[float, float], ...] = (
    (1.4820, 2.2412),
    (2.0501, 3.1265),
    (2.3946, 4.6891),
    (3.1018, 3.9910),
    (3.4879, 5.8851),
)


#: Which control points span an object's 2D box: the 8 corners (label files) or all 9.
BOX_POINTS = ("corners", "all")


def box_sizes(
    points_px: np.ndarray, image_sizes: np.ndarray, grid: int = 13, points: str = "corners"
) -> np.ndarray:
    """(w, h) in grid cells (N,2) of the tight boxes of control points (N,9,2) px.

    ``image_sizes`` (N,2) or (2,) original (width, height); ``points``: ``"corners"`` (the 8 projected
    corners, as in the label files) or ``"all"`` (all 9 points, as the released multi-object code).
    Use the same choice as :class:`singleshot6d.training.loss.RegionLoss` ``anchor_box_points``.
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



def centred_iou(boxes: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """IoU of centre-aligned boxes: ``boxes`` (..., 2) and ``anchors`` (A, 2) as (w, h) → (..., A)."""
    w, h = boxes[..., 0:1], boxes[..., 1:2]
    aw, ah = anchors[:, 0], anchors[:, 1]
    inter = torch.minimum(w, aw) * torch.minimum(h, ah)
    union = w * h + aw * ah - inter
    return torch.where(union > 0, inter / union.clamp(min=1e-12), torch.zeros_like(inter))


def parse_anchors(anchors, num_anchors: int) -> torch.Tensor:
    """(A,2) float tensor of anchor (w, h) in grid cells from pairs or a flat list.

    ``None`` gives :data:`OCCLUSION_ANCHORS` for A = 5 and a unit placeholder for A = 1 (one anchor
    needs no shape); any other A needs explicit anchors.
    """
    if anchors is None or (hasattr(anchors, "__len__") and len(anchors) == 0):
        if num_anchors == 1:
            return torch.ones(1, 2)
        if num_anchors == len(OCCLUSION_ANCHORS):
            return torch.tensor(OCCLUSION_ANCHORS, dtype=torch.float32)
        raise ValueError(f"{num_anchors} anchors need explicit (w, h) anchors (e.g. from singleshot6d.model.anchors)")
    a = torch.as_tensor([list(p) for p in anchors] if _is_nested(anchors) else list(anchors), dtype=torch.float32)
    a = a.reshape(-1, 2)
    if len(a) != num_anchors:
        raise ValueError(f"got {len(a)} anchors (w, h) but num_anchors = {num_anchors}")
    if not bool((a > 0).all()):
        raise ValueError(f"anchor sizes must be positive, got {a.tolist()}")
    return a


def _is_nested(seq) -> bool:
    try:
        return len(seq) > 0 and hasattr(seq[0], "__len__")
    except TypeError:
        return False



def _iou(boxes: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """IoU (N,K) of centre-aligned shapes (N,2) and (K,2) — the loss's own anchor-assignment rule."""
    return centred_iou(torch.from_numpy(boxes), torch.from_numpy(centres)).numpy()


def kmeans_anchors(
    sizes: np.ndarray, num_anchors: int = 5, seed: int = 0, max_iter: int = 300, restarts: int = 5
) -> np.ndarray:
    """``num_anchors`` anchor shapes (A,2) from box sizes (N,2) (w, h), sorted by area.

    k-means with distance 1 − centre-aligned IoU: k-means++ initialisation, member means as centres,
    an emptied cluster restarts at the box worst served. Of ``restarts`` runs (seeded by ``seed``,
    so the result is deterministic) the one with the highest mean IoU is returned.
    """
    boxes = np.asarray(sizes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 2:
        raise ValueError(f"box sizes must be (N,2) (w, h), got shape {boxes.shape}")
    boxes = boxes[np.isfinite(boxes).all(1)]
    if (boxes <= 0).any():
        raise ValueError(f"box sizes must be positive; {int((boxes <= 0).any(1).sum())} boxes are not")
    if len(boxes) < num_anchors:
        raise ValueError(f"need at least {num_anchors} boxes for {num_anchors} anchors, got {len(boxes)}")
    rng = np.random.default_rng(seed)
    best, best_iou = None, -1.0
    for _ in range(max(1, restarts)):
        centres = _kmeans_once(boxes, num_anchors, rng, max_iter)
        score = mean_iou(boxes, centres)
        if score > best_iou:
            best, best_iou = centres, score
    return best[np.argsort(best[:, 0] * best[:, 1], kind="stable")]


def _kmeans_once(boxes: np.ndarray, k: int, rng: np.random.Generator, max_iter: int) -> np.ndarray:
    centres = boxes[[rng.integers(len(boxes))]]
    while len(centres) < k:  # k-means++ with the 1 - IoU distance
        d = 1.0 - _iou(boxes, centres).max(1)
        p = d / d.sum() if d.sum() > 0 else None
        centres = np.vstack([centres, boxes[rng.choice(len(boxes), p=p)]])
    assign = None
    for _ in range(max_iter):
        iou = _iou(boxes, centres)
        new = iou.argmax(1)
        if assign is not None and np.array_equal(new, assign):
            break
        assign = new
        for c in range(k):
            members = boxes[assign == c]
            if len(members):
                centres[c] = members.mean(0)
            else:  # restart an empty cluster at the box farthest from every centre
                centres[c] = boxes[iou.max(1).argmin()]
    return centres


def mean_iou(sizes: np.ndarray, anchors: np.ndarray) -> float:
    """Mean over boxes (N,2) of the best centre-aligned IoU with any anchor (A,2)."""
    return float(_iou(np.asarray(sizes, np.float64), np.asarray(anchors, np.float64)).max(1).mean())
