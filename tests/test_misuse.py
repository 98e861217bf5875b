"""Plain misuses of the commands, typed as a user types them: a wrong type for a key, a missing or
wrong file, a value out of range, an unknown choice. Each ends in one line ``error: …`` naming the
key or file and what is wrong, with exit status 1 and no traceback (singleshot6d.core.errors).

The cases that fail before torch is imported (composition, value types, the tools' own checks) run
in the fast set; those that import the tasks (a few seconds each) are marked slow.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from singleshot6d.data.meshes import builtin_mesh
from singleshot6d.geometry import ObjectModel
from singleshot6d.model.checkpoint import ObjectInfo
from singleshot6d.training.module import PoseModule

REPO = Path(__file__).resolve().parents[1]
TRAIN, EVAL, PREDICT = (str(REPO / f"{name}.py") for name in ("train", "eval", "predict"))
CLI = ("-m", "singleshot6d.cli")  # the console script `singleshot6d`
slow = pytest.mark.slow


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    """A folder with what the cases name: one image, an empty folder, a file that is no
    checkpoint / ONNX / darknet model, a camera file that is no JSON, a tiny random checkpoint and one without
    the model's metadata."""
    root = tmp_path_factory.mktemp("misuse")
    (root / "images").mkdir()
    Image.fromarray(np.zeros((48, 64, 3), np.uint8)).save(root / "images" / "a.png")
    (root / "empty").mkdir()
    (root / "bad.ckpt").write_text("not a checkpoint\n")
    (root / "bad.onnx").write_text("not a model\n")
    (root / "bad.weights").write_bytes(b"\0" * 17)
    (root / "camera.json").write_text("{fx: 500\n")
    torch.manual_seed(0)
    module = PoseModule(objects=[{"name": "duck"}], net={"width": 0.125}, loss={})
    module.metadata = [ObjectInfo.of(ObjectModel.from_mesh("duck", 0, builtin_mesh("duck"))).to_dict()]
    checkpoint = {"state_dict": module.state_dict()}
    module.on_save_checkpoint(checkpoint)
    torch.save(checkpoint, root / "tiny.ckpt")
    torch.save({"state_dict": {}}, root / "plain.ckpt")
    return root


