"""LINEMOD / Occlusion / BOP readers on generated data: points vs projected control points, masks,
the Occlusion reordering, PnP poses, and the errors for bad input."""
import json
import shutil

import numpy as np
import pytest

from singleshot6d.data.bop import bop_object_models, read_bop
from singleshot6d.data.sample import read_mask
from singleshot6d.data.linemod import LINEMOD_BOP_IDS, linemod_object, read_label_file, read_linemod, read_occlusion
from singleshot6d.data.synthesize import synthesize
from singleshot6d.data.linemod import scaled_camera
from singleshot6d.geometry import diameter, load_mesh, project

SIZE = (160, 120)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("readers") / "ds"
    manifest = synthesize(out, objects=["drill", "duck", "camera"], num_train=2, num_test=2, seed=11,
                          multi_object=3, num_occlusion=3, image_size=SIZE, progress=False)
    return out, manifest


def _gt_poses(out):
    """{(scene, im_id): [(obj_id, R, t)]} of the BOP test and train splits (the generator's truth)."""
    poses = {}
    for split in ("train", "test"):
        for scene in (out / "bop" / split).iterdir():
            for key, gts in json.loads((scene / "scene_gt.json").read_text()).items():
                poses[(split, int(scene.name), int(key))] = [
                    (g["obj_id"], np.array(g["cam_R_m2c"]).reshape(3, 3), np.array(g["cam_t_m2c"]) / 1000) for g in gts
                ]
    return poses


def test_linemod_points_agree_with_projected_control_points(dataset):
    out, manifest = dataset
    gt = _gt_poses(out)
    K = scaled_camera(SIZE)
    for o in manifest["objects"]:
        model = linemod_object(out / "linemod", o["name"], cls=o["cls"], obj_id=o["obj_id"])
        for split in ("train", "test"):
            records = read_linemod(out / "linemod", o["name"], split, model, K=K)
            assert len(records) == 2
            for rec in records:
                sample = rec.load()
                (obj_id, R, t), = gt[(split, o["obj_id"], rec.im_id)]
                ann, = sample.objects
                assert ann.cls == o["cls"] and obj_id == o["obj_id"]
                assert np.abs(ann.points - project(model.control_points, K, R, t)).max() < 1e-3
                # the pose recovered by PnP from the 9 labelled points
                assert np.abs(project(model.vertices, K, ann.R, ann.t) - project(model.vertices, K, R, t)).max() < 1e-2
                bop_mask = out / "bop" / split / f"{obj_id:06d}" / "mask_visib" / f"{rec.im_id:06d}_000000.png"
                np.testing.assert_array_equal(ann.mask, read_mask(bop_mask))
                assert sample.image.shape == (SIZE[1], SIZE[0], 3)


def test_occlusion_reader_reorders_points(dataset):
    out, manifest = dataset
    gt = _gt_poses(out)
    K = scaled_camera(SIZE)
    models = {o["cls"]: linemod_object(out / "linemod", o["name"], o["cls"], obj_id=o["obj_id"])
              for o in manifest["objects"]}
    records = read_occlusion(out / "linemod", models, folder=manifest["occlusion_folder"], K=K)
    assert len(records) == 3
    for rec in records:
        truth = gt[("test", 0, rec.im_id)]
        sample = rec.load()
        assert len(sample.objects) == 3
        for ann, (obj_id, R, t) in zip(sample.objects, truth):
            assert ann.obj_id == obj_id
            assert np.abs(ann.points - project(models[ann.cls].control_points, K, R, t)).max() < 1e-3
    assert {rec.scene_id for rec in records} == {LINEMOD_BOP_IDS.get(manifest["occlusion_folder"], 0)}
    # BOP scene of the frames: real Occlusion (benchvise/) is scene 2 of BOP's lmo; or as given
    lmo = out / "lmo_like"
    lmo.mkdir(exist_ok=True)
    (lmo / "benchvise").symlink_to((out / "linemod" / manifest["occlusion_folder"]).resolve(), target_is_directory=True)
    assert {r.scene_id for r in read_occlusion(lmo, models, folder="benchvise", K=K)} == {2}
    assert {r.scene_id for r in read_occlusion(out / "linemod", models, folder=manifest["occlusion_folder"], K=K,
                                               scene_id=7)} == {7}
    raw = read_occlusion(out / "linemod", models, folder=manifest["occlusion_folder"], K=K, order=tuple(range(9)))
    obj_id, R, t = gt[("test", 0, raw[0].im_id)][0]
    ann = raw[0].objects[0]
    assert np.abs(ann.points - project(models[ann.cls].control_points, K, R, t)).max() > 1.0  # stored order differs


