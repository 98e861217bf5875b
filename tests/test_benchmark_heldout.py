"""The held-out benchmark set (singleshot6d.benchmarks.heldout, .heldout_material): its layout is what the
reader and the checker expect, it is deterministic, and its material is kept apart from training's."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from scipy.spatial import cKDTree

from singleshot6d.benchmarks import heldout
from singleshot6d.benchmarks.heldout import HeldoutSettings, degrade, ensure_heldout, make_heldout
from singleshot6d.benchmarks.heldout_material import (HELDOUT_OBJECTS, heldout_object, heldout_pictures,
                                                      sample_data_folder)
from singleshot6d.core.raster import is_closed_outward
from singleshot6d.data.check import check_dataset, parse_camera
from singleshot6d.data.check import main as check_main
from singleshot6d.data.linemod import LINEMOD_OBJECTS, linemod_object, read_linemod
from singleshot6d.data.meshes import available_objects, builtin_mesh, is_builtin
from singleshot6d.geometry import diameter, rotation_matrix
from singleshot6d.metrics import PoseEvaluator

SRC = Path(__file__).resolve().parents[1] / "src" / "singleshot6d"
KETTLE, JAR = "kettle", "spice_jar"
#: both objects at 160×120, 25–75 px there (smaller ones' silhouettes are a few pixels: the checker's mask IoU warns)
TINY = HeldoutSettings(num_train=4, num_test=2, image_size=(160, 120), span_px=(100.0, 300.0))


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("heldout") / "set"
    return out, make_heldout(out, TINY, progress=False)


def test_the_layout_reads_and_checks_clean(tiny_set, tmp_path):
    out, manifest = tiny_set
    assert sorted(p.name for p in out.iterdir()) == ["camera.json", "heldout.json", KETTLE, JAR]
    K = parse_camera(str(out / "camera.json"))  # the checker's --camera reads the set's camera file
    np.testing.assert_allclose(K, manifest["K"])
    for name in (KETTLE, JAR):
        assert {p.name for p in (out / name).iterdir()} == {"JPEGImages", "labels", "mask", f"{name}.ply", "train.txt", "test.txt"}
        train, test = read_linemod(out, name, "train", K=K), read_linemod(out, name, "test", K=K)
        assert len(train) == 4 and len(test) == 2 and train[0].size == (160, 120)
        assert {Path(r.image_path).name for r in train}.isdisjoint(Path(r.image_path).name for r in test)
        sample = test[0].load()
        assert sample.objects[0].mask.any() and sample.objects[0].R is not None
    report = check_dataset(out, "linemod", K=K)
    assert report.ok and not report.warnings, report.format()
    assert check_main([str(out), "--camera", str(out / "camera.json"), "--out", str(tmp_path / "check"),
                       "--samples", "0"]) == 0
    assert manifest["objects"] == [
        {"name": KETTLE, "obj_id": 1, "diameter_m": pytest.approx(0.2, abs=1e-6), "symmetric": False},
        {"name": JAR, "obj_id": 2, "diameter_m": pytest.approx(0.09, abs=1e-6), "symmetric": True}]
    assert manifest["settings"]["span_px"] == {KETTLE: [100.0, 300.0], JAR: [100.0, 300.0]}


def test_the_objects_span_small_to_large(tmp_path):
    out = tmp_path / "set"
    make_heldout(out, HeldoutSettings(objects=(KETTLE,), num_train=24, num_test=0, image_size=(160, 120)), progress=False)
    records = read_linemod(out, KETTLE, "train", K=parse_camera(str(out / "camera.json")))
    spans = np.array([np.ptp(r.objects[0].points[1:], axis=0).max() for r in records]) * 640 / 160
    assert spans.min() < 70 and spans.max() > 150  # the box of a 30–300 px object, in px of a 640 image
    assert all(r.objects[0].points[0].min() > 0 for r in records)  # the origin inside the image


def test_the_spice_jar_spans_50_to_120_px(tmp_path):
    """Its labels (the pose by PnP from the 9 points) put the 9 cm jar 50–120 px across in a 640-wide
    image, small ones and large ones, the camera's axis 15–65° above the table."""
    out = tmp_path / "set"
    manifest = make_heldout(out, HeldoutSettings(objects=(JAR,), num_train=16, num_test=0, image_size=(160, 120)),
                            progress=False)
    assert manifest["settings"]["span_px"] == {JAR: [50.0, 120.0]}
    K = parse_camera(str(out / "camera.json"))
    poses = [r.load(masks=False).objects[0] for r in read_linemod(out, JAR, "train", K=K)]
    spans = np.array([K[0, 0] * 0.09 / o.t[2] for o in poses]) * 640 / 160  # projected diameter, px of 640
    assert spans.min() >= 50 * 0.99 and spans.max() <= 120 * 1.01
    assert spans.min() < 65 and spans.max() > 95
    elevation = np.degrees(np.arcsin([-o.R[2, 2] for o in poses]))  # of the optical axis above the table
    assert elevation.min() > 15 - 0.5 and elevation.max() < 65 + 0.5


