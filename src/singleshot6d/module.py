"""The LightningModule: network + region loss (two-phase schedule) + decoding + evaluation + pictures.

:class:`PoseModule` is built from plain configuration (the Hydra groups ``model/``, ``loss/``,
``decode/``, ``evaluation/``) and two factories (optimizer and scheduler, ``_partial_: true``), so a
checkpoint alone rebuilds it: ``PoseModule.load_from_checkpoint(path)``. The checkpoint also holds the
object metadata the network was trained for (name, class, BOP id, control points, diameter, symmetry,
anchors; key ``"singleshot6d"``, see :mod:`singleshot6d.checkpoint`), so inference can decode and run PnP
without the dataset.

Logged metric names (stable): ``train/loss`` and its parts ``train/loss_x`` … , the loss weights in use
``train/w_point`` ``train/w_conf_object`` ``train/w_conf_noobject`` ``train/w_cls``; ``val/proj5``
``val/add10`` ``val/add30`` ``val/add50`` ``val/5cm5deg`` ``val/iou50`` (percent of correct poses,
mean over objects), ``val/proj_auc`` (mean of the 2D accuracy curve over 0…50 px), ``val/proj5_rank``
(``proj5 + proj_auc/10⁴``: the best checkpoint's criterion, proj5 with a tie-break),
``val/<metric>_best``, per object ``val/<name>/<metric>``; the same under ``test/``
(without ``_best``), plus ``test/fps`` (network + decoding + PnP, images per second after the first
``evaluation.fps_warmup_images``) and, for several classes, ``val/map50`` / ``test/map50`` (detection
AP at 2D-box IoU 0.5).
"""
from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import lightning.pytorch as pl
import numpy as np
import torch

from singleshot6d.checkpoint import (CHECKPOINT_KEY, ModelSpec, build_net,  # noqa: F401 - re-exported
                                     checkpoint_metadata, entry_spec, metadata_entry, object_metadata, read_entry)
from singleshot6d.geometry import ObjectModel, solve_pnp
from singleshot6d.loss import LossWeights, RegionLoss
from singleshot6d.metrics import (BopResult, DetectionEvaluator, PoseEvaluator, add_error, adds_error, detection_box,
                                  projection_error, write_bop_csv)
from singleshot6d.model.head import LABEL_CLASS, label_points
from singleshot6d.pipeline import PosePipeline
from singleshot6d.safety import NonFiniteLossGuard
from singleshot6d import viz

log = logging.getLogger(__name__)

