"""Interrupts and the run index, through ``python train.py`` and ``python eval.py``: Ctrl-C / SIGTERM
write ``last.ckpt`` where the run stopped and print the command that resumes it; ``ckpt_path=last``
resumes the newest run of the same config (not a newer multirun job or a run of another model);
a checkpoint of another model is one line naming both shapes; ``eval.py ckpt_path=last`` finds debug
runs and says which run it picked; ``ckpt_path=<run folder>`` works; the checkpoint carries the run's
camera (``data.camera``), which ``predict.py`` and ``eval.py`` use by default."""
from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from test_reliability import REPO, _env, _metrics
from test_reliability import _overrides as _tiny_overrides
from test_reliability import _train

#: The intrinsics of the tiny runs' 160×120 synthetic images (LINEMOD's camera scaled), given as data.camera.
CAMERA = {"fx": 143.10285, "fy": 143.3926, "cx": 81.315275, "cy": 60.512225, "width": 160, "height": 120}


def _overrides(data_dir: Path, logs: Path, run: str, **extra) -> list[str]:
    """The tiny training run of test_reliability, with ``data.camera`` = logs/../camera.json."""
    return _tiny_overrides(data_dir, logs, run, **{"data.camera": str(logs.parent / f"{logs.name}.camera.json"),
                                                   **extra})

#: Sends ``{signal}`` to the run itself once training reaches step 3 (of 5 in epoch 0).
_SIGNAL_AT_STEP_3 = """
import os, signal
import singleshot6d.training.module as _module
def _signalling(self, outputs, batch, batch_idx):
    if self.trainer.global_step == 3 and not getattr(self, "_signalled", False):
        self._signalled = True
        os.kill(os.getpid(), signal.{signal})
_module.PoseModule.on_train_batch_end = _signalling
"""


def _script(name: str, args: list[str], prelude: str = "") -> subprocess.CompletedProcess:
    code = ("import runpy, sys\n" + prelude +
            f"\nsys.argv = [{name!r}] + {args!r}\nrunpy.run_path({str(REPO / name)!r}, run_name='__main__')\n")
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, env=_env(), capture_output=True, text=True,
                          timeout=240)


def _one_line_error(proc: subprocess.CompletedProcess) -> str:
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert proc.returncode == 1 and len(errors) == 1 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    return errors[0]


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """A run stopped by Ctrl-C (SIGINT; SIGTERM takes the same path) at step 3 of its first epoch:
    (data_dir, logs, its process)."""
    data_dir, logs = tmp_path_factory.mktemp("index_data"), tmp_path_factory.mktemp("index_logs")
    (logs.parent / f"{logs.name}.camera.json").write_text(json.dumps(CAMERA))
    proc = _script("train.py", _overrides(data_dir, logs, "stopped"), _SIGNAL_AT_STEP_3.format(signal="SIGINT"))
    return data_dir, logs, proc


@pytest.mark.slow
def test_ctrl_c_in_the_first_epoch_writes_last_ckpt_and_the_printed_command_resumes_it(interrupted):
    data_dir, logs, proc = interrupted
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    last = logs / "train/runs/stopped/checkpoints/last.ckpt"
    state = torch.load(last, map_location="cpu", weights_only=False)
    assert (state["epoch"], state["global_step"]) == (0, 3)
    command = next(line for line in proc.stdout.splitlines() if line.startswith("resume with: "))
    args = shlex.split(command.removeprefix("resume with: "))
    assert args[:2] == ["python", "train.py"] and args[-1] == f"ckpt_path={last}"
    _train(args[2:] + [f"hydra.run.dir={logs / 'train/runs/resumed'}"])
    assert _metrics(logs / "train/runs/resumed")["resumed_from"] == str(last)


def _copy_run(source: Path, target: Path, replace: tuple[str, str] | None = None) -> None:
    shutil.copytree(source, target)
    if replace:
        config = target / ".hydra/config.yaml"
        config.write_text(config.read_text().replace(*replace))
    (target / "checkpoints/last.ckpt").touch()  # the newest


