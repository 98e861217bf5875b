"""Pose metrics of the paper (DESIGN §4), the evaluator, detection AP and BOP results CSV I/O.

Conventions: ``x_cam = R @ x_model + t``; rotations (3,3), translations (3,) in metres, image points
in pixels, angles in degrees where the name says so. Accuracies are percentages (0–100). Every pose
metric has a per-pose function (the contract of DESIGN §5) and a batched version over B poses
(``R`` (B,3,3), ``t`` (B,3)) that the evaluator uses; the per-pose one is the batched one with B = 1.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Hashable, Iterable, Mapping, Sequence

import numpy as np
from scipy.spatial import cKDTree

from .geometry import LINEMOD_IMAGE_SIZE, ObjectModel, bbox_2d

#: Vertices closer to the camera plane than this (metres) make their faces be dropped by the rasteriser.
NEAR_PLANE_M = 1e-6


# ----------------------------------------------------------------------------- input checks
def _vertices(vertices: np.ndarray) -> np.ndarray:
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices must be a non-empty (N,3) array, got shape {v.shape}")
    return v


def _rotations(R: np.ndarray, name: str) -> np.ndarray:
    """(B,3,3) float64 matrices (rotations or camera matrices) or a clear error."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3) or R.ndim != 3:
        raise ValueError(f"{name} must be a (B,3,3) stack of matrices, got shape {R.shape}")
    return R


def _translations(t: np.ndarray, name: str) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"{name} must be (B,3) translations, got shape {t.shape}")
    return t


def _batch(R_gt, t_gt, R_est, t_est):
    R_gt, R_est = _rotations(R_gt, "R_gt"), _rotations(R_est, "R_est")
    t_gt, t_est = _translations(t_gt, "t_gt"), _translations(t_est, "t_est")
    if not len(R_gt) == len(t_gt) == len(R_est) == len(t_est):
        raise ValueError(
            f"pose batches differ in length: R_gt {len(R_gt)}, t_gt {len(t_gt)}, "
            f"R_est {len(R_est)}, t_est {len(t_est)}"
        )
    return R_gt, t_gt, R_est, t_est


