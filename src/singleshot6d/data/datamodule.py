"""``PoseDataModule``: readers → augmentation → multi-scale batches (:mod:`singleshot6d.data.batch`) in
the layout of docs/ARCHITECTURE.md."""
from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader

from singleshot6d.geometry import LINEMOD_K, ObjectModel, project
from singleshot6d.data.augment import Augmentation
from singleshot6d.data.batch import MultiScaleBatchSampler, RecordDataset, collate, replicas, seed_worker
from singleshot6d.core.camera import Camera, camera_from_config
from singleshot6d.core.errors import ConfigError
from singleshot6d.data.bop import bop_object_models, read_models_info
from singleshot6d.data.check.training import VALIDATE_MODES, SplitRecords, check_records, enforce
from singleshot6d.data.linemod import LINEMOD_BOP_IDS, LINEMOD_OBJECTS, linemod_object, read_occlusion
from singleshot6d.data.records import open_dataset, record_box_sizes
from singleshot6d.data.sample import FrameRecord
from singleshot6d.data.mesh_views import ensure_mesh_views, views_for_mix
from singleshot6d.data.settings import AugmentSettings, LoaderSettings, MeshViewSettings, SyntheticSettings, group
from singleshot6d.data.synthesize import ensure_synthetic
from singleshot6d.model.yolo import resolve_input_size

LAYOUTS = ("synthetic", "linemod", "occlusion", "bop")
#: Input sizes of multi-scale training (paper): 320, 352, …, 608.
DEFAULT_TRAIN_SIZES = tuple(range(320, 609, 32))

log = logging.getLogger(__name__)


#: The splits each Lightning stage uses; ``fit`` (train.py tests after training) and None: all three.
STAGE_SPLITS = {"fit": ("train", "val", "test"), "validate": ("val",), "test": ("test",), "predict": ("test",)}


