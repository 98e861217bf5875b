"""Training within a wall-clock budget: the run measures its own speed and sizes its schedule to fit.

``trainer.budget_minutes=M`` (:func:`singleshot6d.trainer.make_trainer`) adds :class:`TimeBudget`. After
``calibration_steps`` training steps (the first ``warmup_steps`` untimed) it knows the step rate of this
machine at this precision, and plans the number of epochs so that the remaining training steps and
validations end within M minutes of the start of training (data rendering and the final test are not
counted). ``trainer.max_epochs`` stays the most it trains: the budget only shortens a schedule that
would not fit. The plan sets, in proportion to the configured ``trainer.max_epochs``:

* ``trainer.max_epochs`` — the planned count: what fits, a multiple of ``check_val_every_n_epoch`` so
  the last epoch is validated, and at most the configured count;
* the cosine schedule's ``T_max`` (``CosineAnnealingLR``; other schedulers are left as they are);
* the confidence-pretraining phase ``loss.pretrain_epochs`` (the same fraction of the run).

The plan is made again once after the first validation, whose measured duration replaces the estimate.
It is stored in checkpoints, so a run resumed with ``ckpt_path=last`` keeps it and the time already
spent. If the machine slows down later (another job), training stops when the budget is spent.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import lightning.pytorch as pl
from torch.optim.lr_scheduler import CosineAnnealingLR

log = logging.getLogger(__name__)

#: The clock of the budget (seconds, monotonic); tests replace it with a fake one.
clock = time.monotonic
#: Validation time per validation batch as a multiple of one training step, before one is measured
#: (forward only, plus decoding, PnP and metrics).
VALIDATION_STEP_COST = 0.6


@dataclass
class Plan:
    """A training plan. ``epochs``: total epochs; ``pretrain_epochs``: epochs without confidence loss;
    ``steps_per_second``: measured training rate; ``seconds_per_validation``: measured or estimated."""

    epochs: int
    pretrain_epochs: int
    steps_per_second: float
    seconds_per_validation: float
    measured_validation: bool = False


def plan_epochs(remaining_s: float, steps_done: int, validations_done: int, steps_per_epoch: int,
                steps_per_second: float, seconds_per_validation: float, val_every: int) -> int:
    """Total epochs (a multiple of ``val_every``, at least one validation period) whose training steps
    and validations not yet done take at most ``remaining_s`` seconds.

    With E epochs the work left is ``E·steps_per_epoch − steps_done`` steps and
    ``E/val_every − validations_done`` validations.
    """
    if steps_per_second <= 0 or steps_per_epoch <= 0:
        raise ValueError(f"need a positive step rate and epoch length, got {steps_per_second}, {steps_per_epoch}")
    val_every = max(1, int(val_every))
    period_s = val_every * steps_per_epoch / steps_per_second + seconds_per_validation  # one validation period
    done_s = steps_done / steps_per_second + validations_done * seconds_per_validation
    periods = math.floor((remaining_s + done_s) / period_s)
    return max(1, periods) * val_every


def scaled_pretrain(pretrain_epochs: int, epochs: int, reference_epochs: int) -> int:
    """The confidence-pretraining phase scaled from ``reference_epochs`` to ``epochs`` (≥ 1 if it was)."""
    if pretrain_epochs <= 0:
        return 0
    return max(1, min(epochs - 1, round(pretrain_epochs * epochs / max(1, reference_epochs))))


class TimeBudget(pl.Callback):
    """Fits the training schedule into ``minutes`` of wall-clock training (see the module docstring).

    Args:
        minutes: the budget, from the first training step to the end of the last validation.
        calibration_steps: timed training steps before the plan is made.
        warmup_steps: untimed steps before them (the first steps of a process are slower).
    """

    def __init__(self, minutes: float, calibration_steps: int = 30, warmup_steps: int = 5) -> None:
        if minutes <= 0:
            raise ValueError(f"trainer.budget_minutes must be positive, got {minutes}")
        self.budget_s = 60.0 * float(minutes)
        self.calibration_steps, self.warmup_steps = int(calibration_steps), int(warmup_steps)
        self.plan: Plan | None = None
        self._spent_before = 0.0  # seconds of training before a resume
        self._start: float | None = None
        self._steps = 0  # training steps of this process
        self._calibration: tuple[float, float] | None = None  # (clock, validation seconds) at its start
        self._validations, self._validation_s, self._last_validation_s = 0, 0.0, None
        self._validation_start: float | None = None
        self._reference: tuple[int, int] = (1, 0)
        self._stopped = False

    # -------------------------------------------------------------------- clock
    def elapsed(self) -> float:
        """Seconds of the budget spent (including before a resume)."""
        return self._spent_before + (clock() - self._start if self._start is not None else 0.0)

    # -------------------------------------------------------------------- hooks
    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._reference = (int(trainer.max_epochs or 1), int(getattr(pl_module, "pretrain_epochs", 0)))
        self._start = clock()
        if self.plan is not None:  # resumed: keep the plan
            self._apply(trainer, pl_module, self.plan, pretrain=True)
            log.info("time budget: resumed with the plan of %d epochs, %.1f of %.1f min spent",
                     self.plan.epochs, self._spent_before / 60, self.budget_s / 60)

    def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, *args: Any) -> None:
        self._steps += 1
        if self._steps == self.warmup_steps:
            self._calibration = (clock(), self._validation_s)
        elif self.plan is None and self._steps == self.warmup_steps + self.calibration_steps:
            start, validation_before = self._calibration
            training_s = clock() - start - (self._validation_s - validation_before)
            rate = self.calibration_steps / max(training_s, 1e-9)
            measured = self._last_validation_s is not None
            val_s = self._last_validation_s if measured else VALIDATION_STEP_COST * _validation_batches(trainer) / rate
            self._replan(trainer, pl_module, rate, val_s, measured)
        if not self._stopped and self.elapsed() > self.budget_s:
            self._stopped = trainer.should_stop = True
            log.warning("time budget of %.1f min spent at epoch %d step %d: training stops here "
                        "(the machine ran slower than when the plan was made)",
                        self.budget_s / 60, trainer.current_epoch, trainer.global_step)

    def on_validation_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._validation_start = clock()

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if trainer.sanity_checking or self._validation_start is None:
            return
        self._last_validation_s = clock() - self._validation_start
        self._validation_s += self._last_validation_s
        self._validations += 1
        if self.plan is not None and not self.plan.measured_validation:
            self._replan(trainer, pl_module, self.plan.steps_per_second, self._last_validation_s, measured=True)

    def state_dict(self) -> dict[str, Any]:
        return {"budget_s": self.budget_s, "spent_s": self.elapsed(),
                "plan": asdict(self.plan) if self.plan is not None else None}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._spent_before = float(state_dict.get("spent_s", 0.0))
        plan = state_dict.get("plan")
        self.plan = Plan(**plan) if plan else None
        if self.plan is not None:
            self.plan.measured_validation = True  # a resumed run does not re-plan

    # -------------------------------------------------------------------- planning
    def _replan(self, trainer: pl.Trainer, pl_module: pl.LightningModule, rate: float, val_s: float,
                measured: bool) -> None:
        epochs = plan_epochs(self.budget_s - self.elapsed(), self._steps, self._validations,
                             int(trainer.num_training_batches), rate, val_s, int(trainer.check_val_every_n_epoch or 1))
        ref_epochs, ref_pretrain = self._reference
        epochs = max(min(epochs, ref_epochs), trainer.current_epoch + 1)
        first = self.plan is None
        pretrain = scaled_pretrain(ref_pretrain, epochs, ref_epochs) if first else self.plan.pretrain_epochs
        self.plan = Plan(epochs, pretrain, rate, val_s, measured)
        self._apply(trainer, pl_module, self.plan, pretrain=first)
        steps = epochs * int(trainer.num_training_batches)
        log.info("time budget %.1f min: ≈ %d steps in %d epochs (confidence loss from epoch %d) at %.2f steps/s, "
                 "%.1f s per validation (%s)", self.budget_s / 60, steps, epochs, pretrain, rate, val_s,
                 "measured" if measured else "estimated")

    @staticmethod
    def _apply(trainer: pl.Trainer, pl_module: pl.LightningModule, plan: Plan, pretrain: bool) -> None:
        trainer.fit_loop.max_epochs = plan.epochs
        if pretrain and hasattr(pl_module, "pretrain_epochs"):
            pl_module.pretrain_epochs = plan.pretrain_epochs
        for config in trainer.lr_scheduler_configs:
            if isinstance(config.scheduler, CosineAnnealingLR):
                per = int(trainer.num_training_batches) if config.interval == "step" else 1
                config.scheduler.T_max = plan.epochs * per
            else:
                log.warning("time budget: %s is not rescaled to the planned %d epochs",
                            type(config.scheduler).__name__, plan.epochs)


def _validation_batches(trainer: pl.Trainer) -> int:
    """Batches of one validation: Lightning's count once the loader is set up, else the datamodule's
    loader length (capped by an integer ``limit_val_batches``)."""
    batches = trainer.num_val_batches
    count = int(sum(batches)) if isinstance(batches, (list, tuple)) else int(batches or 0)
    if count or trainer.datamodule is None:
        return count
    try:
        count = len(trainer.datamodule.val_dataloader())
    except (TypeError, NotImplementedError, AttributeError):
        return 0
    limit = trainer.limit_val_batches
    return min(count, limit) if isinstance(limit, int) else round(count * float(limit))
