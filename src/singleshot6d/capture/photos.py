"""The input of the labeller: a folder of photos (.jpg/.png, in capture order by file name) or a
video (``cv2.VideoCapture``), every N-th of them, as RGB uint8 (H,W,3) images."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from singleshot6d.core.errors import InputError
from singleshot6d.data.sample import read_rgb

PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png")
#: Every N-th frame of a video by default.
VIDEO_EVERY = 10


@dataclass
class Photo:
    """One input photo or video frame: ``name`` (file name, or ``video.mp4 frame 120``), ``order`` its
    place in the capture (file order or frame number), ``rgb`` uint8 (H,W,3) or None with ``problem``."""

    name: str
    order: int
    rgb: np.ndarray | None
    problem: str = ""



def read_photos(source: Path, every: int | None) -> tuple[list[Photo], int]:
    """The photos of a folder (jpg/png, sorted by name) or the frames of a video, every ``every``-th
    (default 1 for photos, :data:`VIDEO_EVERY` for a video); returns them and the step used."""
    if source.is_dir():
        files = sorted(p for p in source.iterdir() if p.suffix.lower() in PHOTO_SUFFIXES and p.is_file())
        if not files:
            raise InputError(f"{source}: no photos in this folder (.jpg, .jpeg or .png)")
        step = every or 1
        photos = []
        for order, path in list(enumerate(files))[::step]:
            try:
                photos.append(Photo(path.name, order, read_rgb(path)))
            except (OSError, ValueError) as error:
                photos.append(Photo(path.name, order, None, f"cannot read the image ({error})"))
        return photos, step
    if not source.exists():
        raise InputError(f"{source}: no such folder of photos or video file")
    if source.suffix.lower() in PHOTO_SUFFIXES:
        raise InputError(f"{source}: one photo; give the folder that holds the photos")
    step = every or VIDEO_EVERY
    return read_video(source, step), step


def read_video(path: Path, every: int) -> list[Photo]:
    """Every ``every``-th frame of a video (cv2.VideoCapture); InputError naming the file when it
    cannot be read."""
    capture = cv2.VideoCapture(str(path))
    photos, index = [], 0
    try:
        while capture.isOpened():
            ok, frame = capture.read()
            if not ok:
                break
            if index % every == 0:
                photos.append(Photo(f"{path.name} frame {index}", index, cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)))
            index += 1
    finally:
        capture.release()
    if index == 0:
        raise InputError(f"{path}: cannot read this video (not a video, or a codec OpenCV cannot decode): convert "
                         "it (H.264 .mp4, MJPG .avi) or save its frames as photos in a folder")
    return photos
