"""The placement refinement recovers a misplaced object and a board printed at the wrong scale from
rendered captures with a known truth (capture.synth)."""
from dataclasses import replace

import numpy as np
import pytest

from singleshot6d.capture.board import BoardSpec, make_board, page_image, read_mesh, write_board
from singleshot6d.capture.refine import refine_placement
from singleshot6d.capture.render import object_pose
from singleshot6d.capture.synth import synthesize_capture
from singleshot6d.data.sample import read_rgb
from singleshot6d.geometry import project

PHOTOS = 8
DPI = 100.0


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    """(board.json path, spec, mesh) of the built-in duck's board."""
    folder = tmp_path_factory.mktemp("board")
    write_board(make_board("duck"), folder, dpi=DPI)
    spec = BoardSpec.load(folder / "board.json")
    return folder / "board.json", spec, read_mesh("duck", 1.0)


def _capture(board, out, seed: int, **settings):
    """PHOTOS rendered photos: (truth, images, the board poses the labeller finds with the nominal board)."""
    path, _, _ = board
    truth = synthesize_capture(path, out, views=PHOTOS, seed=seed, page_dpi=DPI, progress=False, **settings)
    images = [read_rgb(out / p["file"]) for p in truth["photos"]]
    poses = [(np.array(p["R_cb"]), np.array(p["t_cb"]) / truth["print_scale"]) for p in truth["photos"]]
    return truth, images, poses


def _refine(board, images, poses, truth):
    _, spec, mesh = board
    return refine_placement(images, poses, np.array(truth["K"]), spec, mesh, page=page_image(spec, DPI), dpi=DPI)


def _errors_px(fit, poses, mesh, truth) -> np.ndarray:
    """Per photo: mean distance (px) between the mesh vertices projected with the refined and the true pose."""
    K = np.array(truth["K"])
    errors = []
    for (R_cb, t_cb), photo in zip(poses, truth["photos"]):
        R, t = object_pose(fit.placement, R_cb, fit.print_scale * t_cb)
        true = project(mesh.vertices, K, np.array(photo["R"]), np.array(photo["t"]))
        errors.append(np.linalg.norm(project(mesh.vertices, K, R, t) - true, axis=1).mean())
    return np.array(errors)


@pytest.mark.parametrize("seed, tilt_deg", [(0, 0.0), (1, 2.0)])
def test_a_misplaced_object_is_found(board, tmp_path, seed, tilt_deg):
    truth, images, poses = _capture(board, tmp_path / "capture", seed, error_mm=10.0, error_deg=10.0, tilt_deg=tilt_deg)
    fit = _refine(board, images, poses, truth)
    errors = _errors_px(fit, poses, board[2], truth)
    assert np.median(errors) <= 1.0 and np.percentile(errors, 95) <= 2.0, errors
    error = truth["placement_error"]
    assert np.abs(fit.shift_mm - error["shift_mm"]).max() < 1.0 and abs(fit.yaw_deg - error["yaw_deg"]) < 0.5
    assert np.abs(fit.tilt_deg - error["tilt_deg"]).max() < 1.0
    assert abs(fit.print_scale - 1.0) < 0.01
    assert fit.residual_px.shape == fit.residual_before_px.shape == (PHOTOS,)
    # the outline meets the object's boundary (shadows on the paper count as object, so not 0)
    assert np.nanmedian(fit.residual_px) < min(2.0, np.nanmedian(fit.residual_before_px) / 3)
    nominal = replace(fit, placement=board[1].placement, print_scale=1.0)
    assert np.median(_errors_px(nominal, poses, board[2], truth)) > 3.0  # what the nominal placement gives


def test_a_well_placed_object_stays(board, tmp_path):
    truth, images, poses = _capture(board, tmp_path / "capture", 2)
    fit = _refine(board, images, poses, truth)
    assert _errors_px(fit, poses, board[2], truth).max() <= 1.0
    assert np.abs(fit.shift_mm).max() < 0.5 and abs(fit.yaw_deg) < 0.5 and abs(fit.print_scale - 1.0) < 0.01


def test_a_board_printed_at_95_percent_is_named(board, tmp_path):
    truth, images, poses = _capture(board, tmp_path / "capture", 3, error_mm=5.0, error_deg=5.0, print_scale=0.95)
    fit = _refine(board, images, poses, truth)
    assert abs(fit.print_scale - 0.95) <= 0.01
    errors = _errors_px(fit, poses, board[2], truth)
    assert np.median(errors) <= 1.0 and np.percentile(errors, 95) <= 2.0, errors


def test_input_errors_are_named(board):
    _, spec, mesh = board
    image = np.zeros((48, 64, 3), np.uint8)
    pose = (np.eye(3), np.array([0, 0, 0.4]))
    with pytest.raises(ValueError, match="placement"):
        refine_placement([image], [pose], np.eye(3), replace(spec, placement=None), mesh)
    with pytest.raises(ValueError, match="2 images and 1 board poses"):
        refine_placement([image, image], [pose], np.eye(3), spec, mesh)
    with pytest.raises(ValueError, match="dpi"):
        refine_placement([image], [pose], np.eye(3), spec, mesh, page=page_image(spec, DPI))
