"""The camera from the board's ChArUco corners in the photos (``cv2.calibrateCamera``), and the check of
a camera that is given against them.

Units: pixels (K, reprojection errors), metres (board points). Distortion coefficients are OpenCV's
``(k1, k2, p1, p2, k3)``.
"""
from __future__ import annotations

from dataclasses import dataclass

from pathlib import Path

import cv2
import numpy as np

from singleshot6d.capture.detect import board_pose
from singleshot6d.core.camera import camera_from_config
from singleshot6d.core.errors import InputError

#: Distortion models: the coefficients estimated (the others are held at 0). ``radial`` (k1, k2) suits
#: most phone cameras; ``none`` a pinhole camera (rendered photos, or photos already undistorted).
DISTORTION_MODELS = {
    "none": cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3,
    "radial": cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3,
    "full": 0,
}
#: The fewest photos a calibration is made from.
MIN_CALIBRATION_PHOTOS = 5
#: A given camera is refused when the board's corners reproject worse than this (median over the photos, px).
CAMERA_FIT_LIMIT_PX = 2.0
#: A given camera is flagged when a calibration from the photos finds focal lengths this far from it
#: (a fraction), and refused beyond the second limit where the calibration is sure of it (3 standard deviations).
CAMERA_FOCAL_WARNING = 0.05
CAMERA_FOCAL_ERROR = 0.10
#: A relative standard deviation of fx or fy above this means the photos do not determine the focal length.
FOCAL_UNCERTAINTY_WARNING = 0.01


@dataclass
class Calibration:
    """A camera calibrated from ``used`` (indices of the views given): ``K`` (3,3) px, ``dist`` (5,),
    ``rms_px`` the RMS reprojection error over all their corners, ``view_rms_px`` (len(used),) per view,
    ``focal_std`` (2,) the standard deviations of fx, fy (px); ``dropped`` the views left out because
    their corners did not fit (indices of the views given)."""

    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    view_rms_px: np.ndarray
    focal_std: np.ndarray
    used: list[int]
    dropped: list[int]


def calibrate(object_points: list[np.ndarray], image_points: list[np.ndarray], image_size: tuple[int, int],
              distortion: str = "radial", max_rms_px: float = 1.5) -> Calibration:
    """Calibrate from views of the board: ``object_points[i]`` (N_i,3) board metres and
    ``image_points[i]`` (N_i,2) px of view i, ``image_size`` (width, height). Views whose corners
    reproject with an RMS above ``max_rms_px`` are dropped and the camera calibrated again without them
    (once). ``distortion``: a key of :data:`DISTORTION_MODELS`. ValueError with fewer than
    :data:`MIN_CALIBRATION_PHOTOS` views."""
    if distortion not in DISTORTION_MODELS:
        raise ValueError(f"distortion must be one of {', '.join(DISTORTION_MODELS)}, got {distortion!r}")
    used = list(range(len(object_points)))
    result = _calibrate([object_points[i] for i in used], [image_points[i] for i in used], image_size, distortion)
    bad = [i for i, e in zip(used, result[3]) if e > max_rms_px]
    dropped = []
    if bad and len(used) - len(bad) >= MIN_CALIBRATION_PHOTOS:
        dropped = bad
        used = [i for i in used if i not in bad]
        result = _calibrate([object_points[i] for i in used], [image_points[i] for i in used], image_size, distortion)
    K, dist, rms, view_rms, std = result
    return Calibration(K, dist, rms, view_rms, std, used, dropped)


def _calibrate(object_points, image_points, image_size, distortion):
    if len(object_points) < MIN_CALIBRATION_PHOTOS:
        raise ValueError(f"a calibration needs at least {MIN_CALIBRATION_PHOTOS} views, got {len(object_points)}")
    obj = [np.asarray(p, np.float32).reshape(-1, 1, 3) for p in object_points]
    img = [np.asarray(p, np.float32).reshape(-1, 1, 2) for p in image_points]
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    rms, K, dist, _, _, std_intrinsics, _, view_errors = cv2.calibrateCameraExtended(
        obj, img, tuple(int(v) for v in image_size), None, None, flags=DISTORTION_MODELS[distortion],
        criteria=criteria)
    return (K.astype(np.float64), np.asarray(dist, np.float64).ravel()[:5], float(rms),
            np.asarray(view_errors, np.float64).ravel(), np.asarray(std_intrinsics, np.float64).ravel()[:2])


