"""The training task behind ``python train.py``: compose → instantiate → fit → test → metrics JSON."""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
from hydra.utils import instantiate
from omegaconf import DictConfig

from singleshot6d.model.checkpoint import resolve_checkpoint
from singleshot6d.tasks.data_help import check_data
from singleshot6d.training.loggers import close_loggers, instantiate_callbacks, instantiate_loggers, log_config
from singleshot6d.tasks.common import scalar_metrics, write_json
from singleshot6d.training.trainer import make_trainer, quiet_third_party

log = logging.getLogger(__name__)


def train(cfg: DictConfig) -> dict[str, Any]:
    """Train (unless ``train=false``) and test the best checkpoint; returns the metrics written to
    ``<run dir>/metrics.json`` (plus ``best_checkpoint`` and ``resumed_from``)."""
    out = Path(cfg.paths.output_dir)
    quiet_third_party()
    if (out / "checkpoints").exists() and any((out / "checkpoints").iterdir()):
        raise FileExistsError(f"{out} already holds checkpoints of another run; choose a new hydra.run.dir")
    pl.seed_everything(cfg.seed, workers=True)
    resume = resolve_checkpoint(cfg.get("ckpt_path"), Path(cfg.paths.log_dir) / cfg.task_name, exclude=out)
    check_data(cfg)
    datamodule = instantiate(cfg.data)
    module = instantiate(cfg.module)
    loggers = instantiate_loggers(cfg)
    trainer = make_trainer(cfg.trainer, callbacks=instantiate_callbacks(cfg.get("callbacks")), logger=loggers or False)
    try:
        log_config(loggers, cfg, module)
        if cfg.get("train", True):
            trainer.fit(module, datamodule=datamodule, ckpt_path=resume)
        metrics: dict[str, Any] = scalar_metrics(trainer)
        best = trainer.checkpoint_callback.best_model_path if trainer.checkpoint_callback else ""
        if cfg.get("test", True):
            trainer.test(module, datamodule=datamodule, ckpt_path=best or None)
            metrics.update(scalar_metrics(trainer))
    finally:
        close_loggers(loggers)
    metrics.update(best_checkpoint=best or None, resumed_from=resume, output_dir=str(out))
    if trainer.is_global_zero:  # under DDP every rank has the same (gathered) metrics; one writes them
        write_json(out / "metrics.json", metrics)
        log.info("metrics: %s", out / "metrics.json")
    return metrics
