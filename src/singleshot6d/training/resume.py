"""Checkpoint callbacks whose best-model tracking survives a resume (``ckpt_path=last``).

Every run writes into its own new directory (conf/hydra/default.yaml), so a resumed run's
``ModelCheckpoint`` has another ``dirpath`` than the one stored in ``last.ckpt``, and Lightning then
drops ``best_model_score`` and the top-k record ("The dirpath has changed ..."): the first epoch after
the resume became "best", and ``train()`` tested that checkpoint even when the pre-crash best was
better. :class:`ResumableModelCheckpoint` instead copies the recorded best checkpoint(s) into the new
run's checkpoint folder (atomically) and restores the record with the copies' paths.

It also keeps a superseded best checkpoint on disk until the next training epoch starts, i.e. until
the ``last.ckpt`` written after the new best no longer refers to it: a run killed between saving a
new best and writing ``last.ckpt`` (Lightning deletes the old best right after saving the new one)
would otherwise resume with a record whose best file is gone. ``every_n_train_steps=N`` rewrites
``last.ckpt`` every N optimizer steps as well as at every epoch's end.

:class:`ResumeInsideEpoch` makes a run resumed from a checkpoint written inside an epoch train on
the rest of that epoch's batches (Lightning restarts a loader that keeps no state at its first batch).
:class:`InterruptCheckpoint` makes Ctrl-C and SIGTERM stop the run after the current batch, write
``last.ckpt`` of that point and print the command that resumes it.
"""
from __future__ import annotations

import logging
import os
import shutil
import signal
import tempfile
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.utilities.exceptions import SIGTERMException

log = logging.getLogger(__name__)


class ResumableModelCheckpoint(ModelCheckpoint):
    """``ModelCheckpoint`` (same arguments) with the resume and deletion behaviour of the module doc."""

    def __init__(self, *args: Any, every_n_train_steps: int | None = None, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._every_n_train_steps = int(every_n_train_steps or 0)  # beside the per-epoch save
        self._superseded: list[str] = []

    def on_train_batch_end(self, trainer: Any, pl_module: Any, *args: Any, **kwargs: Any) -> None:
        if not trainer.is_last_batch:  # the epoch's end writes that one, after its validation
            super().on_train_batch_end(trainer, pl_module, *args, **kwargs)

    # ------------------------------------------------------------------ resume
    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        old_dir = state_dict.get("dirpath", self.dirpath)
        if self.dirpath is None or old_dir == self.dirpath:
            super().load_state_dict(state_dict)
            return
        state = dict(state_dict, dirpath=self.dirpath)
        if self.monitor is None:  # last.ckpt: nothing to keep, it is rewritten every epoch
            state.update(best_model_path="", kth_best_model_path="", best_k_models={}, last_model_path="")
            super().load_state_dict(state)
            return
        moved = {}
        for path in state_dict.get("best_k_models", {}):
            copy = self._adopt(path)
            if copy:
                moved[path] = copy
        state["best_k_models"] = {moved[p]: s for p, s in state_dict.get("best_k_models", {}).items() if p in moved}
        for key in ("best_model_path", "kth_best_model_path"):
            path = state_dict.get(key) or ""
            state[key] = moved.get(path) or (self._adopt(path) if path else "")
        state["last_model_path"] = ""
        if state_dict.get("best_model_path") and not state["best_model_path"]:
            state["best_model_score"] = None  # the record without its file: start afresh, said once
        super().load_state_dict(state)
        if state["best_model_path"]:
            log.info("resume: the best checkpoint so far (%s = %s) copied from %s to %s", self.monitor,
                     _value(state["best_model_score"]), old_dir, state["best_model_path"])

    def _adopt(self, path: str) -> str:
        """Copy checkpoint ``path`` of the earlier run into this run's folder; its new path, or '' (and a
        warning) when the file is gone."""
        source = Path(path)
        if not source.is_file():
            log.warning("resume: the recorded checkpoint %s no longer exists; best-model tracking restarts", path)
            return ""
        target = Path(self.dirpath) / source.name
        if not target.is_file():
            target.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
            os.close(fd)
            try:
                shutil.copyfile(source, tmp)
                os.replace(tmp, target)  # atomic: a kill during the copy leaves no partial checkpoint
            finally:
                if os.path.exists(tmp):
                    os.remove(tmp)
        return str(target)

    # ------------------------------------------------------------------ deferred deletion
    def _remove_checkpoint(self, trainer: Any, filepath: str) -> None:
        if self.monitor is None:
            super()._remove_checkpoint(trainer, filepath)
        else:
            self._superseded.append(filepath)

    def _remove_superseded(self, trainer: Any) -> None:
        keep = set(self.best_k_models) | {self.best_model_path}
        for path in self._superseded:
            if path not in keep:
                super()._remove_checkpoint(trainer, path)
        self._superseded = []

    def on_train_epoch_start(self, trainer: Any, pl_module: Any) -> None:
        self._remove_superseded(trainer)

    def on_train_end(self, trainer: Any, pl_module: Any) -> None:
        super().on_train_end(trainer, pl_module)
        self._remove_superseded(trainer)


class ResumeInsideEpoch(pl.Callback):
    """On a resume inside an epoch, tells the training loader's batch sampler (``resume_at``, as
    :class:`~singleshot6d.data.batch.MultiScaleBatchSampler` has) how many of the epoch's batches
    the checkpoint had trained on."""

    def on_train_start(self, trainer: Any, pl_module: Any) -> None:
        done = trainer.fit_loop.epoch_loop.batch_progress.current.processed  # the steps in the weights
        sampler = getattr(trainer.train_dataloader, "batch_sampler", None)
        if trainer.fit_loop.restarted_mid_epoch and done and hasattr(sampler, "resume_at"):
            sampler.resume_at(done)
            log.info("resume inside epoch %d: its first %d batches done, the rest follow", trainer.current_epoch, done)


class InterruptCheckpoint(pl.Callback):
    """Ctrl-C (SIGINT) or SIGTERM during ``fit``: the run stops after the current training batch (a
    second Ctrl-C stops at once), writes ``path`` (atomically, through the trainer's checkpoint IO)
    and prints ``resume`` followed by ``ckpt_path=<path>``."""

    def __init__(self, path: str | Path, resume: str):
        self.path, self.resume = Path(path), resume
        self._handler: Any = None

    def on_fit_start(self, trainer: Any, pl_module: Any) -> None:
        def stop(signum, frame):  # as Lightning's SIGTERM handler: stop at the next batch boundary
            signal.signal(signal.SIGINT, signal.default_int_handler)
            log.warning("Ctrl-C: stopping after this batch (press again to stop at once)")
            trainer._signal_connector.received_sigterm = True
        self._handler = signal.signal(signal.SIGINT, stop)

    def on_fit_end(self, trainer: Any, pl_module: Any) -> None:
        self._restore()

    def on_exception(self, trainer: Any, pl_module: Any, exception: BaseException) -> None:
        self._restore()
        if not isinstance(exception, SIGTERMException) or trainer.state.fn != "fit":
            return
        trainer.save_checkpoint(self.path)
        if trainer.is_global_zero:
            print(f"\ninterrupted at epoch {trainer.current_epoch}, step {trainer.global_step}; checkpoint "
                  f"{self.path}\nresume with: {self.resume} ckpt_path={self.path}", flush=True)

    def _restore(self) -> None:
        if self._handler is not None:
            signal.signal(signal.SIGINT, self._handler)
            self._handler = None


def _value(score: Any) -> str:
    try:
        return f"{float(score):.4g}"
    except (TypeError, ValueError):
        return str(score)
