"""The evaluation task behind ``python eval.py``: a checkpoint (or darknet weights) on a test split.

Writes into the run directory: ``metrics.json`` (scalars), ``test_summary.json`` (per object: every
accuracy, the curves, mean/median errors), ``results.md`` (the table printed at the end),
``bop_results.csv`` (BOP format), ``plots/`` (accuracy vs threshold, precision-recall for several
classes) and ``images/test.png`` (overlays).
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

import lightning.pytorch as pl

from singleshot6d.model import load_darknet_weights
from singleshot6d.module import HEADLINE_METRICS, PoseModule
from singleshot6d.checkpoint import resolve_checkpoint
from singleshot6d.config import check_data, instantiate_loggers, log_config
from singleshot6d.tasks.common import scalar_metrics, write_json
from singleshot6d.trainer import make_trainer

log = logging.getLogger(__name__)

TABLE_COLUMNS = ("n", *HEADLINE_METRICS, "add30", "add50", "proj_err_median_px")


def load_module(cfg: DictConfig) -> tuple[PoseModule, str | None]:
    """The module to test: from ``ckpt_path`` (decode/evaluation/visualization from this config) or
    built from the config and loaded with the darknet ``weights``."""
    if bool(cfg.get("ckpt_path")) == bool(cfg.get("weights")):
        raise ValueError("eval.py needs exactly one of ckpt_path=<file.ckpt> or weights=<file.weights>")
    if cfg.get("weights"):
        module = instantiate(cfg.module)
        load_darknet_weights(module.net, cfg.weights)
        return module, None
    path = resolve_checkpoint(cfg.ckpt_path, Path(cfg.paths.log_dir) / cfg.get("train_task_name", "train"))
    m = OmegaConf.to_container(cfg.module, resolve=True)
    module = PoseModule.load_from_checkpoint(
        path, map_location="cpu", decode=m["decode"], evaluation=m["evaluation"], visualization=m["visualization"]
    )
    return module, path


def results_table(summary: dict) -> str:
    """Markdown table: one row per object and the mean (accuracies in %)."""
    rows = [("object", *TABLE_COLUMNS)]
    blocks = list(summary["objects"].items()) + ([("mean", summary["mean"])] if len(summary["objects"]) > 1 else [])
    for name, block in blocks:
        rows.append((name, *(_fmt(block.get(c)) for c in TABLE_COLUMNS)))
    lines = ["| " + " | ".join(r) + " |" for r in rows]
    lines.insert(1, "|" + "---|" * len(rows[0]))
    return "\n".join(lines)


def _fmt(value: Any) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.2f}"
    return str(value)


def evaluate(cfg: DictConfig) -> dict[str, Any]:
    """Test a model; returns the scalar metrics (also in ``<run dir>/metrics.json``)."""
    out = Path(cfg.paths.output_dir)
    pl.seed_everything(cfg.seed, workers=True)
    module, ckpt = load_module(cfg)
    check_data(cfg)
    datamodule = instantiate(cfg.data)
    loggers = instantiate_loggers(cfg)
    trainer = make_trainer(cfg.trainer, callbacks=[], logger=loggers or False, budget=False)
    log_config(loggers, cfg, module)
    trainer.test(module, datamodule=datamodule)
    metrics: dict[str, Any] = scalar_metrics(trainer)
    table = results_table(module.test_summary["poses"])
    (out / "results.md").write_text(table + "\n")
    print(table)
    metrics.update(checkpoint=ckpt, weights=cfg.get("weights"), output_dir=str(out))
    write_json(out / "metrics.json", metrics)
    return metrics
