"""The pose distribution of a labelled dataset, as the generator's :class:`PoseRanges`.

From the ground-truth poses (R, t model→camera) of the training images, the camera K, the image size
and the object's diameter, :func:`estimate_pose_ranges` estimates the ranges the synthetic generator
draws from (:func:`singleshot6d.data.synthesize.sample_pose`), in its conventions:

* ``span_px``: the projected diameter ``f_x · d / t_z`` in px of a 640-wide image;
* ``elevation_deg`` / ``azimuth_deg``: the viewpoint (the optical axis seen from the object) above the
  object's xy plane and around its z axis, as :func:`~singleshot6d.data.synthesize.look_at_rotation`;
* ``inplane_deg`` / ``inplane_centre_deg``: the rotation about the optical axis relative to the
  object's +z pointing up in the image;
* ``centre_box``: where the object's origin projects, as fractions of the image width and height.

Each range is a robust percentile interval (2–98 % by default), widened by the share of a uniform
range that such an interval leaves out, so that poses drawn uniformly from a range give back that
range. Angles are in degrees in the result, radians in :func:`pose_angles`.
"""
from __future__ import annotations

import numpy as np

from singleshot6d.data.poses import PoseRanges, look_at_rotation
from singleshot6d.geometry import LINEMOD_IMAGE_SIZE

#: Largest gap (degrees) between the azimuths of the labels below which they count as the full circle.
FULL_CIRCLE_GAP_DEG = 45.0
#: An in-plane half-range beyond this (degrees) counts as any in-plane angle (±180°).
FULL_INPLANE_DEG = 170.0