def test_bop_reader(dataset):
    out, manifest = dataset
    gt = _gt_poses(out)
    models = bop_object_models(out / "bop")  # class map defaults to sorted obj_ids
    assert sorted(m.obj_id for m in models.values()) == [1, 2, 3]
    for o in manifest["objects"]:
        assert models[o["obj_id"] - 1].diameter == pytest.approx(o["diameter_m"])
    records = read_bop(out / "bop", "test", models)
    assert len(records) == 3 * 2 + 3
    multi = [r for r in records if r.scene_id == 0]
    assert len(multi) == 3 and all(len(r.objects) == 3 for r in multi)
    for rec in records:
        sample = rec.load()
        for ann, (obj_id, R, t) in zip(sample.objects, gt[("test", rec.scene_id, rec.im_id)]):
            m = models[ann.cls]
            assert m.obj_id == obj_id
            np.testing.assert_allclose(ann.R, R)
            assert np.abs(ann.points - project(m.control_points, sample.K, R, t)).max() < 1e-9
            assert ann.mask is not None and ann.mask.any()
    targets = [{"scene_id": 0, "im_id": multi[0].im_id, "obj_id": 1, "inst_count": 1}]
    (out / "bop" / "targets.json").write_text(json.dumps(targets))
    picked = read_bop(out / "bop", "test", models, targets="targets.json")
    assert [(r.scene_id, r.im_id) for r in picked] == [(0, multi[0].im_id)]
    only = read_bop(out / "bop", "test", {1: models[1]}, scenes=[0])  # one object kept, one scene
    assert len(only) == 3 and all(len(r.objects) == 1 and r.objects[0].obj_id == 2 for r in only)


def test_object_without_config_gets_its_mesh_diameter(dataset, tmp_path):
    out, _ = dataset
    root = tmp_path / "LINEMOD"
    shutil.copytree(out / "linemod" / "camera", root / "mywidget")
    (root / "mywidget" / "camera.ply").rename(root / "mywidget" / "mywidget.ply")
    model = linemod_object(root, "mywidget")
    assert model.diameter == pytest.approx(diameter(load_mesh(root / "mywidget" / "mywidget.ply").vertices))
    assert not model.symmetric and model.obj_id == 0
    # list files name "linemod/camera/...": a renamed dataset or object folder still resolves by name
    records = read_linemod(root, "mywidget", "train", model, K=scaled_camera(SIZE))
    assert len(records) == 2 and records[0].load().objects[0].mask is not None


def test_malformed_label_names_file_and_line(tmp_path):
    bad = tmp_path / "000001.txt"
    bad.write_text("0 " + " ".join(["0.5"] * 20) + "\n0 0.5 0.5\n")
    with pytest.raises(ValueError, match=r"000001\.txt, line 2: expected 21 numbers"):
        read_label_file(bad)
    bad.write_text("0 " + " ".join(["0.5"] * 19) + " abc\n")
    with pytest.raises(ValueError, match=r"line 1: not a number"):
        read_label_file(bad)


def test_missing_roots_explain_the_layout(tmp_path):
    with pytest.raises(FileNotFoundError, match="singleshot6d.data.synthesize") as err:
        read_linemod(tmp_path / "nowhere", "ape")
    assert "JPEGImages" in str(err.value)
    with pytest.raises(FileNotFoundError, match="scene_gt.json"):
        read_bop(tmp_path / "nowhere", "test")



