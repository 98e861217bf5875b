"""Random backgrounds: a user folder of images (PASCAL VOC JPEGImages in the paper), else the photos
scikit-image ships, mixed with procedural textures. Nothing is downloaded.

``BackgroundSource.sample(rng, (width, height))`` returns a uint8 (H,W,3) RGB image: a random crop
of a random source image, resized, randomly mirrored.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from singleshot6d.data.sample import read_rgb

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


@lru_cache(maxsize=4)
def _package_photo_arrays(max_side: int) -> tuple[np.ndarray, ...]:
    """The package photos decoded once per process (read-only arrays)."""
    arrays = tuple(read_rgb(p, max_side) for p in package_photos())
    for a in arrays:
        a.setflags(write=False)
    return arrays


@lru_cache(maxsize=4)
def _texture_pool(seed: int, count: int, max_side: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    pool = tuple(procedural_texture(rng, (max_side, max_side * 3 // 4)) for _ in range(count))
    for a in pool:
        a.setflags(write=False)
    return pool


def package_photos(min_side: int = 256) -> list[Path]:
    """Image files shipped inside ``skimage.data`` (read from its folder; never fetched)."""
    try:
        import skimage.data
    except ImportError:
        return []
    folder = Path(skimage.data.__file__).parent
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".png", ".jpg"))
    keep = []
    for p in files:
        try:
            with Image.open(p) as im:  # the header only
                if min(im.size) >= min_side:
                    keep.append(p)
        except OSError:
            continue
    return keep


def procedural_texture(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    """A random uint8 (H,W,3) texture: smooth colour noise, stripes, or shapes on noise."""
    width, height = size
    kind = rng.integers(3)
    cells = int(rng.integers(2, 24))
    low = rng.random((cells * height // max(width, 1) + 2, cells + 2, 3)).astype(np.float32)
    base = cv2.resize(low, (width, height), interpolation=cv2.INTER_CUBIC)
    colours = rng.random((2, 3)).astype(np.float32)
    if kind == 1:  # stripes at a random angle and period
        yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
        angle = rng.uniform(0, np.pi)
        period = rng.uniform(8, 80)
        phase = np.sin((xx * np.cos(angle) + yy * np.sin(angle)) * 2 * np.pi / period)[..., None]
        base = 0.6 * np.where(phase > 0, colours[0], colours[1]) + 0.4 * base
    image = np.clip(base * 255, 0, 255).astype(np.uint8)
    if kind == 2:  # shapes
        for _ in range(int(rng.integers(5, 30))):
            colour = tuple(int(c) for c in rng.integers(0, 256, 3))
            x, y = int(rng.integers(0, width)), int(rng.integers(0, height))
            r = int(rng.integers(5, max(6, min(width, height) // 4)))
            if rng.random() < 0.5:
                cv2.circle(image, (x, y), r, colour, -1)
            else:
                cv2.rectangle(image, (x - r, y - r // 2), (x + r, y + r // 2), colour, -1)
    return np.ascontiguousarray(image)


class BackgroundSource:
    """Random backgrounds from ``folder`` (all images below it), else scikit-image's photos plus
    procedural textures (``procedural_fraction`` of the draws). Photos are kept in memory at most
    ``max_side`` px; a folder's images are decoded on demand; ``procedural_pool`` textures are made
    once (seeded by ``seed``) and then cropped like photos, which keeps every draw cheap."""

    def __init__(
        self,
        folder: str | Path | None = None,
        procedural_fraction: float = 0.3,
        max_side: int = 640,
        procedural_pool: int = 24,
        seed: int = 0,
    ):
        self.max_side = max_side
        self.folder = Path(folder) if folder else None
        if self.folder is not None:
            if not self.folder.is_dir():
                raise FileNotFoundError(f"background folder not found: {self.folder}")
            self.files = sorted(p for p in self.folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
            if not self.files:
                raise ValueError(f"background folder {self.folder} holds no images ({', '.join(IMAGE_SUFFIXES)})")
            self.photos: list[np.ndarray] = []
            self.procedural_fraction = 0.0
        else:
            self.files = []
            self.photos = list(_package_photo_arrays(max_side))
            self.procedural_fraction = procedural_fraction if self.photos else 1.0
        count = procedural_pool if self.procedural_fraction > 0 else 0
        self.textures = list(_texture_pool(seed, count, max_side))

    def __repr__(self) -> str:
        src = str(self.folder) if self.folder else f"{len(self.photos)} package photos"
        return f"BackgroundSource({src}, procedural_fraction={self.procedural_fraction})"

    def sample(self, rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
        """uint8 (H,W,3) RGB background of ``size`` (width, height)."""
        width, height = size
        if rng.random() < self.procedural_fraction:
            source = self.textures[int(rng.integers(len(self.textures)))]
        elif self.files:
            source = read_rgb(self.files[int(rng.integers(len(self.files)))], self.max_side)
        else:
            source = self.photos[int(rng.integers(len(self.photos)))]
        return random_crop(rng, source, size)


def random_crop(rng: np.random.Generator, image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """A random crop of ``image`` with the aspect of ``size`` (width, height), 50–100 % of the largest
    such crop, resized to ``size`` and mirrored with probability 1/2."""
    width, height = size
    h, w = image.shape[:2]
    full = min(w / width, h / height)
    scale = full * rng.uniform(0.5, 1.0)
    cw, ch = max(1, int(width * scale)), max(1, int(height * scale))
    x0 = int(rng.integers(0, w - cw + 1))
    y0 = int(rng.integers(0, h - ch + 1))
    crop = cv2.resize(image[y0 : y0 + ch, x0 : x0 + cw], (width, height), interpolation=cv2.INTER_LINEAR)
    return cv2.flip(crop, 1) if rng.random() < 0.5 else crop
