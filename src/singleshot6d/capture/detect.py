"""The board in one photo: its ChArUco corners, how sharp it is, and its pose; and why a photo is not
good enough to label (every rejection has a reason a person can act on).

Units: pixels for image points, metres for board points and translations, degrees for angles. A
board pose ``(R_cb (3,3), t_cb (3,))`` maps board points to the camera frame, ``X_cam = R_cb X_board
+ t_cb`` (:mod:`singleshot6d.capture.board`'s frame).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from singleshot6d.capture.board import BoardSpec


@dataclass(frozen=True)
class DetectLimits:
    """When a photo is rejected: fewer than ``min_corners`` ChArUco corners, or corners spread less
    than ``min_width_squares`` across (:attr:`Corners.width`: two rows of corners at least); the view ray at more than
    ``max_angle_deg`` to the board normal; a ``sharpness`` (:func:`board_sharpness`) below ``min_sharpness``;
    a board pose whose corners reproject with an RMS above ``max_rms_px``."""

    min_corners: int = 10
    min_width_squares: float = 0.5
    max_angle_deg: float = 75.0
    min_sharpness: float = 0.25
    max_rms_px: float = 1.5


@dataclass
class Corners:
    """The ChArUco corners found in one photo: ``ids`` (N,) corner ids (only those the printed board
    has: :meth:`BoardSpec.usable_corner_ids`), ``points`` (N,2) px, ``markers`` the number of markers
    found, ``sharpness`` (:func:`board_sharpness`) of the board area, or without corners
    :func:`sharpness` of the whole photo (None for a flat one); ``width`` the corners' standard deviation across their main direction on
    the board, in squares (0: all on one line)."""

    ids: np.ndarray
    points: np.ndarray
    markers: int
    sharpness: float | None
    width: float = 0.0


def marker_parameters() -> "cv2.aruco.DetectorParameters":
    """OpenCV's marker detection settings, made to read blurred markers: every bit error the dictionary
    can correct is corrected (a wrong marker makes the corners near it disagree with the board pose,
    and the photo is rejected), finer steps of the adaptive threshold, 8 px per marker cell when the
    bits are read. On rendered captures with motion blur they find the board in more photos than
    OpenCV's defaults."""
    parameters = cv2.aruco.DetectorParameters()
    parameters.errorCorrectionRate = 1.0
    parameters.adaptiveThreshWinSizeMin, parameters.adaptiveThreshWinSizeMax = 3, 53
    parameters.adaptiveThreshWinSizeStep = 4
    parameters.perspectiveRemovePixelPerCell = 8
    parameters.perspectiveRemoveIgnoredMarginPerCell = 0.3
    return parameters


#: The second look at a photo with too few corners enlarges it this many times.
ENLARGE = 2


