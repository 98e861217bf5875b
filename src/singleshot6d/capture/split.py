"""The train/test split of a capture that keeps near-duplicates on one side, so that the test accuracy
is not inflated by test photos that repeat training photos (consecutive video frames, photos taken from
almost the same viewpoint).

Two photos are near-duplicates when their object poses are close: the relative rotation within
``angle_deg`` (viewing direction and roll) and the translations within ``angle_deg`` in radians times the
distance (:func:`singleshot6d.data.check.checks.pose_distances`), or when they are consecutive in the
capture order and within twice that. Whole connected components of this graph go to the test side, in
an order drawn from ``seed``, until the test fraction is reached. Where the components are too large
for that (a video is one chain of near-duplicates), a block of one component, grown from a drawn frame
along the graph, becomes the test side and the frames of that component linked to the block are left
out of both sides.
"""
from __future__ import annotations

from collections import deque

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from singleshot6d.data.check.checks import pose_distances

#: Consecutive frames are linked up to this multiple of the near-duplicate thresholds.
CONSECUTIVE_FACTOR = 2.0
#: The test side may fall short of its share by this fraction before a component is cut.
FRACTION_TOLERANCE = 0.1


def near_duplicate_graph(poses: list[tuple[np.ndarray, np.ndarray]], order: list[int],
                         angle_deg: float = 10.0) -> np.ndarray:
    """(N,N) bool adjacency of the near-duplicate graph of N object camera poses (R (3,3), t (3,) m)
    taken in capture ``order`` (N ints: frame index or file order); the diagonal is False."""
    R = np.stack([np.asarray(p[0], dtype=np.float64) for p in poses])
    t = np.stack([np.asarray(p[1], dtype=np.float64).reshape(3) for p in poses])
    angle, shift = pose_distances(R, t, R, t)
    ratio = np.radians(angle_deg)
    linked = (angle <= angle_deg) & (shift <= ratio)
    sequence = np.argsort(np.asarray(order), kind="stable")
    a, b = sequence[:-1], sequence[1:]
    close = (angle[a, b] <= CONSECUTIVE_FACTOR * angle_deg) & (shift[a, b] <= CONSECUTIVE_FACTOR * ratio)
    linked[a[close], b[close]] = linked[b[close], a[close]] = True
    np.fill_diagonal(linked, False)
    return linked


def split_near_duplicates(poses: list[tuple[np.ndarray, np.ndarray]], order: list[int], test_fraction: float,
                          seed: int, angle_deg: float = 10.0) -> tuple[list[int], list[int]]:
    """``(train, test)`` indices into ``poses`` (object camera poses (R (3,3), t (3,) m), in any order;
    ``order`` their capture order) with no near-duplicate (:func:`near_duplicate_graph`) across the two
    sides; the test side holds about ``test_fraction`` of the photos (at least one photo on each side
    when there are two or more). Frames left out of both lists are those cut off to part a component
    (see the module docstring); when that would leave no training photo (all photos nearly alike),
    they are training photos and near-duplicates remain. Deterministic for a given ``seed``. Both
    lists are sorted."""
    n = len(poses)
    if len(order) != n:
        raise ValueError(f"split_near_duplicates: {n} poses but {len(order)} order entries")
    if not 0.0 <= test_fraction < 1.0:
        raise ValueError(f"split_near_duplicates: test_fraction must be in [0, 1), got {test_fraction}")
    target = min(max(int(round(test_fraction * n)), 1 if test_fraction > 0 else 0), n - 1) if n > 1 else 0
    if target == 0:
        return list(range(n)), []
    linked = near_duplicate_graph(poses, order, angle_deg)
    _, labels = connected_components(csr_matrix(linked), directed=False)
    rng = np.random.default_rng(seed)
    components = [np.flatnonzero(labels == c) for c in rng.permutation(labels.max() + 1)]
    test: list[int] = []
    rest = []
    for members in components:
        if len(test) + len(members) <= target:
            test.extend(members.tolist())
        else:
            rest.append(members)
    dropped: set[int] = set()
    deficit = target - len(test)
    if deficit > FRACTION_TOLERANCE * target and rest:
        # cut the smallest component that can give the deficit and keep some frames for training
        members = min(rest, key=lambda m: (len(m) <= deficit, len(m)))
        block = _grow_block(linked, members, int(rng.choice(members)), deficit)
        test.extend(block)
        inside = np.zeros(n, dtype=bool)
        inside[block] = True
        dropped = set(np.flatnonzero(linked[inside].any(axis=0) & ~inside).tolist())
    chosen = set(test)
    train = [i for i in range(n) if i not in chosen and i not in dropped]
    if not train:  # every photo nearly repeats the block: no clean split exists, keep them for training
        train = sorted(dropped)
    return train, sorted(chosen)


def _grow_block(linked: np.ndarray, members: np.ndarray, start: int, size: int) -> list[int]:
    """Up to ``size`` frames of one component (``members``), breadth first from ``start`` along the
    near-duplicate graph ``linked`` (N,N) bool: a contiguous stretch of a video."""
    allowed = np.zeros(len(linked), dtype=bool)
    allowed[members] = True
    seen, queue, block = {start}, deque([start]), []
    while queue and len(block) < size:
        i = queue.popleft()
        block.append(i)
        for j in np.flatnonzero(linked[i] & allowed):
            if j not in seen:
                seen.add(int(j))
                queue.append(int(j))
    return block
