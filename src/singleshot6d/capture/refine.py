"""The object's placement on the board, refined from the photos, and the print scale of the board.

The object stands on its printed footprint, so the board's ``placement`` fixes its pose to within a
few millimetres and degrees. This module refines it jointly over all photos: a shift ``dx, dy`` on
the board, a rotation ``yaw`` about the board normal through the model origin (the footprint's centre
for a mesh centred on its box), two small tilts about the board's x and y axes (the object kept
resting on the paper) and a uniform scale ``s``.

The scale detects a board printed at the wrong size: the board poses come from the nominal board, so
a board printed at ``print_scale`` puts the cameras ``1 / print_scale`` too close and the object looks
``1 / print_scale`` times its size against the board (``s = 1 / print_scale``).

What is aligned. Each photo's board pose tells how the printed page looks in it (the page, at the
resolution the photo sees it, warped by the camera: :func:`~singleshot6d.capture.render.warp_page`);
its blur, brightness and colour are matched to the photo (the paper's white level a plane over the
photo, for uneven light), and the difference of the two shows the object alone: the printed pattern,
the footprint outline included, drops out. The mesh's silhouette is aligned with the outer boundary
of that difference, near the object and on the paper only (outside it the background is unknown):

* coarse: a grid over shift and yaw (± ``max_shift_mm``, ± ``max_angle_deg``), refined twice around
  the best, scoring the intersection over union of the mesh's silhouette and the difference mask at
  a low resolution on a subset of the photos;
* fine: Gauss–Newton over all six parameters and all photos. Points on the mesh's silhouette edges
  (mesh edges between a face that faces the camera and one that does not, on the outer outline)
  are matched, along their image normal, with the sub-pixel position where the difference crosses
  half its contrast; the point-to-line distances are minimised (Huber), the matches renewed
  after every few steps.

Units: mm and degrees for the corrections, metres for poses, pixels in the images.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from singleshot6d.capture.board import BoardSpec, Placement
from singleshot6d.capture.render import warp_page
from singleshot6d.capture.synth import PagePyramid
from singleshot6d.capture.outline import PlacementModel
from singleshot6d.geometry import Mesh

#: The page is rendered at this resolution when none is given (dots per inch).
DEFAULT_DPI = 150.0
#: Coarse search: the images are reduced until the box around the object (:data:`BOX_MARGIN`) is
#: about this many px across; at most this many photos take part.
COARSE_SPAN_PX = 48.0
COARSE_PHOTOS = 6
#: Each photo is looked at within the box of the object's nominal projection grown by this fraction of
#: its size and this many px on each side.
BOX_MARGIN = (0.5, 20)
#: The difference of photo and expected board counts as object above this fraction of the white level …
MIN_CONTRAST = 0.12
#: … and above this many times its median over the paper (the noise and the misregistration).
NOISE_FACTOR = 6.0
#: The brightness, colour and blur of the paper are measured on about this many of its pixels (outside
#: the box around the object where at least MIN_LEVEL_PIXELS are) …
SAMPLE_PIXELS = 20000
MIN_LEVEL_PIXELS = 2000
#: … the blur as one of these Gaussian sigmas (px).
BLUR_SIGMAS = (0.0, 0.7, 1.2, 1.8, 2.6)
#: The photo's print may lie this far (px) from where the board pose puts it.
REGISTRATION_PX = 0.7
#: Fine stage: the normal search reaches this far (px), per round of matching.
SEARCH_PX = (8.0, 5.0, 3.0, 3.0)
#: Gauss–Newton steps per round; Huber threshold (px).
STEPS_PER_ROUND = 3
HUBER_PX = 1.0
#: Finite-difference steps of the parameters (mm, deg, deg, deg, deg, % of scale).
PARAMETER_STEP = np.array([0.02, 0.02, 0.02, 0.02, 0.02, 0.02])
#: The tilts are kept small by a prior of this standard deviation (deg) …
TILT_PRIOR_DEG = 5.0
#: … and the scale by one of this (%): a board printed at 90–110 % is well inside.
SCALE_PRIOR_PCT = 10.0
#: The residual of a photo: the median distance (px) of its outline points to the object's boundary,
#: found this far along their normals.
RESIDUAL_REACH_PX = 30.0


@dataclass
class PlacementFit:
    """The refined placement. ``placement``: the object's pose on the board as printed (metres of the
    printed board: with :meth:`BoardSpec.scaled` ``(print_scale)`` the photos' board poses are
    ``(R_cb, print_scale · t_cb)`` and the object's camera pose is
    ``object_pose(placement, R_cb, print_scale · t_cb)``). ``shift_mm`` (2,) the board x, y correction,
    mm; ``yaw_deg`` the rotation about the board normal; ``tilt_deg`` (2,) the tilts about the board's
    x and y axes; ``print_scale`` the board's estimated print scale (1.0 = 100 %); ``residual_px`` (N,)
    per photo the silhouette misalignment after the fit (the median distance of the mesh's outline to
    the object's boundary in the photo, on the paper; the object's shadow on the paper counts as
    object there, so a photo with a shadow beside the object has a larger one), px;
    ``residual_before_px`` (N,) the same at the nominal placement (NaN for a photo whose object's
    outline is not seen on the paper)."""

    placement: Placement
    shift_mm: np.ndarray
    yaw_deg: float
    tilt_deg: np.ndarray
    print_scale: float
    residual_px: np.ndarray
    residual_before_px: np.ndarray


def refine_placement(images: list[np.ndarray], board_poses: list[tuple[np.ndarray, np.ndarray]],
                     K: np.ndarray, spec: BoardSpec, mesh: Mesh, page: np.ndarray | None = None,
                     dpi: float | None = None, max_shift_mm: float = 15.0,
                     max_angle_deg: float = 15.0) -> PlacementFit:
    """Refine ``spec.placement`` from N photos: ``images`` RGB uint8 (h,w,3), ``board_poses`` their
    board poses ``(R_cb (3,3), t_cb (3,) m)`` found with the nominal ``spec``, ``K`` (3,3) px, ``mesh``
    in metres. ``page`` uint8 (H,W) is the printed page at ``dpi`` (default: the board's pattern at
    :data:`DEFAULT_DPI`). The search covers ± ``max_shift_mm`` and ± ``max_angle_deg`` of yaw."""
    if spec.placement is None:
        raise ValueError("refine_placement: the board has no object placement (board.json without 'placement')")
    if len(images) != len(board_poses) or not images:
        raise ValueError(f"refine_placement: {len(images)} images and {len(board_poses)} board poses "
                         "(need the same number, at least one)")
    if page is None:
        dpi = DEFAULT_DPI if dpi is None else dpi
        page = spec.pattern_image(dpi)
    elif dpi is None:
        raise ValueError("refine_placement: the page image needs its dpi")
    K = np.asarray(K, dtype=np.float64)
    model = PlacementModel(spec, mesh)
    poses = [(np.asarray(R, np.float64), np.asarray(t, np.float64).reshape(3)) for R, t in board_poses]
    boxes = [_nominal_box(model, K, R, t) for R, t in poses]
    spans = [max(x1 - x0, y1 - y0) for x0, y0, x1, y1 in boxes]
    factor = int(np.clip(round(float(np.median(spans)) / COARSE_SPAN_PX), 1, 8))
    pyramid = PagePyramid(page if page.ndim == 2 else cv2.cvtColor(page, cv2.COLOR_RGB2GRAY), dpi)
    photos = [_Photo(image, pyramid, spec, K, R, t, box, factor, model.centre)
              for image, (R, t), box in zip(images, poses, boxes)]
    before = np.array([_residual(model, p, np.zeros(6)) for p in photos])
    theta = _coarse(model, photos, max_shift_mm, max_angle_deg)
    theta = _fine(model, photos, theta)
    after = np.array([_residual(model, p, theta) for p in photos])
    scale = float(np.exp(theta[5] / 100.0))
    return PlacementFit(placement=model.placement(theta), shift_mm=theta[:2] / scale, yaw_deg=float(theta[2]),
                        tilt_deg=theta[3:5].copy(), print_scale=1.0 / scale, residual_px=after,
                        residual_before_px=before)


# ------------------------------------------------------------------------------------------ photos
class _Photo:
    """One photo: its camera, the object's evidence (the difference from the expected board, as a
    fraction of the white level, float32 (h,w)), the paper it may be trusted on, and the threshold."""

    def __init__(self, image: np.ndarray, pyramid: PagePyramid, spec: BoardSpec, K: np.ndarray, R_cb: np.ndarray,
                 t_cb: np.ndarray, box: tuple[int, int, int, int], factor: int, centre: np.ndarray):
        self.K, self.R_cb, self.t_cb, self.factor = K, R_cb, t_cb, factor
        height, width = image.shape[:2]
        self.size = (width, height)
        # the page at the resolution the photo sees it with (no aliasing of fine print)
        page, dpi = pyramid.level(K[0, 0] / max(float((R_cb @ centre + t_cb)[2]), 1e-6))
        expected, paper = warp_page(page, spec, dpi, K, R_cb, t_cb, self.size)
        x0, y0, x1, y1 = box  # the photo is looked at around the object only
        inside = np.zeros((height, width), bool)
        inside[y0:y1, x0:x1] = True
        paper = cv2.erode(paper.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        self.paper = paper & inside
        # the paper's levels from around the object where there is enough paper (the object may fill the box)
        levels = paper & ~inside if (paper & ~inside).sum() >= MIN_LEVEL_PIXELS else paper
        self.difference = _board_difference(image, expected.astype(np.float32), levels, box)
        on_paper = self.difference[self.paper]
        self.threshold = float(max(MIN_CONTRAST, NOISE_FACTOR * np.median(on_paper))) if on_paper.size else np.inf
        mask = ((self.difference > self.threshold) & self.paper).astype(np.uint8)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        small = (width // factor, height // factor)
        self.mask_small = cv2.resize(mask.astype(np.float32), small, interpolation=cv2.INTER_AREA) > 0.5
        self.paper_small = cv2.resize(self.paper.astype(np.float32), small, interpolation=cv2.INTER_AREA) > 0.99


def _nominal_box(model: PlacementModel, K: np.ndarray, R_cb: np.ndarray, t_cb: np.ndarray) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) px (half-open; may reach beyond the image) around the object's projection at
    the nominal placement, grown by :data:`BOX_MARGIN`."""
    vertices = model.coarse_mesh[0]
    M, m = model.camera(_Pose(K, R_cb, t_cb), np.zeros(6))
    cam = vertices @ M.T + m
    if (cam[:, 2] <= 0).any():
        return 0, 0, 0, 0
    uvw = cam @ K.T
    uv = uvw[:, :2] / uvw[:, 2:]
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    grow = BOX_MARGIN[0] * (hi - lo).max() + BOX_MARGIN[1]
    (x0, y0), (x1, y1) = np.floor(lo - grow).astype(int), np.ceil(hi + grow).astype(int) + 1
    return max(x0, 0), max(y0, 0), max(x1, 0), max(y1, 0)


