"""Dataset checker: find what is wrong with a LINEMOD- or BOP-layout dataset before training on it.

``python -m singleshot6d.data.check ROOT [--layout linemod|bop|auto] [--out DIR] [--samples N]
[--camera FX,FY,CX,CY | --camera camera.json]``

Reports, each with the file (and line where there is one):

* missing or unreadable images, masks, label files, meshes, list and JSON files;
* malformed label lines (21 numbers, an integer class, finite values, normalised coordinates);
* labels that do not fit the mesh: LINEMOD labels are solved by PnP with the mesh's control points
  and reprojected (the residual in px); when the stated order fits badly, the 95 other corner
  orderings a box admits (axis swaps and flips, centroid first or last) are tried and the one that
  fits is named, with the index list that repairs it;
* poses that do not fit the mask (IoU of the mesh silhouette under the pose with the mask);
* units that look wrong: mesh diameters outside 1 mm – 10 m (mm where m is expected and vice versa),
  translations beyond 20 m or inside the object;
* intrinsics that do not fit the images: principal point outside the image, object centre
  projected outside the image;
* test images that nearly duplicate a training image: the same object posed within a few degrees
  and a few % of its distance (a warning naming both; the summary counts them).

Errors make training fail or learn nothing; warnings are worth a look. Exit status 1 when there is
at least one error. Overlays of a sample of frames (label cuboid green, the mesh's control points
reprojected with the recovered/stored pose blue, mask outline white) are written to ``--out``.
"""
from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import cv2
import numpy as np

from singleshot6d.core.camera import camera_from_config
from singleshot6d.core.errors import run_tool
from singleshot6d.data import bop as bop_reader
from singleshot6d.data import linemod as linemod_reader
from singleshot6d.data.sample import read_mask, read_rgb

from singleshot6d.data.check.report import ERROR, LAYOUTS, WARNING, CheckLimits, CheckReport, Finding
from singleshot6d.data.check.checks import (CORNER_ORDERS, _Overlay, binary_iou, diameter_problem,
                                            fitting_corner_orders, intrinsics_problems, pnp_residual, repair_index,
                                            residual_summary,
                                            translation_problem)
from singleshot6d.data.check.linemod import _linemod_objects, check_linemod, linemod_camera
from singleshot6d.data.check.bop import _bop_splits, check_bop

__all__ = [
    "ERROR", "WARNING", "LAYOUTS", "Finding", "CheckReport", "CheckLimits", "CORNER_ORDERS", "pnp_residual",
    "fitting_corner_orders", "repair_index", "binary_iou", "intrinsics_problems", "diameter_problem",
    "translation_problem", "linemod_camera", "check_linemod", "check_bop", "write_overlays", "detect_layout",
    "parse_camera", "check_dataset", "main",
]


