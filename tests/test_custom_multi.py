"""experiment=custom_multi_cpu, as docs/training.md gives it (the command of
singleshot6d.benchmarks.custom_multi): three objects of one's own, each a
LINEMOD-layout folder, as one 3-class model, tested on rendered scenes where they occlude each other
(the generator's Occlusion-style split). Shrunk only in size (⅛ width, 64 px, one epoch), with the knobs
of tests/test_custom_cpu.py: the recipe's own keys (pasting, anchors, budget, jitter) are what the
user gets."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from singleshot6d.benchmarks.custom_multi import COMMAND, MESHES, command as documented, table, write_scenes
from singleshot6d.core.resolvers import _custom_objects

REPO = Path(__file__).resolve().parents[1]
NAMES = list(MESHES)
#: smaller and shorter, for a test (the packaged trunk is for the recipe's ¼ width: none at ⅛)
TEST_SIZE = ["model.width=0.125", "model.init_weights=null", "data.input_size=64", "data.train_sizes=[64]",
             "data.loader.batch_size=4", "data.loader.num_workers=0", "data.val_max_images=4",
             "trainer.budget_minutes=null", "trainer.max_epochs=1", "trainer.check_val_every_n_epoch=1",
             "loss.pretrain_epochs=0", "trainer.precision=32", "logger=csv"]
OCCLUSION_FRAMES = 6  # ≠ the 4 test frames of each object: the test's counts tell the splits apart


def _run(script: str, args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, WANDB_MODE="disabled", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, str(REPO / script), *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return proc


def test_the_documented_command_is_the_one_tested():
    text = (REPO / "docs" / "training.md").read_text()
    typed = " ".join(f"'{a}'" if " " in a else a for a in COMMAND).replace("ROOT", "data/mine")
    assert f"python train.py {typed}" in text


@pytest.mark.slow
def test_three_objects_of_ones_own_train_one_model_tested_per_object_on_occluding_scenes(tmp_path):
    root = write_scenes(tmp_path / "mine", num_train=8, num_test=4, num_occlusion=OCCLUSION_FRAMES, image_size=(160, 120))
    logs = tmp_path / "logs"
    where = [f"paths.data_dir={tmp_path / 'data'}", f"paths.log_dir={logs}"]
    command = documented(root)
    run = logs / "train" / "run"
    proc = _run("train.py", [*command, *TEST_SIZE, *where, f"hydra.run.dir={run}"], tmp_path)
    log = proc.stdout + proc.stderr
    for name in NAMES:
        assert f"training set of {name}: 8 photos + 8 views rendered from its mesh" in log
    checkpoint = torch.load(run / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    objects = checkpoint["hyper_parameters"]["objects"]
    assert [o["name"] for o in objects] == NAMES and [o["obj_id"] for o in objects] == [1, 2, 3]
    assert [o["symmetric"] for o in objects] == [False, False, True]
    assert checkpoint["state_dict"]["net.head.weight"].shape[0] == 5 * (19 + 3)  # 5 anchors, 3 classes
    data = checkpoint["datamodule_hyper_parameters"]
    assert data["augment"]["paste_max"] == 2 and data["test_split"] == "test_occlusion"
    assert checkpoint["global_step"] > 0
    metrics = json.loads((run / "metrics.json").read_text())
    summary = json.loads((run / "test_summary.json").read_text())
    # each object is in every one of the Occlusion-style frames (3 per frame), scored on its own
    assert {k: v["n"] for k, v in summary["poses"]["objects"].items()} == dict.fromkeys(NAMES, OCCLUSION_FRAMES)
    assert set(summary["detections"]["classes"]) == set(NAMES)
    for name in NAMES:
        assert 0 <= metrics[f"test/{name}/proj5"] <= 100
    assert 0 <= metrics["test/map50"] <= 100
    rows = table(run)  # the benchmark's table of the same files
    assert [r.split(" | ")[0] for r in rows[2:]] == [f"| {n}" for n in NAMES] + ["| mean"] and "mAP50" in rows[-1]

    # eval.py after it: the newest run, and the same command with ckpt_path=last
    for args, out in (([], "eval_last"), (command, "eval_same")):
        _run("eval.py", [*args, "ckpt_path=last", *where, f"hydra.run.dir={tmp_path / out}"], tmp_path)
        again = json.loads((tmp_path / out / "test_summary.json").read_text())
        assert {k: v["n"] for k, v in again["poses"]["objects"].items()} == dict.fromkeys(NAMES, OCCLUSION_FRAMES)
        assert "test/map50" in json.loads((tmp_path / out / "metrics.json").read_text())


def test_the_recipe_is_the_cpu_one_with_the_multi_object_head_and_pasting():
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        cfg = compose("train", ["experiment=custom_multi_cpu", "custom_objects=[mug,widget,gizmo]",
                                "data.root=/nowhere"])
        single = compose("train", ["experiment=custom_cpu", "object.name=mug", "data.root=/nowhere"])
    assert [o.name for o in cfg.objects] == NAMES and cfg.data.objects == NAMES
    assert cfg.data.class_indices == [0, 1, 2] and cfg.data.obj_ids == [1, 2, 3] and cfg.data.symmetric == []
    assert cfg.model.num_anchors == 5 and cfg.model.width == 0.25 and cfg.model.init_weights == "pretrained"
    assert cfg.data.augment.paste_max == 2 and cfg.data.occlusion_folder == "mug"
    assert "object" not in cfg
    for key in ("trainer.budget_minutes", "data.input_size", "data.train_sizes", "data.mesh_views.mix",
                "data.augment.hue", "optim", "trainer.precision", "data.val_split", "data.test_split"):
        assert OmegaConf.select(cfg, key) == OmegaConf.select(single, key), key


def test_an_entry_is_a_folder_name_or_an_object_mapping():
    objects = _custom_objects(["a", {"name": "b", "symmetric": True, "diameter": 0.2}, {"name": "c", "obj_id": 7}])
    assert objects == [
        {"name": "a", "obj_id": 1, "diameter": None, "symmetric": False, "mesh": None},
        {"name": "b", "obj_id": 2, "diameter": 0.2, "symmetric": True, "mesh": None},
        {"name": "c", "obj_id": 7, "diameter": None, "symmetric": False, "mesh": None},
    ]
    for bad, words in ((["a"], "experiment=custom_cpu object.name=a"), (["a", "a"], "'a' more than once"),
                       (["a", {"name": "b", "colour": 1}], "unknown key 'colour'"), ("a", "a list"),
                       (["a", {"symmetric": True}], "a folder name or a mapping with a name")):
        with pytest.raises(ValueError, match=words):
            _custom_objects(bad)
