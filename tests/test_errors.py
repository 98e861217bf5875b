"""Where data enters, bad input gets a clear error naming the file, and nothing is skipped silently.

Covers the readers (singleshot6d.data.linemod / bop / sample), the PoseDataModule, the training
config (object choice, data root) and checkpoints. Tests marked ``xfail(strict=True)`` document a
known gap (the reason names file, function and what is missing); they fail loudly once the gap is
closed, so that the marker is removed.
"""
from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from hydra.errors import MissingConfigException

from singleshot6d.data.bop import bop_object_models, read_bop
from singleshot6d.data.batch import RecordDataset
from singleshot6d.data.datamodule import PoseDataModule
from singleshot6d.data.linemod import linemod_object, read_label_file, read_linemod
from singleshot6d.data.sample import read_mask
from singleshot6d.core.errors import RENAMED_KEYS, ConfigError, renamed_key
from singleshot6d.geometry import load_mesh

REPO = Path(__file__).resolve().parents[1]
SIZE = (160, 120)


# ------------------------------------------------------------------ missing root: the layout is listed
def test_missing_linemod_root_lists_the_layout(tmp_path):
    with pytest.raises(FileNotFoundError) as info:
        read_linemod(tmp_path / "nope", "duck")
    message = str(info.value)
    assert str(tmp_path / "nope") in message
    for part in ("JPEGImages", "labels", "mask", "train.txt", "21 numbers", "singleshot6d.data.synthesize"):
        assert part in message


def test_missing_bop_root_lists_the_layout(tmp_path):
    with pytest.raises(FileNotFoundError) as info:
        read_bop(tmp_path / "nope")
    message = str(info.value)
    for part in (str(tmp_path / "nope"), "models_info.json", "scene_gt.json", "scene_camera.json", "mask_visib"):
        assert part in message


@pytest.mark.parametrize("layout, part", [("linemod", "JPEGImages"), ("bop", "scene_gt.json")])
def test_datamodule_with_missing_root_lists_the_layout(tmp_path, layout, part):
    dm = PoseDataModule(root=str(tmp_path / "nope"), layout=layout, objects=["duck"])
    with pytest.raises(FileNotFoundError) as info:
        dm.setup("fit")
    assert str(tmp_path / "nope") in str(info.value) and part in str(info.value)


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        return compose("train", overrides=overrides, return_hydra_config=True)


def test_train_config_with_missing_data_root_explains_layout_and_synthetic_fallback(tmp_path):
    from singleshot6d.tasks.data_help import check_data

    cfg = _compose(["data=linemod", f"data.root={tmp_path / 'nope'}"])
    HydraConfig.instance().set_config(cfg)
    try:
        with pytest.raises(FileNotFoundError) as info:
            check_data(cfg)
    finally:
        HydraConfig.instance().cfg = None
    message = str(info.value)
    assert f"data folder not found: {tmp_path / 'nope'}" in message
    assert "JPEGImages" in message and "data=synthetic" in message


# ------------------------------------------------------------------ unknown object: the known ones are listed
def test_unknown_object_config_lists_the_available_ones():
    with pytest.raises(MissingConfigException) as info:
        _compose(["object=nope"])
    message = str(info.value)
    assert "object/nope" in message
    for name in ("builtin_duck", "custom", "cat", "driller"):
        assert name in message


def test_unknown_builtin_object_lists_the_builtins(tmp_path):
    dm = PoseDataModule(root=str(tmp_path / "syn"), layout="synthetic", objects=["nope"],
                        synthetic=dict(num_train=1, num_test=1, image_size=SIZE))
    with pytest.raises((FileNotFoundError, KeyError, ValueError)) as info:
        dm.prepare_data()
    message = str(info.value)
    assert "'nope'" in message
    for name in ("duck", "bracket", "drill", "camera"):
        assert name in message


