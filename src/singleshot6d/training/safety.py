"""Training safety: crash-proof checkpoint files and a guard against non-finite losses.

* :class:`AtomicCheckpointIO` — a Lightning ``CheckpointIO`` plugin. Every checkpoint is written to a
  temporary file in the target's folder, flushed, ``fsync``-ed and moved over the target with
  :func:`os.replace`, which is atomic on POSIX and Windows. A process killed at any moment (SIGKILL,
  power loss after the fsync) leaves either the previous complete file or the new complete file,
  never a truncated ``last.ckpt`` that would make ``ckpt_path=last`` fail.
  Hydra: ``trainer.plugins: [{_target_: singleshot6d.training.safety.AtomicCheckpointIO}]``.
* :class:`NonFiniteLossGuard` — decides per training step whether the loss, the outputs, the
  BatchNorm statistics and the gradients are finite, and makes a step where one is not (on any
  process) leave no trace: no parameter update, no optimizer-state change, the BatchNorm buffers put
  back as they were before its forward pass. After ``max_consecutive`` such steps in a row it raises a
  :class:`RuntimeError` naming the usual causes instead of training on garbage. Works the same in
  one process and under DDP.
"""
from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

log = logging.getLogger(__name__)


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save(obj, path)`` that never leaves a partial file at ``path``.

    Writes ``<folder>/.<name>.<random>.tmp`` in the same folder (same file system, so the rename is
    atomic), fsyncs it, ``os.replace``-s it onto ``path`` and fsyncs the folder so that the rename
    itself survives a power loss. On any error the temporary file is removed and ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp_name, path)
    except BaseException:  # also KeyboardInterrupt: never leave the temporary file behind
        Path(tmp_name).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _fsync_dir(folder: Path) -> None:
    """Persist a rename in ``folder`` (no-op where directories cannot be opened, e.g. Windows)."""
    try:
        dir_fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass  # some file systems refuse fsync on directories; the rename is still atomic
    finally:
        os.close(dir_fd)


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning checkpoint plugin that writes every checkpoint atomically (see :func:`atomic_torch_save`).

    Pass it as ``Trainer(plugins=[AtomicCheckpointIO()])``. Loading and removal are those of
    :class:`~lightning.pytorch.plugins.io.TorchCheckpointIO`. Only local paths are supported; a
    remote URL (``s3://…``) raises a :class:`ValueError` rather than silently losing atomicity.
    """

    def save_checkpoint(
        self, checkpoint: dict[str, Any], path: str | os.PathLike, storage_options: Any | None = None
    ) -> None:
        if storage_options is not None:
            raise TypeError(
                f"{type(self).__name__} does not take storage_options (got {storage_options!r})"
            )
        if "://" in str(path) and not str(path).startswith("file://"):
            raise ValueError(
                f"{type(self).__name__} writes local files only, got {path}; "
                "use Lightning's default checkpoint IO for remote storage"
            )
        atomic_torch_save(checkpoint, str(path).removeprefix("file://"))


class NonFiniteLossError(RuntimeError):
    """Raised by :class:`NonFiniteLossGuard` after too many non-finite losses in a row."""


class NonFiniteLossGuard:
    """Skip training steps whose loss or outputs are NaN/inf, leaving no trace; stop when they persist.

    Wiring in a LightningModule (automatic optimisation), the same for one process and for DDP::

        def training_step(self, batch, batch_idx):
            self.loss_guard.snapshot(self)            # before the forward pass
            output = self.net(batch["image"])
            loss = ...
            return self.loss_guard.filter(loss, self, outputs=output)

        def on_before_optimizer_step(self, optimizer):
            self.loss_guard.drop_gradients_if_skipped(self)

    A step is skipped when, on this or any other process, the loss or ``outputs`` are not finite, or
    the forward pass left a floating-point buffer non-finite (a BatchNorm running mean/variance that
    took the statistics of a batch with inf pixels, while the normalised outputs happen to be finite).
    A skipped step changes nothing:

    * :meth:`snapshot` copies every buffer of the module (BatchNorm ``running_mean``,
      ``running_var``, ``num_batches_tracked``: a few KB) before the forward pass, and :meth:`filter`
      copies them back on a skipped step, so the bad batch's statistics never reach validation.
    * :meth:`filter` returns a zero loss whose gradient is zero for every trainable parameter, so that
      backward and the DDP gradient all-reduce run identically on every rank (Lightning refuses
      ``return None`` under DDP, and a rank that skipped backward alone would hang the others).
    * :meth:`drop_gradients_if_skipped` then clears the gradients, so the optimizer changes nothing: no
      momentum, weight-decay or Adam moment update, exactly as a skipped step. With gradient
      accumulation the update is dropped only when every micro-batch since the last update was
      skipped (the buffers are restored per micro-batch: the finite ones keep their statistics).

    Every rank restores its own snapshot; under DDP with ``broadcast_buffers`` (the default) the
    snapshot is taken after the broadcast, so the ranks still agree afterwards. A learning-rate
    scheduler stepped per optimizer step still advances on a skipped step, as the global step does.

    :meth:`check` is the bare decision, for callers that handle the skip themselves (in one process
    ``return None`` from ``training_step`` also skips the update).

    Args:
        max_consecutive: the ``max_consecutive``-th non-finite step in a row raises
            :class:`NonFiniteLossError` (the ones before it are skipped); 1 raises at the first.
    """

    def __init__(self, max_consecutive: int = 10) -> None:
        if max_consecutive < 1:
            raise ValueError(f"max_consecutive must be >= 1, got {max_consecutive}")
        self.max_consecutive = int(max_consecutive)
        self.consecutive = 0
        self.skipped_total = 0
        self._finite_since_update = False
        self._streak_before = 0
        self._saved: list[tuple[torch.Tensor, torch.Tensor]] = []
        self._fresh = False  # a snapshot of this step that filter has not used yet

    def snapshot(self, module: torch.nn.Module) -> None:
        """Copy every buffer of ``module`` (BatchNorm statistics), for :meth:`filter` to restore.

        Call right before the forward pass of each training (micro-)batch. The copies are reused
        from step to step (``copy_`` into the same tensors) while the buffers keep their shapes.
        """
        buffers = list(module.buffers())
        same = len(buffers) == len(self._saved) and all(
            b is old and b.shape == c.shape and b.dtype == c.dtype and b.device == c.device
            for b, (old, c) in zip(buffers, self._saved)
        )
        with torch.no_grad():
            if same:
                for b, c in self._saved:
                    c.copy_(b)
            else:
                self._saved = [(b, b.detach().clone()) for b in buffers]
        self._fresh = True

    def restore(self) -> bool:
        """Put back the buffers saved by this step's :meth:`snapshot`; False when there was none
        (a snapshot is used by one :meth:`filter` only, never restored into a later step)."""
        if not self._fresh:
            return False
        with torch.no_grad():
            for b, c in self._saved:
                b.copy_(c)
        return True

    def _problem(self, outputs: Any) -> str | None:
        """What besides the loss is not finite: ``outputs`` or a floating-point buffer saved by
        :meth:`snapshot` (as the forward pass left it); None when all are finite."""
        if count_nonfinite([o for o in _tensors(outputs) if o.is_floating_point()]):
            return "the network outputs are not finite"
        floats = [b for b, _ in self._saved if b.is_floating_point()] if self._fresh else []
        bad = count_nonfinite(floats)
        if bad:
            return f"{bad} of {len(floats)} buffers (BatchNorm statistics) are not finite"
        return None

    def check(
        self,
        loss: torch.Tensor | float | None,
        step: int,
        all_ranks: Callable[[bool], bool] | None = None,
        problem: str | None = None,
    ) -> bool:
        """True when the step must be skipped (``loss`` is NaN/±inf here, or on another rank, or
        ``problem`` names something else that is not finite here).

        Logs a warning for every skipped step.

        Args:
            loss: the scalar training loss (tensor or float); None when it was finite and only
                ``problem`` is not (the gradients, checked after the backward pass).
            step: the global step, named in the warning and the error.
            all_ranks: optional reduction ``decision -> bool`` that is True iff ``decision`` is True
                on every process (Lightning's ``strategy.reduce_boolean_decision``); every process
                must call :meth:`check` at the same step when it is given.
            problem: set when the loss is finite but something else of this step is not (e.g. "the
                network outputs are not finite"): the step is skipped and the warning says so.

        Raises:
            NonFiniteLossError: on the ``max_consecutive``-th non-finite loss in a row.
        """
        given = loss is not None  # None: decided after the backward pass, the loss was finite
        if not given and problem is None:
            raise ValueError("NonFiniteLossGuard.check without a loss needs the problem")
        value = torch.zeros(()) if not given else (
            loss.detach().float() if isinstance(loss, torch.Tensor) else torch.tensor(float(loss)))
        if value.numel() != 1:
            raise ValueError(f"NonFiniteLossGuard.check expects a scalar loss, got shape {tuple(value.shape)}")
        loss_finite = bool(torch.isfinite(value).item())
        finite_here = loss_finite and problem is None
        finite = all_ranks(finite_here) if all_ranks is not None else finite_here
        if finite:
            if not self._finite_since_update:  # the streak a non-finite gradient would continue
                self._streak_before = self.consecutive
            self.consecutive = 0
            self._finite_since_update = True
            return False
        self.consecutive += 1
        if not loss_finite:
            where = f"{value.item()}"
        elif problem is not None:
            where = f"loss {value.item():.6g} but {problem}" if given else f"finite loss but {problem}"
        else:
            where = "finite here, non-finite on another process"
        if self.consecutive >= self.max_consecutive:
            raise NonFiniteLossError(
                f"training loss is not finite ({where}) at step {step}: {self.consecutive} non-finite "
                f"losses in a row (max_consecutive={self.max_consecutive}; {self.skipped_total} steps "
                "skipped before). Try: a lower learning rate (or a warm-up); checking the data with "
                "`python -m singleshot6d.data.check ROOT` (labels with NaN/inf or points far outside the "
                "image, meshes in the wrong unit); disabling bf16/16-bit mixed precision "
                "(trainer.precision=32); gradient clipping (trainer.gradient_clip_val)."
            )
        self.skipped_total += 1
        log.warning(
            "non-finite training loss (%s) at step %d: step skipped (%d in a row, %d in total; "
            "the run stops at %d in a row)",
            where, step, self.consecutive, self.skipped_total, self.max_consecutive,
        )
        return True

    def filter(self, loss: torch.Tensor, module: torch.nn.Module, outputs: Any = None) -> torch.Tensor:
        """``loss`` when the step is finite on every process, else a zero loss with zero gradients
        (and the buffers of the last :meth:`snapshot` restored).

        Args:
            loss: scalar training loss.
            module: the LightningModule (its ``global_step`` names the step; when attached to a
                trainer its strategy's ``reduce_boolean_decision`` makes all ranks agree).
            outputs: the forward pass's output tensor(s) (a tensor, or a list/tuple/dict of them),
                which must be finite too; None checks only the loss and the buffers.
        """
        trainer = getattr(module, "_trainer", None)
        all_ranks = trainer.strategy.reduce_boolean_decision if trainer is not None else None
        step = int(getattr(module, "global_step", 0))
        try:
            skip = self.check(loss, step, all_ranks=all_ranks, problem=self._problem(outputs))
            if skip:
                self.restore()
        except NonFiniteLossError:
            self.restore()  # the run stops, but a checkpoint written on the way out stays usable
            raise
        finally:
            self._fresh = False
        if not skip:
            return loss
        params = [p for p in module.parameters() if p.requires_grad]
        if not params:
            return torch.zeros((), device=loss.device)
        return torch.stack([p.sum() for p in params]).sum() * 0.0

    def drop_gradients_if_skipped(self, module: torch.nn.Module) -> bool:
        """Clear all gradients (``grad = None``) when every loss since the last update was skipped, or
        when the loss was finite but a gradient is not (an overflow in the backward pass): that step
        counts as a non-finite one (warned, counted, and the ``max_consecutive``-th in a row raises).

        Call from ``on_before_optimizer_step`` (after the DDP all-reduce: every rank sees the same
        gradients and decides alike); the optimizer then leaves every parameter and its state
        unchanged. Returns True when the update was dropped.
        """
        dropped = not self._finite_since_update
        self._finite_since_update = False
        if not dropped:
            grads = [p.grad for p in module.parameters() if p.grad is not None]
            bad = count_nonfinite(grads)
            if bad:
                self.consecutive = self._streak_before  # this step continues the streak of non-finite ones
                dropped = self.check(None, int(getattr(module, "global_step", 0)),
                                     problem=f"{bad} of {len(grads)} gradient tensors are not finite")
        if dropped:
            for p in module.parameters():
                p.grad = None
        return dropped

    def state_dict(self) -> dict[str, int]:
        """Counters, so that a resumed run keeps counting (store in the LightningModule's checkpoint)."""
        return {"consecutive": self.consecutive, "skipped_total": self.skipped_total}

    def load_state_dict(self, state: dict[str, int]) -> None:
        self.consecutive = int(state.get("consecutive", 0))
        self.skipped_total = int(state.get("skipped_total", 0))


def count_nonfinite(tensors: list[torch.Tensor]) -> int:
    """How many of ``tensors`` hold a NaN or an infinity (exact).

    A sum is finite only if every element is, so one sum per tensor settles the usual all-finite case
    (0.4 ms for the demo network's 3.2 M gradients, against 8 ms for an element-wise test of each); only
    a tensor whose sum is not finite (a NaN/inf, or finite values overflowing) is tested element-wise.
    """
    if not tensors:
        return 0
    sums = torch.stack([t.sum() for t in tensors])
    suspects = (~torch.isfinite(sums)).nonzero().flatten().tolist()
    return sum(not bool(torch.isfinite(tensors[i]).all()) for i in suspects)


def _tensors(outputs: Any) -> list[torch.Tensor]:
    """The tensors in ``outputs``: a tensor, or a (nested) list, tuple or dict of them."""
    if isinstance(outputs, torch.Tensor):
        return [outputs.detach()]
    if isinstance(outputs, dict):
        outputs = list(outputs.values())
    if isinstance(outputs, (list, tuple)):
        return [t for o in outputs for t in _tensors(o)]
    return []
