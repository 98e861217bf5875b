"""Control points, camera projection, PnP and mesh loading.

Units: metres and radians for 3D quantities, pixels for image points. Rotations are (3,3) matrices
mapping model coordinates to camera coordinates, ``x_cam = R @ x_model + t``.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from singleshot6d.core.lm import refine_pose_lm, rotation_from_vectors

#: LINEMOD / Occlusion camera intrinsics (docs/method.md, "Data layouts"), pixels.
LINEMOD_K = np.array(
    [[572.4114, 0.0, 325.2611], [0.0, 573.5704, 242.0489], [0.0, 0.0, 1.0]], dtype=np.float64
)
#: LINEMOD image size ``(width, height)`` in pixels.
LINEMOD_IMAGE_SIZE = (640, 480)

#: A mesh whose diameter falls outside this range (metres) is probably in the wrong unit.
PLAUSIBLE_DIAMETER_M = (1e-3, 10.0)


def camera_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(3,3) pinhole intrinsics from focal lengths and principal point, all in pixels."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def bbox_corners(vertices: np.ndarray) -> np.ndarray:
    """The 8 corners (8,3) of the axis-aligned box of ``vertices`` (N,3).

    Order: binary xyz with z fastest: ``[minx,miny,minz] [minx,miny,maxz] [minx,maxy,minz] … [maxx,maxy,maxz]``.
    """
    v = _as_points(vertices, 3, "vertices")
    lo, hi = v.min(axis=0), v.max(axis=0)
    bits = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=bool)
    return np.where(bits, hi, lo)


def control_points(vertices: np.ndarray) -> np.ndarray:
    """The 9 control points (9,3): the model origin followed by :func:`bbox_corners`."""
    return np.vstack([np.zeros((1, 3)), bbox_corners(vertices)])


def diameter(vertices: np.ndarray) -> float:
    """Exact maximum pairwise distance between vertices (N,3), in the vertices' unit.

    The farthest pair always lies on the convex hull, so only hull vertices are compared (a
    100k-vertex mesh has a few thousand). Flat point sets use their 2D hull in their own plane,
    collinear ones their two extremes, so no input falls back to an O(N²) pass.
    """
    v = _as_points(vertices, 3, "vertices")
    centred = v - v.mean(axis=0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    rank = int((s > 1e-9 * max(float(s[0]), 1e-300)).sum()) if len(v) > 1 else 0
    if rank <= 1:  # one point or a line: the extremes along the principal axis
        along = centred @ vt[0]
        return float(np.linalg.norm(v[np.argmax(along)] - v[np.argmin(along)]))
    coords = v if rank == 3 else centred @ vt[:2].T
    try:
        hull = v[ConvexHull(coords).vertices]
    except (QhullError, ValueError):  # nearly degenerate: joggled hull keeps every extreme point
        hull = v[ConvexHull(coords, qhull_options="QJ").vertices]
    # squared distances by |a|² + |b|² − 2ab (BLAS), in blocks that bound the memory; the best
    # pair's distance is then recomputed directly, so rounding in the expansion cannot leak out
    hull = hull - hull.mean(axis=0)
    sq = (hull**2).sum(axis=1)
    best, pair = -1.0, (0, 0)
    for start in range(0, len(hull), 2048):
        block = hull[start : start + 2048]
        d2 = block @ hull.T
        d2 *= -2.0
        d2 += sq[None, :]
        d2 += sq[start : start + 2048, None]
        i, j = np.unravel_index(int(np.argmax(d2)), d2.shape)
        if d2[i, j] > best:
            best, pair = float(d2[i, j]), (start + i, j)
    return float(np.linalg.norm(hull[pair[0]] - hull[pair[1]]))


def project(points: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Pinhole projection of model points (N,3) under pose (R (3,3), t (3,)) to pixels (N,2).

    Also for n poses at once: points (n,N,3) or (N,3), K (n,3,3) or (3,3), R (n,3,3), t (n,3) →
    (n,N,2)."""
    R = np.asarray(R, dtype=np.float64)
    if R.ndim == 2:
        p = _as_points(points, 3, "points")
        t = np.asarray(t, dtype=np.float64).reshape(1, 3)
    else:
        p = np.asarray(points, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64)[..., None, :]
    cam = p @ np.swapaxes(R, -1, -2) + t
    uvw = cam @ np.swapaxes(np.asarray(K, dtype=np.float64), -1, -2)
    return uvw[..., :2] / uvw[..., 2:3]


