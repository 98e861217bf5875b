"""The Lightning ``Trainer`` of the train and eval tasks, from the ``trainer/`` config group.

Two keys of that group are not ``Trainer`` arguments and are resolved here, in one place:

* ``precision: auto`` becomes bf16-mixed or 32 by the hardware probe
  (:func:`singleshot6d.hardware.choose_precision`); the choice and its reason are logged once.
* ``budget_minutes`` (null = train for ``max_epochs``) adds a :class:`singleshot6d.budget.TimeBudget`
  callback that fits the schedule into that many minutes of training.
"""
from __future__ import annotations

import logging
from typing import Any

import lightning.pytorch as pl
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from singleshot6d.budget import TimeBudget
from singleshot6d.hardware import choose_precision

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
    if budget and extra["budget_minutes"] is not None:
        callbacks.append(TimeBudget(float(extra["budget_minutes"]),
                                    calibration_steps=int(extra["budget_calibration_steps"] or 30)))
    return instantiate(kwargs, callbacks=callbacks, logger=logger, _convert_="all")
