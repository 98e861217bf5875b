"""Dataset checker: find what is wrong with a LINEMOD- or BOP-layout dataset before training on it.

``python -m singleshot6d.data.check ROOT [--layout linemod|bop|auto] [--out DIR] [--samples N]
[--camera FX,FY,CX,CY | --camera camera.json]``

Reports, each with the file (and line where there is one):

* missing or unreadable images, masks, label files, meshes, list and JSON files;
* malformed label lines (21 numbers, an integer class, finite values, normalised coordinates);
* labels that do not fit the mesh: LINEMOD labels are solved by PnP with the mesh's control points
  and reprojected (the residual in px); when the stated order fits badly, the 95 other corner
  orderings a box admits (axis swaps and flips, centroid first or last) are tried and the one that
  fits is named, with the index list that repairs it;
* poses that do not fit the mask (IoU of the mesh silhouette under the pose with the mask);
* units that look wrong: mesh diameters outside 1 mm – 10 m (mm where m is expected and vice versa),
  translations beyond 20 m or inside the object;
* intrinsics that do not fit the images: principal point outside the image, object centre
  projected outside the image.

Errors make training fail or learn nothing; warnings are worth a look. Exit status 1 when there is
at least one error. Overlays of a sample of frames (label cuboid green, the mesh's control points
reprojected with the recovered/stored pose blue, mask outline white) are written to ``--out``.
"""
from __future__ import annotations

import argparse
import itertools
import json
import sys
import warnings
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from singleshot6d.camera import load_camera
from singleshot6d.data import bop as bop_reader
from singleshot6d.data import linemod as linemod_reader
from singleshot6d.data.sample import image_size as read_image_size
from singleshot6d.data.sample import read_mask, read_rgb
from singleshot6d.data.linemod import LABEL_RANGES, OCCLUSION_ORDER, mask_name
from singleshot6d.model.head import label_points
from singleshot6d.geometry import (
    LINEMOD_K,
    PLAUSIBLE_DIAMETER_M,
    Mesh,
    camera_matrix,
    control_points,
    diameter,
    load_mesh,
    project,
    solve_pnp,
)
from singleshot6d.raster import render_mask

ERROR, WARNING = "error", "warning"
LAYOUTS = ("auto", "linemod", "bop")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


# ----------------------------------------------------------------------------------------- report
@dataclass(frozen=True)
class Finding:
    """One problem: ``severity`` error|warning, a short ``code`` (e.g. ``corner-order``), the
    ``message``, and where: ``path`` and, for text files, the 1-based ``line``."""

    severity: str
    code: str
    message: str
    path: str = ""
    line: int | None = None

    def __str__(self) -> str:
        where = self.path + (f":{self.line}" if self.line is not None else "")
        return f"{where}: [{self.code}] {self.message}" if where else f"[{self.code}] {self.message}"


