"""Extra training views rendered from a dataset's own mesh (singleshot6d.data.mesh_views)."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import trimesh

from singleshot6d.data.bop import read_bop
from singleshot6d.data.check import check_dataset
from singleshot6d.data.linemod import read_linemod
from singleshot6d.data.mesh_views import MANIFEST, ensure_linemod_mesh_views, ensure_mesh_views, views_for_mix
from singleshot6d.data.pose_prior import estimate_pose_ranges
from singleshot6d.data.synthesize import synthesize
from singleshot6d.data.poses import PoseRanges
from singleshot6d.geometry import load_mesh

SIZE = (160, 120)


@pytest.fixture(scope="module")
def real_set(tmp_path_factory):
    """A small LINEMOD-layout set standing for a user's capture: 8 frames of the duck at 160×120 with a
    camera that is not LINEMOD's, poses from a narrow known range."""
    out = tmp_path_factory.mktemp("real")
    K = np.array([[200.0, 0, 82.0], [0, 210.0, 57.0], [0, 0, 1]])
    poses = PoseRanges(span_px=(150, 200), elevation_deg=(30, 50), inplane_deg=10)
    manifest = synthesize(out, ("duck",), num_train=8, num_test=1, image_size=SIZE, camera=K, pose_ranges=poses,
                          progress=False)
    return out / "linemod", np.array(manifest["K"])


def test_views_for_mix():
    assert views_for_mix(250, 0.5) == 250 and views_for_mix(250, 0.0) == 0 and views_for_mix(100, 0.2) == 25
    with pytest.raises(ValueError, match=r"\[0, 1\)"):
        views_for_mix(10, 1.0)


def test_views_have_the_real_camera_and_poses_like_the_labels(real_set, tmp_path):
    root, K = real_set
    views = ensure_linemod_mesh_views(root, "duck", tmp_path / "views", 6, K=K, progress=False)
    assert not views.baked  # the duck's mesh has colours
    np.testing.assert_allclose(views.K, K)
    assert views.image_size == SIZE and views.num_views == 6
    records = views.records()
    assert len(records) == 6 and all(r.size == SIZE for r in records)
    np.testing.assert_allclose(records[0].K, K)
    # the checker finds the rendered folder consistent (labels fit the mesh through this camera); its
    # test split is empty on purpose (views are for training)
    report = check_dataset(views.linemod_root, "linemod", K=K)
    assert [(f.code, f.path.endswith("test.txt")) for f in report.findings] == [("empty-split", True)], report.format()
    # the views' poses follow the labels' distribution, not the generator's defaults (65-120 px, 5-85°)
    real = estimate_pose_ranges(*_poses(read_linemod(root, "duck", "train", K=K)), K, SIZE, _diameter(root))
    assert views.pose_ranges == real
    spans = [r.objects[0].points[1:].max(0) - r.objects[0].points[1:].min(0) for r in records]
    assert np.median([s.max() for s in spans]) > 40  # ≈ 150-200 px of a 640 image → ≥ 40 px at 160 wide
    # the views' labels, read with the real model, keep its class index
    model_records = views.records(model=_model(root, cls=3))
    assert model_records[0].objects[0].cls == 3


def test_the_cache_is_reused_and_other_settings_are_an_error(real_set, tmp_path):
    root, K = real_set
    out = tmp_path / "views"
    first = ensure_linemod_mesh_views(root, "duck", out, 3, K=K, progress=False)
    stamp = (out / MANIFEST).stat().st_mtime_ns
    jpg = sorted((first.linemod_root / "duck" / "JPEGImages").glob("*.jpg"))[0]
    before = jpg.read_bytes()
    again = ensure_linemod_mesh_views(root, "duck", out, 3, K=K, progress=False)
    assert (out / MANIFEST).stat().st_mtime_ns == stamp and jpg.read_bytes() == before
    assert again.pose_ranges == first.pose_ranges
    with pytest.raises(ValueError, match=rf"{out}.*num_views: stored 3 vs requested 4"):
        ensure_linemod_mesh_views(root, "duck", out, 4, K=K, progress=False)
    assert jpg.read_bytes() == before  # nothing overwritten
    (out / MANIFEST).unlink()
    with pytest.raises(FileExistsError, match="no mesh_views.json"):
        ensure_linemod_mesh_views(root, "duck", out, 3, K=K, progress=False)


def test_a_mesh_without_colours_is_baked_from_the_photos(real_set, tmp_path):
    root, K = real_set
    copy = tmp_path / "linemod"
    shutil.copytree(root, copy)
    ply = copy / "duck" / "duck.ply"
    coloured = load_mesh(ply)
    trimesh.Trimesh(coloured.vertices, coloured.faces, process=False).export(ply)  # the colours dropped
    views = ensure_linemod_mesh_views(copy, "duck", tmp_path / "views", 2, K=K, progress=False)
    assert views.baked
    baked = load_mesh(views.folder / "mesh" / "duck.ply")
    np.testing.assert_allclose(baked.vertices, coloured.vertices, atol=1e-6)
    # shaded, blurred 160×120 photos: the colour is roughly the mesh's (yellow body, orange beak)
    err = np.abs(baked.colors.astype(float) - coloured.colors.astype(float)).mean(axis=1)
    assert np.median(err) < 45
    for channel in (0, 1):  # red and green tell the yellow body, the orange beak and wings, the black eyes apart
        assert np.corrcoef(baked.colors[:, channel].astype(float), coloured.colors[:, channel].astype(float))[0, 1] > 0.5
    yellow, orange = coloured.colors[:, 1] > 170, (coloured.colors[:, 1] > 90) & (coloured.colors[:, 1] < 150)
    assert baked.colors[yellow, 1].mean() > baked.colors[orange, 1].mean() + 25
    assert json.loads((views.folder / MANIFEST).read_text())["baked"] is True


def test_bop_records_and_a_millimetre_mesh(real_set, tmp_path):
    root, K = real_set
    bop = root.parent / "bop"
    records = read_bop(bop, "train")
    views = ensure_mesh_views(tmp_path / "views", "duck", bop / "models" / "obj_000001.ply", records, 2,
                              mesh_scale=0.001, obj_id=1, progress=False)
    np.testing.assert_allclose(views.K, K)
    assert len(views.records()) == 2
    with pytest.raises(ValueError, match="no training record"):
        ensure_mesh_views(tmp_path / "none", "duck", bop / "models" / "obj_000001.ply", records, 2,
                          mesh_scale=0.001, obj_id=7, progress=False)


def _poses(records):
    from singleshot6d.data.bake import record_poses

    poses = record_poses(records)
    return np.stack([p[0] for p in poses]), np.stack([p[1] for p in poses])


def _diameter(root):
    from singleshot6d.geometry import diameter

    return diameter(load_mesh(root / "duck" / "duck.ply").vertices)


def _model(root, cls):
    from singleshot6d.data.linemod import linemod_object

    return linemod_object(root, "duck", cls=cls, obj_id=5)
