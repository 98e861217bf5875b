"""The placement refinement recovers a misplaced object and a board printed at the wrong scale from
rendered photos with a known truth."""
from dataclasses import replace

import cv2
import numpy as np
import pytest

from singleshot6d.capture.board import BoardSpec, Placement
from singleshot6d.capture.refine import refine_placement
from singleshot6d.capture.render import object_pose, render_view
from singleshot6d.data.meshes import builtin_mesh
from singleshot6d.data.render import RenderMesh
from singleshot6d.geometry import Mesh, camera_matrix, project, rotation_matrix

SIZE = (640, 480)
K = camera_matrix(600.0, 600.0, 320.0, 240.0)
DPI = 150.0
Z = np.array([0.0, 0.0, 1.0])


def _board() -> tuple[BoardSpec, Mesh]:
    """An A4 board with a 140 mm free area and a drill-like object standing in it on its base."""
    built = builtin_mesh("drill")
    mesh = Mesh(built.vertices * 0.6, built.faces, colors=built.colors)
    R0 = np.diag([1.0, -1.0, -1.0])  # model z up = board −z
    t0 = np.array([0.098, 0.126, mesh.vertices[:, 2].min()])
    placed = mesh.vertices @ R0.T + t0
    hull = cv2.convexHull(np.round(placed[:, :2] * 1e5).astype(np.int32)).reshape(-1, 2) / 100.0
    spec = BoardSpec(dictionary="DICT_5X5_250", squares=(7, 9), square_mm=28.0, marker_mm=21.0, paper="a4",
                     paper_mm=(210.0, 297.0), origin_mm=(7.0, 22.5), free_squares=(1, 2, 6, 7),
                     placement=Placement(R0, t0), footprint_mm=hull,
                     front_mm=np.array([[98.0, 126.0], [118.0, 126.0]]))
    return spec, mesh


def _true_placement(spec: BoardSpec, mesh: Mesh, shift_mm, yaw_deg: float, tilt_deg, scale: float) -> Placement:
    """The object's pose on a board printed at ``scale``: its footprint there (the nominal one times
    ``scale``), shifted by ``shift_mm``, turned by ``yaw_deg`` about the board normal through the
    model origin and tilted, resting on the paper."""
    R0, t0 = spec.placement.R, spec.placement.t
    centre = np.append(t0[:2], 0.0)
    Rd = (rotation_matrix(Z, np.radians(yaw_deg)) @ rotation_matrix(np.array([1.0, 0, 0]), np.radians(tilt_deg[0]))
          @ rotation_matrix(np.array([0, 1.0, 0]), np.radians(tilt_deg[1])))
    placed = (mesh.vertices @ R0.T + t0 - centre) @ Rd.T
    bottom = (mesh.vertices @ R0.T + t0)[:, 2].max()
    t = scale * centre + np.append(np.asarray(shift_mm) / 1000.0, 0.0) + Rd @ (t0 - centre)
    t[2] += bottom - placed[:, 2].max()
    return Placement(Rd @ R0, t)


