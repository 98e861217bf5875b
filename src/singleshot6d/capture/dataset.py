"""Labelled photos → one object folder of the singleshotpose LINEMOD layout (docs/method.md, "Data
layouts"), as :func:`singleshot6d.data.linemod.read_linemod` reads it, with the camera beside it.

``<root>/<name>/JPEGImages/000000.jpg``, ``labels/000000.txt`` (the 9 projected control points and the
box ranges), ``mask/0000.png`` (the mesh's silhouette at the pose), ``<name>.ply`` (metres),
``train.txt`` and ``test.txt`` (paths relative to ``<root>``'s parent folder) and ``camera.json``
(``fx, fy, cx, cy, width, height`` px: :func:`singleshot6d.core.camera.load_camera`, ``data.camera=``).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from singleshot6d.core.raster import is_closed_outward, render_mask
from singleshot6d.data.linemod import label_line, mask_name
from singleshot6d.data.sample import write_jpg, write_mask_png
from singleshot6d.geometry import Mesh, control_points, project

#: The camera file written beside the images.
CAMERA_FILE = "camera.json"


@dataclass
class LabelledPhoto:
    """One photo to write: ``rgb`` uint8 (H,W,3) and the object's camera pose ``R`` (3,3), ``t`` (3,) m."""

    rgb: np.ndarray
    R: np.ndarray
    t: np.ndarray


def frame_stem(index: int) -> str:
    """The LINEMOD file stem of the ``index``-th labelled photo (``000012``)."""
    return f"{index:06d}"


def write_linemod(folder: Path, name: str, list_prefix: str, photos: list[LabelledPhoto], mesh: Mesh,
                  K: np.ndarray, train: list[int], test: list[int], distortion: np.ndarray | None = None,
                  jpeg_quality: int = 95) -> list[np.ndarray]:
    """Write ``photos`` (frame i gets :func:`frame_stem` (i)) into ``folder`` (created) as the object
    ``name``; ``train``/``test`` index ``photos``; list entries are ``list_prefix/JPEGImages/…jpg``
    (the object folder as seen from the LINEMOD root's parent, e.g. ``data/widget``). ``mesh`` in
    metres, ``K`` (3,3) px the camera of every (undistorted) photo, ``distortion`` that of the originals
    (:func:`write_camera`). Returns the masks written (bool (H,W) each)."""
    for sub in ("JPEGImages", "labels", "mask"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    write_ply(mesh, folder / f"{name}.ply")
    closed = len(mesh.faces) > 0 and is_closed_outward(mesh.vertices, mesh.faces)
    points = control_points(mesh.vertices)
    masks = []
    size = None
    for index, photo in enumerate(photos):
        stem = frame_stem(index)
        size = (photo.rgb.shape[1], photo.rgb.shape[0])
        write_jpg(folder / "JPEGImages" / f"{stem}.jpg", photo.rgb, jpeg_quality)
        projected = project(points, K, photo.R, photo.t)
        (folder / "labels" / f"{stem}.txt").write_text(label_line(0, projected, size) + "\n")
        mask = render_mask(mesh.vertices, mesh.faces, K, photo.R, photo.t, size, closed=closed)
        write_mask_png(folder / "mask" / f"{mask_name(stem)}.png", mask)
        masks.append(mask)
    for split, indices in (("train", train), ("test", test)):
        lines = [f"{list_prefix}/JPEGImages/{frame_stem(i)}.jpg\n" for i in sorted(indices)]
        (folder / f"{split}.txt").write_text("".join(lines))
    write_camera(folder / CAMERA_FILE, K, size, distortion)
    return masks


def write_camera(path: Path, K: np.ndarray, image_size: tuple[int, int], distortion: np.ndarray | None = None) -> None:
    """``{fx, fy, cx, cy, width, height}`` (px) of ``K`` (3,3) for images of ``image_size`` (width,
    height); ``distortion`` (5,), OpenCV's (k1, k2, p1, p2, k3) of the original photos, is kept for
    reference under that key (the images written are undistorted: K alone describes them)."""
    data = {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
            "width": int(image_size[0]), "height": int(image_size[1])}
    if distortion is not None and np.any(distortion != 0):
        data["distortion"] = np.asarray(distortion, dtype=np.float64).tolist()
    path.write_text(json.dumps(data, indent=1) + "\n")


def write_ply(mesh: Mesh, path: Path) -> None:
    """The mesh (metres, its vertex colours if any) as a PLY file."""
    import trimesh

    trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_colors=mesh.colors, process=False).export(path)
