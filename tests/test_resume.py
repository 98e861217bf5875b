"""Resume is exact: after SIGKILL — mid-epoch, while the best checkpoint is written, while
last.ckpt is written — ``python train.py <same overrides> ckpt_path=last`` restores the best-checkpoint
record and the early-stopping state, and ends with the same weights, optimizer and scheduler state
(bit for bit), the same best checkpoint (bit for bit) and the same final loss as an uninterrupted run.

``val/proj5`` of the tiny runs is 0 every epoch, so a prelude replaces it and ``val/proj5_rank`` (what
the best checkpoint is chosen by) by :data:`SCORES` (per epoch): the best epoch is 2, and early
stopping (patience 2) ends the run after epoch 4 of 6.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch

from test_reliability import (REPO, STEPS_PER_EPOCH, _assert_bitwise_equal, _metrics, _overrides, _run_until_killed,
                              _train)

SCORES = [10.0, 30.0, 40.0, 25.0, 15.0, 12.0]
BEST_EPOCH, LAST_EPOCH = 2, 4

_SCORES = f"""
import singleshot6d.training.module as _module
_log_dict = _module.PoseModule.log_dict
def _scored(self, metrics, *args, **kwargs):
    if "val/proj5" in metrics:
        score = {SCORES!r}[self.current_epoch]
        metrics = dict(metrics, **{{"val/proj5": score, "val/proj5_rank": score}})
    return _log_dict(self, metrics, *args, **kwargs)
_module.PoseModule.log_dict = _scored
"""

#: Hangs (after writing the marker) when the atomic writer is about to move the temporary file of
#: the COUNT-th write of checkpoint NAME onto its target: a kill then falls inside that write.
_STALL_IN_WRITE = """
import os, time
import singleshot6d.training.safety as _safety
_replace, _writes = os.replace, [0]
def _stalling(src, dst, *args, **kwargs):
    if os.path.basename(str(dst)) == {name!r}:
        _writes[0] += 1
        if _writes[0] == {count}:
            open({marker!r}, "w").write("stalled")
            time.sleep(600)
    return _replace(src, dst, *args, **kwargs)
_safety.os.replace = _stalling
"""


def _settings(**extra) -> dict:
    return {"trainer.max_epochs": 6, "callbacks": "[default,early_stopping]", "callbacks.early_stopping.patience": 2,
            "module.visualization.num_images": 0, **extra}


def _killed_run(data_dir: Path, logs: Path, stall: dict, prelude: str, marker: Path) -> Path:
    """Start train.py, SIGKILL it once ``marker`` appears; the run folder."""
    overrides = _overrides(data_dir, logs, "killed", **_settings(**stall))
    code = ("import runpy, sys\n" + _SCORES + prelude +
            f"\nsys.argv = ['train.py'] + {overrides!r}\nrunpy.run_path({str(REPO / 'train.py')!r}, run_name='__main__')\n")
    _run_until_killed(["-c", code], marker, logs.parent / "killed.log", "the kill point")
    return logs / "train/runs/killed"


def _resume(data_dir: Path, logs: Path) -> tuple[dict, str]:
    result = _train(_overrides(data_dir, logs, "resumed", **_settings(ckpt_path="last")), prelude=_SCORES)
    return _metrics(logs / "train/runs/resumed"), result.stdout + result.stderr


def _last_epoch(run: Path) -> int:
    """The epoch of the run's final last.ckpt (written at the end of that epoch)."""
    return torch.load(run / "checkpoints/last.ckpt", map_location="cpu", weights_only=True)["epoch"]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("resume_data")
    logs = tmp_path_factory.mktemp("resume_logs")
    _train(_overrides(data_dir, logs, "whole", **_settings()), prelude=_SCORES)
    run = logs / "train/runs/whole"
    metrics = _metrics(run)
    assert Path(metrics["best_checkpoint"]).name == f"best_epoch{BEST_EPOCH:03d}.ckpt"
    assert _last_epoch(run) == LAST_EPOCH  # early stopping after epoch 4
    return data_dir, metrics


