"""The predict config (conf/predict.yaml) as typed settings, read once from the Hydra config by
:func:`from_config`; the rest of ``predict/`` takes these, never the config."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from singleshot6d.core.errors import ConfigError
from singleshot6d.model.fast import DTYPES
from singleshot6d.predict.auto import backend_name


@dataclass(frozen=True)
class ModelSource:
    """Where the model comes from: exactly one of ``ckpt_path`` (a file, ``best`` or ``last``, found
    under ``search_dir``), darknet ``weights`` (with the ``model/`` config ``net``) or ``onnx``.
    ``objects`` (the ``objects`` config, ``mesh_scale``, ``meshes_from``): the classes of ``weights=``
    and of ``onnx=`` without its ``model.json``."""

    ckpt_path: str | None = None
    search_dir: Path = Path(".")
    weights: str | None = None
    onnx: str | None = None
    net: dict = field(default_factory=dict)
    objects: list = field(default_factory=list)
    mesh_scale: float = 1.0
    meshes_from: str | None = None


@dataclass(frozen=True)
class PredictSettings:
    """One ``predict.py`` run (keys of conf/predict.yaml): the model, the source ``input``, the
    ``camera`` setting, where outputs go, the backend and its options, and the network ``input_size``
    (None: :func:`~singleshot6d.model.yolo.resolve_input_size`'s defaults)."""

    model: ModelSource
    output_dir: Path
    input: str | None = None
    camera: Any = None
    backend: str = "auto"
    input_size: int | None = None
    batch_size: int = 1
    decode: dict = field(default_factory=dict)
    int8: dict | None = None
    export: str | None = None
    cache_dir: str | None = None
    device: str = "cpu"
    fast_dtype: str = "auto"
    threads: int | None = None
    skip_unreadable: bool = False
    max_frames: int | None = None
    overlays: bool = True
    show: bool = False


def _plain(node) -> Any:
    return OmegaConf.to_container(node, resolve=True) if node is not None else None


def _count(cfg, key: str, default: int | None) -> int | None:
    """``cfg[key]`` as an integer >= 1 (null: ``default``), else :class:`ConfigError` naming the key."""
    value = cfg.get(key)
    if value is None:
        return default
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{key}={value!r}: expected an integer >= 1 (or null)")
    return value


def _check_choices(cfg) -> None:
    device, dtype = str(cfg.get("device", "cpu")), str(cfg.get("fast_dtype", "auto"))
    if device.partition(":")[0] not in ("cpu", "cuda"):
        raise ConfigError(f"device={device!r}: expected cpu, cuda or cuda:N")
    if dtype != "auto" and dtype not in DTYPES:
        raise ConfigError(f"fast_dtype={dtype!r}: choose auto or one of {', '.join(DTYPES)}")


def from_config(cfg) -> PredictSettings:
    """The settings of a composed predict config (``backend``, ``device``, ``fast_dtype`` and the counts
    checked, the old ``fast=`` mapped)."""
    _check_choices(cfg)
    weights, onnx = cfg.get("weights"), cfg.get("onnx")
    model = ModelSource(
        ckpt_path=None if cfg.get("ckpt_path") is None else str(cfg.ckpt_path),
        search_dir=Path(cfg.paths.log_dir) / (cfg.get("train_task_name") or ""),
        weights=None if weights is None else str(weights), onnx=None if onnx is None else str(onnx),
        net=_plain(cfg.get("model")) if weights else {},
        objects=_plain(cfg.get("objects")) if weights or onnx else [],
        mesh_scale=float(cfg.get("mesh_scale", 1.0)), meshes_from=cfg.get("meshes_from"))
    return PredictSettings(
        model=model, output_dir=Path(cfg.paths.output_dir), input=cfg.get("input"),
        camera=_plain(cfg.get("camera")) if OmegaConf.is_config(cfg.get("camera")) else cfg.get("camera"),
        backend=backend_name(cfg), input_size=cfg.get("input_size"),
        batch_size=_count(cfg, "batch_size", 1), decode=_plain(cfg.get("decode")) or {},
        int8=_plain(cfg.get("int8")) if cfg.get("int8") else None, export=cfg.get("export"),
        cache_dir=cfg.get("cache_dir"), device=str(cfg.get("device", "cpu")),
        fast_dtype=str(cfg.get("fast_dtype", "auto")), threads=_count(cfg, "threads", None),
        skip_unreadable=bool(cfg.get("skip_unreadable")), max_frames=cfg.get("max_frames"),
        overlays=bool(cfg.get("overlays", True)), show=bool(cfg.get("show")))
