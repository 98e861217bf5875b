"""Vertex colours baked from labelled photos, for meshes that come without colours.

Each training photo with its ground-truth pose (R, t model→camera) and intrinsics K sees part of the
mesh: the vertices are projected, those in front (their depth within a tolerance of the mesh's own
z-buffer, :func:`singleshot6d.core.raster.render_depth`), facing the camera well enough and inside the
object's mask (when there is one) sample the photo bilinearly, and the colours of the views that saw a
vertex are combined by their per-channel median (robust to a view whose pose or mask is a little off).
Vertices that no view saw take the colour of the nearest vertex that was seen.

Units: metres for vertices and translations, pixels for image points; images are uint8 RGB (H,W,3).
"""
from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from singleshot6d.data.sample import read_mask, read_rgb
from singleshot6d.geometry import solve_pnp_batch
from singleshot6d.core.raster import render_depth

#: Default depth tolerance of the visibility test, as a fraction of the object's diameter.
DEPTH_TOL_FRACTION = 0.015


@dataclass
class BakeFrame:
    """One labelled photo: ``image`` uint8 (H,W,3) RGB, ``K`` (3,3) px, pose ``R`` (3,3), ``t`` (3,) m
    model→camera, optional ``mask`` bool (H,W) of the object's visible pixels."""

    image: np.ndarray
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    mask: np.ndarray | None = None


@dataclass
class BakedColors:
    """``colors`` uint8 (V,3) RGB per vertex; ``views`` int (V,) how many photos saw each vertex (0: the
    colour was copied from the nearest seen vertex)."""

    colors: np.ndarray
    views: np.ndarray

    @property
    def seen_fraction(self) -> float:
        """Fraction of the vertices that at least one photo saw."""
        return float((self.views > 0).mean()) if len(self.views) else 0.0


def has_colors(mesh) -> bool:
    """True when ``mesh`` carries vertex colours that are not all one value.

    ``mesh``: a :class:`singleshot6d.geometry.Mesh` (its ``colors``), a trimesh object (vertex colours
    of its ``visual`` when that is of kind ``"vertex"``: trimesh reports a grey default for a mesh
    without any), or a colour array (V,3|4). None, an empty array, or one colour for every vertex
    (a file's default value) count as no colours.
    """
    visual = getattr(mesh, "visual", None)
    if visual is not None:
        colors = visual.vertex_colors if getattr(visual, "kind", None) == "vertex" else None
    else:
        colors = getattr(mesh, "colors", mesh)
    if colors is None:
        return False
    c = np.asarray(colors)
    if c.ndim != 2 or len(c) == 0 or c.shape[1] < 3:
        return False
    c = c[:, :3]
    return bool((c != c[0]).any())


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit vertex normals (V,3): area-weighted sums of the incident faces' normals (zero for a vertex
    of no face). Their sign follows the winding; :func:`visible_vertices` uses only their direction."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    n_face = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 × area
    normals = np.zeros_like(v)
    for k in range(3):
        np.add.at(normals, f[:, k], n_face)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


def visible_vertices(
    vertices: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    image_size: tuple[int, int],
    mask: np.ndarray | None = None,
    depth_tol: float | None = None,
    normals: np.ndarray | None = None,
    min_cos: float = 0.2,
) -> tuple[np.ndarray, np.ndarray]:
    """Which vertices (V,3 m) of a mesh (faces F,3) a camera (K, R, t; ``image_size`` (width, height))
    sees, and where: ``(visible (V,) bool, uv (V,2) px)``.

    A vertex is visible when it projects inside the image onto the mesh's own silhouette, its depth is
    at most ``depth_tol`` metres (default :data:`DEPTH_TOL_FRACTION` of the mesh's box diagonal) behind
    the z-buffer at its pixel, the angle between its normal (``normals`` (V,3), default
    :func:`vertex_normals`) and the line of sight has ``|cos| >= min_cos`` (grazing views smear), and,
    when ``mask`` (H,W) bool is given, its pixel is in the mask.
    """
    v = np.asarray(vertices, dtype=np.float64)
    R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64).reshape(3)
    width, height = int(image_size[0]), int(image_size[1])
    if depth_tol is None:
        depth_tol = DEPTH_TOL_FRACTION * float(np.linalg.norm(np.ptp(v, axis=0)))
    cam = v @ R.T + t
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (cam @ np.asarray(K, dtype=np.float64).T)[:, :2] / z[:, None]
    px = np.rint(uv)
    inside = (z > 0) & np.isfinite(px).all(axis=1)
    inside &= (px[:, 0] >= 0) & (px[:, 0] <= width - 1) & (px[:, 1] >= 0) & (px[:, 1] <= height - 1)
    visible = np.zeros(len(v), dtype=bool)
    idx = np.flatnonzero(inside)
    if len(idx) == 0:
        return visible, uv
    x, y = px[idx, 0].astype(np.int64), px[idx, 1].astype(np.int64)
    zbuf = render_depth(v, faces, K, R, t, (width, height))
    ok = z[idx] <= zbuf[y, x] + depth_tol  # False where the pixel is off the silhouette (inf)
    n = vertex_normals(v, faces) if normals is None else np.asarray(normals, dtype=np.float64)
    sight = cam[idx] / np.linalg.norm(cam[idx], axis=1, keepdims=True)
    ok &= np.abs((n[idx] @ R.T * sight).sum(axis=1)) >= min_cos
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)[y, x]
    visible[idx[ok]] = True
    return visible, uv


