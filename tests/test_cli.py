"""The entry points as users type them: config errors as one line with the nearest key or option
(exit status 1, no traceback unless HYDRA_FULL_ERROR=1), input paths checked before anything loads,
a quick ``--help``, and the ``singleshot6d`` console script from any folder."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def run(args: list[str], cwd: Path, full_error: bool = False) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    if full_error:
        env["HYDRA_FULL_ERROR"] = "1"
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def one_line_error(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr[-3000:]
    assert "Traceback" not in proc.stdout + proc.stderr
    return lines[0]


@pytest.mark.parametrize("override, expected", [
    ("trainer.max_epoch=2", "trainer.max_epoch is not a config key: did you mean trainer.max_epochs?"),
    ("model=tinny", "model=tinny: config group model has no option 'tinny'; did you mean model=tiny?"),
    ("object=custom", "object.name is not set"),
    ("logger=null", "logger=null: a config group takes an option name; to leave the group out write ~logger"),
    ("data.loader.batchsize=2", "did you mean data.loader.batch_size?"),
    ("data.augment.hu=0.2", "did you mean data.augment.hue?"),
])
def test_config_errors_are_one_line_with_the_nearest_valid_choice(tmp_path, override, expected):
    line = one_line_error(run([str(REPO / "train.py"), override], cwd=tmp_path))
    assert expected in line
    assert "recipe/synthetic" not in line  # the group the user typed, not the file that lists it
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").rglob("*.ckpt"))


@pytest.mark.parametrize("override, expected", [
    ("data.image_size=320", "data.image_size was renamed to data.input_size: write data.input_size=320"),
    ("data.hue=0.2", "data.hue was renamed to data.augment.hue: write data.augment.hue=0.2"),
    ("data.batch_size=2", "data.batch_size was renamed to data.loader.batch_size: write data.loader.batch_size=2"),
    ("data.synthetic_num_train=10",
     "data.synthetic_num_train was renamed to data.synthetic.num_train: write data.synthetic.num_train=10"),
    ("data.synthetic_pose.inplane_deg=30",
     "data.synthetic_pose.inplane_deg was renamed to data.synthetic.pose.inplane_deg: "
     "write data.synthetic.pose.inplane_deg=30"),
    ("data.augment=false", "data.augment was renamed to data.augment.enabled: write data.augment.enabled=false"),
    ("+data.pin_memory=true",
     "data.pin_memory was renamed to data.loader.pin_memory: write data.loader.pin_memory=true"),
])
def test_a_renamed_key_names_the_new_one(tmp_path, override, expected):
    assert one_line_error(run([str(REPO / "train.py"), override], cwd=tmp_path)) == f"error: {expected}"


def test_a_renamed_key_in_a_config_file_names_the_new_one(tmp_path):
    (tmp_path / "mine.yaml").write_text("defaults:\n  - train\n  - _self_\n\ndata:\n  scale_jitter: 0.1\n")
    line = one_line_error(run([str(REPO / "train.py"), "-cd", str(tmp_path), "-cn", "mine"], cwd=tmp_path))
    assert line == ("error: data.scale_jitter was renamed to data.augment.scale_jitter "
                    "(a key of the config file)")


def test_a_typo_in_a_sweep_is_reported_before_any_job(tmp_path):
    line = one_line_error(run([str(REPO / "train.py"), "-m", "seed=1,2", "trainer.max_epoch=3"], cwd=tmp_path))
    assert "did you mean trainer.max_epochs?" in line


def test_hydra_full_error_shows_the_traceback(tmp_path):
    proc = run([str(REPO / "train.py"), "object=custom"], cwd=tmp_path, full_error=True)
    assert proc.returncode == 1 and "Traceback" in proc.stderr and "object.name" in proc.stderr


@pytest.mark.parametrize("args, expected", [
    (["input=missing_photos/", "ckpt_path=best"], "input=missing_photos/: no such file or folder"),
    (["input=.", "ckpt_path=nope.ckpt"], "ckpt_path=nope.ckpt: no such file or folder"),
    (["input=.", "ckpt_path=best", "camera=nope.json"], "camera=nope.json: no such file or folder"),
])
def test_predict_checks_its_inputs_before_loading_anything(tmp_path, args, expected):
    code = ("import runpy, sys; sys.argv = ['predict.py'] + sys.argv[1:]; "
            f"runpy.run_path({str(REPO / 'predict.py')!r}, run_name='__main__')")
    proc = run(["-c", code, *args], cwd=tmp_path)
    assert expected in one_line_error(proc)


def test_help_lists_the_groups_without_importing_torch(tmp_path):
    code = ("import runpy, sys; sys.argv = ['train.py', '--help']; "
            f"runpy.run_path({str(REPO / 'train.py')!r}, run_name='__main__'); "
            "print('torch imported:', 'torch' in sys.modules)")
    proc = run(["-c", code], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "model: cpu, multi, paper, tiny" in proc.stdout and "python train.py" in proc.stdout
    assert "torch imported: False" in proc.stdout


def test_console_script_runs_from_any_folder(tmp_path):
    proc = run(["-m", "singleshot6d.cli"], cwd=tmp_path)
    assert proc.returncode == 0 and all(c in proc.stdout for c in ("train", "eval", "predict", "export", "check"))
    proc = run(["-m", "singleshot6d.cli", "eval", "--cfg", "job"], cwd=tmp_path)  # the packaged configs
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "ckpt_path: null" in proc.stdout and "data_from_checkpoint: true" in proc.stdout
    line = one_line_error(run(["-m", "singleshot6d.cli", "train", "model=tinny"], cwd=tmp_path))
    assert "did you mean model=tiny?" in line
    proc = run(["-m", "singleshot6d.cli", "check", "--help"], cwd=tmp_path)
    assert proc.returncode == 0 and "usage" in proc.stdout.lower()


NOISE = ("libpng", "💡", "litlogger", "litmodels", "anonymous setting", "LeafSpec", "FLOPs", "Total Flops",
         "pin_memory", "_best ", "synthesize →", "Skipping setting a default")


@pytest.mark.slow
def test_train_and_eval_logs_are_quiet(tmp_path):
    """The console output, through the scripts with the default logger (wandb offline + csv): none of the
    noise lines, a short synthesize label, tqdm bars in both tasks, each Lightning line once."""
    tiny = ["model=tiny", "data.synthetic.num_train=8", "data.synthetic.num_test=4", "data.input_size=64",
            "data.train_sizes=[64]", "data.loader.batch_size=4", "data.loader.num_workers=0", "data.val_max_images=4",
            "trainer.precision=32", "trainer.max_epochs=1", "trainer.check_val_every_n_epoch=1",
            "loss.pretrain_epochs=0", "+data.loader.pin_memory=true"]
    proc = run([str(REPO / "train.py"), *tiny], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    log = proc.stdout + proc.stderr
    assert [n for n in NOISE if n in log] == []
    assert "synthesize: 100%" in log and "Epoch 0: 100%" in log
    assert log.count("GPU available:") == 1
    proc = run([str(REPO / "eval.py"), "ckpt_path=best", "data.loader.num_workers=0"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    log = proc.stdout + proc.stderr
    assert [n for n in NOISE if n in log] == []
    assert "Testing DataLoader 0: 100%" in log and "it/s]" in log  # tqdm, not Rich


def test_heavy_parts_are_extras_and_the_test_extra_pulls_them():
    import tomllib

    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    required = " ".join(project["dependencies"])
    extras = project["optional-dependencies"]
    for package, extra in (("wandb", "wandb"), ("tensorboard", "tensorboard"), ("onnxruntime", "onnx"),
                           ("onnxscript", "onnx"), ("hydra-optuna-sweeper", "sweeps"),
                           ("hydra-submitit-launcher", "sweeps"), ("torchao", "torchao"), ("pybullet", "pybullet")):
        assert package not in required and any(d.startswith(package) for d in extras[extra]), package
    assert any(d.startswith("optuna>=2.10,<3") for d in extras["sweeps"])  # what the sweeper resolves to
    assert "singleshot6d[wandb,tensorboard,onnx,sweeps,torchao,pybullet]" in extras["test"]
    assert project["scripts"]["singleshot6d"] == "singleshot6d.cli:main"
    command_1 = next(line for line in (REPO / "README.md").read_text().splitlines() if "python train.py &&" in line)
    assert 'pip install -e ".[wandb]"' in command_1  # the default logger=wandb gets its package


def test_default_logger_without_wandb_logs_to_csv_and_says_so(tmp_path, monkeypatch, caplog):
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from singleshot6d.training import loggers

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"paths.output_dir={tmp_path}"])
    GlobalHydra.instance().clear()
    monkeypatch.setattr(loggers, "has_module", lambda name: name != "wandb")
    made = loggers.instantiate_loggers(cfg)
    assert [type(logger).__name__ for logger in made] == ["CSVLogger"]
    assert "pip install 'singleshot6d[wandb]'" in caplog.text
