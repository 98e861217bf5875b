"""6D labels from photos (or a video) of the object standing on its printed board: the board's ChArUco
corners give the camera (calibrated from the same photos unless one is given) and each photo's board
pose; the board pose composed with the object's placement on the board (board.json) is the object's
pose. The result is one object folder of the LINEMOD layout, checked, ready to train on.

``singleshot6d label PHOTOS_OR_VIDEO --board board/board.json --mesh widget.ply [--mesh-scale 0.001]
--out data/widget [--camera camera.json] [--every N] [--test-fraction 0.2] [--board-scale 1.0]
[--overwrite]`` (= ``python -m singleshot6d.capture.label``).

``--out`` names the object's folder: its last part is the object's name and its parent the LINEMOD
root (``--out data/widget``: ``data.root=data object.name=widget``). The folder gets the LINEMOD files
(:mod:`singleshot6d.capture.dataset`), ``camera.json``, ``label_report.json`` (the camera, every photo
labelled or rejected with its reason, the split) and ``contact_sheet*.png`` (every label drawn on its
photo). It is written in a temporary folder beside it and renamed when complete. docs/capture.md
describes the workflow.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from singleshot6d.capture.board import BoardSpec
from singleshot6d.capture.calibrate import DISTORTION_MODELS, calibrated_camera, given_camera
from singleshot6d.capture.dataset import CAMERA_FILE, LabelledPhoto, frame_stem, write_linemod
from singleshot6d.capture.detect import (BoardDetector, Corners, DetectLimits, board_pose, board_centre,
                                         corner_problem, other_dictionary, pose_problem, view_angle_deg)
from singleshot6d.capture.photos import VIDEO_EVERY, Photo, read_photos
from singleshot6d.capture.render import object_pose
from singleshot6d.capture.sheet import Tile, write_sheets
from singleshot6d.core.errors import InputError, run_tool
from singleshot6d.data.check import check_dataset
from singleshot6d.data.check.checks import diameter_problem
from singleshot6d.data.check.report import CheckLimits
from singleshot6d.geometry import Mesh, control_points, diameter, load_mesh, project

REPORT_FILE = "label_report.json"
REPORT_FORMAT = "singleshot6d-label-report/1"
#: The fewest labelled photos a dataset is written with (one to train on, one to test on).
MIN_LABELLED = 2


@dataclass
class PhotoResult:
    """What became of one photo (an entry of label_report.json)."""

    name: str
    order: int
    status: str = "rejected"  # labelled | rejected
    reason: str = ""
    frame: str | None = None  # the LINEMOD file stem of a labelled photo
    split: str | None = None
    corners: int = 0
    markers: int = 0
    sharpness: float | None = None
    view_angle_deg: float | None = None
    rms_px: float | None = None
    pose: dict = field(default_factory=dict)  # board and object camera poses (R row-major, t m)


# ------------------------------------------------------------------------------------------ inputs
def read_mesh(path: Path, scale: float) -> Mesh:
    """The mesh in metres; InputError naming the file for a wrong unit (the dataset checker's rule) or
    a mesh without faces."""
    if not path.is_file():
        raise InputError(f"{path}: no such mesh file")
    try:
        with warnings.catch_warnings():  # the unit is checked below, with the checker's rule
            warnings.simplefilter("ignore")
            mesh = load_mesh(path, scale)
    except ValueError as error:
        raise InputError(str(error)) from None
    problem = diameter_problem(diameter(mesh.vertices), CheckLimits(), "metres")
    if problem:
        raise InputError(f"{path}: {problem}; give --mesh-scale, the factor to metres (0.001 for millimetres)")
    if len(mesh.faces) == 0:
        raise InputError(f"{path}: the mesh has no faces (a point cloud); labels need a triangle mesh")
    return mesh


def check_output(out: Path, overwrite: bool) -> None:
    """Refuse an ``--out`` that would lose files: one that is not empty without ``--overwrite``, and
    one that holds other files than a dataset even with it."""
    if out.is_file():
        raise InputError(f"--out {out}: a file, not a folder")
    if not out.is_dir() or not any(out.iterdir()):
        return
    dataset = any((out / sub).exists() for sub in ("JPEGImages", "labels", REPORT_FILE))
    if not overwrite:
        what = "a dataset" if dataset else "files"
        raise InputError(f"--out {out}: the folder already holds {what}; pass --overwrite to replace it, "
                         "or choose another folder")
    if not dataset:
        raise InputError(f"--out {out}: the folder holds files but no dataset (no JPEGImages/ or {REPORT_FILE}); "
                         "--overwrite replaces datasets only: choose another folder")


# -------------------------------------------------------------------------------------- labelling
def board_missing_error(source: Path, photos: list[Photo], spec: BoardSpec, board_file: Path) -> InputError:
    """The error for photos none of which shows the board, with the dictionary found instead if any."""
    readable = [p for p in photos if p.rgb is not None]
    for photo in readable[:3]:
        found = other_dictionary(photo.rgb, spec.dictionary)
        if found:
            return InputError(f"{source}: no board of {board_file}'s dictionary {spec.dictionary} in any photo, but "
                              f"markers of {found} (in {photo.name}): the photos show another board; give the "
                              "board.json it was printed from")
    return InputError(f"{source}: the board of {board_file} ({spec.dictionary}, {spec.squares[0]}×{spec.squares[1]} "
                      f"squares) is in none of the {len(photos)} photos; the whole page must be in view, sharp")


def block_split(count: int, test_fraction: float, blocks: int = 5) -> tuple[list[int], list[int]]:
    """(train, test) indices of ``count`` photos in capture order: the capture cut into ``blocks`` runs
    and the last photos of each run tested (``test_fraction`` of all, at least one), so that
    neighbouring photos and frames mostly fall on one side."""
    n_test = int(min(count - 1, max(1, round(test_fraction * count))))
    k = min(blocks, n_test)
    block = np.arange(count) * k // count
    test = []
    for b in range(k):
        members = np.flatnonzero(block == b)
        share = n_test // k + (1 if b < n_test % k else 0)
        test += members[len(members) - share:].tolist()
    return [i for i in range(count) if i not in set(test)], sorted(test)


def label(args: argparse.Namespace) -> int:
    """Run the labeller on parsed arguments (:func:`main`); returns the exit status."""
    source, out, board_file = Path(args.source), Path(args.out), Path(args.board)
    if args.every is not None and args.every < 1:
        raise InputError(f"--every {args.every}: must be 1 or more")
    if not 0 < args.test_fraction < 1:
        raise InputError(f"--test-fraction {args.test_fraction}: must lie between 0 and 1")
    if not args.board_scale > 0:
        raise InputError(f"--board-scale {args.board_scale}: must be a positive factor (0.95: printed at 95 %)")
    name = out.resolve().name
    check_output(out, args.overwrite)
    spec = BoardSpec.load(board_file)
    if spec.placement is None:
        raise InputError(f"{board_file}: has no placement of the object (write the board with: singleshot6d board "
                         "--mesh MESH --out DIR)")
    if args.board_scale != 1.0:
        spec = spec.scaled(args.board_scale)
    mesh = read_mesh(Path(args.mesh), args.mesh_scale)
    photos, step = read_photos(source, args.every)
    limits = DetectLimits(min_corners=args.min_corners, max_rms_px=args.max_rms)

    detector = BoardDetector(spec)
    results = [PhotoResult(p.name, p.order) for p in photos]
    found: dict[int, Corners] = {}
    size = None
    for k, photo in enumerate(photos):
        if photo.rgb is None:
            results[k].reason = photo.problem
            continue
        shape = (photo.rgb.shape[1], photo.rgb.shape[0])
        size = size or shape
        if shape != size:
            results[k].reason = f"the photo is {shape[0]}×{shape[1]} px, the first one {size[0]}×{size[1]} px"
            continue
        corners = detector.detect(photo.rgb)
        results[k].corners, results[k].markers = len(corners.ids), corners.markers
        results[k].sharpness = None if corners.sharpness is None else round(corners.sharpness, 4)
        results[k].reason = corner_problem(corners, limits)
        if len(corners.ids):
            found[k] = corners
    if not found:
        raise board_missing_error(source, photos, spec, board_file)
    usable = [k for k in found if not results[k].reason]
    views = [(detector.object_points(found[k]), found[k].points) for k in usable]
    if args.camera:
        camera = given_camera(args.camera, size, views)
    else:
        camera, calibration = calibrated_camera(source, size, views, [photos[k].name for k in usable],
                                                args.distortion, limits.max_rms_px)
        for i in calibration.dropped:
            results[usable[i]].reason = "its corners do not fit the calibration of the other photos (a bent page?)"
    K, dist = camera.K, camera.dist

    labelled: list[int] = []
    poses = {}
    cp = control_points(mesh.vertices)
    for k in usable:
        if results[k].reason:
            continue
        R_cb, t_cb, rms = board_pose(detector.object_points(found[k]), found[k].points, K, dist)
        results[k].rms_px = round(rms, 4)
        results[k].view_angle_deg = round(view_angle_deg(R_cb, t_cb, board_centre(spec)), 2)
        results[k].reason = pose_problem(R_cb, t_cb, rms, spec, limits)
        if results[k].reason:
            continue
        R, t = object_pose(spec.placement, R_cb, t_cb)
        centre = project(cp[:1], K, R, t)[0]
        if t[2] <= 0 or not (0 <= centre[0] < size[0] and 0 <= centre[1] < size[1]):
            results[k].reason = "the object's centre is outside the photo"
            continue
        poses[k] = (R_cb, t_cb, R, t)
        labelled.append(k)
    _print_rejections(photos, results)
    if len(labelled) < MIN_LABELLED:
        raise InputError(f"{source}: only {len(labelled)} of {len(photos)} photos could be labelled (at least "
                         f"{MIN_LABELLED} needed); the reasons are listed above")

    train, test = block_split(len(labelled), args.test_fraction)
    split = {i: "train" for i in train} | {i: "test" for i in test}
    undistort = bool(np.any(dist != 0))
    written = []
    for i, k in enumerate(labelled):
        R_cb, t_cb, R, t = poses[k]
        rgb = cv2.undistort(photos[k].rgb, K, dist) if undistort else photos[k].rgb
        written.append(LabelledPhoto(rgb, R, t))
        results[k].status, results[k].reason = "labelled", ""
        results[k].frame, results[k].split = frame_stem(i), split[i]
        results[k].pose = {"board_R": R_cb.ravel().tolist(), "board_t": t_cb.tolist(),
                           "object_R": R.ravel().tolist(), "object_t": t.tolist()}

    report = {
        "format": REPORT_FORMAT, "source": str(source), "every": step, "board": str(board_file),
        "board_scale": args.board_scale, "mesh": str(args.mesh), "mesh_scale": args.mesh_scale,
        "object": name, "image_size": list(size), "camera": camera.report,
        "undistorted": undistort,
        "placement": {**spec.placement.to_dict(), "source": f"{board_file} (as printed, not refined)"},
        "split": {"method": "runs of the capture order", "test_fraction": args.test_fraction,
                  "train": len(train), "test": len(test)},
        "labelled": len(labelled), "rejected": len(photos) - len(labelled),
        "photos": [vars(r) for r in results],
    }
    list_prefix = f"{out.resolve().parent.name}/{name}"
    _write_atomically(out, lambda folder: _write(folder, name, list_prefix, written, mesh, K, dist, train, test,
                                                 report, [photos[k].name for k in labelled]))

    print(f"camera: {_camera_line(camera.report)}")
    for note in camera.notes:
        print(note)
    print(f"labelled {len(labelled)} of {len(photos)} photos: {len(train)} train, {len(test)} test -> {out}")
    check = check_dataset(out, "linemod", K=K)
    print(check.format())
    report["check"] = {"ok": check.ok, "errors": [str(f) for f in check.errors],
                       "warnings": [str(f) for f in check.warnings]}
    (out / REPORT_FILE).write_text(json.dumps(report, indent=1) + "\n")
    if not check.ok:
        print(f"error: the dataset check found {len(check.errors)} error(s) in {out} (above)", file=sys.stderr)
        return 1
    sheets = sorted(out.glob("contact_sheet*.png"))
    print(f"report: {out / REPORT_FILE}; contact sheet: {', '.join(str(s) for s in sheets)}")
    print("next: python train.py experiment=custom_cpu "
          f"object.name={name} object.obj_id=1 data.root={out.parent} data.camera={out / CAMERA_FILE}")
    return 0


def _write(folder: Path, name: str, list_prefix: str, photos: list[LabelledPhoto], mesh: Mesh, K: np.ndarray,
           dist: np.ndarray, train: list[int], test: list[int], report: dict, names: list[str]) -> None:
    """The dataset (:func:`~singleshot6d.capture.dataset.write_linemod`), the contact sheets and the
    report into ``folder``."""
    masks = write_linemod(folder, name, list_prefix, photos, mesh, K, train, test, dist)
    cp = control_points(mesh.vertices)
    tiles = [Tile(p.rgb, m, project(cp, K, p.R, p.t), f"{frame_stem(i)} {n}")
             for i, (p, m, n) in enumerate(zip(photos, masks, names))]
    write_sheets(tiles, folder)
    (folder / REPORT_FILE).write_text(json.dumps(report, indent=1) + "\n")


def _write_atomically(out: Path, write) -> None:
    """``write(folder)`` into a temporary folder beside ``out``, renamed to ``out`` when complete (an
    earlier ``out`` is replaced only then); on any error nothing is left behind."""
    out.parent.mkdir(parents=True, exist_ok=True)
    temp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        write(temp)
        if out.exists():
            shutil.rmtree(out)
        temp.rename(out)
    except BaseException:
        shutil.rmtree(temp, ignore_errors=True)
        raise


def _camera_line(report: dict) -> str:
    K = np.asarray(report["K"])
    text = f"fx {K[0, 0]:.1f} fy {K[1, 1]:.1f} cx {K[0, 2]:.1f} cy {K[1, 2]:.1f} px ({report['source']}"
    if "rms_px" in report:
        text += f", RMS reprojection {report['rms_px']:.3f} px"
    if report.get("left_out"):
        text += f", {len(report['left_out'])} photo(s) left out"
    return text + ")"


def _print_rejections(photos: list[Photo], results: list[PhotoResult]) -> None:
    rejected = [r for r in results if r.reason]
    if rejected:
        print(f"rejected {len(rejected)} of {len(photos)} photos:")
        for r in rejected:
            print(f"  {r.name}: {r.reason}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="singleshot6d label", description=__doc__.split("\n\n")[0])
    parser.add_argument("source", help="a folder of photos (.jpg/.png, in capture order by name) or a video file")
    parser.add_argument("--board", required=True, help="the board.json written with the printed board")
    parser.add_argument("--mesh", required=True, help="the object's mesh (PLY/OBJ/STL)")
    parser.add_argument("--mesh-scale", type=float, default=1.0, help="factor of the mesh's unit to metres "
                        "(0.001 for millimetres; default 1)")
    parser.add_argument("--out", required=True, help="the object's folder to write: its name is the object's, "
                        "its parent the LINEMOD root (data/widget: data.root=data object.name=widget)")
    parser.add_argument("--camera", default=None, help="the camera's intrinsics (camera.json with fx, fy, cx, cy "
                        "or K, or 'fx,fy,cx,cy'); default: calibrated from the photos")
    parser.add_argument("--distortion", choices=tuple(DISTORTION_MODELS), default="radial",
                        help="lens distortion estimated by the calibration (default radial: k1, k2); the photos are "
                        "undistorted before they are written")
    parser.add_argument("--every", type=int, default=None, help=f"use every N-th photo or frame (default: every "
                        f"photo, every {VIDEO_EVERY}th video frame)")
    parser.add_argument("--test-fraction", type=float, default=0.2, help="share of the photos in test.txt (default 0.2)")
    parser.add_argument("--board-scale", type=float, default=1.0, help="the scale the board was printed at "
                        "(0.95: at 95 %%; default 1)")
    parser.add_argument("--min-corners", type=int, default=DetectLimits.min_corners,
                        help=f"fewest board corners a photo needs (default {DetectLimits.min_corners})")
    parser.add_argument("--max-rms", type=float, default=DetectLimits.max_rms_px,
                        help=f"largest reprojection RMS of the board's corners, px (default {DetectLimits.max_rms_px})")
    parser.add_argument("--overwrite", action="store_true", help="replace a dataset already in --out")
    return label(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(run_tool(main))
