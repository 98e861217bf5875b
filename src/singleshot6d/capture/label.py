"""6D labels from photos (or a video) of the object standing on its printed board: the board's ChArUco
corners give the camera (calibrated from the same photos unless one is given) and each photo's board
pose; the board pose composed with the object's placement on the board (board.json, refined from the
photos: :mod:`singleshot6d.capture.refine`) is the object's pose. The result is one object folder of
the LINEMOD layout, split with near-duplicates on one side (:mod:`singleshot6d.capture.split`),
checked, ready to train on.

``singleshot6d label PHOTOS_OR_VIDEO --board board/board.json --mesh widget.ply [--mesh-scale 0.001]
--out data/widget [--camera camera.json] [--every N] [--test-fraction 0.2] [--board-scale 1.0]
[--no-refine] [--overwrite]`` (= ``python -m singleshot6d.capture.label``).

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

from singleshot6d.capture.board import BoardSpec, Placement, page_image, read_mesh
from singleshot6d.capture.calibrate import DISTORTION_MODELS, calibrated_camera, given_camera
from singleshot6d.capture.dataset import CAMERA_FILE, LabelledPhoto, frame_stem, write_linemod
from singleshot6d.capture.detect import (BoardDetector, Corners, DetectLimits, board_pose, board_centre,
                                         corner_problem, other_dictionary, pose_problem, view_angle_deg)
from singleshot6d.capture.photos import VIDEO_EVERY, Photo, read_photos
from singleshot6d.capture.refine import refine_placement
from singleshot6d.capture.render import object_pose
from singleshot6d.capture.sheet import Tile, write_sheets
from singleshot6d.capture.split import split_near_duplicates
from singleshot6d.core.errors import InputError, run_tool
from singleshot6d.data.check import check_dataset
from singleshot6d.geometry import Mesh, control_points, load_mesh, project

REPORT_FILE = "label_report.json"
REPORT_FORMAT = "singleshot6d-label-report/1"
#: The fewest labelled photos a dataset is written with (one to train on, one to test on).
MIN_LABELLED = 2
#: The page the refinement compares the photos with is drawn at this resolution (dots per inch: board.pdf's).
REFINE_DPI = 300.0
#: A print scale estimated this far from the one given (as a fraction) is an error.
PRINT_SCALE_TOLERANCE = 0.03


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
    silhouette_px: float | None = None  # the refinement's residual_px of the photo
    pose: dict = field(default_factory=dict)  # board and object camera poses (R row-major, t m)


# ------------------------------------------------------------------------------------------ inputs
def read_object_mesh(name: str, scale: float) -> Mesh:
    """The object's mesh in metres (:func:`~singleshot6d.capture.board.read_mesh`: a file or a built-in
    object, one-line errors for a wrong unit or no faces), a file's with its own vertex colours only:
    training bakes colours from the photos into a mesh without."""
    mesh = read_mesh(name, scale)
    if not Path(name).is_file():
        return mesh
    with warnings.catch_warnings():  # read_mesh has checked the size
        warnings.simplefilter("ignore")
        return load_mesh(name, scale)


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


def check_arguments(args: argparse.Namespace) -> None:
    if args.every is not None and args.every < 1:
        raise InputError(f"--every {args.every}: must be 1 or more")
    if not 0 < args.test_fraction < 1:
        raise InputError(f"--test-fraction {args.test_fraction}: must lie between 0 and 1")
    if not args.board_scale > 0:
        raise InputError(f"--board-scale {args.board_scale}: must be a positive factor (0.95: printed at 95 %)")
    check_output(Path(args.out), args.overwrite)


def load_board(board_file: Path, board_scale: float) -> BoardSpec:
    """board.json at the scale it was printed at; InputError naming it when it places no object."""
    spec = BoardSpec.load(board_file)
    if spec.placement is None:
        raise InputError(f"{board_file}: has no placement of the object (write the board with: singleshot6d board "
                         "--mesh MESH --out DIR)")
    return spec if board_scale == 1.0 else spec.scaled(board_scale)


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


def detect_all(photos: list[Photo], detector: BoardDetector, limits: DetectLimits,
               results: list[PhotoResult]) -> tuple[dict[int, Corners], tuple[int, int] | None]:
    """The corners of every readable photo of the first one's size (index → corners, where any were
    found) and that size; each photo's problem goes into its result."""
    found, size = {}, None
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
    return found, size


