"""`singleshot6d label`: rendered photos of a box standing on its printed ChArUco board, labelled
through the console script as a user types it, give a LINEMOD folder that the checker passes and the
reader reads, with labels on the truth's projection (camera given or calibrated from the photos); each
bad input is one `error:` line naming the file, with nothing written."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from singleshot6d.capture.board import PAPER_MM, BoardSpec, Placement, page_image
from singleshot6d.capture.render import object_pose, render_view
from singleshot6d.core.camera import load_camera
from singleshot6d.data.check import check_dataset
from singleshot6d.data.linemod import read_linemod
from singleshot6d.data.render import RenderMesh
from singleshot6d.data.records import open_dataset
from singleshot6d.geometry import Mesh, camera_matrix, control_points, project, rotation_matrix

SIZE = (640, 480)
K_TRUE = camera_matrix(610.0, 612.0, 318.0, 243.0)  # not the LINEMOD camera (572.4, 573.6, 325.3, 242.0)
BOX = (0.05, 0.03, 0.04)  # m
DPI = 200


def board_spec(dictionary: str = "DICT_5X5_100") -> BoardSpec:
    """An A4 board of 7×10 squares of 25 mm with a free area of 3×4 squares; the box stands in its
    middle, its top (model +z) up (board −z)."""
    cols, rows, square = 7, 10, 25.0
    width, height = PAPER_MM["a4"]
    placement = Placement(np.diag([1.0, -1.0, -1.0]), np.array([0.0875, 0.125, -BOX[2] / 2]))
    return BoardSpec(dictionary, (cols, rows), square, 18.0, "a4", (width, height),
                     ((width - cols * square) / 2, (height - rows * square) / 2), (2, 3, 5, 7), placement=placement)


def box_mesh() -> Mesh:
    import trimesh

    box = trimesh.creation.box(BOX)
    colours = np.array([[200, 60, 40], [40, 160, 60], [50, 70, 200], [220, 200, 40], [150, 50, 160], [30, 180, 190],
                        [120, 120, 120], [240, 140, 60]], np.uint8)
    return Mesh(np.asarray(box.vertices, float), np.asarray(box.faces), colors=colours)


def camera_pose(elevation: float, azimuth: float, distance: float, roll: float,
                aim: np.ndarray = np.zeros(3)) -> tuple[np.ndarray, np.ndarray]:
    """(R_cb, t_cb) of a camera ``distance`` m from the board's centre (+ ``aim`` m, the point it looks
    at) at ``elevation``° above the board and ``azimuth``° around it, rolled by ``roll``° about its axis."""
    centre = np.array([0.0875, 0.125, 0.0]) + aim
    e, a = np.radians(elevation), np.radians(azimuth)
    eye = centre + distance * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), -np.sin(e)])
    z = (centre - eye) / np.linalg.norm(centre - eye)
    x = np.cross(z, [0.0, 0.0, -1.0])
    x /= np.linalg.norm(x)
    R = rotation_matrix(np.array([0.0, 0.0, 1.0]), np.radians(roll)) @ np.stack([x, np.cross(z, x), z])
    return R, -R @ eye


def render_photos(folder: Path, count: int, spec: BoardSpec, seed: int = 0, K: np.ndarray = K_TRUE,
                  with_board: bool = True) -> list[tuple[np.ndarray, np.ndarray]]:
    """``count`` JPEG photos ``photo_00.jpg``… around the box; returns the true object poses."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    page = page_image(spec, DPI) if with_board else np.full_like(spec.pattern_image(DPI), 200)
    mesh = RenderMesh.from_mesh(box_mesh())
    poses = []
    for i in range(count):
        R_cb, t_cb = camera_pose(rng.uniform(30, 70), 360.0 * i / count + rng.uniform(-10, 10),
                                 rng.uniform(0.5, 0.6), rng.uniform(-70, 70), np.r_[rng.uniform(-0.03, 0.03, 2), 0])
        background = np.clip(rng.normal(rng.uniform(60, 140), 12, (SIZE[1], SIZE[0], 3)), 0, 255).astype(np.uint8)
        light = {"light_dir": np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), -1.0]), "ambient": 0.5}
        rgb, _ = render_view(page, spec, DPI, K, R_cb, t_cb, SIZE, background, mesh, light=light,
                             paper_tint=rng.uniform(0.8, 1.0, 3))
        rgb = cv2.GaussianBlur(rgb, (0, 0), 0.6)
        rgb = np.clip(rgb + rng.normal(0, 2.0, rgb.shape), 0, 255).astype(np.uint8)
        cv2.imwrite(str(folder / f"photo_{i:02d}.jpg"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, 92])
        poses.append(object_pose(spec.placement, R_cb, t_cb))
    return poses


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """12 photos, board.json, the box's mesh in metres and in millimetres, the true camera file."""
    base = tmp_path_factory.mktemp("capture")
    spec = board_spec()
    spec.save(base / "board.json")
    poses = render_photos(base / "photos", 12, spec)
    mesh = box_mesh()
    from singleshot6d.capture.dataset import write_camera, write_ply

    write_ply(mesh, base / "box.ply")
    write_ply(Mesh(mesh.vertices * 1000, mesh.faces, colors=mesh.colors), base / "box_mm.ply")
    write_camera(base / "camera.json", K_TRUE, SIZE)
    return base, poses


