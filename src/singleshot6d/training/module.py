"""The LightningModule: network + region loss (two-phase schedule); validation and test passes are
:class:`~singleshot6d.evaluation.run.EvaluationRun`.

:class:`PoseModule` is built from plain configuration (the Hydra groups ``model/``, ``loss/``,
``decode/``, ``evaluation/``) and two factories (optimizer and scheduler, ``_partial_: true``), so a
checkpoint alone rebuilds it: ``PoseModule.load_from_checkpoint(path)``. The checkpoint also holds the
object metadata the network was trained for (name, class, BOP id, control points, diameter, symmetry,
anchors; key ``"singleshot6d"``, see :mod:`singleshot6d.model.checkpoint`), so inference can decode and run PnP
without the dataset.

Logged metric names (stable): ``train/loss`` and its parts ``train/loss_x`` … , the loss weights in use
``train/w_point`` ``train/w_conf_object`` ``train/w_conf_noobject`` ``train/w_cls``; the validation and
test metrics of :mod:`singleshot6d.evaluation.run`, plus ``val/<metric>_best``.
"""
from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch

from singleshot6d.model.checkpoint import (CHECKPOINT_KEY, ModelSpec, ObjectInfo, build_net, entry_spec, metadata_entry,
                                          read_entry)
from singleshot6d.geometry import ObjectModel
from singleshot6d.training.loss import RegionLoss
from singleshot6d.training.targets import LossWeights
from singleshot6d.evaluation.run import HEADLINE_METRICS, EvaluationRun, EvaluationSettings
from singleshot6d.pose.pipeline import PosePipeline
from singleshot6d.training.loggers import log_image, log_table
from singleshot6d.training.safety import NonFiniteLossGuard

log = logging.getLogger(__name__)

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
        decode: :func:`singleshot6d.pose.decode.decode` keyword arguments plus ``pnp_method``.
        evaluation: :class:`PoseEvaluator` arguments plus ``detection_iou`` and ``gt_pose``
            (``"dataset"``: the batch's R, t where finite, else PnP of the GT points; ``"pnp"``: always PnP).
        visualization: ``num_images`` (overlays per validation, 0 = none), ``columns``, ``every_n_epochs``,
            ``min_score`` (predictions of classes absent from the image are drawn from this score on).
        max_nonfinite_steps: a step whose loss, outputs or BatchNorm statistics are not finite is
            skipped with a warning and leaves no trace (weights, optimizer state and BatchNorm buffers
            as before it); this many in a row stop training with an error
            (:class:`singleshot6d.training.safety.NonFiniteLossGuard`).
        channels_last: train in the channels_last memory format (network and batches): the same
            arithmetic, faster oneDNN convolutions on CPU (docs/training.md, "Training speed").
        backend: factory ``(network, ModelSpec) → images (B,3,S,S) → raw head`` of what the test runs
            (``eval.py backend=…``: :func:`singleshot6d.predict.auto.build_backend` with its arguments
            bound), called once at the test's start; None: the network itself.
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
        backend: Callable[[Any, ModelSpec], Callable[[torch.Tensor], torch.Tensor]] | None = None,
    ) -> None:
        super().__init__()
        # the factories stay out of the checkpoint (plain data only: it loads with weights_only=True);
        # a resumed run gets them from its config again
        self.save_hyperparameters(logger=False, ignore=["optimizer", "scheduler", "backend"])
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
        self.evaluation = EvaluationSettings.from_config(evaluation, visualization)
        self.loss_guard = NonFiniteLossGuard(max_nonfinite_steps)
        self.objects: dict[int, ObjectModel] = {}  # full models (vertices, faces) from the datamodule
        self.metadata: list[dict] | None = None  # per class, from the datamodule or the checkpoint
        self.best: dict[str, float] = {}
        self._runs: dict[str, EvaluationRun] = {}
        self.backend = backend
        #: what the test runs the network with, made by ``backend`` at the test's start (None: ``self.net``)
        self.runner: Callable[[torch.Tensor], torch.Tensor] | None = None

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
        meta = [ObjectInfo.of(o, i).to_dict() for i, o in enumerate(models)]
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
            from singleshot6d.data.records import record_box_sizes
            from singleshot6d.model.anchors import kmeans_anchors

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
        (:meth:`singleshot6d.model.checkpoint.Checkpoint.spec`, less the data's input sizes), without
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
        :class:`~singleshot6d.pose.decode.Detection` (points in px of the original image, R, t)."""
        network = self.net if self.runner is None else self.runner
        return self.pipeline(network(images), image_size, self.control_points, K)

    @property
    def pnp_method(self) -> str:
        """The PnP method of the decoding config (:attr:`pipeline`)."""
        return self.pipeline.pnp_method

    def _start(self, stage: str) -> None:
        if stage == "test" and self.backend is not None and self.runner is None:
            self.runner = self.backend(self.net, self.model_spec())
        self._runs[stage] = EvaluationRun(stage, self.objects, self.control_points, self.pnp_method,
                                          self.evaluation, self.evaluation.num_overlays(stage, self.current_epoch))

    def _evaluate_batch(self, stage: str, batch: dict) -> None:
        images = batch["image"]
        if images.device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        detections = self.predict_poses(images, batch["image_size"], batch["K"].cpu().numpy().astype(np.float64))
        self._runs[stage].add_batch(batch, detections, time.perf_counter() - start)

    def _finish(self, stage: str) -> None:
        run = self._runs.pop(stage)
        run.gather()
        summary = run.summary(self.num_classes)
        metrics = summary["metrics"]
        for key in HEADLINE_METRICS if stage == "val" else ():  # the test is one checkpoint: no "best"
            name = f"{stage}/{key}"
            value = metrics[name]
            if not self.trainer.sanity_checking and math.isfinite(value):
                self.best[name] = max(self.best.get(name, -math.inf), value)
            metrics[f"{name}_best"] = self.best.get(name, value)
        # every rank holds all ranks' records (EvaluationRun.gather), so the values are identical on every
        # rank and ModelCheckpoint / EarlyStopping see the same val/proj5 everywhere; the max-"sync" of
        # identical values is exact (a mean need not be) and keeps them equal even if a rank diverged
        self.log_dict(metrics, sync_dist=True, reduce_fx="max")
        if stage == "test":
            self.test_summary = summary
        if not self.trainer.is_global_zero:  # files and pictures once, from rank 0
            return
        out = Path(self.trainer.default_root_dir)
        if not self.trainer.sanity_checking:
            grid = run.write_overlays(out, f"{stage}_epoch{self.current_epoch:03d}" if stage == "val" else stage)
            if grid is not None:
                log_image(self.loggers, f"{stage}/overlays", grid, self.global_step)
        if stage == "val" and not self.trainer.sanity_checking:  # the curves of every validation
            for key, picture in run.write_curves(out, summary, f"val_epoch{self.current_epoch:03d}").items():
                log_image(self.loggers, key, picture, self.global_step)
        if stage == "test":
            for key, picture in run.write_test_files(out, summary).items():  # to W&B / TensorBoard as well
                log_image(self.loggers, key, picture, self.global_step)
            log_table(self.loggers, "test/per_image", *run.table_rows(), self.global_step)
