"""Checkpoints: the one place that writes and reads them.

A :class:`~singleshot6d.training.module.PoseModule` checkpoint is a Lightning ``torch.save`` zip archive whose
``state_dict`` holds the network under ``net.*`` and whose entry ``"singleshot6d"`` (:data:`CHECKPOINT_KEY`)
holds what inference needs without the dataset (:func:`metadata_entry`): the objects (name, class, BOP
id, control points in metres, diameter, symmetry), the class and anchor counts, the anchors (grid
cells), the width, the ``model/`` config and the ``decode/`` config it was validated with.

The one reader is :class:`Checkpoint` (the file read once: its network, its :class:`ModelSpec`, the
data settings of the run that wrote it). :func:`singleshot6d.model.runs.resolve_checkpoint` turns
``ckpt_path=`` into a verified file (:func:`check_checkpoint_file`).
"""
from __future__ import annotations

import copy
import logging
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from singleshot6d.core.camera import Camera, camera_from_dict
from singleshot6d.core.errors import InputError, renamed_key
from singleshot6d.geometry import ObjectModel
from singleshot6d.model import YoloPose
from singleshot6d.model.files import read_torch_file
from singleshot6d.model.pretrained import load_init_weights
from singleshot6d.model.head import BOX_CHANNELS, NUM_KEYPOINTS, channels_per_anchor

log = logging.getLogger(__name__)

CHECKPOINT_KEY = "singleshot6d"
#: Where Lightning stores the datamodule's ``state_dict()`` (under its class name): what the run knew of
#: its data (:attr:`Checkpoint.run`).
DATA_STATE_KEY = "PoseDataModule"
#: Keys of the ``model`` config that are not :class:`YoloPose` arguments.
_NET_EXTRA_KEYS = ("anchors",)
#: YoloPose arguments beyond A, C and width that a checkpoint's model config may set (not in the weights)
ARCHITECTURE_KEYS = ("leaky_slope", "bn_eps", "bn_momentum")
#: State-dict prefix of the network inside a PoseModule checkpoint.
NET_PREFIX = "net."


# ---------------------------------------------------------------------- object metadata
@dataclass
class ObjectInfo:
    """What inference knows of one class without its mesh, and its one stored form (:meth:`to_dict`, in
    checkpoints and beside exported models): index ``cls``, ``name``, BOP ``obj_id`` (0 if none), its 9
    control points (9,3) in metres (the PnP object points), ``diameter`` (m) and ``symmetric``."""

    cls: int
    name: str
    control_points: np.ndarray
    obj_id: int = 0
    diameter: float | None = None
    symmetric: bool = False

    def __post_init__(self) -> None:
        self.control_points = np.asarray(self.control_points, dtype=np.float64).reshape(NUM_KEYPOINTS, 3)

    @classmethod
    def of(cls, obj: ObjectModel, index: int | None = None) -> "ObjectInfo":
        """The info of a full object model (class ``index``, default its own)."""
        return cls(int(obj.cls if index is None else index), obj.name, obj.control_points, int(obj.obj_id),
                   float(obj.diameter), bool(obj.symmetric))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "ObjectInfo":
        """From :meth:`to_dict` (older files lack ``diameter`` and ``symmetric``)."""
        diameter = data.get("diameter")
        return cls(int(data["cls"]), str(data["name"]), data["control_points"], int(data.get("obj_id") or 0),
                   None if diameter is None else float(diameter), bool(data.get("symmetric", False)))

    def to_dict(self) -> dict:
        """Plain, JSON-able values (metres)."""
        return {"name": self.name, "cls": self.cls, "obj_id": self.obj_id, "diameter": self.diameter,
                "symmetric": self.symmetric, "control_points": self.control_points.tolist()}


