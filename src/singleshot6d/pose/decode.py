"""Raw network head → detections (class, score, 9 control points in pixels) → poses by PnP.

The raw head is ``(B, A·(19+C), H, W)`` (docs/method.md): per anchor ``[x0,y0, …, x8,y8, conf, cls_0 …]``
before activation. In cell (row j, column i) the centroid is ``(σ(t) + i) / W`` and the corners
``(t + i) / W`` (same for y with H), in normalised image coordinates; conf = σ, classes = softmax.
Everything up to the final list of :class:`Detection` runs as batched torch operations (no loop over
cells or anchors).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Mapping, Sequence

import numpy as np
import torch

from singleshot6d.geometry import DEFAULT_PNP_METHOD, solve_pnp_batch
from singleshot6d.model.head import NUM_KEYPOINTS, grid_points, split_head
from singleshot6d.core.threads import one_thread

SELECTIONS = ("score", "released")


@dataclass
class Detection:
    """One detected object.

    ``cls`` class index; ``score`` class-specific score = confidence × class probability at the chosen
    cell; ``points`` (9,2) control points in pixels of the original image (after the 3×3 averaging
    when on); ``R`` (3,3), ``t`` (3,) metres and ``pnp_ok`` once :func:`estimate_poses` ran (R = I,
    t = 0 and ``pnp_ok = False`` with ``pnp_reason`` when PnP failed — never NaN).
    Also: ``confidence`` σ(conf) and ``class_prob`` of the chosen cell, its ``cell`` (row, col) and
    ``anchor``, and ``num_averaged`` (how many (cell, anchor) predictions were averaged).
    """

    cls: int
    score: float
    points: np.ndarray
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    pnp_ok: bool = False
    pnp_reason: str = ""
    confidence: float = 0.0
    class_prob: float = 0.0
    cell: tuple[int, int] = (0, 0)
    anchor: int = 0
    num_averaged: int = 1


@torch.no_grad()
def decode(
    output: torch.Tensor,
    num_classes: int,
    num_anchors: int,
    image_size,
    *,
    detection_threshold: float = 0.0,
    neighbourhood: bool = True,
    neighbourhood_threshold: float = 0.5,
    max_per_class: int = 1,
    nms_iou: float = 0.5,
    nms_candidates: int = 100,
    selection: str = "score",
    num_keypoints: int = NUM_KEYPOINTS,
) -> list[list[Detection]]:
    """Detections of every image of a batch of raw outputs.

    Per image and class: the best (cell, anchor) — by class-specific score ``σ(conf)·p_c``
    (``selection="score"``, the paper) or, as the released multi-object validation does, by ``σ(conf)``
    among the predictions whose most probable class is c (``selection="released"``) — is kept if its
    score ``σ(conf)·p_c`` exceeds ``detection_threshold``. With ``neighbourhood`` (the supplement's
    refinement) its 18 coordinates become the score-weighted mean over the predictions of all anchors in
    its 3×3 cell neighbourhood whose score exceeds ``neighbourhood_threshold`` (the best one always
    counts); ``neighbourhood=False`` is the released code's plain best cell. (With
    ``selection="released"`` a class that no prediction ranks first gets no detection; the released
    code's fallback box for that case is not reproduced.)

    With ``max_per_class`` > 1 up to that many instances per class are kept: the ``nms_candidates`` best
    predictions, greedy non-maximum suppression on the 2D boxes of their 9 points at IoU ``nms_iou``.

    Args:
        output: raw head (B, A·(2K+1+C), H, W).
        image_size: original ``(width, height)`` px, or (B,2) per image; points are returned in these
            pixels.
    Returns:
        Per image, a list of :class:`Detection` sorted by decreasing score.
    """
    if selection not in SELECTIONS:
        raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")
    if max_per_class < 1:
        raise ValueError(f"max_per_class must be >= 1, got {max_per_class}")
    raw = split_head(output, num_classes, num_anchors, num_keypoints)
    if raw.dtype not in (torch.float32, torch.float64):  # half / bfloat16 heads decode in float32
        raw = raw.float()
    with one_thread(raw.device):
        cols = _select(raw, image_size, detection_threshold, neighbourhood, neighbourhood_threshold,
                       max_per_class, nms_iou, nms_candidates, selection, num_keypoints)
    found, avg, best_score, best_conf, best_prob, a0, j0, i0, n_avg = (c.cpu().numpy() for c in cols)
    results: list[list[Detection]] = []
    for b in range(raw.shape[0]):
        dets = [
            Detection(
                cls=int(c), score=float(best_score[b, c, m]), points=avg[b, c, m],
                confidence=float(best_conf[b, c, m]), class_prob=float(best_prob[b, c, m]),
                cell=(int(j0[b, c, m]), int(i0[b, c, m])), anchor=int(a0[b, c, m]),
                num_averaged=int(n_avg[b, c, m]),
            )
            for c, m in zip(*np.nonzero(found[b]))
        ]
        dets.sort(key=lambda d: -d.score)
        results.append(dets)
    return results


def _select(raw, image_size, detection_threshold, neighbourhood, neighbourhood_threshold,
            max_per_class, nms_iou, nms_candidates, selection, num_keypoints) -> list[torch.Tensor]:
    """The tensor part of :func:`decode` on the split head (B,A,D,H,W): per image, class and slot
    (B,C,M): found, points (…,K,2) px, score, confidence, class prob, anchor, row, col, #averaged."""
    C = raw.shape[2] - 2 * num_keypoints - 1
    B, A, _, H, W = raw.shape
    K, L = num_keypoints, A * H * W
    size = torch.as_tensor(image_size, dtype=raw.dtype, device=raw.device)
    size = size.expand(B, 2) if size.shape == (2,) else size
    if size.shape != (B, 2):
        raise ValueError(f"image_size must be (width, height) or ({B}, 2), got shape {tuple(size.shape)}")

    px, py = grid_points(raw, K)  # (B,A,K,H,W)
    points = torch.stack([px, py], dim=3).reshape(B, A, 2 * K, H * W)  # [x0,y0,x1,y1,…] per prediction
    points = points.permute(0, 2, 1, 3).reshape(B, 2 * K, L)  # flat prediction index l = (a·H + j)·W + i
    conf = torch.sigmoid(raw[:, :, 2 * K]).reshape(B, 1, L)
    probs = torch.softmax(raw[:, :, 2 * K + 1 :], dim=2).transpose(1, 2).reshape(B, C, L)
    score = conf * probs  # (B,C,L)

    passing = score > detection_threshold
    if selection == "released":
        passing &= probs.argmax(dim=1, keepdim=True) == torch.arange(C, device=raw.device).view(1, C, 1)
        key = conf.expand(B, C, L)
    else:
        key = score
    key = torch.where(passing, key, torch.full_like(key, -1.0))

    if max_per_class == 1:
        best = key.argmax(dim=2, keepdim=True)  # first maximum, row-major
        found = torch.gather(key, 2, best) >= 0  # (B,C,1)
    else:
        best, found = _nms_select(key, points, size, max_per_class, nms_iou, nms_candidates)
    M = best.shape[2]

    # 3×3 neighbourhood over all anchors: (B,C,M·A·9) candidate predictions
    a0, rem = best // (H * W), best % (H * W)
    j0, i0 = rem // W, rem % W
    table, table_inside, table_is_best = _neighbourhoods(A, H, W, raw.device)
    flat = table[best].reshape(B, C, M * A * 9)
    inside = table_inside[best].reshape(B, C, M * A * 9)
    is_best = table_is_best[best].reshape(B, C, M * A * 9)
    s = torch.gather(score, 2, flat)
    if neighbourhood:
        weight = torch.where(inside & (s > neighbourhood_threshold), s, torch.zeros_like(s))
        weight = torch.where(is_best, s.clamp(min=1e-30), weight)  # the best one always counts
    else:
        weight = torch.where(is_best, torch.ones_like(s), torch.zeros_like(s))
    weight = weight.view(B, C, M, A * 9)
    weight = weight / weight.sum(-1, keepdim=True).clamp(min=torch.finfo(weight.dtype).tiny)
    pts = torch.gather(points, 2, flat.view(B, 1, C * M * A * 9).expand(B, 2 * K, -1))
    pts = pts.view(B, 2 * K, C, M, A * 9).permute(0, 2, 3, 4, 1)  # (B,C,M,A·9,2K)
    avg = (weight.unsqueeze(-1) * pts).sum(3).view(B, C, M, K, 2) * size.view(B, 1, 1, 1, 2)

    best_score = torch.gather(score, 2, best)
    best_conf = torch.gather(conf.expand(B, C, L), 2, best)
    best_prob = torch.gather(probs, 2, best)
    n_avg = (weight > 0).sum(-1)
    return [found, avg.double(), best_score, best_conf, best_prob, a0, j0, i0, n_avg]


