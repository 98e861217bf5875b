"""The held-out benchmark set (singleshot6d.benchmarks.heldout, .heldout_material): its layout is what the
reader and the checker expect, it is deterministic, and its material is kept apart from training's."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from singleshot6d.benchmarks import heldout
from singleshot6d.benchmarks.heldout import HeldoutSettings, degrade, ensure_heldout, make_heldout
from singleshot6d.benchmarks.heldout_material import (HELDOUT_OBJECT, heldout_mesh, heldout_pictures,
                                                      sample_data_folder)
from singleshot6d.data.check import check_dataset, parse_camera
from singleshot6d.data.check import main as check_main
from singleshot6d.data.linemod import LINEMOD_OBJECTS, read_linemod
from singleshot6d.data.meshes import available_objects, builtin_mesh
from singleshot6d.geometry import diameter

SRC = Path(__file__).resolve().parents[1] / "src" / "singleshot6d"
#: 160×120, objects 25–75 px there (smaller ones' silhouettes are a few pixels: the checker's mask IoU warns)
TINY = HeldoutSettings(num_train=4, num_test=2, image_size=(160, 120), span_px=(100.0, 300.0))


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("heldout") / "set"
    return out, make_heldout(out, TINY, progress=False)


def test_the_layout_reads_and_checks_clean(tiny_set, tmp_path):
    out, manifest = tiny_set
    folder = out / HELDOUT_OBJECT
    assert sorted(p.name for p in out.iterdir()) == ["camera.json", "heldout.json", HELDOUT_OBJECT]
    assert {p.name for p in folder.iterdir()} == {"JPEGImages", "labels", "mask", f"{HELDOUT_OBJECT}.ply", "train.txt", "test.txt"}
    K = parse_camera(str(out / "camera.json"))  # the checker's --camera reads the set's camera file
    np.testing.assert_allclose(K, manifest["K"])
    train, test = read_linemod(out, HELDOUT_OBJECT, "train", K=K), read_linemod(out, HELDOUT_OBJECT, "test", K=K)
    assert len(train) == 4 and len(test) == 2 and train[0].size == (160, 120)
    assert {Path(r.image_path).name for r in train}.isdisjoint(Path(r.image_path).name for r in test)
    sample = test[0].load()
    assert sample.objects[0].mask.any() and sample.objects[0].R is not None
    report = check_dataset(out, "linemod", K=K)
    assert report.ok and not report.warnings, report.format()
    assert check_main([str(out), "--camera", str(out / "camera.json"), "--out", str(tmp_path / "check"),
                       "--samples", "0"]) == 0
    assert manifest["diameter_m"] == pytest.approx(0.2, abs=1e-6)


def test_the_objects_span_small_to_large(tmp_path):
    out = tmp_path / "set"
    make_heldout(out, HeldoutSettings(num_train=24, num_test=0, image_size=(160, 120)), progress=False)
    records = read_linemod(out, HELDOUT_OBJECT, "train", K=parse_camera(str(out / "camera.json")))
    spans = np.array([np.ptp(r.objects[0].points[1:], axis=0).max() for r in records]) * 640 / 160
    assert spans.min() < 70 and spans.max() > 150  # the box of a 30–300 px object, in px of a 640 image
    assert all(r.objects[0].points[0].min() > 0 for r in records)  # the origin inside the image


def test_the_set_is_deterministic_and_refuses_a_non_empty_folder(tiny_set, tmp_path):
    out, _ = tiny_set
    again = tmp_path / "again"
    make_heldout(again, HeldoutSettings(num_train=2, num_test=0, image_size=(160, 120), span_px=TINY.span_px),
                 progress=False)
    for name in ("000000.jpg", "000001.jpg"):
        assert (again / HELDOUT_OBJECT / "JPEGImages" / name).read_bytes() == \
            (out / HELDOUT_OBJECT / "JPEGImages" / name).read_bytes()
    assert (again / HELDOUT_OBJECT / "labels" / "000001.txt").read_text() == \
        (out / HELDOUT_OBJECT / "labels" / "000001.txt").read_text()
    with pytest.raises(FileExistsError, match="not empty"):
        make_heldout(again, TINY, progress=False)
    (again / "mine.txt").write_text("kept")
    make_heldout(again, HeldoutSettings(num_train=1, num_test=1, image_size=(160, 120), span_px=TINY.span_px, seed=3),
                 overwrite=True, progress=False)
    assert (again / "mine.txt").read_text() == "kept"
    assert len(list((again / HELDOUT_OBJECT / "JPEGImages").iterdir())) == 2
    assert (again / HELDOUT_OBJECT / "JPEGImages" / "000000.jpg").read_bytes() != \
        (out / HELDOUT_OBJECT / "JPEGImages" / "000000.jpg").read_bytes()  # another seed


def test_ensure_heldout_reuses_and_refuses_other_settings(tiny_set, tmp_path):
    out, manifest = tiny_set
    assert ensure_heldout(out, TINY, progress=False) == manifest
    with pytest.raises(ValueError, match="num_train: stored 4 vs requested 5"):
        ensure_heldout(out, HeldoutSettings(num_train=5, num_test=2, image_size=(160, 120), span_px=TINY.span_px),
                       progress=False)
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

    assert HELDOUT_OBJECT not in available_objects() and HELDOUT_OBJECT not in LINEMOD_OBJECTS
    mesh = heldout_mesh()
    assert diameter(mesh.vertices) == pytest.approx(0.2) and mesh.colors is not None
    assert all(len(builtin_mesh(n).vertices) != len(mesh.vertices) for n in available_objects())
    folder = sample_data_folder()
    assert folder is not None and len(heldout_pictures()) == 3  # matplotlib's photo and two terrain maps
    training_photos = {p.resolve() for p in package_photos(min_side=1)}
    assert not any(p.resolve().parent == folder.resolve() for p in training_photos)
    # no training, data or config code refers to the held-out material
    users = [p for p in SRC.rglob("*") if p.is_file() and p.suffix in (".py", ".yaml")
             and "benchmarks" not in p.parts and ("heldout" in p.read_text() or "sample_data" in p.read_text())]
    assert users == []


def test_the_command_line(tmp_path, capsys):
    out = tmp_path / "cli"
    heldout.main([str(out), "--num-train", "1", "--num-test", "1", "--width", "160", "--height", "120"])
    assert "kettle" in capsys.readouterr().out
    assert json.loads((out / "heldout.json").read_text())["settings"]["image_size"] == [160, 120]
    with pytest.raises(SystemExit):
        heldout.main([str(out), "--num-train", "1", "--num-test", "1"])
    assert "not empty" in capsys.readouterr().err
