"""What the tasks share: the metrics of a run, the metrics file, the value for the sweeper."""
from __future__ import annotations

import json
import logging
import math
import sys
from pathlib import Path
from typing import Any, Callable

import lightning.pytorch as pl
import torch

from singleshot6d.data.check.training import DataCheckError

log = logging.getLogger(__name__)


def run_task(task: Callable[[Any], dict[str, Any]], cfg: Any) -> float | None:
    """What an entry point's ``main`` returns: ``task(cfg)``'s ``optimized_metric``. A failed data check
    (:class:`DataCheckError`: one line per problem) is printed to stderr and exits 1, no traceback."""
    try:
        metrics = task(cfg)
    except DataCheckError as err:
        print(err, file=sys.stderr)
        raise SystemExit(1) from None
    return optimized_value(metrics, cfg.get("optimized_metric"))


def scalar_metrics(trainer: pl.Trainer) -> dict[str, float]:
    return {k: float(v) for k, v in trainer.callback_metrics.items() if torch.as_tensor(v).numel() == 1}


def write_json(path: Path, data: dict) -> Path:
    """Write ``data`` as JSON; refuses to overwrite an existing file."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists: every run writes into a new directory")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, sort_keys=True, default=str) + "\n")
    return path


def optimized_value(metrics: dict[str, Any], name: str | None) -> float | None:
    """``metrics[name]`` for the hparams sweeper (NaN → -inf so a failed trial ranks last).

    A metric that was never logged (e.g. ``val/proj5_best`` when ``check_val_every_n_epoch`` exceeds
    ``max_epochs``, so no validation ran) gives a warning and None: the run itself succeeded.
    """
    if not name:
        return None
    if name not in metrics:
        log.warning("optimized_metric=%r was not logged in this run (no validation ran?); returning None. "
                    "Logged: %s", name, sorted(metrics))
        return None
    value = float(metrics[name])
    return value if math.isfinite(value) else -math.inf
