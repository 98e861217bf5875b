"""Training refuses bad data, takes a camera for every layout and writes BOP ids for
the LINEMOD layout. Every row of the corruption table is a corrupted copy of the
synthetic duck dataset (tests/conftest.py) run through ``tasks.train.train`` — what ``python train.py``
calls — with ``data=linemod``; one run goes through ``train.py`` itself for the exit status.
"""
from __future__ import annotations

import csv
import json
import logging
import os
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from singleshot6d.data.check import check_dataset, main as check_main
from singleshot6d.data.check.training import DataCheckError
from singleshot6d.data.datamodule import PoseDataModule
from singleshot6d.data.linemod import OCCLUSION_ORDER
from singleshot6d.geometry import load_mesh
from singleshot6d.tasks.train import train

from test_train import compose_run

REPO = Path(__file__).resolve().parents[1]
DUCK = "linemod/duck"


def _camera(K) -> str:
    return f"[{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}]"


def _overrides(root: Path, K, logs: Path, *extra: str) -> list[str]:
    return ["data=linemod", "object=duck", f"data.root={root / 'linemod'}", f"data.camera={_camera(K)}",
            "model=tiny", "logger=csv", "~callbacks.progress_bar", f"paths.log_dir={logs}",
            "data.input_size=64", "data.train_sizes=[64]", "data.loader.batch_size=2", "data.loader.num_workers=0",
            "data.loader.pin_memory=false",
            "trainer.precision=32", "trainer.max_epochs=1", "trainer.enable_progress_bar=false",
            "trainer.log_every_n_steps=1", "module.visualization.num_images=0", "loss.pretrain_epochs=0", *extra]


def _refused(root: Path, K, tmp_path: Path, *extra: str) -> str:
    cfg = compose_run("train", _overrides(root, K, tmp_path / "logs", *extra), tmp_path / "run")
    with pytest.raises(DataCheckError) as err:
        train(cfg)
    message = str(err.value)
    assert message.startswith("data check failed") and "data.validate=warn" in message
    assert not list((tmp_path / "run").glob("checkpoints/*.ckpt"))  # refused before the first step
    return message


def _labels(root: Path) -> list[Path]:
    return sorted((root / DUCK / "labels").glob("*.txt"))


def _rewrite_points(path: Path, transform) -> None:
    values = np.array(path.read_text().split(), dtype=float)
    points = transform(values[1:19].reshape(9, 2))
    path.write_text(f"{int(values[0])} " + " ".join(f"{v:.6f}" for v in [*points.reshape(-1), *values[19:]]) + "\n")


# ------------------------------------------------------------------------------ the corruption table
def test_mesh_in_millimetres(duck_dataset_copy, tmp_path):
    root, K = duck_dataset_copy
    path = root / DUCK / "duck.ply"
    mesh = load_mesh(path)
    trimesh.Trimesh(mesh.vertices * 1000, mesh.faces, process=False).export(path)
    message = _refused(root, K, tmp_path)
    assert f"{path}: [mesh-units]" in message and "millimetres" in message


def test_corners_in_the_occlusion_order(duck_dataset_copy, tmp_path):
    root, K = duck_dataset_copy
    for path in _labels(root):
        def occlusion_order(points):
            stored = np.empty_like(points)
            stored[list(OCCLUSION_ORDER)] = points  # so that fixed = stored[OCCLUSION_ORDER]
            return stored
        _rewrite_points(path, occlusion_order)
    message = _refused(root, K, tmp_path)
    lines = [line for line in message.splitlines() if "[corner-order]" in line]
    label = re.escape(f"{root / DUCK / 'labels'}/") + r"\d{6}\.txt:1: \[corner-order\]"
    assert lines and all(re.search(label, line) for line in lines)
    assert "reorder the points with fixed = stored[" in lines[0]


def test_images_at_half_size(duck_dataset_copy, tmp_path):
    root, K = duck_dataset_copy
    for path in (root / DUCK / "JPEGImages").glob("*.jpg"):
        image = cv2.imread(str(path))
        cv2.imwrite(str(path), cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2)))
    message = _refused(root, K, tmp_path)
    assert "[intrinsics] principal point" in message and "outside the 80x60 image" in message
    assert "JPEGImages/0000" in message and "intrinsics: data.camera" in message


def test_points_off_the_image(duck_dataset_copy, tmp_path):
    root, K = duck_dataset_copy
    _rewrite_points(_labels(root)[0], lambda p: p + [1.5, 0.0])
    message = _refused(root, K, tmp_path)
    assert f"{_labels(root)[0]}:1: [off-image]" in message and "outside the 160x120 image" in message


