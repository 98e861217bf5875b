"""Exported models of a checkpoint for predict.py and eval.py: the float32 ONNX export and the int8
models calibrated on the checkpoint's own training images — onnxruntime's (``onnx_int8``) and
PyTorch's (``torch_int8``, :func:`singleshot6d.predict.quantize.quantize_pt2e`) — kept in a cache (``cache_dir``,
one folder per model file) that ``backend=auto`` reuses.

Cache layout: ``<cache_dir>/<first 16 hex of the model file's SHA-256>/model.onnx`` (+ ``model.json``),
``model_int8_<input size>_<settings hash>.onnx`` and ``model_torch_int8_<input size>_<settings hash>.pt2``
(each + ``.json``); an entry is written once and never changed.
"""
from __future__ import annotations

import functools
import hashlib
import inspect
import json
import logging
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np
import torch

from singleshot6d.model.checkpoint import Checkpoint, ModelSpec
from singleshot6d.data.sample import read_rgb
from singleshot6d.predict.models import export_model, spec_sidecar
from singleshot6d.data.batch import preprocess
from singleshot6d.predict.quantize import DEFAULT_CALIBRATION, package_pt2e, quantize_onnx, quantize_pt2e

log = logging.getLogger(__name__)

#: ``int8`` settings when the config gives none (conf/predict.yaml holds the same values).
INT8_DEFAULTS = dict(calibration_images=64, split=None, data_root=None, per_channel=True, exclude_head=False,
                     method=DEFAULT_CALIBRATION)


def model_key(path: str | Path) -> str:
    """The cache folder name of a model file: the first 16 hex digits of its SHA-256 (computed once per
    file version: memoised by resolved path, size and modification time)."""
    path = Path(path).resolve()
    stat = path.stat()
    return _file_digest(path, stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=64)
def _file_digest(path: Path, size: int, mtime_ns: int) -> str:
    """SHA-256 (16 hex digits) of ``path``; ``size`` and ``mtime_ns`` only key the cache."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:16]


#: The int8 backends: name → (cache file stem, suffix).
INT8_FORMATS = {"onnx_int8": ("model_int8", ".onnx"), "torch_int8": ("model_torch_int8", ".pt2")}
#: The ``int8`` settings PyTorch's flow takes (the images); the others are onnxruntime's.
TORCH_INT8_KEYS = ("calibration_images", "split", "data_root")


def int8_settings(settings: dict | None = None, backend: str = "onnx_int8") -> dict:
    """The ``int8`` config completed with :data:`INT8_DEFAULTS`; for ``torch_int8`` only
    :data:`TORCH_INT8_KEYS`, and a ValueError when an onnxruntime-only setting is not its default."""
    options = {**INT8_DEFAULTS, **(settings or {})}
    if backend == "onnx_int8":
        return options
    if backend not in INT8_FORMATS:
        raise ValueError(f"int8 backends are {', '.join(INT8_FORMATS)}, got {backend!r}")
    other = sorted(k for k in set(options) - set(TORCH_INT8_KEYS) if options[k] != INT8_DEFAULTS.get(k))
    if other:
        raise ValueError(f"int8.{', int8.'.join(other)} apply to onnx_int8 only: PyTorch's int8 flow (torch_int8) "
                         f"uses per-channel weights, its own histogram ranges and quantizes the head; drop them")
    return {k: options[k] for k in TORCH_INT8_KEYS}


def int8_name(input_size: int, settings: dict | None = None, backend: str = "onnx_int8") -> str:
    """The cache file of ``backend``'s int8 model at ``input_size`` made with ``settings``: its name
    holds a hash of the complete settings, so a model calibrated otherwise (another method, other
    images) is never taken for the one asked for."""
    stem, suffix = INT8_FORMATS[backend]
    options = json.dumps(int8_settings(settings, backend), sort_keys=True, default=str)
    return f"{stem}_{int(input_size)}_{hashlib.sha256(options.encode()).hexdigest()[:8]}{suffix}"


def cache_folder(cache_dir: str | Path, model_file: str | Path) -> Path:
    return Path(cache_dir) / model_key(model_file)


def calibration_batches(data_config: dict, input_size: int, count: int, split: str | None = None,
                        data_root: str | None = None) -> Iterator[np.ndarray]:
    """``count`` training images of a run's dataset (evenly spaced over the split, so every object is
    represented; deterministic), each preprocessed exactly as :class:`Predictor` does: float32
    ``(1, 3, S, S)`` in [0, 1].

    ``data_config``: the datamodule hyper-parameters stored in the checkpoint; ``split`` and
    ``data_root`` override its training split and dataset folder (a dataset moved since training).
    """
    from singleshot6d.data.datamodule import PoseDataModule

    hp = dict(data_config)
    if data_root:
        hp["root"] = str(data_root)
    if split:
        hp["train_split"] = split
    if not Path(hp["root"]).is_dir():
        raise FileNotFoundError(f"int8 calibration reads the checkpoint's training images from {hp['root']}, "
                                f"which does not exist here; give int8.data_root=<dataset folder>")
    known = inspect.signature(PoseDataModule).parameters
    gone = sorted(set(hp) - set(known))
    if gone:  # stored by an older version under a name that no longer exists (renamed ones are migrated)
        log.warning("int8 calibration: the checkpoint's data settings %s are no PoseDataModule arguments of "
                    "this version; reading the training images without them", ", ".join(gone))
    data = PoseDataModule(**{k: v for k, v in hp.items() if k in known})
    data.setup()
    records = data.records["train"]
    if not records:
        raise ValueError(f"{hp['root']}: the training split has no images to calibrate int8 on")
    picks = np.unique(np.linspace(0, len(records) - 1, max(int(count), 1)).round().astype(int))
    log.info("int8 calibration on %d of the %d training images of %s", len(picks), len(records), hp["root"])
    for i in picks:
        yield preprocess([read_rgb(records[i].image_path)], input_size).numpy()


def fp32_onnx(net: torch.nn.Module, spec: ModelSpec, model_file: str | Path, cache_dir: str | Path,
              input_size: int) -> Path:
    """The float32 ONNX model of ``model_file``'s network from the cache, exported first if absent."""
    folder = cache_folder(cache_dir, model_file)
    path = folder / "model.onnx"
    if not path.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        export_model(net, spec, folder, input_size)
    return path


