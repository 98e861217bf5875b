"""The Lightning ``Trainer`` of the train and eval tasks, from the ``trainer/`` config group.

Two keys of that group are not ``Trainer`` arguments and are resolved here, in one place:

* ``precision: auto`` becomes bf16-mixed or 32 by the hardware probe
  (:func:`singleshot6d.core.hardware.choose_precision`); the choice and its reason are logged once.
* ``budget_minutes`` (null = train for ``max_epochs``) adds a :class:`singleshot6d.training.budget.TimeBudget`
  callback that fits the schedule into that many minutes of training.

Both tasks get one progress-bar style (tqdm; Lightning would pick Rich where it is installed and no
bar is configured) and a model summary without the FLOPs column (0 without an example input), and
Lightning's install tips and a torch-version deprecation warning inside Lightning are filtered out
(:func:`quiet_third_party`).
"""
from __future__ import annotations

import logging
import warnings
from typing import Any

import lightning.pytorch as pl
from lightning.pytorch.callbacks import ModelSummary, ProgressBar, TQDMProgressBar
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from singleshot6d.training.budget import TimeBudget
from singleshot6d.core.errors import ConfigError
from singleshot6d.core.hardware import choose_precision

log = logging.getLogger(__name__)

#: Keys of the ``trainer`` group that this module consumes (not passed to ``Trainer``).
EXTRA_KEYS = ("budget_minutes", "budget_calibration_steps")


def make_trainer(cfg: DictConfig, callbacks: list[pl.Callback], logger: Any, budget: bool = True) -> pl.Trainer:
    """``Trainer`` from the ``trainer`` config ``cfg`` with ``precision`` resolved and, when ``budget``
    and ``cfg.budget_minutes`` are set, a :class:`TimeBudget` callback appended to ``callbacks``."""
    kwargs = OmegaConf.to_container(cfg, resolve=True)
    extra = {k: kwargs.pop(k, None) for k in EXTRA_KEYS}
    precision, reason = choose_precision(kwargs.get("precision", 32), kwargs.get("accelerator", "auto"))
    log.info("precision %s: %s", precision, reason)
    kwargs["precision"] = precision
    callbacks = list(callbacks)
    quiet_third_party()
    if kwargs.get("enable_progress_bar", True) and not any(isinstance(c, ProgressBar) for c in callbacks):
        callbacks.append(TQDMProgressBar())
    if kwargs.get("enable_model_summary", True) and not any(isinstance(c, ModelSummary) for c in callbacks):
        callbacks.append(SummaryWithoutFlops())
        kwargs["enable_model_summary"] = False  # no default summary (and no "already configured" notice)
    if budget and extra["budget_minutes"] is not None:
        if float(extra["budget_minutes"]) <= 0:
            raise ConfigError(f"trainer.budget_minutes={extra['budget_minutes']}: minutes of training, must be "
                              "positive (null: train for trainer.max_epochs)")
        steps = extra["budget_calibration_steps"]  # None: TimeBudget's own default
        callbacks.append(TimeBudget(float(extra["budget_minutes"]), **({} if steps is None else
                                                                        {"calibration_steps": int(steps)})))
    return instantiate(kwargs, callbacks=callbacks, logger=logger, _convert_="all")


class SummaryWithoutFlops(ModelSummary):
    """Lightning's model summary without the FLOPs column and the ``Total FLOPs: 0`` line (Lightning
    counts FLOPs only with an ``example_input_array``, which PoseModule has not: the input size varies)."""

    @staticmethod
    def summarize(summary_data, total_parameters, trainable_parameters, model_size, total_training_modes,
                  total_flops, **summarize_kwargs) -> None:
        from lightning.pytorch.utilities.model_summary.model_summary import _format_summary_table

        table = _format_summary_table(total_parameters, trainable_parameters, model_size, total_training_modes,
                                      total_flops, *[column for column in summary_data if column[0] != "FLOPs"])
        logging.getLogger("lightning.pytorch.callbacks.model_summary").info(
            "\n" + "\n".join(line for line in table.splitlines() if "total flops" not in line.lower()))


class _DropTips(logging.Filter):
    """Lightning's "💡 Tip: … try installing litlogger / litmodels" advertisements."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("💡 Tip")


_TIPS = _DropTips()


def quiet_third_party() -> None:
    """Filter Lightning's install tips and its ``isinstance(treespec, LeafSpec)`` deprecation warning
    (Lightning's own call into torch's pytree; nothing a user can change), and print Lightning's messages
    once, through the application's logging set-up (Hydra's) when there is one. Idempotent."""
    for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero",
                 "lightning_utilities.core.rank_zero"):
        logger = logging.getLogger(name)
        if _TIPS not in logger.filters:
            logger.addFilter(_TIPS)
    warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\)")
    if logging.getLogger().handlers:  # Hydra's handlers: Lightning's own would print every line twice
        for name in ("lightning", "lightning.pytorch", "lightning.fabric"):
            logging.getLogger(name).handlers.clear()