@lru_cache(maxsize=16)
def _neighbourhoods(A: int, H: int, W: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """For every prediction l = (a·H + j)·W + i: the flat indices (L, A·9) of all anchors' predictions
    in its 3×3 cell neighbourhood (order a, dj, di; cells beyond the grid clamped to it), whether each
    lies inside the grid, and which one is l itself."""
    a = torch.arange(A, device=device).view(A, 1, 1, 1, 1, 1)
    j = torch.arange(H, device=device).view(1, H, 1, 1, 1, 1)
    i = torch.arange(W, device=device).view(1, 1, W, 1, 1, 1)
    aa = torch.arange(A, device=device).view(1, 1, 1, A, 1, 1)
    offs = torch.tensor([-1, 0, 1], device=device)
    dj, di = offs.view(1, 1, 1, 1, 3, 1), offs.view(1, 1, 1, 1, 1, 3)
    jj, ii = j + dj, i + di
    inside = ((jj >= 0) & (jj < H) & (ii >= 0) & (ii < W)).expand(A, H, W, A, 3, 3)
    flat = ((aa * H + jj.clamp(0, H - 1)) * W + ii.clamp(0, W - 1)).expand(A, H, W, A, 3, 3)
    is_best = ((aa == a) & (dj == 0) & (di == 0)).expand(A, H, W, A, 3, 3)
    L = A * H * W
    return flat.reshape(L, A * 9), inside.reshape(L, A * 9), is_best.reshape(L, A * 9)


def _nms_select(key, points, size, max_keep: int, iou_threshold: float, candidates: int):
    """Up to ``max_keep`` prediction indices per class after greedy NMS on their 2D boxes.

    ``key`` (B,C,L) ranking (-1 = not a candidate); ``points`` (B,2K,L) normalised; ``size`` (B,2) px.
    Returns indices (B,C,M) best first and a bool mask (B,C,M) of the slots that hold a survivor.
    """
    B, C, L = key.shape
    T = min(candidates, L)
    top_key, top = key.topk(T, dim=2)  # sorted, best first
    pts = torch.gather(points, 2, top.view(B, 1, C * T).expand(B, points.shape[1], -1))
    pts = pts.view(B, -1, 2, C, T)
    scale = size.view(B, 2, 1, 1)
    lo = pts.amin(1) * scale  # (B,2,C,T) px
    hi = pts.amax(1) * scale
    x1, y1, x2, y2 = lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1]  # (B,C,T)

    def overlap(lo_, hi_):  # (B,C,T,T) pairwise overlap of intervals [lo_, hi_]
        return (torch.minimum(hi_[..., :, None], hi_[..., None, :])
                - torch.maximum(lo_[..., :, None], lo_[..., None, :])).clamp(min=0)

    iw, ih = overlap(x1, x2), overlap(y1, y2)
    inter = iw * ih
    area = (x2 - x1) * (y2 - y1)
    iou = inter / (area[..., :, None] + area[..., None, :] - inter).clamp(min=1e-9)
    alive = top_key >= 0
    for t in range(T):  # greedy suppression, vectorised over images and classes
        suppress = alive[..., t : t + 1] & (iou[..., t, :] > iou_threshold)
        suppress[..., : t + 1] = False
        alive = alive & ~suppress
    order = torch.sort((~alive).to(torch.uint8), dim=2, stable=True).indices[..., :max_keep]
    return torch.gather(top, 2, order), torch.gather(alive, 2, order)