def cached_int8(cache_dir: str | Path | None, model_file: str | Path | None, input_size: int,
                settings: dict | None = None, backend: str = "onnx_int8") -> Path | None:
    """The cached ``backend`` int8 model of ``model_file`` at ``input_size`` made with ``settings`` (the
    ``int8`` config), or None. ``settings`` None: any such model of it at that size (``backend=auto``
    takes what ``export=…`` made), the one of the default settings first, else the newest."""
    if not cache_dir or not model_file:
        return None
    folder = cache_folder(cache_dir, model_file)
    path = folder / int8_name(input_size, settings, backend)
    if path.is_file() or settings is not None:
        return path if path.is_file() else None
    stem, suffix = INT8_FORMATS[backend]
    made = sorted(folder.glob(f"{stem}_{int(input_size)}_*{suffix}"), key=lambda p: p.stat().st_mtime)
    return made[-1] if made else None


def build_int8(net: torch.nn.Module, spec: ModelSpec, ckpt_path: str | Path, cache_dir: str | Path,
               input_size: int, settings: dict | None = None, backend: str = "onnx_int8") -> Path:
    """``backend``'s int8 model of a checkpoint at ``input_size`` from the cache, made first if absent,
    calibrated on :func:`calibration_batches` (``settings``: the ``int8`` config, see
    :data:`INT8_DEFAULTS`): ``onnx_int8`` = float32 export, then
    :func:`singleshot6d.predict.quantize.quantize_onnx`; ``torch_int8`` = :func:`singleshot6d.predict.quantize.quantize_pt2e`
    and :func:`singleshot6d.predict.quantize.package_pt2e`."""
    options = int8_settings(settings, backend)
    cached = cached_int8(cache_dir, ckpt_path, input_size, options, backend)
    if cached is not None:
        return cached
    data_config = Checkpoint(ckpt_path).data
    if data_config is None:
        raise ValueError(f"{ckpt_path} stores no datamodule settings, so its training images are unknown; "
                         f"int8 needs a checkpoint written by train.py")
    options = {**INT8_DEFAULTS, **options}
    batches = calibration_batches(data_config, input_size, options["calibration_images"], options["split"],
                                  options["data_root"])
    out = cache_folder(cache_dir, ckpt_path) / int8_name(input_size, settings, backend)
    out.parent.mkdir(parents=True, exist_ok=True)
    sized = ModelSpec(spec.num_classes, spec.num_anchors, spec.width, spec.objects, spec.anchors, input_size)
    with tempfile.TemporaryDirectory(prefix=".making-", dir=out.parent) as tmp:  # moved in when complete
        partial = Path(tmp) / out.name
        if backend == "onnx_int8":
            fp32 = fp32_onnx(net, spec, ckpt_path, cache_dir, input_size)
            quantize_onnx(fp32, partial, batches, per_channel=bool(options["per_channel"]),
                          exclude_head=bool(options["exclude_head"]), method=str(options["method"]))
        else:
            log.info("PyTorch int8: quantizing and compiling %s at %d px (about half a minute)", ckpt_path,
                     input_size)
            metadata = {k: sized.to_dict()[k] for k in ("num_classes", "num_anchors", "width", "input_size")}
            package_pt2e(quantize_pt2e(net, batches), input_size, partial, metadata)
        spec_sidecar(partial).write_text(json.dumps(sized.to_dict(), indent=1))
        spec_sidecar(partial).rename(spec_sidecar(out))
        partial.rename(out)
    return out


def export_int8(net: torch.nn.Module, spec: ModelSpec, ckpt_path: str | Path, cache_dir: str | Path,
                out_dir: str | Path, input_size: int, settings: dict | None = None,
                backend: str = "onnx_int8") -> Path:
    """``export=onnx_int8|torch_int8``: ``backend``'s int8 model (made or taken from the cache) copied
    into ``out_dir`` as ``model_int8.onnx`` / ``model_torch_int8.pt2`` + ``.json``; returns that path.
    ``cache_dir`` None: no cache (a temporary folder)."""
    stem, suffix = INT8_FORMATS[backend]
    out = Path(out_dir) / f"{stem}{suffix}"
    for dst in (out, spec_sidecar(out)):
        if dst.exists():
            raise FileExistsError(f"{dst} exists; every run writes into a new Hydra run directory")
    with tempfile.TemporaryDirectory(prefix="ss6d-int8-") as tmp:
        source = build_int8(net, spec, ckpt_path, cache_dir or tmp, input_size, settings, backend)
        for src, dst in ((source, out), (spec_sidecar(source), spec_sidecar(out))):
            shutil.copyfile(src, dst)
    log.info("wrote %s and %s%s", out, spec_sidecar(out).name,
             f" (cached in {source.parent} for backend=auto)" if cache_dir else "")
    return out
