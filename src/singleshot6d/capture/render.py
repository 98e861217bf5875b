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


def warp_page(page: np.ndarray, spec: BoardSpec, dpi: float, K: np.ndarray, R_cb: np.ndarray, t_cb: np.ndarray,
              size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The page (uint8 (H,W) or (H,W,3) at ``dpi``) as the camera sees it: (image like ``page`` of
    ``size``, bool (h,w) mask of the paper). Page pixels are mapped through their centres."""
    centres = np.array([[1.0, 0, -0.5], [0, 1, -0.5], [0, 0, 1]])  # board_to_page's pixel corners → centres
    H = board_homography(K, R_cb, t_cb) @ np.linalg.inv(centres @ spec.board_to_page(dpi))
    width, height = size
    image = cv2.warpPerspective(page, H, (width, height), flags=cv2.INTER_LINEAR)
    paper = cv2.warpPerspective(np.ones(page.shape[:2], np.uint8), H, (width, height), flags=cv2.INTER_NEAREST)
    return image, paper.astype(bool)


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