#: The console script beside this Python (a checkout without it installed: the same entry point via -m).
SCRIPT = Path(sys.executable).with_name("singleshot6d")
COMMAND = [str(SCRIPT)] if SCRIPT.is_file() else [sys.executable, "-m", "singleshot6d.cli"]


def run_label(*args, cwd: Path) -> subprocess.CompletedProcess:
    """``singleshot6d label ARGS`` as typed in a shell, run in ``cwd``."""
    return subprocess.run([*COMMAND, "label", *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=300)


def label_errors(root: Path, name: str, poses, K: np.ndarray) -> np.ndarray:
    """Per labelled frame the largest distance (px) of its 9 label points from the truth's projection."""
    report = json.loads((root / name / "label_report.json").read_text())
    truth = {r["frame"]: poses[r["order"]] for r in report["photos"] if r["status"] == "labelled"}
    cp = control_points(box_mesh().vertices)
    errors = []
    for split in ("train", "test"):
        for record in read_linemod(root, name, split, K=K):
            R, t = truth[Path(record.image_path).stem]
            errors.append(np.linalg.norm(record.objects[0].points - project(cp, K_TRUE, R, t), axis=1).max())
    return np.array(errors)


def test_labels_with_the_camera_given_match_the_truth(capture):
    base, poses = capture
    result = run_label("photos", "--board", "board.json", "--mesh", "box.ply", "--out", "data/widget",
                       "--camera", "camera.json", cwd=base)
    assert result.returncode == 0, result.stderr
    out = base / "data" / "widget"
    assert "next: python train.py experiment=custom_cpu object.name=widget object.obj_id=1 data.root=data " \
           "data.camera=data/widget/camera.json" in result.stdout
    assert check_dataset(out, "linemod", K=K_TRUE).ok
    report = json.loads((out / "label_report.json").read_text())
    assert report["labelled"] == 12 and report["rejected"] == 0
    assert report["split"]["train"] == 10 and report["split"]["test"] == 2
    records, _ = open_dataset(base / "data", "linemod", "train", K=load_camera(out / "camera.json").K)
    assert len(records) == 10
    assert load_camera(out / "camera.json").image_size == SIZE
    errors = label_errors(base / "data", "widget", poses, K_TRUE)
    assert len(errors) == 12 and errors.max() < 1.0, errors
    assert (out / "widget.ply").is_file() and (out / "contact_sheet.png").is_file()
    assert len(list((out / "mask").glob("*.png"))) == 12


def test_the_camera_calibrated_from_the_photos(capture):
    base, poses = capture
    result = run_label("photos", "--board", "board.json", "--mesh", "box.ply", "--out", "calibrated/widget",
                       cwd=base)
    assert result.returncode == 0, result.stderr
    out = base / "calibrated" / "widget"
    K = load_camera(out / "camera.json").K
    assert abs(K[0, 0] / K_TRUE[0, 0] - 1) < 0.01 and abs(K[1, 1] / K_TRUE[1, 1] - 1) < 0.01, K
    assert abs(K[0, 0] / 572.4114 - 1) > 0.05  # not the default camera
    report = json.loads((out / "label_report.json").read_text())
    assert report["camera"]["source"] == "calibrated from 12 photos"
    assert "RMS reprojection" in result.stdout
    errors = label_errors(base / "calibrated", "widget", poses, K)
    assert np.median(errors) < 1.0 and errors.max() < 2.0, errors


def test_a_video_every_second_frame_with_the_placement_as_printed(capture, tmp_path):
    base, poses = capture
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, SIZE)
    for path in sorted((base / "photos").glob("*.jpg")):
        writer.write(cv2.imread(str(path)))
    writer.release()
    result = run_label(video, "--board", base / "board.json", "--mesh", base / "box.ply", "--out", "widget",
                       "--camera", base / "camera.json", "--every", "2", "--no-refine", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "widget" / "label_report.json").read_text())
    assert report["refinement"] == {"run": False} and "placement: refined" not in result.stdout
    assert [p["name"] for p in report["photos"]] == [f"clip.avi frame {i}" for i in range(0, 12, 2)]
    assert report["labelled"] == 6 and report["every"] == 2
    errors = label_errors(tmp_path, "widget", poses, K_TRUE)
    assert errors.max() < 1.5, errors