@pytest.mark.slow
def test_ckpt_path_last_resumes_the_run_of_this_config_not_a_newer_multirun_job(interrupted):
    data_dir, logs, _ = interrupted
    run = logs / "train/runs/stopped"
    newest = max(logs.glob("train/runs/*/checkpoints/last.ckpt"), key=lambda p: p.stat().st_mtime)  # of this config
    _copy_run(run, logs / "train/runs/wider", ("width: 0.125", "width: 0.25"))
    _copy_run(run, logs / "train/multiruns/sweep/0")
    result = _train(_overrides(data_dir, logs, "again", ckpt_path="last"))
    assert _metrics(logs / "train/runs/again")["resumed_from"] == str(newest)
    assert f"ckpt_path=last → {newest}" in result.stdout + result.stderr


@pytest.mark.slow
def test_a_checkpoint_of_another_model_is_one_line_naming_both_shapes(interrupted):
    data_dir, logs, _ = interrupted
    last = logs / "train/runs/stopped/checkpoints/last.ckpt"
    wide = {"model.width": 0.5}
    line = _one_line_error(_script("train.py", _overrides(data_dir, logs, "wide", **wide, ckpt_path=str(last))))
    assert str(last) in line and "(4, 3, 3, 3)" in line and "(16, 3, 3, 3)" in line
    line = _one_line_error(_script("train.py", _overrides(data_dir, logs, "wide2", **wide, ckpt_path="last")))
    assert "ckpt_path=last" in line and "model.width=0.125" in line and str(last) in line


@pytest.mark.slow
def test_eval_ckpt_path_last_finds_a_debug_run_and_a_run_folder_works(interrupted):
    data_dir, logs, _ = interrupted
    _copy_run(logs / "train/runs/stopped", logs / "debug/runs/limit")
    common = ["data.loader.num_workers=0", "logger=csv", f"paths.log_dir={logs}", f"paths.data_dir={data_dir}",
              "module.visualization.num_images=0"]
    proc = _script("eval.py", ["ckpt_path=last", *common, f"hydra.run.dir={logs / 'eval/runs/a'}"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"ckpt_path=last → {logs / 'debug/runs/limit/checkpoints/last.ckpt'}" in proc.stdout + proc.stderr
    proc = _script("eval.py", [f"ckpt_path={logs / 'train/runs/stopped'}", *common,
                               f"hydra.run.dir={logs / 'eval/runs/b'}"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert str(logs / "train/runs/stopped/checkpoints/last.ckpt") in proc.stdout + proc.stderr


@pytest.mark.slow
def test_predict_and_eval_use_the_camera_the_checkpoint_carries(interrupted):
    data_dir, logs, _ = interrupted
    camera_file = logs.parent / f"{logs.name}.camera.json"
    moved = camera_file.rename(logs.parent / "moved.json")  # the run's camera file is gone: the checkpoint has it
    try:
        images = next(data_dir.glob("**/JPEGImages"))
        run = logs / "train/runs/stopped"
        proc = _script("predict.py", [f"ckpt_path={run}", f"input={images}", "max_frames=1", "backend=eager",
                                      f"paths.log_dir={logs}", f"hydra.run.dir={logs / 'predict/runs/a'}"])
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert "camera: " in proc.stdout + proc.stderr and "training camera" in proc.stdout + proc.stderr
        record = json.loads(next((logs / "predict/runs/a/predictions").glob("*.json")).read_text())
        K = [[CAMERA["fx"], 0, CAMERA["cx"]], [0, CAMERA["fy"], CAMERA["cy"]], [0, 0, 1]]
        assert sum(record["K"], []) == pytest.approx(sum(K, []))
        proc = _script("eval.py", [f"ckpt_path={run}", "data.loader.num_workers=0", "logger=csv",
                                   f"paths.log_dir={logs}", f"paths.data_dir={data_dir}", "backend=eager",
                                   "module.visualization.num_images=0", f"hydra.run.dir={logs / 'eval/runs/c'}"])
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert f"camera: [{CAMERA['fx']}, {CAMERA['fy']}, {CAMERA['cx']}, {CAMERA['cy']}]" in proc.stdout + proc.stderr
    finally:
        moved.rename(camera_file)
