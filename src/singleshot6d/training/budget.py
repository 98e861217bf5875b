"""Training within a wall-clock budget: the run measures its own speed and sizes its schedule to fit.

``trainer.budget_minutes=M`` (:func:`singleshot6d.training.trainer.make_trainer`) adds :class:`TimeBudget`. After
``calibration_steps`` training steps (the first ``warmup_steps`` untimed) it knows the step rate of this
machine at this precision, and plans the number of epochs so that the remaining training steps and
validations end within M minutes of the start of training (data rendering and the final test are not
counted). ``trainer.max_epochs`` stays the most it trains: the budget only shortens a schedule that
would not fit. The plan sets, in proportion to the configured ``trainer.max_epochs``:

* ``trainer.max_epochs`` — the planned count: what fits, at most the configured count. Validation
  runs every ``check_val_every_n_epoch`` epochs and on the last planned epoch (the callback validates
  it whatever the period), so no part of the budget goes unused to reach a multiple of the period;
* the cosine schedule's ``T_max`` (``CosineAnnealingLR``; other schedulers are left as they are);
* the confidence-pretraining phase ``loss.pretrain_epochs`` (the same fraction of the run).

After every validation the plan is made again with the step rate measured since the last plan and
the mean validation time (the
cosine then ends at the new last epoch; the pretraining phase stays), so a machine that slows down
(another job) shortens the run instead of overrunning. Should it still run over, training stops when
the budget is spent. The plan and the time spent are stored in checkpoints: a run resumed with
``ckpt_path=last`` keeps both.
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


def validations(epochs: int, val_every: int) -> int:
    """Validations of an ``epochs``-epoch run: every ``val_every``-th epoch and the last one."""
    return math.ceil(epochs / max(1, int(val_every)))


def plan_epochs(remaining_s: float, steps_done: int, validations_done: int, steps_per_epoch: int,
                steps_per_second: float, seconds_per_validation: float, val_every: int) -> int:
    """The most total epochs E (at least 1) whose training steps and validations not yet done take at
    most ``remaining_s`` seconds.

    With E epochs the work left is ``E·steps_per_epoch − steps_done`` steps and
    :func:`validations` ``(E, val_every) − validations_done`` validations.
    """
    if steps_per_second <= 0 or steps_per_epoch <= 0:
        raise ValueError(f"need a positive step rate and epoch length, got {steps_per_second}, {steps_per_epoch}")
    epoch_s = steps_per_epoch / steps_per_second
    budget_s = remaining_s + steps_done / steps_per_second + validations_done * seconds_per_validation
    epochs = max(1, math.floor(budget_s / epoch_s))  # the training steps alone: an upper bound
    while epochs > 1 and epochs * epoch_s + validations(epochs, val_every) * seconds_per_validation > budget_s:
        epochs -= 1
    return epochs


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
        self.resumed = False  # a resumed run keeps the plan of its checkpoint
        self._spent_before = 0.0  # seconds of training before a resume
        self._start: float | None = None
        self._steps = 0  # training steps of this process
        self._timed: tuple[float, int, float] | None = None  # (clock, steps, validation s) when timing began
        self._validations, self._validation_s = 0, 0.0
        self._validation_start: float | None = None
        self._reference: tuple[int, int] = (1, 0)
        self._stopped = False
        self._val_every: int | None = None  # the configured check_val_every_n_epoch

    # -------------------------------------------------------------------- clock
    def elapsed(self) -> float:
        """Seconds of the budget spent (including before a resume)."""
        return self._spent_before + (clock() - self._start if self._start is not None else 0.0)

    def _step_rate(self) -> float:
        """Training steps per second since timing (re)started, validations excluded."""
        start, steps, validation_s = self._timed
        training_s = clock() - start - (self._validation_s - validation_s)
        return (self._steps - steps) / max(training_s, 1e-9)

    # -------------------------------------------------------------------- hooks
    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._reference = (int(trainer.max_epochs or 1), int(getattr(pl_module, "pretrain_epochs", 0)))
        self._start = clock()
        if self.resumed:
            self._apply(trainer, pl_module, self.plan, pretrain=True)
            log.info("time budget: resumed with the plan of %d epochs, %.1f of %.1f min spent",
                     self.plan.epochs, self._spent_before / 60, self.budget_s / 60)

    def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        # the last planned epoch is validated whatever the period (Lightning reads the period each epoch)
        if self._val_every is None:
            self._val_every = trainer.check_val_every_n_epoch
        last = self.plan is not None and trainer.current_epoch == self.plan.epochs - 1
        if self._val_every is not None:
            trainer.check_val_every_n_epoch = 1 if last else self._val_every

    def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, *args: Any) -> None:
        self._steps += 1
        if self._steps == self.warmup_steps and not self.resumed:
            self._timed = (clock(), self._steps, self._validation_s)
        elif self.plan is None and self._steps == self.warmup_steps + self.calibration_steps:
            rate = self._step_rate()
            val_s = (self._validation_s / self._validations if self._validations
                     else VALIDATION_STEP_COST * _validation_batches(trainer) / rate)
            self._replan(trainer, pl_module, rate, val_s)
        if not self._stopped and self.elapsed() > self.budget_s:
            self._stopped = trainer.should_stop = True
            trainer.fit_loop.min_epochs = 0  # Lightning would otherwise finish min_epochs first
            log.warning("time budget of %.1f min spent at epoch %d step %d: training stops here "
                        "(the machine ran slower than planned)", self.budget_s / 60, trainer.current_epoch,
                        trainer.global_step)

    def on_validation_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._validation_start = clock()

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if trainer.sanity_checking or self._validation_start is None:
            return
        self._validation_s += clock() - self._validation_start
        self._validations += 1
        if self.plan is not None and not self.resumed and self._steps > self._timed[1]:
            # the rate of the period since the last plan: a machine that slowed down shows at once
            rate = self._step_rate()
            self._timed = (clock(), self._steps, self._validation_s)
            self._replan(trainer, pl_module, rate, self._validation_s / self._validations)

    def state_dict(self) -> dict[str, Any]:
        return {"spent_s": self.elapsed(), "plan": asdict(self.plan) if self.plan is not None else None}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._spent_before = float(state_dict.get("spent_s", 0.0))
        plan = state_dict.get("plan")
        self.plan = Plan(**plan) if plan else None
        self.resumed = self.plan is not None

    # -------------------------------------------------------------------- planning
    def _replan(self, trainer: pl.Trainer, pl_module: pl.LightningModule, rate: float, val_s: float) -> None:
        steps_per_epoch = int(trainer.num_training_batches)
        epochs = plan_epochs(self.budget_s - self.elapsed(), self._steps, self._validations, steps_per_epoch,
                             rate, val_s, int(self._val_every or trainer.check_val_every_n_epoch or 1))
        ref_epochs, ref_pretrain = self._reference
        epochs = max(min(epochs, ref_epochs), trainer.current_epoch + 1)
        first, previous = self.plan is None, self.plan
        pretrain = scaled_pretrain(ref_pretrain, epochs, ref_epochs) if first else previous.pretrain_epochs
        self.plan = Plan(epochs, pretrain, rate, val_s)
        if not first and epochs == previous.epochs:
            return  # only the measured rates changed
        self._apply(trainer, pl_module, self.plan, pretrain=first)
        log.info("time budget %.1f min (%.1f spent): ≈ %d steps in %d epochs (confidence loss from epoch %d) at "
                 "%.2f steps/s, %.1f s per validation", self.budget_s / 60, self.elapsed() / 60,
                 epochs * steps_per_epoch, epochs, pretrain, rate, val_s)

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
