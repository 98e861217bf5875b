"""Exact nearest-neighbour distances from query points to one fixed point set (a model's vertices).

ADD-S (docs/metrics.md) asks, for every vertex of the ground-truth pose, the distance to the nearest
vertex of the estimated pose. Mapped into the estimate's model frame the point set is always the
model's own vertices, so :func:`vertex_grid` indexes them once: a uniform grid of cubic cells
(``GRID_CELL_SPACINGS`` times the median vertex spacing on a side), vertices sorted by cell, and for
every cell the vertex nearest to its centre. A query takes as its distance bound d the nearest of
that vertex (of its own cell), the previous query's nearest vertex and its own cell's vertices, then
scans the vertices of every other cell that the ball of radius d touches, skipping the cells no
nearer than its best so far: the result is the exact minimum. A query whose bound is over
``GRID_MAX_REACH`` cells (far from the model: a very wrong pose) is answered by the k-d tree kept
beside the grid, so every answer is exact. The search is compiled with numba (on first use, then
cached on disk) and runs on all cores; why: docs/metrics.md, "Speed". :mod:`singleshot6d.metrics`
imports this module only when it needs ADD-S.

Units are those of the points (metres in this package); shapes: points and queries (N,3) / (M,3),
distances (M,).
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial import cKDTree

from singleshot6d.core.raster import as_vertices

#: Grid cell side in median nearest-vertex spacings: 12 mm on the 4,802-vertex benchmark mesh (vertices
#: ≈ 2.4 mm apart), where 3, 4 and 6 were slower on near and on wrong poses (docs/metrics.md, "Speed").
GRID_CELL_SPACINGS = 5.0
#: At most this many grid cells per point: a bound on the memory of a grid over sparse points.
GRID_MAX_CELLS_PER_POINT = 64
#: A query whose starting bound (see :func:`_search_range`) exceeds this many cells is answered by the
#: k-d tree: far from the model, where a search of the grid would visit many empty cells.
GRID_MAX_REACH = 4
#: The queries are split into this many chunks, searched in parallel (numba threads).
GRID_CHUNKS = 16
#: Leaf size of the k-d tree beside the grid (10–20 % faster to query than scipy's default 16 on the
#: benchmark mesh when it was chosen).
KDTREE_LEAFSIZE = 32


@dataclass(frozen=True, eq=False)
class VertexGrid:
    """The index of one point set: ``points`` (N,3) float64 sorted by cell, the grid's ``origin`` (3,)
    and ``cell`` side (point units), ``dims`` (3,) cells per axis, ``start`` (cells + 1,) the first
    point of each cell (row-major cell order), ``seed`` (cells,) the point nearest to each cell's
    centre (an index into ``points``), and ``tree``, a k-d tree of the same points (original order)."""

    points: np.ndarray
    origin: np.ndarray
    cell: float
    dims: np.ndarray
    start: np.ndarray
    seed: np.ndarray
    tree: cKDTree


def vertex_grid(points: np.ndarray) -> VertexGrid:
    """Build the :class:`VertexGrid` of ``points`` (N,3), N ≥ 1, on a private copy of them."""
    p = np.array(points, dtype=np.float64, order="C")
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0 or not np.isfinite(p).all():
        raise ValueError(f"a vertex grid needs a non-empty (N,3) array of finite points, got shape {p.shape}")
    tree = cKDTree(p, leafsize=KDTREE_LEAFSIZE)
    cell = GRID_CELL_SPACINGS * _median_spacing(p)
    origin = p.min(0)
    extent = p.max(0) - origin
    while np.prod(np.floor(extent / cell) + 1) > GRID_MAX_CELLS_PER_POINT * len(p):
        cell *= 1.25
    dims = np.floor(extent / cell).astype(np.int64) + 1
    ijk = np.minimum(np.floor((p - origin) / cell).astype(np.int64), dims - 1)
    flat = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    order = np.argsort(flat, kind="stable")
    start = np.zeros(int(np.prod(dims)) + 1, dtype=np.int64)
    start[1:] = np.cumsum(np.bincount(flat, minlength=len(start) - 1))
    sorted_points = p[order]
    centres = origin + (np.stack(np.meshgrid(*[np.arange(n) for n in dims], indexing="ij"), -1).reshape(-1, 3) + 0.5) * cell
    rank = np.empty(len(p), dtype=np.int64)
    rank[order] = np.arange(len(p))
    seed = rank[tree.query(centres, k=1)[1]]
    return VertexGrid(sorted_points, origin, float(cell), dims, start, seed, tree)


_GRID_CACHE_SIZE = 32
_grid_cache: dict[tuple, list[VertexGrid]] = {}


def model_grid(vertices: np.ndarray) -> VertexGrid:
    """The nearest-neighbour index (:class:`VertexGrid`) of the model vertices
    (N,3), built once per distinct vertex array and cached.

    The cache is keyed by the array's shape and three of its vertices and checked against the index's
    own copy of the points (``np.array_equal``), so an array changed in place, or another mesh that
    shares those vertices, gets an index of its own points: the cache can make ADD-S faster, never
    different. At most 32 are kept (least recently used dropped).
    """
    v = as_vertices(vertices)
    n = len(v)
    key = (v.shape, v[0].tobytes(), v[n // 2].tobytes(), v[-1].tobytes())
    bucket = _grid_cache.pop(key, [])
    grid = next((g for g in bucket if np.array_equal(g.tree.data, v)), None)
    if grid is None:
        grid = vertex_grid(v)
        bucket.append(grid)
    _grid_cache[key] = bucket  # re-inserted last: dict order is the recency order
    while len(_grid_cache) > _GRID_CACHE_SIZE:
        del _grid_cache[next(iter(_grid_cache))]
    return grid


def _median_spacing(p: np.ndarray) -> float:
    """Median distance from each distinct point of ``p`` (N,3) to its nearest other one (1.0 if all
    coincide): meshes often repeat a vertex per face, which must not shrink the cells to nothing."""
    distinct = np.unique(p, axis=0)
    if len(distinct) < 2:
        return 1.0
    return float(np.median(cKDTree(distinct).query(distinct, k=2)[0][:, 1]))


def nearest_distances(grid: VertexGrid, queries: np.ndarray) -> np.ndarray:
    """Exact distance (M,) from each query (M,3) to its nearest point of ``grid``."""
    q = np.ascontiguousarray(queries, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 3:
        raise ValueError(f"queries must be (M,3) points, got shape {q.shape}")
    if not np.isfinite(q).all():
        raise ValueError(f"queries must be finite: {int((~np.isfinite(q)).any(1).sum())} of {len(q)} have NaN or inf")
    out = np.empty(len(q))
    unsettled = np.zeros(len(q), dtype=np.bool_)
    chunks = np.linspace(0, len(q), min(len(q), GRID_CHUNKS) + 1).astype(np.int64)
    _search(q, grid.points, grid.origin, grid.cell, grid.dims, grid.start, grid.seed, GRID_MAX_REACH,
            chunks, out, unsettled)
    if unsettled.any():
        out[unsettled] = grid.tree.query(q[unsettled], k=1)[0]
    return out


def _jit(**options):
    """``numba.njit`` cached on disk (next to this file, else numba's user cache), or compiled once per
    process where no cache folder is writable (a read-only install and home; ``NUMBA_CACHE_DIR=…``
    names one)."""
    def wrap(fn):
        try:
            return numba.njit(cache=True, nogil=True, **options)(fn)
        except RuntimeError:  # numba: "cannot cache function …: no locator available"
            return numba.njit(cache=False, nogil=True, **options)(fn)
    return wrap


@_jit(inline="always")
def _scan(points, lo, hi, x, y, z, best, nearest):
    """The smaller of (``best``, ``nearest``) and the squared distance / index of points ``lo:hi``."""
    for j in range(lo, hi):
        d = (points[j, 0] - x) ** 2 + (points[j, 1] - y) ** 2 + (points[j, 2] - z) ** 2
        if d < best:
            best, nearest = d, j
    return best, nearest


@_jit()
def _search_range(q, points, origin, cell, dims, start, seed, max_reach, lo, hi, out, unsettled):
    """Queries ``lo:hi`` (finite): write each distance to ``out``, or flag the query in ``unsettled``
    when its starting bound is beyond ``max_reach`` cells."""
    last = seed[0]  # the previous query's nearest point: consecutive vertices are mostly close
    for i in range(lo, hi):
        x, y, z = q[i, 0], q[i, 1], q[i, 2]
        fx, fy, fz = (x - origin[0]) / cell, (y - origin[1]) / cell, (z - origin[2]) / cell
        # the bound to start from: the nearest of the point nearest to the own cell's centre (at most
        # the true distance plus the cell's diagonal away), the previous query's nearest point and the
        # own cell's points
        own = ((min(max(int(np.floor(fx)), 0), dims[0] - 1) * dims[1] + min(max(int(np.floor(fy)), 0), dims[1] - 1))
               * dims[2] + min(max(int(np.floor(fz)), 0), dims[2] - 1))
        best, nearest = _scan(points, seed[own], seed[own] + 1, x, y, z, np.inf, 0)
        best, nearest = _scan(points, last, last + 1, x, y, z, best, nearest)
        best, nearest = _scan(points, start[own], start[own + 1], x, y, z, best, nearest)
        reach = np.sqrt(best) * (1 + 1e-12) / cell  # in cells; the margin covers rounding
        if reach > max_reach:
            unsettled[i] = True
            continue
        # every other cell that the ball of radius ``reach`` touches, but those beyond the best so far
        for a in range(max(int(np.floor(fx - reach)), 0), min(int(np.floor(fx + reach)), dims[0] - 1) + 1):
            ga = (max(a - fx, fx - a - 1, 0.0) * cell) ** 2  # squared gap from the query to the cells' slab
            if ga >= best:
                continue
            for b in range(max(int(np.floor(fy - reach)), 0), min(int(np.floor(fy + reach)), dims[1] - 1) + 1):
                gb = ga + (max(b - fy, fy - b - 1, 0.0) * cell) ** 2
                if gb >= best:
                    continue
                row = (a * dims[1] + b) * dims[2]
                for c in range(max(int(np.floor(fz - reach)), 0), min(int(np.floor(fz + reach)), dims[2] - 1) + 1):
                    if row + c != own and gb + (max(c - fz, fz - c - 1, 0.0) * cell) ** 2 < best:
                        best, nearest = _scan(points, start[row + c], start[row + c + 1], x, y, z, best, nearest)
        last = nearest
        out[i] = np.sqrt(best)


@_jit(parallel=True)
def _search(q, points, origin, cell, dims, start, seed, max_reach, chunks, out, unsettled):
    """:func:`_search_range` over the query ``chunks`` (boundaries), in parallel."""
    for k in numba.prange(len(chunks) - 1):
        _search_range(q, points, origin, cell, dims, start, seed, max_reach, chunks[k], chunks[k + 1], out, unsettled)