def test_labels_in_pixels(duck_dataset_copy, tmp_path):
    root, K = duck_dataset_copy
    _rewrite_points(_labels(root)[1], lambda p: p * [160, 120])
    message = _refused(root, K, tmp_path)
    assert f"{_labels(root)[1]}:1: [malformed-label]" in message and "these look like pixels" in message


def test_truncated_jpeg(duck_dataset_copy, tmp_path):
    root, K = duck_dataset_copy
    path = root / DUCK / "JPEGImages/000001.jpg"
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.4)])
    message = _refused(root, K, tmp_path)
    assert f"{path}: [unreadable-image] JPEG file is truncated" in message


def test_empty_train_list(duck_dataset_copy, tmp_path, capsys):
    root, K = duck_dataset_copy
    (root / DUCK / "train.txt").write_text("")
    message = _refused(root, K, tmp_path)
    assert f"{root / DUCK / 'train.txt'}: [empty-split] the train split (train) is empty" in message
    # and the checker no longer says "result: OK"
    assert check_main([str(root / "linemod"), "--out", str(tmp_path / "check"), "--samples", "0"]) == 1
    out = capsys.readouterr().out
    assert f"{root / DUCK / 'train.txt'}: [empty-split]" in out and "result: FAILED" in out


def test_a_folder_to_test_on_only_needs_no_training_split(duck_dataset_copy, tmp_path):
    """eval.py's data (setup("test")) may have an empty train.txt, photos kept for testing; training
    (setup("fit")) still refuses it, naming the file."""
    from hydra.utils import instantiate

    root, K = duck_dataset_copy
    (root / DUCK / "train.txt").write_text("")
    cfg = compose_run("train", _overrides(root, K, tmp_path / "logs", "data.mesh_views.mix=0.5",
                                          f"data.mesh_views.cache_dir={tmp_path / 'views'}"), tmp_path / "run")
    tested = instantiate(cfg.data)
    tested.setup("test")
    assert tested.records["test"] and not tested.records["train"]
    assert not (tmp_path / "views").exists()  # no training views rendered for a test
    with pytest.raises(DataCheckError, match=r"train\.txt: \[empty-split\]"):
        instantiate(cfg.data).setup("fit")


def test_plausible_but_wrong_camera_shows_in_the_residual(duck_dataset_copy, tmp_path, caplog):
    root, K = duck_dataset_copy
    wrong = K.copy()
    wrong[0, 2], wrong[1, 2] = 200 / 4, 150 / 4  # cx, cy = 200, 150 of a 640×480 camera, at 160×120

    def median(report_text: str) -> float:
        return float(report_text.split("reprojection residual: median ")[1].split(" px")[0])

    right = median(check_dataset(root / "linemod", layout="linemod", K=K).format())
    bad = median(check_dataset(root / "linemod", layout="linemod", K=wrong).format())
    assert bad > max(3 * right, 0.3), (right, bad)
    caplog.set_level(logging.INFO)
    cfg = compose_run("train", _overrides(root, K, tmp_path / "logs", f"data.camera={_camera(wrong)}",
                                          "debug=fast_dev_run", "test=false"), tmp_path / "run")
    train(cfg)  # plausible: no error, but the statistic is in the training log
    logged = [r.getMessage() for r in caplog.records if "data check (data.validate=strict)" in r.getMessage()]
    assert logged and f"reprojection residual median {bad:.2f} px" in logged[0]