@dataclass
class ModelSpec:
    """The architecture and object metadata a backend needs besides its weights.

    ``num_classes`` C, ``num_anchors`` A, ``width`` channel multiplier, ``anchors`` A (w, h) pairs in
    grid cells (empty for A = 1), ``objects`` one :class:`ObjectInfo` per class index 0..C-1,
    ``input_size`` and ``test_size`` the square network input sides the model was trained (and
    validated) and tested at, when known: the defaults of :func:`~singleshot6d.model.yolo.resolve_input_size`;
    ``camera`` the camera of the training run's images, when known (predict.py's default).
    """

    num_classes: int
    num_anchors: int
    width: float
    objects: list[ObjectInfo]
    anchors: list[tuple[float, float]] = field(default_factory=list)
    input_size: int | None = None
    test_size: int | None = None
    camera: Camera | None = None

    def __post_init__(self) -> None:
        classes = sorted(o.cls for o in self.objects)
        if classes != list(range(self.num_classes)):
            raise ValueError(f"model has {self.num_classes} classes but object metadata covers classes "
                             f"{classes}; every class 0..{self.num_classes - 1} needs control points")

    @property
    def object_points(self) -> dict[int, np.ndarray]:
        """class → control points (9,3) metres, for :func:`singleshot6d.pose.decode.estimate_poses`."""
        return {o.cls: o.control_points for o in self.objects}

    def object(self, cls: int) -> ObjectInfo:
        return next(o for o in self.objects if o.cls == cls)

    def to_dict(self) -> dict:
        """JSON-ready form (written beside an exported ONNX model as ``<model>.json``)."""
        return {
            "num_classes": self.num_classes, "num_anchors": self.num_anchors, "width": self.width,
            "anchors": [list(map(float, a)) for a in self.anchors], "input_size": self.input_size,
            "test_size": self.test_size,
            "objects": [o.to_dict() for o in self.objects],
            "camera": camera_entry(self.camera),
        }

    @classmethod
    def from_dict(cls, data: dict, source: str = "metadata") -> "ModelSpec":
        try:
            objects = [ObjectInfo.from_dict(o) for o in data["objects"]]
            return cls(int(data["num_classes"]), int(data["num_anchors"]), float(data.get("width", 1.0)),
                       objects, [tuple(map(float, a)) for a in data.get("anchors") or []],
                       _size(data.get("input_size")), _size(data.get("test_size")),
                       stored_camera(data.get("camera"), source))
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{source}: malformed model metadata ({type(err).__name__}: {err})") from err


# ---------------------------------------------------------------------- the network
def build_net(net: Mapping[str, Any], num_classes: int) -> YoloPose:
    """A :class:`YoloPose` from a ``model/`` config (``width``, ``num_anchors`` …), with its
    ``init_weights`` loaded (:func:`~singleshot6d.model.pretrained.load_init_weights`) when given."""
    kwargs = {k: v for k, v in net.items() if k not in _NET_EXTRA_KEYS and k != "init_weights"}
    model = YoloPose(num_classes=num_classes, **kwargs)
    if net.get("init_weights"):
        load_init_weights(model, net["init_weights"])
    return model


def model_from_state_dict(state_dict: Mapping[str, torch.Tensor], num_classes: int | None = None,
                          num_anchors: int | None = None, width: float | None = None,
                          prefix: str = NET_PREFIX, **architecture) -> YoloPose:
    """Build a YoloPose and load ``state_dict`` (keys optionally prefixed with ``prefix``, as in a
    PoseModule checkpoint). Width defaults to what the first conv implies; A and C must be given unless
    the head has one anchor's channels for one class (A = C = 1); ``architecture``: other YoloPose
    arguments (:data:`ARCHITECTURE_KEYS`, e.g. ``leaky_slope``)."""
    state_dict = _strip_prefix(state_dict, prefix)
    try:
        first, head = state_dict["stage1.0.conv.weight"], state_dict["head.weight"]
    except KeyError as err:
        raise ValueError(f"not a YoloPose state_dict: no {err} (keys start {sorted(state_dict)[:3]})") from None
    if width is None:
        width = first.shape[0] / 32
    if num_classes is None and num_anchors is None and head.shape[0] == channels_per_anchor(1):
        num_classes, num_anchors = 1, 1
    if num_classes is None or num_anchors is None:
        raise ValueError(f"the head has {head.shape[0]} channels = A·({BOX_CHANNELS} + C); "
                         "give num_classes and num_anchors")
    model = YoloPose(num_classes=num_classes, num_anchors=num_anchors, width=width, **architecture)
    model.load_state_dict(state_dict, strict=True)
    return model


def _strip_prefix(state_dict: Mapping[str, torch.Tensor], prefix: str) -> Mapping[str, torch.Tensor]:
    if any(k.startswith(prefix) for k in state_dict):
        return {k[len(prefix):]: v for k, v in state_dict.items() if k.startswith(prefix)}
    return state_dict


def _find_key(tree, key):
    """First value of ``key`` in a nested dict/list (e.g. Lightning ``hyper_parameters``), else None."""
    if isinstance(tree, Mapping):
        if key in tree:
            return tree[key]
        children = tree.values()
    elif isinstance(tree, (list, tuple)):
        children = tree
    else:
        return None
    for child in children:
        found = _find_key(child, key)
        if found is not None:
            return found
    return None


