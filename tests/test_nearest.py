"""The exact nearest-neighbour search behind ADD-S (singleshot6d.core.nearest) against brute force."""
import dataclasses

import numpy as np
import pytest
import trimesh

from singleshot6d.core import nearest
from singleshot6d.geometry import random_rotation, rotation_matrix
from singleshot6d.core.nearest import nearest_distances, vertex_grid


def _brute(points, queries):
    return np.sqrt(((queries[:, None] - points[None]) ** 2).sum(-1)).min(1)


class _SpyTree:
    """Stands in for the grid's k-d tree and counts the queries it answers."""

    def __init__(self, tree):
        self.tree, self.asked = tree, 0

    def query(self, x, k):
        self.asked += len(x)
        return self.tree.query(x, k=k)


def _surface(n=2000):
    return trimesh.creation.icosphere(subdivisions=4, radius=0.05).vertices[:n] * [1.3, 1.0, 0.6]


@pytest.mark.parametrize("error_m", [0.0, 0.002, 0.01, 0.05])
def test_distances_equal_brute_force_from_near_to_far_poses(error_m):
    rng = np.random.default_rng(1)
    v = _surface()
    grid = vertex_grid(v)
    for _ in range(3):
        R = rotation_matrix(rng.normal(size=3), error_m * 10) if error_m < 0.05 else random_rotation(rng)
        q = v @ R.T + rng.normal(size=3) * error_m
        np.testing.assert_allclose(nearest_distances(grid, q), _brute(v, q), rtol=1e-12, atol=0)


def test_near_queries_are_answered_by_the_grid_and_far_ones_by_the_tree():
    rng = np.random.default_rng(2)
    v = _surface()
    spy = _SpyTree(vertex_grid(v).tree)
    grid = dataclasses.replace(vertex_grid(v), tree=spy)
    near = v + rng.normal(size=v.shape) * 0.001
    np.testing.assert_allclose(nearest_distances(grid, near), _brute(v, near), rtol=1e-12)
    assert spy.asked == 0
    far = rng.normal(size=(50, 3)) + 5.0  # metres away from a 0.13 m object
    np.testing.assert_allclose(nearest_distances(grid, far), _brute(v, far), rtol=1e-12)
    assert spy.asked == 50


def test_the_tree_alone_gives_the_same_distances(monkeypatch):
    rng = np.random.default_rng(3)
    v = rng.normal(size=(400, 3)) * 0.05  # a volume, not a surface
    q = v @ random_rotation(rng).T + 0.01
    grid = vertex_grid(v)
    by_grid = nearest_distances(grid, q)
    monkeypatch.setattr(nearest, "GRID_MAX_REACH", 0)
    np.testing.assert_array_equal(nearest_distances(grid, q), grid.tree.query(q, k=1)[0])
    np.testing.assert_allclose(by_grid, _brute(v, q), rtol=1e-12)


def test_repeated_single_and_flat_point_sets():
    rng = np.random.default_rng(4)
    q = rng.normal(size=(64, 3)) * 0.05
    repeated = np.repeat(_surface(300), 3, axis=0)  # a vertex per face corner, as many meshes store them
    flat = np.c_[rng.uniform(-0.05, 0.05, size=(300, 2)), np.zeros(300)]
    lopsided = np.r_[rng.normal(size=(200, 3)) * 1e-4, [[10.0, 0, 0]]]  # a tight cluster and one far point
    for points in (repeated, flat, lopsided, np.array([[0.01, 0.02, 0.03]])):
        grid = vertex_grid(points)
        assert len(grid.start) - 1 <= nearest.GRID_MAX_CELLS_PER_POINT * len(points)
        np.testing.assert_allclose(nearest_distances(grid, q), _brute(points, q), rtol=1e-12)
        assert nearest_distances(grid, points).max() == 0.0  # every point is its own nearest


def test_bad_input_is_named():
    grid = vertex_grid(_surface(100))
    with pytest.raises(ValueError, match="finite"):
        nearest_distances(grid, np.array([[0.0, np.nan, 0.0]]))
    with pytest.raises(ValueError, match=r"\(M,3\)"):
        nearest_distances(grid, np.zeros((4, 2)))
    with pytest.raises(ValueError, match="non-empty"):
        vertex_grid(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="finite"):
        vertex_grid(np.array([[0.0, 0.0, np.inf], [1.0, 0.0, 0.0]]))


def test_without_a_writable_cache_folder_the_search_still_compiles(monkeypatch):
    """A read-only install with no writable home: numba cannot cache; the search compiles per process."""
    import importlib

    import numba
    import numba.core.caching as caching

    monkeypatch.setattr(caching.CacheImpl, "_locator_classes", [])
    monkeypatch.delenv("NUMBA_CACHE_LOCATOR_CLASSES", raising=False)
    with pytest.raises(RuntimeError, match="no locator"):  # what numba does without the fallback
        numba.njit(cache=True)(lambda x: x)
    try:
        uncached = importlib.reload(nearest)
        v = _surface(300)
        q = v + 0.003
        np.testing.assert_allclose(uncached.nearest_distances(uncached.vertex_grid(v), q), _brute(v, q), rtol=1e-12)
    finally:
        monkeypatch.undo()
        importlib.reload(nearest)
