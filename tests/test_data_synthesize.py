"""Synthetic generator: layouts, frame numbers, silhouettes vs the renderer, determinism, no-overwrite,
caching."""
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from singleshot6d.data.meshes import available_objects, builtin_mesh, get_mesh, is_builtin
from singleshot6d.data.render import RenderMesh, render
from singleshot6d.core.errors import ConfigError
from singleshot6d.data.frame_numbers import FRAME_NUMBER_END, OCCLUSION_FIRST_FRAME, TEST_FIRST_FRAME
from singleshot6d.data.synthesize import MANIFEST_FORMAT, ensure_synthetic, main, mask_name, synthesize
from singleshot6d.data.poses import PoseRanges, pose_ranges
from singleshot6d.geometry import diameter, project

SIZE = (160, 120)
SETTINGS = dict(objects=["duck", "bracket"], num_train=3, num_test=2, seed=3, multi_object=2,
                num_occlusion=2, image_size=SIZE)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("syn") / "ds"
    manifest = synthesize(out, progress=False, **SETTINGS)
    return out, manifest


def _gt(scene_dir, im_id):
    gts = json.loads((scene_dir / "scene_gt.json").read_text())[str(im_id)]
    K = np.array(json.loads((scene_dir / "scene_camera.json").read_text())[str(im_id)]["cam_K"]).reshape(3, 3)
    poses = [(np.array(g["cam_R_m2c"]).reshape(3, 3), np.array(g["cam_t_m2c"]) / 1000.0, g["obj_id"]) for g in gts]
    return K, poses


def test_builtin_objects_are_plausible():
    names = available_objects()
    assert {"duck", "bracket", "drill", "camera"} <= set(names)
    for name in names:
        mesh = builtin_mesh(name)
        assert 0.08 <= diameter(mesh.vertices) <= 0.2
        box_centre = (mesh.vertices.min(0) + mesh.vertices.max(0)) / 2
        np.testing.assert_allclose(box_centre, 0, atol=1e-12)
        assert mesh.colors is not None and mesh.colors.shape == mesh.vertices.shape
        assert RenderMesh.from_mesh(mesh).closed


def test_random_shapes_are_deterministic_varied_and_renderable():
    meshes = [builtin_mesh(f"shape_{n}") for n in range(8)]
    np.testing.assert_array_equal(builtin_mesh("shape_3").vertices, meshes[3].vertices)
    np.testing.assert_array_equal(get_mesh("shape_3").colors, meshes[3].colors)
    sizes = [diameter(m.vertices) for m in meshes]
    assert 0.03 <= min(sizes) and max(sizes) <= 0.45 and max(sizes) / min(sizes) > 1.5  # varied sizes
    assert len({len(m.vertices) for m in meshes}) > 3  # varied make-up
    for mesh in meshes:
        np.testing.assert_allclose((mesh.vertices.min(0) + mesh.vertices.max(0)) / 2, 0, atol=1e-12)
        assert mesh.colors is not None and len(np.unique(mesh.colors, axis=0)) > 3
    assert is_builtin("shape_12") and is_builtin("duck") and not is_builtin("shape_x") and not is_builtin("cat")
    with pytest.raises(KeyError, match="shape_<n>"):
        builtin_mesh("shape")


def test_silhouette_matches_projected_vertices():
    mesh = RenderMesh.from_mesh(builtin_mesh("drill"))
    K = np.array([[300.0, 0, 80], [0, 300, 60], [0, 0, 1]])
    R = cv2.Rodrigues(np.array([0.3, -1.1, 0.4]))[0]
    t = np.array([0.01, -0.005, 0.5])
    r = render([mesh], [(R, t)], K, SIZE)
    ys, xs = np.nonzero(r.full_masks[0])
    lo, hi = project(mesh.vertices, K, R, t).min(0), project(mesh.vertices, K, R, t).max(0)
    np.testing.assert_allclose([xs.min(), ys.min()], lo, atol=1.0)
    np.testing.assert_allclose([xs.max(), ys.max()], hi, atol=1.0)
    assert (r.rgb[r.object_index < 0] == 0).all() and (r.rgb[r.object_index == 0].sum(-1) > 0).all()


