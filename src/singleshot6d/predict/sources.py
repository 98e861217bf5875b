"""Input sources of ``predict.py``: a folder or file of images, a video, a webcam.

Images are numpy ``uint8`` ``(H, W, 3)`` **RGB**.
"""
from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import cv2
import numpy as np

from singleshot6d.core.errors import InputError
from singleshot6d.data.sample import read_rgb

log = logging.getLogger(__name__)

#: File endings read as still images (lower case).
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm", ".pnm")
#: File endings read as videos (lower case).
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv", ".flv")
WEBCAM_PREFIX = "webcam:"


class UnreadableImageError(InputError):
    """An input image that OpenCV cannot decode; the message names the file."""


@dataclass
class Frame:
    """One input image: ``image`` uint8 (H,W,3) RGB, ``name`` a file-system-safe stem unique within the
    run, ``index`` its position in the source (0-based), ``path`` the file (or ``video#frame``)."""

    image: np.ndarray
    name: str
    index: int
    path: str

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return int(self.image.shape[1]), int(self.image.shape[0])


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file as uint8 (H,W,3) RGB; grey and alpha images are converted.

    Raises:
        UnreadableImageError: when the file is missing or OpenCV cannot decode it.
    """
    try:
        return read_rgb(path)
    except (OSError, ValueError) as err:
        raise UnreadableImageError(f"cannot read image {path}: {err}") from err


def _natural_key(name: str) -> list:
    """Sort key that orders ``img2`` before ``img10``."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def _unique_names(paths: Sequence[Path]) -> list[str]:
    """Output names for ``paths``: the stem, or ``stem_ext`` where two files share a stem."""
    stems = [p.stem for p in paths]
    counts = {s: stems.count(s) for s in stems}
    return [p.stem if counts[p.stem] == 1 else f"{p.stem}_{p.suffix.lstrip('.')}" for p in paths]


class ImageSource:
    """A list of image files (a sorted directory, or one file), read lazily in order.

    With ``skip_unreadable`` an undecodable file is logged as a warning and recorded in
    :attr:`skipped` instead of raising :class:`UnreadableImageError`.
    """

    is_video = False
    fps: float | None = None

    def __init__(self, paths: Sequence[Path], skip_unreadable: bool = False, description: str = ""):
        self.paths = list(paths)
        self.names = _unique_names(self.paths)
        self.skip_unreadable = skip_unreadable
        self.skipped: list[str] = []
        self.description = description or (str(self.paths[0]) if len(self.paths) == 1 else "images")

    def __len__(self) -> int:
        return len(self.paths)

    def __iter__(self) -> Iterator[Frame]:
        for index, (path, name) in enumerate(zip(self.paths, self.names)):
            try:
                image = read_image(path)
            except UnreadableImageError as err:
                if not self.skip_unreadable:
                    raise
                log.warning("skipping unreadable image (skip_unreadable=true): %s", err)
                self.skipped.append(str(path))
                continue
            yield Frame(image=image, name=name, index=index, path=str(path))

    def close(self) -> None:
        pass


class VideoSource:
    """Frames of a video file or a webcam (``device`` int) through ``cv2.VideoCapture``.

    ``max_frames`` stops early (always set it for a webcam unless you stop with Ctrl-C or 'q').
    """

    is_video = True

    def __init__(self, target: str | int, max_frames: int | None = None):
        self.target = target
        self.is_webcam = isinstance(target, int)
        self.description = f"webcam:{target}" if self.is_webcam else str(target)
        self.capture = cv2.VideoCapture(target)
        if not self.capture.isOpened():
            self.capture.release()
            hint = " (is a camera connected and accessible?)" if self.is_webcam else " (unsupported codec or not a video)"
            raise ValueError(f"cannot open video {self.description}{hint}")
        fps = float(self.capture.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = fps if math.isfinite(fps) and fps > 0 else None
        count = int(self.capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        total = count if count > 0 and not self.is_webcam else None
        if max_frames is not None:
            total = min(total, max_frames) if total is not None else max_frames
        self.max_frames = max_frames
        self.total = total
        self.stem = "webcam" if self.is_webcam else Path(str(target)).stem
        self.skipped: list[str] = []  # a stream has no unreadable files: a frame that fails ends it

    def __len__(self) -> int:
        if self.total is None:
            raise TypeError("a webcam stream has no length")
        return self.total

    def __iter__(self) -> Iterator[Frame]:
        index = 0
        while self.max_frames is None or index < self.max_frames:
            ok, bgr = self.capture.read()
            if not ok or bgr is None:
                break
            image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            yield Frame(image=image, name=f"{self.stem}_{index:06d}", index=index,
                        path=f"{self.description}#{index}")
            index += 1
        if index == 0:
            raise ValueError(f"no frame could be decoded from {self.description}")

    def close(self) -> None:
        self.capture.release()


def open_source(spec: str | Path, skip_unreadable: bool = False, max_frames: int | None = None):
    """``input=`` value → an iterable of :class:`Frame`.

    * ``webcam:N`` → :class:`VideoSource` on camera N;
    * a directory → :class:`ImageSource` over its image files (``IMAGE_EXTENSIONS``, not recursive,
      natural sort order); other files in it are listed in a log message, never silently dropped;
    * a file with a video ending (``VIDEO_EXTENSIONS``) → :class:`VideoSource`;
    * any other file → a one-image :class:`ImageSource`.

    Raises:
        FileNotFoundError: the path does not exist; ValueError: an empty directory, a bad webcam index.
    """
    if max_frames is not None and max_frames < 1:
        raise ValueError(f"max_frames must be >= 1 (or null for all), got {max_frames}")
    text = str(spec)
    if text.startswith(WEBCAM_PREFIX):
        index = text[len(WEBCAM_PREFIX):]
        if not index.isdigit():
            raise ValueError(f"input={text!r}: expected webcam:N with N a camera index such as webcam:0")
        return VideoSource(int(index), max_frames=max_frames)
    path = Path(text).expanduser()
    if path.is_dir():
        files = sorted((p for p in path.iterdir() if p.is_file()), key=lambda p: _natural_key(p.name))
        images = [p for p in files if p.suffix.lower() in IMAGE_EXTENSIONS]
        others = [p.name for p in files if p.suffix.lower() not in IMAGE_EXTENSIONS]
        if others:
            log.info("input %s: ignoring %d non-image file(s): %s", path, len(others),
                     ", ".join(others[:10]) + (" …" if len(others) > 10 else ""))
        if not images:
            raise ValueError(f"input directory {path} holds no images (endings {', '.join(IMAGE_EXTENSIONS)})")
        if max_frames is not None:
            images = images[:max_frames]
        return ImageSource(images, skip_unreadable=skip_unreadable, description=str(path))
    if path.is_file():
        if path.suffix.lower() in VIDEO_EXTENSIONS:
            return VideoSource(str(path), max_frames=max_frames)
        return ImageSource([path], skip_unreadable=skip_unreadable)
    raise FileNotFoundError(f"input not found: {path} (give a directory, an image, a video or webcam:N)")