class PoseDataModule(L.LightningDataModule):
    """Data of one run: a dataset in one of :data:`LAYOUTS`, its objects, augmentation and loaders.

    Args:
        root: dataset folder. ``synthetic``: where the generated data is cached (made on first use);
            ``linemod`` / ``occlusion``: the LINEMOD folder (one sub-folder per object);
            ``bop``: the BOP dataset folder (models/, train/, test/ …).
        layout: ``synthetic`` | ``linemod`` | ``occlusion`` | ``bop``. ``occlusion`` = LINEMOD
            training lists of every object (+ pasting) and the Occlusion split for val/test.
        objects: object names (synthetic: built-in names or keys of ``synthetic.meshes``; linemod:
            folder names; bop: LINEMOD names, ``obj_000005`` style names, or None with ``obj_ids``
            or for every object of ``models_info.json``). Default ``["duck"]`` for synthetic.
        class_indices: class index of each object; default 0 for one object, the LINEMOD order
            (ape 0 … phone 12) when all names are LINEMOD objects, else 0, 1, ….
        obj_ids: BOP obj_id of each object (every layout: the ``obj_id`` of the samples and of the BOP
            CSV, and the LINEMOD layout's ``scene_id``; default from the names, a synthetic dataset's
            manifest, else 0).
        num_classes: classes of the model (default max class index + 1).
        train_split, val_split, test_split: list-file stems (linemod: ``train``, ``test``,
            ``test_occlusion``), BOP split folders (``train``, ``test``, ``train_pbr``);
            None: the layout's default.
        train_scenes, val_scenes, test_scenes: BOP scene ids (None: all).
        val_max_images: validate on this many images, evenly spaced over the split (None: all);
            the number kept and left out is logged.
        allow_missing_masks: linemod and BOP layouts: objects without a mask file are an error
            (False) or used without mask, their number logged (True); see
            :func:`~singleshot6d.data.linemod.read_linemod`, :func:`~singleshot6d.data.bop.read_bop`.
        bop_targets: BOP targets file under ``root`` (e.g. ``test_targets_bop19.json``) selecting
            the val/test images (None: every image of the split).
        occlusion_folder: the LINEMOD object folder holding the Occlusion split.
        diameters: {name: metres} overriding the mesh diameters; symmetric: names evaluated with ADD-S
            (default: eggbox, glue for LINEMOD layouts, models_info symmetries for BOP).
        synthetic: :class:`~singleshot6d.data.settings.SyntheticSettings` (a mapping of its fields):
            what is rendered into ``root`` (the cache is reused only with identical settings; otherwise
            an error asks for another root).
        augment: :class:`~singleshot6d.data.settings.AugmentSettings`: the training augmentation.
        loader: :class:`~singleshot6d.data.settings.LoaderSettings`: batch size, workers, pinned memory.
        mesh_views: :class:`~singleshot6d.data.settings.MeshViewSettings`: training views rendered from
            the dataset's own meshes (linemod and bop layouts), ``mix`` their share of the training set.
        input_size: the network's (square) val/test input side; train_sizes: multi-scale set;
            size_period: batches per size; multiscale False trains at ``input_size``.
        test_size: val/test input side when given (overrides ``input_size`` for val/test only, e.g.
            ``data.test_size=544`` to evaluate a model trained at 416 at another resolution).
        max_objects: N, objects per image after padding. seed: order, sizes and augmentation seed.
        camera: the intrinsics of every image: ``"fx,fy,cx,cy"``, a list of those 4 numbers, or a
            camera JSON file (``{fx, fy, cx, cy}``, ``{K}`` or BOP ``{cam_K}``, optionally ``width`` and
            ``height``), as ``predict.py camera=`` and the checker's ``--camera`` take
            (:func:`singleshot6d.core.camera.camera_from_config`). None: a synthetic dataset's manifest
            camera, LINEMOD's camera for the LINEMOD layouts, each image's ``cam_K`` for BOP.
        validate: ``strict`` (default): check the records of every split with the data checker's
            rules at setup (:mod:`singleshot6d.data.check.training`) and raise
            :class:`~singleshot6d.data.check.training.DataCheckError` on an error; ``warn``: log the
            findings and go on; ``off``: no check.
    """

    def __init__(
        self,
        root: str = "data/synthetic",
        layout: str = "synthetic",
        objects: list[str] | None = None,
        class_indices: list[int] | None = None,
        obj_ids: list[int] | None = None,
        num_classes: int | None = None,
        train_split: str | None = None,
        val_split: str | None = None,
        test_split: str | None = None,
        train_scenes: list[int] | None = None,
        val_scenes: list[int] | None = None,
        test_scenes: list[int] | None = None,
        val_max_images: int | None = None,
        allow_missing_masks: bool = False,
        bop_targets: str | None = None,
        occlusion_folder: str = "benchvise",
        diameters: dict[str, float] | None = None,
        symmetric: list[str] | None = None,
        synthetic: SyntheticSettings | dict | None = None,
        augment: AugmentSettings | dict | None = None,
        loader: LoaderSettings | dict | None = None,
        mesh_views: MeshViewSettings | dict | None = None,
        input_size: int = 416,
        test_size: int | None = None,
        train_sizes: Sequence[int] = DEFAULT_TRAIN_SIZES,
        size_period: int = 10,
        multiscale: bool = True,
        max_objects: int = 50,
        seed: int = 0,
        camera: str | list | dict | None = None,
        validate: str = "strict",
    ):
        super().__init__()
        if layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
        if test_size is not None and test_size % 32:
            low = test_size // 32 * 32
            raise ValueError(f"test_size must be a multiple of 32 (the network's stride), got {test_size}; "
                             f"nearest: {low} or {low + 32}")
        if validate not in VALIDATE_MODES:
            raise ValueError(f"data.validate must be one of {'|'.join(VALIDATE_MODES)}, got {validate!r}")
        self.synthetic = group(SyntheticSettings, synthetic, "data.synthetic")
        self.augment = group(AugmentSettings, augment, "data.augment")
        self.loader = group(LoaderSettings, loader, "data.loader")
        self.mesh_views = group(MeshViewSettings, mesh_views, "data.mesh_views")
        if self.mesh_views.mix > 0 and layout not in ("linemod", "bop"):
            raise ConfigError(f"data.mesh_views.mix={self.mesh_views.mix}: views rendered from the dataset's meshes "
                              f"are for the linemod and bop layouts; data={layout} gets no views")
        self.save_hyperparameters(logger=False)
        self.root = Path(root)
        self.layout = layout
        self.hp = self.hparams
        self._objects: dict[int, ObjectModel] | None = None
        self.records: dict[str, list[FrameRecord]] = {}
        self._sources: dict[str, list[tuple[str, int]]] = {}
        self.camera: Camera | None = camera_from_config(camera, what="data.camera") if camera is not None else None
        self._manifest: dict | None = None

    # ------------------------------------------------------------------ data preparation
    def _ensure_synthetic(self) -> None:
        self._manifest = ensure_synthetic(self.root, **self.synthetic.ensure_arguments(self.hp.objects or ["duck"]))

    def prepare_data(self) -> None:
        """Synthetic layout: generate the dataset once (cached by settings)."""
        if self.layout == "synthetic":
            self._ensure_synthetic()

    def setup(self, stage: str | None = None) -> None:
        """Read the records of every split (cheap: labels only) and build the object models. The
        splits ``stage`` does not use (:data:`STAGE_SPLITS`) may be empty, and the training views
        rendered from the meshes (``mesh_views``) are made for training (``fit``, None) only."""
        if self._objects is not None:
            return
        if self.layout == "synthetic" and self._manifest is None:
            self._ensure_synthetic()
        self._objects, self._stored_cls = self._build_objects()
        for name in ("train", "val", "test"):
            if (name == "test" and self._split_name("test") == self._split_name("val")
                    and self.hp.test_scenes == self.hp.val_scenes):
                self.records[name], self._sources[name] = self.records["val"], self._sources["val"]
                continue  # the same records: read, checked and solved once
            self.records[name] = self._read_split(name)
        used = STAGE_SPLITS.get(stage, ("train", "val", "test"))
        if self.hp.validate != "off":
            self._check(used)
        if self.mesh_views.mix > 0 and "train" in used:  # after the check: the views' labels are exact by construction
            self._add_mesh_views()
        limit = self.hp.val_max_images
        total = len(self.records["val"])
        if limit is not None and limit < total:  # evenly spaced: every object keeps a share
            keep = np.unique(np.linspace(0, total - 1, int(limit)).round().astype(int))
            self.records["val"] = [self.records["val"][i] for i in keep]
            log.info("validation split %r: %d of %d images kept (val_max_images=%d, evenly spaced), "
                     "%d left out; the test split is used whole", self._split_name("val"), len(keep), total,
                     int(limit), total - len(keep))

    def _mesh_files(self) -> dict[int, str]:
        """class → the mesh file of that object in the dataset (.ply; BOP: millimetres)."""
        bop = self.layout == "bop"
        root = self.root if bop else self._linemod_root()
        return {c: str(root / "models" / f"obj_{m.obj_id:06d}.ply") if bop else str(root / m.name / f"{m.name}.ply")
                for c, m in self._objects.items()}

    def state_dict(self) -> dict[str, Any]:
        """What the run knew of its data, stored by Lightning in every checkpoint (read by
        :attr:`singleshot6d.model.checkpoint.Checkpoint.run`): ``camera`` (``K`` (3,3) px, ``width``,
        ``height``, ``source``; None for BOP's per-image cameras), ``input_size`` and ``test_size``
        (px), ``meshes`` (class → mesh file)."""
        K = self.camera.K if self.camera is not None else np.array(self._manifest["K"]) if self._manifest else None
        size = self.camera.image_size if self.camera is not None else None
        source = (self.camera.source if self.camera is not None else "the synthetic dataset's manifest.json"
                  if self._manifest else "LINEMOD's camera")
        if K is None and self.layout != "bop":
            K, source = LINEMOD_K, "LINEMOD's camera"
        camera = None if K is None else {"K": np.asarray(K, dtype=float).tolist(), "source": source,
                                         **({} if size is None else {"width": int(size[0]), "height": int(size[1])})}
        return {"camera": camera, "input_size": self.hp.input_size, "test_size": self.hp.test_size,
                "meshes": self._mesh_files() if self._objects else {}}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Nothing to restore: the data settings come from the config."""

    def _check(self, used: tuple[str, ...]) -> None:
        """The data checker's rules on the records (``validate``); logs the summary. ``used``: the
        splits that must not be empty."""
        bop = self.layout == "bop"
        root = self.root if bop else self._linemod_root()
        meshes = self._mesh_files()
        splits = [SplitRecords(w, self._split_name(w), self.records[w], self._sources[w], required=w in used)
                  for w in ("train", "val", "test")]
        note = (self.camera.source if self.camera is not None else "each image's cam_K" if bop
                else "the synthetic dataset's manifest.json" if self._manifest
                else "LINEMOD's camera, the default (give the camera of these images with data.camera=…)")
        report = check_records(splits, self._objects, meshes, "millimetres" if bop else "metres", str(root),
                               self.layout, self.camera, note)
        hint = ""
        if self.camera is not None and not bop:
            given = self.hp.camera
            K = self.camera.K
            hint = (f"--camera {given}" if isinstance(given, str) and Path(given).is_file()
                    else f"--camera {K[0, 0]:.6g},{K[1, 1]:.6g},{K[0, 2]:.6g},{K[1, 2]:.6g}")
        enforce(report, self.hp.validate, hint)

    def _add_mesh_views(self) -> None:
        """Render (once, cached) and append to the training records views of each object from its mesh:
        ``mesh_views.mix`` of the training set, poses like the object's labels, the photos' camera."""
        settings = self.mesh_views
        bop = self.layout == "bop"
        for cls, m in self._objects.items():
            real = [r for r in self.records["train"] if any(o.cls == cls for o in r.objects)]
            if not real:
                continue
            mesh = self.root / "models" / f"obj_{m.obj_id:06d}.ply" if bop else self.root / m.name / f"{m.name}.ply"
            count = views_for_mix(len(real), settings.mix)
            key = hashlib.sha256(f"{self.root.resolve()}|{m.name}|{count}|{settings.seed}".encode()).hexdigest()[:10]
            views = ensure_mesh_views(
                Path(settings.cache_dir) / f"{m.name}_{count}views_{key}", m.name, mesh, real, count,
                mesh_scale=0.001 if bop else 1.0, seed=settings.seed, backgrounds=settings.backgrounds,
                obj_id=m.obj_id if bop else None)
            rendered = views.records(model=m)
            self.records["train"] = self.records["train"] + rendered
            self._sources["train"].append((str(views.linemod_root / m.name / "train.txt"), len(rendered)))
            log.info("training set of %s: %d photos + %d views rendered from its mesh (data.mesh_views.mix=%g)",
                     m.name, len(real), len(rendered), settings.mix)

    def _names(self) -> list[str]:
        hp = self.hp
        if self.layout == "synthetic":
            return [o["name"] for o in self._manifest["objects"]]
        if hp.objects:
            return list(hp.objects)
        if self.layout == "bop":
            ids = hp.obj_ids or sorted(read_models_info(self.root))
            return [f"obj_{i:06d}" for i in ids]
        raise ValueError(f"layout {self.layout!r} needs `objects` (folder names under {self.root})")

    def _class_indices(self, names: list[str]) -> list[int]:
        hp = self.hp
        if hp.class_indices is not None:
            if len(hp.class_indices) != len(names):
                raise ValueError(f"class_indices {list(hp.class_indices)} do not match objects {names}")
            return [int(c) for c in hp.class_indices]
        if len(names) == 1:
            return [0]
        if self.layout != "synthetic" and all(n in LINEMOD_OBJECTS for n in names):
            return [LINEMOD_OBJECTS.index(n) for n in names]
        return list(range(len(names)))

    def _build_objects(self) -> tuple[dict[int, ObjectModel], dict[int, int]]:
        """(cls → ObjectModel, class field of the Occlusion label files → cls)."""
        hp = self.hp
        names = self._names()
        classes = self._class_indices(names)
        diameters = dict(hp.diameters or {})
        symmetric = None if hp.symmetric is None else set(hp.symmetric)
        models, stored = {}, {}
        if self.layout == "bop":
            ids = list(hp.obj_ids) if hp.obj_ids else [_bop_id(n) for n in names]
            bop = bop_object_models(self.root, dict(zip(ids, classes)), names=dict(zip(ids, names)))
            for m in bop.values():
                if m.name in diameters:
                    m.diameter = float(diameters[m.name])
                if symmetric is not None:
                    m.symmetric = m.name in symmetric
            return bop, {}
        root = self._linemod_root()
        manifest = {o["name"]: o for o in (self._manifest or {}).get("objects", [])}
        ids = list(hp.obj_ids) if hp.obj_ids else [None] * len(names)
        if len(ids) != len(names):
            raise ValueError(f"obj_ids {ids} do not match objects {names}")
        for name, cls, obj_id in zip(names, classes, ids):
            entry = manifest.get(name)
            if obj_id is None and entry:
                obj_id = entry["obj_id"]
            m = linemod_object(root, name, cls, diameters.get(name),
                               None if symmetric is None else name in symmetric, obj_id)
            models[cls] = m
            stored[entry["cls"] if entry else (LINEMOD_OBJECTS.index(name) if name in LINEMOD_OBJECTS else cls)] = cls
        return models, stored

    def _linemod_root(self) -> Path:
        return self.root / "linemod" if self.layout == "synthetic" else self.root

    def _split_name(self, which: str) -> str:
        given = self.hp[f"{which}_split"]
        if given is not None:
            return given
        if which == "train":
            return "train"
        return "test_occlusion" if self.layout == "occlusion" else "test"

    def _read_split(self, which: str) -> list[FrameRecord]:
        split = self._split_name(which)
        allow = self.hp.allow_missing_masks
        if self.layout == "bop":
            records, self._sources[which] = open_dataset(
                self.root, "bop", split, models=self._objects, scenes=self.hp[f"{which}_scenes"],
                targets=self.hp.bop_targets if which != "train" else None, allow_missing_masks=allow)
            if self.camera is not None:  # data.camera replaces every image's cam_K; the points follow the poses
                for r in records:
                    r.K = self.camera.K.copy()
                    for o in r.objects:
                        o.points = project(self._objects[o.cls].control_points, r.K, o.R, o.t)
            return records
        root = self._linemod_root()
        K = self.camera.K if self.camera is not None else np.array(self._manifest["K"]) if self._manifest else None
        if split.endswith("occlusion"):
            folder = (self._manifest or {}).get("occlusion_folder") or self.hp.occlusion_folder
            models = {s: self._objects[c] for s, c in self._stored_cls.items()}
            # a synthetic set's multi-object frames are BOP scene 0 of its BOP copy; real ones lmo's (2)
            scene = 0 if self._manifest else None
            records = read_occlusion(root, models, folder=folder, split=split, scene_id=scene,
                                     **({} if K is None else {"K": K}))
            self._sources[which] = [(str(root / folder / f"{split}.txt"), len(records))]
            return records
        records, self._sources[which] = open_dataset(root, "linemod", split, models=self._objects, K=K,
                                                     allow_missing_masks=allow)
        return records

    # ------------------------------------------------------------------ public properties
    @property
    def objects(self) -> dict[int, ObjectModel]:
        """cls → ObjectModel (control points, mesh, diameter, symmetry); available after ``setup``."""
        if self._objects is None:
            raise RuntimeError("PoseDataModule.objects is available after setup()")
        return self._objects

    @property
    def num_classes(self) -> int:
        return int(self.hp.num_classes) if self.hp.num_classes else max(self.objects) + 1

    def box_sizes(self, split: str = "train") -> np.ndarray:
        """(M,2) widths and heights of the 8 projected corners' boxes, normalised (for k-means anchors)."""
        return record_box_sizes(self.records[split], grid=1, points="corners")

    # ------------------------------------------------------------------ loaders
    def augmentation(self) -> Augmentation | None:
        return self.augment.build(self.hp.seed)

    def _replicas(self) -> tuple[int, int]:
        """(world size, global rank) of the attached trainer, else of ``torch.distributed``, else (1, 0)."""
        trainer = self.trainer
        if trainer is None:
            return replicas()
        return replicas(int(trainer.world_size), int(trainer.global_rank))

    def _loader(self, which: str) -> DataLoader:
        """Every split's loader shards by rank itself (:class:`MultiScaleBatchSampler`), so under DDP
        the trainer must run with ``use_distributed_sampler=False``: training ranks get equal batch
        counts, val/test ranks each image exactly once over all ranks."""
        hp = self.hp
        records = self.records[which]
        train = which == "train"
        size = hp.input_size if train else resolve_input_size(None, hp.test_size, hp.input_size)
        sizes = list(hp.train_sizes) if train and hp.multiscale else [size]
        dataset = RecordDataset(records, size, hp.max_objects,
                                self.augmentation() if train else None,
                                donors=records if train and self.augment.augmentation.paste_max > 0 else None)
        num_replicas, rank = self._replicas()
        per_rank = len(records) // num_replicas
        batch_size, workers = self.loader.batch_size, self.loader.num_workers
        sampler = MultiScaleBatchSampler(len(records), batch_size, sizes, hp.size_period,
                                         shuffle=train, drop_last=train and per_rank > batch_size,
                                         seed=hp.seed, num_replicas=num_replicas, rank=rank, pad=train)
        if workers > 0:
            cv2.setNumThreads(1)  # inherited by the forked workers: one core each, no pool to deadlock
        return DataLoader(dataset, batch_sampler=sampler, collate_fn=collate, num_workers=workers,
                          pin_memory=bool(self.loader.pin_memory) and torch.cuda.is_available(),
                          worker_init_fn=seed_worker, persistent_workers=workers > 0)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train")

    def val_dataloader(self) -> DataLoader:
        return self._loader("val")

    def test_dataloader(self) -> DataLoader:
        return self._loader("test")


def _bop_id(name: str) -> int:
    if name in LINEMOD_BOP_IDS:
        return LINEMOD_BOP_IDS[name]
    if name.startswith("obj_") and name[4:].isdigit():
        return int(name[4:])
    raise ValueError(f"cannot tell the BOP obj_id of object {name!r}: give obj_ids, or name it obj_000005 style")