# ---------------------------------------------------------------------- writing
def metadata_entry(objects: list[dict] | None, num_classes: int, num_anchors: int, anchors: list | None,
                   width: float, net: Mapping[str, Any], decode: Mapping[str, Any] | None,
                   best: Mapping[str, float], nonfinite: Mapping[str, Any]) -> dict:
    """The ``"singleshot6d"`` entry :class:`PoseModule` writes into every checkpoint.

    ``objects``: :meth:`ObjectInfo.to_dict` dicts in class order; ``anchors``: (A,2) grid cells; ``net``:
    the ``model/`` config (``init_weights`` is dropped: the weights are in the state dict); ``best``
    and ``nonfinite``: the module's running state, restored on resume.
    """
    return {
        "objects": objects,
        "num_classes": int(num_classes),
        "num_anchors": int(num_anchors),
        "anchors": anchors,
        "width": width,
        "net": {**dict(net), "init_weights": None},
        "decode": dict(decode or {}),
        "best": dict(best),
        "nonfinite": dict(nonfinite),
    }


def read_entry(checkpoint: Mapping[str, Any]) -> dict:
    """The ``"singleshot6d"`` entry of a loaded checkpoint dict; ValueError if it has none."""
    meta = checkpoint.get(CHECKPOINT_KEY)
    if meta is None:
        raise ValueError("checkpoint has no singleshot6d metadata (not written by PoseModule)")
    return meta


