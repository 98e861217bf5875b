"""Outputs of ``predict.py``: per-frame JSON, overlays (PNG or an mp4), the BOP CSV, the summary;
and the optional window (``show=true``).

Units: pixels for image points, metres for translations (the BOP CSV writes mm).
"""
from __future__ import annotations

import json
import os
import re
import sys
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from singleshot6d.pose import viz
from singleshot6d.core.camera import Camera
from singleshot6d.model.checkpoint import ModelSpec
from singleshot6d.pose.decode import Detection
from singleshot6d.core.bop_csv import BopResult, write_bop_csv
from singleshot6d.predict.sources import Frame


def detection_record(det: Detection, spec: ModelSpec) -> dict:
    """JSON-ready description of one detection: class, name, BOP obj_id, score, σ(conf), the 9 points
    (px), R (3×3, row lists), t (metres), ``pnp_ok`` and, when PnP failed, its reason."""
    obj = spec.object(det.cls)
    record = {
        "cls": int(det.cls), "name": obj.name, "obj_id": obj.obj_id, "score": float(det.score),
        "confidence": float(det.confidence), "points": np.asarray(det.points, dtype=np.float64).tolist(),
        "R": np.asarray(det.R, dtype=np.float64).tolist(), "t": np.asarray(det.t, dtype=np.float64).tolist(),
        "pnp_ok": bool(det.pnp_ok),
    }
    if not det.pnp_ok:
        record["pnp_reason"] = det.pnp_reason
    return record


def draw_detections(image: np.ndarray, detections: Sequence[Detection], spec: ModelSpec) -> np.ndarray:
    """A copy of ``image`` (RGB uint8) with each detection's cuboid (blue, :data:`viz.PRED_COLOR`, over a
    dark outline) and a ``name score`` label on a dark box at its top-left corner (``PnP failed``
    appended when it did)."""
    out = np.ascontiguousarray(image)
    for det in detections:
        out = viz.draw_cuboid(out, det.points, viz.PRED_COLOR)
        points = np.asarray(det.points, dtype=np.float64)
        if not np.isfinite(points).all():
            continue
        x, y = np.clip(points.min(axis=0), 0, [out.shape[1] - 1, out.shape[0] - 1]).astype(int)
        label = f"{spec.object(det.cls).name} {det.score:.2f}" + ("" if det.pnp_ok else " PnP failed")
        viz.draw_label(out, label, (int(x), max(int(y) - 18, 0)), scale=0.45)  # white on a dark box
    return out