def bbox_2d(points: np.ndarray) -> np.ndarray:
    """Tight 2D box ``[x_min, y_min, x_max, y_max]`` (4,) of image points (N,2)."""
    p = _as_points(points, 2, "points")
    return np.concatenate([p.min(axis=0), p.max(axis=0)])


class PnPResult(tuple):
    """``(R (3,3), t (3,))`` that also carries ``ok``, ``reason`` and ``reprojection_px``.

    Unpacks as ``R, t = result``. A failed solve has ``ok = False``, a reason, and R = I, t = 0, so
    that no NaN pose ever leaves this module. ``reprojection_px`` is the mean distance (px) between
    the image points and the reprojected object points (NaN on failure): large values mean the 2D
    points do not fit any pose well.
    """

    ok: bool
    reason: str
    reprojection_px: float

    def __new__(
        cls, R: np.ndarray, t: np.ndarray, ok: bool = True, reason: str = "", reprojection_px: float = float("nan")
    ) -> "PnPResult":
        self = super().__new__(cls, (R, t))
        self.ok = ok
        self.reason = reason
        self.reprojection_px = reprojection_px
        return self

    @property
    def R(self) -> np.ndarray:
        return self[0]

    @property
    def t(self) -> np.ndarray:
        return self[1]

    def __getnewargs__(self) -> tuple:  # pickling (e.g. across DataLoader workers) keeps ok/reason
        return (self[0], self[1], self.ok, self.reason, self.reprojection_px)

    @classmethod
    def failure(cls, reason: str) -> "PnPResult":
        return cls(np.eye(3), np.zeros(3), ok=False, reason=reason)

    def __repr__(self) -> str:
        return f"PnPResult(ok={self.ok}, reason={self.reason!r}, t={self.t}, reprojection_px={self.reprojection_px:.3g})"


PNP_METHODS = ("sqpnp_lm", "epnp_lm", "iterative", "sqpnp")
#: The default PnP: SQPnP's globally optimal start, then the least-squares reprojection pose.
DEFAULT_PNP_METHOD = "sqpnp_lm"
#: OpenCV's SQPnP refuses image points whose normalised coordinates ``((u − cx)/fx, (v − cy)/fy)`` vary
#: less than this (their mean squared distance from their mean; OpenCV's ``POINT_VARIANCE_THRESHOLD``), i.e. an
#: object a few pixels across (3 px at a focal length of 400 px). Such problems start from EPnP (IPPE
#: for coplanar points) instead; the margin keeps clear of the threshold's exact rounding.
SQPNP_MIN_IMAGE_VARIANCE = 1.1e-5
#: Up to this many problems the ``_lm`` methods refine with OpenCV's ``solvePnPRefineLM`` one at a
#: time; more go to the batched :func:`refine_pose_lm`, which costs less from there on (timings:
#: docs/loss.md, "Measured"). Both reach the same least-squares pose (to ~1e-7).
OPENCV_LM_MAX_PROBLEMS = 4