def focal_warning(calibration: Calibration) -> str | None:
    """A warning when the photos leave the focal length uncertain (the board seen from one direction
    only), else None."""
    relative = calibration.focal_std / np.diag(calibration.K)[:2]
    if float(relative.max()) > FOCAL_UNCERTAINTY_WARNING:
        return (f"the photos leave the focal length uncertain (fx ± {relative[0]:.1%}, fy ± {relative[1]:.1%}): "
                "add photos from lower and higher elevations and from all sides")
    return None


@dataclass
class CameraResult:
    """The camera the photos are labelled with: ``K`` (3,3) px, ``dist`` (5,) (zeros for a given
    camera), and what the report says of it."""

    K: np.ndarray
    dist: np.ndarray
    report: dict
    notes: list[str]


def given_camera(path: str, size: tuple[int, int], views: list[tuple[np.ndarray, np.ndarray]]) -> CameraResult:
    """A camera file checked against the photos: their size, and how well the board's corners fit it
    (``views``: (board points (N,3), image points (N,2)) of the usable photos)."""
    camera = camera_from_config(path, what="--camera")
    if camera.image_size is not None and tuple(camera.image_size) != tuple(size):
        raise InputError(f"--camera {path}: the camera is for {camera.image_size[0]}×{camera.image_size[1]} px "
                         f"images, the photos are {size[0]}×{size[1]} px")
    K = camera.K
    rms = [board_pose(obj, img, K)[2] for obj, img in views]
    median = float(np.median(rms)) if rms else 0.0
    if median > CAMERA_FIT_LIMIT_PX:
        raise InputError(f"--camera {path}: the board's corners do not fit this camera (median reprojection "
                         f"RMS {median:.2f} px over {len(rms)} photos, at most {CAMERA_FIT_LIMIT_PX} px): is it "
                         "the camera of these photos at this size? Leave --camera out to calibrate from the photos")
    notes = []
    report = {"source": str(path), "K": K.tolist(), "distortion": [0.0] * 5, "median_rms_px": median}
    if len(views) >= MIN_CALIBRATION_PHOTOS:
        found = calibrate([v[0] for v in views], [v[1] for v in views], size, "none")
        focal = np.diag(found.K)[:2]
        off = np.abs(focal / np.diag(K)[:2] - 1)
        report["calibrated_K"] = found.K.tolist()
        text = (f"--camera {path}: fx, fy {K[0, 0]:.1f}, {K[1, 1]:.1f} px, but the photos give {focal[0]:.1f}, "
                f"{focal[1]:.1f} px ({off.max():.0%} apart)")
        sure = bool(np.all(np.abs(focal - np.diag(K)[:2]) > 3 * found.focal_std))
        if off.max() > CAMERA_FOCAL_ERROR and sure:
            raise InputError(f"{text}: not the camera of these photos (another zoom or image size?); leave "
                             "--camera out to calibrate from the photos")
        if off.max() > CAMERA_FOCAL_WARNING:
            notes.append(f"warning: {text}: is it this camera?")
    return CameraResult(K, np.zeros(5), report, notes)


def calibrated_camera(source: Path, size: tuple[int, int], views: list[tuple[np.ndarray, np.ndarray]],
                      names: list[str], distortion: str, max_rms_px: float) -> tuple[CameraResult, Calibration]:
    """The camera calibrated from the usable photos (``views`` as :func:`given_camera`'s)."""
    if len(views) < MIN_CALIBRATION_PHOTOS:
        raise InputError(f"{source}: only {len(views)} photo(s) show the board well enough to calibrate the camera "
                         f"(at least {MIN_CALIBRATION_PHOTOS} needed): take more photos (30–100) or give "
                         "--camera camera.json")
    result = calibrate([v[0] for v in views], [v[1] for v in views], size, distortion, max_rms_px)
    notes = [f"warning: {w}" for w in [focal_warning(result)] if w]
    report = {
        "source": f"calibrated from {len(result.used)} photos", "K": result.K.tolist(),
        "distortion": result.dist.tolist(), "distortion_model": distortion, "rms_px": result.rms_px,
        "focal_std_px": result.focal_std.tolist(), "photos": [names[i] for i in result.used],
        "left_out": [names[i] for i in result.dropped],
    }
    return CameraResult(result.K, result.dist, report, notes), result