class ResultWriter:
    """Writes the outputs of one prediction run into ``out_dir`` (never over earlier files):

    * ``overlays/<name>.png`` per image, or ``<video>_overlay.mp4`` (mp4v) for a video/webcam source;
    * ``predictions/<name>.json`` per image/frame (image path, size, K, timing, detections);
    * at :meth:`close`: ``results.csv`` (BOP format, :func:`singleshot6d.core.bop_csv.write_bop_csv`;
      ``scene_id`` 0, ``im_id`` = the frame index, PnP failures left out) and ``summary.json``.

    Raises FileExistsError if any of these already exists in ``out_dir``.
    """

    def __init__(self, out_dir: str | Path, spec: ModelSpec, camera: Camera, video_fps: float | None = None,
                 video_stem: str | None = None, overlays: bool = True):
        self.out_dir = Path(out_dir)
        self.spec = spec
        self.camera = camera
        self.overlays = overlays
        self.is_video = video_stem is not None
        self.video_fps = video_fps or 30.0
        self.video_path = self.out_dir / f"{video_stem}_overlay.mp4" if self.is_video else None
        self.csv_path = self.out_dir / "results.csv"
        self.summary_path = self.out_dir / "summary.json"
        self.json_dir = self.out_dir / "predictions"
        self.overlay_dir = self.out_dir / "overlays"
        taken = [p for p in (self.csv_path, self.summary_path, self.json_dir, self.overlay_dir, self.video_path)
                 if p is not None and p.exists()]
        if taken:
            raise FileExistsError(f"{self.out_dir} already holds prediction outputs ({', '.join(map(str, taken))}); "
                                  f"every run writes into a new Hydra run directory — do not reuse one")
        self.json_dir.mkdir(parents=True)
        if overlays and not self.is_video:
            self.overlay_dir.mkdir()
        self._video: cv2.VideoWriter | None = None
        self._video_size: tuple[int, int] | None = None
        self.bop: list = []
        self.num_frames = 0
        self.num_detections = 0
        self.num_pnp_failed = 0
        self.seconds = 0.0

    def write(self, frame: Frame, detections: Sequence[Detection], seconds: float) -> tuple[dict, np.ndarray | None]:
        """Record one frame's detections (``seconds`` = its share of network + decode + PnP time).
        Returns the JSON record and the overlay image (None without overlays)."""
        record = {
            "image": frame.path, "name": frame.name, "im_id": frame.index, "width": frame.size[0],
            "height": frame.size[1], "K": self.camera.K.tolist(), "time_s": float(seconds),
            "detections": [detection_record(d, self.spec) for d in detections],
        }
        write_new(self.json_dir / f"{frame.name}.json", json.dumps(record))
        for d in detections:
            if d.pnp_ok:
                self.bop.append(BopResult(0, frame.index, self.spec.object(d.cls).obj_id, float(d.score),
                                          d.R, d.t, float(seconds)))
            else:
                self.num_pnp_failed += 1
        self.num_frames += 1
        self.num_detections += len(detections)
        self.seconds += seconds
        overlay = draw_detections(frame.image, detections, self.spec) if self.overlays else None
        if overlay is not None:
            if self.is_video:
                self._write_video_frame(overlay, frame)
            else:
                target = self.overlay_dir / f"{frame.name}.png"
                if target.exists():
                    raise FileExistsError(f"{target} exists (two inputs named {frame.name}?)")
                viz.save_png(target, overlay)
        return record, overlay

    def _write_video_frame(self, overlay: np.ndarray, frame: Frame) -> None:
        size = frame.size
        if self._video is None:
            self._video = cv2.VideoWriter(str(self.video_path), cv2.VideoWriter_fourcc(*"mp4v"),
                                          float(self.video_fps), size)
            if not self._video.isOpened():
                raise OSError(f"cannot write video {self.video_path} (OpenCV has no mp4v encoder?)")
            self._video_size = size
        elif size != self._video_size:
            raise ValueError(f"{frame.path}: frame size {size} differs from the first frame's {self._video_size}")
        self._video.write(cv2.cvtColor(overlay, cv2.COLOR_RGB2BGR))

    def close_video(self) -> None:
        """Finish the overlay video (if any)."""
        if self._video is not None:
            self._video.release()
            self._video = None

    def close(self, skipped: Sequence[str] = ()) -> dict:
        """Finish the video, write ``results.csv`` and ``summary.json``; returns the summary."""
        self.close_video()
        write_bop_csv(self.csv_path, self.bop)
        summary = {
            "frames": self.num_frames, "detections": self.num_detections, "pnp_failed": self.num_pnp_failed,
            "skipped_unreadable": list(skipped), "camera": self.camera.source,
            "seconds_per_frame": self.seconds / max(self.num_frames, 1),
            "outputs": {"predictions": str(self.json_dir), "bop_csv": str(self.csv_path),
                        "overlays": str(self.video_path if self.is_video else self.overlay_dir) if self.overlays else None},
        }
        write_new(self.summary_path, json.dumps(summary, indent=1))
        return summary


def write_new(path: Path, text: str) -> None:
    """Write ``text`` to a file that must not exist yet (FileExistsError otherwise)."""
    with open(path, "x") as fh:
        fh.write(text)


def gui_unavailable_reason() -> str | None:
    """Why ``cv2.imshow`` cannot work here (None when it can): an OpenCV build without GUI
    (opencv-python-headless), or no display on Linux."""
    info = cv2.getBuildInformation()
    match = re.search(r"^\s*GUI:\s*(\S+)", info, flags=re.MULTILINE)
    if match and match.group(1).upper() == "NONE":
        return ("this OpenCV build has no GUI (opencv-python-headless); install opencv-python instead "
                "to use show=true — overlays are still written to the run directory")
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "no display (DISPLAY/WAYLAND_DISPLAY unset); overlays are still written to the run directory"
    return None


class Display:
    """A cv2 window for ``show=true``; :meth:`show` returns False once the user pressed q or Esc."""

    def __init__(self, title: str = "singleshot6d"):
        self.title = title
        try:
            cv2.namedWindow(title, cv2.WINDOW_NORMAL)
        except cv2.error as err:
            raise RuntimeError(f"cannot open a window: {err}") from err

    def show(self, image: np.ndarray) -> bool:
        cv2.imshow(self.title, cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        return (cv2.waitKey(1) & 0xFF) not in (ord("q"), 27)

    def close(self) -> None:
        cv2.destroyWindow(self.title)