def test_both_layouts_written(dataset):
    out, manifest = dataset
    assert [o["name"] for o in manifest["objects"]] == ["duck", "bracket"]
    lm = out / "linemod"
    for o in manifest["objects"]:
        folder = lm / o["name"]
        train = (folder / "train.txt").read_text().split()
        test = (folder / "test.txt").read_text().split()
        assert [Path(line).stem for line in train] == ["000000", "000001", "000002"]
        assert [Path(line).stem for line in test] == ["500000", "500001"]
        assert all((out / line).is_file() for line in train + test)  # relative to linemod's parent
        for line in train + test:
            stem = line.split("/")[-1][:-4]
            assert (folder / "labels" / f"{stem}.txt").is_file()
            assert (folder / "mask" / f"{mask_name(stem)}.png").is_file()
        assert (folder / f"{o['name']}.ply").is_file()
    occ = (lm / "duck" / "test_occlusion.txt").read_text().split()
    assert [Path(line).stem for line in occ] == ["800000", "800001"]
    for line in occ:
        rows = (lm / "duck" / "labels_occlusion" / (line.split("/")[-1][:-4] + ".txt")).read_text().splitlines()
        assert len(rows) == 2 and all(len(r.split()) == 21 for r in rows)
    bop = out / "bop"
    info = json.loads((bop / "models" / "models_info.json").read_text())
    assert set(info) == {"1", "2"} and info["1"]["diameter"] > 50  # millimetres
    assert sorted(p.name for p in (bop / "test").iterdir()) == ["000000", "000001", "000002"]
    assert len(list((bop / "test" / "000000" / "mask_visib").iterdir())) == 4
    assert sorted(json.loads((bop / "test" / "000001" / "scene_gt.json").read_text())) == ["500000", "500001"]
    assert sorted(json.loads((bop / "test" / "000000" / "scene_gt.json").read_text())) == ["800000", "800001"]
    assert mask_name("000123") == "0123" and mask_name("500001") == "500001"
    assert (lm / "duck" / "mask" / "500001.png").is_file()