def test_the_set_is_deterministic_and_refuses_a_non_empty_folder(tiny_set, tmp_path):
    """An object's frames depend on the seed alone: the kettle's are the same with or without the jar
    (and fewer frames), the jar's its own."""
    out, _ = tiny_set
    again = tmp_path / "again"
    make_heldout(again, HeldoutSettings(objects=(KETTLE,), num_train=2, num_test=0, image_size=(160, 120),
                                        span_px=TINY.span_px), progress=False)
    for name in ("000000.jpg", "000001.jpg"):
        assert (again / KETTLE / "JPEGImages" / name).read_bytes() == (out / KETTLE / "JPEGImages" / name).read_bytes()
        assert (out / JAR / "JPEGImages" / name).read_bytes() != (out / KETTLE / "JPEGImages" / name).read_bytes()
    assert (again / KETTLE / "labels" / "000001.txt").read_text() == (out / KETTLE / "labels" / "000001.txt").read_text()
    assert (again / KETTLE / f"{KETTLE}.ply").read_bytes() == (out / KETTLE / f"{KETTLE}.ply").read_bytes()
    with pytest.raises(FileExistsError, match="not empty"):
        make_heldout(again, TINY, progress=False)
    (again / "mine.txt").write_text("kept")
    make_heldout(again, HeldoutSettings(objects=(JAR,), num_train=1, num_test=1, image_size=(160, 120),
                                        span_px=TINY.span_px, seed=3), overwrite=True, progress=False)
    assert (again / "mine.txt").read_text() == "kept" and not (again / KETTLE).exists()  # the generator's files replaced
    assert len(list((again / JAR / "JPEGImages").iterdir())) == 2
    assert (again / JAR / "JPEGImages" / "000000.jpg").read_bytes() != \
        (out / JAR / "JPEGImages" / "000000.jpg").read_bytes()  # another seed


def test_ensure_heldout_reuses_and_refuses_other_settings(tiny_set, tmp_path):
    out, manifest = tiny_set
    assert ensure_heldout(out, TINY, progress=False) == manifest
    with pytest.raises(ValueError, match="num_train: stored 4 vs requested 5"):
        ensure_heldout(out, HeldoutSettings(num_train=5, num_test=2, image_size=(160, 120), span_px=TINY.span_px),
                       progress=False)
    with pytest.raises(ValueError, match="objects: stored"):
        ensure_heldout(out, HeldoutSettings(objects=(KETTLE,), num_train=4, num_test=2, image_size=(160, 120),
                                            span_px=TINY.span_px), progress=False)
    with pytest.raises(KeyError, match="unknown held-out object 'teapot'; known: kettle, spice_jar"):
        HeldoutSettings(objects=("teapot",))
    with pytest.raises(ValueError, match="at least one object"):
        HeldoutSettings(objects=())
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x").write_text("")
    with pytest.raises(FileExistsError, match="no heldout.json"):
        ensure_heldout(tmp_path / "other", TINY, progress=False)


def test_degrade_blurs_a_third_and_adds_noise():
    rng = np.random.default_rng(0)
    image = np.zeros((120, 160, 3), np.uint8)
    image[:, ::2] = 200  # the finest stripes: blur flattens them
    quiet = HeldoutSettings(noise_sigma=(0.0, 0.0))

    def contrast(im):
        return float(np.abs(np.diff(im[..., 1].astype(float), axis=1)).mean())

    sharp = contrast(image)
    blurred = [contrast(degrade(rng, image, quiet)) < 0.5 * sharp for _ in range(90)]
    assert 18 <= sum(blurred) <= 42  # about a third
    flat = np.full((60, 80, 3), 128, np.uint8)
    noisy = degrade(np.random.default_rng(1), flat, HeldoutSettings(blur_fraction=0.0, noise_sigma=(5.0, 5.0)))
    assert 4 < float(noisy.astype(float).std()) < 40


def test_the_material_is_kept_apart_from_training():
    from singleshot6d.data.backgrounds import package_photos

    folder = sample_data_folder()
    assert folder is not None and len(heldout_pictures()) == 3  # matplotlib's photo and two terrain maps
    training_photos = {p.resolve() for p in package_photos(min_side=1)}
    assert not any(p.resolve().parent == folder.resolve() for p in training_photos)
    # no training, data or config code refers to the held-out material
    users = [p for p in SRC.rglob("*") if p.is_file() and p.suffix in (".py", ".yaml")
             and "benchmarks" not in p.parts and ("heldout" in p.read_text() or "sample_data" in p.read_text())]
    assert users == []
    objects = list(HELDOUT_OBJECTS.values())
    for key in ("stream", "obj_id"):  # each object its own frames and its own BOP id
        assert len({getattr(o, key) for o in objects}) == len(objects)


