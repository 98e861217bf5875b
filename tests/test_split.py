"""The capture's train/test split keeps near-duplicates (close viewpoints, consecutive video frames) on
one side."""
import numpy as np
import pytest

from singleshot6d.capture.split import near_duplicate_graph, split_near_duplicates
from singleshot6d.data.check.checks import pose_distances
from singleshot6d.geometry import rotation_matrix


def _look_at(azimuth_deg: float, elevation_deg: float, distance: float, roll_deg: float = 0.0):
    """Object camera pose (R, t m) of a camera on a sphere around the origin looking at it."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    centre = distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    z = -centre / distance
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = rotation_matrix(np.array([0.0, 0.0, 1.0]), np.radians(roll_deg)) @ np.stack([x, y, z])
    return R, -R @ centre


def _crossing(poses, train, test, angle_deg=10.0):
    R = np.stack([p[0] for p in poses])
    t = np.stack([p[1] for p in poses])
    angle, shift = pose_distances(R[test], t[test], R[train], t[train])
    return int(((angle <= angle_deg) & (shift <= np.radians(angle_deg))).sum())


def test_photos_from_scattered_viewpoints_keep_their_twins_on_one_side():
    rng = np.random.default_rng(0)
    poses, order = [], []
    for k in range(60):  # 60 viewpoints, each photographed twice from almost the same place
        az, el, d, roll = rng.uniform(0, 360), rng.uniform(15, 75), rng.uniform(0.3, 0.6), rng.uniform(-30, 30)
        poses.append(_look_at(az, el, d, roll))
        poses.append(_look_at(az + 2, el + 1, d * 1.02, roll + 1))
    order = list(range(len(poses)))
    train, test = split_near_duplicates(poses, order, 0.25, seed=1)
    assert _crossing(poses, train, test) == 0
    assert not set(train) & set(test)
    assert abs(len(test) / len(poses) - 0.25) < 0.05
    assert len(train) + len(test) >= 0.9 * len(poses)
    for k in range(0, len(poses), 2):  # twins together
        assert (k in test) == (k + 1 in test)
    assert split_near_duplicates(poses, order, 0.25, seed=1) == (train, test)
    assert split_near_duplicates(poses, order, 0.25, seed=2) != (train, test)


def test_a_video_is_split_into_contiguous_blocks():
    # a camera circling the object twice, 3 degrees per frame, going up on the second round
    poses = [_look_at(3.0 * k, 20 + 0.1 * k, 0.4, 5 * np.sin(k / 10)) for k in range(240)]
    order = list(range(240))
    shuffled = np.random.default_rng(3).permutation(240)  # the lists may come in any order
    train, test = split_near_duplicates([poses[i] for i in shuffled], [order[i] for i in shuffled], 0.2, seed=0)
    train, test = sorted(shuffled[train].tolist()), sorted(shuffled[test].tolist())
    assert _crossing(poses, train, test) == 0
    assert abs(len(test) / 240 - 0.2) < 0.05
    assert len(train) > 0.6 * 240
    runs = 1 + int((np.diff(test) > 1).sum())
    assert runs <= 4  # blocks of frames, not alternate frames
    linked = near_duplicate_graph(poses, order)
    assert linked[np.arange(239), np.arange(1, 240)].all()


@pytest.mark.parametrize("fraction", [0.0, 0.1])
def test_small_and_degenerate_splits(fraction):
    poses = [_look_at(40.0 * k, 30, 0.4) for k in range(9)]
    train, test = split_near_duplicates(poses, list(range(9)), fraction, seed=0)
    assert len(test) == (0 if fraction == 0 else 1) and len(train) == 9 - len(test)
    assert split_near_duplicates(poses[:1], [0], 0.5, seed=0) == ([0], [])
    with pytest.raises(ValueError, match="test_fraction"):
        split_near_duplicates(poses, list(range(9)), 1.0, seed=0)


def test_photos_all_alike_still_give_both_sides():
    poses = [_look_at(1.0 * k, 30, 0.4) for k in range(6)]  # all within 10 degrees of each other
    train, test = split_near_duplicates(poses, list(range(6)), 0.3, seed=0)
    assert len(test) == 2 and len(train) == 4 and not set(train) & set(test)