@pytest.mark.parametrize("group, values, message", [
    ("augment", {"hu": 0.2}, "data.augment.hu is not a key of data.augment: did you mean data.augment.hue?"),
    ("loader", {"batchsize": 2}, "data.loader.batchsize is not a key of data.loader: did you mean "
                                 "data.loader.batch_size?"),
    ("synthetic", {"num_trains": 2}, "data.synthetic.num_trains is not a key of data.synthetic: did you mean "
                                     "data.synthetic.num_train?"),
    ("synthetic", {"xyz": 2}, "data.synthetic.xyz is not a key of data.synthetic: its keys: num_train, num_test"),
    ("augment", True, "data.augment must be a mapping of enabled, background_dir"),
])
def test_an_unknown_key_of_a_data_group_names_the_nearest(tmp_path, group, values, message):
    with pytest.raises(ConfigError) as info:
        PoseDataModule(root=str(tmp_path), **{group: values})
    assert str(info.value).startswith(message)


def test_renamed_keys_follow_the_table():
    assert renamed_key("data.image_size") == "data.input_size"
    assert renamed_key("data.synthetic_pose.margin") == "data.synthetic.pose.margin"
    assert renamed_key("data.augment", False) == "data.augment.enabled"
    assert renamed_key("data.augment", {"hue": 0.1}) is None  # the group itself
    assert renamed_key("data.augment.hue") is None and renamed_key("data.input_size") is None
    assert all(renamed_key(old) == new for old, new in RENAMED_KEYS.items())


def test_unknown_linemod_object_lists_the_known_ones(duck_dataset):
    root, _ = duck_dataset
    with pytest.raises(FileNotFoundError) as info:
        linemod_object(root / "linemod", "nope")
    assert "duck" in str(info.value).split("expected the singleshotpose")[0]


def test_unknown_bop_object_lists_the_known_ids(duck_dataset):
    root, _ = duck_dataset
    with pytest.raises((FileNotFoundError, KeyError, ValueError)) as info:
        bop_object_models(root / "bop", {7: 0})
    message = str(info.value).replace(str(root), "")
    assert re.search(r"\b7\b", message) and re.search(r"\b1\b", message)  # the unknown id and the known one


# ------------------------------------------------------------------ corrupt files are named
def test_corrupt_image_is_named_when_a_sample_is_loaded(duck_dataset_copy):
    root, K = duck_dataset_copy
    records = read_linemod(root / "linemod", "duck", "train", K=K)
    bad = Path(records[1].image_path)
    bad.write_bytes(b"\x00not an image")
    dataset = RecordDataset(records, default_size=96)
    dataset[0]  # the other frames still load
    with pytest.raises(ValueError, match="cannot decode image .*000001.jpg"):
        dataset[1]


def test_corrupt_mask_is_named(duck_dataset_copy):
    root, _ = duck_dataset_copy
    path = root / "linemod/duck/mask/0000.png"
    path.write_bytes(b"garbage")
    with pytest.raises(ValueError, match=f"cannot decode mask {path}"):
        read_mask(path)


def test_malformed_label_names_file_and_line(duck_dataset_copy):
    root, _ = duck_dataset_copy
    path = root / "linemod/duck/labels/000000.txt"
    path.write_text(path.read_text() + "0 1 2 3\n")
    with pytest.raises(ValueError, match=r"000000.txt, line 2: expected 21 numbers"):
        read_label_file(path)
    with pytest.raises(ValueError, match=r"000000.txt, line 2"):
        read_linemod(root / "linemod", "duck", "train")


def test_corrupt_mesh_is_named(duck_dataset_copy):
    root, _ = duck_dataset_copy
    path = root / "linemod/duck/duck.ply"
    path.write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(ValueError, match=f"cannot read mesh {path}"):
        load_mesh(path)


def test_invalid_bop_json_is_named(duck_dataset_copy):
    root, _ = duck_dataset_copy
    path = root / "bop/train/000001/scene_gt.json"
    path.write_text(path.read_text()[:-20])
    with pytest.raises(ValueError, match=f"{path}: invalid JSON"):
        read_bop(root / "bop", "train")


def test_malformed_bop_pose_names_image_and_field(duck_dataset_copy):
    root, _ = duck_dataset_copy
    path = root / "bop/train/000001/scene_gt.json"
    data = json.loads(path.read_text())
    data["2"][0]["cam_t_m2c"] = [1.0, "x", 3.0]
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"scene_gt.json, image 2, gt 0, cam_t_m2c"):
        read_bop(root / "bop", "train")


def test_image_listed_but_missing_names_list_file_and_line(duck_dataset_copy):
    root, _ = duck_dataset_copy
    (root / "linemod/duck/JPEGImages/000002.jpg").unlink()
    with pytest.raises(FileNotFoundError, match=r"train.txt, line 3: image .*000002.jpg"):
        read_linemod(root / "linemod", "duck", "train")