def _bad_inputs(base: Path, tmp: Path) -> dict[str, tuple[list, str]]:
    """name → (arguments, the file the error must name)."""
    spec = board_spec()
    render_photos(tmp / "empty", 3, spec, seed=1, with_board=False)
    other = board_spec("DICT_4X4_50")
    render_photos(tmp / "other", 3, other, seed=2)
    render_photos(tmp / "few", 3, spec, seed=3)
    (tmp / "broken.avi").write_text("not a video\n")
    (tmp / "taken" / "widget" / "JPEGImages").mkdir(parents=True)
    (tmp / "taken" / "widget" / "train.txt").write_text("")
    (tmp / "wrong.json").write_text(json.dumps({"fx": 480.0, "fy": 480.0, "cx": 318.0, "cy": 243.0}))
    common = ["--board", base / "board.json", "--mesh", base / "box.ply"]
    return {
        "no board": ([tmp / "empty", *common, "--out", tmp / "o1" / "widget"], str(tmp / "empty")),
        "wrong dictionary": ([tmp / "other", *common, "--out", tmp / "o2" / "widget"], "DICT_4X4"),
        "unreadable video": ([tmp / "broken.avi", *common, "--out", tmp / "o3" / "widget"], str(tmp / "broken.avi")),
        "mesh in mm": ([base / "photos", "--board", base / "board.json", "--mesh", base / "box_mm.ply", "--out",
                        tmp / "o4" / "widget"], str(base / "box_mm.ply")),
        "too few photos": ([tmp / "few", *common, "--out", tmp / "o5" / "widget"], str(tmp / "few")),
        "wrong camera": ([base / "photos", *common, "--camera", tmp / "wrong.json", "--out", tmp / "o6" / "widget"],
                         str(tmp / "wrong.json")),
        "existing output": ([base / "photos", *common, "--out", tmp / "taken" / "widget"], str(tmp / "taken" / "widget")),
    }


def console(argv: list, capsys) -> tuple[int, str]:
    """The console script's entry point (:func:`singleshot6d.cli.main`) in this process: (exit status, stderr)."""
    from singleshot6d.cli import main

    saved = sys.argv[:]
    try:
        code = main(["label", *map(str, argv)])
    except SystemExit as exit_:
        code = exit_.code
    finally:
        sys.argv = saved
    return code, capsys.readouterr().err