@dataclass
class CheckReport:
    """All findings of one run, with counts of what was looked at."""

    root: str
    layout: str = ""
    findings: list[Finding] = field(default_factory=list)
    frames: int = 0
    annotations: int = 0
    objects: list[str] = field(default_factory=list)
    overlays: list[str] = field(default_factory=list)
    camera: str = ""  # where the LINEMOD layout's intrinsics came from
    replaced: str = ""  # note when an earlier report in the output folder was replaced

    def add(self, severity: str, code: str, message: str, path: str | Path = "", line: int | None = None) -> None:
        self.findings.append(Finding(severity, code, message, str(path), line))

    @property
    def errors(self) -> list[Finding]:
        return [f for f in self.findings if f.severity == ERROR]

    @property
    def warnings(self) -> list[Finding]:
        return [f for f in self.findings if f.severity == WARNING]

    @property
    def ok(self) -> bool:
        return not self.errors

    def codes(self, severity: str | None = None) -> Counter:
        """Number of findings per code (of one severity, or all)."""
        return Counter(f.code for f in self.findings if severity is None or f.severity == severity)

    def format(self, max_per_code: int = 10) -> str:
        """ERRORS, WARNINGS (at most ``max_per_code`` lines per code, then a count) and a SUMMARY."""
        lines = []
        for title, items in (("ERRORS", self.errors), ("WARNINGS", self.warnings)):
            if not items:
                continue
            lines.append(f"{title} ({len(items)})")
            shown = Counter()
            for f in items:
                shown[f.code] += 1
                if shown[f.code] <= max_per_code:
                    lines.append(f"  {f}")
            for code, n in shown.items():
                if n > max_per_code:
                    lines.append(f"  … and {n - max_per_code} more [{code}] (all in report.txt)")
            lines.append("")
        lines.append("SUMMARY")
        lines.append(f"  root: {self.root} (layout {self.layout or 'unknown'})")
        lines.append(f"  checked: {len(self.objects)} object(s) {', '.join(self.objects)}; "
                     f"{self.frames} image(s), {self.annotations} annotation(s)")
        if self.camera:
            lines.append(f"  intrinsics: {self.camera}")
        for title, severity in (("errors", ERROR), ("warnings", WARNING)):
            counts = self.codes(severity)
            detail = ", ".join(f"{c} {n}" for c, n in sorted(counts.items()))
            lines.append(f"  {title}: {sum(counts.values())}" + (f" ({detail})" if detail else ""))
        if self.overlays:
            lines.append(f"  overlays: {len(self.overlays)} PNG(s) in {Path(self.overlays[0]).parent}")
        if self.replaced:
            lines.append(f"  note: {self.replaced}")
        lines.append("  result: " + ("OK" if self.ok else "FAILED (fix the errors above)"))
        return "\n".join(lines)

    def write(self, out: str | Path) -> None:
        """``report.txt`` (every finding) and ``report.json`` in ``out``."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "report.txt").write_text(self.format(max_per_code=10**9) + "\n")
        data = {"root": self.root, "layout": self.layout, "frames": self.frames, "annotations": self.annotations,
                "objects": self.objects, "ok": self.ok, "findings": [asdict(f) for f in self.findings]}
        (out / "report.json").write_text(json.dumps(data, indent=1))


@dataclass(frozen=True)
class CheckLimits:
    """Thresholds of the checks (pixels of the original image, metres)."""

    residual_warning_px: float = 2.0  # mean PnP reprojection error of the 9 labelled points
    residual_error_px: float = 5.0
    residual_relative: float = 0.05  # … or this fraction of the diagonal of the corners' 2D box
    order_fit_px: float = 2.0  # an alternative corner order "fits" below this residual
    mask_iou_warning: float = 0.7  # IoU of the mesh silhouette under the pose with the mask
    mask_iou_error: float = 0.5
    max_translation_m: float = 20.0
    diameter_m: tuple[float, float] = PLAUSIBLE_DIAMETER_M
    range_tolerance_px: float = 2.0  # label x_range / y_range against the box of the 8 corners
    origin_offset: float = 0.5  # model origin farther than this × diameter from the box centre


# ---------------------------------------------------------------------------- pure geometry checks
def _corner_orders() -> np.ndarray:
    """(96, 9) candidate orders σ: stored point k is control point σ[k]. The 48 symmetries of a box's
    corner labelling (axis permutations × axis flips) with the centroid first, then the same with
    the centroid stored last. Row 0 is the identity (DESIGN order)."""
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
    """Index list ``index`` with ``fixed = stored[index]`` (as DESIGN §3.1 writes the Occlusion fix)."""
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


class _Checker:
    def __init__(self, report: CheckReport, limits: CheckLimits):
        self.report = report
        self.limits = limits
        self.frames: list[_Overlay] = []
        self._checked_cameras: set[tuple] = set()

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
                   mask: np.ndarray | None = None, full_mask: bool = True) -> None:
        """Checks one object annotation: labelled ``points`` (9,2) px (LINEMOD: pose by PnP) or a
        pose ``R``, ``t`` metres (BOP), against the mesh, the intrinsics and the mask."""
        report, limits = self.report, self.limits
        report.annotations += 1
        before = len(report.findings)
        width, height = size
        if points is not None:
            residual, R, t, reason = pnp_residual(model.cp, points, K)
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


# -------------------------------------------------------------------------------------- LINEMOD
def _linemod_objects(root: Path) -> tuple[Path, list[str]]:
    """(LINEMOD root, object folder names): ``root`` is the LINEMOD folder or one object's folder."""
    if (root / "JPEGImages").is_dir() or (root / "labels").is_dir():
        return root.parent, [root.name]
    names = sorted(p.name for p in root.iterdir() if p.is_dir() and ((p / "JPEGImages").is_dir() or (p / "labels").is_dir()))
    return root, names