# ---------------------------------------------------------------------- reading
class Checkpoint:
    """A checkpoint file, read once (:func:`~singleshot6d.model.files.read_torch_file`): the network,
    the object spec and the data settings of the run that wrote it.

    A :class:`~singleshot6d.training.module.PoseModule` checkpoint has all three; a plain YoloPose state
    dict (or another Lightning checkpoint) has the network only (:meth:`network` with A, C, width).
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.contents = read_torch_file(self.path)
        if not isinstance(self.contents, Mapping):
            raise InputError(f"{self.path}: not a checkpoint or state dict")

    @property
    def entry(self) -> dict:
        """The ``"singleshot6d"`` entry (:func:`metadata_entry`): ``objects`` (:meth:`ObjectInfo.to_dict`
        dicts in class order), ``num_classes``, ``num_anchors``, ``anchors`` ((A,2) grid cells or None),
        ``width``, ``net`` (the ``model/`` config), ``decode``, ``best``, ``nonfinite``. ValueError
        naming the file when it has none."""
        meta = self.contents.get(CHECKPOINT_KEY)
        if meta is None or not meta.get("objects"):
            raise InputError(f"{self.path} is not a singleshot6d PoseModule checkpoint with object metadata "
                             f"(no {CHECKPOINT_KEY!r} entry with objects); for darknet files use weights=")
        return meta

    @property
    def data(self) -> dict | None:
        """The PoseDataModule arguments Lightning stored (resolved values, under today's names:
        :func:`migrate_data_hparams`), or None. What ``eval.py`` tests on and int8 calibration reads
        the training images with."""
        hparams = self.contents.get("datamodule_hyper_parameters")
        if not hparams:
            return None
        data = migrate_data_hparams(hparams)
        camera = self.run.get("camera")
        if data.get("camera") is not None and camera:  # the intrinsics themselves: the file may be gone
            K = camera["K"]
            data["camera"] = [K[0][0], K[1][1], K[0][2], K[1][2]]
        return data

    @property
    def run(self) -> dict:
        """What the training run knew of its data (the datamodule's ``state_dict()``): ``camera``
        (:func:`camera_entry` form), ``input_size``, ``test_size`` (px) and ``meshes`` (class → mesh
        file); ``{}`` for checkpoints written before it was stored."""
        return dict(self.contents.get(DATA_STATE_KEY) or {})

    def camera(self) -> Camera | None:
        """The camera of the training run's images (:attr:`run`), or None when not stored."""
        return stored_camera(self.run.get("camera"), str(self.path))

    def network(self, num_classes: int | None = None, num_anchors: int | None = None,
                width: float | None = None) -> YoloPose:
        """The network in eval mode. From a PoseModule checkpoint: rebuilt from its ``model/`` config
        (every :class:`YoloPose` argument, e.g. ``leaky_slope``) and its ``net.*`` weights. From any
        other state dict: A, C and width from the arguments, else its hyper-parameters, else what the
        weights imply (:func:`model_from_state_dict`)."""
        state = self.contents.get("state_dict", self.contents)
        if not isinstance(state, Mapping):
            raise InputError(f"{self.path}: no state_dict in the checkpoint")
        meta = self.contents.get(CHECKPOINT_KEY)
        try:
            if meta and meta.get("objects") and all(v is None for v in (num_classes, num_anchors, width)):
                net_cfg = {k: v for k, v in dict(meta.get("net") or {}).items() if k != "init_weights"}
                net_cfg.setdefault("width", meta.get("width", 1.0))
                net_cfg.setdefault("num_anchors", meta.get("num_anchors", 1))
                net = build_net(net_cfg, int(meta["num_classes"]))
                net.load_state_dict(_strip_prefix(state, NET_PREFIX), strict=True)
                return net.eval()
            stored = [meta or {}, self.contents.get("hyper_parameters", {})]
            num_classes = num_classes if num_classes is not None else _find_key(stored, "num_classes")
            num_anchors = num_anchors if num_anchors is not None else _find_key(stored, "num_anchors")
            width = width if width is not None else _find_key(stored, "width")
            architecture = {k: v for k in ARCHITECTURE_KEYS if (v := _find_key(stored, k)) is not None}
            return model_from_state_dict(state, num_classes, num_anchors, width, **architecture).eval()
        except (ValueError, RuntimeError) as err:
            raise ValueError(f"{self.path}: network weights do not fit the stored architecture: {err}") from err

    def spec(self) -> ModelSpec:
        """The :class:`ModelSpec` of a PoseModule checkpoint: classes, names, BOP ids, control points
        and anchors from its entry; ``input_size`` / ``test_size`` from its data settings; the camera
        of its run (:meth:`camera`)."""
        meta = self.entry
        data = self.data or {}
        return ModelSpec(int(meta["num_classes"]), int(meta.get("num_anchors", 1)), float(meta.get("width", 1.0)),
                         [ObjectInfo.from_dict(o) for o in meta["objects"]],
                         [tuple(a) for a in meta.get("anchors") or []],
                         _size(data.get("input_size")), _size(data.get("test_size")), self.camera())


def camera_entry(camera: Camera | None) -> dict | None:
    """The stored form of a camera: ``K`` (3,3) px, ``source``, ``width``/``height`` when declared."""
    if camera is None:
        return None
    size = {} if camera.image_size is None else {"width": int(camera.image_size[0]), "height": int(camera.image_size[1])}
    return {"K": np.asarray(camera.K, dtype=float).tolist(), "source": camera.source, **size}


def stored_camera(entry: Mapping[str, Any] | None, where: str) -> Camera | None:
    """The :class:`Camera` of :func:`camera_entry` (None for None), its source naming ``where``."""
    if not entry:
        return None
    return camera_from_dict({k: v for k, v in entry.items() if k != "source"},
                            source=f"{where}'s training camera ({entry.get('source', 'stored')})")


def _size(value) -> int | None:
    return int(value) if value else None


def entry_spec(meta: Mapping[str, Any], net: torch.nn.Module) -> ModelSpec:
    """The :class:`ModelSpec` of ``net`` and its ``"singleshot6d"`` entry (:func:`metadata_entry`),
    without sizes (no data settings)."""
    objects = [ObjectInfo.from_dict(o) for o in meta["objects"]]
    return ModelSpec(int(meta["num_classes"]), net.num_anchors, net.width, objects,
                     [tuple(a) for a in meta.get("anchors") or []])


def migrate_data_hparams(hparams: Mapping[str, Any]) -> dict:
    """Datamodule hyper-parameters of a checkpoint written before keys were renamed or grouped (flat
    ``image_size``, ``synthetic_*``, ``hue`` …, ``batch_size`` …) under today's names
    (:data:`singleshot6d.core.errors.RENAMED_KEYS`: ``input_size``, ``synthetic.*``, ``augment.*``,
    ``loader.*``); today's hyper-parameters come back as they are (a copy)."""
    out = copy.deepcopy(dict(hparams))
    renamed = {key: renamed_key(f"data.{key}", value) for key, value in out.items()}
    moved = [(new.split(".")[1:], out.pop(key)) for key, new in renamed.items() if new]
    for (*groups, name), value in moved:
        node = out
        for g in groups:
            node = node.setdefault(g, {})
        node[name] = value
    return out


# ---------------------------------------------------------------------- verifying
def check_checkpoint_file(path: str | Path) -> None:
    """Raise :class:`~singleshot6d.core.errors.InputError` naming ``path`` unless it is a complete
    ``torch.save`` zip archive.

    Reads the archive's directory and the CRC of every entry (no unpickling), so a truncated or
    corrupted file (a copy cut short, a disk full while writing) is named here instead of failing
    inside ``torch.load`` with a bare zip error.
    """
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as error:  # EOFError: cut inside an entry header
        raise InputError(f"checkpoint {path} is truncated or corrupt (not a complete torch.save zip "
                         f"archive: {error}); use another checkpoint, e.g. best_epochNNN.ckpt of the "
                         "same run") from error
    if bad is not None:
        raise InputError(f"checkpoint {path} is corrupt: its entry {bad!r} fails the CRC check; "
                         "use another checkpoint, e.g. best_epochNNN.ckpt of the same run")
