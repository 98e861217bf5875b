"""The dataset checker flags test images that nearly duplicate a training image, in the LINEMOD and
BOP layouts and in training's data check."""
from __future__ import annotations

import json
import logging
import shutil

import numpy as np

from singleshot6d.data.check import check_dataset
from singleshot6d.data.check.checks import near_duplicate_twins
from singleshot6d.data.datamodule import PoseDataModule
from singleshot6d.geometry import random_rotation, rotation_matrix


def _duplicates(report):
    return [f for f in report.findings if f.code == "near-duplicate"]


def test_clean_synthetic_folders_are_not_flagged(duck_dataset):
    root, K = duck_dataset
    for report in (check_dataset(root / "linemod", layout="linemod", K=K), check_dataset(root / "bop")):
        assert report.ok and not _duplicates(report), report.format()
        assert "near-duplicates: 0 of 2 test image(s)" in report.format()


def test_a_test_image_copied_from_training_is_flagged_with_its_twin(duck_dataset_copy, caplog):
    root, K = duck_dataset_copy
    duck = root / "linemod" / "duck"
    shutil.copy(duck / "JPEGImages" / "000001.jpg", duck / "JPEGImages" / "000009.jpg")
    shutil.copy(duck / "labels" / "000001.txt", duck / "labels" / "000009.txt")
    shutil.copy(duck / "mask" / "0001.png", duck / "mask" / "0009.png")
    with open(duck / "test.txt", "a") as f:
        f.write("linemod/duck/JPEGImages/000009.jpg\n")
    report = check_dataset(root / "linemod", layout="linemod", K=K)
    assert report.ok  # a warning, not an error
    (finding,) = _duplicates(report)
    assert finding.severity == "warning" and finding.path.endswith("000009.jpg")
    assert "000001.jpg" in finding.message and "within 0.0°" in finding.message
    assert "near-duplicates: 1 of 3 test image(s)" in report.format()
    # training's data check: the same rule on the records it reads
    caplog.set_level(logging.INFO)
    dm = PoseDataModule(root=str(root / "linemod"), layout="linemod", objects=["duck"],
                        camera=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], input_size=64, train_sizes=[64])
    dm.setup()
    logged = "\n".join(r.getMessage() for r in caplog.records)
    assert "[near-duplicate]" in logged and "000009.jpg" in logged and "1 of 3 test image(s)" in logged


def test_bop_test_image_with_a_training_pose_is_flagged(duck_dataset_copy):
    root, _ = duck_dataset_copy
    train, test = root / "bop" / "train" / "000001", root / "bop" / "test" / "000001"
    gt = json.loads((train / "scene_gt.json").read_text())
    test_gt = json.loads((test / "scene_gt.json").read_text())
    pose = dict(gt["0"][0])
    pose["cam_t_m2c"] = (np.array(pose["cam_t_m2c"]) * 1.01).tolist()  # 1 % farther: still a twin
    test_gt["500000"] = [pose]
    (test / "scene_gt.json").write_text(json.dumps(test_gt))
    report = check_dataset(root / "bop")
    (finding,) = _duplicates(report)
    assert finding.path.endswith("500000.jpg") and "train/000001/rgb/000000.jpg" in finding.message


def test_twins_are_the_nearest_pose_within_both_limits():
    rng = np.random.default_rng(0)
    R_train = np.stack([random_rotation(rng) for _ in range(50)])
    t_train = rng.uniform([-0.1, -0.1, 0.5], [0.1, 0.1, 1.0], (50, 3))
    turn = rotation_matrix(np.array([0.0, 0.0, 1.0]), np.radians(3.0))
    R_test = np.stack([turn @ R_train[7], turn @ R_train[8], R_train[9], random_rotation(rng)])
    t_test = np.stack([t_train[7], t_train[8] * 1.2, t_train[9] + [0.01, 0, 0], t_train[10]])
    twins, angles, shifts = near_duplicate_twins(R_test, t_test, R_train, t_train, 5.0, 0.05, block=3)
    assert twins[0] == 7 and abs(angles[0] - 3.0) < 1e-6 and shifts[0] < 1e-9
    assert twins[1] == -1  # 20 % farther
    assert twins[2] == 9 and 0 < shifts[2] < 0.05
    assert twins[3] == -1


def test_an_occlusion_frame_posed_as_a_training_image_is_flagged(tmp_path):
    from singleshot6d.data.linemod import OCCLUSION_ORDER
    from singleshot6d.data.synthesize import synthesize

    out = tmp_path / "multi"
    manifest = synthesize(out, objects=("duck", "drill"), num_train=1, num_test=1, multi_object=2, num_occlusion=2,
                          image_size=(160, 120), progress=False)
    lroot = out / "linemod"
    assert not _duplicates(check_dataset(lroot))
    duck = next(o for o in manifest["objects"] if o["name"] == "duck")
    train_image = (lroot.parent / (lroot / "duck" / "train.txt").read_text().split()[0]).resolve()
    train = np.array((lroot / "duck" / "labels" / f"{train_image.stem}.txt").read_text().split(), dtype=float)
    label = lroot / manifest["occlusion_folder"] / "labels_occlusion" / "800000.txt"
    rows = [line.split() for line in label.read_text().splitlines()]
    stored = train[1:19].reshape(9, 2)[np.argsort(OCCLUSION_ORDER)]  # the training pose, in the Occlusion order
    rows = [[r[0], *[f"{v:.6f}" for v in stored.reshape(-1)], *r[19:]] if int(r[0]) == duck["cls"] else r for r in rows]
    label.write_text("\n".join(" ".join(r) for r in rows) + "\n")
    (finding,) = _duplicates(check_dataset(lroot))
    assert finding.path.endswith("800000.jpg") and train_image.name in finding.message and "'duck'" in finding.message
