"""The common sample every reader returns, and the lazy record it is loaded from.

Readers only parse label files when they are built; a :class:`FrameRecord` holds paths and
annotations, and :meth:`FrameRecord.load` reads the image and masks into a :class:`Sample`.
Units: pixels for image points, metres for ``t``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from singleshot6d.geometry import solve_pnp


@dataclass
class ObjectAnnotation:
    """One object in an image.

    ``cls`` class index in the model; ``obj_id`` BOP id (0 if none); ``points`` (9,2) pixels of the
    control points (docs/method.md order); ``R`` (3,3) and ``t`` (3,) metres model→camera, or None where
    the layout has no pose; ``mask`` bool (H,W) visible mask or None.
    """

    cls: int
    obj_id: int
    points: np.ndarray
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    mask: np.ndarray | None = None


@dataclass
class Sample:
    """One image with its objects: ``image`` uint8 (H,W,3) RGB, ``K`` (3,3) intrinsics in pixels."""

    image: np.ndarray
    K: np.ndarray
    objects: list[ObjectAnnotation]
    path: str = ""
    scene_id: int = 0
    im_id: int = 0

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return int(self.image.shape[1]), int(self.image.shape[0])


@dataclass
class ObjectRecord:
    """An object annotation before loading: ``points`` (9,2) px, optional pose, optional mask path.

    When ``R`` is None and ``control_points`` (9,3) are given, :meth:`FrameRecord.load` recovers the
    pose by PnP from the 9 points (the LINEMOD layout stores no pose), unless training's data check
    has already stored it here.
    """

    cls: int
    obj_id: int
    points: np.ndarray
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    mask_path: str | None = None
    control_points: np.ndarray | None = None
    label: tuple[str, int | None] | None = None  # (label file, 1-based line) the annotation was read from


@dataclass
class FrameRecord:
    """An image before loading: its path, intrinsics ``K`` (3,3), ``size`` (width, height) px, objects."""

    image_path: str
    K: np.ndarray
    size: tuple[int, int]
    objects: list[ObjectRecord] = field(default_factory=list)
    scene_id: int = 0
    im_id: int = 0

    def load(self, masks: bool = True) -> Sample:
        """Read the image (and masks when ``masks``) into a :class:`Sample`; poses by PnP where needed."""
        image = read_rgb(self.image_path)
        if (image.shape[1], image.shape[0]) != tuple(self.size):
            raise ValueError(
                f"{self.image_path}: image is {image.shape[1]}x{image.shape[0]} but its labels were "
                f"read for {self.size[0]}x{self.size[1]}"
            )
        objects = []
        for rec in self.objects:
            R, t = rec.R, rec.t
            if R is None and rec.control_points is not None:
                pnp = solve_pnp(rec.control_points, rec.points, self.K)
                if pnp.ok:
                    R, t = pnp
            mask = read_mask(rec.mask_path, image.shape[:2]) if masks and rec.mask_path else None
            objects.append(ObjectAnnotation(rec.cls, rec.obj_id, rec.points.copy(), R, t, mask))
        return Sample(image, self.K.copy(), objects, self.image_path, self.scene_id, self.im_id)


def _imread(path: str | Path, flags: int, what: str) -> np.ndarray:
    """cv2.imread that names the file: FileNotFoundError if missing, ValueError if undecodable."""
    image = cv2.imread(str(path), flags)
    if image is None:
        if not Path(path).is_file():
            raise FileNotFoundError(f"{what} not found: {path}")
        raise ValueError(f"cannot decode {what} {path}")
    return image


def read_rgb(path: str | Path, max_side: int | None = None) -> np.ndarray:
    """uint8 (H,W,3) RGB image, the one image reader; FileNotFoundError / ValueError naming the file.

    ``max_side``: shrink (area interpolation) so that the longer side is at most this many px. 8-bit
    PNGs are read through PIL, not libpng through OpenCV: the same pixels (checked on every
    scikit-image photo) without libpng's "iCCP: ... invalid rendering intent" warning on stderr.
    """
    rgb = _read_png_with_pil(Path(path)) if Path(path).suffix.lower() == ".png" else None
    if rgb is None:
        rgb = cv2.cvtColor(_imread(path, cv2.IMREAD_COLOR, "image"), cv2.COLOR_BGR2RGB)
    scale = 1.0 if max_side is None else max_side / max(rgb.shape[:2])
    if scale < 1:
        rgb = cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return rgb


def _read_png_with_pil(path: Path) -> np.ndarray | None:
    try:
        with Image.open(path) as pil:
            if pil.mode in ("RGB", "RGBA", "L", "LA", "P"):
                return np.asarray(pil.convert("RGB"))
    except OSError:
        pass
    return None


def read_rgb_of_size(path: str | Path | None, size: tuple[int, int]) -> np.ndarray | None:
    """:func:`read_rgb` of ``path`` if it names a readable image of ``size`` (width, height), else None."""
    if not path or not Path(str(path)).is_file():
        return None
    try:
        rgb = read_rgb(path)
    except ValueError:
        return None
    return rgb if (rgb.shape[1], rgb.shape[0]) == tuple(size) else None


def read_mask(path: str | Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """bool (H,W) mask from a PNG (any channel count; foreground = value > 127)."""
    mask = _imread(path, cv2.IMREAD_GRAYSCALE, "mask")
    if shape is not None and mask.shape != tuple(shape):
        raise ValueError(f"mask {path} is {mask.shape[1]}x{mask.shape[0]}, image is {shape[1]}x{shape[0]}")
    return mask > 127


def write_mask_png(path: Path, mask: np.ndarray) -> None:
    """A 0/255 mask as a 1-bit PNG (reads back as 0/255 grey; written faster than 8-bit, docs/data.md)."""
    if not cv2.imwrite(str(path), mask.astype(np.uint8) * 255, [cv2.IMWRITE_PNG_BILEVEL, 1, cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise OSError(f"cannot write {path}")


def write_jpg(path: Path, rgb: np.ndarray, quality: int) -> None:
    """An RGB uint8 (H,W,3) image as a JPEG of ``quality`` (0–100)."""
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]):
        raise OSError(f"cannot write {path}")


def image_size(path: str | Path) -> tuple[int, int]:
    """``(width, height)`` of an image file, reading only its header."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            return int(im.size[0]), int(im.size[1])
    except FileNotFoundError:
        raise FileNotFoundError(f"image not found: {path}") from None
    except Exception as err:
        raise ValueError(f"cannot read image header of {path}: {err}") from err
