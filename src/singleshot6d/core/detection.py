"""Detection metrics: 2D-box IoU, matching, average precision and the :class:`DetectionEvaluator`."""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from singleshot6d.geometry import bbox_2d


# ----------------------------------------------------------------------------- detection AP
def box_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """IoU (N,M) of 2D boxes (N,4) and (M,4) given as ``[x_min, y_min, x_max, y_max]`` px."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 4)
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(hi - lo, 0, None).prod(-1)
    area_a = np.clip(a[:, 2:] - a[:, :2], 0, None).prod(-1)
    area_b = np.clip(b[:, 2:] - b[:, :2], 0, None).prod(-1)
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def match_detections(
    det_boxes: np.ndarray, det_scores: np.ndarray, gt_boxes: np.ndarray, iou_threshold: float = 0.5
) -> np.ndarray:
    """True positives (M,) bool of one image and one class.

    Detections are taken by descending score; each takes the still unmatched ground-truth box with
    the highest IoU if that IoU exceeds ``iou_threshold``, else it is a false positive.
    """
    scores = np.asarray(det_scores, dtype=np.float64).reshape(-1)
    tp = np.zeros(len(scores), dtype=bool)
    gt = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
    if len(scores) == 0 or len(gt) == 0:
        return tp
    iou = box_iou(det_boxes, gt)
    free = np.ones(len(gt), dtype=bool)
    for i in np.argsort(-scores, kind="stable"):
        cand = np.where(free, iou[i], -1.0)
        j = int(np.argmax(cand))
        if cand[j] > iou_threshold:
            tp[i], free[j] = True, False
    return tp


def average_precision(scores: np.ndarray, true_positive: np.ndarray, num_gt: int):
    """AP and precision-recall curve of ranked detections.

    Args:
        scores: (M,) detection scores; true_positive: (M,) bool; num_gt: ground-truth count.

    Returns:
        ``(ap, precision (M,), recall (M,))`` in [0, 1], detections by descending score; AP is the
        area under the monotone (interpolated) precision envelope over all recall points (PASCAL VOC
        2010+). ``ap`` is None when ``num_gt`` is 0.
    """
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    tp = np.asarray(true_positive, dtype=bool)[order]
    ctp = np.cumsum(tp)
    precision = ctp / np.arange(1, len(tp) + 1)
    if num_gt == 0:
        return None, precision, np.zeros(len(tp))
    recall = ctp / num_gt
    envelope = np.maximum.accumulate(np.concatenate([precision, [0.0]])[::-1])[::-1]
    steps = np.diff(np.concatenate([[0.0], recall]))
    return float((steps * envelope[: len(tp)]).sum()), precision, recall


class DetectionEvaluator:
    """Detection quality for multi-object scenes: per class AP at 2D-box IoU > ``iou_threshold``.

    ``add`` one image at a time; ``summary()`` gives per class ``ap`` (%, key ``ap50`` by default),
    the precision-recall curve, counts, and the mean over classes with ground truth (``map50``).
    """

    def __init__(self, iou_threshold: float = 0.5, class_names: Mapping[int, str] | None = None) -> None:
        self.iou_threshold = float(iou_threshold)
        self.class_names = dict(class_names or {})
        self._scores: dict[int, list[np.ndarray]] = {}
        self._tp: dict[int, list[np.ndarray]] = {}
        self._num_gt: dict[int, int] = {}

    def state(self) -> dict[str, dict]:
        """The recorded matches (picklable), to send to another process and :meth:`merge` there."""
        return {"scores": self._scores, "tp": self._tp, "num_gt": self._num_gt}

    def merge(self, states: Sequence[dict[str, dict]]) -> None:
        """Replace the records by the union of ``states`` (e.g. every DDP rank's, in rank order)."""
        classes = sorted({c for st in states for c in st["num_gt"]} | {c for st in states for c in st["scores"]})
        self._scores = {c: [a for st in states for a in st["scores"].get(c, [])] for c in classes}
        self._tp = {c: [a for st in states for a in st["tp"].get(c, [])] for c in classes}
        self._num_gt = {c: sum(st["num_gt"].get(c, 0) for st in states) for c in classes}

    @property
    def ap_key(self) -> str:
        return f"ap{round(100 * self.iou_threshold):d}"

    def add(self, det_cls, det_scores, det_boxes, gt_cls, gt_boxes) -> None:
        """One image: detections ``det_cls`` (M,), ``det_scores`` (M,), ``det_boxes`` (M,4) px and
        ground truth ``gt_cls`` (G,), ``gt_boxes`` (G,4) px (``[x_min, y_min, x_max, y_max]``)."""
        det_cls = np.asarray(det_cls, dtype=np.int64).reshape(-1)
        det_scores = np.asarray(det_scores, dtype=np.float64).reshape(-1)
        det_boxes = np.asarray(det_boxes, dtype=np.float64).reshape(-1, 4)
        gt_cls = np.asarray(gt_cls, dtype=np.int64).reshape(-1)
        gt_boxes = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
        if not (len(det_cls) == len(det_scores) == len(det_boxes)) or len(gt_cls) != len(gt_boxes):
            raise ValueError(
                f"detections ({len(det_cls)} classes, {len(det_scores)} scores, {len(det_boxes)} boxes) or "
                f"ground truth ({len(gt_cls)} classes, {len(gt_boxes)} boxes) differ in length"
            )
        for c in np.union1d(det_cls, gt_cls):
            d, g = det_cls == c, gt_cls == c
            tp = match_detections(det_boxes[d], det_scores[d], gt_boxes[g], self.iou_threshold)
            self._scores.setdefault(int(c), []).append(det_scores[d])
            self._tp.setdefault(int(c), []).append(tp)
            self._num_gt[int(c)] = self._num_gt.get(int(c), 0) + int(g.sum())

    def summary(self) -> dict:
        """``{"classes": {name: {ap50, precision, recall, n_gt, n_det}}, "map50": %}``."""
        classes = {}
        for c in sorted(self._scores):
            scores, tp = np.concatenate(self._scores[c]), np.concatenate(self._tp[c])
            ap, precision, recall = average_precision(scores, tp, self._num_gt[c])
            classes[self.class_names.get(c, str(c))] = {
                "cls": c,
                self.ap_key: None if ap is None else 100.0 * ap,
                "precision": precision.tolist(),
                "recall": recall.tolist(),
                "n_gt": self._num_gt[c],
                "n_det": int(len(scores)),
            }
        aps = [v[self.ap_key] for v in classes.values() if v[self.ap_key] is not None]
        return {"classes": classes, f"m{self.ap_key}": float(np.mean(aps)) if aps else None}


def detection_box(points_2d: np.ndarray) -> np.ndarray:
    """2D box (4,) used for detection matching: the tight box of the 8 projected corners (9,2)."""
    return bbox_2d(np.asarray(points_2d, dtype=np.float64).reshape(-1, 2)[1:9])