def _transform(vertices: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Transformed points component-major (B,3,N): ``R[b] @ x + t[b]`` for model points (N,3).

    One BLAS product (3B,3)·(3,N); the component-major layout keeps the per-point norms cheap.
    """
    B = len(R)
    out = (R.reshape(3 * B, 3) @ vertices.T).reshape(B, 3, len(vertices))
    out += t[:, :, None]
    return out


def _norms(d: np.ndarray) -> np.ndarray:
    """Euclidean norms (B,N) of component-major vectors (B,3,N)."""
    return np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + d[:, 2] ** 2)


def _one(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(R, dtype=np.float64)[None], np.asarray(t, dtype=np.float64).reshape(1, -1)


# ----------------------------------------------------------------------------- batched errors
def projection_errors(vertices, K, R_gt, t_gt, R_est, t_est) -> np.ndarray:
    """2D projection error (B,) px: mean over vertices of the pixel distance between both projections.

    ``vertices`` (N,3) m; ``K`` (3,3) or (B,3,3); ``R_*`` (B,3,3); ``t_*`` (B,3) m.
    """
    v = _vertices(vertices)
    R_gt, t_gt, R_est, t_est = _batch(R_gt, t_gt, R_est, t_est)
    K = np.asarray(K, dtype=np.float64)
    K = np.broadcast_to(K, (len(R_gt), 3, 3)) if K.shape == (3, 3) else _rotations(K, "K")
    # project through P = K [R | t], then divide by depth
    uvw_gt = _transform(v, K @ R_gt, (K @ t_gt[:, :, None])[:, :, 0])
    uvw_est = _transform(v, K @ R_est, (K @ t_est[:, :, None])[:, :, 0])
    du = uvw_gt[:, 0] / uvw_gt[:, 2] - uvw_est[:, 0] / uvw_est[:, 2]
    dv = uvw_gt[:, 1] / uvw_gt[:, 2] - uvw_est[:, 1] / uvw_est[:, 2]
    return np.sqrt(du**2 + dv**2).mean(-1)


def add_errors(vertices, R_gt, t_gt, R_est, t_est) -> np.ndarray:
    """ADD (B,) in the vertices' unit (m): mean over vertices of ‖(R x + t) − (R̂ x + t̂)‖.

    Uses ``(R − R̂) x + (t − t̂)``, one transform instead of two.
    """
    v = _vertices(vertices)
    R_gt, t_gt, R_est, t_est = _batch(R_gt, t_gt, R_est, t_est)
    return _norms(_transform(v, R_gt - R_est, t_gt - t_est)).mean(-1)


#: Leaf size of the cached model k-d trees (:func:`model_tree`). Measured on the 4,802-vertex benchmark
#: mesh: 32 is 10–20 % faster to query than scipy's default 16; 8 and ≥ 128 are slower.
KDTREE_LEAFSIZE = 32
_TREE_CACHE_SIZE = 32
_tree_cache: dict[tuple, list[cKDTree]] = {}


def model_tree(vertices: np.ndarray) -> cKDTree:
    """The k-d tree of the model vertices (N,3), built once per distinct vertex array and cached.

    The cache is keyed by the array's shape and three of its vertices and checked against the tree's
    own copy of the points (``np.array_equal``, ≈ 10 µs for 5,000 vertices), so an array changed in
    place, or another mesh that shares those vertices, gets a tree of its own points: the cache can
    make ADD-S faster, never different. At most 32 trees are kept (least recently used dropped).
    """
    v = _vertices(vertices)
    n = len(v)
    key = (v.shape, v[0].tobytes(), v[n // 2].tobytes(), v[-1].tobytes())
    bucket = _tree_cache.pop(key, [])
    tree = next((t for t in bucket if np.array_equal(t.data, v)), None)
    if tree is None:
        tree = cKDTree(v.copy(), leafsize=KDTREE_LEAFSIZE)  # a private copy: later edits of v cannot reach it
        bucket.append(tree)
    _tree_cache[key] = bucket  # re-inserted last: dict order is the recency order
    while len(_tree_cache) > _TREE_CACHE_SIZE:
        del _tree_cache[next(iter(_tree_cache))]
    return tree


def adds_errors(vertices, R_gt, t_gt, R_est, t_est, tree: cKDTree | None = None) -> np.ndarray:
    """ADD-S (B,) m: mean over x of min over y ‖(R x + t) − (R̂ y + t̂)‖ (exact nearest neighbour).

    The distance is rigid-invariant, so each ground-truth point is mapped into the estimated model
    frame, ``R̂ᵀ (R x + t − t̂)``, and looked up in one k-d tree of the model vertices, the same for
    every pose: :func:`model_tree` builds it once per vertex array and caches it. ``tree`` (a
    ``cKDTree`` of exactly ``vertices``) overrides the cache.
    """
    v = _vertices(vertices)
    R_gt, t_gt, R_est, t_est = _batch(R_gt, t_gt, R_est, t_est)
    tree = model_tree(v) if tree is None else tree
    R_rel = np.transpose(R_est, (0, 2, 1)) @ R_gt
    t_rel = np.einsum("bji,bj->bi", R_est, t_gt - t_est)
    query = _transform(v, R_rel, t_rel).transpose(0, 2, 1).reshape(-1, 3)
    dist, _ = tree.query(query, k=1)
    return dist.reshape(len(R_gt), len(v)).mean(-1)


def rotation_errors_deg(R_gt, R_est) -> np.ndarray:
    """Rotation angle (B,) deg of ``R_gt R_estᵀ``: arccos((tr − 1)/2), argument clipped to [−1, 1]."""
    R_gt, R_est = _rotations(R_gt, "R_gt"), _rotations(R_est, "R_est")
    trace = np.einsum("bij,bij->b", R_gt, R_est)  # tr(A Bᵀ) = Σ A∘B
    return np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))


def translation_errors(t_gt, t_est) -> np.ndarray:
    """Euclidean distance (B,) between translations (B,3), in their unit (m)."""
    t_gt, t_est = _translations(t_gt, "t_gt"), _translations(t_est, "t_est")
    return np.linalg.norm(t_gt - t_est, axis=-1)


# ----------------------------------------------------------------------------- per-pose contract
def projection_error(vertices, K, R_gt, t_gt, R_est, t_est) -> float:
    """2D projection error in px of one pose (see :func:`projection_errors`)."""
    return float(projection_errors(vertices, K, *_one(R_gt, t_gt), *_one(R_est, t_est))[0])


def add_error(vertices, R_gt, t_gt, R_est, t_est) -> float:
    """ADD of one pose in m (see :func:`add_errors`)."""
    return float(add_errors(vertices, *_one(R_gt, t_gt), *_one(R_est, t_est))[0])


def adds_error(vertices, R_gt, t_gt, R_est, t_est) -> float:
    """ADD-S of one pose in m (see :func:`adds_errors`)."""
    return float(adds_errors(vertices, *_one(R_gt, t_gt), *_one(R_est, t_est))[0])


def rotation_error_deg(R_gt, R_est) -> float:
    """Angle in degrees of the rotation between ``R_gt`` (3,3) and ``R_est`` (3,3)."""
    return float(rotation_errors_deg(np.asarray(R_gt)[None], np.asarray(R_est)[None])[0])


def translation_error(t_gt, t_est) -> float:
    """Distance between two translations (3,), in their unit (m)."""
    return float(translation_errors(np.reshape(t_gt, (1, 3)), np.reshape(t_est, (1, 3)))[0])


# ----------------------------------------------------------------------------- silhouettes and IoU
def rasterize_triangles(points_2d: np.ndarray, faces: np.ndarray, image_size=LINEMOD_IMAGE_SIZE) -> np.ndarray:
    """Union of filled triangles as a bool mask (H,W); ``image_size`` is (width, height).

    ``points_2d`` (N,2) px, ``faces`` (F,3) indices. A pixel is inside when its centre (integer
    coordinates, as in the camera matrix) lies in a triangle, edges included. Every triangle is
    cut into one span per pixel row and the spans are summed in a difference image, all vectorised.
    (One ``cv2.fillPoly`` call over all faces would fill with the even-odd rule, so the front and
    back of a closed mesh would cancel; one call per face costs ~1.3 µs × F. The tests check this
    against per-face ``cv2.fillConvexPoly``.) Non-finite or zero-area triangles are skipped.
    """
    width, height = int(image_size[0]), int(image_size[1])
    p = np.asarray(points_2d, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    # one contiguous (F,) array per triangle corner and axis: reductions over a length-3 axis are slow
    xs = [np.ascontiguousarray(p[f[:, k], 0]) for k in range(3)]
    ys = [np.ascontiguousarray(p[f[:, k], 1]) for k in range(3)]
    area2 = (xs[1] - xs[0]) * (ys[2] - ys[0]) - (ys[1] - ys[0]) * (xs[2] - xs[0])
    lo_x, hi_x = np.minimum(np.minimum(xs[0], xs[1]), xs[2]), np.maximum(np.maximum(xs[0], xs[1]), xs[2])
    lo_y, hi_y = np.minimum(np.minimum(ys[0], ys[1]), ys[2]), np.maximum(np.maximum(ys[0], ys[1]), ys[2])
    with np.errstate(invalid="ignore"):
        keep = (
            np.isfinite(area2)  # NaN/inf in any corner makes the area non-finite
            & (area2 != 0)
            & (hi_x >= 0)
            & (lo_x <= width - 1)
            & (hi_y >= 0)
            & (lo_y <= height - 1)
        )
    mask = np.zeros((height, width), dtype=bool)
    if not keep.any():
        return mask
    xs, ys = [x[keep] for x in xs], [y[keep] for y in ys]
    lo_x, hi_x, lo_y, hi_y = lo_x[keep], hi_x[keep], lo_y[keep], hi_y[keep]
    # work inside the box (columns x0…x1, rows y0…y1) that the triangles cover
    x0 = max(int(np.ceil(lo_x.min())), 0)
    x1 = min(int(np.floor(hi_x.max())), width - 1)
    row0 = np.maximum(np.ceil(lo_y), 0)
    rows = np.maximum(np.minimum(np.floor(hi_y), height - 1) - row0 + 1, 0).astype(np.int64)
    has_rows = rows > 0  # triangles between two pixel rows cover no pixel centre
    if x1 < x0 or not has_rows.any():
        return mask
    xs, ys, row0, rows = [x[has_rows] for x in xs], [y[has_rows] for y in ys], row0[has_rows], rows[has_rows]
    y0, y1 = int(row0.min()), int((row0 + rows - 1).max())
    box = (x0, y0, x1 - x0 + 1, y1 - y0 + 1)
    params = _edge_params(xs, ys, row0)
    diff = np.zeros(box[3] * (box[2] + 1), dtype=np.int64)
    # chunks of triangles bound the temporary arrays to ~2M spans (huge triangles of close objects)
    ends = np.cumsum(rows)
    start = 0
    while start < len(row0):
        stop = int(np.searchsorted(ends, (ends[start - 1] if start else 0) + 2_000_000, side="right"))
        stop = max(stop, start + 1)
        diff += _spans(params[:, start:stop], rows[start:stop], box)
        start = stop
    covered = np.cumsum(diff.reshape(box[3], box[2] + 1), axis=1)[:, : box[2]] > 0
    mask[y0 : y1 + 1, x0 : x1 + 1] = covered
    return mask


def _edge_params(xs, ys, row0: np.ndarray) -> np.ndarray:
    """Per-triangle scanline parameters (8,T) for triangles with corners ``xs``, ``ys`` (3 × (T,))
    whose first row is ``row0`` (T,).

    With the corners sorted by y into top (t), middle (m) and bottom (b), the long edge t→b spans
    every row and the short edges t→m (rows ≤ y_m) and m→b (rows below) the other side. Rows:
    x of the long, upper and lower edge at ``row0``, their slopes dx/dy (0 where horizontal),
    the number of rows on the upper edge, and ``row0``.
    """
    Y = np.stack(ys)
    order = np.argsort(Y, axis=0, kind="stable")
    X = np.take_along_axis(np.stack(xs), order, axis=0)
    Y = np.take_along_axis(Y, order, axis=0)

    def slope(i: int, j: int) -> np.ndarray:
        dy = Y[j] - Y[i]
        return np.divide(X[j] - X[i], dy, out=np.zeros_like(dy), where=dy != 0)

    s_long, s_upper, s_lower = slope(0, 2), slope(0, 1), slope(1, 2)
    upper_rows = np.where(Y[1] == Y[0], 0.0, np.maximum(np.floor(Y[1]) - row0 + 1, 0.0))
    return np.stack(
        [
            X[0] + (row0 - Y[0]) * s_long,
            X[0] + (row0 - Y[0]) * s_upper,
            X[1] + (row0 - Y[1]) * s_lower,
            s_long,
            s_upper,
            s_lower,
            upper_rows,
            row0,
        ]
    )


def _spans(params: np.ndarray, rows: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """Difference image (h·(w+1),) over ``box`` = (x0, y0, w, h) of the row spans of triangles
    with :func:`_edge_params` ``params`` (8,T) and ``rows`` (T,) rows each."""
    x_box, y_box, w, h = box
    total = int(rows.sum())
    idx = np.repeat(np.arange(len(rows)), rows)
    k = (np.arange(total) - np.repeat(np.cumsum(rows) - rows, rows)).astype(np.float64)  # row within triangle
    long0, upper0, lower0, s_long, s_upper, s_lower, upper_rows, first = params[:, idx]
    x_long = long0 + k * s_long
    x_short = np.where(k < upper_rows, upper0 + k * s_upper, lower0 + k * s_lower)
    xa = np.maximum(np.ceil(np.minimum(x_long, x_short)), x_box)
    xb = np.minimum(np.floor(np.maximum(x_long, x_short)), x_box + w - 1)
    inside = xa <= xb
    base = (first[inside] + k[inside] - y_box).astype(np.int64) * (w + 1) - x_box
    n = h * (w + 1)
    return np.bincount(base + xa[inside].astype(np.int64), minlength=n) - np.bincount(
        base + xb[inside].astype(np.int64) + 1, minlength=n
    )


def render_mask(vertices, faces, K, R, t, image_size=LINEMOD_IMAGE_SIZE, closed: bool = False) -> np.ndarray:
    """Silhouette (H,W) bool of the mesh under pose (R, t); ``image_size`` (width, height) px.

    Faces with a vertex at depth ≤ :data:`NEAR_PLANE_M` are dropped (no near-plane clipping).
    ``closed=True`` promises a watertight mesh with outward faces (:func:`is_closed_outward`):
    every ray into it enters through a front face, so back faces are skipped (half the work,
    same silhouette).
    """
    v = _vertices(vertices)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    cam = v @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64).reshape(1, 3)
    in_front = cam[:, 2] > NEAR_PLANE_M
    keep = in_front[f[:, 0]] & in_front[f[:, 1]] & in_front[f[:, 2]]
    if closed:
        a, b, c = cam[f[:, 0]], cam[f[:, 1]], cam[f[:, 2]]
        keep &= np.einsum("ij,ij->i", np.cross(b - a, c - a), a) <= 0  # normal towards the camera
    f = f[keep]
    uvw = cam @ np.asarray(K, dtype=np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[:, :2] / uvw[:, 2:3]
    return rasterize_triangles(uv, f, image_size)


def is_closed_outward(vertices, faces) -> bool:
    """True when the mesh is watertight, consistently wound and the faces of each of its bodies
    point outwards (positive volume): then :func:`render_mask` may skip back faces (``closed=True``)."""
    import trimesh

    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        return False
    mesh = trimesh.Trimesh(_vertices(vertices), f, process=True)
    if not (mesh.is_watertight and mesh.is_winding_consistent):
        return False
    return all(body.volume > 0 for body in mesh.split(only_watertight=False))  # every body outward


def mask_iou(
    vertices, faces, K, R_gt, t_gt, R_est, t_est, image_size=(640, 480), closed: bool = False
) -> float:
    """IoU of the rendered silhouettes (see :func:`render_mask`) under both poses, in [0, 1].

    ``faces`` (F,3) must be non-empty. Returns 0 when neither silhouette reaches the image.
    """
    f = np.asarray(faces)
    if f.size == 0:
        raise ValueError("mask_iou needs mesh faces; this object has none (a point cloud)")
    a = render_mask(vertices, f, K, R_gt, t_gt, image_size, closed)
    b = render_mask(vertices, f, K, R_est, t_est, image_size, closed)
    union = int(np.count_nonzero(a | b))
    return float(np.count_nonzero(a & b)) / union if union else 0.0


# ----------------------------------------------------------------------------- evaluator
def _percent(correct: np.ndarray, n: int) -> float | None:
    return 100.0 * float(np.count_nonzero(correct)) / n if n else None


def _stat(values: np.ndarray, fn) -> float | None:
    return float(fn(values)) if len(values) else None


@dataclass
class _Record:
    K: np.ndarray
    R_gt: np.ndarray
    t_gt: np.ndarray
    R_est: np.ndarray | None
    t_est: np.ndarray | None
    image_key: Hashable
    image_size: tuple[int, int]


class PoseEvaluator:
    """Accumulates ground-truth / estimated poses per object and summarises the paper's metrics.

    Args:
        objects: class index → :class:`~singleshot6d.geometry.ObjectModel` (vertices, faces,
            diameter in m, ``symmetric`` selects ADD-S).
        proj_threshold_px: 2D projection threshold (paper 5 px), key ``proj5``.
        proj_curve_px: thresholds of the 2D projection accuracy curve (0…50 px).
        add_fractions: ADD(-S) thresholds as fractions of the diameter, keys ``add10`` ``add30`` ``add50``.
        add_curve_fractions: thresholds of the ADD(-S) accuracy curve (fractions of the diameter).
        max_translation_m, max_rotation_deg: the 5cm5° criterion, key ``5cm5deg``.
        iou_threshold: silhouette IoU must exceed it (0.5), key ``iou50``.
        adds_for_symmetric: ADD-S for objects flagged symmetric (True); False reproduces the
            released code, which scored eggbox and glue with plain ADD.
        compute_iou: render silhouettes (a few ms per pose); False leaves ``iou50`` None.
            Watertight outward meshes are rendered front faces only (:func:`is_closed_outward`).
        image_size: default (width, height) px of the silhouettes; ``add`` may override it per pose.

    ``add`` with no estimate (``R_est`` None, or a non-finite one) records a failure: it counts in
    every accuracy (as incorrect) and in ``n_missing``, but not in the mean/median errors, which are
    over the poses that have an estimate. Objects without faces get ``iou50`` None (IoU skipped).
    Correct means: projection < threshold, ADD(-S) < fraction·diameter, translation < 5 cm and
    rotation < 5°, IoU > threshold.
    """

    def __init__(
        self,
        objects: Mapping[int, ObjectModel],
        proj_threshold_px: float = 5.0,
        proj_curve_px: Sequence[float] = tuple(range(51)),
        add_fractions: Sequence[float] = (0.1, 0.3, 0.5),
        add_curve_fractions: Sequence[float] = tuple(i / 100 for i in range(51)),
        max_translation_m: float = 0.05,
        max_rotation_deg: float = 5.0,
        iou_threshold: float = 0.5,
        adds_for_symmetric: bool = True,
        compute_iou: bool = True,
        image_size: tuple[int, int] = LINEMOD_IMAGE_SIZE,
    ) -> None:
        self.objects = dict(objects)
        self.proj_threshold_px = float(proj_threshold_px)
        self.proj_curve_px = np.asarray(proj_curve_px, dtype=np.float64)
        self.add_fractions = tuple(float(f) for f in add_fractions)
        self.add_curve_fractions = np.asarray(add_curve_fractions, dtype=np.float64)
        self.max_translation_m = float(max_translation_m)
        self.max_rotation_deg = float(max_rotation_deg)
        self.iou_threshold = float(iou_threshold)
        self.adds_for_symmetric = bool(adds_for_symmetric)
        self.compute_iou = bool(compute_iou)
        self.image_size = tuple(int(s) for s in image_size)
        self._records: dict[int, list[_Record]] = {cls: [] for cls in self.objects}
        self._closed: dict[int, bool] = {}

    # keys ---------------------------------------------------------------------------------
    @property
    def proj_key(self) -> str:
        return f"proj{self.proj_threshold_px:g}"

    def add_key(self, fraction: float) -> str:
        return f"add{round(100 * fraction):d}"

    @property
    def iou_key(self) -> str:
        return f"iou{round(100 * self.iou_threshold):d}"

    @property
    def cm_deg_key(self) -> str:
        return f"{100 * self.max_translation_m:g}cm{self.max_rotation_deg:g}deg"

    def metric_keys(self) -> list[str]:
        """The scalar accuracy keys (percentages): ``proj5 add10 add30 add50 5cm5deg iou50`` by default."""
        return [self.proj_key, *map(self.add_key, self.add_fractions), self.cm_deg_key, self.iou_key]

    # accumulation -------------------------------------------------------------------------
    def add(
        self,
        cls: int,
        K: np.ndarray,
        R_gt: np.ndarray,
        t_gt: np.ndarray,
        R_est: np.ndarray | None = None,
        t_est: np.ndarray | None = None,
        image_key: Hashable = None,
        image_size: tuple[int, int] | None = None,
    ) -> None:
        """Record one ground-truth instance of class ``cls`` and its estimate (None = no estimate)."""
        if cls not in self.objects:
            raise KeyError(f"class {cls} is not one of the evaluated objects {sorted(self.objects)}")
        R_gt = np.asarray(R_gt, dtype=np.float64).reshape(3, 3)
        t_gt = np.asarray(t_gt, dtype=np.float64).reshape(3)
        if not (np.isfinite(R_gt).all() and np.isfinite(t_gt).all()):
            raise ValueError(f"ground-truth pose of class {cls} (image {image_key!r}) is not finite")
        if (R_est is None) != (t_est is None):
            raise ValueError("give both R_est and t_est, or neither (no estimate)")
        if R_est is not None:
            R_est = np.asarray(R_est, dtype=np.float64).reshape(3, 3)
            t_est = np.asarray(t_est, dtype=np.float64).reshape(3)
            if not (np.isfinite(R_est).all() and np.isfinite(t_est).all()):
                R_est = t_est = None  # a non-finite estimate is no estimate
        size = self.image_size if image_size is None else (int(image_size[0]), int(image_size[1]))
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        self._records[cls].append(_Record(K, R_gt, t_gt, R_est, t_est, image_key, size))

    def __len__(self) -> int:
        return sum(len(r) for r in self._records.values())

    def reset(self) -> None:
        """Forget all recorded poses (e.g. at the start of a validation epoch)."""
        self._records = {cls: [] for cls in self.objects}

    def state(self) -> dict[int, list]:
        """The recorded poses (picklable), to send to another process and :meth:`merge` there."""
        return self._records

    def merge(self, states: Sequence[dict[int, list]]) -> None:
        """Replace the records by the concatenation of ``states`` (e.g. every DDP rank's, in rank order)."""
        self._records = {cls: [r for st in states for r in st.get(cls, [])] for cls in self.objects}

    # computation --------------------------------------------------------------------------
    def uses_adds(self, cls: int) -> bool:
        return self.adds_for_symmetric and self.objects[cls].symmetric

    def errors(self, cls: int, chunk: int = 32) -> dict[str, np.ndarray]:
        """Per-pose errors of class ``cls`` over the poses with an estimate, in record order.

        Keys: ``index`` (record indices), ``proj_px``, ``add_m`` (ADD or ADD-S, as evaluated),
        ``rot_deg``, ``trans_m`` and, when computed, ``iou``; all (M,).
        """
        obj = self.objects[cls]
        recs = self._records[cls]
        index = np.array([i for i, r in enumerate(recs) if r.R_est is not None], dtype=np.int64)
        out: dict[str, list[np.ndarray]] = {"proj_px": [], "add_m": [], "rot_deg": [], "trans_m": []}
        adds = self.uses_adds(cls)
        for start in range(0, len(index), chunk):
            sel = [recs[i] for i in index[start : start + chunk]]
            K = np.stack([r.K for r in sel])
            R_gt, t_gt = np.stack([r.R_gt for r in sel]), np.stack([r.t_gt for r in sel])
            R_est, t_est = np.stack([r.R_est for r in sel]), np.stack([r.t_est for r in sel])
            out["proj_px"].append(projection_errors(obj.vertices, K, R_gt, t_gt, R_est, t_est))
            if adds:
                out["add_m"].append(adds_errors(obj.vertices, R_gt, t_gt, R_est, t_est))
            else:
                out["add_m"].append(add_errors(obj.vertices, R_gt, t_gt, R_est, t_est))
            out["rot_deg"].append(rotation_errors_deg(R_gt, R_est))
            out["trans_m"].append(translation_errors(t_gt, t_est))
        result = {k: np.concatenate(v) if v else np.zeros(0) for k, v in out.items()}
        result["index"] = index
        if self.compute_iou and len(obj.faces):
            if cls not in self._closed:
                self._closed[cls] = is_closed_outward(obj.vertices, obj.faces)
            closed = self._closed[cls]
            result["iou"] = np.array(
                [
                    mask_iou(obj.vertices, obj.faces, r.K, r.R_gt, r.t_gt, r.R_est, r.t_est, r.image_size, closed)
                    for r in (recs[i] for i in index)
                ],
                dtype=np.float64,
            )
        return result

    def object_summary(self, cls: int) -> dict:
        """Summary of one object: accuracies (%), curves, mean/median errors, counts."""
        obj = self.objects[cls]
        n = len(self._records[cls])
        err = self.errors(cls)
        m = len(err["index"])
        has_iou = "iou" in err
        res: dict = {
            "name": obj.name,
            "cls": int(cls),
            "obj_id": int(obj.obj_id),
            "diameter_m": float(obj.diameter),
            "add_metric": "ADD-S" if self.uses_adds(cls) else "ADD",
            "n": n,
            "n_missing": n - m,
            self.proj_key: _percent(err["proj_px"] < self.proj_threshold_px, n),
        }
        for f in self.add_fractions:
            res[self.add_key(f)] = _percent(err["add_m"] < f * obj.diameter, n)
        res[self.cm_deg_key] = _percent(
            (err["trans_m"] < self.max_translation_m) & (err["rot_deg"] < self.max_rotation_deg), n
        )
        res[self.iou_key] = _percent(err["iou"] > self.iou_threshold, n) if has_iou else None
        res["proj_curve"] = {
            "thresholds_px": self.proj_curve_px.tolist(),
            "accuracy": [_percent(err["proj_px"] < th, n) for th in self.proj_curve_px],
        }
        res["add_curve"] = {
            "fractions": self.add_curve_fractions.tolist(),
            "accuracy": [_percent(err["add_m"] < f * obj.diameter, n) for f in self.add_curve_fractions],
        }
        for key, unit in (("proj", "px"), ("add", "m"), ("rot", "deg"), ("trans", "m")):
            values = err[f"{key}_{unit}"]
            res[f"{key}_err_mean_{unit}"] = _stat(values, np.mean)
            res[f"{key}_err_median_{unit}"] = _stat(values, np.median)
        res["iou_mean"] = _stat(err["iou"], np.mean) if has_iou else None
        return res

    def summary(self) -> dict:
        """``{"objects": {name: object summary}, "mean": {...}}``.

        ``mean`` averages each accuracy and curve over the objects that have poses (``iou50`` over
        those that have faces; None if none), and sums ``n`` and ``n_missing``. Accuracies are
        percentages; an object without poses has None accuracies and is left out of the mean.
        """
        per = {}
        for cls, obj in self.objects.items():
            name = obj.name if obj.name not in per else f"{obj.name}_{cls}"
            per[name] = self.object_summary(cls)
        used = [s for s in per.values() if s["n"] > 0]
        mean: dict = {"n": sum(s["n"] for s in per.values()), "n_missing": sum(s["n_missing"] for s in per.values())}
        for key in self.metric_keys():
            vals = [s[key] for s in used if s[key] is not None]
            mean[key] = float(np.mean(vals)) if vals else None
        for curve in ("proj_curve", "add_curve"):
            if used:
                axis = "thresholds_px" if curve == "proj_curve" else "fractions"
                acc = np.mean([s[curve]["accuracy"] for s in used], axis=0)
                mean[curve] = {axis: used[0][curve][axis], "accuracy": acc.tolist()}
        return {"objects": per, "mean": mean}

    def flat_summary(self, summary: dict | None = None) -> dict[str, float]:
        """Scalar metrics for a logger: ``proj5`` … (mean over objects) and ``<name>/proj5`` …;
        keys whose value is None or NaN are left out."""
        summary = self.summary() if summary is None else summary
        flat: dict[str, float] = {}
        for prefix, block in [("", summary["mean"])] + [(f"{k}/", v) for k, v in summary["objects"].items()]:
            for key in self.metric_keys() + ["n_missing"]:
                value = block.get(key)
                if value is not None and not (isinstance(value, float) and math.isnan(value)):
                    flat[prefix + key] = float(value)
        return flat


# ----------------------------------------------------------------------------- detection AP
def box_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """IoU (N,M) of 2D boxes (N,4) and (M,4) given as ``[x_min, y_min, x_max, y_max]`` px."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 4)
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(hi - lo, 0, None).prod(-1)
    area_a = np.clip(a[:, 2:] - a[:, :2], 0, None).prod(-1)
    area_b = np.clip(b[:, 2:] - b[:, :2], 0, None).prod(-1)
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def match_detections(
    det_boxes: np.ndarray, det_scores: np.ndarray, gt_boxes: np.ndarray, iou_threshold: float = 0.5
) -> np.ndarray:
    """True positives (M,) bool of one image and one class.

    Detections are taken by descending score; each takes the still unmatched ground-truth box with
    the highest IoU if that IoU exceeds ``iou_threshold``, else it is a false positive.
    """
    scores = np.asarray(det_scores, dtype=np.float64).reshape(-1)
    tp = np.zeros(len(scores), dtype=bool)
    gt = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
    if len(scores) == 0 or len(gt) == 0:
        return tp
    iou = box_iou(det_boxes, gt)
    free = np.ones(len(gt), dtype=bool)
    for i in np.argsort(-scores, kind="stable"):
        cand = np.where(free, iou[i], -1.0)
        j = int(np.argmax(cand))
        if cand[j] > iou_threshold:
            tp[i], free[j] = True, False
    return tp


def average_precision(scores: np.ndarray, true_positive: np.ndarray, num_gt: int):
    """AP and precision-recall curve of ranked detections.

    Args:
        scores: (M,) detection scores; true_positive: (M,) bool; num_gt: ground-truth count.

    Returns:
        ``(ap, precision (M,), recall (M,))`` in [0, 1], detections by descending score; AP is the
        area under the monotone (interpolated) precision envelope over all recall points (PASCAL VOC
        2010+). ``ap`` is None when ``num_gt`` is 0.
    """
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    tp = np.asarray(true_positive, dtype=bool)[order]
    ctp = np.cumsum(tp)
    precision = ctp / np.arange(1, len(tp) + 1)
    if num_gt == 0:
        return None, precision, np.zeros(len(tp))
    recall = ctp / num_gt
    envelope = np.maximum.accumulate(np.concatenate([precision, [0.0]])[::-1])[::-1]
    steps = np.diff(np.concatenate([[0.0], recall]))
    return float((steps * envelope[: len(tp)]).sum()), precision, recall


class DetectionEvaluator:
    """Detection quality for multi-object scenes: per class AP at 2D-box IoU > ``iou_threshold``.

    ``add`` one image at a time; ``summary()`` gives per class ``ap`` (%, key ``ap50`` by default),
    the precision-recall curve, counts, and the mean over classes with ground truth (``map50``).
    """

    def __init__(self, iou_threshold: float = 0.5, class_names: Mapping[int, str] | None = None) -> None:
        self.iou_threshold = float(iou_threshold)
        self.class_names = dict(class_names or {})
        self._scores: dict[int, list[np.ndarray]] = {}
        self._tp: dict[int, list[np.ndarray]] = {}
        self._num_gt: dict[int, int] = {}

    def state(self) -> dict[str, dict]:
        """The recorded matches (picklable), to send to another process and :meth:`merge` there."""
        return {"scores": self._scores, "tp": self._tp, "num_gt": self._num_gt}

    def merge(self, states: Sequence[dict[str, dict]]) -> None:
        """Replace the records by the union of ``states`` (e.g. every DDP rank's, in rank order)."""
        classes = sorted({c for st in states for c in st["num_gt"]} | {c for st in states for c in st["scores"]})
        self._scores = {c: [a for st in states for a in st["scores"].get(c, [])] for c in classes}
        self._tp = {c: [a for st in states for a in st["tp"].get(c, [])] for c in classes}
        self._num_gt = {c: sum(st["num_gt"].get(c, 0) for st in states) for c in classes}

    @property
    def ap_key(self) -> str:
        return f"ap{round(100 * self.iou_threshold):d}"

    def add(self, det_cls, det_scores, det_boxes, gt_cls, gt_boxes) -> None:
        """One image: detections ``det_cls`` (M,), ``det_scores`` (M,), ``det_boxes`` (M,4) px and
        ground truth ``gt_cls`` (G,), ``gt_boxes`` (G,4) px (``[x_min, y_min, x_max, y_max]``)."""
        det_cls = np.asarray(det_cls, dtype=np.int64).reshape(-1)
        det_scores = np.asarray(det_scores, dtype=np.float64).reshape(-1)
        det_boxes = np.asarray(det_boxes, dtype=np.float64).reshape(-1, 4)
        gt_cls = np.asarray(gt_cls, dtype=np.int64).reshape(-1)
        gt_boxes = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
        if not (len(det_cls) == len(det_scores) == len(det_boxes)) or len(gt_cls) != len(gt_boxes):
            raise ValueError(
                f"detections ({len(det_cls)} classes, {len(det_scores)} scores, {len(det_boxes)} boxes) or "
                f"ground truth ({len(gt_cls)} classes, {len(gt_boxes)} boxes) differ in length"
            )
        for c in np.union1d(det_cls, gt_cls):
            d, g = det_cls == c, gt_cls == c
            tp = match_detections(det_boxes[d], det_scores[d], gt_boxes[g], self.iou_threshold)
            self._scores.setdefault(int(c), []).append(det_scores[d])
            self._tp.setdefault(int(c), []).append(tp)
            self._num_gt[int(c)] = self._num_gt.get(int(c), 0) + int(g.sum())

    def summary(self) -> dict:
        """``{"classes": {name: {ap50, precision, recall, n_gt, n_det}}, "map50": %}``."""
        classes = {}
        for c in sorted(self._scores):
            scores, tp = np.concatenate(self._scores[c]), np.concatenate(self._tp[c])
            ap, precision, recall = average_precision(scores, tp, self._num_gt[c])
            classes[self.class_names.get(c, str(c))] = {
                "cls": c,
                self.ap_key: None if ap is None else 100.0 * ap,
                "precision": precision.tolist(),
                "recall": recall.tolist(),
                "n_gt": self._num_gt[c],
                "n_det": int(len(scores)),
            }
        aps = [v[self.ap_key] for v in classes.values() if v[self.ap_key] is not None]
        return {"classes": classes, f"m{self.ap_key}": float(np.mean(aps)) if aps else None}


def detection_box(points_2d: np.ndarray) -> np.ndarray:
    """2D box (4,) used for detection matching: the tight box of the 8 projected corners (9,2)."""
    return bbox_2d(np.asarray(points_2d, dtype=np.float64).reshape(-1, 2)[1:9])


# ----------------------------------------------------------------------------- BOP results CSV
BOP_HEADER = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]


@dataclass
class BopResult:
    """One estimate of a BOP results file. ``t`` is in metres here (mm in the file); ``time`` in
    seconds for the whole image, −1 if unknown."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t: np.ndarray
    time: float = -1.0


def write_bop_csv(path: str | Path, results: Iterable[BopResult], overwrite: bool = False) -> Path:
    """Write results as BOP CSV (``scene_id,im_id,obj_id,score,R,t,time``; R row-major, t in mm).

    Raises FileExistsError if ``path`` exists and ``overwrite`` is False, ValueError on a non-finite pose.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [",".join(BOP_HEADER)]
    for i, r in enumerate(results):
        R = np.asarray(r.R, dtype=np.float64).reshape(9)
        t_mm = 1000.0 * np.asarray(r.t, dtype=np.float64).reshape(3)
        if not (np.isfinite(R).all() and np.isfinite(t_mm).all() and math.isfinite(r.score)):
            raise ValueError(f"result {i} (scene {r.scene_id}, image {r.im_id}, obj {r.obj_id}) is not finite")
        lines.append(
            f"{int(r.scene_id)},{int(r.im_id)},{int(r.obj_id)},{float(r.score):.6g},"
            f"{' '.join(f'{x:.10g}' for x in R)},{' '.join(f'{x:.6f}' for x in t_mm)},{float(r.time):.6g}"
        )
    path.write_text("\n".join(lines) + "\n")
    return path


def read_bop_csv(path: str | Path, rotation_tol: float = 1e-3) -> list[BopResult]:
    """Read a BOP results CSV; every malformed row raises ValueError naming ``file:line``.

    Checks: the header, 7 fields, integer ids ≥ 0, finite score, 9 numbers for R forming a rotation
    (‖RᵀR − I‖ and |det R − 1| ≤ ``rotation_tol``), 3 numbers for t (mm, returned in m), time ≥ 0 or −1.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"BOP results file not found: {path}")
    results = []
    with path.open(newline="") as fh:
        rows = csv.reader(fh)
        header = next(rows, None)
        if header is None or [h.strip() for h in header] != BOP_HEADER:
            raise ValueError(f"{path}:1: header must be {','.join(BOP_HEADER)}, got {header}")
        for row in rows:
            where = f"{path}:{rows.line_num}"
            if not row or all(not c.strip() for c in row):
                continue  # blank line
            if len(row) != 7:
                raise ValueError(f"{where}: expected 7 comma-separated fields, got {len(row)}")
            results.append(_parse_bop_row(row, where, rotation_tol))
    return results


def _parse_bop_row(row: list[str], where: str, rotation_tol: float) -> BopResult:
    def numbers(field: str, name: str, count: int) -> np.ndarray:
        try:
            vals = np.array([float(x) for x in field.split()], dtype=np.float64)
        except ValueError:
            raise ValueError(f"{where}: {name} must be {count} numbers separated by spaces, got {field!r}") from None
        if len(vals) != count or not np.isfinite(vals).all():
            raise ValueError(f"{where}: {name} must be {count} finite numbers, got {field!r}")
        return vals

    ids = []
    for name, field in zip(BOP_HEADER[:3], row[:3]):
        try:
            ids.append(int(field))
        except ValueError:
            raise ValueError(f"{where}: {name} must be an integer, got {field!r}") from None
        if ids[-1] < 0:
            raise ValueError(f"{where}: {name} must be ≥ 0, got {ids[-1]}")
    score = numbers(row[3], "score", 1)[0]
    R = numbers(row[4], "R", 9).reshape(3, 3)
    if np.abs(R.T @ R - np.eye(3)).max() > rotation_tol or abs(np.linalg.det(R) - 1.0) > rotation_tol:
        raise ValueError(f"{where}: R is not a rotation matrix: {row[4]!r}")
    t = numbers(row[5], "t", 3) / 1000.0
    time = numbers(row[6], "time", 1)[0]
    if time < 0 and time != -1:
        raise ValueError(f"{where}: time must be ≥ 0 s or -1 (unknown), got {time}")
    return BopResult(ids[0], ids[1], ids[2], float(score), R, t, float(time))