def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples (N,C) float64 of ``image`` (H,W,C) or (H,W) at points ``uv`` (N,2) px (pixel
    centres at integer coordinates, as in K); points are clamped to the image."""
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = img[..., None]
    h, w = img.shape[:2]
    p = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    x = np.clip(p[:, 0], 0, w - 1)
    y = np.clip(p[:, 1], 0, h - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.int64), max(h - 2, 0))
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bottom = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def fill_unseen(vertices: np.ndarray, colors: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """``colors`` (V,3) with every vertex where ``seen`` (V,) is False given the colour of the nearest
    seen vertex (Euclidean, in the mesh's frame); ValueError when no vertex was seen."""
    from scipy.spatial import cKDTree

    seen = np.asarray(seen, dtype=bool)
    if not seen.any():
        raise ValueError("no vertex is visible in any photo: check the poses, the camera and the masks")
    out = np.array(colors, copy=True)
    if seen.all():
        return out
    v = np.asarray(vertices, dtype=np.float64)
    _, nearest = cKDTree(v[seen]).query(v[~seen])
    out[~seen] = out[seen][nearest]
    return out


def bake_vertex_colors(
    vertices: np.ndarray,
    faces: np.ndarray,
    frames: Iterable[BakeFrame],
    depth_tol: float | None = None,
    min_cos: float = 0.2,
    erode_px: int = 2,
) -> BakedColors:
    """Vertex colours (V,3 uint8) of a mesh (vertices V,3 m, faces F,3) from labelled photos.

    Every frame's visible vertices (:func:`visible_vertices`, with the frame's mask eroded by
    ``erode_px`` pixels so that boundary pixels, half background, are not sampled) sample the photo
    bilinearly; a vertex's colour is the per-channel median over the frames that saw it, and vertices
    no frame saw take the nearest seen vertex's colour (:func:`fill_unseen`). ``frames`` may be a
    generator: one photo is held at a time.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    normals = vertex_normals(v, f)
    samples: list[np.ndarray] = []  # per frame (V,3) float32, NaN where unseen
    kernel = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8) if erode_px > 0 else None
    for frame in frames:
        image = np.asarray(frame.image)
        size = (image.shape[1], image.shape[0])
        mask = frame.mask
        if mask is not None and kernel is not None:
            mask = cv2.erode(np.asarray(mask, dtype=np.uint8), kernel) > 0
        visible, uv = visible_vertices(v, f, frame.K, frame.R, frame.t, size, mask, depth_tol, normals, min_cos)
        colour = np.full((len(v), 3), np.nan, dtype=np.float32)
        colour[visible] = sample_bilinear(image[..., :3], uv[visible])
        samples.append(colour)
    if not samples:
        raise ValueError("no frames to bake vertex colours from")
    stack = np.stack(samples)
    views = np.isfinite(stack[..., 0]).sum(axis=0)
    seen = views > 0
    colors = np.zeros((len(v), 3))
    if seen.any():
        colors[seen] = np.nanmedian(stack[:, seen], axis=0)
    colors = fill_unseen(v, np.clip(np.rint(colors), 0, 255).astype(np.uint8), seen)
    return BakedColors(colors, views)


def frames_from_records(records: Sequence, obj_id: int | None = None, max_frames: int | None = None,
                        masks: bool = True) -> Iterator[BakeFrame]:
    """:class:`BakeFrame` of reader records (:class:`~singleshot6d.data.sample.FrameRecord`), read one
    at a time: the first object of each record (or the first with ``obj_id``), its stored pose or else
    the pose PnP recovers from its 9 labelled points (all frames solved in one batch), its mask file.
    ``max_frames`` evenly spaced records at most; records without such an object or with a failed PnP
    are skipped."""
    chosen = [r for r in records if _object_of(r, obj_id) is not None]
    if max_frames is not None and len(chosen) > max_frames:
        chosen = [chosen[i] for i in np.linspace(0, len(chosen) - 1, max_frames).round().astype(int)]
    poses = record_poses(chosen, obj_id)
    for rec, pose in zip(chosen, poses):
        if pose is None:
            continue
        obj = _object_of(rec, obj_id)
        image = read_rgb(rec.image_path)
        mask = read_mask(obj.mask_path, image.shape[:2]) if masks and obj.mask_path else None
        yield BakeFrame(image, np.asarray(rec.K, dtype=np.float64), pose[0], pose[1], mask)


def record_poses(records: Sequence, obj_id: int | None = None) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """The pose ``(R (3,3), t (3,) m)`` of the first object (with ``obj_id``) of each record: the stored
    one, else PnP from its labelled points and control points (one batch); None where neither works."""
    out: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(records)
    todo = []
    for i, rec in enumerate(records):
        obj = _object_of(rec, obj_id)
        if obj is None:
            continue
        if obj.R is not None and obj.t is not None:
            out[i] = (np.asarray(obj.R, dtype=np.float64), np.asarray(obj.t, dtype=np.float64).reshape(3))
        elif obj.control_points is not None:
            todo.append(i)
    if todo:
        objs = [_object_of(records[i], obj_id) for i in todo]
        results = solve_pnp_batch(np.stack([o.control_points for o in objs]), np.stack([o.points for o in objs]),
                                  np.stack([records[i].K for i in todo]))
        for i, res in zip(todo, results):
            if res.ok:
                out[i] = (res[0], res[1])
    return out


def _object_of(record, obj_id: int | None):
    for obj in record.objects:
        if obj_id is None or obj.obj_id == obj_id:
            return obj
    return None
