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

#: LINEMOD / Occlusion camera intrinsics (DESIGN §3.1), pixels.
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

    The farthest pair always lies on the convex hull, so only hull vertices are compared.
    """
    v = _as_points(vertices, 3, "vertices")
    try:
        hull = v[ConvexHull(v).vertices]
    except (QhullError, ValueError):  # flat or tiny point sets: compare them all
        hull = v
    best = 0.0
    for start in range(0, len(hull), 1024):  # blocks bound the memory of the pairwise distances
        block = hull[start : start + 1024]
        d2 = ((block[:, None, :] - hull[None, :, :]) ** 2).sum(-1)
        best = max(best, float(d2.max()))
    return float(np.sqrt(best))


def project(points: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Pinhole projection of model points (N,3) under pose (R (3,3), t (3,)) to pixels (N,2)."""
    p = _as_points(points, 3, "points")
    cam = p @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64).reshape(1, 3)
    uvw = cam @ np.asarray(K, dtype=np.float64).T
    return uvw[:, :2] / uvw[:, 2:3]


def bbox_2d(points: np.ndarray) -> np.ndarray:
    """Tight 2D box ``[x_min, y_min, x_max, y_max]`` (4,) of image points (N,2)."""
    p = _as_points(points, 2, "points")
    return np.concatenate([p.min(axis=0), p.max(axis=0)])


class PnPResult(tuple):
    """``(R (3,3), t (3,))`` that also carries ``ok`` and ``reason``.

    Unpacks as ``R, t = result``. A failed solve has ``ok = False``, a reason, and R = I, t = 0, so
    that no NaN pose ever leaves this module.
    """

    ok: bool
    reason: str

    def __new__(cls, R: np.ndarray, t: np.ndarray, ok: bool = True, reason: str = "") -> "PnPResult":
        self = super().__new__(cls, (R, t))
        self.ok = ok
        self.reason = reason
        return self

    @property
    def R(self) -> np.ndarray:
        return self[0]

    @property
    def t(self) -> np.ndarray:
        return self[1]

    @classmethod
    def failure(cls, reason: str) -> "PnPResult":
        return cls(np.eye(3), np.zeros(3), ok=False, reason=reason)

    def __repr__(self) -> str:
        return f"PnPResult(ok={self.ok}, reason={self.reason!r}, t={self.t})"


PNP_METHODS = ("epnp_lm", "iterative")


def solve_pnp(
    object_points: np.ndarray,
    image_points: np.ndarray,
    K: np.ndarray,
    method: str = "epnp_lm",
) -> PnPResult:
    """Pose (R, t) from 3D–2D correspondences, no lens distortion.

    Args:
        object_points: (N,3) model points, metres.
        image_points: (N,2) their pixels.
        K: (3,3) intrinsics.
        method: ``"epnp_lm"`` (EPnP then Levenberg–Marquardt refinement; default) or
            ``"iterative"`` (OpenCV SOLVEPNP_ITERATIVE without a guess, as the released code).

    Returns:
        :class:`PnPResult`; degenerate input (non-finite values, < 4 points, collinear points,
        OpenCV failure, a solution behind the camera) gives ``ok = False`` and a reason.
    """
    if method not in PNP_METHODS:
        raise ValueError(f"unknown PnP method {method!r}; choose one of {PNP_METHODS}")
    obj = np.asarray(object_points, dtype=np.float64)
    img = np.asarray(image_points, dtype=np.float64)
    if obj.ndim != 2 or obj.shape[1] != 3 or img.ndim != 2 or img.shape[1] != 2 or len(obj) != len(img):
        raise ValueError(
            f"solve_pnp needs object_points (N,3) and image_points (N,2), got {obj.shape} and {img.shape}"
        )
    if len(obj) < 4:
        return PnPResult.failure(f"PnP needs at least 4 points, got {len(obj)}")
    if not (np.isfinite(obj).all() and np.isfinite(img).all()):
        return PnPResult.failure("non-finite object or image points")
    if _rank(obj) < 2 or _rank(img) < 2:
        return PnPResult.failure("points are collinear (degenerate configuration)")
    K = np.asarray(K, dtype=np.float64)
    dist = np.zeros(8)
    try:
        if method == "iterative":
            ok, rvec, tvec = cv2.solvePnP(
                obj.astype(np.float32), img.astype(np.float32), K, dist, flags=cv2.SOLVEPNP_ITERATIVE
            )
        else:
            ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_EPNP)
            if ok:
                rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    except cv2.error as err:
        return PnPResult.failure(f"OpenCV solvePnP failed: {err.msg if hasattr(err, 'msg') else err}")
    if not ok or not (np.isfinite(rvec).all() and np.isfinite(tvec).all()):
        return PnPResult.failure("OpenCV solvePnP found no solution")
    R, _ = cv2.Rodrigues(rvec)
    t = tvec.reshape(3)
    if t[2] <= 0:
        return PnPResult.failure(f"solution lies behind the camera (t_z = {t[2]:.4g})")
    return PnPResult(R, t, ok=True)


def _rank(points: np.ndarray, rel_tol: float = 1e-9) -> int:
    """Affine rank of a point set (N,D): 0 for one point, 1 for a line, 2 for a plane, …"""
    centred = points - points.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    scale = max(float(np.abs(points).max()), 1e-12)
    return int((s > rel_tol * scale * np.sqrt(len(points))).sum())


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

    LINEMOD meshes are in metres (scale 1), BOP meshes in millimetres (scale 0.001). Warns when the
    resulting diameter is outside :data:`PLAUSIBLE_DIAMETER_M`, which usually means a wrong scale.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as err:  # trimesh raises many types; name the file
        raise ValueError(f"cannot read mesh {path}: {err}") from err
    vertices = np.asarray(loaded.vertices, dtype=np.float64) * scale
    if len(vertices) == 0:
        raise ValueError(f"mesh {path} has no vertices")
    faces = np.asarray(loaded.faces, dtype=np.int64).reshape(-1, 3)
    colors = None
    visual = getattr(loaded, "visual", None)
    if visual is not None and getattr(visual, "kind", None) == "vertex":
        colors = np.asarray(visual.vertex_colors)[:, :3].astype(np.uint8)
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
    a = a / np.linalg.norm(a)
    R, _ = cv2.Rodrigues(a * angle_rad)
    return R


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