def test_truncated_checkpoint_is_named(tmp_path):
    from singleshot6d.model.runs import resolve_checkpoint

    path = tmp_path / "last.ckpt"
    torch.save({"state_dict": {"w": torch.zeros(1000)}}, path)
    path.write_bytes(path.read_bytes()[:500])
    with pytest.raises(Exception) as info:
        torch.load(resolve_checkpoint(str(path), tmp_path), weights_only=True)
    assert str(path) in str(info.value) and "truncated or corrupt" in str(info.value)


@pytest.mark.parametrize("damage", ["truncated", "flipped bytes", "not a zip"])
def test_damaged_checkpoint_is_named_by_resolve_and_by_ckpt_path_last(tmp_path, damage):
    from singleshot6d.model.runs import resolve_checkpoint

    path = tmp_path / "runs" / "a" / "checkpoints" / "last.ckpt"
    path.parent.mkdir(parents=True)
    torch.save({"state_dict": {"w": torch.arange(4000, dtype=torch.float32)}}, path)
    resolve_checkpoint(str(path), tmp_path)  # intact: accepted
    data = bytearray(path.read_bytes())
    if damage == "truncated":
        data = data[: len(data) - 100]  # cut inside the archive's directory
    elif damage == "flipped bytes":
        middle = len(data) // 2  # inside the tensor data: only the CRC check sees it
        data[middle : middle + 8] = bytes(255 - b for b in data[middle : middle + 8])
    else:
        data = b"\0" * len(data)
    path.write_bytes(bytes(data))
    for ckpt_path in (str(path), "last"):
        with pytest.raises(ValueError, match=r"truncated or corrupt|is corrupt") as info:
            resolve_checkpoint(ckpt_path, tmp_path)
        assert str(path) in str(info.value)


# ------------------------------------------------------------------ nothing skipped silently
def _messages(caplog) -> str:
    return "\n".join(r.getMessage() for r in caplog.records)


def test_validation_truncation_is_logged(duck_dataset, caplog):
    root, _ = duck_dataset
    dm = PoseDataModule(root=str(root), layout="synthetic", objects=["duck"],
                        synthetic=dict(num_train=3, num_test=2, image_size=SIZE), val_max_images=1)
    with caplog.at_level(logging.INFO):
        dm.setup("fit")
    assert len(dm.records["val"]) == 1
    assert "validation split 'test': 1 of 2 images kept (val_max_images=1, evenly spaced), 1 left out" in \
        _messages(caplog)


def test_bop_objects_left_out_are_counted(duck_dataset_copy, caplog):
    root, _ = duck_dataset_copy
    path = root / "bop/train/000001/scene_gt.json"
    data = json.loads(path.read_text())
    data["0"].append({**data["0"][0], "obj_id": 5})  # a second object that the model does not have
    path.write_text(json.dumps(data))
    models = bop_object_models(root / "bop", {1: 0})
    with caplog.at_level(logging.INFO):
        records = read_bop(root / "bop", "train", models)
    assert sum(len(r.objects) for r in records) == 3
    assert f"{root / 'bop' / 'train'}: 1 annotations left out (objects not among the models [1]): 1 of obj_id 5" \
        in _messages(caplog)


def test_linemod_missing_masks_are_reported(duck_dataset_copy, caplog):
    root, K = duck_dataset_copy
    (root / "linemod/duck/mask/0001.png").unlink()
    missing = root / "linemod/duck/mask/0001.png"
    what = f"1 of 3 frames of {root / 'linemod/duck/train.txt'} have no mask (first: {missing})"
    with pytest.raises(FileNotFoundError, match=re.escape(f"{what}; give allow_missing_masks=True")):
        read_linemod(root / "linemod", "duck", "train", K=K)
    with caplog.at_level(logging.INFO):
        records = read_linemod(root / "linemod", "duck", "train", K=K, allow_missing_masks=True)
    assert f"{what}: used without mask (no background replacement)" in _messages(caplog)
    masks = [r.objects[0].mask_path for r in records]
    assert masks.count(None) == 1 and all(Path(m).is_file() for m in masks if m is not None)
