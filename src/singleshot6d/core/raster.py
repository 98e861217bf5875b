"""Silhouettes and depth buffers of triangle meshes, and the closed-mesh tests: shared by the metrics
(mask IoU), the data checker (rendered vs. stored masks), the synthetic renderer (back-face culling)
and the colour baking (which vertices a photo sees: :func:`render_depth`).

Units: pixels for image points, metres for vertices and translations; sizes are (width, height).
"""
from __future__ import annotations

import numpy as np

#: Vertices closer to the camera plane than this (metres) make their faces be dropped by the rasteriser.
NEAR_PLANE_M = 1e-6


def as_vertices(vertices: np.ndarray) -> np.ndarray:
    """``vertices`` as a float64 (N,3) array; ValueError unless non-empty (N,3)."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices must be a non-empty (N,3) array, got shape {v.shape}")
    return v


def rasterize_triangles(points_2d: np.ndarray, faces: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """Union of filled triangles as a bool mask (H,W); ``image_size`` is (width, height).

    ``points_2d`` (N,2) px, ``faces`` (F,3) indices. A pixel is inside when its centre (integer
    coordinates, as in the camera matrix) lies in a triangle, edges included. Every triangle is
    cut into one span per pixel row and the spans are summed in a difference image, all vectorised.
    (One ``cv2.fillPoly`` call over all faces would fill with the even-odd rule, so the front and
    back of a closed mesh would cancel; docs/metrics.md compares it with one call per face.)
    Non-finite or zero-area triangles are skipped.
    """
    width, height = int(image_size[0]), int(image_size[1])
    mask = np.zeros((height, width), dtype=bool)
    setup = _span_setup(points_2d, faces, image_size)
    if setup is None:
        return mask
    params, rows, box, _ = setup
    x0, y0, w, h = box
    diff = np.zeros(h * (w + 1), dtype=np.int64)
    for chunk in _chunks(rows):
        diff += _spans(params[:, chunk], rows[chunk], box)
    covered = np.cumsum(diff.reshape(h, w + 1), axis=1)[:, :w] > 0
    mask[y0 : y0 + h, x0 : x0 + w] = covered
    return mask


def rasterize_depth(points_2d: np.ndarray, inverse_depth: np.ndarray, faces: np.ndarray,
                    image_size: tuple[int, int]) -> np.ndarray:
    """Z-buffer (H,W) of filled triangles: at every pixel centre inside a triangle (the pixels of
    :func:`rasterize_triangles`), the smallest depth of the triangles covering it; ``inf`` elsewhere.

    ``points_2d`` (N,2) px, ``inverse_depth`` (N,) 1/z of each vertex (1/m), ``faces`` (F,3). The
    inverse depth is interpolated linearly in the image (exact, perspective-correct, for planar
    triangles), so the result is in the unit of 1/``inverse_depth`` (metres for camera depths).
    """
    width, height = int(image_size[0]), int(image_size[1])
    depth = np.full(height * width, np.inf)
    setup = _span_setup(points_2d, faces, image_size)
    if setup is None:
        return depth.reshape(height, width)
    params, rows, box, kept = setup
    p = np.asarray(points_2d, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)[kept]
    planes = _inverse_depth_planes(p[f], np.asarray(inverse_depth, dtype=np.float64)[f])  # (T,3)
    for chunk in _chunks(rows):
        tri, ys, xa, xb = _span_bounds(params[:, chunk], rows[chunk], box)
        tri = tri + chunk.start
        lengths = (xb - xa + 1).astype(np.int64)
        for part in _chunks(lengths, 4_000_000):  # pixels per step, whatever the triangles' size
            n = lengths[part]
            span = np.repeat(np.arange(part.start, part.stop), n)
            x = xa[span] + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))
            y = ys[span]
            a, b, c = planes[tri[span]].T
            with np.errstate(divide="ignore"):
                z = 1.0 / (a * x + b * y + c)
            np.minimum.at(depth, (y * width + x).astype(np.int64), np.where(z > 0, z, np.inf))
    return depth.reshape(height, width)


def _inverse_depth_planes(tri_2d: np.ndarray, tri_w: np.ndarray) -> np.ndarray:
    """(T,3) coefficients ``a, b, c`` of ``w = a·x + b·y + c`` through triangles (T,3,2) px with values (T,3)."""
    (x0, y0), (x1, y1), (x2, y2) = tri_2d[:, 0].T, tri_2d[:, 1].T, tri_2d[:, 2].T
    w0, w1, w2 = tri_w.T
    area2 = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)  # non-zero: _span_setup drops flat triangles
    a = ((w1 - w0) * (y2 - y0) - (w2 - w0) * (y1 - y0)) / area2
    b = ((w2 - w0) * (x1 - x0) - (w1 - w0) * (x2 - x0)) / area2
    return np.stack([a, b, w0 - a * x0 - b * y0], axis=1)


def _span_setup(points_2d: np.ndarray, faces: np.ndarray, image_size: tuple[int, int]):
    """``(params (8,T), rows (T,), box (x0, y0, w, h), kept (T,) face indices)`` of the triangles that
    cover a pixel centre of the image (:func:`_edge_params`), or None when none does."""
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
    if not keep.any():
        return None
    kept = np.flatnonzero(keep)
    xs, ys = [x[keep] for x in xs], [y[keep] for y in ys]
    lo_x, hi_x, lo_y, hi_y = lo_x[keep], hi_x[keep], lo_y[keep], hi_y[keep]
    # work inside the box (columns x0…x1, rows y0…y1) that the triangles cover
    x0 = max(int(np.ceil(lo_x.min())), 0)
    x1 = min(int(np.floor(hi_x.max())), width - 1)
    row0 = np.maximum(np.ceil(lo_y), 0)
    rows = np.maximum(np.minimum(np.floor(hi_y), height - 1) - row0 + 1, 0).astype(np.int64)
    has_rows = rows > 0  # triangles between two pixel rows cover no pixel centre
    if x1 < x0 or not has_rows.any():
        return None
    xs, ys, row0, rows = [x[has_rows] for x in xs], [y[has_rows] for y in ys], row0[has_rows], rows[has_rows]
    y0, y1 = int(row0.min()), int((row0 + rows - 1).max())
    return _edge_params(xs, ys, row0), rows, (x0, y0, x1 - x0 + 1, y1 - y0 + 1), kept[has_rows]


def _chunks(counts: np.ndarray, limit: int = 2_000_000):
    """Consecutive slices of ``counts`` (T,) summing to at most ``limit`` (at least one item each):
    chunks of triangles bound the temporary arrays (huge triangles of close objects)."""
    ends = np.cumsum(counts)
    start = 0
    while start < len(counts):
        stop = int(np.searchsorted(ends, (ends[start - 1] if start else 0) + limit, side="right"))
        stop = max(stop, start + 1)
        yield slice(start, stop)
        start = stop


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


def _span_bounds(params: np.ndarray, rows: np.ndarray, box: tuple[int, int, int, int]):
    """The non-empty row spans inside ``box`` = (x0, y0, w, h) of triangles with :func:`_edge_params`
    ``params`` (8,T) and ``rows`` (T,) rows each: ``(triangle (S,), y (S,), x_first (S,), x_last (S,))``,
    pixel coordinates of the image (float, whole numbers)."""
    x_box, _, w, _ = box
    total = int(rows.sum())
    idx = np.repeat(np.arange(len(rows)), rows)
    k = (np.arange(total) - np.repeat(np.cumsum(rows) - rows, rows)).astype(np.float64)  # row within triangle
    long0, upper0, lower0, s_long, s_upper, s_lower, upper_rows, first = params[:, idx]
    x_long = long0 + k * s_long
    x_short = np.where(k < upper_rows, upper0 + k * s_upper, lower0 + k * s_lower)
    xa = np.maximum(np.ceil(np.minimum(x_long, x_short)), x_box)
    xb = np.minimum(np.floor(np.maximum(x_long, x_short)), x_box + w - 1)
    inside = xa <= xb
    return idx[inside], first[inside] + k[inside], xa[inside], xb[inside]


def _spans(params: np.ndarray, rows: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """Difference image (h·(w+1),) over ``box`` = (x0, y0, w, h) of the row spans of triangles
    with :func:`_edge_params` ``params`` (8,T) and ``rows`` (T,) rows each."""
    x_box, y_box, w, h = box
    _, ys, xa, xb = _span_bounds(params, rows, box)
    base = (ys - y_box).astype(np.int64) * (w + 1) - x_box
    n = h * (w + 1)
    return np.bincount(base + xa.astype(np.int64), minlength=n) - np.bincount(base + xb.astype(np.int64) + 1, minlength=n)


def render_mask(vertices, faces, K, R, t, image_size: tuple[int, int], closed: bool = False) -> np.ndarray:
    """Silhouette (H,W) bool of the mesh under pose (R, t); ``image_size`` (width, height) px.

    Faces with a vertex at depth ≤ :data:`NEAR_PLANE_M` are dropped (no near-plane clipping).
    ``closed=True`` promises a watertight mesh with outward faces (:func:`is_closed_outward`):
    every ray into it enters through a front face, so back faces are skipped (half the work,
    same silhouette).
    """
    uv, _, f = _camera_faces(vertices, faces, K, R, t, closed)
    return rasterize_triangles(uv, f, image_size)


def render_depth(vertices, faces, K, R, t, image_size: tuple[int, int], closed: bool = False) -> np.ndarray:
    """Z-buffer (H,W) float64 of the mesh under pose (R, t): the camera depth z (metres, along the
    optical axis) of the nearest face at every pixel of :func:`render_mask`'s silhouette, ``inf``
    outside it. Faces and ``closed`` as :func:`render_mask`."""
    uv, z, f = _camera_faces(vertices, faces, K, R, t, closed)
    with np.errstate(divide="ignore"):
        inverse = 1.0 / z
    return rasterize_depth(uv, inverse, f, image_size)


def _camera_faces(vertices, faces, K, R, t, closed: bool):
    """``(uv (N,2) px, z (N,) m, faces kept (F',3))`` of a mesh under pose (R, t): faces with a vertex
    at depth ≤ :data:`NEAR_PLANE_M` dropped, and back faces too when ``closed``."""
    v = as_vertices(vertices)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    cam = v @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64).reshape(1, 3)
    in_front = cam[:, 2] > NEAR_PLANE_M
    keep = in_front[f[:, 0]] & in_front[f[:, 1]] & in_front[f[:, 2]]
    if closed:
        a, b, c = cam[f[:, 0]], cam[f[:, 1]], cam[f[:, 2]]
        keep &= np.einsum("ij,ij->i", np.cross(b - a, c - a), a) <= 0  # normal towards the camera
    uvw = cam @ np.asarray(K, dtype=np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[:, :2] / uvw[:, 2:3]
    return uv, cam[:, 2], f[keep]


def is_closed_outward(vertices, faces) -> bool:
    """True when the mesh is watertight, consistently wound and the faces of each of its bodies
    point outwards (positive volume): then :func:`render_mask` may skip back faces (``closed=True``)."""
    import trimesh

    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        return False
    mesh = trimesh.Trimesh(as_vertices(vertices), f, process=True)
    if not (mesh.is_watertight and mesh.is_winding_consistent):
        return False
    return all(body.volume > 0 for body in mesh.split(only_watertight=False))  # every body outward


def is_closed(faces: np.ndarray) -> bool:
    """True when every directed edge appears exactly once with its reverse (closed, consistent winding)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    fwd = e[:, 0] * (int(faces.max()) + 1) + e[:, 1]
    rev = e[:, 1] * (int(faces.max()) + 1) + e[:, 0]
    return bool(len(np.unique(fwd)) == len(fwd) and np.array_equal(np.sort(fwd), np.sort(rev)))