def linemod_camera(lroot: Path) -> tuple[np.ndarray, str]:
    """The camera a LINEMOD folder is read with when none is given, and where it comes from: the
    ``K`` of a synthetic dataset's ``manifest.json`` beside the folder (as PoseDataModule reads it),
    else LINEMOD_K."""
    manifest = lroot.parent / "manifest.json"
    if manifest.is_file():
        try:
            return np.array(json.loads(manifest.read_text())["K"], dtype=np.float64).reshape(3, 3), str(manifest)
        except (ValueError, KeyError, TypeError):
            pass
    return LINEMOD_K, "the LINEMOD camera (pass --camera for another)"


def check_linemod(root: Path, report: CheckReport, limits: CheckLimits, K: np.ndarray | None) -> _Checker:
    """Checks a singleshotpose LINEMOD-layout folder (DESIGN §3.1), including an Occlusion split
    (``test_occlusion.txt`` + ``labels_occlusion/``). ``K`` default: :func:`linemod_camera`."""
    checker = _Checker(report, limits)
    lroot, names = _linemod_objects(root)
    K, report.camera = (K, "--camera") if K is not None else linemod_camera(lroot)
    if not names:
        report.add(ERROR, "layout", f"no object folder with JPEGImages/ and labels/ in {root}\n"
                   f"{linemod_reader.LAYOUT_HELP}", root)
        return checker
    models: dict[str, _Model | None] = {}
    for name in names:
        report.objects.append(name)
        mesh = _check_mesh(report, lroot / name / f"{name}.ply", 1.0, "metres", limits)
        models[name] = None if mesh is None else _Model(
            name, mesh.vertices, mesh.faces, control_points(mesh.vertices), diameter(mesh.vertices))
    for name in names:
        occlusion = _list_entries(report, lroot, name, OCCLUSION_LIST)
        excluded = {p.resolve() for p in occlusion}
        images = [p for p in _linemod_images(report, lroot, name, occlusion) if p.resolve() not in excluded]
        for image_path in tqdm(images, desc=f"check {name}", unit="img", leave=False):
            _check_linemod_frame(checker, lroot, name, image_path, models[name], K)
        if occlusion:
            classes = _stored_classes(lroot, names)
            for image_path in tqdm(occlusion, desc=f"check {name} occlusion", unit="img", leave=False):
                _check_occlusion_frame(checker, image_path, models, classes, K)
    return checker


#: The Occlusion split's list file (its labels live in ``labels_occlusion/``, DESIGN §3.1).
OCCLUSION_LIST = "test_occlusion"


def _stored_classes(lroot: Path, names: list[str]) -> dict[int, str]:
    """Class field of the Occlusion label files → object name: a synthetic dataset's manifest
    classes, else the LINEMOD class indices (ape 0 … phone 12) of the folders present."""
    manifest = lroot.parent / "manifest.json"
    if manifest.is_file():
        try:
            return {int(o["cls"]): str(o["name"]) for o in json.loads(manifest.read_text())["objects"]}
        except (ValueError, KeyError, TypeError):
            pass
    return {linemod_reader.LINEMOD_OBJECTS.index(n): n for n in names if n in linemod_reader.LINEMOD_OBJECTS}


