"""The rendered board capture (`python -m singleshot6d.capture.synth`): the board in each photo lies
where the truth's board pose puts it (ChArUco corners, solvePnP, the print scale), the object's mask
matches its true pose, the placement error is the one stated, and the photos are deterministic."""
import json
import math

import cv2
import numpy as np
import pytest

from singleshot6d.capture.board import BoardSpec, make_board, write_board
from singleshot6d.capture.synth import camera, main, placement_error
from singleshot6d.data.linemod import scaled_camera
from singleshot6d.data.meshes import get_mesh
from singleshot6d.data.render import RenderMesh, render

SIZE = (640, 480)


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    folder = tmp_path_factory.mktemp("board")
    write_board(make_board("bracket"), folder, dpi=60)
    return folder / "board.json"


def capture(board, out, *args):
    main(["--board", str(board), "--out", str(out), *args])
    return json.loads((out / "truth.json").read_text())


@pytest.fixture(scope="module", params=[1.0, 0.95], ids=["print100", "print95"])
def rendered(request, board, tmp_path_factory):
    """(folder, truth) of 5 photos with a ±10 mm / ±10° placement error, printed at the param's scale."""
    out = tmp_path_factory.mktemp("capture")
    truth = capture(board, out, "--views", "5", "--size", f"{SIZE[0]}x{SIZE[1]}", "--seed", "3",
                    "--placement-error-mm", "10", "--placement-error-deg", "10", "--span-px", "200", "300",
                    "--print-scale", str(request.param))
    return out, truth


