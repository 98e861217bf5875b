"""The data checker's checks shared by the layouts: geometry, files, and the per-annotation checker."""
from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from singleshot6d.data.sample import read_mask, read_rgb
from singleshot6d.geometry import Mesh, diameter, load_mesh, project, solve_pnp, solve_pnp_batch
from singleshot6d.core.raster import render_mask

from singleshot6d.data.check.report import CheckLimits, CheckReport, ERROR, WARNING


# ---------------------------------------------------------------------------- pure geometry checks
def _corner_orders() -> np.ndarray:
    """(96, 9) candidate orders σ: stored point k is control point σ[k]. The 48 symmetries of a box's
    corner labelling (axis permutations × axis flips) with the centroid first, then the same with
    the centroid stored last. Row 0 is the identity (control-point order of docs/method.md)."""
    orders = []
    for centroid_last in (False, True):
        for perm in itertools.permutations(range(3)):
            for flips in itertools.product((0, 1), repeat=3):
                corners = []
                for c in range(8):
                    bits = [(c >> 2) & 1, (c >> 1) & 1, c & 1]
                    new = [bits[perm[i]] ^ flips[i] for i in range(3)]
                    corners.append(1 + (new[0] << 2 | new[1] << 1 | new[2]))
                orders.append(corners + [0] if centroid_last else [0] + corners)
    return np.array(orders, dtype=np.int64)


CORNER_ORDERS = _corner_orders()


def pnp_residual(object_points: np.ndarray, image_points: np.ndarray, K: np.ndarray):
    """PnP of (9,3)/(9,2) correspondences and the mean reprojection error in px.

    Returns ``(residual_px, R, t, reason)``; a failed solve has residual inf and a reason.
    """
    result = solve_pnp(object_points, image_points, K)
    if not result.ok:
        return float("inf"), None, None, result.reason
    R, t = result
    error = np.linalg.norm(project(object_points, K, R, t) - image_points, axis=1).mean()
    return float(error), R, t, ""


def pnp_residuals(object_points: np.ndarray, image_points: np.ndarray, K: np.ndarray) -> list[tuple]:
    """:func:`pnp_residual` of n problems at once (``object_points`` (n,9,3), ``image_points`` (n,9,2),
    ``K`` (3,3) or (n,3,3)) by one :func:`~singleshot6d.geometry.solve_pnp_batch`: the PnP the
    LINEMOD reader needs anyway, so training's data check can hand the poses on to the records."""
    n = len(object_points)
    if n == 0:
        return []
    results = solve_pnp_batch(object_points, image_points, K)
    Ks = np.broadcast_to(np.asarray(K, dtype=np.float64), (n, 3, 3))
    R = np.stack([r.R for r in results])
    t = np.stack([r.t for r in results])
    errors = np.linalg.norm(project(object_points, Ks, R, t) - image_points, axis=-1).mean(axis=-1)
    return [(float(e), Ri, ti, "") if r.ok else (float("inf"), None, None, r.reason)
            for r, e, Ri, ti in zip(results, errors, R, t)]