def solve_pnp(
    object_points: np.ndarray,
    image_points: np.ndarray,
    K: np.ndarray,
    method: str = DEFAULT_PNP_METHOD,
) -> PnPResult:
    """Pose (R, t) from 3D–2D correspondences, no lens distortion.

    Args:
        object_points: (N,3) model points, metres.
        image_points: (N,2) their pixels.
        K: (3,3) intrinsics.
        method: ``"sqpnp_lm"`` (default: OpenCV's SQPnP, globally optimal for its object-space error,
            then the Levenberg–Marquardt refinement of the reprojection error of
            :func:`refine_pose_lm`), ``"epnp_lm"`` (the same refinement from OpenCV's EPnP; for coplanar
            object points IPPE replaces EPnP, which is inaccurate there), ``"iterative"`` (OpenCV
            SOLVEPNP_ITERATIVE without a guess, as the released code; it needs ≥ 6 points unless they
            are coplanar) or ``"sqpnp"`` (SQPnP without refinement). The SQPnP methods start from
            EPnP/IPPE where the image points span only a few pixels (:data:`SQPNP_MIN_IMAGE_VARIANCE`).

    Returns:
        :class:`PnPResult`; degenerate input (non-finite values, < 4 points, collinear points,
        OpenCV failure, a solution behind the camera) gives ``ok = False`` and a reason.
    """
    obj = np.asarray(object_points, dtype=np.float64)
    img = np.asarray(image_points, dtype=np.float64)
    if obj.ndim != 2 or obj.shape[1] != 3 or img.ndim != 2 or img.shape[1] != 2 or len(obj) != len(img):
        raise ValueError(
            f"solve_pnp needs object_points (N,3) and image_points (N,2), got {obj.shape} and {img.shape}"
        )
    return solve_pnp_batch(obj[None], img[None], K, method=method)[0]


