"""Inference on unlabelled images, videos and webcams: input sources, camera files, preprocessing,
the :class:`Predictor` (backend → decode → PnP) and the output writers used by ``predict.py``.

Units: pixels for image points, metres for translations inside the code (the BOP CSV writes mm).
Images are numpy ``uint8`` ``(H, W, 3)`` **RGB** everywhere in this module.
"""
from __future__ import annotations

import json
import logging
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Sequence

import cv2
import numpy as np
import torch
from omegaconf import OmegaConf
from tqdm import tqdm

from . import viz
from .data.augment import resize_sample
from .data.bop import bop_object_models
from .data.datamodule import to_item
from .data.linemod import LINEMOD_BOP_IDS, linemod_object
from .data.meshes import available_objects, get_mesh
from .data.sample import Sample
from .decode import Detection, decode, estimate_poses
from .export import OnnxPredictor, export_onnx
from .geometry import DEFAULT_PNP_METHOD, LINEMOD_IMAGE_SIZE, LINEMOD_K, camera_matrix, control_points
from .metrics import BopResult, write_bop_csv
from .model import load_darknet_weights
from .model.fast import FastPredictor
from .module import CHECKPOINT_KEY, build_net
from .train import resolve_checkpoint

log = logging.getLogger(__name__)

#: File endings read as still images (lower case).
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm", ".pnm")
#: File endings read as videos (lower case).
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv", ".flv")
WEBCAM_PREFIX = "webcam:"


class UnreadableImageError(ValueError):
    """An input image that OpenCV cannot decode; the message names the file."""


class CameraFileError(ValueError):
    """A camera intrinsics file that is missing, malformed or physically impossible."""