#: Metrics always logged under ``<stage>/<name>`` (and ``<stage>/<name>_best``) with the default thresholds.
HEADLINE_METRICS = ("proj5", "add10", "iou50", "5cm5deg")
LOSS_PARTS = ("loss_x", "loss_y", "loss_conf", "loss_cls")
class PoseModule(pl.LightningModule):
    """Single-shot 6D pose training, validation and test.

    Args:
        objects: the model's classes in class order (class index = position), each a dict with at least
            ``name`` (the ``object/`` configs: ``name``, ``obj_id``, ``diameter``, ``symmetric``, ``mesh``).
            Control points, vertices and faces come from the datamodule's ``objects`` at setup (or from
            the checkpoint).
        net: the ``model/`` config: :class:`YoloPose` arguments plus ``anchors`` (A (w, h) pairs in grid
            cells, None, or ``"auto"`` = k-means over the training set's boxes at the start of fitting).
        loss: the ``loss/`` config: :class:`RegionLoss` arguments plus ``pretrain_epochs`` (λ_conf = 0 in
            epochs ``0 … pretrain_epochs-1``) and ``weights`` (:class:`LossWeights` afterwards).
        optimizer: factory ``params -> torch.optim.Optimizer`` (Hydra ``_partial_: true``); only needed
            for training (not stored in the checkpoint).
        scheduler: factory ``optimizer -> LR scheduler``, or None.
        scheduler_interval: ``"epoch"`` or ``"step"``.
        decode: :func:`singleshot6d.decode.decode` keyword arguments plus ``pnp_method``.
        evaluation: :class:`PoseEvaluator` arguments plus ``detection_iou`` and ``gt_pose``
            (``"dataset"``: the batch's R, t where finite, else PnP of the GT points; ``"pnp"``: always PnP).
        visualization: ``num_images`` (overlays per validation, 0 = none), ``columns``, ``every_n_epochs``,
            ``min_score`` (predictions of classes absent from the image are drawn from this score on).
        max_nonfinite_steps: a step whose loss, outputs or BatchNorm statistics are not finite is
            skipped with a warning and leaves no trace (weights, optimizer state and BatchNorm buffers
            as before it); this many in a row stop training with an error
            (:class:`singleshot6d.safety.NonFiniteLossGuard`).
        channels_last: train in the channels_last memory format (network and batches): the same
            arithmetic, faster oneDNN convolutions on CPU (docs/training.md, "Training speed").
    """

    def __init__(
        self,
        objects: Sequence[Mapping[str, Any]],
        net: Mapping[str, Any],
        loss: Mapping[str, Any],
        optimizer: Callable[..., torch.optim.Optimizer] | None = None,
        scheduler: Callable[..., Any] | None = None,
        scheduler_interval: str = "epoch",
        decode: Mapping[str, Any] | None = None,
        evaluation: Mapping[str, Any] | None = None,
        visualization: Mapping[str, Any] | None = None,
        max_nonfinite_steps: int = 10,
        channels_last: bool = False,
    ) -> None:
        super().__init__()
        # the factories stay out of the checkpoint (plain data only: it loads with weights_only=True);
        # a resumed run gets them from its config again
        self.save_hyperparameters(logger=False, ignore=["optimizer", "scheduler"])
        self.optimizer_factory, self.scheduler_factory = optimizer, scheduler
        if not objects:
            raise ValueError("PoseModule needs at least one object (config key `objects`)")
        if scheduler_interval not in ("epoch", "step"):
            raise ValueError(f"scheduler_interval must be 'epoch' or 'step', got {scheduler_interval!r}")
        self.object_names = [str(o["name"]) for o in objects]
        self.num_classes = len(objects)
        net = dict(net)
        self.net = build_net(net, self.num_classes)
        loss = dict(loss)
        self.pretrain_epochs = int(loss.pop("pretrain_epochs", 0))
        self.final_weights = LossWeights(**dict(loss.pop("weights", {})))
        self._loss_kwargs = loss
        anchors = net.get("anchors")
        self.auto_anchors = isinstance(anchors, str)
        if self.auto_anchors and anchors != "auto":
            raise ValueError(f"model.anchors must be a list of (w, h), null or 'auto', got {anchors!r}")
        self.anchors: list[list[float]] | None = None if self.auto_anchors or anchors is None else [
            [float(v) for v in a] for a in anchors
        ]
        self.criterion = self._make_criterion(self.anchors)
        self.pipeline = PosePipeline(self.num_classes, self.net.num_anchors, decode)
        evaluation = dict(evaluation or {})
        self.gt_pose = evaluation.pop("gt_pose", "dataset")
        if self.gt_pose not in ("dataset", "pnp"):
            raise ValueError(f"evaluation.gt_pose must be 'dataset' or 'pnp', got {self.gt_pose!r}")
        self.detection_iou = float(evaluation.pop("detection_iou", 0.5))
        self.fps_warmup_images = int(evaluation.pop("fps_warmup_images", 4))
        self.evaluator_kwargs = evaluation
        self.viz_cfg = {"num_images": 16, "columns": 4, "every_n_epochs": 1, "min_score": 0.5, "tile_size": 320, "axes": False,
                        **dict(visualization or {})}
        self.loss_guard = NonFiniteLossGuard(max_nonfinite_steps)
        self.objects: dict[int, ObjectModel] = {}  # full models (vertices, faces) from the datamodule
        self.metadata: list[dict] | None = None  # per class, from the datamodule or the checkpoint
        self.best: dict[str, float] = {}
        self._stage_state: dict[str, Any] = {}
        #: what evaluation runs the network with: None is ``self.net``; eval.py sets the backend it chose
        #: (a callable ``images (B,3,S,S) → raw head``, :func:`singleshot6d.predict.auto.build_backend`)
        self.runner: Any = None

    # ------------------------------------------------------------------ construction helpers
    def _make_criterion(self, anchors: list[list[float]] | None) -> RegionLoss:
        return RegionLoss(
            num_classes=self.num_classes, num_anchors=self.net.num_anchors, anchors=anchors,
            weights=self.final_weights, **self._loss_kwargs,
        )

    def setup(self, stage: str) -> None:
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if dm is None:
            return
        objects = dict(dm.objects)
        if sorted(objects) != list(range(len(objects))):
            raise ValueError(f"the datamodule's class indices {sorted(objects)} are not 0…{len(objects) - 1}")
        models = [objects[c] for c in range(len(objects))]
        names = [o.name for o in models]
        if names != self.object_names:
            raise ValueError(
                f"the dataset's objects {names} differ from the model's classes {self.object_names} "
                "(set `object=`/`objects=` to the objects the model was trained for)"
            )
        self.objects = {i: o for i, o in enumerate(models)}
        meta = [object_metadata(o) | {"cls": i} for i, o in enumerate(models)]
        if self.metadata is not None:
            for old, new in zip(self.metadata, meta):
                if not np.allclose(old["control_points"], new["control_points"], atol=1e-6):
                    log.warning(
                        "control points of %s differ between the checkpoint and the dataset's mesh; "
                        "using the checkpoint's (those the network was trained on)", old["name"],
                    )
        else:
            self.metadata = meta
        if stage == "fit" and self.auto_anchors and self.anchors is None:
            from singleshot6d.anchors import kmeans_anchors, record_box_sizes

            grid = int(dm.hparams.input_size) // self.net.stride  # anchors in cells of the test-size grid
            sizes = record_box_sizes(dm.records["train"], grid=grid,
                                     points=self._loss_kwargs.get("anchor_box_points", "corners"))
            self.anchors = [[float(w), float(h)] for w, h in kmeans_anchors(sizes, self.net.num_anchors)]
            log.info("k-means anchors (grid cells): %s", self.anchors)
            self.criterion = self._make_criterion(self.anchors)

    @property
    def control_points(self) -> dict[int, np.ndarray]:
        if self.metadata is None:
            raise RuntimeError("PoseModule has no object metadata: attach a datamodule or load a checkpoint")
        return {m["cls"]: np.asarray(m["control_points"], dtype=np.float64) for m in self.metadata}

    # ------------------------------------------------------------------ checkpoint
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # the trained weights are in the state dict: a rebuilt network must not need the darknet file
        hparams = checkpoint.get("hyper_parameters")
        if hparams is not None and hparams.get("net", {}).get("init_weights"):
            hparams["net"] = {**hparams["net"], "init_weights": None}
        checkpoint[CHECKPOINT_KEY] = self.checkpoint_entry()

    def checkpoint_entry(self) -> dict:
        """The ``"singleshot6d"`` entry of this module's checkpoints (:func:`metadata_entry`)."""
        return metadata_entry(
            self.metadata, self.num_classes, self.net.num_anchors, self.criterion.anchors.cpu().tolist(),
            self.net.width, self.hparams["net"], self.hparams.get("decode"), self.best,
            self.loss_guard.state_dict())

    def model_spec(self) -> ModelSpec:
        """The :class:`ModelSpec` a reload of this module's checkpoint gives
        (:func:`singleshot6d.checkpoint.load_checkpoint_model`, less the training input size), without
        reading a file."""
        return entry_spec(self.checkpoint_entry(), self.net)

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        meta = read_entry(checkpoint)
        self.metadata = meta["objects"]
        if meta.get("anchors") is not None:
            self.anchors = meta["anchors"]
            self.criterion = self._make_criterion(self.anchors)
        self.best = dict(meta.get("best", {}))
        self.loss_guard.load_state_dict(meta.get("nonfinite", {}))

    # ------------------------------------------------------------------ training
    def loss_weights(self, epoch: int) -> LossWeights:
        """The two-phase schedule: no confidence loss before epoch ``pretrain_epochs``."""
        return self.final_weights.without_confidence() if epoch < self.pretrain_epochs else self.final_weights

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net(images)

    def on_fit_start(self) -> None:
        if self.hparams.get("channels_last"):
            self.net.to(memory_format=torch.channels_last)

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        weights = self.loss_weights(self.current_epoch)
        images = batch["image"]
        if self.hparams.get("channels_last"):
            images = images.contiguous(memory_format=torch.channels_last)
        self.loss_guard.snapshot(self)  # BatchNorm statistics, put back if this step is not finite
        output = self.net(images)
        with torch.autocast(device_type=output.device.type, enabled=False):  # loss in float32
            losses = self.criterion(output.float(), batch["targets"].float(), batch["image_size"], weights)
        loss = self.loss_guard.filter(losses["loss"], self, outputs=output)
        n = batch["image"].shape[0]
        if torch.isfinite(losses["loss"]):
            self.log("train/loss", losses["loss"], prog_bar=True, on_step=True, on_epoch=True, batch_size=n)
            for part in LOSS_PARTS:
                self.log(f"train/{part}", losses[part], on_step=False, on_epoch=True, batch_size=n)
        for name in ("point", "conf_object", "conf_noobject", "cls"):
            self.log(f"train/w_{name}", float(getattr(weights, name)), on_step=False, on_epoch=True, batch_size=n)
        return loss

    def on_before_optimizer_step(self, optimizer: torch.optim.Optimizer) -> None:
        self.loss_guard.drop_gradients_if_skipped(self)

    def configure_optimizers(self):
        # no weight decay on BatchNorm parameters and biases (as the released code)
        decay = [p for p in self.net.parameters() if p.ndim > 1]
        no_decay = [p for p in self.net.parameters() if p.ndim <= 1]
        if self.optimizer_factory is None:
            raise ValueError("PoseModule needs an optimizer factory to train (config group optim/)")
        optimizer = self.optimizer_factory(params=[{"params": decay}, {"params": no_decay, "weight_decay": 0.0}])
        if self.scheduler_factory is None:
            return optimizer
        scheduler = self.scheduler_factory(optimizer=optimizer)
        return {"optimizer": optimizer,
                "lr_scheduler": {"scheduler": scheduler, "interval": self.hparams.scheduler_interval}}

    # ------------------------------------------------------------------ validation / test
    def on_validation_epoch_start(self) -> None:
        self._start("val")

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        self._evaluate_batch("val", batch)

    def on_validation_epoch_end(self) -> None:
        self._finish("val")

    def on_test_epoch_start(self) -> None:
        self._start("test")

    def test_step(self, batch: dict, batch_idx: int) -> None:
        self._evaluate_batch("test", batch)

    def on_test_epoch_end(self) -> None:
        self._finish("test")

    def predict_poses(self, images: torch.Tensor, image_size, K) -> list[list]:
        """Decoded detections with poses for a batch: per image a list of
        :class:`~singleshot6d.decode.Detection` (points in px of the original image, R, t)."""
        network = self.net if self.runner is None else self.runner
        return self.pipeline(network(images), image_size, self.control_points, K)

    @property
    def pnp_method(self) -> str:
        """The PnP method of the decoding config (:attr:`pipeline`)."""
        return self.pipeline.pnp_method

    def _start(self, stage: str) -> None:
        if not self.objects:
            raise RuntimeError(f"{stage}: PoseModule needs the datamodule's objects (meshes) to evaluate")
        self._stage_state[stage] = {
            "poses": PoseEvaluator(self.objects, **self.evaluator_kwargs),
            "detections": DetectionEvaluator(self.detection_iou, {i: o.name for i, o in self.objects.items()}),
            "overlays": [],
            "table": [],  # test: one row per GT object (image, object, score, 2D error px, ADD(-S) mm)
            "bop": [],
            "seconds": 0.0,
            "images": 0,
            "timed_seconds": 0.0,  # after the first fps_warmup_images (allocator, caches, autotuning)
            "timed_images": 0,
        }

    def _evaluate_batch(self, stage: str, batch: dict) -> None:
        state = self._stage_state[stage]
        images = batch["image"]
        sizes = batch["image_size"].cpu().numpy().astype(np.int64)
        Ks = batch["K"].cpu().numpy().astype(np.float64)
        if images.device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        detections = self.predict_poses(images, batch["image_size"], Ks)
        seconds = time.perf_counter() - start
        record_time(state, len(detections), seconds, self.fps_warmup_images)
        per_image_time = seconds / max(len(detections), 1)
        targets = batch["targets"].cpu().numpy().astype(np.float64)
        R_all = batch.get("R")
        t_all = batch.get("t")
        R_all = None if R_all is None else R_all.cpu().numpy()
        t_all = None if t_all is None else t_all.cpu().numpy()
        metas = batch.get("meta") or [{} for _ in detections]
        for b, dets in enumerate(detections):
            W, H = (int(v) for v in sizes[b])
            gt_cls, gt_points, gt_errors = [], [], []
            meta = metas[b]
            wanted = stage == "test" or len(state["overlays"]) < self._num_overlays(stage)
            key = meta.get("path") or (meta.get("scene_id"), meta.get("im_id"), b)
            for n, row in enumerate(targets[b]):
                if row[LABEL_CLASS] < 0:
                    continue
                cls = int(row[LABEL_CLASS])
                points = label_points(row) * np.array([W, H], dtype=np.float64)
                R_gt, t_gt = self._gt_pose(cls, points, Ks[b], R_all, t_all, b, n)
                det = next((d for d in dets if d.cls == cls), None)
                has = det is not None and det.pnp_ok
                state["poses"].add(cls, Ks[b], R_gt, t_gt, det.R if has else None, det.t if has else None,
                                   image_key=key, image_size=(W, H))
                gt_cls.append(cls)
                gt_points.append(points)
                if wanted:  # per-pose errors for the tile labels and the per-image table
                    gt_errors.append(self._pose_errors(cls, Ks[b], R_gt, t_gt, det if has else None))
                    if stage == "test":
                        state["table"].append([Path(str(meta.get("path") or key)).name, self.objects[cls].name,
                                               *gt_errors[-1]])
            state["detections"].add(
                [d.cls for d in dets], [d.score for d in dets],
                np.array([detection_box(d.points) for d in dets]).reshape(-1, 4),
                gt_cls, np.array([detection_box(p) for p in gt_points]).reshape(-1, 4),
            )
            for d in dets:
                if d.pnp_ok:
                    state["bop"].append(BopResult(
                        int(meta.get("scene_id", 0)), int(meta.get("im_id", b)), int(self.objects[d.cls].obj_id),
                        float(d.score), d.R, d.t, per_image_time))
            if len(state["overlays"]) < self._num_overlays(stage):
                # predictions of the classes in the image, and confident ones of other classes
                shown = [d for d in dets if d.cls in gt_cls or d.score >= float(self.viz_cfg["min_score"])]
                state["overlays"].append(self._overlay(images[b], (W, H), meta, Ks[b], gt_points, gt_errors, shown))

    def _gt_pose(self, cls, points, K, R_all, t_all, b, n) -> tuple[np.ndarray, np.ndarray]:
        if self.gt_pose == "dataset" and R_all is not None and t_all is not None:
            R, t = R_all[b, n].astype(np.float64), t_all[b, n].astype(np.float64)
            if np.isfinite(R).all() and np.isfinite(t).all():
                return R, t
        result = solve_pnp(self.control_points[cls], points, K, method=self.pnp_method)
        if not result.ok:
            raise ValueError(f"PnP of the ground-truth points of class {cls} failed: {result.reason}")
        return result.R, result.t

    def _num_overlays(self, stage: str) -> int:
        every = max(int(self.viz_cfg["every_n_epochs"]), 1)
        if stage == "val" and self.current_epoch % every:
            return 0
        return int(self.viz_cfg["num_images"])

    def _pose_errors(self, cls: int, K, R_gt, t_gt, det) -> tuple:
        """(score, 2D projection error px, ADD(-S) mm) of the estimate of one GT pose; Nones when none."""
        if det is None:
            return (None, None, None)
        obj = self.objects[cls]
        proj = projection_error(obj.vertices, K, R_gt, t_gt, det.R, det.t)
        add_fn = adds_error if obj.symmetric and self.evaluator_kwargs.get("adds_for_symmetric", True) else add_error
        return (round(float(det.score), 3), round(proj, 2), round(1000 * add_fn(obj.vertices, R_gt, t_gt, det.R, det.t), 1))

    def _overlay(self, image: torch.Tensor, size: tuple[int, int], meta: dict, K, gt_points: list,
                 gt_errors: list, dets: list) -> np.ndarray:
        """A tile in the image's own aspect ratio: the original image (its file when readable, else the
        network input stretched back to W×H) at most ``visualization.tile_size`` px wide or high, GT
        cuboids green, predictions blue (each over a dark outline), optional pose axes
        (``visualization.axes``), a legend, and the score and the 2D error of each GT object."""
        W, H = size
        original = _read_rgb(meta.get("path"), (W, H))
        if original is None:
            rgb = (image.detach().float().clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255).round().astype(np.uint8)
            original = cv2.resize(rgb, (W, H), interpolation=cv2.INTER_LINEAR)
        s = min(1.0, float(self.viz_cfg.get("tile_size", 320)) / max(W, H))
        out = cv2.resize(original, (max(round(W * s), 1), max(round(H * s), 1)), interpolation=cv2.INTER_AREA)
        scale = np.array([out.shape[1] / W, out.shape[0] / H])
        K_tile = np.diag([scale[0], scale[1], 1.0]) @ np.asarray(K, np.float64)
        for p in gt_points:
            out = viz.draw_cuboid(out, p * scale, viz.GT_COLOR)
        for d in dets:
            out = viz.draw_cuboid(out, d.points * scale, viz.PRED_COLOR)
            if self.viz_cfg.get("axes") and d.pnp_ok and d.cls in self.objects:
                out = viz.draw_axes(out, K_tile, d.R, d.t, 0.5 * float(self.objects[d.cls].diameter))
        viz.draw_legend(out)
        for k, (score, proj, _) in enumerate(gt_errors[:3]):
            text = "no estimate" if score is None else f"score {score:.2f}  2D err {proj:.1f} px"
            viz.draw_label(out, text, (2, out.shape[0] - 16 * (k + 1)))
        return out

    def _finish(self, stage: str) -> None:
        state = self._stage_state.pop(stage)
        gather_stage_state(state)
        summary = state["poses"].summary()
        flat = state["poses"].flat_summary(summary)
        metrics = {f"{stage}/{k}": v for k, v in flat.items()}
        for key in HEADLINE_METRICS:
            metrics.setdefault(f"{stage}/{key}", float("nan"))
        # what the best checkpoint is chosen by: proj5, its ties broken by the whole 2D accuracy curve
        # (proj_auc ≤ 100 %, so it adds < 0.01 point: less than one image changes proj5 by)
        metrics[f"{stage}/proj5_rank"] = metrics[f"{stage}/proj5"] + metrics.get(f"{stage}/proj_auc", 0.0) / 1e4
        det_summary = state["detections"].summary() if self.num_classes > 1 else None
        if det_summary is not None:
            for k, v in det_summary.items():
                if k.startswith("map") and v is not None:
                    metrics[f"{stage}/{k}"] = float(v)
        if stage == "test" and state["images"]:
            metrics["test/fps"] = stage_fps(state)
        for key in HEADLINE_METRICS if stage == "val" else ():  # the test is one checkpoint: no "best"
            name = f"{stage}/{key}"
            value = metrics[name]
            if not self.trainer.sanity_checking and math.isfinite(value):
                self.best[name] = max(self.best.get(name, -math.inf), value)
            metrics[f"{name}_best"] = self.best.get(name, value)
        # every rank holds all ranks' records (gather_stage_state), so the values are identical on every
        # rank and ModelCheckpoint / EarlyStopping see the same val/proj5 everywhere; the max-"sync" of
        # identical values is exact (a mean need not be) and keeps them equal even if a rank diverged
        self.log_dict(metrics, sync_dist=True, reduce_fx="max")
        if stage == "test":
            self.test_summary = {"metrics": metrics, "poses": summary, "detections": det_summary}
        if not self.trainer.is_global_zero:  # files and pictures once, from rank 0
            return
        out = self._output_dir()
        if state["overlays"] and not self.trainer.sanity_checking:
            grid = viz.overlay_grid(state["overlays"], ncols=int(self.viz_cfg["columns"]))
            name = f"{stage}_epoch{self.current_epoch:03d}" if stage == "val" else stage
            viz.save_png(out / "images" / f"{name}.png", grid)
            self._log_image(f"{stage}/overlays", grid)
        if stage == "test":
            plots = out / "plots"
            fractions = list(self.evaluator_kwargs.get("add_fractions") or [0.1])
            curves = [viz.plot_projection_curves(plots / "test_projection_accuracy.png", summary,
                                                 float(self.evaluator_kwargs.get("proj_threshold_px", 5.0))),
                      viz.plot_add_curves(plots / "test_add_accuracy.png", summary, float(fractions[0]))]
            for png in curves:  # the curves and the per-image table to W&B / TensorBoard as well
                self._log_image(f"test/{png.stem.removeprefix('test_')}",
                                cv2.cvtColor(cv2.imread(str(png)), cv2.COLOR_BGR2RGB))
            self._log_table("test/per_image", ["image", "object", "score", "proj_err_px", "add_err_mm"],
                            state["table"])
            if det_summary is not None and det_summary["classes"]:
                viz.plot_pr_curves(plots / "test_precision_recall.png", det_summary)
            # an empty result is a valid result: the CSV is always written (header only without detections)
            write_bop_csv(out / "bop_results.csv", state["bop"], overwrite=True)
            if not state["bop"]:
                log.warning("test: no pose estimated on %d images; bop_results.csv holds only its header "
                            "and every accuracy is 0 %%", state["images"])
            (out / "test_summary.json").write_text(json.dumps(self.test_summary, indent=1, default=_jsonable))

    def _output_dir(self) -> Path:
        return Path(self.trainer.default_root_dir)

    def _log_table(self, key: str, columns: list[str], rows: list[list]) -> None:
        """A table to the W&B loggers (offline runs included)."""
        from lightning.pytorch.loggers import WandbLogger

        for logger in self.loggers:
            if isinstance(logger, WandbLogger) and rows:
                logger.log_table(key=key, columns=columns, data=rows, step=self.global_step)

    def _log_image(self, key: str, image: np.ndarray) -> None:
        """Send an RGB uint8 image to the loggers that take images (wandb, TensorBoard)."""
        from lightning.pytorch.loggers import TensorBoardLogger, WandbLogger

        for logger in self.loggers:
            if isinstance(logger, WandbLogger):
                logger.log_image(key=key, images=[image], step=self.global_step)
            elif isinstance(logger, TensorBoardLogger):
                logger.experiment.add_image(key, image, self.global_step, dataformats="HWC")