def solve_pnp_batch(
    object_points: np.ndarray,
    image_points: np.ndarray,
    K: np.ndarray,
    method: str = DEFAULT_PNP_METHOD,
) -> list[PnPResult]:
    """:func:`solve_pnp` of n problems at once: ``object_points`` (n,N,3) m, ``image_points`` (n,N,2)
    px, ``K`` (3,3) or (n,3,3). The checks (finite values, affine ranks by one batched SVD, K) and the
    residuals run batched, the OpenCV solve per problem, and the refinement of the ``_lm`` methods
    batched for more than :data:`OPENCV_LM_MAX_PROBLEMS` problems. Returns n :class:`PnPResult`."""
    if method not in PNP_METHODS:
        raise ValueError(f"unknown PnP method {method!r}; choose one of {PNP_METHODS}")
    obj = np.asarray(object_points, dtype=np.float64)
    img = np.asarray(image_points, dtype=np.float64)
    if obj.ndim != 3 or obj.shape[2] != 3 or img.ndim != 3 or img.shape[2] != 2 or obj.shape[:2] != img.shape[:2]:
        raise ValueError(
            f"solve_pnp_batch needs object_points (n,N,3) and image_points (n,N,2), got {obj.shape} and {img.shape}"
        )
    n, N = obj.shape[:2]
    Ks = np.asarray(K, dtype=np.float64)
    if Ks.shape == (3, 3):
        Ks = np.broadcast_to(Ks, (n, 3, 3))
    if Ks.shape != (n, 3, 3):
        raise ValueError(f"solve_pnp needs K (3,3){f' or ({n},3,3)' if n > 1 else ''}, got {Ks.shape}")
    reasons: list[str | None] = [None] * n
    if N < 4:
        return [PnPResult.failure(f"PnP needs at least 4 points, got {N}") for _ in range(n)]
    finite = np.isfinite(obj).all(axis=(1, 2)) & np.isfinite(img).all(axis=(1, 2))
    obj_rank = np.zeros(n, dtype=int)
    img_rank = np.zeros(n, dtype=int)
    m = int(finite.sum())
    both = np.zeros((2 * m, N, 3))  # one batched SVD for both: the image points as 3D points, z = 0
    both[:m], both[m:, :, :2] = obj[finite], img[finite]
    ranks = _rank(both)
    obj_rank[finite], img_rank[finite] = ranks[:m], ranks[m:]
    good_K = np.isfinite(Ks).all(axis=(1, 2)) & (Ks[:, 0, 0] > 0) & (Ks[:, 1, 1] > 0)
    for i in range(n):
        if not finite[i]:
            reasons[i] = "non-finite object or image points"
        elif obj_rank[i] < 2 or img_rank[i] < 2:
            reasons[i] = "points are collinear (degenerate configuration)"
        elif not good_K[i]:
            reasons[i] = "camera matrix K is not finite or has a non-positive focal length"
    rvec, t = np.zeros((n, 3)), np.zeros((n, 3))
    dist = np.zeros(8)
    flags = {"iterative": cv2.SOLVEPNP_ITERATIVE, "sqpnp": cv2.SOLVEPNP_SQPNP, "sqpnp_lm": cv2.SOLVEPNP_SQPNP}
    tiny = np.zeros(n, dtype=bool)  # image points too close together for SQPnP
    if method.startswith("sqpnp") and m:
        K_f = Ks[finite]
        with np.errstate(divide="ignore", invalid="ignore"):  # a bad K has its reason already
            xy = (img[finite] - K_f[:, None, :2, 2]) / np.stack([K_f[:, 0, 0], K_f[:, 1, 1]], -1)[:, None]
        tiny[finite] = ((xy - xy.mean(axis=1, keepdims=True)) ** 2).sum(-1).mean(-1) < SQPNP_MIN_IMAGE_VARIANCE
    for i in np.flatnonzero([r is None for r in reasons]):
        if method == "iterative":  # as the released code: float32 points
            args = (obj[i].astype(np.float32), img[i].astype(np.float32))
        else:
            args = (obj[i], img[i])
        flag = flags.get(method)
        if flag is None or tiny[i]:  # epnp_lm, or points SQPnP refuses
            flag = cv2.SOLVEPNP_IPPE if obj_rank[i] == 2 else cv2.SOLVEPNP_EPNP
        try:
            ok, r, tv = cv2.solvePnP(*args, Ks[i], dist, flags=flag)
        except cv2.error as err:
            message = " ".join(line.strip("> ").strip() for line in str(getattr(err, "err", None) or err).splitlines())
            reasons[i] = f"OpenCV solvePnP failed: {message}"
            continue
        if not ok or not (np.isfinite(r).all() and np.isfinite(tv).all()):
            reasons[i] = "OpenCV solvePnP found no solution"
            continue
        rvec[i], t[i] = r.ravel(), tv.ravel()
    solved = np.array([r is None for r in reasons])
    rvec[~solved], t[~solved] = 0.0, 0.0  # failures: R = I, t = 0
    batched_lm = method.endswith("_lm") and solved.sum() > OPENCV_LM_MAX_PROBLEMS
    if method.endswith("_lm") and not batched_lm:  # few problems: OpenCV's LM costs less than numpy's overheads
        for i in np.flatnonzero(solved):
            # (3,1) vectors: given (3,) ones, OpenCV 5.1 returns them unrefined
            r, tv = cv2.solvePnPRefineLM(obj[i], img[i], Ks[i], dist, rvec[i].reshape(3, 1), t[i].reshape(3, 1))
            rvec[i], t[i] = r.ravel(), tv.ravel()
    R = rotation_from_vectors(rvec)
    if batched_lm:
        R[solved], t[solved] = refine_pose_lm(obj[solved], img[solved], Ks[solved], R[solved], t[solved])
    residual = np.full(n, np.nan)
    if solved.any():
        with np.errstate(divide="ignore", invalid="ignore"):
            err = project(obj[solved], Ks[solved], R[solved], t[solved]) - img[solved]
            residual[solved] = np.linalg.norm(err, axis=-1).mean(axis=-1)
    out = []
    for i in range(n):
        if reasons[i] is None and t[i, 2] <= 0:
            reasons[i] = f"solution lies behind the camera (t_z = {t[i, 2]:.4g})"
        if reasons[i] is None:
            out.append(PnPResult(R[i], t[i], ok=True, reprojection_px=float(residual[i])))
        else:
            out.append(PnPResult.failure(reasons[i]))
    return out


def _rank(points: np.ndarray, rel_tol: float = 1e-9) -> np.ndarray:
    """Affine ranks (n,) of point sets (n,N,D): 0 for one point, 1 for a line, 2 for a plane, …"""
    if len(points) == 0:
        return np.zeros(0, dtype=int)
    centred = points - points.mean(axis=1, keepdims=True)
    s = np.linalg.svd(centred, compute_uv=False)
    scale = np.maximum(np.abs(points).max(axis=(1, 2)), 1e-12)
    return (s > (rel_tol * scale * np.sqrt(points.shape[1]))[:, None]).sum(axis=1)


