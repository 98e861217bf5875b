"""experiment=custom_cpu, as the README gives it: one object of a LINEMOD-layout folder, views rendered
from its mesh mixed in, a scoreable BOP CSV (the object's obj_id). Shrunk only in size (⅛ width, 64 px,
one epoch): the recipe's own keys (budget, jitter, mesh views, input sizes) are what the user gets."""
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

from conftest import small_duck_set

REPO = Path(__file__).resolve().parents[1]


def test_the_custom_cpu_recipe_trains_on_a_linemod_folder(tmp_path):
    real = small_duck_set(tmp_path / "set", num_train=8, num_test=4)
    run = tmp_path / "run"
    overrides = [
        "experiment=custom_cpu", "object.name=duck", "object.obj_id=1", f"data.root={real['root'] / 'linemod'}",
        f"data.camera={real['camera']}",
        # smaller and shorter, for a test (the packaged trunk is for the recipe's ¼ width: none at ⅛)
        "model.width=0.125", "model.init_weights=null", "data.input_size=64", "data.train_sizes=[64]", "data.loader.batch_size=4",
        "data.loader.num_workers=0", "data.val_max_images=4", "trainer.budget_minutes=null", "trainer.max_epochs=1",
        "trainer.check_val_every_n_epoch=1", "loss.pretrain_epochs=0", "trainer.precision=32", "logger=csv",
        f"paths.data_dir={tmp_path / 'data'}", f"paths.log_dir={tmp_path / 'logs'}", f"hydra.run.dir={run}",
    ]
    env = dict(os.environ, WANDB_MODE="disabled", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, str(REPO / "train.py"), *overrides], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    log = proc.stdout + proc.stderr
    assert "training set of duck: 8 photos + 8 views rendered from its mesh (data.mesh_views.mix=0.5)" in log
    assert list((tmp_path / "data" / "mesh_views").glob("duck_8views_*/mesh_views.json"))
    config = (run / ".hydra" / "config.yaml").read_text()
    assert "hue: 0.1" in config and "width: 0.125" in config  # the paper's jitter; the network as given
    metrics = json.loads((run / "metrics.json").read_text())
    with open(run / "bop_results.csv") as f:
        rows = list(csv.DictReader(f))
    # scoreable as it is: each of the 4 test images has one estimate of obj_id 1, or is counted missing
    # (the tiny model's poses may all fail), and only an estimate can be a correct pose
    assert len(rows) + metrics["test/n_missing"] == 4
    assert all(r["obj_id"] == "1" for r in rows) and len({r["im_id"] for r in rows}) == len(rows)
    assert metrics["test/proj5"] <= 100 * len(rows) / 4


def test_the_recipe_starts_from_the_packaged_trunk():
    """The packaged pose-pretrained trunk fits the recipe's network: every trunk tensor loads, the head
    (one class here, 16 in the trunk's training) keeps its initialisation."""
    import torch
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from singleshot6d.model.checkpoint import build_net
    from singleshot6d.model.pretrained import TRUNK_PREFIXES, packaged_trunk

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        cfg = compose("train", ["experiment=custom_cpu", "object.name=duck", "data.root=/nowhere"])
    assert cfg.model.init_weights == "pretrained"
    stored = torch.load(packaged_trunk(cfg.model.width))
    assert packaged_trunk(cfg.model.width).stat().st_size < 15e6
    net = build_net(cfg.model, num_classes=1)
    own = net.state_dict()
    assert set(stored) == {k for k in own if k.startswith(TRUNK_PREFIXES)}
    for k, v in stored.items():
        assert torch.equal(own[k], v.to(own[k].dtype)), k


def test_the_demo_starts_from_a_trunk_that_never_saw_its_object():
    """``python train.py`` (the demo: the ¼-width network on the duck) starts from the packaged trunk,
    and the trunk's own run (experiment=trunk) trains from scratch on 16 classes without the duck."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        demo = compose("train")
        trunk = compose("train", ["experiment=trunk"])
    assert demo.model.width == 0.25 and demo.model.init_weights == "pretrained"
    assert [o.name for o in demo.objects] == ["duck"]
    names = [o.name for o in trunk.objects]
    assert trunk.model.init_weights is None and len(names) == 16 and "duck" not in names