def pose_distances(R_a: np.ndarray, t_a: np.ndarray, R_b: np.ndarray, t_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How far every pose a_i lies from every pose b_j: ``(angle_deg (na,nb), shift (na,nb))``, the
    angle of the relative rotation ``R_a R_bᵀ`` in degrees and ``‖t_a − t_b‖`` as a fraction of the
    larger distance ``max(‖t_a‖, ‖t_b‖)``. ``R`` (n,3,3), ``t`` (n,3) metres (camera poses of one object)."""
    R_a, R_b = np.asarray(R_a, dtype=np.float64), np.asarray(R_b, dtype=np.float64)
    t_a, t_b = np.asarray(t_a, dtype=np.float64), np.asarray(t_b, dtype=np.float64)
    trace = R_a.reshape(-1, 9) @ R_b.reshape(-1, 9).T  # tr(R_a R_bᵀ)
    angle = np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))
    d2 = (t_a**2).sum(1)[:, None] + (t_b**2).sum(1)[None, :] - 2.0 * t_a @ t_b.T
    scale = np.maximum(np.linalg.norm(t_a, axis=1)[:, None], np.linalg.norm(t_b, axis=1)[None, :])
    return angle, np.sqrt(np.maximum(d2, 0.0)) / np.maximum(scale, 1e-12)


def normalisation_problem(coords: np.ndarray, size: tuple[int, int]) -> str:
    """Why label coordinates (9,2) look like pixels rather than normalised values; '' when plausible."""
    top = float(np.abs(coords).max())
    if top > 4:
        return (f"coordinates up to {top:.4g}: label points must be normalised by the image "
                f"size ({size[0]}x{size[1]}), these look like pixels")
    return ""


def residual_summary(residuals: list[float]) -> str:
    """The reprojection-residual statistic of a report: median and 95th percentile over the labels
    (a plausible but wrong camera raises it above the labels' rounding error)."""
    finite = np.asarray([r for r in residuals if np.isfinite(r)], dtype=np.float64)
    if not len(finite):
        return ""
    return (f"median {np.median(finite):.2f} px, 95th percentile {np.percentile(finite, 95):.2f} px over "
            f"{len(finite)} label(s)")


def fitting_corner_orders(cp: np.ndarray, points: np.ndarray, K: np.ndarray, fit_px: float) -> list[tuple[int, float]]:
    """Alternative orders (row indices of :data:`CORNER_ORDERS`, identity excluded) under which the
    labelled ``points`` (9,2) fit the control points ``cp`` (9,3) with a PnP residual below
    ``fit_px``, best first, as ``(index, residual_px)``.

    For a mesh whose origin is its box centre, the three half-turns about the box axes map the box
    onto itself, so a wrong order usually has four equally exact repairs; only the silhouette tells
    them apart.
    """
    fits = []
    for i in range(1, len(CORNER_ORDERS)):
        residual = pnp_residual(cp[CORNER_ORDERS[i]], points, K)[0]
        if residual < fit_px:
            fits.append((i, residual))
    return sorted(fits, key=lambda f: f[1])


def repair_index(order_index: int) -> list[int]:
    """Index list ``index`` with ``fixed = stored[index]`` (as docs/method.md, "Data layouts" writes the Occlusion fix)."""
    return [int(i) for i in np.argsort(CORNER_ORDERS[order_index])]


def binary_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two bool masks of the same shape (1.0 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def intrinsics_problems(K: np.ndarray, size: tuple[int, int]) -> list[str]:
    """Reasons why ``K`` (3,3) cannot belong to an image of ``size`` (W,H); empty when plausible."""
    width, height = size
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    problems = []
    if not (np.isfinite(K).all() and fx > 0 and fy > 0):
        problems.append(f"focal lengths fx={fx:.6g}, fy={fy:.6g} must be finite and positive")
    if not (0 <= cx <= width and 0 <= cy <= height):
        problems.append(f"principal point ({cx:.1f}, {cy:.1f}) lies outside the {width}x{height} image "
                        f"(intrinsics of another image size?)")
    return problems


def diameter_problem(diameter_m: float, limits: CheckLimits, expected_unit: str) -> str:
    """Why a mesh diameter (after the layout's scale) looks like a wrong unit; '' when plausible."""
    lo, hi = limits.diameter_m
    if diameter_m > hi:
        guess = "millimetres" if diameter_m < hi * 1000 else "a unit even smaller than millimetres"
        return (f"mesh diameter {diameter_m:.4g} m is implausibly large: the mesh looks like it is in {guess} "
                f"where the layout expects {expected_unit}")
    if diameter_m < lo:
        return (f"mesh diameter {diameter_m:.4g} m is implausibly small: the mesh looks like it is in metres "
                f"where the layout expects {expected_unit}" if expected_unit == "millimetres" else
                f"mesh diameter {diameter_m:.4g} m is implausibly small (expected {lo}–{hi} m)")
    return ""


def translation_problem(t: np.ndarray, diameter_m: float, limits: CheckLimits) -> str:
    """Why a translation (3,) metres looks wrong for an object of ``diameter_m``; '' when plausible."""
    distance = float(np.linalg.norm(t))
    if distance > limits.max_translation_m:
        return (f"translation {distance:.4g} m is implausibly far (limit {limits.max_translation_m} m): "
                "a unit error (mesh or translation in millimetres where metres are expected?)")
    if t[2] < diameter_m / 2:
        return (f"translation z = {t[2]:.4g} m puts the camera inside the object (diameter {diameter_m:.4g} m): "
                "a unit error (metres where millimetres are expected?)")
    return ""


# ------------------------------------------------------------------------------------ file checks
def _check_image_file(report: CheckReport, path: Path) -> np.ndarray | None:
    """Read an image (RGB) or record why it cannot be read; also spots truncated JPEG/PNG files."""
    if not path.is_file():
        report.add(ERROR, "missing-image", "image file not found", path)
        return None
    try:
        image = read_rgb(path)
    except (OSError, ValueError):
        report.add(ERROR, "unreadable-image", "cannot decode the image (corrupt, or not an image file)", path)
        return None
    truncated = _truncation(path)
    if truncated:
        report.add(ERROR, "unreadable-image", truncated, path)
    return image


def _truncation(path: Path) -> str:
    """A message when a JPEG lacks its end marker or a PNG its IEND chunk (a cut-off copy)."""
    with open(path, "rb") as f:
        f.seek(0, 2)
        f.seek(max(0, f.tell() - 16))
        tail = f.read()
    suffix = path.suffix.lower()
    if suffix in (".jpg", ".jpeg") and b"\xff\xd9" not in tail:
        return "JPEG file is truncated (no end-of-image marker): the copy was cut off"
    if suffix == ".png" and b"IEND" not in tail:
        return "PNG file is truncated (no IEND chunk): the copy was cut off"
    return ""


def _check_mask_file(report: CheckReport, path: Path, shape: tuple[int, int] | None) -> np.ndarray | None:
    if not path.is_file():
        report.add(ERROR, "missing-mask", "mask file not found", path)
        return None
    try:
        return read_mask(path, shape)
    except (OSError, ValueError) as err:
        report.add(ERROR, "unreadable-mask", str(err), path)
        return None


def _check_mesh(report: CheckReport, path: Path, scale: float, expected_unit: str, limits: CheckLimits) -> Mesh | None:
    if not path.is_file():
        report.add(ERROR, "missing-mesh", f"mesh file not found (expected {expected_unit})", path)
        return None
    try:
        with warnings.catch_warnings():  # the unit is reported below, as a finding
            warnings.simplefilter("ignore")
            mesh = load_mesh(path, scale=scale)
    except (OSError, ValueError) as err:
        report.add(ERROR, "unreadable-mesh", str(err), path)
        return None
    d = diameter(mesh.vertices)
    problem = diameter_problem(d, limits, expected_unit)
    if problem:
        report.add(ERROR, "mesh-units", problem, path)
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    offset = float(np.linalg.norm((lo + hi) / 2))
    if d > 0 and offset > limits.origin_offset * d:
        report.add(WARNING, "mesh-origin",
                   f"model origin is {offset:.4g} m from the centre of its box ({offset / d:.2f} × diameter): "
                   "control point 0 (the 'centroid') will not lie on the object; centre the mesh", path)
    return mesh


# ------------------------------------------------------------------------------- annotation check
@dataclass
class _Model:
    """What the checks need of one object: mesh arrays and control points in metres."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    cp: np.ndarray
    diameter: float
    order_hint: int | None = None  # the corner order found for earlier labels of this object


@dataclass
class _Overlay:
    """What is needed to draw one frame later: the image, per annotation the labelled points and
    the control points reprojected with the pose (each (9,2) px or None), the mask files, and the
    codes of the frame's findings."""

    image_path: Path
    name: str
    labels: list[np.ndarray] = field(default_factory=list)
    reprojected: list[np.ndarray] = field(default_factory=list)
    mask_paths: list[Path] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    split: str = ""  # "train", "test" (test and validation images) or "" (in no list): for near-duplicates


class _Checker:
    def __init__(self, report: CheckReport, limits: CheckLimits):
        self.report = report
        self.limits = limits
        self.frames: list[_Overlay] = []
        self._checked_cameras: set[tuple] = set()
        self.residuals: list[float] = []  # PnP reprojection residual (px) of every labelled annotation
        self.poses: list[tuple[str, str, str, np.ndarray, np.ndarray]] = []  # (split, object, image, R, t)

    def camera(self, K: np.ndarray, size: tuple[int, int], where: str | Path) -> bool:
        """Checks intrinsics against the image size once per distinct (K, size); False when unusable."""
        key = (K.tobytes(), tuple(size))
        if key not in self._checked_cameras:
            self._checked_cameras.add(key)
            for p in intrinsics_problems(K, size):
                self.report.add(ERROR, "intrinsics", p, where)
        return bool(np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0)

    def annotation(self, frame: _Overlay, model: _Model, K: np.ndarray, size: tuple[int, int],
                   where: str | Path, line: int | None, points: np.ndarray | None = None,
                   R: np.ndarray | None = None, t: np.ndarray | None = None,
                   mask: np.ndarray | None = None, full_mask: bool = True, pose: tuple | None = None) -> None:
        """Checks one object annotation: labelled ``points`` (9,2) px (LINEMOD: pose by PnP) or a
        pose ``R``, ``t`` metres (BOP), against the mesh, the intrinsics and the mask. ``pose``: the
        ``(residual_px, R, t, reason)`` of :func:`pnp_residuals` when the PnP of ``points`` is done."""
        report, limits = self.report, self.limits
        report.annotations += 1
        before = len(report.findings)
        width, height = size
        if points is not None:
            residual, R, t, reason = pose if pose is not None else pnp_residual(model.cp, points, K)
            self.residuals.append(residual)
            diagonal = float(np.linalg.norm(points[1:].max(axis=0) - points[1:].min(axis=0)))
            if R is None:
                report.add(ERROR, "pnp-failed", f"PnP of the 9 labelled points failed: {reason}", where, line)
            elif residual > min(limits.residual_warning_px, limits.residual_relative * diagonal):
                R, t = self._points_misfit(model, K, size, points, residual, R, t, mask, where, line)
            centre = points[0]
        else:
            if abs(np.linalg.det(R) - 1) > 1e-3 or np.abs(R.T @ R - np.eye(3)).max() > 1e-3:
                report.add(ERROR, "rotation-invalid",
                           f"cam_R_m2c is not a rotation matrix (det {np.linalg.det(R):.4g})", where, line)
            centre = project(np.zeros((1, 3)), K, R, t)[0] if t[2] > 0 else np.array([np.inf, np.inf])
        if R is not None:
            problem = translation_problem(t, model.diameter, limits)
            if problem:
                report.add(ERROR, "translation-units", problem, where, line)
        if not (0 <= centre[0] < width and 0 <= centre[1] < height):
            report.add(ERROR, "off-image",
                       f"the object centre projects to ({centre[0]:.1f}, {centre[1]:.1f}) px, outside the "
                       f"{width}x{height} image (fx {K[0, 0]:.1f}, fy {K[1, 1]:.1f}, cx {K[0, 2]:.1f}, "
                       f"cy {K[1, 2]:.1f}): wrong intrinsics or pose?", where, line)
        reprojected = None
        if R is not None and t[2] > 0:
            if frame.split:
                self.poses.append((frame.split, model.name, str(frame.image_path), R, t))
            reprojected = project(model.cp, K, R, t)
            if mask is not None and mask.any():
                self._mask(model, K, R, t, size, mask, full_mask, where, line)
            elif mask is not None:
                report.add(WARNING, "empty-mask", "the mask is empty", where, line)
        frame.labels.append(points if points is not None else reprojected)
        frame.reprojected.append(reprojected if points is not None else None)
        frame.problems += [f.code for f in report.findings[before:]]

    def _points_misfit(self, model, K, size, points, residual, R, t, mask, where, line):
        """Labelled points that fit the mesh badly: a wrong corner order (named, with its repair),
        points that fit no order (error), or merely imprecise labels (warning). Returns the pose."""
        report, limits = self.report, self.limits
        fits = []
        if model.order_hint is not None:  # the order found for earlier labels of this object
            hinted = pnp_residual(model.cp[CORNER_ORDERS[model.order_hint]], points, K)[0]
            if hinted < min(limits.order_fit_px, residual / 5):
                fits = [(model.order_hint, hinted)]
        if not fits:
            fits = [f for f in fitting_corner_orders(model.cp, points, K, limits.order_fit_px) if f[1] < residual / 5]
        if fits:
            poses = {i: pnp_residual(model.cp[CORNER_ORDERS[i]], points, K)[1:3] for i, _ in fits}
            ambiguity = ""
            if len(fits) > 1 and mask is not None and mask.any():
                ious = {i: binary_iou(render_mask(model.vertices, model.faces, K, *poses[i], size), mask) for i, _ in fits}
                fits.sort(key=lambda f: -ious[f[0]])
                ambiguity = f"; of the {len(fits)} orders that fit, this one matches the mask best (IoU {ious[fits[0][0]]:.2f})"
            elif len(fits) > 1:
                ambiguity = (f"; {len(fits) - 1} other order(s) fit as well (the box is symmetric), e.g. "
                             f"{CORNER_ORDERS[fits[1][0]].tolist()}: look at the overlays")
            index, alt = fits[0]
            model.order_hint = index
            report.add(ERROR, "corner-order",
                       f"the 9 points do not fit the mesh of {model.name!r} in the stated order (PnP residual "
                       f"{residual:.1f} px) but fit order {CORNER_ORDERS[index].tolist()} ({alt:.2f} px): reorder "
                       f"the points with fixed = stored[{repair_index(index)}]{ambiguity}", where, line)
            return poses[index]
        if residual > limits.residual_error_px:
            report.add(ERROR, "points-mismatch",
                       f"the 9 points do not fit the mesh of {model.name!r} with these intrinsics: PnP reprojection "
                       f"error {residual:.1f} px (limit {limits.residual_error_px} px), and no other corner order "
                       "fits; wrong mesh, wrong intrinsics or points normalised by another image size?", where, line)
        else:
            report.add(WARNING, "points-residual",
                       f"PnP reprojection error of the 9 points is {residual:.1f} px: imprecise labels?", where, line)
        return R, t

    def _mask(self, model, K, R, t, size, mask, full_mask, where, line) -> None:
        rendered = render_mask(model.vertices, model.faces, K, R, t, size)
        if full_mask:
            score, what = binary_iou(rendered, mask), "IoU of the mesh silhouette with the mask"
        else:  # a visible mask lies inside the full silhouette, however occluded
            score, what = float(np.logical_and(rendered, mask).sum() / mask.sum()), "share of the visible mask inside the mesh silhouette"
        if score < self.limits.mask_iou_error:
            self.report.add(ERROR, "pose-mask",
                            f"the pose does not match the mask: {what} is {score:.2f} (limit "
                            f"{self.limits.mask_iou_error}); wrong pose, mesh, intrinsics or mask file?", where, line)
        elif score < self.limits.mask_iou_warning:
            self.report.add(WARNING, "pose-mask",
                            f"the pose matches the mask only roughly: {what} is {score:.2f}", where, line)

    def near_duplicates(self) -> str:
        """Flags each test image whose object pose nearly repeats that of a training image of the same
        object (:func:`near_duplicate_twins`): one warning per test image, naming its training twin.
        Returns the summary line ('' without both training and test poses)."""
        limits, report = self.limits, self.report
        flagged: dict[str, str] = {}
        tested: set[str] = set()
        sides: dict[tuple[str, str], list] = {}
        for pose in self.poses:
            sides.setdefault((pose[1], pose[0]), []).append(pose)
        for name in dict.fromkeys(p[1] for p in self.poses):
            train, test = sides.get((name, "train"), []), sides.get((name, "test"), [])
            if not train or not test:
                continue
            tested.update(p[2] for p in test)
            twins, angles, shifts = near_duplicate_twins(
                np.stack([p[3] for p in test]), np.stack([p[4] for p in test]),
                np.stack([p[3] for p in train]), np.stack([p[4] for p in train]),
                limits.duplicate_angle_deg, limits.duplicate_translation)
            for k in np.flatnonzero(twins >= 0):
                image = test[k][2]
                if image in flagged:
                    continue
                twin = train[twins[k]][2]
                flagged[image] = twin
                report.add(WARNING, "near-duplicate",
                           f"nearly duplicates the training image {twin}: {name!r} is posed within "
                           f"{angles[k]:.1f}° and {100 * shifts[k]:.1f} % of its distance (limits "
                           f"{limits.duplicate_angle_deg:g}°, {100 * limits.duplicate_translation:g} %), so it "
                           "tests little that training has not seen", image)
        if not tested:
            return ""
        return (f"{len(flagged)} of {len(tested)} test image(s) nearly duplicate a training image (pose within "
                f"{limits.duplicate_angle_deg:g}° and {100 * limits.duplicate_translation:g} % of the distance)")


def near_duplicate_twins(R_test: np.ndarray, t_test: np.ndarray, R_train: np.ndarray, t_train: np.ndarray,
                         angle_deg: float, translation: float, block: int = 1024):
    """For each test pose (R (n,3,3), t (n,3) m), the nearest training pose (by rotation) within
    ``angle_deg`` and ``translation`` × distance (:func:`pose_distances`): ``(twin (n,) index, −1
    where none, angle_deg (n,), shift (n,))``. Vectorised in blocks of ``block`` test poses."""
    n = len(R_test)
    twins, angles, shifts = np.full(n, -1), np.full(n, np.inf), np.full(n, np.inf)
    for start in range(0, n, block):
        angle, shift = pose_distances(R_test[start:start + block], t_test[start:start + block], R_train, t_train)
        close = (angle <= angle_deg) & (shift <= translation)
        best = np.where(close, angle, np.inf).argmin(axis=1)
        rows = np.arange(len(best))
        hit = close[rows, best]
        twins[start:start + block] = np.where(hit, best, -1)
        angles[start:start + block] = angle[rows, best]
        shifts[start:start + block] = shift[rows, best]
    return twins, angles, shifts
