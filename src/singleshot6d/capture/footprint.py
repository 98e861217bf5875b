"""The object's footprint on the board: its most stable resting pose (trimesh), the outline of its
vertical projection onto the paper, a front mark, and the yaw that fits the outline into the fewest
squares.

Frames and units as in :mod:`singleshot6d.capture.board`: the board frame has z into the paper, so a
standing object's up is −z and its lowest point lies on the paper plane z = 0; model and board points
in metres, outlines and marks in board millimetres. The object's *front* is its model +x axis (its
+y axis where +x points up or down when it rests).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import ConvexHull

from singleshot6d.geometry import Mesh, rotation_matrix

#: Raster step of the projected outline, mm; the outline is grown by two steps so it holds every vertex.
OUTLINE_STEP_MM = 0.2


@dataclass(frozen=True)
class Footprint:
    """The object at rest with its chosen yaw, centred on the board origin: ``R`` (3,3) model → board
    rotation and ``t`` (3,) m (lowest point at z = 0, outline box centred on x = y = 0); ``outline_mm``
    (N,2) closed polygon of the vertical projection, board x, y mm (around the origin); ``front_mm``
    (2,2) the front arrow (from, to), mm; ``size_mm`` (2,) the outline's box (x, y extent)."""

    R: np.ndarray
    t: np.ndarray
    outline_mm: np.ndarray
    front_mm: np.ndarray
    size_mm: np.ndarray

    def moved(self, centre_m: np.ndarray) -> "Footprint":
        """The same footprint with its box centred on the board point ``centre_m`` (2,) m."""
        c = np.asarray(centre_m, dtype=np.float64)
        return Footprint(self.R, self.t + np.array([c[0], c[1], 0.0]), self.outline_mm + c * 1000.0,
                         self.front_mm + c * 1000.0, self.size_mm)


def resting_rotation(mesh: Mesh) -> np.ndarray:
    """(3,3) rotation of the model frame into a table frame (z up) in which the mesh rests on its most
    stable face (trimesh's ``compute_stable_poses``, quasi-static drop probabilities). The centre of
    mass is the mesh's where it encloses a volume, else its convex hull's."""
    import trimesh

    tm = trimesh.Trimesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64),
                         process=False)
    centre = tm.center_mass if tm.is_volume else tm.convex_hull.center_mass
    transforms, _ = trimesh.poses.compute_stable_poses(tm, center_mass=centre)
    return np.asarray(transforms[0][:3, :3], dtype=np.float64)


def _projection_mask(xy_mm: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Raster (uint8, 1 inside) of the projected triangles (vertices ``xy_mm`` (V,2) mm, ``faces``
    (F,3)) at :data:`OUTLINE_STEP_MM`, grown by two steps so that its outline holds every vertex, and
    its origin (2,) mm (the board point of pixel (0, 0)'s centre)."""
    pad = 4 * OUTLINE_STEP_MM
    lo = xy_mm.min(axis=0) - pad
    size = np.ceil((xy_mm.max(axis=0) + pad - lo) / OUTLINE_STEP_MM).astype(int) + 1
    mask = np.zeros((size[1], size[0]), dtype=np.uint8)
    px = np.round((xy_mm - lo) / OUTLINE_STEP_MM * 16).astype(np.int32)
    for tri in px[faces]:  # one call per triangle: a multi-polygon fillPoly fills even-odd
        cv2.fillConvexPoly(mask, tri, 1, cv2.LINE_8, 4)
    for p in np.round((xy_mm - lo) / OUTLINE_STEP_MM).astype(int):  # vertices alone (a point cloud, slivers)
        mask[p[1], p[0]] = 1
    mask = cv2.dilate(mask, np.ones((5, 5), np.uint8))
    return mask, lo


def outline(mask: np.ndarray, lo_mm: np.ndarray) -> np.ndarray:
    """(N,2) mm closed outline of a projection raster (:func:`_projection_mask`: ``mask``, ``lo_mm``);
    parts that do not touch are joined by their convex hull."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    points = contours[0] if len(contours) == 1 else cv2.convexHull(np.concatenate(contours))
    poly = cv2.approxPolyDP(points, 1.0, True).reshape(-1, 2)  # within 1 step of the raster outline
    return poly * OUTLINE_STEP_MM + lo_mm


def front_arrow(mask: np.ndarray, lo_mm: np.ndarray, front: np.ndarray) -> np.ndarray:
    """(2,2) mm arrow (from, to) inside the projection raster (``mask``, ``lo_mm``): from its point
    farthest from the outline, 3/4 of the way to the outline along ``front`` (2,) unit."""
    inside = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
    start = np.array(np.unravel_index(int(np.argmax(inside)), mask.shape)[::-1], dtype=np.float64)
    steps = 0
    while True:
        x, y = np.round(start + front * (steps + 1)).astype(int)
        if not (0 <= y < mask.shape[0] and 0 <= x < mask.shape[1] and mask[y, x]):
            break
        steps += 1
    return np.array([start, start + front * 0.75 * steps]) * OUTLINE_STEP_MM + lo_mm


def _best_yaw(xy: np.ndarray) -> float:
    """The yaw (rad) about the vertical that gives ``xy`` (N,2) the smallest axis-aligned box, its long
    side along y (down the page), in 1° steps."""
    best, best_yaw = np.inf, 0.0
    for deg in range(180):
        a = np.deg2rad(deg)
        c, s = np.cos(a), np.sin(a)
        p = xy @ np.array([[c, s], [-s, c]])
        w, h = np.ptp(p, axis=0)
        score = w * h + (1e-9 if w > h else 0.0)
        if score < best - 1e-12:
            best, best_yaw = score, a
    return best_yaw


def _front(R: np.ndarray) -> np.ndarray:
    """(2,) unit board x, y direction of the object's front under the model → board rotation ``R``."""
    front = R[:2, 0] if np.linalg.norm(R[:2, 0]) > 0.3 else R[:2, 1]
    return front / np.linalg.norm(front)


def footprint(mesh: Mesh) -> Footprint:
    """The object resting on its most stable face, yawed to fit a small box (long side along board
    y), centred on the board origin: see :class:`Footprint`."""
    rest = resting_rotation(mesh)
    flip = np.diag([1.0, -1.0, -1.0])  # table frame (z up) → board frame (z into the paper)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    rested = v @ (flip @ rest).T
    try:
        hull_xy = rested[ConvexHull(rested[:, :2]).vertices, :2]
    except Exception:  # noqa: BLE001 - a degenerate (flat or tiny) projection: all points
        hull_xy = rested[:, :2]
    yaw = _best_yaw(hull_xy)
    R = rotation_matrix(np.array([0.0, 0.0, 1.0]), yaw) @ flip @ rest
    front = _front(R)
    if front[1] > 1e-9 or abs(front[1]) <= 1e-9 and front[0] < 0:  # front towards the page top (−y)
        R = rotation_matrix(np.array([0.0, 0.0, 1.0]), np.pi) @ R
        front = -front
    p = v @ R.T
    lo, hi = p.min(axis=0), p.max(axis=0)
    t = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2]])
    p += t
    xy_mm = p[:, :2] * 1000.0
    mask, lo_mm = _projection_mask(xy_mm, np.asarray(mesh.faces, dtype=np.int64))
    return Footprint(R, t, outline(mask, lo_mm), front_arrow(mask, lo_mm, front), np.ptp(xy_mm, axis=0))
