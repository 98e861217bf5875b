"""One validation or test pass: :class:`EvaluationRun` collects the poses, detections and timings of
each batch, gathers them across DDP ranks, gives the logged metrics and writes the test files.

Logged metric names (stable): ``val/proj5`` ``val/add10`` ``val/add30`` ``val/add50`` ``val/5cm5deg``
``val/iou50`` (percent of correct poses, mean over objects), ``val/proj_auc`` (mean of the 2D accuracy
curve over 0…50 px), ``val/proj5_rank`` (``proj5 + proj_auc/10⁴``: the best checkpoint's criterion,
proj5 with a tie-break), ``val/proj_err_median_px`` and ``val/add_err_median_mm`` (the median 2D
projection error in pixels and the median ADD(-S) error in millimetres of the estimated poses, mean
over objects: they move while every thresholded accuracy is still 0), per object ``val/<name>/<metric>``; the same under ``test/``, plus ``test/fps``
(network + decoding + PnP, images per second after the first ``evaluation.fps_warmup_images``) and,
for several classes, ``val/map50`` / ``test/map50`` (detection AP at 2D-box IoU 0.5).
"""
from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from singleshot6d.core.bop_csv import BopResult, write_bop_csv
from singleshot6d.core.detection import DetectionEvaluator, detection_box
from singleshot6d.data.sample import read_rgb, read_rgb_of_size
from singleshot6d.geometry import ObjectModel, solve_pnp
from singleshot6d.metrics import PoseEvaluator, add_error, adds_error, projection_error
from singleshot6d.model.head import LABEL_CLASS, label_points
from singleshot6d.pose import viz

log = logging.getLogger(__name__)

#: Metrics always logged under ``<stage>/<name>`` (and ``val/<name>_best``) with the default thresholds.
HEADLINE_METRICS = ("proj5", "add10", "iou50", "5cm5deg")
_COUNTERS = ("images", "seconds", "timed_images", "timed_seconds")
_TABLE_COLUMNS = ["image", "object", "score", "proj_err_px", "add_err_mm"]


@dataclass(frozen=True)
class EvaluationSettings:
    """The ``evaluation/`` and ``visualization`` config of a pass.

    ``gt_pose``: ``"dataset"`` (the batch's R, t where finite, else PnP of the GT points) or ``"pnp"``;
    ``detection_iou``: 2D-box IoU of a detection match; ``fps_warmup_images``: images not timed for
    ``test/fps``; ``evaluator``: :class:`~singleshot6d.metrics.PoseEvaluator` arguments; ``visualization``:
    ``num_images``, ``columns``, ``every_n_epochs``, ``min_score``, ``tile_size`` (px), ``axes``.
    """

    gt_pose: str = "dataset"
    detection_iou: float = 0.5
    fps_warmup_images: int = 4
    evaluator: Mapping[str, Any] = field(default_factory=dict)
    visualization: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_config(cls, evaluation: Mapping[str, Any] | None, visualization: Mapping[str, Any] | None):
        evaluation = dict(evaluation or {})
        gt_pose = evaluation.pop("gt_pose", "dataset")
        if gt_pose not in ("dataset", "pnp"):
            raise ValueError(f"evaluation.gt_pose must be 'dataset' or 'pnp', got {gt_pose!r}")
        viz_cfg = {"num_images": 16, "columns": 4, "every_n_epochs": 1, "min_score": 0.5, "tile_size": 320,
                   "axes": False, **dict(visualization or {})}
        return cls(gt_pose, float(evaluation.pop("detection_iou", 0.5)), int(evaluation.pop("fps_warmup_images", 4)),
                   evaluation, viz_cfg)

    def num_overlays(self, stage: str, epoch: int) -> int:
        """Overlay tiles of this pass: none in the validations between ``every_n_epochs``."""
        if stage == "val" and epoch % max(int(self.visualization["every_n_epochs"]), 1):
            return 0
        return int(self.visualization["num_images"])


