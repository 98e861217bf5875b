"""One photo of a board capture, rendered: the printed page warped onto the table plane by the camera,
the object standing on it at its placement, drawn over a background.

A camera pose ``(R_cb, t_cb)`` maps board points (m, :mod:`singleshot6d.capture.board`'s frame) to the
camera frame: ``X_cam = R_cb @ X_board + t_cb``. Images are (width, height) = ``size`` px, RGB uint8.
"""
from __future__ import annotations

import cv2
import numpy as np

from singleshot6d.capture.board import BoardSpec, Placement
from singleshot6d.data.render import RenderMesh, render


def board_homography(K: np.ndarray, R_cb: np.ndarray, t_cb: np.ndarray) -> np.ndarray:
    """(3,3) homography of board-plane points (x, y, 1) in metres (z = 0) to image pixels."""
    return K @ np.column_stack([R_cb[:, 0], R_cb[:, 1], t_cb])


def object_pose(placement: Placement, R_cb: np.ndarray, t_cb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The object's camera pose (R (3,3), t (3,) m): the board pose composed with the placement."""
    return R_cb @ placement.R, R_cb @ placement.t + t_cb


def in_front(K: np.ndarray, R_cb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """bool (h,w): the pixels whose rays meet the board plane in front of the camera (below the
    horizon), for a camera above the plane."""
    width, height = size
    a = (R_cb[:, 2] @ np.linalg.inv(K)).astype(np.float32)  # board z of the ray through (u, v, 1)
    return (a[0] * np.arange(width, dtype=np.float32))[None, :] + (a[1] * np.arange(height, dtype=np.float32) + a[2])[:, None] > 0


def warp_plane(image: np.ndarray, plane_to_image: np.ndarray, K: np.ndarray, R_cb: np.ndarray, t_cb: np.ndarray,
               size: tuple[int, int], front: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """An image lying on the board plane (``plane_to_image`` (3,3): board points (x, y, 1) m → its
    pixels measured from its top-left corner, :meth:`BoardSpec.board_to_page`'s convention) as the
    camera sees it: (warped image of ``size``, bool (h,w) mask of where it is seen; ``front``, the
    :func:`in_front` mask, when already known)."""
    centres = np.array([[1.0, 0, -0.5], [0, 1, -0.5], [0, 0, 1]])  # pixel corners → centres (cv2's warping)
    H = board_homography(K, R_cb, t_cb) @ np.linalg.inv(centres @ plane_to_image)
    width, height = size
    warped = cv2.warpPerspective(image, H, (width, height), flags=cv2.INTER_LINEAR)
    seen = cv2.warpPerspective(np.ones(image.shape[:2], np.uint8), H, (width, height), flags=cv2.INTER_NEAREST)
    return warped, seen.astype(bool) & (in_front(K, R_cb, size) if front is None else front)


def warp_page(page: np.ndarray, spec: BoardSpec, dpi: float, K: np.ndarray, R_cb: np.ndarray, t_cb: np.ndarray,
              size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The page (uint8 (H,W) or (H,W,3) at ``dpi``) as the camera sees it: (image like ``page`` of
    ``size``, bool (h,w) mask of the paper). Page pixels are mapped through their centres."""
    return warp_plane(page, spec.board_to_page(dpi), K, R_cb, t_cb, size)


def render_view(page: np.ndarray, spec: BoardSpec, dpi: float, K: np.ndarray, R_cb: np.ndarray, t_cb: np.ndarray,
                size: tuple[int, int], background: np.ndarray, mesh: RenderMesh | None = None,
                placement: Placement | None = None, light: dict | None = None,
                paper_tint: np.ndarray = np.ones(3)) -> tuple[np.ndarray, np.ndarray]:
    """A rendered photo: (rgb uint8 (h,w,3), bool (h,w) visible object mask). ``background`` uint8
    (h,w,3) shows outside the paper; ``placement`` (default: the board's) puts ``mesh`` on the board;
    ``light`` = {light_dir, ambient, light_color} as :func:`singleshot6d.data.render.render` takes;
    ``paper_tint`` (3,) multiplies the page (paper colour and illumination)."""
    warped, paper = warp_page(page, spec, dpi, K, R_cb, t_cb, size)
    if warped.ndim == 2:
        warped = np.repeat(warped[..., None], 3, axis=2)
    rgb = background.copy()
    rgb[paper] = np.clip(warped[paper] * np.asarray(paper_tint), 0, 255).astype(np.uint8)
    mask = np.zeros(rgb.shape[:2], dtype=bool)
    placement = placement or spec.placement
    if mesh is not None and placement is not None:
        R, t = object_pose(placement, R_cb, t_cb)
        drawn = render([mesh], [(R, t)], K, size, **(light or {}))
        mask = drawn.object_index == 0
        rgb[mask] = drawn.rgb[mask]
    return rgb, mask
