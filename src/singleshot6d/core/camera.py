"""Camera intrinsics files and values: ``{"fx", "fy", "cx", "cy"}`` or ``{"K"}`` JSON, validated.

Used by ``predict.py`` (``camera=``), by training and evaluation (``data.camera``) and by the data
checker (``--camera``); all take the same values (:func:`camera_from_config`). Units: pixels.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from singleshot6d.core.errors import InputError
from singleshot6d.geometry import LINEMOD_IMAGE_SIZE, LINEMOD_K, camera_matrix


class CameraFileError(InputError):
    """A camera intrinsics file that is missing, malformed or physically impossible."""


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics ``K`` (3,3) in pixels, plus the image size ``(width, height)`` they belong
    to when known (``None``: any size is accepted)."""

    K: np.ndarray
    image_size: tuple[int, int] | None = None
    source: str = "default"

    def check_image(self, image_size: tuple[int, int], name: str) -> None:
        """Raise ValueError when an image of ``image_size`` (W, H) contradicts the declared size."""
        if self.image_size is not None and tuple(image_size) != tuple(self.image_size):
            raise ValueError(
                f"{name}: image is {image_size[0]}×{image_size[1]} px but the camera ({self.source}) "
                f"is declared for {self.image_size[0]}×{self.image_size[1]} px; give the camera of "
                f"these images with camera=path.json"
            )


def load_camera(path: str | Path) -> Camera:
    """Read a camera JSON file and validate it.

    Accepted content (a JSON object):
      * ``{"fx": …, "fy": …, "cx": …, "cy": …}`` (pixels), or
      * ``{"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]}`` (also a flat list of 9, row-major, also under
        the BOP name ``"cam_K"``),
      * optionally ``"width"`` and ``"height"`` (pixels): every input image must then have that size.

    Raises:
        CameraFileError: naming the file and what is wrong (missing file, bad JSON, missing keys,
            non-finite or non-positive focal lengths, a last row other than ``[0, 0, 1]``, …).
    """
    path = Path(path)
    if not path.is_file():
        raise CameraFileError(f"camera file not found: {path}")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CameraFileError(f"camera file {path} is not valid JSON: {err}") from err
    try:
        return camera_from_dict(data, source=str(path))
    except CameraFileError as err:
        raise CameraFileError(f"camera file {path}: {err}") from None


def camera_from_dict(data: object, source: str = "config") -> Camera:
    """Build and validate a :class:`Camera` from the mapping described in :func:`load_camera`."""
    if not isinstance(data, dict):
        raise CameraFileError(f"expected a JSON object with fx, fy, cx, cy or K, got {type(data).__name__}")
    matrix_key = next((k for k in ("K", "cam_K") if k in data), None)
    focal_keys = ("fx", "fy", "cx", "cy")
    if matrix_key is not None:
        try:
            K = np.asarray(data[matrix_key], dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise CameraFileError(f"'{matrix_key}' must be a 3×3 matrix of numbers: {err}") from None
        if K.size != 9 or K.ndim not in (1, 2) or (K.ndim == 2 and K.shape != (3, 3)):
            raise CameraFileError(f"'{matrix_key}' must be 3×3 or a flat list of 9 numbers, got shape {K.shape}")
        K = K.reshape(3, 3)
    elif all(k in data for k in focal_keys):
        try:
            values = [float(data[k]) for k in focal_keys]
        except (TypeError, ValueError) as err:
            raise CameraFileError(f"fx, fy, cx, cy must be numbers: {err}") from None
        K = camera_matrix(*values)
    else:
        missing = [k for k in focal_keys if k not in data]
        raise CameraFileError(f"needs either 'K' (3×3) or all of fx, fy, cx, cy (missing {', '.join(missing)})")
    if not np.isfinite(K).all():
        raise CameraFileError(f"intrinsics contain non-finite values: {K.tolist()}")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CameraFileError(f"focal lengths must be positive pixels, got fx={K[0, 0]}, fy={K[1, 1]}")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0:
        raise CameraFileError(f"K must be upper triangular with last row [0, 0, 1], got {K.tolist()}")
    size = None
    if "width" in data or "height" in data:
        try:
            size = (int(data["width"]), int(data["height"]))
        except (KeyError, TypeError, ValueError):
            raise CameraFileError("'width' and 'height' must both be given, as integers (pixels)") from None
        if min(size) <= 0:
            raise CameraFileError(f"width and height must be positive, got {size}")
    return Camera(K=K, image_size=size, source=source)


def default_camera() -> Camera:
    """The LINEMOD camera (docs/data.md); see :func:`camera_size_warning` for other image sizes."""
    return Camera(K=LINEMOD_K.copy(), image_size=None, source="LINEMOD_K (default)")


def camera_size_warning(camera: Camera, image_size: tuple[int, int]) -> str | None:
    """A warning when the default LINEMOD camera meets images that are not 640×480 (its intrinsics
    then give wrong poses), else None."""
    if camera.source.startswith("LINEMOD_K") and tuple(image_size) != tuple(LINEMOD_IMAGE_SIZE):
        return (f"images are {image_size[0]}×{image_size[1]} px but the camera is the default LINEMOD_K "
                f"(640×480): poses will be wrong unless these are LINEMOD intrinsics; give camera=path.json")
    return None


def camera_values(value: object) -> np.ndarray | None:
    """(3,3) K of ``"fx,fy,cx,cy"`` (commas or spaces) or a sequence of those 4 numbers; None when
    ``value`` is neither (e.g. a file path)."""
    if isinstance(value, str):
        try:
            numbers = [float(v) for v in value.replace(",", " ").split()]
        except ValueError:
            return None
    elif isinstance(value, (list, tuple)):
        try:
            numbers = [float(v) for v in value]
        except (TypeError, ValueError):
            raise CameraFileError(f"expected 4 numbers fx, fy, cx, cy, got {list(value)!r}") from None
        if len(numbers) != 4:
            raise CameraFileError(f"expected 4 numbers fx, fy, cx, cy, got {len(numbers)}: {numbers}")
    else:
        return None
    return camera_matrix(*numbers) if len(numbers) == 4 else None


def camera_from_config(camera: str | dict | list | None, what: str = "camera=") -> Camera:
    """A camera setting → :class:`Camera`: ``None`` → LINEMOD_K; ``"fx,fy,cx,cy"`` or a list of those
    4 numbers → their K; any other string → :func:`load_camera` (a JSON ``{fx, fy, cx, cy}`` /
    ``{K}`` / BOP ``{cam_K}`` file); a mapping → :func:`camera_from_dict`. ``what`` names the setting
    in errors (``camera=`` of predict.py, ``data.camera`` of training, ``--camera`` of the checker)."""
    if camera is None or camera == "":
        return default_camera()
    try:
        K = camera_values(camera if not isinstance(camera, Path) else str(camera))
        if K is not None:
            return camera_from_dict({"K": K.tolist()}, source=f"{what} {camera}")
        if isinstance(camera, (str, Path)):
            if not Path(camera).is_file():
                raise CameraFileError(f"camera file not found: {camera} (give a camera.json file or "
                                      "'fx,fy,cx,cy')")
            return load_camera(camera)
        return camera_from_dict(dict(camera), source="config")
    except CameraFileError as err:
        raise CameraFileError(f"{what} in the config: {err}" if what == "camera=" else f"{what}: {err}") from None