class EvaluationRun:
    """The records of one pass (``stage`` ``"val"`` or ``"test"``) over the split.

    Args:
        objects: per class the full :class:`ObjectModel` (vertices, faces, diameter, symmetry).
        control_points: per class the (9,3) points the network was trained on (PnP of GT points).
        pnp_method: :func:`singleshot6d.geometry.solve_pnp` method of the GT poses from points.
        num_overlays: overlay tiles to draw (rank 0 draws its own share).
    """

    def __init__(self, stage: str, objects: Mapping[int, ObjectModel], control_points: Mapping[int, np.ndarray],
                 pnp_method: str, settings: EvaluationSettings, num_overlays: int):
        if not objects:
            raise RuntimeError(f"{stage}: evaluation needs the datamodule's objects (meshes)")
        self.stage, self.objects, self.control_points = stage, dict(objects), control_points
        self.pnp_method, self.settings, self.num_overlays = pnp_method, settings, num_overlays
        self.poses = PoseEvaluator(self.objects, **settings.evaluator)
        self.detections = DetectionEvaluator(settings.detection_iou, {i: o.name for i, o in self.objects.items()})
        self.overlays: list[np.ndarray] = []
        self.table: list[list] = []  # test: one row per GT object (image, object, score, 2D error px, ADD(-S) mm)
        self.bop: list[BopResult] = []
        self.images, self.seconds = 0, 0.0
        self.timed_images, self.timed_seconds = 0, 0.0  # after the warm-up (allocator, caches, autotuning)

    def record_time(self, images: int, seconds: float) -> None:
        """Count a batch of ``images`` that took ``seconds``; the batches that start within the first
        ``fps_warmup_images`` images are not timed for the frame rate."""
        if self.images >= self.settings.fps_warmup_images:
            self.timed_seconds += seconds
            self.timed_images += images
        self.seconds += seconds
        self.images += images

    def fps(self) -> float:
        """Images per second after the warm-up (all images when the split is too short to have any)."""
        images, seconds = ((self.timed_images, self.timed_seconds) if self.timed_images
                           else (self.images, self.seconds))
        return images / max(seconds, 1e-9)

    def add_batch(self, batch: dict, detections: list[list], seconds: float) -> None:
        """Record one batch (the datamodule's layout) and its detections with poses (per image)."""
        self.record_time(len(detections), seconds)
        per_image_time = seconds / max(len(detections), 1)
        sizes = batch["image_size"].cpu().numpy().astype(np.int64)
        Ks = batch["K"].cpu().numpy().astype(np.float64)
        targets = batch["targets"].cpu().numpy().astype(np.float64)
        R_all, t_all = (None if batch.get(k) is None else batch[k].cpu().numpy() for k in ("R", "t"))
        metas = batch.get("meta") or [{} for _ in detections]
        for b, dets in enumerate(detections):
            W, H = (int(v) for v in sizes[b])
            gt_cls, gt_points, gt_errors = [], [], []
            meta = metas[b]
            wanted = self.stage == "test" or len(self.overlays) < self.num_overlays
            key = meta.get("path") or (meta.get("scene_id"), meta.get("im_id"), b)
            for n, row in enumerate(targets[b]):
                if row[LABEL_CLASS] < 0:
                    continue
                cls = int(row[LABEL_CLASS])
                points = label_points(row) * np.array([W, H], dtype=np.float64)
                R_gt, t_gt = self._gt_pose(cls, points, Ks[b], R_all, t_all, b, n)
                det = next((d for d in dets if d.cls == cls), None)
                has = det is not None and det.pnp_ok
                self.poses.add(cls, Ks[b], R_gt, t_gt, det.R if has else None, det.t if has else None,
                               image_key=key, image_size=(W, H))
                gt_cls.append(cls)
                gt_points.append(points)
                if wanted:  # per-pose errors for the tile labels and the per-image table
                    gt_errors.append(self._pose_errors(cls, Ks[b], R_gt, t_gt, det if has else None))
                    if self.stage == "test":
                        self.table.append([Path(str(meta.get("path") or key)).name, self.objects[cls].name,
                                           *gt_errors[-1]])
            self.detections.add(
                [d.cls for d in dets], [d.score for d in dets],
                np.array([detection_box(d.points) for d in dets]).reshape(-1, 4),
                gt_cls, np.array([detection_box(p) for p in gt_points]).reshape(-1, 4),
            )
            self.bop += [BopResult(int(meta.get("scene_id", 0)), int(meta.get("im_id", b)),
                                   int(self.objects[d.cls].obj_id), float(d.score), d.R, d.t, per_image_time)
                         for d in dets if d.pnp_ok]
            if len(self.overlays) < self.num_overlays:
                # predictions of the classes in the image, and confident ones of other classes
                min_score = float(self.settings.visualization["min_score"])
                shown = [d for d in dets if d.cls in gt_cls or d.score >= min_score]
                self.overlays.append(self._overlay(batch["image"][b], (W, H), meta, Ks[b], gt_points,
                                                   self.tile_labels(gt_cls, gt_errors), shown))

    def _gt_pose(self, cls, points, K, R_all, t_all, b, n) -> tuple[np.ndarray, np.ndarray]:
        if self.settings.gt_pose == "dataset" and R_all is not None and t_all is not None:
            R, t = R_all[b, n].astype(np.float64), t_all[b, n].astype(np.float64)
            if np.isfinite(R).all() and np.isfinite(t).all():
                return R, t
        result = solve_pnp(self.control_points[cls], points, K, method=self.pnp_method)
        if not result.ok:
            raise ValueError(f"PnP of the ground-truth points of class {cls} failed: {result.reason}")
        return result.R, result.t

    def _pose_errors(self, cls: int, K, R_gt, t_gt, det) -> tuple:
        """(score, 2D projection error px, ADD(-S) mm) of the estimate of one GT pose; Nones when none."""
        if det is None:
            return (None, None, None)
        obj = self.objects[cls]
        proj = projection_error(obj.vertices, K, R_gt, t_gt, det.R, det.t)
        symmetric = obj.symmetric and self.settings.evaluator.get("adds_for_symmetric", True)
        add = (adds_error if symmetric else add_error)(obj.vertices, R_gt, t_gt, det.R, det.t)
        return (round(float(det.score), 3), round(proj, 2), round(1000 * add, 1))

    def tile_labels(self, gt_cls: list[int], gt_errors: list[tuple]) -> list[str]:
        """The label lines of a tile, one per ground-truth pose (at most 3): score and 2D error of its
        estimate or "no estimate", after the object's name when the model has several objects."""
        named = len(self.objects) > 1
        return [(f"{self.objects[cls].name}: " if named else "")
                + ("no estimate" if score is None else f"score {score:.2f}  2D err {proj:.1f} px")
                for cls, (score, proj, _) in zip(gt_cls, gt_errors[:3])]

    def _overlay(self, image: torch.Tensor, size: tuple[int, int], meta: dict, K, gt_points: list,
                 labels: list[str], dets: list) -> np.ndarray:
        """The tile of one image (:func:`singleshot6d.pose.viz.overlay_tile`): its file when readable
        at W×H, else the network input stretched back to W×H."""
        W, H = size
        original = read_rgb_of_size(meta.get("path"), (W, H))
        if original is None:
            rgb = (image.detach().float().clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255).round().astype(np.uint8)
            original = cv2.resize(rgb, (W, H), interpolation=cv2.INTER_LINEAR)
        vis = self.settings.visualization
        diameters = {c: float(o.diameter) for c, o in self.objects.items()}
        return viz.overlay_tile(original, K, gt_points, dets, labels, int(vis.get("tile_size", 320)),
                                diameters if vis.get("axes") else None)

    def gather(self) -> None:
        """Under DDP, merge every rank's records into this run on every rank.

        Each rank evaluated a disjoint share of the images (the counts may differ by one), so the records
        are exchanged once per pass with ``all_gather_object`` (no collective per step) and concatenated
        in rank order; every rank then computes the same summary. Overlays stay per rank (rank 0 draws
        its own). No-op in a single process.
        """
        dist = torch.distributed
        if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() < 2:
            return
        mine = {"poses": self.poses.state(), "detections": self.detections.state(), "bop": self.bop,
                **{k: getattr(self, k) for k in _COUNTERS}}
        ranks: list[Any] = [None] * dist.get_world_size()
        dist.all_gather_object(ranks, mine)
        self.poses.merge([rank["poses"] for rank in ranks])
        self.detections.merge([rank["detections"] for rank in ranks])
        self.bop = [b for rank in ranks for b in rank["bop"]]
        for k in _COUNTERS:
            setattr(self, k, sum(rank[k] for rank in ranks))

    def summary(self, num_classes: int) -> dict:
        """``metrics`` (the logged scalars, see the module doc; no ``_best``), ``poses`` (the evaluator's
        summary) and ``detections`` (detection AP, None for one class)."""
        poses = self.poses.summary()
        stage = self.stage
        metrics = {f"{stage}/{k}": v for k, v in self.poses.flat_summary(poses).items()}
        for key in HEADLINE_METRICS:
            metrics.setdefault(f"{stage}/{key}", float("nan"))
        # what the best checkpoint is chosen by: proj5, its ties broken by the whole 2D accuracy curve
        # (proj_auc ≤ 100 %, so it adds < 0.01 point: less than one image changes proj5 by)
        metrics[f"{stage}/proj5_rank"] = metrics[f"{stage}/proj5"] + metrics.get(f"{stage}/proj_auc", 0.0) / 1e4
        for name, key, scale in (("proj_err_median_px", "proj_err_median_px", 1.0),
                                 ("add_err_median_mm", "add_err_median_m", 1000.0)):
            medians = [o[key] for o in poses["objects"].values() if o.get(key) is not None]
            if medians:
                metrics[f"{stage}/{name}"] = float(np.mean(medians)) * scale
        detections = self.detections.summary() if num_classes > 1 else None
        if detections is not None:
            metrics.update({f"{stage}/{k}": float(v) for k, v in detections.items()
                            if k.startswith("map") and v is not None})
        if stage == "test" and self.images:
            metrics["test/fps"] = self.fps()
        return {"metrics": metrics, "poses": poses, "detections": detections}

    def write_overlays(self, out: Path, name: str) -> np.ndarray | None:
        """``images/<name>.png``: the overlay tiles in a grid; returns the grid (None without tiles)."""
        if not self.overlays:
            return None
        grid = viz.overlay_grid(self.overlays, ncols=int(self.settings.visualization["columns"]))
        viz.save_png(out / "images" / f"{name}.png", grid)
        return grid

    def write_curves(self, out: Path, summary: dict, name: str) -> dict[str, np.ndarray]:
        """``plots/<name>_projection_accuracy.png`` and ``<name>_add_accuracy.png`` (the accuracy curves
        of :meth:`summary`), ``<name>_precision_recall.png`` for several classes; returns the pictures
        (RGB) by logger key (``<stage>/projection_accuracy`` …)."""
        plots = out / "plots"
        evaluator = self.settings.evaluator
        fractions = list(evaluator.get("add_fractions") or [0.1])
        curves = [viz.plot_projection_curves(plots / f"{name}_projection_accuracy.png", summary["poses"],
                                             float(evaluator.get("proj_threshold_px", 5.0))),
                  viz.plot_add_curves(plots / f"{name}_add_accuracy.png", summary["poses"], float(fractions[0]))]
        if summary["detections"] is not None and summary["detections"]["classes"]:
            curves.append(viz.plot_pr_curves(plots / f"{name}_precision_recall.png", summary["detections"]))
        return {f"{self.stage}/{png.stem.removeprefix(name + '_')}": read_rgb(png) for png in curves}

    def write_test_files(self, out: Path, summary: dict) -> dict[str, np.ndarray]:
        """:meth:`write_curves` (``test_…``), ``bop_results.csv`` and ``test_summary.json``; returns the
        curve pictures (RGB) by logger key."""
        curves = self.write_curves(out, summary, "test")
        # an empty result is a valid result: the CSV is always written (header only without detections)
        write_bop_csv(out / "bop_results.csv", self.bop, overwrite=True)
        if not self.bop:
            log.warning("test: no pose estimated on %d images; bop_results.csv holds only its header "
                        "and every accuracy is 0 %%", self.images)
        (out / "test_summary.json").write_text(json.dumps(summary, indent=1, default=_jsonable))
        return curves

    def table_rows(self) -> tuple[list[str], list[list]]:
        """The per-image table of a test pass: (columns, rows)."""
        return _TABLE_COLUMNS, self.table


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value)}")