def _list_entries(report: CheckReport, lroot: Path, name: str, split: str, required: bool = False) -> list[Path]:
    """Images of ``<name>/<split>.txt``, each entry resolved as the reader does; a missing image is
    an error with the list file and line."""
    list_file = lroot / name / f"{split}.txt"
    if not list_file.is_file():
        if required:
            report.add(ERROR, "missing-list", f"image list {split}.txt not found (the reader needs it)", list_file)
        return []
    entries = []
    for number, line in enumerate(list_file.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            entries.append(linemod_reader._resolve_image(lroot, name, line.strip(), list_file, number))
        except FileNotFoundError as err:
            report.add(ERROR, "missing-image", str(err).split(": ", 1)[-1], list_file, number)
    return entries


def _linemod_images(report: CheckReport, lroot: Path, name: str, other_lists: list[Path]) -> list[Path]:
    """Images of train.txt/test.txt and the images of JPEGImages/ in no list (``other_lists``: the
    entries of the other list files); a warning counts the latter."""
    folder = lroot / name
    listed = [p for split in ("train", "test") for p in _list_entries(report, lroot, name, split, required=True)]
    on_disk = sorted(p for p in (folder / "JPEGImages").glob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    seen = {p.resolve() for p in listed + other_lists}
    unlisted = [p for p in on_disk if p.resolve() not in seen]
    if unlisted and listed:
        report.add(WARNING, "unlisted-image", f"{len(unlisted)} image(s) of JPEGImages/ are in neither train.txt "
                   f"nor test.txt and will not be used (first: {unlisted[0].name})", folder / "JPEGImages")
    labels_dir = folder / "labels"
    stems = {p.stem for p in on_disk} | {p.stem for p in listed}
    orphans = sorted(p.name for p in labels_dir.glob("*.txt") if p.stem not in stems) if labels_dir.is_dir() else []
    if orphans:
        report.add(WARNING, "orphan-label", f"{len(orphans)} label file(s) without an image (first: {orphans[0]})", labels_dir)
    return list(dict.fromkeys(listed + unlisted))


def _check_occlusion_frame(checker: _Checker, image_path: Path, models: dict[str, _Model | None],
                           classes: dict[int, str], K: np.ndarray) -> None:
    """An Occlusion frame: several objects, points stored in the Occlusion order, no masks."""
    report = checker.report
    report.frames += 1
    image = _check_image_file(report, image_path)
    label_path = image_path.parent.parent / "labels_occlusion" / f"{image_path.stem}.txt"
    rows = _check_label_file(report, label_path)
    if rows is None or image is None:
        return
    size = (image.shape[1], image.shape[0])
    if not checker.camera(K, size, f"camera from {report.camera}"):
        return
    frame = _Overlay(image_path, f"{image_path.parent.parent.name}_occlusion")
    for line, row in rows:
        cls = int(row[0])
        name = classes.get(cls)
        if name is None:
            report.add(ERROR, "unknown-object", f"class {cls} is none of the known classes "
                       f"{ {c: n for c, n in sorted(classes.items())} }", label_path, line)
            continue
        if models.get(name) is None:
            report.add(WARNING, "unknown-object", f"class {cls} ({name}) has no object folder here: not checked",
                       label_path, line)
            continue
        points = _check_label_values(report, checker.limits, row, size, label_path, line)
        if points is not None:
            checker.annotation(frame, models[name], K, size, label_path, line, points=points[list(OCCLUSION_ORDER)])
    checker.frames.append(frame)


def _check_linemod_frame(checker: _Checker, lroot: Path, name: str, image_path: Path, model: _Model | None,
                         K: np.ndarray) -> None:
    report = checker.report
    report.frames += 1
    frame = _Overlay(image_path, name)
    image = _check_image_file(report, image_path)
    if image is not None:
        size = (image.shape[1], image.shape[0])
    else:
        try:
            size = read_image_size(image_path)
        except (OSError, ValueError):
            size = None
    label_path = image_path.parent.parent / "labels" / f"{image_path.stem}.txt"
    mask_path = lroot / name / "mask" / f"{mask_name(image_path.stem)}.png"
    mask = _check_mask_file(report, mask_path, None if size is None else (size[1], size[0]))
    frame.mask_paths.append(mask_path)
    rows = _check_label_file(report, label_path)
    if rows is None or size is None or model is None:
        return
    if not checker.camera(K, size, f"camera from {report.camera}"):
        return
    for line, row in rows:
        points = _check_label_values(report, checker.limits, row, size, label_path, line)
        if points is not None:
            checker.annotation(frame, model, K, size, label_path, line, points=points, mask=mask, full_mask=True)
    checker.frames.append(frame)


def _check_label_file(report: CheckReport, path: Path) -> list[tuple[int, np.ndarray]] | None:
    """(line number, 21 values) of each object line, parsed by the LINEMOD reader; None after an error."""
    if not path.is_file():
        report.add(ERROR, "missing-label", "label file not found", path)
        return None
    try:
        rows = linemod_reader.read_label_file(path)
    except ValueError as err:
        message = str(err)
        line = None
        prefix = f"{path}, line "
        if message.startswith(prefix):
            number, message = message[len(prefix):].split(": ", 1)
            line = int(number)
        report.add(ERROR, "malformed-label", message, path, line)
        return None
    numbers = [n for n, text in enumerate(path.read_text().splitlines(), start=1) if text.strip()]
    if not len(rows):
        report.add(WARNING, "empty-label", "label file has no object line", path)
    return list(zip(numbers, rows))


def _check_label_values(report: CheckReport, limits: CheckLimits, row: np.ndarray, size: tuple[int, int],
                        path: Path, line: int) -> np.ndarray | None:
    """(9,2) px of a parsed label row, after checking normalisation and the box ranges."""
    coords = label_points(row)
    if np.abs(coords).max() > 4:
        report.add(ERROR, "malformed-label",
                   f"coordinates up to {np.abs(coords).max():.4g}: label points must be normalised by the image "
                   f"size ({size[0]}x{size[1]}), these look like pixels", path, line)
        return None
    points = coords * np.array(size, dtype=np.float64)
    box = points[1:].max(axis=0) - points[1:].min(axis=0)
    ranges = row[LABEL_RANGES] * np.array(size, dtype=np.float64)
    if np.abs(box - ranges).max() > limits.range_tolerance_px:
        report.add(WARNING, "label-range",
                   f"x_range/y_range ({ranges[0]:.1f}, {ranges[1]:.1f}) px differ from the box of the 8 corners "
                   f"({box[0]:.1f}, {box[1]:.1f}) px", path, line)
    return points


# ------------------------------------------------------------------------------------------ BOP
def _load_json(report: CheckReport, path: Path):
    """Parsed JSON, or None after recording a missing/invalid file (with its line)."""
    if not path.is_file():
        report.add(ERROR, "missing-file", f"{path.name} not found\n{bop_reader.LAYOUT_HELP}", path)
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        report.add(ERROR, "malformed-json", f"invalid JSON: {err.msg} (column {err.colno})", path, err.lineno)
        return None


def _bop_splits(root: Path) -> list[Path]:
    """Folders of ``root`` that hold BOP scenes (digit-named folders with a scene_gt.json)."""
    return sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("models")
                  and any(s.is_dir() and s.name.isdigit() and (s / "scene_gt.json").is_file() for s in p.iterdir()))


def check_bop(root: Path, report: CheckReport, limits: CheckLimits) -> _Checker:
    """Checks a BOP-layout dataset (DESIGN §3.2): models in mm, per-image cam_K, poses in mm, masks."""
    checker = _Checker(report, limits)
    info_path = root / "models" / "models_info.json"
    info = _load_json(report, info_path) or {}
    models: dict[int, _Model | None] = {}
    splits = _bop_splits(root)
    if not splits:
        report.add(ERROR, "layout", f"no split folder with scenes (<split>/<scene:06d>/scene_gt.json) in {root}\n"
                   f"{bop_reader.LAYOUT_HELP}", root)
    for split in splits:
        for scene_dir in sorted(p for p in split.iterdir() if p.is_dir() and p.name.isdigit()):
            _check_bop_scene(checker, root, scene_dir, info, models)
    report.objects = [f"obj_{i:06d}" for i in sorted(models)]
    return checker


def _bop_model(checker: _Checker, root: Path, obj_id: int, info: dict, models: dict) -> _Model | None:
    if obj_id in models:
        return models[obj_id]
    report, limits = checker.report, checker.limits
    path = root / "models" / f"obj_{obj_id:06d}.ply"
    known = sorted(int(k) for k in info) if info else sorted(
        int(p.stem[4:]) for p in (root / "models").glob("obj_*.ply") if p.stem[4:].isdigit())
    model = None
    if str(obj_id) not in info and not path.is_file():
        report.add(ERROR, "unknown-object", f"obj_id {obj_id} has neither a mesh nor a models_info.json entry; "
                   f"known obj_ids: {known}", root / "models")
    else:
        mesh = _check_mesh(report, path, 0.001, "millimetres", limits)
        if mesh is not None:
            d = diameter(mesh.vertices)
            stated = info.get(str(obj_id), {}).get("diameter")
            if stated and abs(stated / 1000.0 - d) > 0.1 * d:
                report.add(WARNING, "diameter-mismatch",
                           f"models_info.json gives obj {obj_id} a diameter of {stated:.4g} mm, the mesh measures "
                           f"{d * 1000:.4g} mm (evaluation thresholds use the stated one)", root / "models" / "models_info.json")
            model = _Model(f"obj_{obj_id:06d}", mesh.vertices, mesh.faces, control_points(mesh.vertices), d)
    models[obj_id] = model
    return model


def _check_bop_scene(checker: _Checker, root: Path, scene_dir: Path, info: dict, models: dict) -> None:
    report = checker.report
    gt_path, cam_path = scene_dir / "scene_gt.json", scene_dir / "scene_camera.json"
    gts, cameras = _load_json(report, gt_path), _load_json(report, cam_path)
    if gts is None or cameras is None:
        return
    image_dir = next((scene_dir / d for d in bop_reader.IMAGE_DIRS if (scene_dir / d).is_dir()), None)
    if image_dir is None:
        report.add(ERROR, "missing-image", f"no image folder ({'|'.join(bop_reader.IMAGE_DIRS)}/) in the scene", scene_dir)
        return
    mask_dir = next((scene_dir / d for d in ("mask", "mask_visib") if (scene_dir / d).is_dir()), None)
    if mask_dir is None:
        report.add(WARNING, "no-masks", "no mask/ or mask_visib/ folder: poses are not compared with masks", scene_dir)
    split = scene_dir.parent.name
    for key in tqdm(sorted(gts, key=lambda k: int(k) if str(k).isdigit() else -1), desc=f"check {split}/{scene_dir.name}",
                    unit="img", leave=False):
        where = f"{gt_path}, image {key}"
        if not str(key).isdigit():
            report.add(ERROR, "malformed-json", f"image key {key!r} is not an integer", gt_path)
            continue
        im_id = int(key)
        report.frames += 1
        image_path = next((image_dir / f"{im_id:06d}{s}" for s in IMAGE_SUFFIXES if (image_dir / f"{im_id:06d}{s}").is_file()),
                          image_dir / f"{im_id:06d}.png")
        image = _check_image_file(report, image_path)
        if image is None:
            continue
        size = (image.shape[1], image.shape[0])
        if key not in cameras:
            report.add(ERROR, "missing-camera", f"image {key} has no entry in scene_camera.json", cam_path)
            continue
        try:
            K = bop_reader._matrix(cameras[key].get("cam_K"), (3, 3), f"image {key}, cam_K")
        except (ValueError, AttributeError) as err:
            report.add(ERROR, "malformed-camera", str(err), cam_path)
            continue
        if not checker.camera(K, size, f"{cam_path}, image {key}"):
            continue
        frame = _Overlay(image_path, f"{split}_{scene_dir.name}")
        entries = gts[key]
        if not isinstance(entries, list):
            report.add(ERROR, "malformed-pose", f"{where}: expected a list of objects, got {type(entries).__name__}", gt_path)
            continue
        for gt_index, gt in enumerate(entries):
            at = f"{where}, gt {gt_index}"
            try:
                obj_id = int(gt["obj_id"])
                R = bop_reader._matrix(gt.get("cam_R_m2c"), (3, 3), f"{at}, cam_R_m2c")
                t = bop_reader._matrix(gt.get("cam_t_m2c"), (3,), f"{at}, cam_t_m2c") / 1000.0
            except (KeyError, TypeError, ValueError, AttributeError) as err:
                report.add(ERROR, "malformed-pose", f"{at}: {err}" if isinstance(err, KeyError) else str(err), gt_path)
                continue
            model = _bop_model(checker, root, obj_id, info, models)
            if model is None:
                continue
            mask, full = None, True
            if mask_dir is not None:
                mask_path = mask_dir / f"{im_id:06d}_{gt_index:06d}.png"
                frame.mask_paths.append(mask_path)
                mask, full = _check_mask_file(report, mask_path, (size[1], size[0])), mask_dir.name == "mask"
            checker.annotation(frame, model, K, size, at, None, R=R, t=t, mask=mask, full_mask=full)
        checker.frames.append(frame)


# --------------------------------------------------------------------------------------- overlays
def write_overlays(frames: list[_Overlay], out: Path, samples: int, min_width: int = 480) -> list[str]:
    """Draw ``samples`` frames (frames with problems first, then evenly spaced ones) into ``out``:
    label cuboid green, mesh control points reprojected with the pose blue, mask outline white.
    Images narrower than ``min_width`` px are enlarged by an integer factor so the lines are visible."""
    from singleshot6d.viz import GT_COLOR, PRED_COLOR, draw_cuboid, save_png

    if samples <= 0 or not frames:
        return []
    bad = [f for f in frames if f.problems][: samples // 2]
    rest = [f for f in frames if not f.problems or f not in bad]
    picks = np.linspace(0, len(rest) - 1, num=min(samples - len(bad), len(rest))).round().astype(int) if rest else []
    chosen = bad + [rest[i] for i in dict.fromkeys(picks.tolist() if len(rest) else [])]
    written = []
    for frame in chosen:
        try:
            image = read_rgb(frame.image_path)
        except (OSError, ValueError):
            continue
        zoom = max(1, -(-min_width // image.shape[1]))
        shape = image.shape[:2]
        image = cv2.resize(image, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST)
        for mask_path in frame.mask_paths:
            if mask_path.is_file():
                try:
                    m = read_mask(mask_path).astype(np.uint8)
                except (OSError, ValueError):
                    continue
                if m.shape == shape:
                    m = cv2.resize(m, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST)
                    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                    cv2.drawContours(image, contours, -1, (255, 255, 255), 1)
        for label, reproj in zip(frame.labels, frame.reprojected):
            # pixel centres: a point at x px lies at (x + 0.5)·zoom − 0.5 in the enlarged image
            if label is not None:
                image = draw_cuboid(image, (label + 0.5) * zoom - 0.5, GT_COLOR, thickness=2)
            if reproj is not None:
                image = draw_cuboid(image, (reproj + 0.5) * zoom - 0.5, PRED_COLOR, thickness=1)
        if frame.problems:
            text = ", ".join(dict.fromkeys(frame.problems))
            cv2.putText(image, text, (4, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 60, 60), 1, cv2.LINE_AA)
        written.append(str(save_png(out / f"{frame.name}_{frame.image_path.stem}.png", image)))
    return written


# ------------------------------------------------------------------------------------------- main
def detect_layout(root: Path) -> str:
    """"bop", "linemod" or "" for a dataset folder."""
    if (root / "models").is_dir() or _bop_splits(root):
        return "bop"
    if _linemod_objects(root)[1]:
        return "linemod"
    return ""


def parse_camera(value: str) -> np.ndarray:
    """(3,3) K from ``"fx,fy,cx,cy"`` or a camera JSON file (:func:`singleshot6d.camera.load_camera`)."""
    if Path(value).is_file():
        return load_camera(value).K
    try:
        numbers = [float(v) for v in value.replace(",", " ").split()]
    except ValueError:
        numbers = []
    if len(numbers) != 4:
        raise ValueError(f"--camera expects 'fx,fy,cx,cy' or a camera.json file, got {value!r}")
    return camera_matrix(*numbers)


def check_dataset(root: str | Path, layout: str = "auto", out: str | Path | None = None, samples: int = 16,
                  K: np.ndarray | None = None, limits: CheckLimits = CheckLimits()) -> CheckReport:
    """Check a dataset and return its :class:`CheckReport`; with ``out``, also write report.txt,
    report.json and ``samples`` overlay PNGs under ``out/overlays``.

    ``K`` (3,3) is the LINEMOD layout's camera (default LINEMOD_K; BOP stores its own).
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    root = Path(root)
    report = CheckReport(str(root))
    helps = {"linemod": linemod_reader.LAYOUT_HELP, "bop": bop_reader.LAYOUT_HELP}
    expected = "\n".join(helps.values()) if layout == "auto" else helps[layout]
    if not root.is_dir():
        report.add(ERROR, "root-missing", f"dataset folder not found; {expected}", root)
        return report
    report.layout = detect_layout(root) if layout == "auto" else layout
    if not report.layout:
        hint = next((f" (a synthetic dataset? check {root / sub})" for sub in ("linemod", "bop")
                     if (root / sub).is_dir()), "")
        report.add(ERROR, "layout", f"cannot tell the layout of this folder{hint}; {expected}", root)
        return report
    if report.layout == "linemod":
        checker = check_linemod(root, report, limits, K)
    else:
        checker = check_bop(root, report, limits)
    if out is not None:
        out = Path(out)
        if (out / "report.json").is_file():  # a previous check: replace its overlays, say so
            stale = sorted((out / "overlays").glob("*.png"))
            for p in stale:
                p.unlink()
            report.replaced = f"replaced the previous report and its {len(stale)} overlay(s) in {out}"
        report.overlays = write_overlays(checker.frames, out / "overlays", samples)
        report.write(out)
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.data.check", description=__doc__.split("\n\n")[0])
    parser.add_argument("root", help="dataset folder: a LINEMOD folder, one LINEMOD object folder, or a BOP dataset")
    parser.add_argument("--layout", choices=LAYOUTS, default="auto")
    parser.add_argument("--out", default=None, help="folder for report.txt, report.json and overlays/ "
                        "(default: ./check_<root name>)")
    parser.add_argument("--samples", type=int, default=16, help="overlay PNGs to write (0: none)")
    parser.add_argument("--camera", default=None, help="LINEMOD layout intrinsics: 'fx,fy,cx,cy' or a camera.json "
                        "with fx, fy, cx, cy (default: a synthetic dataset's manifest.json, else the LINEMOD camera)")
    args = parser.parse_args(argv)
    try:
        K = parse_camera(args.camera) if args.camera else None
    except (OSError, ValueError) as err:
        parser.error(str(err))
    out = Path(args.out) if args.out else Path.cwd() / f"check_{Path(args.root).resolve().name}"
    report = check_dataset(args.root, args.layout, out, args.samples, K)
    print(report.format())
    print(f"  report: {out / 'report.txt'}")
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(main())