def test_masks_agree_with_rendered_silhouettes(dataset):
    out, manifest = dataset
    meshes = {o["obj_id"]: RenderMesh.from_mesh(builtin_mesh(o["name"])) for o in manifest["objects"]}
    for scene in ("000001", "000000"):
        scene_dir = out / "bop" / "test" / scene
        im_id = int(sorted((scene_dir / "rgb").iterdir())[0].stem)
        K, poses = _gt(scene_dir, im_id)
        r = render([meshes[o] for _, _, o in poses], [(R, t) for R, t, _ in poses], K, SIZE)
        for k in range(len(poses)):
            visib = cv2.imread(str(scene_dir / "mask_visib" / f"{im_id:06d}_{k:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
            full = cv2.imread(str(scene_dir / "mask" / f"{im_id:06d}_{k:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
            np.testing.assert_array_equal(visib, r.visible_mask(k))
            np.testing.assert_array_equal(full, r.full_masks[k])
            assert visib.any() and not (visib & ~full).any()


def test_deterministic_by_seed(dataset, tmp_path):
    out, _ = dataset
    again = tmp_path / "again"
    synthesize(again, progress=False, **SETTINGS)
    for rel in ("linemod/duck/labels/000001.txt", "linemod/duck/labels_occlusion/800001.txt",
                "bop/test/000000/scene_gt.json"):
        assert (out / rel).read_text() == (again / rel).read_text()
    for rel in ("linemod/bracket/JPEGImages/500001.jpg", "linemod/duck/mask/0002.png"):
        assert (out / rel).read_bytes() == (again / rel).read_bytes()
    other = tmp_path / "other"
    synthesize(other, progress=False, **{**SETTINGS, "seed": 4, "num_occlusion": 0, "multi_object": 0})
    assert (out / "linemod/duck/labels/000001.txt").read_text() != (other / "linemod/duck/labels/000001.txt").read_text()


def _split_files(root: Path, split: str) -> dict[str, bytes]:
    """{path under ``root``: bytes} of the LINEMOD lists ``<obj>/<split>.txt`` and of the image, label
    and mask files of the frames they list."""
    labels = "labels_occlusion" if split == "test_occlusion" else "labels"
    files = {}
    for listing in sorted((root / "linemod").glob(f"*/{split}.txt")):
        paths = [listing]
        for image in (root / line for line in listing.read_text().split()):
            folder = image.parent.parent
            paths += [image, folder / labels / f"{image.stem}.txt"]
            paths += [] if split == "test_occlusion" else [folder / "mask" / f"{mask_name(image.stem)}.png"]
        files.update({str(path.relative_to(root)): path.read_bytes() for path in paths})
    return files


def _tree(folder: Path) -> dict[str, bytes]:
    """{path under ``folder``: bytes} of every file below it."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_each_split_is_numbered_and_drawn_independently_of_the_others(tmp_path):
    """Another num_train keeps every test and multi-object file; another num_test keeps the training
    files; more training frames keep the first ones."""
    small = dict(objects=["duck", "camera"], seed=5, multi_object=2, num_occlusion=2, image_size=(64, 48),
                 progress=False)
    runs = {counts: tmp_path / f"train{counts[0]}_test{counts[1]}" for counts in ((2, 2), (3, 2), (2, 1))}
    for (num_train, num_test), root in runs.items():
        synthesize(root, num_train=num_train, num_test=num_test, **small)
    base, more_train, fewer_test = runs[2, 2], runs[3, 2], runs[2, 1]
    assert len(_split_files(base, "test")) == 2 * (1 + 2 * 3) and len(_split_files(base, "test_occlusion")) == 5
    for split in ("test", "test_occlusion"):
        assert _split_files(more_train, split) == _split_files(base, split)
    assert _tree(more_train / "bop" / "test") == _tree(base / "bop" / "test")
    assert _split_files(fewer_test, "train") == _split_files(base, "train")
    assert _tree(fewer_test / "bop" / "train") == _tree(base / "bop" / "train")
    first_frames = {k: v for k, v in _split_files(base, "train").items() if not k.endswith("train.txt")}
    assert len(first_frames) == 2 * 2 * 3 and first_frames.items() <= _split_files(more_train, "train").items()


def test_frame_counts_that_run_into_the_next_split_are_refused(tmp_path):
    out = tmp_path / "ds"
    small = dict(objects=["duck"], image_size=(64, 48), progress=False)
    with pytest.raises(ConfigError, match=f"num_train={TEST_FIRST_FRAME + 1} is too many.*000000–499999"):
        synthesize(out, num_train=TEST_FIRST_FRAME + 1, num_test=1, **small)
    with pytest.raises(ConfigError, match="num_test=300001 is too many.*500000–799999, at most 300000"):
        synthesize(out, num_train=1, num_test=OCCLUSION_FIRST_FRAME - TEST_FIRST_FRAME + 1, **small)
    with pytest.raises(ConfigError, match="num_occlusion=200001 is too many.*800000–999999"):
        synthesize(out, num_train=1, num_test=1, multi_object=1,
                   num_occlusion=FRAME_NUMBER_END - OCCLUSION_FIRST_FRAME + 1, **small)
    assert not out.exists()  # refused before anything is written


def test_refuses_to_overwrite(tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    small = dict(objects=["camera"], num_train=1, num_test=1, image_size=SIZE, progress=False)
    with pytest.raises(FileExistsError, match="overwrite"):
        synthesize(out, **small)
    with pytest.raises(FileExistsError):
        main(["--out", str(out), "--objects", "camera", "--num-train", "1", "--num-test", "1",
              "--width", "160", "--height", "120"])
    synthesize(out, overwrite=True, **small)
    assert (out / "keep.txt").read_text() == "mine"  # only our own outputs are replaced
    assert (out / "linemod" / "camera" / "train.txt").is_file()


def test_ensure_synthetic_caches_and_refuses_other_settings(tmp_path):
    root = tmp_path / "cache"
    small = dict(objects=["drill"], num_train=1, num_test=1, image_size=SIZE, progress=False)
    first = ensure_synthetic(root, **small)
    stamp = (root / "manifest.json").stat().st_mtime_ns
    assert ensure_synthetic(root, **small) == first
    assert (root / "manifest.json").stat().st_mtime_ns == stamp
    with pytest.raises(ValueError, match="num_train"):
        ensure_synthetic(root, **{**small, "num_train": 2})
    manifest = json.loads((root / "manifest.json").read_text())
    (root / "manifest.json").write_text(json.dumps({**manifest, "format": "singleshot6d-synthetic/1"}))
    with pytest.raises(ValueError, match="format: stored 'singleshot6d-synthetic/1' vs requested "
                                         f"'{MANIFEST_FORMAT}'.*delete"):
        ensure_synthetic(root, **small)  # a dataset of another format (frame numbering) is not reused


def test_pose_ranges_set_the_object_size_in_frame_and_are_part_of_the_cache_key(tmp_path):
    """The projected diameter of every frame lies in span_px (scaled from a 640-wide image); another
    range is another dataset; the config mapping is checked."""
    from singleshot6d.data.linemod import read_linemod

    narrow = pose_ranges({"span_px": [100, 110], "inplane_deg": 10})
    assert narrow == PoseRanges(span_px=(100.0, 110.0), inplane_deg=10.0) and pose_ranges(None) == PoseRanges()
    with pytest.raises(ValueError, match="unknown synthetic pose setting.*spn_px.*known"):
        pose_ranges({"spn_px": [1, 2]})
    root = tmp_path / "narrow"
    small = dict(objects=["duck"], num_train=6, num_test=1, image_size=SIZE, progress=False)
    manifest = ensure_synthetic(root, pose_ranges=narrow, **small)
    scale = SIZE[0] / 640
    d = manifest["objects"][0]["diameter_m"]
    for rec in read_linemod(root / "linemod", "duck", "train", K=np.array(manifest["K"])):
        t = rec.load(masks=False).objects[0].t  # by PnP of the labelled points
        span = rec.K[0, 0] * d / t[2]  # px, as sample_pose sets the depth
        assert 100 * scale - 1e-3 <= span <= 110 * scale + 1e-3
    with pytest.raises(ValueError, match="pose_ranges"):
        ensure_synthetic(root, **small)
    cli = tmp_path / "cli"  # the command line records the same settings
    main(["--out", str(cli), "--objects", "duck", "--num-train", "1", "--num-test", "1", "--width", "160",
          "--height", "120", "--span-px", "100", "110", "--elevation-deg", "10", "20", "--inplane-deg", "5",
          "--margin", "0.2"])
    stored = json.loads((cli / "manifest.json").read_text())["settings"]["pose_ranges"]
    assert stored == {"span_px": [100, 110], "elevation_deg": [10, 20], "inplane_deg": 5, "margin": 0.2}


def test_user_mesh_with_scale(tmp_path):
    import trimesh

    box = trimesh.creation.box(extents=(80.0, 50.0, 30.0))  # millimetres
    box.apply_translation((5.0, 0, 0))
    path = tmp_path / "widget.ply"
    box.export(path)
    m = synthesize(tmp_path / "ds", objects=[], meshes={"widget": str(path)}, mesh_scale=0.001,
                   num_train=1, num_test=1, image_size=SIZE, progress=False)
    assert m["objects"][0]["name"] == "widget"
    assert m["objects"][0]["diameter_m"] == pytest.approx(np.sqrt(0.08**2 + 0.05**2 + 0.03**2))
