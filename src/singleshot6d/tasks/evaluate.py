"""The evaluation task behind ``python eval.py``: a checkpoint (or darknet weights) on a test split.

Writes into the run directory: ``metrics.json`` (scalars), ``test_summary.json`` (per object: every
accuracy, the curves, mean/median errors), ``results.md`` (the table printed at the end),
``bop_results.csv`` (BOP format), ``plots/`` (accuracy vs threshold, precision-recall for several
classes) and ``images/test.png`` (overlays).

The network runs with ``backend`` (default ``auto``: the fastest on this machine, the rule of
:func:`singleshot6d.predict.auto.choose_backend`), so ``test/fps`` and the accuracies are those of what
``predict.py`` runs; ``backend=eager`` is the PyTorch network at the precision the training run tested
with (float32, or bf16 autocast where ``trainer.precision=auto`` takes it on the same machine).
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf, open_dict

import lightning.pytorch as pl

from singleshot6d.core.errors import ConfigError
from singleshot6d.model import load_darknet_weights
from singleshot6d.evaluation.run import HEADLINE_METRICS
from singleshot6d.training.module import PoseModule
from singleshot6d.model.checkpoint import Checkpoint
from singleshot6d.model.runs import resolve_checkpoint
from singleshot6d.model.yolo import resolve_input_size
from singleshot6d.predict.auto import backend_name, build_backend
from singleshot6d.tasks.data_help import check_data
from singleshot6d.training.loggers import close_loggers, instantiate_loggers, log_config
from singleshot6d.tasks.common import scalar_metrics, write_json
from singleshot6d.training.trainer import make_trainer, quiet_third_party

log = logging.getLogger(__name__)

TABLE_COLUMNS = ("n", *HEADLINE_METRICS, "add30", "add50", "proj_err_median_px")
#: Data arguments of how to load, not what: the eval config's own values (batch 1 in the resolution sweep).
LOADER_KEYS = ("loader", "seed")


def checkpoint_path(cfg: DictConfig) -> str | None:
    """The checkpoint to test (``ckpt_path``, resolved), None for darknet ``weights``."""
    if bool(cfg.get("ckpt_path")) == bool(cfg.get("weights")):
        raise ConfigError("eval.py needs exactly one of ckpt_path=<file.ckpt> or weights=<file.weights>")
    if cfg.get("weights"):
        return None
    return resolve_checkpoint(cfg.ckpt_path, search_dir(cfg))


def search_dir(cfg: DictConfig) -> Path:
    """Where ``ckpt_path=best|last`` look: ``paths.log_dir``, or its ``<train_task_name>/`` when given."""
    task = cfg.get("train_task_name")
    return Path(cfg.paths.log_dir) / task if task else Path(cfg.paths.log_dir)


def load_module(cfg: DictConfig, ckpt: str | None, backend=None) -> PoseModule:
    """The module to test: from ``ckpt`` (decode/evaluation/visualization from this config) or built
    from the config and loaded with the darknet ``weights``; ``backend``: :func:`backend_factory`."""
    if ckpt is None:
        module = instantiate(cfg.module)
        load_darknet_weights(module.net, cfg.weights)
        return module
    m = OmegaConf.to_container(cfg.module, resolve=True)
    return PoseModule.load_from_checkpoint(
        ckpt, map_location="cpu", decode=m["decode"], evaluation=m["evaluation"], visualization=m["visualization"],
        backend=backend,
    )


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


def _task_overrides() -> list[str]:
    return list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []


def data_config(cfg: DictConfig, stored: dict | None) -> tuple[DictConfig, str]:
    """The data to test on and where it came from.

    A checkpoint of a training run stores its datamodule arguments (Lightning's
    ``datamodule_hyper_parameters``): they are the default, so ``eval.py ckpt_path=…`` tests the data the
    run trained and tested on. Every ``data.*`` override on the command line still wins, ``data=…`` (or
    ``experiment=…``, or ``data_from_checkpoint=false``) takes this config's data instead, and
    :data:`LOADER_KEYS` always come from this config. ``stored``: the checkpoint's data settings
    (:attr:`~singleshot6d.model.checkpoint.Checkpoint.data`), None for darknet weights (``{}`` when
    the checkpoint stores none).
    """
    overrides = _task_overrides()
    keys = [o.partition("=")[0] for o in overrides]
    if stored is None or not cfg.get("data_from_checkpoint", True):
        return cfg.data, "this config"
    if any(k.lstrip("+~") in ("data", "experiment") for k in keys):
        return cfg.data, "this config (data= given)"
    if not stored:
        return cfg.data, "this config (the checkpoint stores no data settings)"
    data = OmegaConf.create({k: v for k, v in stored.items() if k not in LOADER_KEYS})
    with open_dict(data):
        data["_target_"] = cfg.data["_target_"]
        data["_convert_"] = "all"
        for k in LOADER_KEYS:
            if k in cfg.data:
                data[k] = cfg.data[k]
        given = []
        for key in keys:
            name = key.lstrip("+~")
            if not name.startswith("data."):
                continue
            given.append(name)
            if key.startswith("~"):
                OmegaConf.update(data, name[5:], None, merge=False)
            else:
                OmegaConf.update(data, name[5:], OmegaConf.select(cfg, name), merge=False)
    return data, "the checkpoint's training run" + (f", with {', '.join(given)} from the command line" if given else "")


def backend_factory(cfg: DictConfig, ckpt: str | None, input_size: int, device: str):
    """What the test runs the network with (``cfg.backend``, one of
    :data:`singleshot6d.predict.auto.BACKENDS`): a factory ``(network, spec) → backend`` for
    :class:`PoseModule`, None for the network itself. darknet ``weights=`` run eager (the other
    backends key their models by checkpoint)."""
    name = backend_name(cfg)
    if ckpt is None:
        if name not in ("auto", "eager"):
            raise ValueError(f"backend={name} needs ckpt_path= (weights= runs eager PyTorch)")
        return None
    if name == "eager":
        return None

    def build(net, spec):
        backend = build_backend(name, net, spec, input_size, ckpt, cfg.get("cache_dir"), device=device,
                                fast_dtype=str(cfg.get("fast_dtype", "auto")), threads=cfg.get("threads"))
        return None if backend.name == "eager" else backend  # eager: the module's own network

    return build


def evaluate(cfg: DictConfig) -> dict[str, Any]:
    """Test a model; returns the scalar metrics (also in ``<run dir>/metrics.json``)."""
    out = Path(cfg.paths.output_dir)
    quiet_third_party()
    ckpt = checkpoint_path(cfg)
    data, origin = data_config(cfg, None if ckpt is None else Checkpoint(ckpt).data or {})
    with open_dict(cfg):
        cfg.data = data
    input_size = resolve_input_size(None, data.get("test_size"), data.get("input_size"))
    log.info("checkpoint: %s", ckpt or f"darknet weights {cfg.weights}")
    log.info("data: %s layout, root %s, %s split at %s px (from %s)", data.layout, data.root,
             data.get("test_split") or "test", input_size, origin)
    if data.get("camera") is not None:
        log.info("camera: %s (from %s)", OmegaConf.to_container(data.camera) if OmegaConf.is_config(data.camera)
                 else data.camera, origin)
    pl.seed_everything(cfg.seed, workers=True)
    check_data(cfg)
    datamodule = instantiate(cfg.data)
    datamodule.setup("test")
    log.info("images: %d", len(datamodule.records["test"]))
    loggers = instantiate_loggers(cfg)
    trainer = make_trainer(cfg.trainer, callbacks=[], logger=loggers or False, budget=False)
    module = load_module(cfg, ckpt, backend_factory(cfg, ckpt, input_size, trainer.strategy.root_device.type))
    try:
        log_config(loggers, cfg, module)
        trainer.test(module, datamodule=datamodule)
    finally:
        close_loggers(loggers)
    metrics: dict[str, Any] = scalar_metrics(trainer)
    table = results_table(module.test_summary["poses"])
    (out / "results.md").write_text(table + "\n")
    print(table)
    backend = "eager" if module.runner is None else module.runner.name
    log.info("network: backend %s", backend)
    metrics.update(checkpoint=ckpt, weights=cfg.get("weights"), backend=backend, output_dir=str(out))
    write_json(out / "metrics.json", metrics)
    return metrics
