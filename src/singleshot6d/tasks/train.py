"""The training task behind ``python train.py``: compose → instantiate → fit → test → metrics JSON."""
from __future__ import annotations

import logging
import shlex
import sys
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from lightning.pytorch.utilities.exceptions import SIGTERMException
from omegaconf import DictConfig, OmegaConf

from singleshot6d.model.runs import check_fits, config_identity, resolve_checkpoint
from singleshot6d.tasks.data_help import check_data
from singleshot6d.training.resume import InterruptCheckpoint, ResumeInsideEpoch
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
    identity = config_identity(OmegaConf.to_container(cfg, resolve=False))
    resume = resolve_checkpoint(cfg.get("ckpt_path"), Path(cfg.paths.log_dir), exclude=out, identity=identity,
                                prefer="last")
    check_data(cfg)
    datamodule = instantiate(cfg.data)
    module = instantiate(cfg.module)
    if resume:
        check_fits(resume, module.state_dict())
    loggers = instantiate_loggers(cfg)
    callbacks = [*instantiate_callbacks(cfg.get("callbacks")), ResumeInsideEpoch(),
                 InterruptCheckpoint(out / "checkpoints/last.ckpt", resume_command())]
    trainer = make_trainer(cfg.trainer, callbacks=callbacks, logger=loggers or False)
    try:
        log_config(loggers, cfg, module)
        if cfg.get("train", True):
            try:
                trainer.fit(module, datamodule=datamodule, ckpt_path=resume)
            except SIGTERMException:  # Ctrl-C or SIGTERM: InterruptCheckpoint wrote the checkpoint
                sys.exit(1)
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


def resume_command() -> str:
    """``python train.py <this run's overrides>`` without ``ckpt_path=`` and ``hydra.run.dir=`` (a
    resumed run writes into a new folder)."""
    given = HydraConfig.get().overrides.task if HydraConfig.initialized() else []
    kept = [o for o in given if not o.split("=", 1)[0].lstrip("+~") in ("ckpt_path", "hydra.run.dir")]
    return " ".join(["python train.py", *map(shlex.quote, kept)])