def _read_rgb(path, size: tuple[int, int]) -> np.ndarray | None:
    """The image file at ``path`` as RGB if it reads and has ``size`` (W, H), else None."""
    if not path or not Path(str(path)).is_file():
        return None
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None or (bgr.shape[1], bgr.shape[0]) != tuple(size):
        return None
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def record_time(state: dict[str, Any], images: int, seconds: float, warmup_images: int) -> None:
    """Count a batch of ``images`` that took ``seconds``; the batches that start within the first
    ``warmup_images`` images are not timed for the frame rate (allocator, caches, thread pools)."""
    if state["images"] >= warmup_images:
        state["timed_seconds"] += seconds
        state["timed_images"] += images
    state["seconds"] += seconds
    state["images"] += images


def stage_fps(state: dict[str, Any]) -> float:
    """Images per second after the warm-up (all images when the split is too short to have any)."""
    images, seconds = ((state["timed_images"], state["timed_seconds"]) if state["timed_images"]
                       else (state["images"], state["seconds"]))
    return images / max(seconds, 1e-9)


def gather_stage_state(state: dict[str, Any]) -> None:
    """Under DDP, merge every rank's evaluation records into ``state`` on every rank (in place).

    ``state`` is a validation/test accumulator of :class:`PoseModule` (``poses``: PoseEvaluator,
    ``detections``: DetectionEvaluator, ``bop``: list of BopResult, ``images``, ``seconds``). Each rank
    evaluated a disjoint share of the images (the counts may differ by one), so the records are
    exchanged once per epoch with ``all_gather_object`` (no collective per step) and concatenated in
    rank order; every rank then computes the same summary. Overlays stay per rank (rank 0 draws its
    own). No-op in a single process.
    """
    dist = torch.distributed
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() < 2:
        return
    mine = {"poses": state["poses"].state(), "detections": state["detections"].state(),
            "bop": state["bop"], **{k: state[k] for k in _COUNTERS}}
    ranks: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(ranks, mine)
    state["poses"].merge([rank["poses"] for rank in ranks])
    state["detections"].merge([rank["detections"] for rank in ranks])
    state["bop"] = [b for rank in ranks for b in rank["bop"]]
    for k in _COUNTERS:
        state[k] = sum(rank[k] for rank in ranks)


_COUNTERS = ("images", "seconds", "timed_images", "timed_seconds")


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value)}")
