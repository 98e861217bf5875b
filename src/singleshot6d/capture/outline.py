"""The mesh at a placement near the board's nominal one: its pose for a correction ``theta``, its
silhouette, and points on its outer outline with their image normals (what
:mod:`singleshot6d.capture.refine` aligns with the photos).

``theta`` = (dx mm, dy mm, yaw deg, tilt x deg, tilt y deg, 100·ln s) in the nominal board's frame. A
*photo* here is anything with ``K`` (3,3) px, the board pose ``R_cb`` (3,3), ``t_cb`` (3,) m and
``size`` (width, height) px.
"""
from __future__ import annotations

import numpy as np

from singleshot6d.capture.board import BoardSpec, Placement
from singleshot6d.core.raster import is_closed_outward, render_mask
from singleshot6d.geometry import Mesh

#: A mesh with more faces is rendered for the coarse search simplified to this many cells per axis.
COARSE_MAX_FACES = 2000
COARSE_CELLS = 48
#: Outline points per photo at most.
MAX_POINTS = 400


class PlacementModel:
    """The mesh at the placement ``theta`` in the nominal board's frame:
    ``X = c + Δ + s · (Rδ (R0 X_m + t0 − c) + h e_z)``, ``c`` the point of the paper below the model
    origin (the footprint's centre for a centred mesh), ``Rδ = Rz(yaw) Rx(tilt x) Ry(tilt y)``, ``h``
    the lift that keeps the lowest point (largest board z) where the nominal placement has it."""

    def __init__(self, spec: BoardSpec, mesh: Mesh):
        self.R0, self.t0 = np.asarray(spec.placement.R, np.float64), np.asarray(spec.placement.t, np.float64)
        self.vertices = np.asarray(mesh.vertices, np.float64)
        self.faces = np.asarray(mesh.faces, np.int64).reshape(-1, 3)
        self.centre = np.array([self.t0[0], self.t0[1], 0.0])
        self.placed = self.vertices @ self.R0.T + self.t0 - self.centre  # (N,3) about the centre
        self.bottom = float(self.placed[:, 2].max())
        self.closed = is_closed_outward(self.vertices, self.faces)
        self.edges, self.edge_faces = _edges(self.faces)
        if len(self.faces) > COARSE_MAX_FACES:  # the coarse search renders a simplified copy
            self.coarse_mesh = (*_clustered(self.vertices, self.faces, COARSE_CELLS), False)
        else:
            self.coarse_mesh = (self.vertices, self.faces, self.closed)
        self._last = (b"", (np.eye(3), np.zeros(3)))

    def affine(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(A (3,3), b (3,)): model → nominal board, ``X = A X_m + b`` (the last one is kept)."""
        key = np.asarray(theta, dtype=np.float64).tobytes()
        if key != self._last[0]:
            self._last = (key, self._affine(theta))
        return self._last[1]

    def _affine(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dx, dy, yaw, tx, ty, log_s = theta
        Rd = _rotation_zxy(*np.radians([yaw, tx, ty]))
        s = np.exp(log_s / 100.0)
        lift = self.bottom - float((self.placed @ Rd[2]).max())
        b = self.centre + np.array([dx, dy, 0.0]) / 1000.0 + s * (Rd @ (self.t0 - self.centre) + np.array([0, 0, lift]))
        return s * Rd @ self.R0, b

    def placement(self, theta: np.ndarray) -> Placement:
        """The rigid placement on the board as printed (its metres are the nominal ones / s)."""
        A, b = self.affine(theta)
        s = np.exp(theta[5] / 100.0)
        return Placement(A / s, b / s)

    def camera(self, photo, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M (3,3), m (3,)): model → camera of ``photo`` (M is s times a rotation)."""
        A, b = self.affine(theta)
        return photo.R_cb @ A, photo.R_cb @ b + photo.t_cb

    def silhouette(self, photo, theta: np.ndarray) -> np.ndarray:
        """bool (h,w) silhouette of the mesh in ``photo`` at ``theta``."""
        M, m = self.camera(photo, theta)
        return render_mask(self.vertices, self.faces, photo.K, M, m, photo.size, closed=self.closed)

    def coarse_silhouette(self, photo, theta: np.ndarray, factor: int, size: tuple[int, int]) -> np.ndarray:
        """bool silhouette at 1 / ``factor`` of the resolution, image ``size`` (w,h), of the simplified
        mesh when the mesh is large (:data:`COARSE_MAX_FACES`)."""
        K = np.diag([1 / factor, 1 / factor, 1.0]) @ photo.K
        K[:2, 2] += (1 / factor - 1) / 2  # pixel centres: u_small = (u + 0.5) / factor − 0.5
        M, m = self.camera(photo, theta)
        vertices, faces, closed = self.coarse_mesh
        return render_mask(vertices, faces, K, M, m, size, closed=closed)

    def outline_points(self, photo, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points on the outer silhouette at ``theta``: (model points (P,3) m, their outward image
        normals (P,2)), sampled every ~2 px along the silhouette edges, at most :data:`MAX_POINTS`."""
        M, m = self.camera(photo, theta)
        cam = self.vertices @ M.T + m
        if (cam[:, 2] <= 1e-6).any():
            return np.zeros((0, 3)), np.zeros((0, 2))
        a, b, c = cam[self.faces[:, 0]], cam[self.faces[:, 1]], cam[self.faces[:, 2]]
        facing = np.einsum("ij,ij->i", np.cross(b - a, c - a), a) < 0
        f1, f2 = self.edge_faces[:, 0], self.edge_faces[:, 1]
        rim = np.where(f2 < 0, True, facing[f1] != facing[np.maximum(f2, 0)])
        edges = self.edges[rim]
        uv = _to_pixels(cam, photo.K)
        p, q = uv[edges[:, 0]], uv[edges[:, 1]]
        counts = np.clip(np.ceil(np.linalg.norm(q - p, axis=1) / 2.0), 1, 50).astype(np.int64)
        which = np.repeat(np.arange(len(edges)), counts)
        lam = (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts) + 0.5) / np.repeat(counts, counts)
        points = self.vertices[edges[which, 0]] * (1 - lam[:, None]) + self.vertices[edges[which, 1]] * lam[:, None]
        pixels = p[which] * (1 - lam[:, None]) + q[which] * lam[:, None]
        direction = q[which] - p[which]
        normal = np.stack([direction[:, 1], -direction[:, 0]], axis=1)
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        silhouette = self.silhouette(photo, theta)
        width, height = photo.size

        def inside(xy: np.ndarray) -> np.ndarray:
            return silhouette[np.clip(np.round(xy[:, 1]).astype(int), 0, height - 1),
                              np.clip(np.round(xy[:, 0]).astype(int), 0, width - 1)]

        out_plus, out_minus = ~inside(pixels + 1.5 * normal), ~inside(pixels - 1.5 * normal)
        outer = out_plus ^ out_minus  # one side outside: the outer outline (not an inner fold)
        normal[out_minus] *= -1
        keep = np.flatnonzero(outer & (pixels[:, 0] > 2) & (pixels[:, 1] > 2) & (pixels[:, 0] < width - 3)
                              & (pixels[:, 1] < height - 3))
        if len(keep) > MAX_POINTS:
            keep = keep[np.linspace(0, len(keep) - 1, MAX_POINTS).round().astype(int)]
        return points[keep], normal[keep]

    def project(self, photo, theta: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Pixels (P,2) of model points (P,3) m in ``photo`` at ``theta``."""
        M, m = self.camera(photo, theta)
        return _to_pixels(points @ M.T + m, photo.K)


def _rotation_zxy(yaw: float, tilt_x: float, tilt_y: float) -> np.ndarray:
    """Rz(yaw) @ Rx(tilt_x) @ Ry(tilt_y), angles in radians."""
    cz, sz, cx, sx, cy, sy = np.cos(yaw), np.sin(yaw), np.cos(tilt_x), np.sin(tilt_x), np.cos(tilt_y), np.sin(tilt_y)
    Rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    Ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    return Rz @ Rx @ Ry


def _to_pixels(cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    uvw = cam @ K.T
    return uvw[:, :2] / uvw[:, 2:3]


def _edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique edges (E,2) of a triangle mesh and the faces beside each (E,2), −1 where an edge has one
    face (an edge shared by more than two faces keeps two of them)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    face = np.tile(np.arange(len(faces)), 3)
    key = np.sort(e, axis=1)
    unique, inverse = np.unique(key, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    order = np.argsort(inverse, kind="stable")
    first = np.full(len(unique), -1)
    second = np.full(len(unique), -1)
    sorted_edges = inverse[order]
    starts = np.searchsorted(sorted_edges, np.arange(len(unique)))
    first[:] = face[order[starts]]
    has_second = (starts + 1 < len(order)) & (sorted_edges[np.minimum(starts + 1, len(order) - 1)] == np.arange(len(unique)))
    second[has_second] = face[order[starts[has_second] + 1]]
    return unique, np.stack([first, second], axis=1)


def _clustered(vertices: np.ndarray, faces: np.ndarray, cells: int) -> tuple[np.ndarray, np.ndarray]:
    """The mesh simplified by vertex clustering: the vertices in each of ``cells``³ cells over the
    box merged into their mean, faces that collapse dropped. (vertices (N',3), faces (F',3))."""
    lo = vertices.min(axis=0)
    size = max(float(np.ptp(vertices, axis=0).max()), 1e-12) / cells
    keys = np.floor((vertices - lo) / size).astype(np.int64)
    _, cluster = np.unique(keys, axis=0, return_inverse=True)
    cluster = cluster.ravel()
    counts = np.bincount(cluster)
    merged = np.stack([np.bincount(cluster, weights=vertices[:, k]) / counts for k in range(3)], axis=1)
    f = cluster[faces]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    return merged, np.unique(f[keep], axis=0)
