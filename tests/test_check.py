"""The dataset checker on a tiny synthetic dataset and on one corrupted copy per kind of problem."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from singleshot6d.data.check import (
    CORNER_ORDERS,
    CheckReport,
    check_dataset,
    fitting_corner_orders,
    main,
    repair_index,
)
from singleshot6d.data.linemod import OCCLUSION_ORDER
from singleshot6d.data.synthesize import synthesize
from singleshot6d.geometry import LINEMOD_K, control_points, load_mesh, project, random_rotation

SIZE = (160, 120)


def _codes(report: CheckReport, severity: str = "error") -> set[str]:
    return {f.code for f in report.findings if f.severity == severity}


def _one(report: CheckReport, code: str):
    found = [f for f in report.findings if f.code == code]
    assert found, f"no [{code}] in:\n{report.format()}"
    return found[0]


def _lm(root: Path, K, **kwargs) -> CheckReport:
    return check_dataset(root / "linemod", layout="linemod", K=K, **kwargs)


def _rewrite_label(path: Path, transform) -> None:
    values = np.array(path.read_text().split(), dtype=float)
    points = transform(values[1:19].reshape(9, 2))
    path.write_text(f"{int(values[0])} " + " ".join(f"{v:.6f}" for v in [*points.reshape(-1), *values[19:]]) + "\n")


# ------------------------------------------------------------------------------------- clean data
def test_clean_dataset_passes_both_layouts(duck_dataset, tmp_path, capsys):
    root, K = duck_dataset
    report = _lm(root, K, out=tmp_path / "lm", samples=3)
    assert report.ok, report.format()
    assert (report.frames, report.annotations, report.objects) == (5, 5, ["duck"])
    assert len(report.overlays) == 3 and all(Path(p).is_file() for p in report.overlays)
    assert (tmp_path / "lm" / "report.txt").is_file()
    again = _lm(root, K, out=tmp_path / "lm", samples=1)  # a second check replaces the first's overlays
    assert len(list((tmp_path / "lm" / "overlays").glob("*.png"))) == 1
    assert "replaced the previous report and its 3 overlay(s)" in again.format()
    default_camera = check_dataset(root / "linemod")  # K from the synthetic dataset's manifest.json
    assert default_camera.ok and default_camera.camera == str(root / "manifest.json")
    bop = check_dataset(root / "bop", layout="auto")
    assert bop.layout == "bop" and bop.ok, bop.format()
    assert bop.annotations == 5
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    status = main([str(root / "linemod"), "--out", str(tmp_path / "cli"), "--samples", "1",
                   "--camera", f"{fx},{fy},{cx},{cy}"])
    assert status == 0
    assert "result: OK" in capsys.readouterr().out


# --------------------------------------------------------------------------------- missing / broken
def test_missing_image_names_list_file_and_line(duck_dataset_copy):
    root, K = duck_dataset_copy
    (root / "linemod/duck/JPEGImages/000001.jpg").unlink()
    f = _one(_lm(root, K), "missing-image")
    assert f.path.endswith("train.txt") and f.line == 2 and "000001.jpg" in f.message


def test_unreadable_image_is_named(duck_dataset_copy):
    root, K = duck_dataset_copy
    path = root / "linemod/duck/JPEGImages/000002.jpg"
    path.write_bytes(b"this is not a JPEG")
    f = _one(_lm(root, K), "unreadable-image")
    assert f.path == str(path) and "decode" in f.message


def test_truncated_image_is_named(duck_dataset_copy):
    root, K = duck_dataset_copy
    path = root / "linemod/duck/JPEGImages/000002.jpg"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    f = _one(_lm(root, K), "unreadable-image")
    assert f.path == str(path) and "truncated" in f.message


def test_missing_mask(duck_dataset_copy):
    root, K = duck_dataset_copy
    path = root / "linemod/duck/mask/500000.png"  # the first test frame's mask
    path.unlink()
    f = _one(_lm(root, K), "missing-mask")
    assert f.path == str(path)


def test_missing_label(duck_dataset_copy):
    root, K = duck_dataset_copy
    path = root / "linemod/duck/labels/000000.txt"
    path.unlink()
    assert _one(_lm(root, K), "missing-label").path == str(path)


@pytest.mark.parametrize(
    "line, expected",
    [
        ("0 0.5 0.5", "expected 21 numbers"),
        ("0 " + " ".join(["0.5"] * 19) + " abc", "not a number"),
        ("0 " + " ".join(["0.5"] * 19) + " nan", "non-finite"),
        ("1.5 " + " ".join(["0.5"] * 20), "not a non-negative integer"),
    ],
    ids=["wrong-count", "non-numeric", "non-finite", "class-not-int"],
)
def test_malformed_label_line_names_file_and_line(duck_dataset_copy, line, expected):
    root, K = duck_dataset_copy
    path = root / "linemod/duck/labels/000001.txt"
    path.write_text(path.read_text() + line + "\n")  # line 2: the first line is fine
    f = _one(_lm(root, K), "malformed-label")
    assert f.path == str(path) and f.line == 2 and expected in f.message


def test_pixel_coordinates_instead_of_normalised(duck_dataset_copy):
    root, K = duck_dataset_copy
    path = root / "linemod/duck/labels/000001.txt"
    _rewrite_label(path, lambda p: p * np.array(SIZE))
    f = _one(_lm(root, K), "malformed-label")
    assert f.path == str(path) and f.line == 1 and "look like pixels" in f.message


# ---------------------------------------------------------------------------- geometry and units
def test_wrong_corner_order_is_named_with_its_repair(duck_dataset_copy):
    root, K = duck_dataset_copy
    path = root / "linemod/duck/labels/000002.txt"
    x_fastest = [0] + [1 + ((c & 1) << 2 | (c & 2) | (c >> 2)) for c in range(8)]  # x and z bits swapped
    _rewrite_label(path, lambda p: p[x_fastest])
    report = _lm(root, K)
    f = _one(report, "corner-order")
    assert f.path == str(path) and f.line == 1
    assert f"fixed = stored[{x_fastest}]" in f.message  # the swap is its own inverse
    assert _codes(report) == {"corner-order"}


def test_corner_order_search_recovers_the_occlusion_order():
    rng = np.random.default_rng(3)
    vertices = rng.uniform([-0.05, -0.03, -0.02], [0.05, 0.03, 0.02], size=(200, 3)) + [0.015, 0.01, 0.0]
    cp = control_points(vertices)
    R, t = random_rotation(rng), np.array([0.02, -0.01, 0.6])
    fixed = project(cp, LINEMOD_K, R, t)
    stored = np.empty_like(fixed)
    stored[list(OCCLUSION_ORDER)] = fixed  # how the Occlusion label files store their points
    fits = fitting_corner_orders(cp, stored, LINEMOD_K, fit_px=0.5)
    assert len(fits) == 1  # the box centre is off the origin: no half-turn ambiguity
    index, residual = fits[0]
    assert residual < 1e-3
    assert repair_index(index) == list(OCCLUSION_ORDER)
    assert np.allclose(stored[repair_index(index)], fixed)
    assert len({tuple(o) for o in CORNER_ORDERS}) == 96 and list(CORNER_ORDERS[0]) == list(range(9))


def test_points_that_fit_no_order(duck_dataset_copy):
    root, K = duck_dataset_copy
    path = root / "linemod/duck/labels/000002.txt"
    rng = np.random.default_rng(0)
    _rewrite_label(path, lambda p: p + rng.normal(0, 0.06, p.shape))
    f = _one(_lm(root, K), "points-mismatch")
    assert f.path == str(path) and "reprojection error" in f.message


def test_mesh_in_millimetres_where_metres_are_expected(duck_dataset_copy):
    root, K = duck_dataset_copy
    path = root / "linemod/duck/duck.ply"
    mesh = load_mesh(path)
    trimesh.Trimesh(mesh.vertices * 1000, mesh.faces, process=False).export(path)
    report = _lm(root, K)
    f = _one(report, "mesh-units")
    assert f.path == str(path) and "millimetres" in f.message
    t = _one(report, "translation-units")  # PnP with a mm mesh puts the object ~500 m away
    assert "implausibly far" in t.message


def test_bop_mesh_in_metres_where_millimetres_are_expected(duck_dataset_copy):
    root, _ = duck_dataset_copy
    path = root / "bop/models/obj_000001.ply"
    mesh = load_mesh(path, scale=0.001)  # metres
    trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(path)
    f = _one(check_dataset(root / "bop"), "mesh-units")
    assert f.path == str(path) and "metres where the layout expects millimetres" in f.message


def _edit_json(path: Path, edit) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def test_translation_of_800_m(duck_dataset_copy):
    root, _ = duck_dataset_copy
    gt = root / "bop/train/000001/scene_gt.json"

    def far(data):
        t = np.array(data["1"][0]["cam_t_m2c"])
        data["1"][0]["cam_t_m2c"] = (t / np.linalg.norm(t) * 800_000).tolist()  # 800 m in mm

    _edit_json(gt, far)
    report = check_dataset(root / "bop")
    f = _one(report, "translation-units")
    assert "800 m" in f.message and f.path == f"{gt}, image 1, gt 0"
    assert "translation-units" not in {x.code for x in report.findings if "image 0" in x.path}


def test_off_image_intrinsics_bop(duck_dataset_copy):
    root, _ = duck_dataset_copy
    cam = root / "bop/test/000001/scene_camera.json"
    _edit_json(cam, lambda d: d["500000"]["cam_K"].__setitem__(2, 1000.0))  # cx far right of a 160 px image
    report = check_dataset(root / "bop")
    assert _one(report, "intrinsics").path == f"{cam}, image 500000"
    off = _one(report, "off-image")
    assert "outside the 160x120 image" in off.message and "image 500000" in off.path


def test_off_image_intrinsics_linemod(duck_dataset):
    root, _ = duck_dataset
    report = _lm(root, LINEMOD_K)  # the 640x480 camera for 160x120 images
    f = _one(report, "intrinsics")
    assert "principal point (325.3, 242.0) lies outside the 160x120 image" in f.message


def test_pose_that_does_not_match_the_mask(duck_dataset_copy):
    root, _ = duck_dataset_copy
    masks = root / "bop/train/000001/mask"
    a, b = masks / "000000_000000.png", masks / "000002_000000.png"
    a.unlink()
    shutil.copyfile(b, a)  # image 0 now has image 2's mask
    f = _one(check_dataset(root / "bop"), "pose-mask")
    assert "image 0, gt 0" in f.path and "IoU" in f.message


def test_unknown_bop_object_lists_the_known_ones(duck_dataset_copy):
    root, _ = duck_dataset_copy
    _edit_json(root / "bop/train/000001/scene_gt.json", lambda d: d["0"][0].__setitem__("obj_id", 7))
    f = _one(check_dataset(root / "bop"), "unknown-object")
    assert "obj_id 7" in f.message and "known obj_ids: [1]" in f.message


def test_malformed_bop_json_and_pose(duck_dataset_copy):
    root, _ = duck_dataset_copy
    gt = root / "bop/test/000001/scene_gt.json"
    _edit_json(gt, lambda d: d["500000"][0].__setitem__("cam_R_m2c", [1, 0, 0]))
    cam = root / "bop/train/000001/scene_camera.json"
    cam.write_text(cam.read_text().replace("{", "{,", 2))
    report = check_dataset(root / "bop")
    pose = _one(report, "malformed-pose")
    assert "image 500000, gt 0, cam_R_m2c: expected 9 finite numbers" in pose.message
    js = _one(report, "malformed-json")
    assert js.path == str(cam) and js.line is not None


# ------------------------------------------------------------------------------- root and report
@pytest.mark.parametrize("layout, expected", [("linemod", "JPEGImages"), ("bop", "scene_gt.json"), ("auto", "JPEGImages")])
def test_missing_root_lists_the_expected_layout(tmp_path, layout, expected):
    report = check_dataset(tmp_path / "nope", layout=layout)
    f = _one(report, "root-missing")
    assert not report.ok and expected in f.message


def test_unknown_layout_and_exit_status(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 1
    out = capsys.readouterr().out
    assert "ERRORS (1)" in out and "[layout]" in out and "result: FAILED" in out


def test_synthetic_dataset_folder_points_to_its_layouts(duck_dataset):
    root, _ = duck_dataset
    f = _one(check_dataset(root), "layout")
    assert f"a synthetic dataset? check {root / 'linemod'}" in f.message


def test_report_separates_errors_from_warnings(duck_dataset_copy):
    root, K = duck_dataset_copy
    (root / "linemod/duck/JPEGImages/000001.jpg").unlink()
    (root / "linemod/duck/labels/999999.txt").write_text("")  # a label without image: a warning
    text = _lm(root, K).format()
    errors, warnings = text.index("ERRORS ("), text.index("WARNINGS (")
    assert errors < text.index("[missing-image]") < warnings < text.index("[orphan-label]") < text.index("SUMMARY")
    assert "errors: 1 (missing-image 1)" in text and "warnings: 1 (orphan-label 1)" in text


def test_occlusion_split_is_read_in_the_stored_order(tmp_path):
    out = tmp_path / "multi"
    manifest = synthesize(out, objects=("duck", "drill"), num_train=1, num_test=1, multi_object=2, num_occlusion=2,
                          image_size=SIZE, progress=False)
    report = check_dataset(out / "linemod")
    assert report.ok, report.format()
    assert report.annotations == 2 * 2 + 2 * 2  # 2 single-object frames per object, 2 objects in 2 frames
    label = out / "linemod" / manifest["occlusion_folder"] / "labels_occlusion" / "800000.txt"
    stored = [np.array(line.split(), dtype=float) for line in label.read_text().splitlines()]
    fixed_lines = []
    for row in stored:  # write the points in the control-point order of docs/method.md instead of the Occlusion order
        points = row[1:19].reshape(9, 2)[list(OCCLUSION_ORDER)]
        fixed_lines.append(" ".join([str(int(row[0]))] + [f"{v:.6f}" for v in [*points.reshape(-1), *row[19:]]]))
    label.write_text("\n".join(fixed_lines) + "\n")
    f = _one(check_dataset(out / "linemod"), "corner-order")
    assert f.path == str(label) and f.line in (1, 2)


def test_bop_visible_masks_only(duck_dataset_copy):
    root, _ = duck_dataset_copy
    scene = root / "bop/train/000001"
    shutil.rmtree(scene / "mask")  # only mask_visib/ left: the check measures how much of it the pose covers
    assert check_dataset(root / "bop").ok
    (scene / "mask_visib/000001_000000.png").unlink()
    f = _one(check_dataset(root / "bop"), "missing-mask")
    assert f.path == str(scene / "mask_visib/000001_000000.png")
