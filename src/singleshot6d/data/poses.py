"""Random object poses of the synthetic views: their ranges (:class:`PoseRanges`, fitted to a real
dataset by :mod:`singleshot6d.data.pose_prior`) and the draw itself.

Units: metres for translations, radians inside the code (degrees where a name says ``_deg``), pixels
for image points; rotations map model to camera coordinates.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from singleshot6d.geometry import LINEMOD_IMAGE_SIZE, rotation_matrix


@dataclass(frozen=True)
class PoseRanges:
    """Ranges of the random poses: ``span_px`` projected diameter in px of a 640-wide image,
    ``elevation_deg`` of the viewpoint above the object's xy plane, ``inplane_deg`` ± in-plane
    rotation, ``margin`` fraction of the span kept between the centroid and the image border.

    The default span is what a 13 cm object spans at LINEMOD's distances (0.65–1.15 m) with its
    camera; a wider range (e.g. 60–200 px) makes a harder dataset that needs longer training.

    Fields for a real dataset's distribution (:mod:`singleshot6d.data.pose_prior`); their defaults
    draw exactly the poses drawn before they existed: ``azimuth_deg`` (lo, hi) range of the viewpoint's
    azimuth (None: the full circle), ``inplane_centre_deg`` the centre of the in-plane range,
    ``centre_box`` (x0, y0, x1, y1) fractions of the image width/height within which the projected
    origin is drawn uniformly (None: the whole image minus the margin), ``span_log`` the span drawn
    log-uniformly (as many small objects as large ones) instead of uniformly. A ``margin`` of 0 lets the
    centroid reach the border, so up to half of the object is cut off (truncation)."""

    span_px: tuple[float, float] = (65.0, 120.0)
    elevation_deg: tuple[float, float] = (5.0, 85.0)
    inplane_deg: float = 45.0
    margin: float = 0.3
    azimuth_deg: tuple[float, float] | None = None
    inplane_centre_deg: float = 0.0
    centre_box: tuple[float, float, float, float] | None = None
    span_log: bool = False

    def settings(self) -> dict:
        """JSON-able fields; the distribution fields only where they differ from their defaults, so the
        settings of the datasets cached before those fields existed still match."""
        out = {}
        for name, field_ in self.__dataclass_fields__.items():
            value = getattr(self, name)
            if name in _DISTRIBUTION_FIELDS and value == field_.default:
                continue
            out[name] = list(value) if isinstance(value, tuple) else value
        return out


_DISTRIBUTION_FIELDS = ("azimuth_deg", "inplane_centre_deg", "centre_box", "span_log")


def pose_ranges(values: dict | None) -> PoseRanges:
    """:class:`PoseRanges` from a mapping of its fields (lists for the ranges; None: the defaults); an
    unknown key is an error that lists the known ones."""
    values = dict(values or {})
    known = PoseRanges.__dataclass_fields__
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ValueError(f"unknown synthetic pose setting(s) {unknown}; known: {sorted(known)}")
    return PoseRanges(**{k: tuple(v) if isinstance(v, (list, tuple)) else v for k, v in values.items()})


def look_at_rotation(azimuth: float, elevation: float, inplane: float) -> np.ndarray:
    """(3,3) model→camera rotation of a camera on the viewing sphere at ``azimuth``/``elevation``
    (radians) looking at the origin, object +z up in the image, then rotated ``inplane`` about the
    optical axis."""
    view = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    z_c = -view
    down = np.array([0.0, 0.0, -1.0])
    y_c = down - (down @ z_c) * z_c
    y_c /= np.linalg.norm(y_c)
    x_c = np.cross(y_c, z_c)
    R = np.stack([x_c, y_c, z_c])
    return rotation_matrix(np.array([0.0, 0.0, 1.0]), inplane) @ R


def sample_pose(
    rng: np.random.Generator,
    object_diameter: float,
    K: np.ndarray,
    image_size: tuple[int, int],
    ranges: PoseRanges,
    centre_px: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """A random LINEMOD-like pose (R (3,3), t (3,) m). ``centre_px`` (2,) fixes where the origin
    projects; else it is uniform over the image minus a margin."""
    width, height = image_size
    scale = width / LINEMOD_IMAGE_SIZE[0]
    span = (np.exp(rng.uniform(*np.log(ranges.span_px))) if ranges.span_log else rng.uniform(*ranges.span_px)) * scale
    depth = K[0, 0] * object_diameter / span
    if centre_px is None and ranges.centre_box is not None:
        x0, y0, x1, y1 = ranges.centre_box
        centre_px = np.array([rng.uniform(x0 * width, x1 * width), rng.uniform(y0 * height, y1 * height)])
    elif centre_px is None:
        m = min(ranges.margin * span + 2, 0.45 * min(width, height))
        centre_px = np.array([rng.uniform(m, width - m), rng.uniform(m, height - m)])
    elevation = np.deg2rad(rng.uniform(*ranges.elevation_deg))
    # the same draws in the same order for the default ranges (cached datasets are keyed on them)
    azimuth = rng.uniform(0, 2 * np.pi) if ranges.azimuth_deg is None else np.deg2rad(rng.uniform(*ranges.azimuth_deg))
    inplane = rng.uniform(-1, 1) * ranges.inplane_deg
    if ranges.inplane_centre_deg:
        inplane += ranges.inplane_centre_deg
    R = look_at_rotation(azimuth, elevation, np.deg2rad(inplane))
    t = depth * (np.linalg.inv(K) @ np.array([centre_px[0], centre_px[1], 1.0]))
    return R, t