def test_each_bad_input_is_one_error_line_and_writes_nothing(capture, tmp_path, capsys):
    base, _ = capture
    cases = _bad_inputs(base, tmp_path)
    for what, (args, named) in cases.items():
        code, stderr = console(args, capsys)
        lines = stderr.strip().splitlines()
        assert code == 1, (what, stderr)
        assert len(lines) == 1 and lines[0].startswith("error: ") and named in lines[0], (what, stderr)
        out = Path(args[args.index("--out") + 1])
        if what != "existing output":
            assert not out.parent.exists() or not any(out.parent.iterdir()), (what, list(out.parent.iterdir()))
    assert "markers of DICT_4X4" in console(cases["wrong dictionary"][0], capsys)[1]
    assert sorted(p.name for p in (tmp_path / "taken" / "widget").iterdir()) == ["JPEGImages", "train.txt"]
    result = run_label(*cases["existing output"][0], cwd=tmp_path)  # the same through the installed script
    assert result.returncode == 1 and result.stderr.startswith("error: --out "), result.stderr


def test_every_rejected_photo_is_listed_with_its_reason(capture, tmp_path, capsys):
    base, _ = capture
    photos = tmp_path / "photos"
    photos.mkdir()
    for path in sorted((base / "photos").glob("*.jpg"))[:6]:
        (photos / path.name).write_bytes(path.read_bytes())
    first = cv2.imread(str(photos / "photo_00.jpg"))
    cv2.imwrite(str(photos / "photo_06_blurred.jpg"), cv2.GaussianBlur(first, (0, 0), 3.0))
    cv2.imwrite(str(photos / "photo_07_table.jpg"), np.full_like(first, 120))
    (photos / "photo_08_broken.jpg").write_bytes(b"not a jpeg")
    code, _ = console([photos, "--board", base / "board.json", "--mesh", base / "box.ply", "--out",
                       tmp_path / "widget", "--camera", base / "camera.json"], capsys)
    assert code == 0
    report = json.loads((tmp_path / "widget" / "label_report.json").read_text())
    reasons = {p["name"]: p["reason"] for p in report["photos"] if p["status"] == "rejected"}
    assert report["labelled"] == 6 and report["rejected"] == 3 and len(report["photos"]) == 9
    assert "blurred" in reasons["photo_06_blurred.jpg"]
    assert reasons["photo_07_table.jpg"] == "no board found (no marker seen)"
    assert reasons["photo_08_broken.jpg"].startswith("cannot read the image")


def test_too_few_corners_too_blurred_too_oblique_and_a_poor_fit_are_reasons():
    from singleshot6d.capture.detect import Corners, DetectLimits, corner_problem, pose_problem

    limits = DetectLimits()
    few = Corners(np.arange(4), np.zeros((4, 2)), 3, 1.0, 1.0)
    assert corner_problem(few, limits).startswith("too few corners: 4 found, at least 10 needed")
    line = Corners(np.arange(12), np.zeros((12, 2)), 8, 1.0, 0.0)
    assert "lie along one line" in corner_problem(line, limits)
    blurred = Corners(np.arange(20), np.zeros((20, 2)), 12, 0.1, 2.0)
    assert corner_problem(blurred, limits).startswith("too blurred: sharpness 0.100")
    spec = board_spec()
    R, t = camera_pose(10.0, 0.0, 0.5, 0.0)  # 10° above the board: 80° from its normal
    assert pose_problem(R, t, 0.2, spec, limits).startswith("too oblique: the view is 80° from the board's normal")
    R, t = camera_pose(60.0, 0.0, 0.5, 0.0)
    assert pose_problem(R, t, 0.2, spec, limits) == ""
    assert pose_problem(R, t, 3.0, spec, limits).startswith("the board's pose does not fit its corners")