def refine(args: argparse.Namespace, spec: BoardSpec, board_file: Path, mesh: Mesh, images: list[np.ndarray],
           board_poses: list[tuple[np.ndarray, np.ndarray]], K: np.ndarray) -> tuple[Placement, dict, list[str]]:
    """The object's placement on the board refined from the photos (:func:`refine_placement`): the
    placement, its report entry and notes to print. A board printed at another scale than
    ``--board-scale`` is an InputError naming board.json, the scale and the fix; within
    :data:`PRINT_SCALE_TOLERANCE` the scale is taken as given (the object's size against the board
    measures it less precisely than the board's corners do)."""
    if args.no_refine:
        return spec.placement, {"run": False}, []
    fit = refine_placement(images, board_poses, K, spec, mesh, page=page_image(spec, REFINE_DPI), dpi=REFINE_DPI)
    scale = fit.print_scale * args.board_scale
    if abs(fit.print_scale - 1.0) > PRINT_SCALE_TOLERANCE:
        raise InputError(f"{board_file}: the board looks printed at {scale:.0%} of its size (the object looks "
                         f"{1 / fit.print_scale:.2f} times its size against it): reprint board.pdf at 100 % (actual "
                         f"size; its ruler must measure 100 mm), or pass --board-scale {scale:.2f}")
    t = fit.placement.t
    placement = Placement(fit.placement.R, np.array([t[0] / fit.print_scale, t[1] / fit.print_scale, t[2]]))
    after, before = fit.residual_px, fit.residual_before_px
    entry = {"run": True, "shift_mm": fit.shift_mm.tolist(), "yaw_deg": fit.yaw_deg, "tilt_deg": fit.tilt_deg.tolist(),
             "print_scale": scale, "silhouette_px_before": float(np.nanmedian(before)),
             "silhouette_px_after": float(np.nanmedian(after))}
    notes = [f"placement: refined by {fit.shift_mm[0]:+.1f}, {fit.shift_mm[1]:+.1f} mm, yaw {fit.yaw_deg:+.1f}°, tilt "
             f"{fit.tilt_deg[0]:+.1f}°, {fit.tilt_deg[1]:+.1f}°; print scale {scale:.1%}; outline off by "
             f"{entry['silhouette_px_before']:.2f} px before, {entry['silhouette_px_after']:.2f} px after (median)"]
    entry["silhouette_px"] = after.tolist()
    return placement, entry, notes