def _as_points(points: np.ndarray, dim: int, name: str) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != dim or len(p) == 0:
        raise ValueError(f"{name} must be a non-empty ({'N'},{dim}) array, got shape {p.shape}")
    return p


@dataclass
class Mesh:
    """A triangle mesh: ``vertices`` (N,3) metres, ``faces`` (F,3) vertex indices."""

    vertices: np.ndarray
    faces: np.ndarray
    path: str = ""
    colors: np.ndarray | None = None  # (N,3) uint8 per-vertex colours, when the file has them


def load_mesh(path: str | Path, scale: float = 1.0) -> Mesh:
    """Load a PLY/OBJ/STL mesh with trimesh and multiply its coordinates by ``scale``.

    Vertex order is kept as in the file (``process=False``). A PLY without faces (a point cloud)
    gives ``faces`` of shape (0,3).

    LINEMOD meshes are in metres (scale 1), BOP meshes in millimetres (scale 0.001). Warns when the
    resulting diameter is outside :data:`PLAUSIBLE_DIAMETER_M`, which usually means a wrong scale.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"mesh {path}: scale must be a positive number, got {scale}")
    try:
        loaded = trimesh.load(path, process=False)
        if isinstance(loaded, trimesh.Scene):  # OBJ with several objects/materials: one mesh
            loaded = loaded.to_mesh()
    except Exception as err:  # trimesh raises many types; name the file
        raise ValueError(f"cannot read mesh {path}: {err}") from err
    vertices = np.asarray(loaded.vertices, dtype=np.float64) * scale
    if len(vertices) == 0:
        raise ValueError(f"mesh {path} has no vertices")
    if not np.isfinite(vertices).all():
        raise ValueError(f"mesh {path} has non-finite vertex coordinates")
    # a point cloud (PLY without faces) loads with no faces; IoU is then skipped for it
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    colors = None
    visual = getattr(loaded, "visual", None)
    if visual is not None and getattr(visual, "kind", None) == "vertex":
        colors = np.asarray(visual.vertex_colors)
    elif isinstance(loaded, trimesh.PointCloud):
        colors = np.asarray(loaded.colors)
    if colors is not None:
        colors = colors[:, :3].astype(np.uint8) if colors.ndim == 2 and len(colors) == len(vertices) else None
    d = diameter(vertices)
    lo, hi = PLAUSIBLE_DIAMETER_M
    if not lo <= d <= hi:
        warnings.warn(
            f"mesh {path}: diameter {d:.4g} m after scale {scale} looks like the wrong unit "
            f"(expected {lo}–{hi} m); BOP meshes are in millimetres (scale 0.001), LINEMOD in metres",
            stacklevel=2,
        )
    return Mesh(vertices=vertices, faces=faces, path=str(path), colors=colors)


@dataclass
class ObjectModel:
    """Everything the pipeline needs to know about one object class.

    ``vertices`` (N,3) metres, ``faces`` (F,3); ``diameter`` metres; ``cls`` the class index in the
    network; ``obj_id`` the BOP id (0 if none); ``symmetric`` selects ADD-S in evaluation.
    """

    name: str
    cls: int
    vertices: np.ndarray
    faces: np.ndarray
    diameter: float
    symmetric: bool = False
    obj_id: int = 0
    control_points: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.control_points = control_points(self.vertices)

    @classmethod
    def from_mesh(
        cls,
        name: str,
        class_index: int,
        mesh: Mesh,
        diameter_m: float | None = None,
        symmetric: bool = False,
        obj_id: int = 0,
    ) -> "ObjectModel":
        """Build from a :class:`Mesh`; the diameter is computed from the mesh unless given."""
        d = float(diameter_m) if diameter_m else diameter(mesh.vertices)
        return cls(name, class_index, mesh.vertices, mesh.faces, d, symmetric, obj_id)


def rotation_matrix(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """(3,3) rotation by ``angle_rad`` about ``axis`` (3,) (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    return rotation_from_vectors((a / np.linalg.norm(a) * angle_rad)[None])[0]


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random (3,3) rotation (from a random unit quaternion)."""
    q = rng.standard_normal(4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