@pytest.mark.parametrize("name", list(HELDOUT_OBJECTS))
def test_the_objects_are_no_training_objects(name):
    obj = heldout_object(name)
    assert obj.name == name and not is_builtin(name) and name not in LINEMOD_OBJECTS
    mesh = obj.mesh()
    assert diameter(mesh.vertices) == pytest.approx(obj.diameter_m) and mesh.colors is not None
    assert mesh.path == f"heldout:{name}"
    builtins = [*available_objects(), *(f"shape_{n}" for n in range(8))]
    assert all(len(builtin_mesh(n).vertices) != len(mesh.vertices) for n in builtins)
    assert is_closed_outward(mesh.vertices, mesh.faces)  # rendered with its back faces culled


def turned(vertices: np.ndarray, degrees: float, axis=(0.0, 0.0, 1.0)) -> np.ndarray:
    return vertices @ rotation_matrix(np.array(axis), np.deg2rad(degrees)).T


def maps_onto_itself(mesh, vertices: np.ndarray, tol_m: float = 1e-9) -> bool:
    """``vertices`` (the mesh's, moved) are its own vertices, coloured alike, with the same faces."""
    distance, index = cKDTree(mesh.vertices).query(vertices)
    if distance.max() > tol_m:
        return False
    faces = {tuple(sorted(f)) for f in mesh.faces.tolist()}
    return (mesh.colors[index] == mesh.colors).all() and {tuple(sorted(f)) for f in index[mesh.faces].tolist()} == faces


@pytest.mark.parametrize("name", list(HELDOUT_OBJECTS))
def test_the_symmetric_objects_look_alike_after_a_quarter_turn(name):
    """The spice jar (symmetric: ADD-S) looks the same after every quarter turn about its axis, not after
    an eighth nor upside down; the kettle (ADD) after none."""
    obj = heldout_object(name)
    mesh = obj.mesh()
    assert maps_onto_itself(mesh, turned(mesh.vertices, 0.0))
    assert all(maps_onto_itself(mesh, turned(mesh.vertices, a)) == obj.symmetric for a in (90, 180, 270))
    assert not maps_onto_itself(mesh, turned(mesh.vertices, 45))
    assert not maps_onto_itself(mesh, turned(mesh.vertices, 180, axis=(1.0, 0.0, 0.0)))


def test_the_spice_jar_is_small_and_scored_with_adds(tiny_set):
    """About 9 cm across; read back from the set's PLY, a pose a quarter turn off is correct by ADD-S,
    wrong by ADD."""
    out, _ = tiny_set
    jar = heldout_object(JAR)
    assert jar.symmetric and 0.08 <= jar.diameter_m <= 0.10
    extent = np.ptp(jar.mesh().vertices, axis=0)
    assert extent[0] == pytest.approx(extent[1]) and extent[2] > extent[0]  # a square jar, taller than wide
    sample = read_linemod(out, JAR, "test", K=parse_camera(str(out / "camera.json")))[0].load(masks=False)
    gt = sample.objects[0]
    quarter = gt.R @ rotation_matrix(np.array([0.0, 0.0, 1.0]), np.pi / 2)
    scores = {}
    for symmetric in (True, False):
        model = linemod_object(out, JAR, symmetric=symmetric)
        evaluator = PoseEvaluator({0: model}, compute_iou=False)
        evaluator.add(0, sample.K, gt.R, gt.t, quarter, gt.t)
        summary = evaluator.object_summary(0)
        scores[summary["add_metric"]] = summary["add10"]
    assert scores == {"ADD-S": 100.0, "ADD": 0.0}


def test_the_command_line(tmp_path, capsys):
    out = tmp_path / "cli"
    heldout.main([str(out), "--num-train", "1", "--num-test", "1", "--width", "160", "--height", "120"])
    printed = capsys.readouterr().out
    assert "kettle (20.0 cm, 30–300 px), spice_jar (9.0 cm, symmetric, 50–120 px)" in printed
    settings = json.loads((out / "heldout.json").read_text())["settings"]
    assert settings["image_size"] == [160, 120] and settings["objects"] == [KETTLE, JAR]
    with pytest.raises(SystemExit):
        heldout.main([str(out), "--num-train", "1", "--num-test", "1"])
    assert "not empty" in capsys.readouterr().err
    jar = tmp_path / "jar"
    heldout.main([str(jar), "--objects", JAR, "--num-train", "1", "--num-test", "0", "--width", "160", "--height", "120",
                  "--span-px", "60", "90"])
    assert "spice_jar (9.0 cm, symmetric, 60–90 px)" in capsys.readouterr().out
    assert sorted(p.name for p in jar.iterdir()) == ["camera.json", "heldout.json", JAR]
    with pytest.raises(SystemExit):
        heldout.main([str(tmp_path / "other"), "--objects", "teapot"])
    assert "invalid choice: 'teapot'" in capsys.readouterr().err