# --------------------------------------------------------------------------------------------------
# Camera
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics ``K`` (3,3) in pixels, plus the image size ``(width, height)`` they belong
    to when known (``None``: any size is accepted)."""

    K: np.ndarray
    image_size: tuple[int, int] | None = None
    source: str = "default"

    def check_image(self, image_size: tuple[int, int], name: str) -> None:
        """Raise ValueError when an image of ``image_size`` (W, H) contradicts the declared size."""
        if self.image_size is not None and tuple(image_size) != tuple(self.image_size):
            raise ValueError(
                f"{name}: image is {image_size[0]}×{image_size[1]} px but the camera ({self.source}) "
                f"is declared for {self.image_size[0]}×{self.image_size[1]} px; give the camera of "
                f"these images with camera=path.json"
            )


def load_camera(path: str | Path) -> Camera:
    """Read a camera JSON file and validate it.

    Accepted content (a JSON object):
      * ``{"fx": …, "fy": …, "cx": …, "cy": …}`` (pixels), or
      * ``{"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]}`` (also a flat list of 9, row-major, also under
        the BOP name ``"cam_K"``),
      * optionally ``"width"`` and ``"height"`` (pixels): every input image must then have that size.

    Raises:
        CameraFileError: naming the file and what is wrong (missing file, bad JSON, missing keys,
            non-finite or non-positive focal lengths, a last row other than ``[0, 0, 1]``, …).
    """
    path = Path(path)
    if not path.is_file():
        raise CameraFileError(f"camera file not found: {path}")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CameraFileError(f"camera file {path} is not valid JSON: {err}") from err
    try:
        return camera_from_dict(data, source=str(path))
    except CameraFileError as err:
        raise CameraFileError(f"camera file {path}: {err}") from None


def camera_from_dict(data: object, source: str = "config") -> Camera:
    """Build and validate a :class:`Camera` from the mapping described in :func:`load_camera`."""
    if not isinstance(data, dict):
        raise CameraFileError(f"expected a JSON object with fx, fy, cx, cy or K, got {type(data).__name__}")
    matrix_key = next((k for k in ("K", "cam_K") if k in data), None)
    focal_keys = ("fx", "fy", "cx", "cy")
    if matrix_key is not None:
        try:
            K = np.asarray(data[matrix_key], dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise CameraFileError(f"'{matrix_key}' must be a 3×3 matrix of numbers: {err}") from None
        if K.size != 9 or K.ndim not in (1, 2) or (K.ndim == 2 and K.shape != (3, 3)):
            raise CameraFileError(f"'{matrix_key}' must be 3×3 or a flat list of 9 numbers, got shape {K.shape}")
        K = K.reshape(3, 3)
    elif all(k in data for k in focal_keys):
        try:
            values = [float(data[k]) for k in focal_keys]
        except (TypeError, ValueError) as err:
            raise CameraFileError(f"fx, fy, cx, cy must be numbers: {err}") from None
        K = camera_matrix(*values)
    else:
        missing = [k for k in focal_keys if k not in data]
        raise CameraFileError(f"needs either 'K' (3×3) or all of fx, fy, cx, cy (missing {', '.join(missing)})")
    if not np.isfinite(K).all():
        raise CameraFileError(f"intrinsics contain non-finite values: {K.tolist()}")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CameraFileError(f"focal lengths must be positive pixels, got fx={K[0, 0]}, fy={K[1, 1]}")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0:
        raise CameraFileError(f"K must be upper triangular with last row [0, 0, 1], got {K.tolist()}")
    size = None
    if "width" in data or "height" in data:
        try:
            size = (int(data["width"]), int(data["height"]))
        except (KeyError, TypeError, ValueError):
            raise CameraFileError("'width' and 'height' must both be given, as integers (pixels)") from None
        if min(size) <= 0:
            raise CameraFileError(f"width and height must be positive, got {size}")
    return Camera(K=K, image_size=size, source=source)


def default_camera() -> Camera:
    """The LINEMOD camera (DESIGN §3.1); see :func:`camera_size_warning` for other image sizes."""
    return Camera(K=LINEMOD_K.copy(), image_size=None, source="LINEMOD_K (default)")


def camera_size_warning(camera: Camera, image_size: tuple[int, int]) -> str | None:
    """A warning when the default LINEMOD camera meets images that are not 640×480 (its intrinsics
    then give wrong poses), else None."""
    if camera.source.startswith("LINEMOD_K") and tuple(image_size) != tuple(LINEMOD_IMAGE_SIZE):
        return (f"images are {image_size[0]}×{image_size[1]} px but the camera is the default LINEMOD_K "
                f"(640×480): poses will be wrong unless these are LINEMOD intrinsics; give camera=path.json")
    return None


def camera_from_config(camera: str | dict | None) -> Camera:
    """``camera=`` config value → :class:`Camera`: ``None`` → LINEMOD_K, a path → :func:`load_camera`,
    a mapping → :func:`camera_from_dict`."""
    if camera is None or camera == "":
        return default_camera()
    if isinstance(camera, (str, Path)):
        return load_camera(camera)
    try:
        return camera_from_dict(dict(camera), source="config")
    except CameraFileError as err:
        raise CameraFileError(f"camera= in the config: {err}") from None


# --------------------------------------------------------------------------------------------------
# Input sources
# --------------------------------------------------------------------------------------------------

@dataclass
class Frame:
    """One input image: ``image`` uint8 (H,W,3) RGB, ``name`` a file-system-safe stem unique within the
    run, ``index`` its position in the source (0-based), ``path`` the file (or ``video#frame``)."""

    image: np.ndarray
    name: str
    index: int
    path: str

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return int(self.image.shape[1]), int(self.image.shape[0])


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file as uint8 (H,W,3) RGB; grey and alpha images are converted.

    Raises:
        UnreadableImageError: when the file is missing or OpenCV cannot decode it.
    """
    path = Path(path)
    if not path.is_file():
        raise UnreadableImageError(f"cannot read image {path}: file not found")
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as err:
        raise UnreadableImageError(f"cannot read image {path}: {err}") from err
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if image is None:
        raise UnreadableImageError(f"cannot read image {path}: not a decodable image ({data.size} bytes)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _natural_key(name: str) -> list:
    """Sort key that orders ``img2`` before ``img10``."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def _unique_names(paths: Sequence[Path]) -> list[str]:
    """Output names for ``paths``: the stem, or ``stem_ext`` where two files share a stem."""
    stems = [p.stem for p in paths]
    counts = {s: stems.count(s) for s in stems}
    return [p.stem if counts[p.stem] == 1 else f"{p.stem}_{p.suffix.lstrip('.')}" for p in paths]


class ImageSource:
    """A list of image files (a sorted directory, or one file), read lazily in order.

    With ``skip_unreadable`` an undecodable file is logged as a warning and recorded in
    :attr:`skipped` instead of raising :class:`UnreadableImageError`.
    """

    is_video = False
    fps: float | None = None

    def __init__(self, paths: Sequence[Path], skip_unreadable: bool = False, description: str = ""):
        self.paths = list(paths)
        self.names = _unique_names(self.paths)
        self.skip_unreadable = skip_unreadable
        self.skipped: list[str] = []
        self.description = description or (str(self.paths[0]) if len(self.paths) == 1 else "images")

    def __len__(self) -> int:
        return len(self.paths)

    def __iter__(self) -> Iterator[Frame]:
        for index, (path, name) in enumerate(zip(self.paths, self.names)):
            try:
                image = read_image(path)
            except UnreadableImageError as err:
                if not self.skip_unreadable:
                    raise
                log.warning("skipping unreadable image (skip_unreadable=true): %s", err)
                self.skipped.append(str(path))
                continue
            yield Frame(image=image, name=name, index=index, path=str(path))

    def close(self) -> None:
        pass


class VideoSource:
    """Frames of a video file or a webcam (``device`` int) through ``cv2.VideoCapture``.

    ``max_frames`` stops early (always set it for a webcam unless you stop with Ctrl-C or 'q').
    """

    is_video = True

    def __init__(self, target: str | int, max_frames: int | None = None):
        self.target = target
        self.is_webcam = isinstance(target, int)
        self.description = f"webcam:{target}" if self.is_webcam else str(target)
        self.capture = cv2.VideoCapture(target)
        if not self.capture.isOpened():
            self.capture.release()
            hint = " (is a camera connected and accessible?)" if self.is_webcam else " (unsupported codec or not a video)"
            raise ValueError(f"cannot open video {self.description}{hint}")
        fps = float(self.capture.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = fps if math.isfinite(fps) and fps > 0 else None
        count = int(self.capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        total = count if count > 0 and not self.is_webcam else None
        if max_frames is not None:
            total = min(total, max_frames) if total is not None else max_frames
        self.max_frames = max_frames
        self.total = total
        self.stem = "webcam" if self.is_webcam else Path(str(target)).stem
        self.skipped: list[str] = []  # a stream has no unreadable files: a frame that fails ends it

    def __len__(self) -> int:
        if self.total is None:
            raise TypeError("a webcam stream has no length")
        return self.total

    def __iter__(self) -> Iterator[Frame]:
        index = 0
        while self.max_frames is None or index < self.max_frames:
            ok, bgr = self.capture.read()
            if not ok or bgr is None:
                break
            image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            yield Frame(image=image, name=f"{self.stem}_{index:06d}", index=index,
                        path=f"{self.description}#{index}")
            index += 1
        if index == 0:
            raise ValueError(f"no frame could be decoded from {self.description}")

    def close(self) -> None:
        self.capture.release()


def open_source(spec: str | Path, skip_unreadable: bool = False, max_frames: int | None = None):
    """``input=`` value → an iterable of :class:`Frame`.

    * ``webcam:N`` → :class:`VideoSource` on camera N;
    * a directory → :class:`ImageSource` over its image files (``IMAGE_EXTENSIONS``, not recursive,
      natural sort order); other files in it are listed in a log message, never silently dropped;
    * a file with a video ending (``VIDEO_EXTENSIONS``) → :class:`VideoSource`;
    * any other file → a one-image :class:`ImageSource`.

    Raises:
        FileNotFoundError: the path does not exist; ValueError: an empty directory, a bad webcam index.
    """
    if max_frames is not None and max_frames < 1:
        raise ValueError(f"max_frames must be >= 1 (or null for all), got {max_frames}")
    text = str(spec)
    if text.startswith(WEBCAM_PREFIX):
        index = text[len(WEBCAM_PREFIX):]
        if not index.isdigit():
            raise ValueError(f"input={text!r}: expected webcam:N with N a camera index such as webcam:0")
        return VideoSource(int(index), max_frames=max_frames)
    path = Path(text).expanduser()
    if path.is_dir():
        files = sorted((p for p in path.iterdir() if p.is_file()), key=lambda p: _natural_key(p.name))
        images = [p for p in files if p.suffix.lower() in IMAGE_EXTENSIONS]
        others = [p.name for p in files if p.suffix.lower() not in IMAGE_EXTENSIONS]
        if others:
            log.info("input %s: ignoring %d non-image file(s): %s", path, len(others),
                     ", ".join(others[:10]) + (" …" if len(others) > 10 else ""))
        if not images:
            raise ValueError(f"input directory {path} holds no images (endings {', '.join(IMAGE_EXTENSIONS)})")
        if max_frames is not None:
            images = images[:max_frames]
        return ImageSource(images, skip_unreadable=skip_unreadable, description=str(path))
    if path.is_file():
        if path.suffix.lower() in VIDEO_EXTENSIONS:
            return VideoSource(str(path), max_frames=max_frames)
        return ImageSource([path], skip_unreadable=skip_unreadable)
    raise FileNotFoundError(f"input not found: {path} (give a directory, an image, a video or webcam:N)")


# --------------------------------------------------------------------------------------------------
# Preprocessing
# --------------------------------------------------------------------------------------------------

def preprocess(images: Sequence[np.ndarray], input_size: int) -> torch.Tensor:
    """uint8 (H,W,3) RGB images (any sizes) → float32 tensor (B,3,S,S) in [0,1], each squashed (not
    letterboxed) to ``S = input_size``.

    This is the training pipeline's evaluation transform itself
    (:func:`singleshot6d.data.augment.resize_sample` then :func:`singleshot6d.data.datamodule.to_item`),
    so the network sees exactly what validation showed it.
    """
    check_input_size(input_size)
    tensors = []
    for image in images:
        sample = Sample(image=np.ascontiguousarray(image), K=np.eye(3), objects=[])
        tensors.append(to_item(resize_sample(sample, int(input_size)), sample.size, 1)["image"])
    return torch.stack(tensors)


def check_input_size(input_size: int, stride: int = 32) -> None:
    """Raise ValueError unless ``input_size`` is a positive multiple of the network stride (32)."""
    if int(input_size) != input_size or input_size <= 0 or input_size % stride:
        raise ValueError(f"input_size must be a positive multiple of {stride} (e.g. 416), got {input_size}")


# --------------------------------------------------------------------------------------------------
# What a model predicts: classes, names, control points
# --------------------------------------------------------------------------------------------------

@dataclass
class ObjectInfo:
    """One class of a model: index ``cls``, ``name``, BOP ``obj_id`` (0 if none) and its 9 control
    points (9,3) in metres (the PnP object points)."""

    cls: int
    name: str
    control_points: np.ndarray
    obj_id: int = 0

    def __post_init__(self) -> None:
        self.control_points = np.asarray(self.control_points, dtype=np.float64).reshape(9, 3)


@dataclass
class ModelSpec:
    """The architecture and object metadata a backend needs besides its weights.

    ``num_classes`` C, ``num_anchors`` A, ``width`` channel multiplier, ``anchors`` A (w, h) pairs in
    grid cells (empty for A = 1), ``objects`` one :class:`ObjectInfo` per class index 0..C-1,
    ``input_size`` the square size the model was trained at (a default for ``input_size=``).
    """

    num_classes: int
    num_anchors: int
    width: float
    objects: list[ObjectInfo]
    anchors: list[tuple[float, float]] = field(default_factory=list)
    input_size: int | None = None

    def __post_init__(self) -> None:
        classes = sorted(o.cls for o in self.objects)
        if classes != list(range(self.num_classes)):
            raise ValueError(f"model has {self.num_classes} classes but object metadata covers classes "
                             f"{classes}; every class 0..{self.num_classes - 1} needs control points")

    @property
    def object_points(self) -> dict[int, np.ndarray]:
        """class → control points (9,3) metres, for :func:`singleshot6d.decode.estimate_poses`."""
        return {o.cls: o.control_points for o in self.objects}

    def object(self, cls: int) -> ObjectInfo:
        return next(o for o in self.objects if o.cls == cls)

    def to_dict(self) -> dict:
        """JSON-ready form (written beside an exported ONNX model as ``<model>.json``)."""
        return {
            "num_classes": self.num_classes, "num_anchors": self.num_anchors, "width": self.width,
            "anchors": [list(map(float, a)) for a in self.anchors], "input_size": self.input_size,
            "objects": [{"cls": o.cls, "name": o.name, "obj_id": o.obj_id,
                         "control_points": o.control_points.tolist()} for o in self.objects],
        }

    @classmethod
    def from_dict(cls, data: dict, source: str = "metadata") -> "ModelSpec":
        try:
            objects = [ObjectInfo(int(o["cls"]), str(o["name"]), o["control_points"], int(o.get("obj_id", 0)))
                       for o in data["objects"]]
            return cls(int(data["num_classes"]), int(data["num_anchors"]), float(data.get("width", 1.0)),
                       objects, [tuple(map(float, a)) for a in data.get("anchors") or []],
                       int(data["input_size"]) if data.get("input_size") else None)
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{source}: malformed model metadata ({type(err).__name__}: {err})") from err


def spec_sidecar(onnx_path: str | Path) -> Path:
    """Where the metadata of an exported ONNX model lives: ``model.onnx`` → ``model.json``."""
    return Path(onnx_path).with_suffix(".json")


# --------------------------------------------------------------------------------------------------
# Models: from a checkpoint, darknet weights + config, or ONNX
# --------------------------------------------------------------------------------------------------

def load_checkpoint_model(path: str | Path) -> tuple[torch.nn.Module, ModelSpec]:
    """The network and metadata of a :class:`singleshot6d.module.PoseModule` checkpoint.

    The network is rebuilt from the checkpoint's ``model/`` config (every :class:`YoloPose` argument,
    e.g. ``leaky_slope``) and its ``net.*`` weights; classes, names, BOP ids and control points come
    from the checkpoint's ``"singleshot6d"`` entry, the default input size from the datamodule's
    ``image_size`` when stored. Raises ValueError naming the file when it is not such a checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for a non-checkpoint file
        raise ValueError(f"cannot read checkpoint {path}: {type(err).__name__}: {err}") from err
    meta = ckpt.get(CHECKPOINT_KEY) if isinstance(ckpt, dict) else None
    if meta is None or not meta.get("objects"):
        raise ValueError(f"{path} is not a singleshot6d PoseModule checkpoint with object metadata "
                         f"(no {CHECKPOINT_KEY!r} entry with objects); for darknet files use weights=")
    net_cfg = {k: v for k, v in dict(meta.get("net") or {}).items() if k != "init_weights"}
    net_cfg.setdefault("width", meta.get("width", 1.0))
    net_cfg.setdefault("num_anchors", meta.get("num_anchors", 1))
    net = build_net(net_cfg, int(meta["num_classes"]))
    state = {k[len("net."):]: v for k, v in ckpt["state_dict"].items() if k.startswith("net.")}
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as err:
        raise ValueError(f"{path}: network weights do not fit the stored architecture: {err}") from err
    objects = [ObjectInfo(int(o["cls"]), str(o["name"]), o["control_points"], int(o.get("obj_id") or 0))
               for o in meta["objects"]]
    size = (ckpt.get("datamodule_hyper_parameters") or {}).get("image_size")
    spec = ModelSpec(int(meta["num_classes"]), net.num_anchors, net.width, objects,
                     [tuple(a) for a in meta.get("anchors") or []], int(size) if size else None)
    return net.eval(), spec


def objects_from_config(objects: Sequence[dict], mesh_scale: float = 1.0,
                        meshes_from: str | Path | None = None) -> list[ObjectInfo]:
    """Class metadata from ``object/`` configs (class index = position in the list).

    Control points come from, in this order: an explicit ``control_points`` (9,3) list (metres), the
    ``mesh`` file (coordinates × ``mesh_scale`` → metres), the dataset ``meshes_from`` (a LINEMOD
    folder with ``<name>/<name>.ply``, or a BOP dataset with ``models/obj_XXXXXX.ply`` in mm, chosen
    by ``obj_id``), the built-in mesh of ``name``. Raises ValueError naming the object when none is
    available.
    """
    infos = []
    for cls, obj in enumerate(objects):
        name = str(obj["name"])
        obj_id = int(obj.get("obj_id") or 0)
        if obj.get("control_points") is not None:
            points = np.asarray(obj["control_points"], dtype=np.float64)
            if points.shape != (9, 3) or not np.isfinite(points).all():
                raise ValueError(f"object {name}: control_points must be 9×3 finite numbers (metres), "
                                 f"got shape {points.shape}")
        elif obj.get("mesh"):
            points = control_points(get_mesh(str(obj["mesh"]), scale=mesh_scale).vertices)
        elif meshes_from:
            root = Path(meshes_from)
            if (root / "models" / "models_info.json").is_file():
                obj_id = obj_id or LINEMOD_BOP_IDS.get(name, 0)
                if not obj_id:
                    raise ValueError(f"object {name}: set object.obj_id to find its mesh in the BOP dataset {root}")
                points = bop_object_models(root, {obj_id: cls})[cls].control_points
            else:
                points = linemod_object(root, name, cls, obj_id=obj_id or None).control_points
        elif name in available_objects():
            points = control_points(get_mesh(name).vertices)
        else:
            raise ValueError(
                f"object {name}: no mesh to take the control points from; give object.mesh=<file.ply> "
                f"(metres; mm files also mesh_scale=0.001), meshes_from=<LINEMOD or BOP dataset folder>, "
                f"or object.control_points (9×3, metres)")
        infos.append(ObjectInfo(cls, name, points, obj_id))
    return infos


def load_darknet_model(path: str | Path, net_cfg: dict, objects: list[ObjectInfo]) -> tuple[torch.nn.Module, ModelSpec]:
    """A :class:`YoloPose` from a ``model/`` config loaded with a complete darknet ``.weights`` file.

    Raises ValueError when the file holds only a trunk (fewer layers than the model).
    """
    cfg = {k: v for k, v in net_cfg.items() if k != "init_weights"}
    net = build_net(cfg, len(objects))
    report = load_darknet_weights(net, path)
    if not report.complete:
        raise ValueError(f"{path} holds only {report.layers_loaded} of {report.layers_total} layers (a trunk "
                         f"such as darknet19_448.conv.23?); prediction needs a trained full model")
    anchors = net_cfg.get("anchors")
    anchors = [tuple(map(float, a)) for a in anchors] if isinstance(anchors, (list, tuple)) else []
    return net.eval(), ModelSpec(len(objects), net.num_anchors, net.width, objects, anchors)


def onnx_spec(path: str | Path, runner, objects: list[ObjectInfo] | None) -> ModelSpec:
    """Metadata of an ONNX model: its sidecar ``.json`` (written by ``export=onnx``) if present, else the
    ``objects`` from the config checked against the class/anchor counts stored in the ONNX file."""
    sidecar = spec_sidecar(path)
    if sidecar.is_file():
        spec = ModelSpec.from_dict(json.loads(sidecar.read_text()), source=str(sidecar))
    elif objects is None:
        raise ValueError(f"{path}: no metadata file {sidecar.name} beside it; give object=/objects= for its classes")
    else:
        spec = ModelSpec(len(objects), runner.num_anchors or 1, runner.width or 1.0, objects)
    for key in ("num_classes", "num_anchors"):
        stored = getattr(runner, key, None)
        if stored is not None and stored != getattr(spec, key):
            raise ValueError(f"{path}: the ONNX model has {key}={stored} but its metadata/config says "
                             f"{getattr(spec, key)}")
    return spec


class TorchBackend:
    """Eager PyTorch: ``backend(images (B,3,S,S))`` → raw head float32 CPU tensor (eval mode)."""

    def __init__(self, net: torch.nn.Module, device: str | torch.device = "cpu"):
        self.device = torch.device(device)
        self.net = net.eval().to(self.device)

    @torch.inference_mode()
    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        return self.net(torch.as_tensor(images).to(self.device)).float().cpu()


def make_backend(net: torch.nn.Module | None = None, onnx: str | Path | None = None, fast: bool = False,
                 device: str = "cpu", fast_dtype: str = "auto", threads: int | None = None):
    """The callable ``images (B,3,S,S) → raw head`` for a torch ``net`` (eager, or
    :class:`singleshot6d.model.fast.FastPredictor` with ``fast``) or an ONNX file
    (:class:`singleshot6d.export.OnnxPredictor`)."""
    if onnx is not None:
        if fast:
            log.info("fast=true has no effect with an ONNX model (onnxruntime optimises the graph itself)")
        return OnnxPredictor(onnx, threads=threads)
    if net is None:
        raise ValueError("make_backend needs a network or an ONNX file")
    if fast:
        return FastPredictor(net, device=device, dtype=fast_dtype)
    return TorchBackend(net, device)


# --------------------------------------------------------------------------------------------------
# Predictor: backend → decode → PnP
# --------------------------------------------------------------------------------------------------

class Predictor:
    """Images in, detections with poses out; one decode and PnP for every backend.

    Args:
        backend: ``images (B,3,S,S) float32 → raw head (B, A·(19+C), S/32, S/32)``.
        spec: classes and control points (:class:`ModelSpec`).
        K: (3,3) intrinsics of the input images (pixels of the original image).
        input_size: S, the square network input side (multiple of 32).
        decode_options: :func:`singleshot6d.decode.decode` keyword arguments (the ``decode/`` config;
            a ``pnp_method`` key there is used for PnP).
        pnp_method: :func:`singleshot6d.geometry.solve_pnp` method unless the options name one.
    """

    def __init__(self, backend: Callable[[torch.Tensor], torch.Tensor], spec: ModelSpec, K: np.ndarray,
                 input_size: int, decode_options: dict | None = None, pnp_method: str = DEFAULT_PNP_METHOD):
        check_input_size(input_size)
        self.backend = backend
        self.spec = spec
        self.K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        self.input_size = int(input_size)
        options = dict(decode_options or {})
        self.pnp_method = options.pop("pnp_method", pnp_method)
        self.decode_options = options

    def raw(self, images: Sequence[np.ndarray]) -> torch.Tensor:
        """The backend's raw head for RGB uint8 images."""
        return self.backend(preprocess(images, self.input_size))

    def __call__(self, images: Sequence[np.ndarray]) -> list[list[Detection]]:
        """Per image (uint8 (H,W,3) RGB, sizes may differ) the detections sorted by score, with
        ``points`` (9,2) px of that image, ``R`` (3,3), ``t`` (3,) metres and ``pnp_ok``."""
        if not len(images):
            return []
        sizes = [(int(im.shape[1]), int(im.shape[0])) for im in images]
        output = self.raw(images)
        detections = decode(output, self.spec.num_classes, self.spec.num_anchors, sizes, **self.decode_options)
        return estimate_poses(detections, self.spec.object_points, self.K, method=self.pnp_method)


# --------------------------------------------------------------------------------------------------
# Outputs
# --------------------------------------------------------------------------------------------------

def detection_record(det: Detection, spec: ModelSpec) -> dict:
    """JSON-ready description of one detection: class, name, BOP obj_id, score, σ(conf), the 9 points
    (px), R (3×3, row lists), t (metres), ``pnp_ok`` and, when PnP failed, its reason."""
    obj = spec.object(det.cls)
    record = {
        "cls": int(det.cls), "name": obj.name, "obj_id": obj.obj_id, "score": float(det.score),
        "confidence": float(det.confidence), "points": np.asarray(det.points, dtype=np.float64).tolist(),
        "R": np.asarray(det.R, dtype=np.float64).tolist(), "t": np.asarray(det.t, dtype=np.float64).tolist(),
        "pnp_ok": bool(det.pnp_ok),
    }
    if not det.pnp_ok:
        record["pnp_reason"] = det.pnp_reason
    return record


def draw_detections(image: np.ndarray, detections: Sequence[Detection], spec: ModelSpec) -> np.ndarray:
    """A copy of ``image`` (RGB uint8) with each detection's cuboid (blue, :data:`viz.PRED_COLOR`)
    and a ``name score`` label at its top-left corner (``PnP failed`` appended when it did)."""
    out = np.ascontiguousarray(image)
    for det in detections:
        out = viz.draw_cuboid(out, det.points, viz.PRED_COLOR)
        points = np.asarray(det.points, dtype=np.float64)
        if not np.isfinite(points).all():
            continue
        x, y = np.clip(points.min(axis=0), 0, [out.shape[1] - 1, out.shape[0] - 1]).astype(int)
        label = f"{spec.object(det.cls).name} {det.score:.2f}" + ("" if det.pnp_ok else " PnP failed")
        cv2.putText(out, label, (int(x), max(int(y) - 4, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    viz.PRED_COLOR, 1, cv2.LINE_AA)
    return out


class ResultWriter:
    """Writes the outputs of one prediction run into ``out_dir`` (never over earlier files):

    * ``overlays/<name>.png`` per image, or ``<video>_overlay.mp4`` (mp4v) for a video/webcam source;
    * ``predictions/<name>.json`` per image/frame (image path, size, K, timing, detections);
    * at :meth:`close`: ``results.csv`` (BOP format, :func:`singleshot6d.metrics.write_bop_csv`;
      ``scene_id`` 0, ``im_id`` = the frame index, PnP failures left out) and ``summary.json``.

    Raises FileExistsError if any of these already exists in ``out_dir``.
    """

    def __init__(self, out_dir: str | Path, spec: ModelSpec, camera: Camera, video_fps: float | None = None,
                 video_stem: str | None = None, overlays: bool = True):
        self.out_dir = Path(out_dir)
        self.spec = spec
        self.camera = camera
        self.overlays = overlays
        self.is_video = video_stem is not None
        self.video_fps = video_fps or 30.0
        self.video_path = self.out_dir / f"{video_stem}_overlay.mp4" if self.is_video else None
        self.csv_path = self.out_dir / "results.csv"
        self.summary_path = self.out_dir / "summary.json"
        self.json_dir = self.out_dir / "predictions"
        self.overlay_dir = self.out_dir / "overlays"
        taken = [p for p in (self.csv_path, self.summary_path, self.json_dir, self.overlay_dir, self.video_path)
                 if p is not None and p.exists()]
        if taken:
            raise FileExistsError(f"{self.out_dir} already holds prediction outputs ({', '.join(map(str, taken))}); "
                                  f"every run writes into a new Hydra run directory — do not reuse one")
        self.json_dir.mkdir(parents=True)
        if overlays and not self.is_video:
            self.overlay_dir.mkdir()
        self._video: cv2.VideoWriter | None = None
        self._video_size: tuple[int, int] | None = None
        self.bop: list = []
        self.num_frames = 0
        self.num_detections = 0
        self.num_pnp_failed = 0
        self.seconds = 0.0

    def write(self, frame: Frame, detections: Sequence[Detection], seconds: float) -> tuple[dict, np.ndarray | None]:
        """Record one frame's detections (``seconds`` = its share of network + decode + PnP time).
        Returns the JSON record and the overlay image (None without overlays)."""
        record = {
            "image": frame.path, "name": frame.name, "im_id": frame.index, "width": frame.size[0],
            "height": frame.size[1], "K": self.camera.K.tolist(), "time_s": float(seconds),
            "detections": [detection_record(d, self.spec) for d in detections],
        }
        _write_new(self.json_dir / f"{frame.name}.json", json.dumps(record))
        for d in detections:
            if d.pnp_ok:
                self.bop.append(BopResult(0, frame.index, self.spec.object(d.cls).obj_id, float(d.score),
                                          d.R, d.t, float(seconds)))
            else:
                self.num_pnp_failed += 1
        self.num_frames += 1
        self.num_detections += len(detections)
        self.seconds += seconds
        overlay = draw_detections(frame.image, detections, self.spec) if self.overlays else None
        if overlay is not None:
            if self.is_video:
                self._write_video_frame(overlay, frame)
            else:
                target = self.overlay_dir / f"{frame.name}.png"
                if target.exists():
                    raise FileExistsError(f"{target} exists (two inputs named {frame.name}?)")
                viz.save_png(target, overlay)
        return record, overlay

    def _write_video_frame(self, overlay: np.ndarray, frame: Frame) -> None:
        size = frame.size
        if self._video is None:
            self._video = cv2.VideoWriter(str(self.video_path), cv2.VideoWriter_fourcc(*"mp4v"),
                                          float(self.video_fps), size)
            if not self._video.isOpened():
                raise OSError(f"cannot write video {self.video_path} (OpenCV has no mp4v encoder?)")
            self._video_size = size
        elif size != self._video_size:
            raise ValueError(f"{frame.path}: frame size {size} differs from the first frame's {self._video_size}")
        self._video.write(cv2.cvtColor(overlay, cv2.COLOR_RGB2BGR))

    def close_video(self) -> None:
        """Finish the overlay video (if any)."""
        if self._video is not None:
            self._video.release()
            self._video = None

    def close(self, skipped: Sequence[str] = ()) -> dict:
        """Finish the video, write ``results.csv`` and ``summary.json``; returns the summary."""
        self.close_video()
        write_bop_csv(self.csv_path, self.bop)
        summary = {
            "frames": self.num_frames, "detections": self.num_detections, "pnp_failed": self.num_pnp_failed,
            "skipped_unreadable": list(skipped), "camera": self.camera.source,
            "seconds_per_frame": self.seconds / max(self.num_frames, 1),
            "outputs": {"predictions": str(self.json_dir), "bop_csv": str(self.csv_path),
                        "overlays": str(self.video_path if self.is_video else self.overlay_dir) if self.overlays else None},
        }
        _write_new(self.summary_path, json.dumps(summary, indent=1))
        return summary


def _write_new(path: Path, text: str) -> None:
    """Write ``text`` to a file that must not exist yet (FileExistsError otherwise)."""
    with open(path, "x") as fh:
        fh.write(text)


# --------------------------------------------------------------------------------------------------
# Display
# --------------------------------------------------------------------------------------------------

def gui_unavailable_reason() -> str | None:
    """Why ``cv2.imshow`` cannot work here (None when it can): an OpenCV build without GUI
    (opencv-python-headless), or no display on Linux."""
    info = cv2.getBuildInformation()
    match = re.search(r"^\s*GUI:\s*(\S+)", info, flags=re.MULTILINE)
    if match and match.group(1).upper() == "NONE":
        return ("this OpenCV build has no GUI (opencv-python-headless); install opencv-python instead "
                "to use show=true — overlays are still written to the run directory")
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "no display (DISPLAY/WAYLAND_DISPLAY unset); overlays are still written to the run directory"
    return None


class Display:
    """A cv2 window for ``show=true``; :meth:`show` returns False once the user pressed q or Esc."""

    def __init__(self, title: str = "singleshot6d"):
        self.title = title
        try:
            cv2.namedWindow(title, cv2.WINDOW_NORMAL)
        except cv2.error as err:
            raise RuntimeError(f"cannot open a window: {err}") from err

    def show(self, image: np.ndarray) -> bool:
        cv2.imshow(self.title, cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        return (cv2.waitKey(1) & 0xFF) not in (ord("q"), 27)

    def close(self) -> None:
        cv2.destroyWindow(self.title)


# --------------------------------------------------------------------------------------------------
# The task behind ``python predict.py``
# --------------------------------------------------------------------------------------------------

#: ``input_size`` when neither the config nor the checkpoint gives one (the paper's test size).
DEFAULT_INPUT_SIZE = 416


def load_model(cfg) -> tuple[torch.nn.Module | None, ModelSpec, object | None]:
    """``(net, spec, onnx_runner)`` from exactly one of ``ckpt_path``, ``weights`` (+ ``model``,
    ``objects`` configs) or ``onnx`` in the predict config; ``net`` is None for ONNX."""
    given = [k for k in ("ckpt_path", "weights", "onnx") if cfg.get(k)]
    if len(given) != 1:
        raise ValueError("predict.py needs exactly one of ckpt_path=<file.ckpt>, weights=<file.weights> "
                         f"(with object=/model=) or onnx=<file.onnx>; got {given or 'none'}")
    config_objects = lambda: objects_from_config(  # noqa: E731 - only built when needed
        OmegaConf.to_container(cfg.objects, resolve=True), float(cfg.get("mesh_scale", 1.0)),
        cfg.get("meshes_from"))
    if cfg.get("ckpt_path"):
        path = resolve_checkpoint(str(cfg.ckpt_path), Path(cfg.paths.log_dir) / cfg.get("train_task_name", "train"))
        net, spec = load_checkpoint_model(path)
        return net, spec, None
    if cfg.get("weights"):
        net_cfg = OmegaConf.to_container(cfg.model, resolve=True)
        net, spec = load_darknet_model(cfg.weights, net_cfg, config_objects())
        return net, spec, None
    runner = make_backend(onnx=cfg.onnx, fast=bool(cfg.get("fast")), threads=cfg.get("threads"))
    sidecar = spec_sidecar(cfg.onnx).is_file()
    return None, onnx_spec(cfg.onnx, runner, None if sidecar else config_objects()), runner


def export_model(net: torch.nn.Module, spec: ModelSpec, out_dir: str | Path, input_size: int) -> Path:
    """Write ``model.onnx`` (checked against PyTorch by :func:`singleshot6d.export.export_onnx`) and its
    metadata ``model.json`` (classes, names, control points) into ``out_dir``; returns the ONNX path."""
    path = Path(out_dir) / "model.onnx"
    for p in (path, spec_sidecar(path)):
        if p.exists():
            raise FileExistsError(f"{p} exists; every run writes into a new Hydra run directory")
    spec = ModelSpec(spec.num_classes, spec.num_anchors, spec.width, spec.objects, spec.anchors, input_size)
    diff = export_onnx(net, path, sample_size=input_size, check_sizes=((1, input_size, input_size),))
    _write_new(spec_sidecar(path), json.dumps(spec.to_dict(), indent=1))
    log.info("wrote %s and %s (max |onnxruntime - torch| = %.3g)", path, spec_sidecar(path).name, diff)
    return path


def _batches(frames: Iterator[Frame], size: int) -> Iterator[list[Frame]]:
    batch: list[Frame] = []
    for frame in frames:
        batch.append(frame)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch


def run_predict(cfg) -> dict:
    """Predict poses on ``cfg.input`` and write the outputs into ``cfg.paths.output_dir`` (see
    :class:`ResultWriter`), or with ``export=onnx`` write the ONNX model there and stop.

    Returns the run summary (``frames``, ``detections``, ``pnp_failed``, ``skipped_unreadable``,
    ``outputs`` …; for an export ``{"onnx": path}``).
    """
    out_dir = Path(cfg.paths.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    net, spec, runner = load_model(cfg)
    input_size = int(cfg.get("input_size") or spec.input_size or DEFAULT_INPUT_SIZE)
    check_input_size(input_size)
    if cfg.get("export"):
        if cfg.export != "onnx":
            raise ValueError(f"export={cfg.export!r}: the only export format is onnx")
        if net is None:
            raise ValueError("export=onnx needs a PyTorch model (ckpt_path= or weights=), not onnx=")
        return {"onnx": str(export_model(net, spec, out_dir, input_size))}
    if cfg.get("input") is None:
        raise ValueError("predict.py needs input=<directory | image | video | webcam:N>")
    camera = camera_from_config(cfg.get("camera"))
    backend = runner if runner is not None else make_backend(
        net, fast=bool(cfg.get("fast")), device=str(cfg.get("device", "cpu")),
        fast_dtype=str(cfg.get("fast_dtype", "auto")))
    decode_options = OmegaConf.to_container(cfg.decode, resolve=True) if cfg.get("decode") else {}
    predictor = Predictor(backend, spec, camera.K, input_size, decode_options)
    source = open_source(cfg.input, skip_unreadable=bool(cfg.get("skip_unreadable")),
                         max_frames=cfg.get("max_frames"))
    display = None
    if cfg.get("show"):
        reason = gui_unavailable_reason()
        if reason is None:
            display = Display()
        else:
            log.warning("show=true: cannot open a window: %s", reason)
    writer = ResultWriter(out_dir, spec, camera, video_fps=source.fps,
                          video_stem=source.stem if source.is_video else None,
                          overlays=bool(cfg.get("overlays", True)))
    total = source.total if source.is_video else len(source)
    if source.is_video and total is None:
        log.info("reading %s until Ctrl-C%s", source.description, " or q in the window" if display else "")
    log.info("predicting %s with %s at %d px into %s", source.description,
             type(backend).__name__, input_size, out_dir)
    warned: set = set()
    progress = tqdm(total=total, desc="predict", unit="img")
    finished = False
    try:
        for batch in _batches(iter(source), max(int(cfg.get("batch_size") or 1), 1)):
            for frame in batch:
                camera.check_image(frame.size, frame.path)
                message = camera_size_warning(camera, frame.size)
                if message and frame.size not in warned:
                    warned.add(frame.size)
                    log.warning(message)
            start = time.perf_counter()
            detections = predictor([f.image for f in batch])
            seconds = (time.perf_counter() - start) / len(batch)
            stop = False
            for frame, dets in zip(batch, detections):
                _, overlay = writer.write(frame, dets, seconds)
                if display is not None and overlay is not None and not display.show(overlay):
                    stop = True
            progress.update(len(batch))
            if stop:
                log.info("stopped from the window")
                break
        finished = True
    except KeyboardInterrupt:
        log.warning("interrupted: writing the results of the %d frames predicted so far", writer.num_frames)
        finished = True
    finally:
        progress.close()
        source.close()
        if display is not None:
            display.close()
        if not finished:  # an error: release the video file, leave the partial outputs for inspection
            writer.close_video()
    summary = writer.close(source.skipped)
    if source.skipped:
        log.warning("%d unreadable image(s) skipped (skip_unreadable=true): %s", len(source.skipped),
                    ", ".join(source.skipped))
    log.info("%d frames, %d detections (%d PnP failures) → %s", summary["frames"], summary["detections"],
             summary["pnp_failed"], out_dir)
    return summary
