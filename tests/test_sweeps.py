"""Hydra multiruns through the real scripts: the confidence sweep (2 training jobs) and the resolution
sweep (one checkpoint at 2 input sizes), each gathered into one table by sweeps/gather.py."""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]

DATA = ["data.synthetic_num_train=8", "data.synthetic_num_test=4", "data.synthetic_image_size=[160,120]",
        "data.batch_size=4", "data.num_workers=0", "model=tiny", "logger=csv"]
TRAIN = ["data.image_size=64", "data.train_sizes=[64]", "data.val_max_images=4", "trainer.max_epochs=1",
         "trainer.check_val_every_n_epoch=1",
         "trainer.enable_progress_bar=false", "~callbacks.progress_bar", "loss.pretrain_epochs=0"]


def run(script: str, args: list[str]) -> subprocess.CompletedProcess:
    env = {**os.environ, "HYDRA_FULL_ERROR": "1"}
    proc = subprocess.run([sys.executable, script, *args], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def confidence_sweep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    sweep_dir = tmp / "confidence"
    run("train.py", ["-m", "-cd", "sweeps", "-cn", "confidence", *DATA, *TRAIN, f"paths.data_dir={tmp}/data",
                     f"paths.log_dir={tmp}/logs", f"hydra.sweep.dir={sweep_dir}"])
    return tmp, sweep_dir


@pytest.mark.slow
def test_confidence_multirun_runs_two_jobs_and_gathers_them(confidence_sweep):
    _, sweep_dir = confidence_sweep
    jobs = sorted(p.parent.name for p in sweep_dir.glob("*/metrics.json"))
    assert jobs == ["0", "1"]
    used = [yaml.safe_load((sweep_dir / j / ".hydra" / "config.yaml").read_text())["loss"]["conf_threshold_px"]
            for j in jobs]
    assert used == [30.0, 80.0]
    rows = list(csv.DictReader((sweep_dir / "confidence.csv").open()))
    assert [r["loss.conf_threshold_px"] for r in rows] == ["30", "80"]
    assert all(0 <= float(r["test/proj5"]) <= 100 for r in rows)
    assert (sweep_dir / "confidence.md").read_text().startswith("| job | loss.conf_threshold_px |")


@pytest.mark.slow
def test_resolution_sweep_evaluates_one_checkpoint_at_each_size(confidence_sweep):
    tmp, sweep_dir = confidence_sweep
    ckpt = json.loads((sweep_dir / "0" / "metrics.json").read_text())["best_checkpoint"]
    out = tmp / "resolution"
    run("eval.py", ["-m", "-cd", "sweeps", "-cn", "resolution", f"ckpt_path={ckpt}", *DATA,
                    f"paths.data_dir={tmp}/data", f"paths.log_dir={tmp}/logs", f"hydra.sweep.dir={out}",
                    "data.test_size=64,96"])
    rows = list(csv.DictReader((out / "resolution.csv").open()))
    assert [r["data.test_size"] for r in rows] == ["64", "96"]
    assert all(float(r["test/fps"]) > 0 and 0 <= float(r["test/proj5"]) <= 100 for r in rows)
    assert "test/fps" in (out / "resolution.md").read_text()
