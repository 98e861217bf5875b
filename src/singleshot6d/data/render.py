"""A fast CPU rasteriser: flat-shaded, vertex-coloured meshes at poses (R, t) through intrinsics K.

Painter's algorithm over the depth-sorted faces of all objects together (so objects occlude each
other), drawn with ``cv2.fillPoly`` at 1/16-pixel precision into a face-index buffer; colours and
object ids are then looked up per pixel. Back faces of closed meshes are culled. Lambertian shading
``ambient + (1 − ambient)·max(0, n·l)`` with a light direction ``l`` in the camera frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from singleshot6d.geometry import Mesh
from singleshot6d.core.raster import is_closed

_SHIFT = 4  # fillPoly fractional bits: coordinates in 1/16 px


@dataclass
class RenderMesh:
    """Pre-computed per-face data of a mesh: ``vertices`` (N,3) m, ``faces`` (F,3), ``face_colors``
    (F,3) float RGB 0–255, ``face_normals`` (F,3) unit (model frame), ``closed`` (back faces culled)."""

    vertices: np.ndarray
    faces: np.ndarray
    face_colors: np.ndarray
    face_normals: np.ndarray
    closed: bool

    @classmethod
    def from_mesh(cls, mesh: Mesh, default_color=(180, 180, 180)) -> "RenderMesh":
        v = np.asarray(mesh.vertices, dtype=np.float64)
        f = np.asarray(mesh.faces, dtype=np.int64)
        if mesh.colors is not None:
            fc = mesh.colors[f].astype(np.float64).mean(axis=1)
        else:
            fc = np.tile(np.asarray(default_color, dtype=np.float64), (len(f), 1))
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
        return cls(v, f, fc, n, is_closed(f))


@dataclass
class Rendering:
    """``rgb`` uint8 (H,W,3) (0 where empty); ``object_index`` int16 (H,W), −1 background, else the
    index of the visible object; ``full_masks`` bool (M,H,W) silhouettes ignoring occlusion."""

    rgb: np.ndarray
    object_index: np.ndarray
    full_masks: np.ndarray

    def visible_mask(self, i: int) -> np.ndarray:
        return self.object_index == i


def render(
    meshes: list[RenderMesh],
    poses: list[tuple[np.ndarray, np.ndarray]],
    K: np.ndarray,
    size: tuple[int, int],
    light_dir: np.ndarray = np.array([0.0, 0.0, -1.0]),
    ambient: float = 0.4,
    light_color: np.ndarray = np.ones(3),
) -> Rendering:
    """Render meshes at poses ``(R (3,3), t (3,) m)`` with intrinsics ``K`` into an image of ``size``
    (width, height) px. ``light_dir`` (3,) points from the surface towards the light, camera frame."""
    width, height = size
    light = np.asarray(light_dir, dtype=np.float64)
    light = light / np.linalg.norm(light)
    pts_list, depth_list, color_list, obj_list = [], [], [], []
    for i, (mesh, (R, t)) in enumerate(zip(meshes, poses, strict=True)):
        R = np.asarray(R, dtype=np.float64)
        cam = mesh.vertices @ R.T + np.asarray(t, dtype=np.float64).reshape(1, 3)
        z = cam[:, 2]
        uv = cam[:, :2] / np.maximum(z, 1e-9)[:, None] * np.diag(K)[:2] + K[:2, 2]
        tri_z = z[mesh.faces]
        keep = (tri_z > 1e-3).all(axis=1)  # drop faces at or behind the camera
        normals = mesh.face_normals @ R.T
        if mesh.closed:
            keep &= (normals * cam[mesh.faces].mean(axis=1)).sum(axis=1) < 0
            lambert = np.clip(normals @ light, 0.0, None)
        else:  # unknown winding: shade both sides
            lambert = np.abs(normals @ light)
        shade = ambient + (1.0 - ambient) * lambert[keep]
        pts_list.append(np.round(uv[mesh.faces[keep]] * (1 << _SHIFT)).astype(np.int32))  # (F,3,2)
        depth_list.append(tri_z[keep].mean(axis=1))
        color_list.append(mesh.face_colors[keep] * shade[:, None] * np.asarray(light_color))
        obj_list.append(np.full(int(keep.sum()), i, dtype=np.int16))
    pts = np.concatenate(pts_list)
    face_buffer = np.full((height, width), -1, dtype=np.int32)
    for k in np.argsort(-np.concatenate(depth_list), kind="stable").tolist():  # far to near
        cv2.fillPoly(face_buffer, [pts[k]], k, cv2.LINE_8, _SHIFT)
    hit = face_buffer >= 0
    rgb = np.zeros((height, width, 3), dtype=np.uint8)
    rgb[hit] = np.clip(np.concatenate(color_list), 0, 255).astype(np.uint8)[face_buffer[hit]]
    object_index = np.full((height, width), -1, dtype=np.int16)
    object_index[hit] = np.concatenate(obj_list)[face_buffer[hit]]
    if len(meshes) == 1:
        full = hit[None]
    else:  # silhouettes ignoring occlusion; one fillPoly per face (a multi-polygon call is even-odd)
        full = np.zeros((len(meshes), height, width), dtype=np.uint8)
        for i, obj_pts in enumerate(pts_list):
            for tri in obj_pts:
                cv2.fillPoly(full[i], [tri], 1, cv2.LINE_8, _SHIFT)
        full = full.astype(bool)
    return Rendering(rgb, object_index, full)