class BoardDetector:
    """ChArUco detection of one board (``cv2.aruco.CharucoDetector`` on :meth:`BoardSpec.cv_board`
    with :func:`marker_parameters`). Where that finds too few corners (``min_corners``), the markers
    are looked for again in the photo enlarged twice and sharpened (:data:`ENLARGE`), which reads
    small and slightly blurred markers; the corners are then found and refined in the photo itself."""

    def __init__(self, spec: BoardSpec, min_corners: int = 10):
        self.spec = spec
        self.min_corners = min_corners
        self.detector = cv2.aruco.CharucoDetector(spec.cv_board(), cv2.aruco.CharucoParameters(),
                                                  marker_parameters())
        self.markers = cv2.aruco.ArucoDetector(spec.aruco_dictionary(), marker_parameters())
        self.usable = spec.usable_corner_ids()
        self.board_points = spec.corner_points()

    def detect(self, rgb: np.ndarray) -> Corners:
        """The corners of an RGB uint8 (H,W,3) photo (none found: ``ids`` empty)."""
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        ids, points, markers = self._corners(*self.detector.detectBoard(gray))
        if len(ids) < self.min_corners:
            marker_corners, marker_ids = self._enlarged_markers(gray)
            if marker_ids is not None:
                found = self._corners(*self.detector.detectBoard(gray, markerCorners=marker_corners,
                                                                 markerIds=marker_ids))
                if len(found[0]) > len(ids):
                    ids, points, markers = found
        if len(ids) == 0:
            return Corners(ids, points, markers, frame_sharpness(gray))
        board = self.board_points[ids, :2] / (self.spec.square_mm / 1000.0)  # in squares
        width = float(np.linalg.svd(board - board.mean(axis=0), compute_uv=False)[-1] / np.sqrt(len(ids))) \
            if len(ids) > 1 else 0.0
        return Corners(ids, points, markers, board_sharpness(gray, points, board), width)

    def _corners(self, points, ids, _marker_corners, marker_ids) -> tuple[np.ndarray, np.ndarray, int]:
        """(ids (N,), points (N,2) px, markers found) of a ``detectBoard`` result, the usable corners only."""
        markers = 0 if marker_ids is None else len(marker_ids)
        if ids is None or len(ids) == 0:
            return np.zeros(0, np.int64), np.zeros((0, 2)), markers
        ids = ids.ravel().astype(np.int64)
        points = points.reshape(-1, 2).astype(np.float64)
        keep = np.isin(ids, self.usable)
        return ids[keep], points[keep], markers

    def _enlarged_markers(self, gray: np.ndarray) -> tuple[list[np.ndarray], np.ndarray | None]:
        """(marker corners in the photo's pixels, ids) found in the photo enlarged ``ENLARGE`` times and
        sharpened (unsharp mask)."""
        sharp = cv2.addWeighted(gray, 2.0, cv2.GaussianBlur(gray, (0, 0), 2.0), -1.0, 0)
        big = cv2.resize(sharp, None, fx=ENLARGE, fy=ENLARGE, interpolation=cv2.INTER_CUBIC)
        corners, ids, _ = self.markers.detectMarkers(big)
        # pixel centres: x in the photo is (x' + 0.5) / ENLARGE − 0.5
        return [((c + 0.5) / ENLARGE - 0.5).astype(np.float32) for c in corners], ids

    def object_points(self, corners: Corners) -> np.ndarray:
        """(N,3) board points (m) of the corners."""
        return self.board_points[corners.ids]


def sharpness(gray: np.ndarray, points: np.ndarray) -> float:
    """How sharp the board is: the standard deviation of the Laplacian inside the corners' convex hull
    over the intensity range there (p98 − p2); 0 without corners. Divided by the contrast, it does not
    depend on the lighting."""
    if len(points) < 3:
        return 0.0
    hull = cv2.convexHull(np.round(points).astype(np.int32))
    region = np.zeros(gray.shape, np.uint8)
    cv2.fillConvexPoly(region, hull, 1)
    inside = region.astype(bool)
    values = gray[inside].astype(np.float64)
    if len(values) < 16:
        return 0.0
    lo, hi = np.percentile(values, [2, 98])
    contrast = max(hi - lo, 1.0)
    laplacian = cv2.Laplacian(gray.astype(np.float64), cv2.CV_64F, ksize=3)
    return float(laplacian[inside].std() / contrast)


#: The square side (px) :func:`board_sharpness` refers its values to.
REFERENCE_SQUARE_PX = 20.0


def board_sharpness(gray: np.ndarray, points: np.ndarray, squares: np.ndarray) -> float:
    """:func:`sharpness` of the board area referred to squares of :data:`REFERENCE_SQUARE_PX` px, so
    that it measures the blur whatever the board's size in the photo: times sqrt(side / 20 px), the
    side (px) from the corners' hull in the photo (``points`` (N,2) px) and on the board (``squares``
    (N,2), in squares). (The Laplacian's spread falls with the square root of the edge length per
    pixel, which is 1/side.) About 1–1.8 for a sharp board, 0.4–0.6 blurred by a Gaussian of 1 px."""
    if len(points) < 3:
        return 0.0
    image_area = cv2.contourArea(cv2.convexHull(points.astype(np.float32)))
    board_area = cv2.contourArea(cv2.convexHull(squares.astype(np.float32)))
    if board_area <= 0 or image_area <= 0:
        return sharpness(gray, points)
    side = np.sqrt(image_area / board_area)
    return sharpness(gray, points) * float(np.sqrt(side / REFERENCE_SQUARE_PX))


#: A photo whose grey levels span less than this (p98 − p2) is flat: no sharpness is measured in it.
FLAT_RANGE = 20.0


def frame_sharpness(gray: np.ndarray) -> float | None:
    """:func:`sharpness` of the whole photo (uint8 (H,W)); None for a flat one (:data:`FLAT_RANGE`)."""
    lo, hi = np.percentile(gray, [2, 98])
    if hi - lo < FLAT_RANGE:
        return None
    h, w = gray.shape
    return sharpness(gray, np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=np.float64))