def _same_result(whole: dict, resumed: dict, output: str, logs: Path) -> None:
    best = Path(resumed["best_checkpoint"])
    assert best.name == Path(whole["best_checkpoint"]).name  # the same best epoch, tested and reported
    assert best.parent == logs / "train/runs/resumed/checkpoints" and best.is_file()
    assert "won't be reloaded" not in output and "no longer exists" not in output
    assert _last_epoch(logs / "train/runs/resumed") == LAST_EPOCH  # early stopping state restored
    # the same training, bit for bit: the final weights and optimizer state, and the best checkpoint
    _assert_bitwise_equal(Path(whole["output_dir"]) / "checkpoints/last.ckpt",
                          logs / "train/runs/resumed/checkpoints/last.ckpt")
    _assert_bitwise_equal(Path(whole["best_checkpoint"]), best)
    for key in ("train/loss", "val/proj5_best"):
        assert resumed[key] == whole[key], key


@pytest.mark.slow
def test_resume_after_sigkill_mid_epoch_keeps_the_best_checkpoint(uninterrupted, tmp_path):
    data_dir, whole = uninterrupted
    logs = tmp_path / "logs"
    marker = tmp_path / "stalled"
    step = 3 * STEPS_PER_EPOCH + 2  # the middle of epoch 3: epoch 2 (the best) is behind, last.ckpt after it
    _killed_run(data_dir, logs, {"+callbacks.stall._target_": "test_reliability.StallAtStep",
                                 "+callbacks.stall.step": step, "+callbacks.stall.marker": str(marker)}, "", marker)
    resumed, output = _resume(data_dir, logs)
    assert "best checkpoint so far (val/proj5_rank = 40)" in output
    _same_result(whole, resumed, output, logs)


@pytest.mark.slow
def test_resume_from_a_checkpoint_inside_an_epoch_is_the_uninterrupted_run(uninterrupted, tmp_path):
    """last.ckpt written every step, SIGKILL in the middle of epoch 3: the resumed run trains on the
    rest of that epoch's batches (not the epoch's first ones again) and ends bit for bit as the whole run."""
    data_dir, whole = uninterrupted
    logs = tmp_path / "logs"
    marker = tmp_path / "stalled"
    step = 3 * STEPS_PER_EPOCH + 2
    killed = _killed_run(data_dir, logs, {"++callbacks.last_checkpoint.every_n_train_steps": 1,
                                          "+callbacks.stall._target_": "test_reliability.StallAtStep",
                                          "+callbacks.stall.step": step, "+callbacks.stall.marker": str(marker)},
                         "", marker)
    last = torch.load(killed / "checkpoints/last.ckpt", map_location="cpu", weights_only=True)
    assert (last["epoch"], last["global_step"]) == (3, step - 1)  # inside epoch 3
    resumed, output = _resume(data_dir, logs)
    assert "resume inside epoch 3: its first 1 batches done" in output
    _same_result(whole, resumed, output, logs)


@pytest.mark.slow
@pytest.mark.parametrize("name, count", [(f"best_epoch{BEST_EPOCH:03d}.ckpt", 1), ("last.ckpt", BEST_EPOCH + 1)])
def test_resume_after_sigkill_during_a_checkpoint_write(uninterrupted, tmp_path, name, count):
    """Killed while epoch 2's best checkpoint, or the last.ckpt after it, is written: the resumed run
    restarts from epoch 1's last.ckpt, whose best record (epoch 1) still exists, and loses epoch 2 only."""
    data_dir, whole = uninterrupted
    logs = tmp_path / "logs"
    marker = tmp_path / "stalled"
    killed = _killed_run(data_dir, logs, {}, _STALL_IN_WRITE.format(name=name, count=count, marker=str(marker)), marker)
    last = torch.load(killed / "checkpoints/last.ckpt", map_location="cpu", weights_only=True)
    assert last["epoch"] == BEST_EPOCH - 1  # epoch 1's last.ckpt, complete: only epoch 2 is lost
    resumed, output = _resume(data_dir, logs)
    assert "best checkpoint so far (val/proj5_rank = 30)" in output  # epoch 1's record, its file kept
    _same_result(whole, resumed, output, logs)
    assert json.loads((logs / "train/runs/resumed/metrics.json").read_text())["resumed_from"] == str(
        killed / "checkpoints/last.ckpt")