def _capture(n: int, shift_mm=(0.0, 0.0), yaw_deg=0.0, tilt_deg=(0.0, 0.0), scale=1.0, seed=0,
             elevation_deg=(30.0, 70.0), gradient=0.15):
    """n rendered photos of the object on a board printed at ``scale``, from ``elevation_deg`` above the
    board, lit unevenly (brightness ± ``gradient`` across the photo), blurred, noisy, JPEG: (images, the
    board poses the labeller finds with the nominal board, spec, mesh, true object camera poses)."""
    spec, mesh = _board()
    rng = np.random.default_rng(seed)
    page = spec.pattern_image(DPI)
    # the board as printed: every length times scale, the page image unchanged
    printed = replace(spec.scaled(scale), origin_mm=tuple(np.asarray(spec.origin_mm) * scale))
    truth = _true_placement(spec, mesh, shift_mm, yaw_deg, tilt_deg, scale)
    render_mesh = RenderMesh.from_mesh(mesh)
    target = truth.t + np.array([0.0, 0.0, -0.03])
    images, poses, true_poses = [], [], []
    for k in range(n):
        azimuth = 2 * np.pi * (k + rng.uniform(-0.3, 0.3)) / n
        elevation = np.radians(rng.uniform(*elevation_deg))
        distance = rng.uniform(0.35, 0.5)
        up = -Z  # board −z is up
        eye = target + distance * np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                            -np.sin(elevation)])
        forward = (target + rng.normal(0, 0.01, 3) - eye)
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, up)
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        R_cb = rotation_matrix(Z, np.radians(rng.uniform(-15, 15))) @ np.stack([right, down, forward])
        t_cb = -R_cb @ eye
        background = cv2.GaussianBlur(rng.integers(0, 255, (SIZE[1] // 8, SIZE[0] // 8, 3)).astype(np.uint8), (0, 0), 1)
        background = cv2.resize(background, SIZE, interpolation=cv2.INTER_LINEAR)
        light = {"light_dir": rng.normal(size=3) + np.array([0, 0, -2.0]), "ambient": rng.uniform(0.3, 0.6)}
        tint = rng.uniform(0.75, 1.0) * rng.uniform(0.93, 1.0, 3)
        rgb, _ = render_view(page, printed, DPI / scale, K, R_cb, t_cb, SIZE, background, render_mesh, truth,
                             light, tint)
        direction = rng.normal(size=2)
        x, y = np.meshgrid(np.linspace(-1, 1, SIZE[0]), np.linspace(-1, 1, SIZE[1]))
        light_field = 1.0 + gradient * (direction[0] * x + direction[1] * y) / np.linalg.norm(direction)
        rgb = np.clip(rgb * light_field[..., None], 0, 255).astype(np.uint8)
        sigma = rng.uniform(0.0, 1.0)
        if sigma > 0.3:
            rgb = cv2.GaussianBlur(rgb, (0, 0), sigma)
        rgb = np.clip(rgb + rng.normal(0, 3, rgb.shape), 0, 255).astype(np.uint8)
        rgb = cv2.imdecode(cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_QUALITY, 85])[1], cv2.IMREAD_UNCHANGED)
        images.append(rgb)
        poses.append((R_cb, t_cb / scale))
        true_poses.append(object_pose(truth, R_cb, t_cb))
    return images, poses, spec, mesh, true_poses


def _errors_px(fit, poses, mesh, true_poses) -> np.ndarray:
    """Per photo: mean distance (px) between the mesh vertices projected with the refined and the true pose."""
    errors = []
    for (R_cb, t_cb), (R, t) in zip(poses, true_poses):
        R_est, t_est = object_pose(fit.placement, R_cb, fit.print_scale * t_cb)
        errors.append(np.linalg.norm(project(mesh.vertices, K, R_est, t_est) - project(mesh.vertices, K, R, t),
                                     axis=1).mean())
    return np.array(errors)


@pytest.mark.parametrize("shift_mm, yaw_deg, tilt_deg, seed", [((9.0, -7.0), 10.0, (0.0, 0.0), 0),
                                                              ((-10.0, 6.0), -8.0, (1.5, -1.0), 1)])
def test_a_misplaced_object_is_found(shift_mm, yaw_deg, tilt_deg, seed):
    images, poses, spec, mesh, truth = _capture(8, shift_mm, yaw_deg, tilt_deg, seed=seed)
    fit = refine_placement(images, poses, K, spec, mesh, dpi=DPI)
    errors = _errors_px(fit, poses, mesh, truth)
    assert np.median(errors) <= 1.0 and np.percentile(errors, 95) <= 2.0, errors
    assert np.abs(fit.shift_mm - shift_mm).max() < 1.0 and abs(fit.yaw_deg - yaw_deg) < 0.5
    assert np.abs(fit.tilt_deg - tilt_deg).max() < 1.0
    assert abs(fit.print_scale - 1.0) < 0.01
    assert fit.residual_px.shape == fit.residual_before_px.shape == (8,)
    assert np.median(fit.residual_px) < 1.0 < np.median(fit.residual_before_px)


def test_a_well_placed_object_stays():
    images, poses, spec, mesh, truth = _capture(8, seed=2)
    fit = refine_placement(images, poses, K, spec, mesh, dpi=DPI)
    assert _errors_px(fit, poses, mesh, truth).max() <= 1.0
    assert np.abs(fit.shift_mm).max() < 0.5 and abs(fit.yaw_deg) < 0.5


def test_a_board_printed_at_95_percent_is_named():
    images, poses, spec, mesh, truth = _capture(8, (4.0, 5.0), 5.0, scale=0.95, seed=3)
    fit = refine_placement(images, poses, K, spec, mesh, dpi=DPI)
    assert abs(fit.print_scale - 0.95) <= 0.01
    errors = _errors_px(fit, poses, mesh, truth)
    assert np.median(errors) <= 1.0 and np.percentile(errors, 95) <= 2.0, errors
    nominal = replace(fit, placement=spec.placement, print_scale=1.0)
    assert np.median(_errors_px(nominal, poses, mesh, truth)) > 2.0  # the labels the nominal board gives


def test_input_errors_are_named():
    spec, mesh = _board()
    image = np.zeros((48, 64, 3), np.uint8)
    with pytest.raises(ValueError, match="placement"):
        refine_placement([image], [(np.eye(3), np.array([0, 0, 0.4]))], K, replace(spec, placement=None), mesh)
    with pytest.raises(ValueError, match="2 images and 1 board poses"):
        refine_placement([image, image], [(np.eye(3), np.array([0, 0, 0.4]))], K, spec, mesh)
