"""The ``logger`` and ``callbacks`` config groups (instantiated, named for multiruns, closed, sent the
resolved config) and what the module sends them besides scalars: images and tables, per logger type."""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import numpy as np
import yaml
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from singleshot6d.core.errors import MissingExtraError, has_module

log = logging.getLogger(__name__)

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
    process) would otherwise write into this job's run. Each run's ``files/`` folder gets its
    ``config.yaml`` and ``wandb-summary.json`` first (:func:`write_wandb_files`)."""
    for logger in loggers:
        if type(logger).__name__ == "WandbLogger" and getattr(logger, "_experiment", None) is not None:
            write_wandb_files(logger.experiment)
            logger.experiment.finish()


def write_wandb_files(run) -> tuple[Path, Path]:
    """``config.yaml`` (W&B's layout: ``key: {value: …}``) and ``wandb-summary.json`` (the last value of
    every logged key) of a W&B ``run`` in its ``files/`` folder, readable before an offline run is
    synced (offline, wandb keeps both only inside its ``.wandb`` file)."""
    files = Path(run.dir)
    config = files / "config.yaml"
    values = json.loads(json.dumps(dict(run.config), default=str))  # plain YAML types only
    config.write_text(yaml.safe_dump({k: {"value": v} for k, v in values.items()}, sort_keys=False))
    summary = files / "wandb-summary.json"
    summary.write_text(json.dumps(dict(run.summary.items()), default=str, indent=1))
    return config, summary


def _is_multirun() -> bool:
    return HydraConfig.initialized() and str(HydraConfig.get().mode) == "RunMode.MULTIRUN"


def log_config(loggers: list, cfg: DictConfig, module: pl.LightningModule) -> None:
    """Send the resolved config and the parameter count to every logger."""
    params = OmegaConf.to_container(cfg, resolve=True)
    params["num_parameters"] = sum(p.numel() for p in module.parameters())
    for logger in loggers:
        logger.log_hyperparams(params)


def log_image(loggers: list, key: str, image: np.ndarray, step: int) -> None:
    """Send an RGB uint8 image (H,W,3) to the loggers that take images (wandb, TensorBoard)."""
    from lightning.pytorch.loggers import TensorBoardLogger, WandbLogger

    for logger in loggers:
        if isinstance(logger, WandbLogger):
            logger.log_image(key=key, images=[image], step=step)
        elif isinstance(logger, TensorBoardLogger):
            logger.experiment.add_image(key, image, step, dataformats="HWC")


def log_table(loggers: list, key: str, columns: list[str], rows: list[list], step: int) -> None:
    """A table to the W&B loggers (offline runs included); nothing without rows."""
    from lightning.pytorch.loggers import WandbLogger

    for logger in loggers:
        if isinstance(logger, WandbLogger) and rows:
            logger.log_table(key=key, columns=columns, data=rows, step=step)