# (the command as typed, the parts the error line must hold); the command runs in the `files` folder
CASES = [
    # train.py / eval.py: the composed config, checked before the task runs
    ([TRAIN, "objects=[{name: duck}]"], ["objects=[{name: duck}]", "config group", "single", "linemod13"]),
    ([TRAIN, "experiment=custom_multi_cpu", "objects=[mug,box]", "data.root=."],
     ["objects=[mug,box]", "config group objects has no option", "custom_objects=[mug,box]"]),
    ([TRAIN, "experiment=custom_multi_cpu", "custom_objects=[mug]", "data.root=."],
     ["custom_objects=['mug']", "experiment=custom_cpu object.name=mug"]),
    ([TRAIN, "trainer.max_epochs=abc"], ["trainer.max_epochs=abc", "takes an integer"]),
    ([TRAIN, "trainer.max_epochs=2.5"], ["trainer.max_epochs=2.5", "takes an integer"]),
    ([TRAIN, "trainer.budget_minutes=ten"], ["trainer.budget_minutes=ten", "integer"]),
    ([TRAIN, "data.augment.enabled=maybe"], ["data.augment.enabled=maybe", "true or false"]),
    ([TRAIN, "optim.lr=fast"], ["optim.lr", "not a config key"]),
    ([EVAL, "ckpt_path=last", "seed=x"], ["seed=x", "takes an integer"]),
    ([*CLI, "train", "data=imagenet"], ["data=imagenet", "no option 'imagenet'"]),
    ([*CLI, "predict", "ckpt_path=bad.ckpt", "input=images", "decode.detection_threshold=high"],
     ["decode.detection_threshold=high", "takes a number"]),
    ([PREDICT, "ckpt_path=bad.ckpt", "input=images", "batch_size=two"], ["batch_size=two", "takes an integer"]),
    ([PREDICT, "ckpt_path=missing.ckpt", "input=images"], ["ckpt_path=missing.ckpt", "no such file"]),
    ([PREDICT, "ckpt_path=bad.ckpt", "input=missing"], ["input=missing", "no such file"]),
    # the tools
    (["-m", "singleshot6d.data.check", "empty", "--camera", "camera.json"],
     ["--camera", "camera.json", "not valid JSON"]),
    ([*CLI, "check", "empty", "--camera", "missing.json"], ["--camera", "missing.json", "not found"]),
    (["-m", "singleshot6d.data.synthesize", "--out", "out1", "--mesh", "missing.ply"],
     ["missing.ply", "is neither a built-in object", "nor a mesh file"]),
    (["-m", "singleshot6d.data.synthesize", "--out", "out2", "--num-train", "-5"], ["num_train=-5", ">= 0"]),
    (["-m", "singleshot6d.data.synthesize", "--out", "images"], ["output folder images is not empty", "--overwrite"]),
    ([*CLI, "export", "--ckpt", "bad.ckpt", "--out", "m.onnx"], ["cannot read checkpoint bad.ckpt"]),
    (["-m", "singleshot6d.predict.export", "--weights", "bad.weights", "--out", "m.onnx"],
     ["bad.weights", "not a whole number of float32 values"]),
    # predict.py: the settings and the files, after the task is imported
    pytest.param([PREDICT, "input=images"], ["needs exactly one of ckpt_path=", "got none"], marks=slow),
    pytest.param([PREDICT, "ckpt_path=bad.ckpt", "input=images"], ["checkpoint bad.ckpt is truncated or corrupt"],
                 marks=slow),
    pytest.param([PREDICT, "onnx=bad.onnx", "input=images"], ["bad.onnx", "not an ONNX model"], marks=slow),
    pytest.param([PREDICT, "weights=bad.weights", "input=images"], ["bad.weights", "float32 values"], marks=slow),
    pytest.param([PREDICT, "ckpt_path=bad.ckpt", "input=images", "backend=turbo"], ["backend='turbo'", "eager"],
                 marks=slow),
    pytest.param([PREDICT, "ckpt_path=bad.ckpt", "input=images", "device=tpu"], ["device='tpu'", "cuda"], marks=slow),
    pytest.param([PREDICT, "ckpt_path=bad.ckpt", "input=images", "threads=-2"], ["threads=-2", ">= 1"], marks=slow),
    pytest.param([PREDICT, "ckpt_path=tiny.ckpt", "input=images", "input_size=100"],
                 ["input_size", "multiple of 32", "100"], marks=slow),
    pytest.param([PREDICT, "ckpt_path=tiny.ckpt", "input=images", "export=tflite"], ["export='tflite'", "onnx"],
                 marks=slow),
    pytest.param([EVAL, "ckpt_path=bad.ckpt"], ["checkpoint bad.ckpt is truncated or corrupt"], marks=slow),
    pytest.param([TRAIN, "debug=fast_dev_run", "logger=csv", "trainer.budget_minutes=-3"],
                 ["trainer.budget_minutes=-3", "must be positive"], marks=slow),
    pytest.param([TRAIN, "experiment=custom_multi_cpu", "custom_objects=[mug,box]", "data.root=."],
                 ["object 'mug' has no folder under data.root=.", "folders there: empty, images"], marks=slow),
    pytest.param([PREDICT, "ckpt_path=plain.ckpt", "input=images"],
                 ["plain.ckpt is not a singleshot6d PoseModule checkpoint"], marks=slow),
]


def _name(case) -> str:
    args = case.values[0] if hasattr(case, "values") else case[0]
    return " ".join(Path(a).name if a.endswith(".py") else a for a in args)


@pytest.mark.parametrize("args, parts", CASES, ids=[_name(c) for c in CASES])
def test_misuse_is_one_line_and_exit_status_1(files, args, parts):
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    proc = subprocess.run([sys.executable, *args], cwd=files, env=env, capture_output=True, text=True, timeout=300)
    output = proc.stdout + proc.stderr
    assert "Traceback" not in output, output[-3000:]
    assert proc.returncode == 1, output[-3000:]
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1, output[-3000:]
    for part in parts:
        assert part in errors[0], errors[0]