def label(args: argparse.Namespace) -> int:
    """Run the labeller on parsed arguments (:func:`main`); returns the exit status."""
    check_arguments(args)
    source, out, board_file = Path(args.source), Path(args.out), Path(args.board)
    name = out.resolve().name
    spec = load_board(board_file, args.board_scale)
    mesh = read_object_mesh(args.mesh, args.mesh_scale)
    photos, step = read_photos(source, args.every)
    limits = DetectLimits(min_corners=args.min_corners, max_rms_px=args.max_rms)
    detector = BoardDetector(spec, limits.min_corners)
    results = [PhotoResult(p.name, p.order) for p in photos]
    found, size = detect_all(photos, detector, limits, results)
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

    board_poses = {}
    for k in usable:
        if results[k].reason:
            continue
        R_cb, t_cb, rms = board_pose(detector.object_points(found[k]), found[k].points, K, dist)
        results[k].rms_px = round(rms, 4)
        results[k].view_angle_deg = round(view_angle_deg(R_cb, t_cb, board_centre(spec)), 2)
        results[k].reason = pose_problem(R_cb, t_cb, rms, spec, limits)
        if not results[k].reason:
            board_poses[k] = (R_cb, t_cb)
    _print_rejections(photos, results)
    if len(board_poses) < MIN_LABELLED:
        raise InputError(f"{source}: only {len(board_poses)} of {len(photos)} photos could be labelled (at least "
                         f"{MIN_LABELLED} needed); the reasons are listed above")
    undistort = bool(np.any(dist != 0))
    images = {k: cv2.undistort(photos[k].rgb, K, dist) if undistort else photos[k].rgb for k in board_poses}
    placement, refinement, notes = refine(args, spec, board_file, mesh, list(images.values()),
                                          list(board_poses.values()), K)
    silhouettes = dict(zip(board_poses, refinement.pop("silhouette_px", [])))

    labelled, poses = [], []
    for k in board_poses:
        R, t = object_pose(placement, *board_poses[k])
        centre = K @ t
        if t[2] <= 0 or not (0 <= centre[0] / centre[2] < size[0] and 0 <= centre[1] / centre[2] < size[1]):
            results[k].reason = "the object's centre is outside the photo"
            print(f"  {results[k].name}: {results[k].reason}")
            continue
        labelled.append(k)
        poses.append((R, t))
    if len(labelled) < MIN_LABELLED:
        raise InputError(f"{source}: the object is in only {len(labelled)} of the photos (at least {MIN_LABELLED} "
                         "needed)")
    train, test = split_near_duplicates(poses, [photos[k].order for k in labelled], args.test_fraction, seed=0)
    kept = sorted(train + test)
    split = {i: "train" for i in train} | {i: "test" for i in test}
    written = []
    for i, k in enumerate(labelled):
        (R_cb, t_cb), (R, t) = board_poses[k], poses[i]
        results[k].status, results[k].reason = "labelled", ""
        results[k].pose = {"board_R": R_cb.ravel().tolist(), "board_t": t_cb.tolist(),
                           "object_R": R.ravel().tolist(), "object_t": t.tolist()}
        if np.isfinite(silhouettes.get(k, np.nan)):
            results[k].silhouette_px = round(float(silhouettes[k]), 3)
        if i not in split:
            results[k].reason = "a near-duplicate of the test photos: in neither train.txt nor test.txt, not written"
            continue
        results[k].frame, results[k].split = frame_stem(len(written)), split[i]
        written.append(LabelledPhoto(images[k], R, t))
    frames = {i: n for n, i in enumerate(kept)}
    train, test = [frames[i] for i in train], [frames[i] for i in test]

    report = {
        "format": REPORT_FORMAT, "source": str(source), "every": step, "board": str(board_file),
        "board_scale": args.board_scale, "mesh": str(args.mesh), "mesh_scale": args.mesh_scale,
        "object": name, "image_size": list(size), "camera": camera.report, "undistorted": undistort,
        "placement": placement.to_dict(), "refinement": refinement,
        "split": {"method": "near-duplicates on one side", "test_fraction": args.test_fraction,
                  "train": len(train), "test": len(test), "left_out": len(labelled) - len(kept)},
        "labelled": len(labelled), "rejected": len(photos) - len(labelled),
        "photos": [vars(r) for r in results],
    }
    list_prefix = f"{out.resolve().parent.name}/{name}"
    names = [photos[labelled[i]].name for i in kept]
    _write_atomically(out, lambda folder: _write(folder, name, list_prefix, written, mesh, K, dist, train, test,
                                                 report, names))

    print(f"camera: {_camera_line(camera.report)}")
    for note in camera.notes + notes:
        print(note)
    print(f"labelled {len(labelled)} of {len(photos)} photos: {len(train)} train, {len(test)} test"
          + (f", {len(labelled) - len(kept)} left out (near-duplicates of the test photos)" if len(kept) < len(labelled)
             else "") + f" -> {out}")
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
    parser.add_argument("--mesh", required=True, help="the object's mesh (PLY/OBJ/STL, or a built-in "
                        "object name), as given to singleshot6d board")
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
    parser.add_argument("--no-refine", action="store_true", help="take the object's placement as board.json "
                        "gives it (no refinement from the photos, no print-scale check)")
    parser.add_argument("--overwrite", action="store_true", help="replace a dataset already in --out")
    return label(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(run_tool(main))