# --------------------------------------------------------------------------------------- overlays
def write_overlays(frames: list[_Overlay], out: Path, samples: int, min_width: int = 480) -> list[str]:
    """Draw ``samples`` frames (frames with problems first, then evenly spaced ones) into ``out``:
    label cuboid green, mesh control points reprojected with the pose blue, mask outline white.
    Images narrower than ``min_width`` px are enlarged by an integer factor so the lines are visible."""
    from singleshot6d.pose.viz import GT_COLOR, PRED_COLOR, draw_cuboid, save_png

    if samples <= 0 or not frames:
        return []
    bad = [f for f in frames if f.problems][: samples // 2]
    rest = [f for f in frames if not f.problems or f not in bad]
    picks = np.linspace(0, len(rest) - 1, num=min(samples - len(bad), len(rest))).round().astype(int) if rest else []
    chosen = bad + [rest[i] for i in dict.fromkeys(picks.tolist() if len(rest) else [])]
    written = []
    for frame in chosen:
        try:
            image = read_rgb(frame.image_path)
        except (OSError, ValueError):
            continue
        zoom = max(1, -(-min_width // image.shape[1]))
        shape = image.shape[:2]
        image = cv2.resize(image, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST)
        for mask_path in frame.mask_paths:
            if mask_path.is_file():
                try:
                    m = read_mask(mask_path).astype(np.uint8)
                except (OSError, ValueError):
                    continue
                if m.shape == shape:
                    m = cv2.resize(m, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST)
                    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                    cv2.drawContours(image, contours, -1, (255, 255, 255), 1)
        for label, reproj in zip(frame.labels, frame.reprojected):
            # pixel centres: a point at x px lies at (x + 0.5)·zoom − 0.5 in the enlarged image
            if label is not None:
                image = draw_cuboid(image, (label + 0.5) * zoom - 0.5, GT_COLOR, thickness=2)
            if reproj is not None:
                image = draw_cuboid(image, (reproj + 0.5) * zoom - 0.5, PRED_COLOR, thickness=1)
        if frame.problems:
            text = ", ".join(dict.fromkeys(frame.problems))
            cv2.putText(image, text, (4, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 60, 60), 1, cv2.LINE_AA)
        written.append(str(save_png(out / f"{frame.name}_{frame.image_path.stem}.png", image)))
    return written


# ------------------------------------------------------------------------------------------- main
def detect_layout(root: Path) -> str:
    """"bop", "linemod" or "" for a dataset folder."""
    if (root / "models").is_dir() or _bop_splits(root):
        return "bop"
    if _linemod_objects(root)[1]:
        return "linemod"
    return ""


def parse_camera(value: str) -> np.ndarray:
    """(3,3) K from ``"fx,fy,cx,cy"`` or a camera JSON file (:func:`singleshot6d.core.camera.camera_from_config`)."""
    return camera_from_config(value, what="--camera").K


def check_dataset(root: str | Path, layout: str = "auto", out: str | Path | None = None, samples: int = 16,
                  K: np.ndarray | None = None, limits: CheckLimits = CheckLimits()) -> CheckReport:
    """Check a dataset and return its :class:`CheckReport`; with ``out``, also write report.txt,
    report.json and ``samples`` overlay PNGs under ``out/overlays``.

    ``K`` (3,3) is the LINEMOD layout's camera (default LINEMOD_K; BOP stores its own).
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    root = Path(root)
    report = CheckReport(str(root))
    helps = {"linemod": linemod_reader.LAYOUT_HELP, "bop": bop_reader.LAYOUT_HELP}
    expected = "\n".join(helps.values()) if layout == "auto" else helps[layout]
    if not root.is_dir():
        report.add(ERROR, "root-missing", f"dataset folder not found; {expected}", root)
        return report
    report.layout = detect_layout(root) if layout == "auto" else layout
    if not report.layout:
        hint = next((f" (a synthetic dataset? check {root / sub})" for sub in ("linemod", "bop")
                     if (root / sub).is_dir()), "")
        report.add(ERROR, "layout", f"cannot tell the layout of this folder{hint}; {expected}", root)
        return report
    if report.layout == "linemod":
        checker = check_linemod(root, report, limits, K)
    else:
        checker = check_bop(root, report, limits)
    report.residual = residual_summary(checker.residuals)
    report.duplicates = checker.near_duplicates()
    if out is not None:
        out = Path(out)
        if (out / "report.json").is_file():  # a previous check: replace its overlays, say so
            stale = sorted((out / "overlays").glob("*.png"))
            for p in stale:
                p.unlink()
            report.replaced = f"replaced the previous report and its {len(stale)} overlay(s) in {out}"
        report.overlays = write_overlays(checker.frames, out / "overlays", samples)
        report.write(out)
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.data.check", description=__doc__.split("\n\n")[0])
    parser.add_argument("root", help="dataset folder: a LINEMOD folder, one LINEMOD object folder, or a BOP dataset")
    parser.add_argument("--layout", choices=LAYOUTS, default="auto")
    parser.add_argument("--out", default=None, help="folder for report.txt, report.json and overlays/ "
                        "(default: ./check_<root name>)")
    parser.add_argument("--samples", type=int, default=16, help="overlay PNGs to write (0: none)")
    parser.add_argument("--camera", default=None, help="LINEMOD layout intrinsics: 'fx,fy,cx,cy' or a camera.json "
                        "with fx, fy, cx, cy (default: a synthetic dataset's manifest.json, else the LINEMOD camera)")
    args = parser.parse_args(argv)
    K = parse_camera(args.camera) if args.camera else None  # a bad camera: run_tool's one line
    out = Path(args.out) if args.out else Path.cwd() / f"check_{Path(args.root).resolve().name}"
    report = check_dataset(args.root, args.layout, out, args.samples, K)
    print(report.format())
    print(f"  report: {out / 'report.txt'}")
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(run_tool(main))