def detections(spec: BoardSpec, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ids (N,), corners (N,2) px) of the usable ChArUco corners found in a grey image."""
    corners, ids, _, _ = cv2.aruco.CharucoDetector(spec.cv_board()).detectBoard(image)
    if ids is None:
        return np.zeros(0, int), np.zeros((0, 2))
    keep = np.isin(ids.ravel(), spec.usable_corner_ids())
    return ids.ravel()[keep], corners.reshape(-1, 2)[keep]


def test_truth_file_lists_every_photo(rendered):
    out, truth = rendered
    assert truth["format"] == "singleshot6d-capture-truth/1" and truth["image_size"] == list(SIZE)
    np.testing.assert_allclose(truth["K"], scaled_camera(SIZE))
    assert len(truth["photos"]) == 5
    for photo in truth["photos"]:
        image = cv2.imread(str(out / photo["file"]))
        assert image.shape == (SIZE[1], SIZE[0], 3)
        assert 15 <= photo["view"]["elevation_deg"] <= 75


def test_board_poses_recovered_and_the_print_scale_is_the_stated_one(rendered, board):
    """The ChArUco corners found in each photo lie where the truth's board pose projects them (a page
    mapped at a wrong pixel scale moves them), solvePnP with the true K gives back the pose, and a
    scale fitted to all corners is the print scale."""
    out, truth = rendered
    spec = BoardSpec.load(board)
    K = np.array(truth["K"])
    nominal = spec.corner_points()
    found, residuals, pairs = 0, [], []
    for photo in truth["photos"]:
        ids, corners = detections(spec, cv2.imread(str(out / photo["file"]), cv2.IMREAD_GRAYSCALE))
        if len(ids) < 8:
            continue
        found += 1
        R_cb, t_cb = np.array(photo["R_cb"]), np.array(photo["t_cb"])
        points = nominal[ids] * truth["print_scale"]
        projected, _ = cv2.projectPoints(points, cv2.Rodrigues(R_cb)[0], t_cb, K, None)
        residuals.append(np.linalg.norm(projected.reshape(-1, 2) - corners, axis=1))
        ok, rvec, tvec = cv2.solvePnP(points, corners, K, None)
        angle = np.degrees(np.arccos(np.clip((np.trace(cv2.Rodrigues(rvec)[0].T @ R_cb) - 1) / 2, -1, 1)))
        assert ok and angle < 0.5 and np.linalg.norm(tvec.ravel() - t_cb) < 0.003
        pairs.append((ids, corners, R_cb, t_cb))
    assert found >= 3
    assert np.median(np.concatenate(residuals)) < 0.25
    scales = np.linspace(0.9, 1.05, 301)  # steps of 0.0005

    def cost(s):
        return sum(np.square(cv2.projectPoints(nominal[ids] * s, cv2.Rodrigues(R)[0], t, K, None)[0].reshape(-1, 2)
                             - c).sum() for ids, c, R, t in pairs)

    best = scales[int(np.argmin([cost(s) for s in scales]))]
    assert best == pytest.approx(truth["print_scale"], abs=0.001)


def test_object_mask_matches_the_true_pose(rendered):
    """Each mask is the silhouette of the mesh at the truth's pose: against a reference drawn at 8x
    and averaged down (the pixels' covered fractions), no sub-pixel shift (the supersampled camera)."""
    out, truth = rendered
    mesh = RenderMesh.from_mesh(get_mesh("bracket"))
    K = np.array(truth["K"])
    s = 8
    K_fine = np.diag([s, s, 1.0]) @ K + np.array([[0, 0, (s - 1) / 2], [0, 0, (s - 1) / 2], [0, 0, 0]])
    yy, xx = np.mgrid[0:SIZE[1], 0:SIZE[0]]
    offsets = []
    for photo in truth["photos"]:
        mask = cv2.imread(str(out / photo["mask"]), cv2.IMREAD_GRAYSCALE) > 127
        fine = render([mesh], [(np.array(photo["R"]), np.array(photo["t"]))], K_fine, (SIZE[0] * s, SIZE[1] * s))
        cover = cv2.resize((fine.object_index == 0).astype(np.float32), SIZE, interpolation=cv2.INTER_AREA)
        assert mask.sum() == photo["visible_px"] and mask.sum() > 2000
        assert abs(mask.sum() - cover.sum()) < 0.03 * cover.sum()
        iou = (mask & (cover >= 0.5)).sum() / (mask | (cover >= 0.5)).sum()
        assert iou > 0.97
        reference = np.array([(cover * xx).sum(), (cover * yy).sum()]) / cover.sum()
        offsets.append(np.argwhere(mask).mean(axis=0)[::-1] - reference)
    assert np.abs(offsets).max() < 0.3
    assert np.abs(np.mean(offsets, axis=0)).max() < 0.1


def test_the_stated_placement_error_is_applied(rendered, board):
    out, truth = rendered
    spec = BoardSpec.load(board)
    nominal = spec.scaled(truth["print_scale"]).placement
    R_true, t_true = np.array(truth["placement"]["R"]), np.array(truth["placement"]["t"])
    assert np.allclose(truth["placement_nominal"]["R"], spec.placement.R)
    error = truth["placement_error"]
    R_err = R_true @ nominal.R.T
    assert R_err[2, 2] == pytest.approx(1.0)  # no tilt asked for: a turn about the board normal
    yaw = math.degrees(math.atan2(R_err[1, 0], R_err[0, 0]))
    assert yaw == pytest.approx(error["yaw_deg"]) and abs(yaw) <= 10 and abs(yaw) > 0.1
    pivot = np.array([nominal.t[0], nominal.t[1], 0.0])
    shift = t_true - (R_err @ (nominal.t - pivot) + pivot)
    np.testing.assert_allclose(shift * 1000, [*error["shift_mm"], 0.0], atol=1e-6)
    assert max(abs(v) for v in error["shift_mm"]) <= 10
    vertices = get_mesh("bracket").vertices
    assert (vertices @ R_true.T + t_true)[:, 2].max() == pytest.approx(0.0, abs=1e-9)
    for photo in truth["photos"]:
        R_cb, t_cb = np.array(photo["R_cb"]), np.array(photo["t_cb"])
        np.testing.assert_allclose(photo["R"], R_cb @ R_true, atol=1e-9)
        np.testing.assert_allclose(photo["t"], R_cb @ t_true + t_cb, atol=1e-9)


def test_placement_errors_are_uniform_in_the_stated_ranges():
    spec_placement = make_board("bracket").placement
    vertices = get_mesh("bracket").vertices
    shifts, yaws, tilts = [], [], []
    rng = np.random.default_rng(0)
    for _ in range(300):
        placed, error = placement_error(spec_placement, vertices, rng, 10.0, 10.0, 3.0)
        assert (vertices @ placed.R.T + placed.t)[:, 2].max() == pytest.approx(0.0, abs=1e-9)
        shifts.append(error["shift_mm"]), yaws.append(error["yaw_deg"]), tilts.append(error["tilt_deg"])
        up = placed.R @ spec_placement.R.T @ np.array([0.0, 0.0, 1.0])
        assert math.degrees(math.acos(min(1.0, up[2]))) <= 3.0 * math.sqrt(2) + 1e-6
    for values, limit in ((np.array(shifts), 10.0), (np.array(yaws), 10.0), (np.array(tilts), 3.0)):
        assert np.abs(values).max() <= limit and np.abs(values).max() > 0.95 * limit
        assert abs(values.mean()) < 0.15 * limit


def test_same_seed_same_capture_other_seed_other_capture(board, tmp_path):
    args = ["--views", "2", "--size", "160x120", "--placement-error-mm", "5", "--unknown-focal"]
    a = capture(board, tmp_path / "a", *args, "--seed", "7")
    b = capture(board, tmp_path / "b", *args, "--seed", "7")
    c = capture(board, tmp_path / "c", *args, "--seed", "8")
    assert a["photos"] == b["photos"] and a["K"] == b["K"]
    for name in ("photos/000000.jpg", "photos/000001.jpg", "masks/000001.png"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert (tmp_path / "a" / "photos/000000.jpg").read_bytes() != (tmp_path / "c" / "photos/000000.jpg").read_bytes()
    assert a["K"] != c["K"] and a["placement_error"] != c["placement_error"]
    assert not np.allclose(a["K"], scaled_camera((160, 120)))  # an unknown focal length: only truth.json has it
    assert np.allclose(camera((160, 120), focal=300.0), [[300, 0, 79.5], [0, 300, 59.5], [0, 0, 1]])


def test_no_board_shows_the_object_without_the_board(board, tmp_path):
    truth = capture(board, tmp_path / "alone", "--views", "2", "--size", "320x240", "--no-board", "--span-px", "80", "120")
    spec = BoardSpec.load(board)
    assert truth["no_board"]
    for photo in truth["photos"]:
        image = cv2.imread(str(tmp_path / "alone" / photo["file"]), cv2.IMREAD_GRAYSCALE)
        assert len(detections(spec, image)[0]) == 0 and photo["visible_px"] > 500


def test_a_capture_is_not_overwritten(board, tmp_path, capsys):
    from singleshot6d.core.errors import run_tool

    capture(board, tmp_path / "cap", "--views", "1", "--size", "160x120")
    before = (tmp_path / "cap" / "truth.json").read_bytes()
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        run_tool(lambda: main(["--board", str(board), "--out", str(tmp_path / "cap"), "--views", "1"]))
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 1 and len(err) == 1 and str(tmp_path / "cap" / "truth.json") in err[0]
    assert (tmp_path / "cap" / "truth.json").read_bytes() == before


def test_a_light_straight_above_casts_the_footprint_as_shadow(board):
    from singleshot6d.capture.render import board_homography, shadow_mask
    from singleshot6d.capture.synth import look_at

    spec = BoardSpec.load(board)
    mesh = RenderMesh.from_mesh(get_mesh("bracket"))
    K = scaled_camera(SIZE)
    centre = spec.placement.t * np.array([1.0, 1.0, 0.0])
    R_cb, t_cb = look_at(centre, 50.0, 30.0, 0.45, 10.0)
    above = R_cb @ np.array([0.0, 0.0, -1.0])  # towards a light over the board (up is −z), camera frame
    cast = shadow_mask(mesh, spec.placement, K, R_cb, t_cb, SIZE, above)
    outline = cv2.perspectiveTransform(spec.footprint_mm.reshape(-1, 1, 2) / 1000.0, board_homography(K, R_cb, t_cb))
    drawn = np.zeros_like(cast, dtype=np.uint8)
    cv2.fillPoly(drawn, [np.round(outline).astype(np.int32)], 1)
    inside = drawn.astype(bool)
    assert (cast & inside).sum() > 0.9 * cast.sum() and cast.sum() > 0.6 * inside.sum()
    assert not shadow_mask(mesh, spec.placement, K, R_cb, t_cb, SIZE, -above).any()  # a light under the table
