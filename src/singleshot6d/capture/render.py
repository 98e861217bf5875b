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
    u, v = np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32)
    return (a[0] * u)[None, :] + (a[1] * v + a[2])[:, None] > 0


def warp_plane(image: np.ndarray, plane_to_image: np.ndarray, K: np.ndarray, R_cb: np.ndarray, t_cb: np.ndarray,
               size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """An image lying on the board plane (``plane_to_image`` (3,3): board points (x, y, 1) m → its
    pixels measured from its top-left corner, :meth:`BoardSpec.board_to_page`'s convention) as the
    camera sees it: (warped image of ``size``, bool (h,w) mask of where it is seen in front of the camera)."""
    centres = np.array([[1.0, 0, -0.5], [0, 1, -0.5], [0, 0, 1]])  # pixel corners → centres (cv2's warping)
    H = board_homography(K, R_cb, t_cb) @ np.linalg.inv(centres @ plane_to_image)
    width, height = size
    warped = cv2.warpPerspective(image, H, (width, height), flags=cv2.INTER_LINEAR)
    seen = cv2.warpPerspective(np.ones(image.shape[:2], np.uint8), H, (width, height), flags=cv2.INTER_NEAREST)
    return warped, seen.astype(bool) & in_front(K, R_cb, size)


def warp_page(page: np.ndarray, spec: BoardSpec, dpi: float, K: np.ndarray, R_cb: np.ndarray, t_cb: np.ndarray,
              size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The page (uint8 (H,W) or (H,W,3) at ``dpi``) as the camera sees it: (image like ``page`` of
    ``size``, bool (h,w) mask of the paper). Page pixels are mapped through their centres."""
    return warp_plane(page, spec.board_to_page(dpi), K, R_cb, t_cb, size)


def shadow_mask(mesh: RenderMesh, placement: Placement, K: np.ndarray, R_cb: np.ndarray, t_cb: np.ndarray,
                size: tuple[int, int], light_dir: np.ndarray) -> np.ndarray:
    """bool (h,w): where the object at ``placement`` casts its shadow on the board plane, for a light in
    the direction ``light_dir`` (3,) (camera frame, towards the light, as :func:`singleshot6d.data.render.render`
    takes); all False when that light is not above the table (less than ~12° over it)."""
    towards = R_cb.T @ np.asarray(light_dir, dtype=np.float64)
    towards /= np.linalg.norm(towards)
    if towards[2] > -0.2:  # up is −z
        return np.zeros((size[1], size[0]), dtype=bool)
    points = mesh.vertices @ placement.R.T + placement.t
    flat = points - (points[:, 2] / towards[2])[:, None] * towards  # along the light onto z = 0
    cam = flat @ R_cb.T + t_cb
    n = len(mesh.faces)
    flattened = RenderMesh(cam, mesh.faces, np.zeros((n, 3)), np.zeros((n, 3)), closed=False)
    return render([flattened], [(np.eye(3), np.zeros(3))], K, size).object_index == 0


def _darken(rgb: np.ndarray, cast: np.ndarray, strength: float, sigma_px: float) -> None:
    """Darken ``rgb`` (h,w,3) in place by ``strength`` under the mask ``cast`` blurred by ``sigma_px``."""
    ys, xs = np.nonzero(cast)
    if len(xs) == 0:
        return
    pad = int(np.ceil(4 * sigma_px))
    y0, y1 = max(0, ys.min() - pad), min(cast.shape[0], ys.max() + pad + 1)
    x0, x1 = max(0, xs.min() - pad), min(cast.shape[1], xs.max() + pad + 1)
    soft = cv2.GaussianBlur(cast[y0:y1, x0:x1].astype(np.float32), (0, 0), sigma_px)
    crop = rgb[y0:y1, x0:x1]
    crop[:] = (crop * (1.0 - strength * soft)[..., None].astype(np.float32)).astype(np.uint8)


def render_view(page: np.ndarray | None, spec: BoardSpec, dpi: float, K: np.ndarray, R_cb: np.ndarray,
                t_cb: np.ndarray, size: tuple[int, int], background: np.ndarray, mesh: RenderMesh | None = None,
                placement: Placement | None = None, light: dict | None = None,
                paper_tint: np.ndarray = np.ones(3), shadow: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A rendered photo: (rgb uint8 (h,w,3), bool (h,w) visible object mask). ``background`` uint8
    (h,w,3) shows outside the paper (``page`` None: no paper, the object on the background alone);
    ``placement`` (default: the board's) puts ``mesh`` on the board; ``light`` = {light_dir, ambient,
    light_color} as :func:`singleshot6d.data.render.render` takes; ``paper_tint`` (3,) multiplies
    the page (paper colour and illumination); ``shadow`` (0–1) darkens the object's soft shadow
    (:func:`shadow_mask`) by that fraction."""
    rgb = background.copy()
    if page is not None:
        warped, paper = warp_page(page, spec, dpi, K, R_cb, t_cb, size)
        channels = [warped] * 3 if warped.ndim == 2 else cv2.split(warped)
        tinted = cv2.merge([cv2.convertScaleAbs(c, alpha=float(a)) for c, a in zip(channels, paper_tint)])
        cv2.copyTo(tinted, paper.view(np.uint8), rgb)
    mask = np.zeros(rgb.shape[:2], dtype=bool)
    placement = placement or spec.placement
    if mesh is not None and placement is not None:
        light = light or {}
        if shadow > 0:
            _darken(rgb, shadow_mask(mesh, placement, K, R_cb, t_cb, size, light.get("light_dir", np.array([0.0, 0, -1]))),
                    shadow, max(1.0, size[0] / 400))
        R, t = object_pose(placement, R_cb, t_cb)
        drawn = render([mesh], [(R, t)], K, size, **light)
        mask = drawn.object_index == 0
        cv2.copyTo(drawn.rgb, mask.view(np.uint8), rgb)
    return rgb, mask
