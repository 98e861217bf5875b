"""Hydra multiruns through the real scripts: the confidence sweep (2 training jobs) and the resolution
sweep (one checkpoint at 2 input sizes), each gathered into one table by sweeps/gather.py."""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]

DATA = ["data.synthetic.num_train=8", "data.synthetic.num_test=4", "data.synthetic.image_size=[160,120]",
        "data.loader.batch_size=4", "data.loader.num_workers=0", "model=tiny", "logger=csv"]
TRAIN = ["data.input_size=64", "data.train_sizes=[64]", "data.val_max_images=4", "trainer.max_epochs=1",
         "trainer.check_val_every_n_epoch=1",
         "trainer.enable_progress_bar=false", "~callbacks.progress_bar", "loss.pretrain_epochs=0"]


def run(script: str, args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """``python <repo>/<script> args`` as a user types it, started in ``cwd`` (outputs land under it)."""
    env = {**os.environ, "HYDRA_FULL_ERROR": "1"}
    proc = subprocess.run([sys.executable, str(REPO / script), *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def only(pattern: str, root: Path) -> Path:
    found = sorted(root.glob(pattern))
    assert len(found) == 1, (pattern, found)
    return found[0]


@pytest.fixture(scope="module")
def confidence_sweep(tmp_path_factory):
    """The documented confidence sweep with no hydra.sweep.dir and no paths.* override, started in a
    folder other than the repository (the sweep folder comes from that working directory)."""
    tmp = tmp_path_factory.mktemp("sweep")
    run("train.py", ["-m", "-cd", str(REPO / "sweeps"), "-cn", "confidence", *DATA, *TRAIN], cwd=tmp)
    return tmp, only("logs/train/multiruns/*", tmp)


@pytest.mark.slow
def test_confidence_multirun_runs_two_jobs_and_gathers_them(confidence_sweep):
    tmp, sweep_dir = confidence_sweep
    jobs = sorted(p.parent.name for p in sweep_dir.glob("*/metrics.json"))
    assert jobs == ["0", "1"]
    used = [yaml.safe_load((sweep_dir / j / ".hydra" / "config.yaml").read_text())["loss"]["conf_threshold_px"]
            for j in jobs]
    assert used == [30.0, 80.0]
    assert (tmp / "data" / "synthetic").is_dir()  # the data cache of the working directory too
    rows = list(csv.DictReader((sweep_dir / "confidence.csv").open()))
    assert [r["loss.conf_threshold_px"] for r in rows] == ["30", "80"]
    # the swept key and the metrics, not every shared override (model=tiny, data.*, trainer.* …)
    assert list(rows[0]) == ["job", "job_dir", "loss.conf_threshold_px", "val/proj5_best", "test/proj5",
                             "test/add10", "test/5cm5deg", "test/iou50", "test/proj_auc",
                             "test/proj_err_median_px", "test/add_err_median_mm"]
    assert [Path(r["job_dir"]) for r in rows] == [sweep_dir / "0", sweep_dir / "1"]
    assert all(0 <= float(r["test/proj5"]) <= 100 for r in rows)
    # short runs: the continuous metrics are there for every job with a pose estimate, and left empty
    # (not 0) for a job that estimated none of its test images (the bf16 tiny runs of an AMX CPU can)
    for r in rows:
        missing = json.loads((Path(r["job_dir"]) / "metrics.json").read_text())["test/n_missing"]
        assert (float(r["test/proj_err_median_px"]) > 0) if missing < 4 else r["test/proj_err_median_px"] == ""
    md = (sweep_dir / "confidence.md").read_text()
    assert md.startswith("| job | loss.conf_threshold_px |") and "| [0](0/) | 30 |" in md


@pytest.mark.slow
def test_plain_multirun_of_the_readme_needs_no_sweep_dir(tmp_path):
    """`python train.py -m debug=fast_dev_run seed=1,2` with tiny settings."""
    proc = run("train.py", ["-m", "debug=fast_dev_run", "seed=1,2", *DATA, *TRAIN[:3]], cwd=tmp_path)
    sweep_dir = only("logs/debug/multiruns/*", tmp_path)
    assert sorted(p.parent.name for p in sweep_dir.glob("*/metrics.json")) == ["0", "1"]
    assert "HydraConfig was not set" not in proc.stderr


@pytest.mark.slow
def test_multirun_job_k_runs_the_kth_value_and_gets_its_result(tmp_path):
    """`python train.py -m … data.synthetic.num_test=3,1,2` as a user types it: job k's folder holds the
    k-th value, and that value's result (its test set of that many images); the gathered table pairs
    each value with its own job's metrics, in job order."""
    values = [3, 1, 2]
    run("train.py", ["-m", "debug=fast_dev_run", f"data.synthetic.num_test={','.join(map(str, values))}",
                     *(d for d in DATA if not d.startswith("data.synthetic.num_test=")), *TRAIN[:3]], cwd=tmp_path)
    sweep_dir = only("logs/debug/multiruns/*", tmp_path)
    assert sorted(p.name for p in sweep_dir.iterdir() if p.is_dir()) == ["0", "1", "2"]
    for k, value in enumerate(values):
        job = sweep_dir / str(k)
        config = yaml.safe_load((job / ".hydra" / "config.yaml").read_text())
        assert config["data"]["synthetic"]["num_test"] == value
        assert f"data.synthetic.num_test={value}" in yaml.safe_load((job / ".hydra" / "overrides.yaml").read_text())
        summary = json.loads((job / "test_summary.json").read_text())
        assert summary["poses"]["mean"]["n"] == value  # tested on that many images
        assert json.loads((job / "metrics.json").read_text())["output_dir"] == str(job)
    run("sweeps/gather.py", [str(sweep_dir), "test/n_missing"], cwd=tmp_path)
    rows = list(csv.DictReader((sweep_dir / "summary.csv").open()))
    assert [(r["job"], r["data.synthetic.num_test"]) for r in rows] == [("0", "3"), ("1", "1"), ("2", "2")]
    missing = [json.loads((sweep_dir / r["job"] / "metrics.json").read_text())["test/n_missing"] for r in rows]
    assert [float(r["test/n_missing"]) for r in rows] == missing


OPTUNA_PARAMS = [
    "optim.optimizer.lr", "optim.optimizer.weight_decay", "loss.pretrain_epochs", "loss.weights.conf_object"]


@pytest.mark.slow
def test_optuna_sweep_runs_two_trials_and_keeps_the_best(tmp_path):
    """The documented Optuna sweep for 2 trials (minimising the training loss, which the sampled
    learning rates make differ): each job trains with its sampled values, the sweeper gets each job's
    result (its best is the job with the lower loss) and the table has every sampled key."""
    run("train.py", ["-m", "-cd", str(REPO / "sweeps"), "-cn", "optuna", "hydra.sweeper.n_trials=2",
                     "optimized_metric=train/loss", "hydra.sweeper.direction=minimize", *DATA,
                     *(t for t in TRAIN if not t.startswith("loss.pretrain_epochs="))], cwd=tmp_path)
    sweep_dir = only("logs/train/multiruns/*", tmp_path)
    sampled, losses = [], []
    for job in (sweep_dir / "0", sweep_dir / "1"):
        given = dict(o.split("=", 1) for o in yaml.safe_load((job / ".hydra" / "overrides.yaml").read_text()))
        config = yaml.safe_load((job / ".hydra" / "config.yaml").read_text())
        values = {k: float(given[k]) for k in OPTUNA_PARAMS}
        assert values["optim.optimizer.lr"] == config["optim"]["optimizer"]["lr"]
        assert values["loss.weights.conf_object"] == config["loss"]["weights"]["conf_object"]
        assert values["loss.pretrain_epochs"] == config["loss"]["pretrain_epochs"] in (2, 4, 8)
        assert 1e-4 <= values["optim.optimizer.lr"] <= 3e-3 and 1.0 <= values["loss.weights.conf_object"] <= 10.0
        sampled.append(values)
        losses.append(json.loads((job / "metrics.json").read_text())["train/loss"])
    assert sampled[0] != sampled[1] and losses[0] != losses[1]
    result = yaml.safe_load((sweep_dir / "optimization_results.yaml").read_text())
    best = losses.index(min(losses))
    assert result["best_value"] == pytest.approx(losses[best], rel=1e-12)
    assert {k: float(v) for k, v in result["best_params"].items()} == sampled[best]
    rows = list(csv.DictReader((sweep_dir / "optuna.csv").open()))
    assert list(rows[0])[:6] == ["job", "job_dir", *OPTUNA_PARAMS]
    assert [{k: float(r[k]) for k in OPTUNA_PARAMS} for r in rows] == sampled


@pytest.mark.slow
def test_slurm_sweep_runs_through_submitit_on_this_machine(tmp_path):
    """sweeps/slurm.yaml with submitit's local launcher: each value a submitit job, which runs train.py
    with it (the jobs' results differ as the values do)."""
    data = [d for d in DATA if not d.startswith("data.synthetic.num_test=")]
    run("train.py", ["-m", "-cd", str(REPO / "sweeps"), "-cn", "slurm", "hydra/launcher=submitit_local",
                     "trainer.accelerator=cpu", "debug=fast_dev_run", "data.synthetic.num_test=2,1", *data, *TRAIN[:3]],
        cwd=tmp_path)
    sweep_dir = only("logs/debug/multiruns/*", tmp_path)
    hydra = yaml.safe_load((sweep_dir / "multirun.yaml").read_text())["hydra"]
    assert hydra["launcher"]["_target_"].endswith("LocalLauncher") and hydra["launcher"]["cpus_per_task"] == 8
    assert len(list(sweep_dir.glob(".submitit/*/*_0_result.pkl"))) == 2  # two submitit jobs, each finished
    for k, value in enumerate([2, 1]):
        job = sweep_dir / str(k)
        assert yaml.safe_load((job / ".hydra" / "config.yaml").read_text())["data"]["synthetic"]["num_test"] == value
        assert json.loads((job / "test_summary.json").read_text())["poses"]["mean"]["n"] == value


@pytest.mark.slow
def test_resolution_sweep_evaluates_one_checkpoint_at_each_size(confidence_sweep):
    tmp, sweep_dir = confidence_sweep
    ckpt = json.loads((sweep_dir / "0" / "metrics.json").read_text())["best_checkpoint"]
    # no data overrides: the checkpoint brings its run's (tiny) data; only the sizes are made small
    run("eval.py", ["-m", "-cd", str(REPO / "sweeps"), "-cn", "resolution", f"ckpt_path={ckpt}",
                    "data.test_size=64,96"], cwd=tmp)
    out = only("logs/eval/multiruns/*", tmp)
    rows = list(csv.DictReader((out / "resolution.csv").open()))
    assert [r["data.test_size"] for r in rows] == ["64", "96"]
    assert list(rows[0]) == ["job", "job_dir", "data.test_size", "test/proj5", "test/add10", "test/5cm5deg",
                             "test/iou50", "test/proj_auc", "test/proj_err_median_px", "test/add_err_median_mm",
                             "test/fps"]  # not ckpt_path: every job shares it
    assert all(float(r["test/fps"]) > 0 and 0 <= float(r["test/proj5"]) <= 100 for r in rows)
    assert "test/fps" in (out / "resolution.md").read_text()


@pytest.mark.slow
def test_eval_best_reproduces_the_runs_test_on_its_own_data(confidence_sweep):
    """`python eval.py ckpt_path=best backend=eager` (docs/training.md: what reproduces the run's test):
    the newest run's best checkpoint, the data that run was tested on (4 images, not the default 200),
    the same test metrics; the first lines name the checkpoint, the data and the number of images.
    backend=auto would run bf16 or int8 on some processors, with accuracies of their own."""
    tmp, sweep_dir = confidence_sweep
    proc = run("eval.py", ["ckpt_path=best", "backend=eager"], cwd=tmp)
    log = proc.stdout + proc.stderr
    ckpt = log.split("checkpoint: ", 1)[1].split()[0]
    job = Path(ckpt).parents[1]
    trained = json.loads((job / "metrics.json").read_text())
    assert trained["best_checkpoint"] == ckpt and job.parent == sweep_dir
    assert "images: 4" in log and "from the checkpoint's training run" in log
    assert "_train8_test4_" in log.split("data: ", 1)[1].splitlines()[0]
    evaluated = json.loads(only("logs/eval/runs/*/metrics.json", tmp).read_text())
    for key in ("test/proj5", "test/add10", "test/n_missing"):
        assert evaluated[key] == trained[key], key
    # the errors agree to float rounding (docs/training.md says so, not "exactly"); a run without any pose
    # estimate has no median error, in both
    key = "test/proj_err_median_px"
    assert (key in evaluated) == (key in trained) == (trained["test/n_missing"] < 4)
    if key in trained:
        assert evaluated[key] == pytest.approx(trained[key], abs=1e-3)
    assert sorted(p.name.split("_")[2] for p in (tmp / "data" / "synthetic").iterdir()) == ["train8"]


@pytest.mark.slow
def test_eval_last_takes_overrides_over_the_stored_data(confidence_sweep, tmp_path):
    tmp, _ = confidence_sweep
    proc = run("eval.py", ["ckpt_path=last", "data.test_size=96", f"hydra.run.dir={tmp_path}/out"], cwd=tmp)
    log = proc.stdout + proc.stderr
    assert "checkpoints/last.ckpt" in log.split("checkpoint: ", 1)[1].splitlines()[0]
    assert "at 96 px" in log and "data.test_size from the command line" in log


def _evaluation_run():
    from singleshot6d.evaluation.run import EvaluationRun, EvaluationSettings
    from singleshot6d.geometry import ObjectModel

    cube = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.05, 0.05) for z in (-0.05, 0.05)])
    objects = {0: ObjectModel("cube", 0, cube, np.zeros((0, 3), dtype=int), 0.17)}
    return EvaluationRun("test", objects, {0: objects[0].control_points}, "sqpnp_lm",
                         EvaluationSettings(fps_warmup_images=4), num_overlays=0)


