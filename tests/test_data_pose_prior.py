"""The pose distribution of a labelled dataset (singleshot6d.data.pose_prior) and the generator's
PoseRanges fields it needs (unchanged draws for the defaults)."""
from __future__ import annotations

import numpy as np
import pytest

from singleshot6d.data.pose_prior import (azimuth_range, estimate_pose_ranges, inplane_range, pose_angles,
                                          uniform_range)
from singleshot6d.data.linemod import scaled_camera
from singleshot6d.data.poses import PoseRanges, look_at_rotation, pose_ranges, sample_pose
from singleshot6d.geometry import LINEMOD_IMAGE_SIZE, LINEMOD_K, rotation_matrix


def _sample(ranges: PoseRanges, n: int, K=LINEMOD_K, size=LINEMOD_IMAGE_SIZE, diameter=0.2, seed=0):
    rng = np.random.default_rng(seed)
    poses = [sample_pose(rng, diameter, K, size, ranges) for _ in range(n)]
    return np.stack([p[0] for p in poses]), np.stack([p[1] for p in poses])


def _old_sample_pose(rng, object_diameter, K, image_size, ranges):
    """sample_pose as it was before the distribution fields (commit dee3f5a), the reference of the draws."""
    width, height = image_size
    span = rng.uniform(*ranges.span_px) * (width / LINEMOD_IMAGE_SIZE[0])
    depth = K[0, 0] * object_diameter / span
    m = min(ranges.margin * span + 2, 0.45 * min(width, height))
    centre_px = np.array([rng.uniform(m, width - m), rng.uniform(m, height - m)])
    elevation = np.deg2rad(rng.uniform(*ranges.elevation_deg))
    R = look_at_rotation(rng.uniform(0, 2 * np.pi), elevation, np.deg2rad(rng.uniform(-1, 1) * ranges.inplane_deg))
    return R, depth * (np.linalg.inv(K) @ np.array([centre_px[0], centre_px[1], 1.0]))


@pytest.mark.parametrize("ranges", [PoseRanges(), PoseRanges(span_px=(30, 300), elevation_deg=(-10, 60), inplane_deg=180)])
def test_sample_pose_draws_what_it_drew_before_the_new_fields(ranges):
    K = scaled_camera((320, 240))
    for i in range(20):
        new = sample_pose(np.random.default_rng([0, 0, 0, i]), 0.12, K, (320, 240), ranges)
        old = _old_sample_pose(np.random.default_rng([0, 0, 0, i]), 0.12, K, (320, 240), ranges)
        assert new[0].tobytes() == old[0].tobytes() and new[1].tobytes() == old[1].tobytes()


def test_the_settings_of_default_ranges_are_the_old_ones():
    assert PoseRanges().settings() == {"span_px": [65.0, 120.0], "elevation_deg": [5.0, 85.0], "inplane_deg": 45.0,
                                       "margin": 0.3}
    extended = PoseRanges(azimuth_deg=(10, 50), centre_box=(0.1, 0.2, 0.9, 0.8), inplane_centre_deg=5.0)
    assert extended.settings()["azimuth_deg"] == [10, 50] and extended.settings()["inplane_centre_deg"] == 5.0
    assert pose_ranges(extended.settings()) == extended  # the config form reads back


def test_pose_angles_invert_look_at_rotation():
    rng = np.random.default_rng(1)
    a = rng.uniform(-np.pi, np.pi, 50)
    e = rng.uniform(-1.4, 1.4, 50)
    i = rng.uniform(-np.pi, np.pi, 50)
    R = np.stack([look_at_rotation(*x) for x in zip(a, e, i)])
    az, el, ip = pose_angles(R)
    np.testing.assert_allclose(el, e, atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (az - a))), 0, atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (ip - i))), 0, atol=1e-9)
    _, _, straight_down = pose_angles(rotation_matrix(np.array([1.0, 0, 0]), np.pi)[None])
    assert np.isnan(straight_down[0])  # looking along the object's z axis: no in-plane angle


def test_estimate_recovers_the_ranges_poses_were_drawn_from():
    truth = PoseRanges(span_px=(40.0, 250.0), elevation_deg=(10.0, 70.0), inplane_deg=20.0, margin=0.3,
                       azimuth_deg=(30.0, 200.0), inplane_centre_deg=15.0, centre_box=(0.2, 0.25, 0.8, 0.7))
    R, t = _sample(truth, 800)
    est = estimate_pose_ranges(R, t, LINEMOD_K, LINEMOD_IMAGE_SIZE, 0.2)
    np.testing.assert_allclose(est.span_px, truth.span_px, rtol=0.04)
    np.testing.assert_allclose(est.elevation_deg, truth.elevation_deg, atol=2.0)
    assert est.inplane_deg == pytest.approx(20.0, abs=1.5) and est.inplane_centre_deg == pytest.approx(15.0, abs=1.5)
    np.testing.assert_allclose(est.azimuth_deg, truth.azimuth_deg, atol=5.0)
    np.testing.assert_allclose(est.centre_box, truth.centre_box, atol=0.02)
    # the estimate draws poses like the labels: a second estimate from its own draws agrees
    R2, t2 = _sample(est, 800, seed=1)
    again = estimate_pose_ranges(R2, t2, LINEMOD_K, LINEMOD_IMAGE_SIZE, 0.2)
    np.testing.assert_allclose(again.span_px, truth.span_px, rtol=0.06)


def test_estimate_of_default_draws_at_another_camera_and_size():
    K = scaled_camera((320, 240))
    R, t = _sample(PoseRanges(), 600, K=K, size=(320, 240), diameter=0.12)
    est = estimate_pose_ranges(R, t, K, (320, 240), 0.12)
    np.testing.assert_allclose(est.span_px, (65, 120), rtol=0.04)  # px of a 640-wide image, as PoseRanges
    np.testing.assert_allclose(est.elevation_deg, (5, 85), atol=2.5)
    assert est.azimuth_deg is None  # the full circle
    assert est.inplane_deg == pytest.approx(45, abs=3) and abs(est.inplane_centre_deg) < 3
    assert 0.1 < est.margin <= 0.5
    assert est.centre_box[0] < 0.35 and est.centre_box[2] > 0.65


def test_the_range_helpers():
    assert uniform_range(np.linspace(0, 10, 10001)) == pytest.approx((0, 10), abs=1e-6)
    assert uniform_range([1.0, np.nan, 1.0]) == (1.0, 1.0)
    with pytest.raises(ValueError, match="no finite"):
        uniform_range([np.nan])
    lo, hi = azimuth_range(np.linspace(300, 400, 500) % 360)  # an arc across 0°
    assert lo == pytest.approx(300, abs=1) and hi == pytest.approx(400, abs=1)
    assert azimuth_range(np.linspace(0, 359, 300)) is None
    assert inplane_range(np.linspace(-179, 179, 500)) == (0.0, 180.0)
    across = (np.linspace(170, 210, 400) + 180) % 360 - 180  # ±20° about 190° = -170°, across ±180°
    centre, half = inplane_range(across)
    assert centre == pytest.approx(-170, abs=1) and half == pytest.approx(20, abs=1)


def test_estimate_rejects_bad_poses():
    with pytest.raises(ValueError, match="in front of the camera"):
        estimate_pose_ranges(np.eye(3)[None], np.array([[0, 0, -1.0]]), LINEMOD_K, LINEMOD_IMAGE_SIZE, 0.1)
    with pytest.raises(ValueError, match="as many rotations"):
        estimate_pose_ranges(np.eye(3)[None], np.zeros((2, 3)), LINEMOD_K, LINEMOD_IMAGE_SIZE, 0.1)
