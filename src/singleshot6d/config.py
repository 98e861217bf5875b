"""Configuration support shared by the tasks and ``predict.py``: the config resolvers (registered on
import), the missing-data messages, and the logger and callback set-up.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from singleshot6d.data.meshes import available_objects, is_builtin

log = logging.getLogger(__name__)


from singleshot6d.errors import MissingExtraError, has_module
from singleshot6d.resolvers import RESOLVERS  # noqa: F401 - registers the config resolvers

#: Shown when a real-data config finds no data (keyed by the `data=` choice).
DATA_HELP = {
    "linemod": (
        "LINEMOD in the singleshotpose layout (the paper's preprocessed download, docs/data.md):\n"
        "  <root>/<object>/JPEGImages/000123.jpg, labels/000123.txt (21 numbers a line), mask/0123.png,\n"
        "  <object>.ply (metres), train.txt, test.txt\n"
        "Pass its folder: data.root=/path/to/LINEMOD (and object=cat or object=custom object.name=…)."
    ),
    "occlusion": (
        "LINEMOD-Occlusion in the singleshotpose layout: <root>/<object>/ as for LINEMOD, the Occlusion\n"
        "frames in <root>/benchvise/labels_occlusion/ and test_occlusion.txt.\n"
        "Pass its folder: data.root=/path/to/LINEMOD.\n"
        "Without it, experiment=occlusion_synthetic runs the same multi-object pipeline on rendered scenes\n"
        "of the 4 built-in objects."
    ),
    "bop": (
        "A BOP dataset (lm, lmo, train_pbr or your own, docs/data.md): <root>/models/obj_000001.ply (mm),\n"
        "models/models_info.json, <root>/<split>/<scene>/rgb/, scene_camera.json, scene_gt.json, ...\n"
        "Pass its folder: data.root=/path/to/lm (and object=… with its obj_id)."
    ),
}
SYNTHETIC_HINT = (
    "No real data? `python train.py` trains on a synthetic dataset of a built-in object that it renders "
    "itself (data=synthetic, object=builtin_duck | builtin_drill | builtin_bracket | builtin_camera)."
)


def check_data(cfg: DictConfig) -> None:
    """Raise FileNotFoundError with the expected layout when a real-data config has no data folder,
    or when a synthetic config names an object that has neither a built-in nor a given mesh."""
    choice = _choice("data")
    root = cfg.data.get("root") if "root" in cfg.data else None
    if cfg.data.get("layout") == "synthetic":
        _check_synthetic_objects(cfg.data)
    if choice not in DATA_HELP:
        return
    if not root or not Path(str(root)).is_dir():
        what = "no data folder given (data.root=null)" if not root else f"data folder not found: {root}"
        raise FileNotFoundError(f"data={choice}: {what}.\n{DATA_HELP[choice]}\n{SYNTHETIC_HINT}")


def _check_synthetic_objects(data: DictConfig) -> None:
    meshes = (data.get("synthetic") or {}).get("meshes") or {}
    for name in data.get("objects") or []:
        if is_builtin(name) or meshes.get(name):
            continue
        raise FileNotFoundError(
            f"object {name!r} has no built-in mesh, so data=synthetic cannot render it "
            f"(built-in: {', '.join(available_objects())}, shape_<n>).\n"
            f"Real data: python train.py object={name} data=linemod data.root=/path/to/LINEMOD\n"
            f"{DATA_HELP['linemod']}\n"
            f"A synthetic stand-in from its CAD model: python train.py object={name} object.mesh=/path/to/{name}.ply "
            "(object.mesh in metres; data.synthetic.mesh_scale=0.001 for millimetres)."
        )


def _choice(group: str) -> str | None:
    if not HydraConfig.initialized():
        return None
    return HydraConfig.get().runtime.choices.get(group)


def instantiate_callbacks(cfg: DictConfig | None) -> list[pl.Callback]:
    """The ``callbacks`` group: a dict of named callback configs (None entries are skipped)."""
    return [instantiate(c) for c in (cfg or {}).values() if c is not None and "_target_" in c]


def instantiate_loggers(cfg: DictConfig) -> list:
    """The ``logger`` group. wandb: named after the run directory; in a multirun its jobs share the
    sweep directory's name as ``group`` unless ``logger.wandb.group`` is set."""
    loggers = []
    out = Path(cfg.paths.output_dir)
    for name, lcfg in (cfg.get("logger") or {}).items():
        if lcfg is None or "_target_" not in lcfg:
            continue
        extra: dict[str, Any] = {}
        if name == "wandb" and not has_module("wandb"):
            log.warning("logger=wandb: wandb is not installed, so this run logs to csv only "
                        "(pip install 'singleshot6d[wandb]' for the offline W&B run)")
            continue
        if name == "tensorboard" and not (has_module("tensorboard") or has_module("tensorboardX")):
            raise MissingExtraError("logger=tensorboard needs tensorboard: pip install 'singleshot6d[tensorboard]'")
        if name == "wandb":
            if lcfg.get("name") is None:
                extra["name"] = f"{out.parent.name}_{out.name}" if _is_multirun() else out.name
            if lcfg.get("group") is None and _is_multirun():
                extra["group"] = Path(HydraConfig.get().sweep.dir).name
            out.mkdir(parents=True, exist_ok=True)
        logger = instantiate(lcfg, **extra)
        if name == "wandb" and getattr(logger, "_wandb_init", {}).get("anonymous", "") is None:
            # Lightning passes anonymous=None, which wandb (≥0.19) warns about as a removed setting
            del logger._wandb_init["anonymous"]
        loggers.append(logger)
    return loggers


def close_loggers(loggers: list) -> None:
    """End the W&B runs of ``loggers``: Lightning leaves them open, and the next job of a multirun (same
    process) would otherwise write into this job's run."""
    for logger in loggers:
        if type(logger).__name__ == "WandbLogger" and getattr(logger, "_experiment", None) is not None:
            logger.experiment.finish()


def _is_multirun() -> bool:
    return HydraConfig.initialized() and str(HydraConfig.get().mode) == "RunMode.MULTIRUN"


def log_config(loggers: list, cfg: DictConfig, module: pl.LightningModule) -> None:
    """Send the resolved config and the parameter count to every logger."""
    params = OmegaConf.to_container(cfg, resolve=True)
    params["num_parameters"] = sum(p.numel() for p in module.parameters())
    for logger in loggers:
        logger.log_hyperparams(params)