def test_unknown_objects_list_what_the_dataset_has(dataset):
    out, _ = dataset
    with pytest.raises(FileNotFoundError) as err:
        linemod_object(out / "linemod", "nope")
    head = str(err.value).split("expected the singleshotpose")[0]
    assert "'nope'" in head and "camera, drill, duck" in head and "ape, benchvise" in head
    with pytest.raises(ValueError, match=r"obj_id 7 not in .*models_info\.json; the dataset's obj_ids: 1, 2, 3"):
        bop_object_models(out / "bop", {7: 0, 1: 1})


def test_missing_masks_are_an_error_unless_allowed(dataset, tmp_path, caplog):
    out, manifest = dataset
    root = tmp_path / "linemod"
    shutil.copytree(out / "linemod" / "duck", root / "duck")
    K = np.array(manifest["K"])
    assert all(o.mask_path for r in read_linemod(root, "duck", "train", K=K) for o in r.objects)
    (root / "duck" / "mask" / "0001.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"1 of 2 frames of .*train\.txt have no mask \(first: .*0001\.png\)"):
        read_linemod(root, "duck", "train", K=K)
    with caplog.at_level("WARNING", logger="singleshot6d.data.linemod"):
        records = read_linemod(root, "duck", "train", K=K, allow_missing_masks=True)
    assert [r.objects[0].mask_path is None for r in records] == [False, True]
    assert [r.getMessage() for r in caplog.records if "1 of 2 frames" in r.getMessage()]


def test_missing_bop_masks_are_an_error_unless_allowed(dataset, tmp_path, caplog):
    out, _ = dataset
    root = tmp_path / "bop"
    shutil.copytree(out / "bop", root)
    models = bop_object_models(root)
    scene = root / "test" / "000000"
    masks = sorted((scene / "mask_visib").iterdir())
    masks[1].unlink()
    with pytest.raises(FileNotFoundError, match=rf"1 of \d+ annotations of .*test have no mask file .*\(first: .*{masks[1].name}\)"):
        read_bop(root, "test", models)
    with caplog.at_level("WARNING", logger="singleshot6d.data.bop"):
        records = read_bop(root, "test", models, allow_missing_masks=True)
    without = [o for r in records for o in r.objects if o.mask_path is None]
    assert len(without) == 1
    assert [r.getMessage() for r in caplog.records if "1 of" in r.getMessage() and "without mask" in r.getMessage()]


def test_annotations_of_other_objects_are_counted_once_per_split(dataset, tmp_path, caplog):
    out, _ = dataset
    models = bop_object_models(out / "bop")
    with caplog.at_level("INFO", logger="singleshot6d.data.bop"):
        records = read_bop(out / "bop", "test", {1: models[1]})  # keeps obj_id 2 only
    lines = [r.getMessage() for r in caplog.records]
    left = sum(len(g) for g in _gts(out / "bop" / "test")) - sum(len(r.objects) for r in records)
    assert left > 0 and len(lines) == 1
    assert f": {left} annotations left out" in lines[0] and "of obj_id 1" in lines[0] and "of obj_id 3" in lines[0]
    caplog.clear()
    with caplog.at_level("INFO", logger="singleshot6d.data.bop"):
        read_bop(out / "bop", "test", models)
    assert not caplog.records  # nothing left out, nothing said
    bop = tmp_path / "bop"
    shutil.copytree(out / "bop", bop)
    path = bop / "test" / "000000" / "scene_gt.json"
    gts = json.loads(path.read_text())
    key = min(gts, key=int)
    del gts[key][1]["obj_id"]
    path.write_text(json.dumps(gts))
    with pytest.raises(ValueError, match=rf"scene_gt\.json, image {key}, gt 1: expected an integer obj_id"):
        read_bop(bop, "test", models)


def _gts(split_dir):
    return [g for scene in split_dir.iterdir() for g in json.loads((scene / "scene_gt.json").read_text()).values()]