@dataclass
class _Pose:
    """A camera and board pose alone, for :meth:`PlacementModel.camera`."""

    K: np.ndarray
    R_cb: np.ndarray
    t_cb: np.ndarray


def _board_difference(image: np.ndarray, expected: np.ndarray, levels: np.ndarray,
                      box: tuple[int, int, int, int]) -> np.ndarray:
    """|photo − expected board| (h,w) float32 as a fraction of the paper's white level, within ``box``
    (x0, y0, x1, y1; 0 outside). The expected grey page (h,w) is blurred as much as the photo seems
    to be and mapped to each colour channel between the black print's level and the paper's white
    level, a plane over the image (uneven light), both fitted to a sample of the paper ``levels``
    (bool (h,w)). Printed edges may be off by :data:`REGISTRATION_PX`: the difference there is
    lowered by that times the page's gradient."""
    if image.ndim == 2:
        image = image[..., None]
    height, width = levels.shape
    out = np.zeros((height, width), np.float32)
    on_paper = np.flatnonzero(levels.ravel())
    x0, y0, x1, y1 = box[0], box[1], min(box[2], width), min(box[3], height)
    if not len(on_paper) or x1 <= x0 or y1 <= y0:
        return out
    sample = on_paper[:: max(1, len(on_paper) // SAMPLE_PIXELS)]
    pixels = image.reshape(-1, image.shape[2])[sample].astype(np.float64)  # (S,C)
    page = expected.ravel()[sample]
    white, black = page > 200, page < 55
    if white.sum() < 3:
        return out
    low = np.median(pixels[black], axis=0) if black.any() else np.zeros(image.shape[2])
    coords = np.stack([np.ones(len(sample)), sample % width / width - 0.5, sample // width / height - 0.5], axis=1)
    plane = _robust_plane(coords[white], pixels[white])  # (3,C): the white level a + b x + c y

    def blurred(sigma: float) -> np.ndarray:
        return cv2.GaussianBlur(expected, (0, 0), sigma) if sigma else expected

    # the blur of the photo: the one whose blurred page explains the sample best
    sample_gain, gray = (coords @ plane - low).mean(axis=1), pixels.mean(axis=1)
    sigma = min(BLUR_SIGMAS, key=lambda sg: float(np.median(np.abs(
        gray - (blurred(sg).ravel()[sample] / 255.0 * sample_gain + low.mean())))))
    page_level = blurred(sigma)[y0:y1, x0:x1] / 255.0
    gy, gx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    high = plane[0] + (gx / width - 0.5)[..., None] * plane[1] + (gy / height - 0.5)[..., None] * plane[2]
    gain, offset = (high - low).astype(np.float32), low.astype(np.float32)  # (h',w',C), (C,)
    white_level = np.maximum((gain + offset).mean(axis=2), 1.0)
    crop = image[y0:y1, x0:x1].astype(np.float32)
    diff = np.sqrt(((crop - (page_level[..., None] * gain + offset)) ** 2).sum(axis=2)) / white_level
    slope = np.hypot(cv2.Sobel(page_level, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(page_level, cv2.CV_32F, 0, 1, ksize=3)) / 8
    diff = np.maximum(diff - REGISTRATION_PX * slope * gain.mean(axis=2) / white_level, 0.0)
    out[y0:y1, x0:x1] = diff
    return out


def _robust_plane(coords: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Least-squares plane (3,C) through ``values`` (S,C) at ``coords`` (S,3) = (1, x, y), refitted
    twice without the samples more than 3 median deviations off (the object, shadows)."""
    keep = np.ones(len(coords), dtype=bool)
    for _ in range(3):
        plane = np.linalg.lstsq(coords[keep], values[keep], rcond=None)[0]
        off = np.abs(values - coords @ plane).max(axis=1)
        keep = off <= 3 * max(float(np.median(off[keep])), 1.0)
        if keep.sum() < 3:
            break
    return plane


# ------------------------------------------------------------------------------------ the search
def _residual(model: PlacementModel, photo: _Photo, theta: np.ndarray) -> float:
    """The typical (median) distance (px) of the outline points on the paper to the object's
    boundary found along their normals within :data:`RESIDUAL_REACH_PX` (:func:`_match`); NaN when
    none finds it."""
    match = _match(model, photo, theta, RESIDUAL_REACH_PX)
    if match is None:
        return float("nan")
    points, normals, target, _ = match
    return float(np.median(np.abs(np.einsum("ij,ij->i", model.project(photo, theta, points) - target, normals))))


def _coarse(model: PlacementModel, photos: list[_Photo], max_shift_mm: float, max_angle_deg: float) -> np.ndarray:
    """Shift and yaw of the best silhouette–mask IoU on a grid (5 values per axis), then on grids of
    3 values per axis of half and a quarter the spacing around the best; at a resolution where the
    box around the object is about :data:`COARSE_SPAN_PX` across, on :data:`COARSE_PHOTOS` photos."""
    usable = [p for p in photos if p.mask_small.any()]
    if not usable:
        return np.zeros(6)
    subset = [usable[i] for i in np.unique(np.linspace(0, len(usable) - 1, COARSE_PHOTOS).round().astype(int))]

    def score(theta: np.ndarray) -> float:
        total = 0.0
        for p in subset:
            shown = model.coarse_silhouette(p, theta, p.factor, p.mask_small.shape[::-1]) & p.paper_small
            union = (shown | p.mask_small).sum()
            total += (shown & p.mask_small).sum() / union if union else 0.0
        return total

    best = np.zeros(6)
    step = np.array([max_shift_mm, max_shift_mm, max_angle_deg]) / 2
    best_score = score(best)
    for reach in (2, 1, 1):
        centre = best.copy()
        grid = np.stack(np.meshgrid(*[np.arange(-reach, reach + 1)] * 3, indexing="ij"), -1).reshape(-1, 3) * step
        for offset in grid:
            theta = centre.copy()
            theta[:3] += offset
            value = score(theta)
            if value > best_score:
                best, best_score = theta, value
        step = step / 2
    return best


def _fine(model: PlacementModel, photos: list[_Photo], theta: np.ndarray) -> np.ndarray:
    """Gauss–Newton over the six parameters and all photos on the point-to-line distances of the
    outline points to the object's boundary, the matches renewed each round (:data:`SEARCH_PX`)."""
    theta = theta.astype(np.float64).copy()
    for reach in SEARCH_PX:
        matches = [m for m in (_match(model, p, theta, reach) for p in photos) if m is not None]
        if not matches:
            break
        for _ in range(STEPS_PER_ROUND):
            r, J = _linearise(model, matches, theta)
            weight = np.minimum(1.0, HUBER_PX / np.maximum(np.abs(r), 1e-9))
            # priors: the tilts near zero, the scale near one
            prior_w = np.array([0, 0, 0, 1 / TILT_PRIOR_DEG, 1 / TILT_PRIOR_DEG, 1 / SCALE_PRIOR_PCT]) ** 2
            A = (J * weight[:, None]).T @ J + np.diag(prior_w) + 1e-9 * np.eye(6)
            g = (J * weight[:, None]).T @ r + prior_w * theta
            step = -np.linalg.solve(A, g)
            if not np.isfinite(step).all():
                return theta
            theta = theta + step
            if np.abs(step).max() < 1e-3:
                break
    return theta


def _match(model: PlacementModel, photo: _Photo, theta: np.ndarray, reach: float):
    """The outline points of ``photo`` at ``theta`` that find the object's boundary along their
    normal within ``reach`` px: (model points (P,3), normals (P,2), boundary points (P,2) px), or
    None. The boundary is where the difference, coming from the paper outside, first rises above
    the threshold, placed at sub-pixel where it crosses half of its contrast."""
    points, normals = model.outline_points(photo, theta)
    if not len(points):
        return None
    uv = model.project(photo, theta, points)
    offsets = np.arange(-reach, reach + 0.25, 0.5, dtype=np.float32)  # inside (−) to outside (+)
    xy = uv[:, None, :] + offsets[None, :, None] * normals[:, None, :]  # (P,S,2)
    maps = xy.astype(np.float32)
    profile = cv2.remap(photo.difference, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderValue=np.inf)
    profile[np.isnan(profile)] = np.inf  # beyond the image (a border pixel's weight times inf)
    paper = cv2.remap(photo.paper.astype(np.uint8), maps[..., 0], maps[..., 1], cv2.INTER_NEAREST, borderValue=0)
    T = photo.threshold
    above = profile > T
    # from the outside in: the first sample above the threshold
    from_outside = above[:, ::-1]
    first = len(offsets) - 1 - np.argmax(from_outside, axis=1)
    found = from_outside.any(axis=1) & ~above[:, -1]
    band = 6  # samples (3 px) inside the first one give the object's contrast
    idx = np.arange(len(offsets))
    inner = (idx[None, :] <= first[:, None]) & (idx[None, :] >= first[:, None] - band)
    high = np.where(inner, profile, -np.inf).max(axis=1)
    outer = idx[None, :] > first[:, None]
    low = np.where(outer, profile, 0.0).sum(axis=1) / np.maximum(outer.sum(axis=1), 1)  # the paper's level
    half = (high + low) / 2
    # walking inwards from the first sample: the first one at or above half the contrast
    at_half = inner & (profile >= half[:, None])
    k = np.where(at_half.any(axis=1), len(offsets) - 1 - np.argmax(at_half[:, ::-1], axis=1), first)
    kk = np.minimum(k + 1, len(offsets) - 1)
    p_in, p_out = profile[np.arange(len(k)), k], profile[np.arange(len(k)), kk]
    with np.errstate(invalid="ignore"):  # samples beyond the image are inf: those points are dropped below
        frac = np.clip((p_in - half) / np.maximum(p_in - p_out, 1e-6), 0.0, 1.0)
    edge = offsets[k] + 0.5 * frac
    outside_paper = (paper * (idx[None, :] >= k[:, None])).sum(axis=1) < (idx[None, :] >= k[:, None]).sum(axis=1)
    ok = found & ~outside_paper & np.isfinite(high) & (high > T)
    if not ok.any():
        return None
    target = uv[ok] + edge[ok, None] * normals[ok]
    return points[ok], normals[ok], target, photo


def _linearise(model: PlacementModel, matches, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Point-to-line residuals (P,) px of all matches at ``theta`` and their Jacobian (P,6)
    (central differences of :data:`PARAMETER_STEP`)."""
    def residuals(th: np.ndarray) -> np.ndarray:
        return np.concatenate([np.einsum("ij,ij->i", model.project(photo, th, points) - target, normals)
                               for points, normals, target, photo in matches])

    r = residuals(theta)
    J = np.empty((len(r), 6))
    for k in range(6):
        h = np.zeros(6)
        h[k] = PARAMETER_STEP[k]
        J[:, k] = (residuals(theta + h) - residuals(theta - h)) / (2 * h[k])
    return r, J