# ---------------------------------------------------------------------------- modes, exit status
def test_train_py_exits_1_with_one_line_per_problem(duck_dataset_copy, tmp_path):
    root, K = duck_dataset_copy
    _rewrite_points(_labels(root)[0], lambda p: p * [160, 120])
    env = dict(os.environ, WANDB_MODE="disabled", OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(REPO / "src"), os.environ.get("PYTHONPATH", "")]))
    result = subprocess.run([sys.executable, "train.py", *_overrides(root, K, tmp_path / "logs")], cwd=REPO, env=env,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 1, result.stdout[-2000:] + result.stderr[-2000:]
    assert "Traceback" not in result.stderr
    assert f"{_labels(root)[0]}:1: [malformed-label]" in result.stderr


def test_warn_trains_anyway_and_off_skips_the_check(duck_dataset_copy, tmp_path, caplog):
    root, K = duck_dataset_copy
    _rewrite_points(_labels(root)[0], lambda p: p + [1.5, 0.0])
    caplog.set_level(logging.INFO)
    cfg = compose_run("train", _overrides(root, K, tmp_path / "logs", "data.validate=warn", "debug=fast_dev_run",
                                          "test=false"), tmp_path / "warn")
    train(cfg)
    assert any("[off-image]" in r.getMessage() and r.levelno == logging.WARNING for r in caplog.records)
    caplog.clear()
    cfg = compose_run("train", _overrides(root, K, tmp_path / "logs", "data.validate=off", "debug=fast_dev_run",
                                          "test=false"), tmp_path / "off")
    train(cfg)
    assert not any("data check" in r.getMessage() for r in caplog.records)
    with pytest.raises(ValueError, match="data.validate must be one of strict|warn|off"):
        PoseDataModule(root=str(root / "linemod"), layout="linemod", objects=["duck"], validate="yes").setup()


# ------------------------------------------------------------------------------------ data.camera
@pytest.mark.parametrize("form", ["list", "string", "json", "bop"])
def test_data_camera_forms(duck_dataset, tmp_path, form):
    root, K = duck_dataset
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    value = {"list": f"[{fx},{fy},{cx},{cy}]", "string": f"'{fx},{fy},{cx},{cy}'",
             "bop": str(root / "bop" / "camera.json"), "json": str(tmp_path / "cam.json")}[form]
    (tmp_path / "cam.json").write_text(json.dumps({"fx": fx, "fy": fy, "cx": cx, "cy": cy}))
    overrides = _overrides(root, K, tmp_path / "logs")
    overrides[3] = f"data.camera={value}"
    cfg = compose_run("train", overrides, tmp_path / "run")
    from hydra.utils import instantiate

    dm = instantiate(cfg.data)
    dm.setup()
    np.testing.assert_allclose(dm.records["train"][0].K, K)
    np.testing.assert_allclose(dm.camera.K, K)


def test_data_camera_errors_name_the_setting(duck_dataset, tmp_path):
    root, _ = duck_dataset
    with pytest.raises(ValueError, match=r"data.camera: camera file not found: .*nope.json"):
        PoseDataModule(root=str(root / "linemod"), layout="linemod", camera=str(tmp_path / "nope.json"))
    with pytest.raises(ValueError, match=r"data.camera: expected 4 numbers fx, fy, cx, cy, got 3"):
        PoseDataModule(root=str(root / "linemod"), layout="linemod", camera=[1, 2, 3])


# --------------------------------------------------------------------------- BOP ids, BOP CSV
def test_bop_csv_of_a_linemod_layout_run_of_a_custom_object_is_scoreable(duck_dataset_copy, tmp_path, monkeypatch):
    """object=custom object.name=part object.obj_id=1 on a LINEMOD-layout folder: the CSV's rows are
    (scene_id, im_id, obj_id) keys of the same frames' BOP ground truth (the synthetic set writes both).

    A one-epoch network's points are degenerate and PnP refuses them (no CSV row), so its detections
    get a placeholder pose here; the ids under test come from the data and the config."""
    from singleshot6d.training.module import PoseModule

    predict = PoseModule.predict_poses

    def posed(self, *args, **kwargs):
        detections = predict(self, *args, **kwargs)
        for dets in detections:
            for d in dets:
                d.R, d.t, d.pnp_ok = np.eye(3), np.array([0.0, 0.0, 0.5]), True
        return detections

    monkeypatch.setattr(PoseModule, "predict_poses", posed)
    root, K = duck_dataset_copy
    lm = root / "linemod"
    (lm / "duck").rename(lm / "part")
    (lm / "part/duck.ply").rename(lm / "part/part.ply")
    for name in ("train.txt", "test.txt"):
        path = lm / "part" / name
        path.write_text(path.read_text().replace("linemod/duck/", "linemod/part/"))
    overrides = [o for o in _overrides(root, K, tmp_path / "logs") if o != "object=duck"]
    cfg = compose_run("train", [*overrides, "object=custom", "object.name=part", "object.obj_id=1"], tmp_path / "run")
    train(cfg)
    rows = list(csv.DictReader((tmp_path / "run" / "bop_results.csv").open()))
    assert rows, "no pose in the BOP CSV"
    gt = {}
    for scene in (root / "bop" / "test").iterdir():
        for im_id, objects in json.loads((scene / "scene_gt.json").read_text()).items():
            gt[(int(scene.name), int(im_id))] = {o["obj_id"] for o in objects}
    for row in rows:
        key = (int(row["scene_id"]), int(row["im_id"]))
        assert key in gt and int(row["obj_id"]) in gt[key], row
    assert {int(r["obj_id"]) for r in rows} == {1} and {int(r["scene_id"]) for r in rows} == {1}