def board_pose(object_points: np.ndarray, image_points: np.ndarray, K: np.ndarray,
               dist: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """``(R_cb (3,3), t_cb (3,) m, RMS px)`` of a planar board from its corners: ``object_points`` (N,3)
    m on z = 0, ``image_points`` (N,2) px, distortion ``dist`` (OpenCV order) or None. IPPE gives the
    start, Levenberg–Marquardt (``cv2.solvePnPRefineLM``) the final pose; the RMS is over the corners."""
    obj = np.ascontiguousarray(object_points, dtype=np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(image_points, dtype=np.float64).reshape(-1, 1, 2)
    dist = np.zeros(5) if dist is None else np.asarray(dist, dtype=np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    projected, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(((projected.reshape(-1, 2) - img.reshape(-1, 2)) ** 2).sum(axis=1).mean()))
    return cv2.Rodrigues(rvec)[0], tvec.ravel(), rms


def view_angle_deg(R_cb: np.ndarray, t_cb: np.ndarray, centre: np.ndarray) -> float:
    """Angle (degrees) between the ray from the camera to the board point ``centre`` (3,) m and the
    board's normal: 0 looking straight down on the board, 90 along its plane."""
    ray = R_cb @ centre + t_cb
    normal = R_cb[:, 2]
    cos = abs(float(normal @ ray)) / max(float(np.linalg.norm(ray)), 1e-12)
    return float(np.degrees(np.arccos(np.clip(cos, 0.0, 1.0))))


def board_centre(spec: BoardSpec) -> np.ndarray:
    """(3,) the centre of the square grid, board metres."""
    cols, rows = spec.squares
    return np.array([cols, rows, 0.0]) * spec.square_mm / 2000.0


def corner_problem(corners: Corners, limits: DetectLimits) -> str:
    """Why the corners of a photo are not enough to label it; '' when they are."""
    if len(corners.ids) == 0:
        blurred = corners.sharpness is not None and corners.sharpness < limits.min_sharpness / 2
        hint = f"; the photo looks blurred: sharpness {corners.sharpness:.3f} of the whole photo" if blurred else ""
        return (f"no board corner found ({corners.markers} marker(s) seen: too blurred, or a board with other "
                f"squares than the board file's?{hint})" if corners.markers else f"no board found (no marker seen{hint})")
    if len(corners.ids) < limits.min_corners:
        return f"too few corners: {len(corners.ids)} found, at least {limits.min_corners} needed (board hidden or cut off?)"
    if corners.width < limits.min_width_squares:
        return (f"too few corners: the {len(corners.ids)} corners found lie along one line of the board "
                "(most of it hidden or cut off?)")
    if corners.sharpness < limits.min_sharpness:
        return (f"too blurred: sharpness {corners.sharpness:.3f}, at least {limits.min_sharpness:.3f} needed "
                "(hold the camera still, focus on the board)")
    return ""


def pose_problem(R_cb: np.ndarray, t_cb: np.ndarray, rms_px: float, spec: BoardSpec, limits: DetectLimits) -> str:
    """Why a board pose is not good enough to label its photo; '' when it is."""
    angle = view_angle_deg(R_cb, t_cb, board_centre(spec))
    if angle > limits.max_angle_deg:
        return (f"too oblique: the view is {angle:.0f}° from the board's normal, at most {limits.max_angle_deg:.0f}° "
                "(photograph from higher up)")
    if rms_px > limits.max_rms_px:
        return (f"the board's pose does not fit its corners: reprojection RMS {rms_px:.2f} px, at most "
                f"{limits.max_rms_px:.2f} px (blur, a bent page or a wrong camera)")
    return ""


#: Dictionaries tried on a photo without a board of the board file's dictionary (a hint for the error).
COMMON_DICTIONARIES = ("DICT_4X4_1000", "DICT_5X5_1000", "DICT_6X6_1000", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL",
                       "DICT_APRILTAG_36h11")


def other_dictionary(rgb: np.ndarray, own: str, min_markers: int = 4) -> str | None:
    """The first of :data:`COMMON_DICTIONARIES` (other than the family of ``own``) of which at least
    ``min_markers`` markers show in the photo, or None."""
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    own_family = own.rsplit("_", 1)[0]
    for name in COMMON_DICTIONARIES:
        if name.rsplit("_", 1)[0] == own_family or name == own:
            continue
        detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)))
        _, ids, _ = detector.detectMarkers(gray)
        if ids is not None and len(ids) >= min_markers:
            return name
    return None