def test_the_next_command_trains_with_the_board_replaced_by_other_backgrounds(capture):
    """experiment=custom_cpu composites the object onto other backgrounds through its mask in every
    training photo (the paper's augmentation), so the network never sees the board."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from singleshot6d.core.errors import CONF

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=["experiment=custom_cpu", "object.name=widget", "object.obj_id=1",
                                          "data.root=data", "data.camera=data/widget/camera.json"])
    GlobalHydra.instance().clear()
    assert cfg.data.augment.enabled and cfg.data.augment.background_prob == 1.0
    assert cfg.data.layout == "linemod" and not cfg.data.allow_missing_masks


def test_a_misplaced_object_is_refined_and_a_board_printed_at_95_percent_is_named(capture, tmp_path, capsys):
    base, poses = capture
    spec = board_spec()
    off = Placement(rotation_matrix(np.array([0.0, 0.0, 1.0]), np.radians(8.0)) @ spec.placement.R,
                    spec.placement.t + np.array([0.008, -0.006, 0.0]))
    BoardSpec(**{**vars(spec), "placement": off}).save(tmp_path / "off.json")  # 10 mm, 8° from where it stands
    args = [base / "photos", "--mesh", base / "box.ply", "--camera", base / "camera.json"]
    code, _ = console([*args, "--board", tmp_path / "off.json", "--out", tmp_path / "data" / "widget"], capsys)
    assert code == 0
    report = json.loads((tmp_path / "data" / "widget" / "label_report.json").read_text())
    refinement = report["refinement"]
    assert np.allclose(refinement["shift_mm"], [-8.0, 6.0], atol=0.5) and abs(refinement["yaw_deg"] + 8.0) < 0.5
    errors = label_errors(tmp_path / "data", "widget", poses, K_TRUE)
    assert np.median(errors) < 1.0 and errors.max() < 2.0, errors

    printed = spec.scaled(0.95)
    truth = render_photos(tmp_path / "small", 8, printed, seed=4)
    small = [tmp_path / "small", "--mesh", base / "box.ply", "--camera", base / "camera.json", "--board",
             base / "board.json"]
    code, stderr = console([*small, "--out", tmp_path / "o95" / "widget"], capsys)
    assert code == 1 and stderr.startswith(f"error: {base / 'board.json'}: the board looks printed at 9"), stderr
    suggested = float(stderr.split("--board-scale ")[1])
    assert abs(suggested - 0.95) <= 0.02 and not (tmp_path / "o95").exists(), stderr
    code, _ = console([*small, "--board-scale", "0.95", "--out", tmp_path / "ok95" / "widget"], capsys)
    assert code == 0
    errors = label_errors(tmp_path / "ok95", "widget", truth, K_TRUE)
    assert np.median(errors) < 1.0 and errors.max() < 2.0, errors


@pytest.mark.slow
def test_board_rendered_capture_and_labels_end_to_end(tmp_path):
    """board → a rendered capture with a known truth (16 views, a focal length the labeller is not told,
    the duck put down up to 10 mm / 10° off its outline) → label, all through the commands a user
    types: the camera within 1 % and the labels on the truth."""
    def run(*args):
        result = subprocess.run([*map(str, args)], cwd=tmp_path, capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, result.stderr[-2000:]

    run(*COMMAND, "board", "--mesh", "duck", "--out", "board")
    run(sys.executable, "-m", "singleshot6d.capture.synth", "--board", "board/board.json", "--out", "capture",
        "--views", "16", "--unknown-focal", "--placement-error-mm", "10", "--placement-error-deg", "10", "--seed", "3")
    run(*COMMAND, "label", "capture/photos", "--board", "board/board.json", "--mesh", "duck", "--out", "data/duck")
    truth = json.loads((tmp_path / "capture" / "truth.json").read_text())
    report = json.loads((tmp_path / "data" / "duck" / "label_report.json").read_text())
    K_true, K = np.array(truth["K"]), np.array(report["camera"]["K"])
    assert np.all(np.abs(np.diag(K)[:2] / np.diag(K_true)[:2] - 1) < 0.01), (K, K_true)
    from singleshot6d.data.meshes import get_mesh

    vertices = get_mesh("duck").vertices
    photos = {Path(p["file"]).name: p for p in truth["photos"]}
    errors = []
    for entry in report["photos"]:
        if entry["status"] == "labelled":
            R, t = np.reshape(entry["pose"]["object_R"], (3, 3)), np.array(entry["pose"]["object_t"])
            true = photos[entry["name"]]
            errors.append(np.linalg.norm(project(vertices, K, R, t)
                                         - project(vertices, K_true, np.array(true["R"]), np.array(true["t"])),
                                         axis=1).mean())
    assert len(errors) >= 15 and np.median(errors) <= 1.0 and np.percentile(errors, 95) <= 2.0, errors