def test_fps_leaves_out_the_warm_up_images():
    """test/fps: a slow first batch (warm-up) does not count."""
    run = _evaluation_run()
    for seconds in (1.0, 0.5, 0.1, 0.1, 0.1, 0.1):  # batches of 2 images, the first two slow
        run.record_time(2, seconds)
    assert run.images == 12 and run.fps() == pytest.approx(8 / 0.4)
    short = _evaluation_run()
    short.record_time(2, 1.0)  # too short for a warm-up: every image counts
    assert short.fps() == pytest.approx(2.0)


def test_gathered_table_tells_jobs_with_different_results_apart(tmp_path):
    """Two jobs of a short run: every thresholded accuracy 0, the continuous metrics differ (the AUC
    3.88 against 11.85 %, the median 2D error 150 against 115 px, the fps by 0.001). `python
    sweeps/gather.py` shows those columns by default, with the decimals that tell the values apart and
    the better job's value in bold (higher AUC and fps, lower error)."""
    results = [{"test/proj_auc": 3.88, "test/proj_err_median_px": 150.2, "test/add_err_median_mm": 412.0,
                "test/fps": 20.001},
               {"test/proj_auc": 11.85, "test/proj_err_median_px": 115.3, "test/add_err_median_mm": 388.5,
                "test/fps": 20.002}]
    for k, result in enumerate(results):
        job = tmp_path / str(k)
        (job / ".hydra").mkdir(parents=True)
        (job / ".hydra" / "overrides.yaml").write_text(f"- data.test_size={416 + 64 * k}\n")
        (job / "metrics.json").write_text(json.dumps(
            {"test/proj5": 0.0, "test/add10": 0.0, "test/5cm5deg": 0.0, "test/iou50": 0.0, **result}))
    proc = run("sweeps/gather.py", [str(tmp_path)], cwd=tmp_path)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("| [")]
    assert len(lines) == 2
    header = proc.stdout.splitlines()[0].strip("| ").split(" | ")
    cells = [dict(zip(header, line.strip("| ").split(" | "))) for line in lines]
    assert [c["test/proj5"] for c in cells] == ["0.00", "0.00"]
    assert [c["test/proj_auc"] for c in cells] == ["3.88", "**11.85**"]
    assert [c["test/proj_err_median_px"] for c in cells] == ["150.20", "**115.30**"]
    assert [c["test/add_err_median_mm"] for c in cells] == ["412.00", "**388.50**"]
    assert [c["test/fps"] for c in cells] == ["20.001", "**20.002**"]
