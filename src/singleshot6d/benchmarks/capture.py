"""The labeller against a rendered board capture with a known truth.

``python -m singleshot6d.benchmarks.capture [--mesh camera] [--views 100] [--work DIR] [--results DIR]``
prints the board (``singleshot6d board``), renders captures of the object on it
(``python -m singleshot6d.capture.synth``: an unknown focal length, lighting, blur, noise, JPEG) with no
placement error and with a placement error of up to ±10 mm / ±10°, labels each with no camera given
(``singleshot6d label``: calibration from the same photos) and compares with the generator's truth:

* the camera: fx and fy (relative error, %), cx and cy (px);
* every labelled photo's pose: the mean distance (px) between the mesh vertices projected with the
  labelled camera and pose (the dataset's labels) and with the true ones; median and 95th percentile
  over the photos;
* the photos labelled, and every rejected photo with its reason;
* the placement correction found against the placement error rendered;
* a board printed at 95 %: named by the labeller.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from contextlib import redirect_stdout
from dataclasses import dataclass
from io import StringIO
from pathlib import Path

import numpy as np

from singleshot6d.benchmarks import results
from singleshot6d.capture import board as board_tool
from singleshot6d.capture import label as label_tool
from singleshot6d.capture.synth import synthesize_capture
from singleshot6d.capture.dataset import write_ply
from singleshot6d.core.camera import load_camera
from singleshot6d.core.errors import InputError
from singleshot6d.data.meshes import get_mesh

#: Targets of the labeller on a rendered 640×480 capture.
TARGET_FOCAL_PCT = 1.0
TARGET_CENTRE_PX = 3.0
TARGET_MEDIAN_PX = 1.0
TARGET_P95_PX = 2.0
TARGET_LABELLED = 0.95


@dataclass
class CaseResult:
    """One capture labelled and compared with its truth (errors as documented in the module)."""

    name: str
    views: int
    labelled: int
    rejected: list[tuple[str, str]]
    focal_pct: tuple[float, float]
    centre_px: tuple[float, float]
    errors_px: np.ndarray  # (labelled,) mean vertex projection error per photo
    correction: dict
    rendered_error: dict
    seconds: float


def projection_errors(vertices: np.ndarray, K_est: np.ndarray, poses_est: list, K_true: np.ndarray,
                      poses_true: list) -> np.ndarray:
    """(N,) mean distance (px) between ``vertices`` (V,3 m) projected at the estimated and the true
    camera and poses (lists of (R (3,3), t (3,)))."""
    def uv(K, R, t):
        cam = vertices @ np.asarray(R).T + np.asarray(t).reshape(1, 3)
        return cam[:, :2] / cam[:, 2:] * np.diag(K)[:2] + K[:2, 2]
    return np.array([np.linalg.norm(uv(K_est, *pe) - uv(K_true, *pt), axis=1).mean()
                     for pe, pt in zip(poses_est, poses_true, strict=True)])


def label_quietly(argv: list[str]) -> str:
    """Run ``singleshot6d label`` with ``argv``; its printed output (raises its InputError)."""
    buffer = StringIO()
    with redirect_stdout(buffer):
        label_tool.main(argv)
    return buffer.getvalue()


def run_case(work: Path, board_json: Path, mesh: str, name: str, views: int, seed: int, error_mm: float,
             error_deg: float, size: tuple[int, int], span_px: tuple[float, float]) -> CaseResult:
    """Render one capture into ``work/name`` (the object ``span_px`` (min, max) px across) and label it
    with no camera given."""
    capture = work / name
    truth = synthesize_capture(board_json, capture, mesh=mesh, views=views, size=size, seed=seed, span_px=span_px,
                               error_mm=error_mm, error_deg=error_deg, unknown_focal=True, progress=False)
    out = work / f"{name}-data" / "object"
    start = time.perf_counter()
    label_quietly([str(capture / "photos"), "--board", str(board_json), "--mesh", mesh, "--out", str(out)])
    seconds = time.perf_counter() - start
    report = json.loads((out / label_tool.REPORT_FILE).read_text())
    K_est = load_camera(out / "camera.json").K
    K_true = np.asarray(truth["K"])
    by_file = {Path(p["file"]).name: p for p in truth["photos"]}
    done = [p for p in report["photos"] if p["status"] == "labelled"]
    poses_est = [(np.asarray(p["pose"]["object_R"]).reshape(3, 3), np.asarray(p["pose"]["object_t"])) for p in done]
    poses_true = [(np.asarray(by_file[Path(p["name"]).name]["R"]), np.asarray(by_file[Path(p["name"]).name]["t"]))
                  for p in done]
    vertices = board_tool.read_mesh(mesh, 1.0).vertices
    return CaseResult(
        name=name, views=views, labelled=len(done),
        rejected=[(p["name"], p["reason"]) for p in report["photos"] if p["status"] != "labelled"],
        focal_pct=tuple(100 * abs(K_est[i, i] / K_true[i, i] - 1) for i in (0, 1)),
        centre_px=tuple(abs(K_est[i, 2] - K_true[i, 2]) for i in (0, 1)),
        errors_px=projection_errors(vertices, K_est, poses_est, K_true, poses_true),
        correction=report.get("refinement") if (report.get("refinement") or {}).get("run") else {}, rendered_error=truth["placement_error"], seconds=seconds)


def wrong_scale_message(work: Path, board_json: Path, mesh: str, views: int, seed: int,
                        size: tuple[int, int], span_px: tuple[float, float]) -> str:
    """What the labeller says of a capture whose board was printed at 95 %."""
    capture = work / "print95"
    synthesize_capture(board_json, capture, mesh=mesh, views=views, size=size, seed=seed, print_scale=0.95, span_px=span_px,
                       unknown_focal=True, progress=False)
    try:
        label_quietly([str(capture / "photos"), "--board", str(board_json), "--mesh", mesh,
                       "--out", str(work / "print95-data" / "object")])
    except InputError as error:
        return str(error)
    return "(labelled without an error: the 95 % print was not detected)"


def _mark(ok: bool) -> str:
    return "yes" if ok else "**no**"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.benchmarks.capture",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--mesh", default="camera", help="the object: a built-in name or a mesh file in metres (default camera)")
    parser.add_argument("--views", type=int, default=100, help="photos per capture (default 100)")
    parser.add_argument("--span-px", type=float, nargs=2, default=(140.0, 300.0), metavar=("MIN", "MAX"),
                        help="the object's size in the photos, px (default 140 300: the page fills most of a 640x480 "
                             "photo; at 120 px a 12 cm object's markers are about 2 px per bit and often unreadable)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", type=Path, default=None, help="keep the boards, captures and datasets here (default: a temporary folder)")
    results.add_option(parser)
    args = parser.parse_args(argv)
    size = (640, 480)
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        mesh = args.mesh
        if not Path(mesh).is_file():  # a built-in: written as a PLY file in metres, as a user's mesh would be
            mesh = str(work / f"{args.mesh}.ply")
            write_ply(get_mesh(args.mesh), Path(mesh))
        board_dir = work / "board"
        if not (board_dir / "board.json").exists():
            with redirect_stdout(StringIO()):
                board_tool.main(["--mesh", mesh, "--out", str(board_dir)])
        board_json = board_dir / "board.json"
        span = tuple(args.span_px)
        cases = [run_case(work, board_json, mesh, "exact", args.views, args.seed, 0.0, 0.0, size, span),
                 run_case(work, board_json, mesh, "misplaced", args.views, args.seed + 1, 10.0, 10.0, size, span)]
        scale_message = wrong_scale_message(work, board_json, mesh, min(args.views, 40), args.seed + 2, size, span)
    out = results.Printer()
    out(f"Labeller on rendered captures of `{args.mesh}` ({args.views} photos each, 640×480, the object "
        f"{args.span_px[0]:g}–{args.span_px[1]:g} px across, elevation 15–75°, unknown focal length, no camera "
        f"given: calibrated from the same photos; motion blur up to 4 px, Gaussian blur, noise, JPEG). Errors against the generator's truth; "
        f"targets: fx, fy ≤ {TARGET_FOCAL_PCT:g} %, cx, cy ≤ {TARGET_CENTRE_PX:g} px, vertex projection error "
        f"median ≤ {TARGET_MEDIAN_PX:g} px and 95th percentile ≤ {TARGET_P95_PX:g} px, ≥ {TARGET_LABELLED:.0%} labelled.")
    out()
    out("| placement error rendered | labelled | fx, fy error | cx, cy error | median px | 95th pct px | max px | correction found | label time | targets met |")
    out("|---|---:|---:|---:|---:|---:|---:|---|---:|---|")
    for case in cases:
        e = case.rendered_error
        rendered = (f"{e['shift_mm'][0]:+.1f}, {e['shift_mm'][1]:+.1f} mm, {e['yaw_deg']:+.1f}°"
                    if any(abs(v) > 0 for v in [*e["shift_mm"], e["yaw_deg"]]) else "none")
        c = case.correction
        found = (f"{c['shift_mm'][0]:+.1f}, {c['shift_mm'][1]:+.1f} mm, {c['yaw_deg']:+.1f}°" if c else "—")
        median, p95 = np.percentile(case.errors_px, [50, 95])
        ok = (max(case.focal_pct) <= TARGET_FOCAL_PCT and max(case.centre_px) <= TARGET_CENTRE_PX
              and median <= TARGET_MEDIAN_PX and p95 <= TARGET_P95_PX and case.labelled >= TARGET_LABELLED * case.views)
        out(f"| {rendered} | {case.labelled}/{case.views} | {case.focal_pct[0]:.2f} %, {case.focal_pct[1]:.2f} % "
            f"| {case.centre_px[0]:.1f}, {case.centre_px[1]:.1f} px | {median:.2f} | {p95:.2f} | {case.errors_px.max():.2f} "
            f"| {found} | {case.seconds:.0f} s | {_mark(ok)} |")
    out()
    for case in cases:
        listed = "; ".join(f"{n}: {r}" for n, r in case.rejected) or "none"
        out(f"Rejected photos ({case.name} placement): {listed}.")
    out()
    out(f"A board printed at 95 %: {scale_message}")
    results.write(args.results, "capture", "singleshot6d label on rendered board captures: camera, pose labels, "
                  "placement refinement against the truth", out.lines, argv)


if __name__ == "__main__":
    main()