def estimate_poses(
    detections: Sequence[Sequence[Detection]],
    object_points: Mapping[int, np.ndarray],
    K,
    method: str = DEFAULT_PNP_METHOD,
) -> list[list[Detection]]:
    """Poses for :func:`decode`'s output by PnP on the 9 control points.

    Args:
        detections: per image, a list of :class:`Detection`.
        object_points: class index → (9,3) control points in metres (``ObjectModel.control_points``).
        K: (3,3) intrinsics for all images, or one (3,3) per image ((B,3,3) array / tensor / list).
        method: a :func:`singleshot6d.geometry.solve_pnp` method (``PNP_METHODS``; default SQPnP +
            Levenberg–Marquardt); all detections are solved in one
            :func:`~singleshot6d.geometry.solve_pnp_batch`.
    Returns:
        The same structure with new detections carrying ``R``, ``t``, ``pnp_ok`` (and ``pnp_reason``).
        A failed PnP gives R = I, t = 0, ``pnp_ok = False``; poses are never NaN.
    """
    Ks = np.asarray(K.cpu() if isinstance(K, torch.Tensor) else K, dtype=np.float64)
    if Ks.shape == (3, 3):
        Ks = np.broadcast_to(Ks, (len(detections), 3, 3))
    if Ks.shape != (len(detections), 3, 3):
        raise ValueError(f"K must be (3,3) or ({len(detections)},3,3), got shape {Ks.shape}")
    flat = [(i, d) for i, dets in enumerate(detections) for d in dets]
    for _, d in flat:
        if d.cls not in object_points:
            raise ValueError(
                f"no control points for detected class {d.cls}; object_points has classes {sorted(object_points)}"
            )
    results = iter(())
    if flat:  # all detections of all images in one batched solve
        results = iter(solve_pnp_batch(
            np.stack([np.asarray(object_points[d.cls], dtype=np.float64) for _, d in flat]),
            np.stack([np.asarray(d.points, dtype=np.float64) for _, d in flat]),
            np.stack([Ks[i] for i, _ in flat]),
            method=method,
        ))
    out = []
    for dets in detections:
        posed = []
        for d in dets:
            res = next(results)
            posed.append(replace(d, R=res.R, t=res.t, pnp_ok=bool(res.ok), pnp_reason=res.reason))
        out.append(posed)
    return out