def pose_angles(R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(azimuth, elevation, inplane)`` (n,) radians of rotations R (n,3,3) model→camera: the inverse
    of :func:`~singleshot6d.data.synthesize.look_at_rotation` (``R == look_at_rotation(a, e, i)``).
    The optical axis is the third row of R; the in-plane angle is NaN where it looks straight down or
    up the object's z axis (undefined there)."""
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    view = -R[:, 2]  # from the object towards the camera, model frame
    elevation = np.arcsin(np.clip(view[:, 2], -1.0, 1.0))
    azimuth = np.arctan2(view[:, 1], view[:, 0])
    inplane = np.full(len(R), np.nan)
    for k in np.flatnonzero(np.abs(view[:, 2]) < 1 - 1e-9):
        upright = look_at_rotation(azimuth[k], elevation[k], 0.0)
        rz = R[k] @ upright.T  # the rotation about the optical axis
        inplane[k] = np.arctan2(rz[1, 0], rz[0, 0])
    return azimuth, elevation, inplane


def projected_span_px(t: np.ndarray, K: np.ndarray, image_size: tuple[int, int], diameter: float) -> np.ndarray:
    """(n,) projected diameter ``f_x · diameter / t_z`` of objects at translations t (n,3) m, in px of a
    640-wide image (the unit of ``PoseRanges.span_px``)."""
    t = np.asarray(t, dtype=np.float64).reshape(-1, 3)
    return K[0, 0] * diameter / t[:, 2] * LINEMOD_IMAGE_SIZE[0] / image_size[0]


def uniform_range(values: np.ndarray, percentiles: tuple[float, float] = (2.0, 98.0)) -> tuple[float, float]:
    """The (lo, hi) of a uniform distribution whose ``percentiles`` are those of ``values`` (NaN ignored):
    the percentile interval widened on each side by the share of the range it leaves out there."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        raise ValueError("no finite values to estimate a range from")
    p_lo, p_hi = percentiles
    a, b = np.percentile(v, [p_lo, p_hi])
    width = (b - a) / max((p_hi - p_lo) / 100.0, 1e-9)
    return float(a - width * p_lo / 100.0), float(b + width * (100.0 - p_hi) / 100.0)


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def azimuth_range(azimuth_deg: np.ndarray, percentiles: tuple[float, float] = (2.0, 98.0)) -> tuple[float, float] | None:
    """The arc (lo, hi) degrees, ``lo < hi``, that azimuths (n,) cover, or None for the full circle (the
    largest gap between neighbouring azimuths is under :data:`FULL_CIRCLE_GAP_DEG`). The arc starts
    after the largest gap and is :func:`uniform_range` of the azimuths unwrapped from there."""
    a = np.sort(np.asarray(azimuth_deg, dtype=np.float64)[np.isfinite(azimuth_deg)] % 360.0)
    if len(a) < 2:
        return None
    gaps = np.diff(np.concatenate([a, a[:1] + 360.0]))
    k = int(np.argmax(gaps))
    if gaps[k] < FULL_CIRCLE_GAP_DEG:
        return None
    start = a[(k + 1) % len(a)]
    lo, hi = uniform_range((a - start) % 360.0, percentiles)
    if hi - lo >= 360.0:
        return None
    return float(start + lo), float(start + hi)


def inplane_range(inplane_deg: np.ndarray, percentiles: tuple[float, float] = (2.0, 98.0)) -> tuple[float, float]:
    """``(centre, half_range)`` degrees of in-plane angles (n,): the circular mean, and the half-range of
    a uniform distribution about it with the same high percentile of ``|angle − centre|``; any angle
    (0, 180) when the half-range exceeds :data:`FULL_INPLANE_DEG`."""
    a = np.deg2rad(np.asarray(inplane_deg, dtype=np.float64))
    a = a[np.isfinite(a)]
    if len(a) == 0:
        return 0.0, 180.0
    centre = float(np.rad2deg(np.arctan2(np.sin(a).mean(), np.cos(a).mean())))
    deviation = np.abs(_wrap_deg(np.rad2deg(a) - centre))
    share = (percentiles[1] - percentiles[0]) / 100.0
    half = float(np.percentile(deviation, 100.0 * share) / share)
    if half > FULL_INPLANE_DEG:
        return 0.0, 180.0
    return centre, half


def estimate_pose_ranges(
    R: np.ndarray,
    t: np.ndarray,
    K: np.ndarray,
    image_size: tuple[int, int],
    diameter: float,
    percentiles: tuple[float, float] = (2.0, 98.0),
) -> PoseRanges:
    """:class:`PoseRanges` of ground-truth poses R (n,3,3), t (n,3) m seen through K (3,3) in images of
    ``image_size`` (width, height) px, for an object of ``diameter`` m (module doc for each field).

    ``margin`` is the low percentile of the distance from the projected origin to the nearest image
    border, in object spans (what the generator keeps free when it has no ``centre_box``), in [0, 0.5].
    """
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(-1, 3)
    K = np.asarray(K, dtype=np.float64)
    if len(R) == 0 or len(R) != len(t):
        raise ValueError(f"need as many rotations as translations, at least one; got {len(R)} and {len(t)}")
    if not (t[:, 2] > 0).all():
        raise ValueError("every pose must put the object in front of the camera (t_z > 0)")
    width, height = int(image_size[0]), int(image_size[1])
    span = projected_span_px(t, K, (width, height), diameter)
    azimuth, elevation, inplane = (np.rad2deg(a) for a in pose_angles(R))
    lo_el, hi_el = uniform_range(elevation, percentiles)
    centre, half = inplane_range(inplane, percentiles)
    uvw = t @ K.T
    centre_px = uvw[:, :2] / uvw[:, 2:3]
    fx, fy = centre_px[:, 0] / width, centre_px[:, 1] / height
    box_x, box_y = uniform_range(fx, percentiles), uniform_range(fy, percentiles)
    border = np.minimum.reduce([centre_px[:, 0], width - centre_px[:, 0], centre_px[:, 1], height - centre_px[:, 1]])
    span_here = span * width / LINEMOD_IMAGE_SIZE[0]
    margin = float(np.clip(np.percentile(border / span_here, percentiles[0]), 0.0, 0.5))
    lo_span, hi_span = uniform_range(span, percentiles)
    return PoseRanges(
        span_px=(max(lo_span, 1.0), max(hi_span, lo_span + 1.0)),
        elevation_deg=(max(lo_el, -90.0), min(hi_el, 90.0)),
        inplane_deg=half,
        margin=margin,
        azimuth_deg=azimuth_range(azimuth, percentiles),
        inplane_centre_deg=centre,
        centre_box=(max(box_x[0], 0.0), max(box_y[0], 0.0), min(box_x[1], 1.0), min(box_y[1], 1.0)),
    )
