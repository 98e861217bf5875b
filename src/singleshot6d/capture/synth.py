"""A rendered board capture with a known truth: photos of the object standing on the printed board.

``python -m singleshot6d.capture.synth --board board/board.json --mesh widget.ply --out capture/``
renders ``--views`` photos: the page of ``board.pdf`` (:func:`singleshot6d.capture.board.page_image`)
warped onto the table plane by the camera, a table texture around it and a background photo beyond
the table, and the object standing on its footprint, but displaced by a known random placement error
(uniform within ±``--placement-error-mm`` in board x and y and ±``--placement-error-deg`` about the
board normal, tilted by up to ``--tilt-deg``; its lowest point stays on the paper). Viewpoints lie
around the object (elevation above the board, azimuth, distance for an object ``--span-px`` across,
roll), looking near it; lighting (and the object's shadow), paper tint, blur, noise and JPEG
quality vary per photo. With
``--no-board`` the object stands on a table texture alone (for a model tested without the board).

Written: ``photos/NNNNNN.jpg``, ``masks/NNNNNN.png`` (the object's visible mask) and ``truth.json``:
``K`` (3,3) px, ``image_size`` (width, height), ``placement`` (the true model → board pose: R (3,3), t
(3,) m), ``placement_nominal`` (board.json's), ``placement_error`` (``shift_mm`` (2,), ``yaw_deg``,
``tilt_deg`` (2,) about board x and y), ``print_scale`` and per photo (``photos``): ``file``, ``mask``,
``R_cb``/``t_cb`` (board → camera, m: ``X_cam = R_cb X_board + t_cb``), ``R``/``t`` (model → camera, m)
and the view and degradations drawn. The board frame is that of the board as printed: at
``--print-scale`` 0.95 it is 95 % of board.json's; with ``--no-board`` it is where the board would
lie. Everything is determined by ``--seed``.
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from singleshot6d.capture.board import BoardSpec, Placement, page_image, read_mesh
from singleshot6d.capture.render import object_pose, render_view, warp_plane
from singleshot6d.core.errors import InputError, run_tool
from singleshot6d.data.backgrounds import BackgroundSource
from singleshot6d.data.linemod import scaled_camera
from singleshot6d.data.render import RenderMesh
from singleshot6d.data.sample import write_jpg, write_mask_png
from singleshot6d.data.synthesize import random_light
from singleshot6d.geometry import diameter, rotation_matrix

TRUTH_FORMAT = "singleshot6d-capture-truth/1"
#: Side of the table texture around the board, m.
TABLE_M = 1.2
#: Rendering supersampling (each photo is drawn at this many times its size, then averaged down).
SUPERSAMPLE = 2


def camera(size: tuple[int, int], focal: float | None = None, rng: np.random.Generator | None = None) -> np.ndarray:
    """(3,3) intrinsics for ``size`` (width, height): fx = fy = ``focal`` px with the principal point at the
    image centre; without it, LINEMOD's camera scaled to ``size``, or (``rng`` given) a random focal
    length of 0.8–1.5 × the width and a principal point up to 10 px off the centre."""
    width, height = size
    if focal is None and rng is None:
        return scaled_camera(size)
    if focal is None:
        focal = rng.uniform(0.8, 1.5) * width
        cx, cy = (width - 1) / 2 + rng.uniform(-10, 10), (height - 1) / 2 + rng.uniform(-10, 10)
    else:
        cx, cy = (width - 1) / 2, (height - 1) / 2
    return np.array([[focal, 0.0, cx], [0.0, focal, cy], [0.0, 0.0, 1.0]])


def placement_error(placement: Placement, vertices: np.ndarray, rng: np.random.Generator, error_mm: float,
                    error_deg: float, tilt_deg: float) -> tuple[Placement, dict]:
    """The object put down off its outline: ``placement`` turned about the vertical through its
    footprint centre by a yaw uniform in ±``error_deg``, tilted about board x and y by up to
    ±``tilt_deg``, shifted uniformly within ±``error_mm`` in x and y, then lowered or raised so that
    its lowest point (of ``vertices`` (N,3) m, model frame) touches the paper. Returns (the true
    placement, {shift_mm, yaw_deg, tilt_deg})."""
    shift = rng.uniform(-error_mm, error_mm, 2)
    yaw = rng.uniform(-error_deg, error_deg)
    tilt = rng.uniform(-tilt_deg, tilt_deg, 2)
    x, y, z = np.eye(3)
    R_err = (rotation_matrix(z, math.radians(yaw)) @ rotation_matrix(x, math.radians(tilt[0]))
             @ rotation_matrix(y, math.radians(tilt[1])))
    pivot = np.array([placement.t[0], placement.t[1], 0.0])
    R = R_err @ placement.R
    t = R_err @ (placement.t - pivot) + pivot + np.array([shift[0] / 1000.0, shift[1] / 1000.0, 0.0])
    t[2] -= (vertices @ R.T + t)[:, 2].max()  # up is −z: the lowest point at z = 0
    return Placement(R, t), {"shift_mm": shift.tolist(), "yaw_deg": float(yaw), "tilt_deg": tilt.tolist()}


def look_at(target: np.ndarray, elevation_deg: float, azimuth_deg: float, distance: float,
            roll_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Board → camera pose (R_cb (3,3), t_cb (3,) m) of a camera ``distance`` m from the board point
    ``target`` (3,), ``elevation_deg`` above the board plane at ``azimuth_deg`` about its normal,
    looking at it with the board's normal up in the image, then rolled by ``roll_deg``."""
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    centre = target + distance * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)])
    z = (target - centre) / distance
    y = np.array([0.0, 0.0, 1.0]) - z[2] * z  # image down = into the table
    y /= np.linalg.norm(y)
    R = rotation_matrix(np.array([0.0, 0, 1]), math.radians(roll_deg)) @ np.stack([np.cross(y, z), y, z])
    return R, -R @ centre


class PagePyramid:
    """The page image at ``dpi`` and halved (2x2 averages) down to 1/16 of it: the level whose page
    pixels appear about one rendered pixel wide is warped, so fine print does not alias."""

    def __init__(self, page: np.ndarray, dpi: float):
        self.levels = [(page, dpi)]
        while len(self.levels) < 5:
            image, d = self.levels[-1]
            h, w = image.shape[0] // 2, image.shape[1] // 2
            self.levels.append((cv2.resize(image[: 2 * h, : 2 * w], (w, h), interpolation=cv2.INTER_AREA), d / 2))

    def level(self, px_per_m: float) -> tuple[np.ndarray, float]:
        """(page, dpi) of the coarsest level whose pixels appear at most one image pixel wide (the image
        having ``px_per_m`` pixels per board metre), or the finest."""
        for image, d in reversed(self.levels):
            if px_per_m * 0.0254 / d <= 1.0:
                return image, d
        return self.levels[0]


def _degrade(rgb: np.ndarray, rng: np.random.Generator, motion_px: tuple[int, int]) -> tuple[np.ndarray, dict]:
    """A lighting gradient, blur (Gaussian or motion: a line ``motion_px`` (min, max) px long) and noise
    on an RGB uint8 image; what was drawn."""
    h, w = rgb.shape[:2]
    gx, gy = (float(g) for g in rng.uniform(-0.25, 0.25, 2))
    u, v = np.arange(w, dtype=np.float32) / w - 0.5, np.arange(h, dtype=np.float32) / h - 0.5
    gain = (1.0 + gx * u)[None, :] + (gy * v)[:, None]
    image = rgb.astype(np.float32) * gain[..., None]
    kind = rng.choice(["none", "gaussian", "motion"], p=[0.3, 0.5, 0.2])
    blur = {"kind": str(kind)}
    if kind == "gaussian":
        blur["sigma_px"] = float(rng.uniform(0.3, 1.2))
        image = cv2.GaussianBlur(image, (0, 0), blur["sigma_px"])
    elif kind == "motion":
        length, angle = int(rng.integers(motion_px[0], motion_px[1] + 1)), float(rng.uniform(0, 180))
        kernel = np.zeros((length, length), np.float32)
        kernel[length // 2, :] = 1.0 / length
        kernel = cv2.warpAffine(kernel, cv2.getRotationMatrix2D(((length - 1) / 2, (length - 1) / 2), angle, 1.0),
                                (length, length))
        image = cv2.filter2D(image, -1, kernel / kernel.sum())
        blur.update(length_px=length, angle_deg=angle)
    sigma = float(rng.uniform(1.0, 5.0))
    noise = rng.standard_normal(image.shape, dtype=np.float32)
    image = cv2.scaleAdd(noise, sigma, image)
    return np.clip(image, 0, 255).astype(np.uint8), {"blur": blur, "noise_sigma": sigma, "gradient": [gx, gy]}


def render_photo(rng: np.random.Generator, pyramid: PagePyramid | None, spec: BoardSpec, K: np.ndarray,
                 R_cb: np.ndarray, t_cb: np.ndarray, size: tuple[int, int], backgrounds: BackgroundSource,
                 mesh: RenderMesh, placement: Placement, motion_px: tuple[int, int] = (2, 4)
                 ) -> tuple[np.ndarray, np.ndarray, dict]:
    """One photo (rgb uint8 (h,w,3), bool (h,w) visible object mask, what was drawn): rendered at
    :data:`SUPERSAMPLE` times ``size`` and averaged down. ``pyramid`` None: no board (table only);
    ``motion_px``: the range of motion blur lengths, px."""
    s = SUPERSAMPLE
    big = (size[0] * s, size[1] * s)
    K_big = np.diag([s, s, 1.0]) @ K + np.array([[0, 0, (s - 1) / 2], [0, 0, (s - 1) / 2], [0, 0, 0]])  # pixel centres
    background = backgrounds.sample(rng, big).copy()  # beyond the table
    table = backgrounds.sample(rng, (1024, 1024))
    x0, y0, x1, y1 = spec.free_area_m()
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    table_px = 1024 / TABLE_M
    to_table = np.array([[table_px, 0, 512 - table_px * centre[0]], [0, table_px, 512 - table_px * centre[1]], [0, 0, 1]])
    warped, seen = warp_plane(table, to_table, K_big, R_cb, t_cb, big)
    cv2.copyTo(warped, seen.view(np.uint8), background)
    tint = rng.uniform(0.6, 1.1) * (1 + rng.uniform(-0.06, 0.06, 3))
    page, dpi = None, 0.0
    if pyramid is not None:
        depth = float((R_cb @ np.array([*centre, 0.0]) + t_cb)[2])
        page, dpi = pyramid.level(K_big[0, 0] / depth)
    light = random_light(rng)
    shadow = float(rng.uniform(0.2, 0.5))
    rgb, hit = render_view(page, spec, dpi, K_big, R_cb, t_cb, big, background, mesh, placement, light, tint, shadow)
    rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    mask = cv2.resize(hit.astype(np.float32), size, interpolation=cv2.INTER_AREA) >= 0.5
    rgb, degraded = _degrade(rgb, rng, motion_px)
    return rgb, mask, {"paper_tint": tint.tolist(), "shadow": shadow, **degraded, "light": {k: np.asarray(v).tolist() for k, v in light.items()}}


def synthesize_capture(board: str | Path, out: str | Path, mesh: str | None = None, mesh_scale: float | None = None,
                       views: int = 120, size: tuple[int, int] = (640, 480), seed: int = 0,
                       error_mm: float = 0.0, error_deg: float = 0.0, tilt_deg: float = 0.0,
                       focal: float | None = None, unknown_focal: bool = False, no_board: bool = False,
                       span_px: tuple[float, float] = (120.0, 300.0), elevation_deg: tuple[float, float] = (15.0, 75.0),
                       roll_deg: float = 30.0, print_scale: float = 1.0, page_dpi: float = 300.0,
                       backgrounds: str | Path | None = None, overwrite: bool = False, progress: bool = True,
                       motion_blur_px: tuple[int, int] = (2, 4)) -> dict:
    """Render the capture into ``out`` (see the module doc) and return the truth (as in truth.json).
    ``mesh``/``mesh_scale`` default to board.json's; ``focal`` px; ``span_px`` the object's projected
    diameter range; ``roll_deg`` ± camera roll; ``print_scale`` the board printed at that fraction;
    ``motion_blur_px`` the range of motion blur lengths (px) of the photos drawn with motion blur."""
    spec = BoardSpec.load(board)
    if spec.placement is None:
        raise InputError(f"{board}: the board has no object placement (write it with singleshot6d board --mesh …)")
    mesh_name = mesh or spec.mesh.get("file")
    if not mesh_name:
        raise InputError(f"{board}: names no mesh; give --mesh")
    scale = mesh_scale if mesh_scale is not None else float(spec.mesh.get("scale", 1.0))
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: is a file; give a folder as --out")
    if (out / "truth.json").exists() and not overwrite:
        raise InputError(f"{out / 'truth.json'}: the output folder already holds a capture; pass --overwrite to replace it")
    model = read_mesh(mesh_name, scale)
    size = (int(size[0]), int(size[1]))
    rng = np.random.default_rng([seed, 0])
    K = camera(size, focal, rng if unknown_focal and focal is None else None)
    printed = replace(spec.scaled(print_scale), origin_mm=tuple(np.asarray(spec.origin_mm) * print_scale))
    true_placement, error = placement_error(printed.placement, model.vertices, rng, error_mm, error_deg, tilt_deg)
    pyramid = None if no_board else PagePyramid(page_image(spec, page_dpi), page_dpi / print_scale)
    sources = BackgroundSource(backgrounds, seed=seed)
    render_mesh = RenderMesh.from_mesh(model)
    d = diameter(model.vertices)
    middle = (model.vertices @ true_placement.R.T + true_placement.t).mean(axis=0)
    out.parent.mkdir(parents=True, exist_ok=True)
    temp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    photos = []
    try:
        for sub in ("photos", "masks"):
            (temp / sub).mkdir()
        for i in tqdm(range(views), desc="capture", unit="photo", disable=not progress):
            r = np.random.default_rng([seed, 1, i])
            view = {"elevation_deg": float(r.uniform(*elevation_deg)), "azimuth_deg": float(r.uniform(0, 360)),
                    "span_px": float(r.uniform(*span_px)), "roll_deg": float(r.uniform(-roll_deg, roll_deg))}
            view["distance_m"] = float(K[0, 0] * d / view["span_px"])
            target = middle + np.array([*r.uniform(-0.2, 0.2, 2) * d, 0.0])
            R_cb, t_cb = look_at(target, view["elevation_deg"], view["azimuth_deg"], view["distance_m"], view["roll_deg"])
            rgb, mask, drawn = render_photo(r, pyramid, printed, K, R_cb, t_cb, size, sources, render_mesh, true_placement,
                                            motion_blur_px)
            quality = int(r.integers(70, 96))
            write_jpg(temp / "photos" / f"{i:06d}.jpg", rgb, quality)
            write_mask_png(temp / "masks" / f"{i:06d}.png", mask)
            R, t = object_pose(true_placement, R_cb, t_cb)
            photos.append({"file": f"photos/{i:06d}.jpg", "mask": f"masks/{i:06d}.png", "R_cb": R_cb.tolist(),
                           "t_cb": t_cb.tolist(), "R": R.tolist(), "t": t.tolist(), "view": view,
                           "jpeg_quality": quality, "visible_px": int(mask.sum()), **drawn})
        truth = {
            "format": TRUTH_FORMAT,
            "units": "K px; R_cb, t_cb board -> camera and R, t model -> camera, metres; placement model -> board, metres",
            "board": str(Path(board).resolve()), "mesh": {"file": mesh_name, "scale": scale}, "no_board": no_board,
            "K": K.tolist(), "image_size": list(size), "print_scale": print_scale,
            "placement": true_placement.to_dict(), "placement_nominal": spec.placement.to_dict(),
            "placement_error": error,
            "settings": {"views": views, "seed": seed, "error_mm": error_mm, "error_deg": error_deg, "tilt_deg": tilt_deg,
                         "focal": focal, "unknown_focal": unknown_focal, "span_px": list(span_px),
                         "elevation_deg": list(elevation_deg), "roll_deg": roll_deg, "page_dpi": page_dpi,
                         "motion_blur_px": list(motion_blur_px)},
            "photos": photos,
        }
        (temp / "truth.json").write_text(json.dumps(truth, indent=1) + "\n")
        out.mkdir(exist_ok=True)
        for name in ("photos", "masks", "truth.json"):
            if (out / name).is_dir():
                shutil.rmtree(out / name)
            (temp / name).replace(out / name)
    finally:
        shutil.rmtree(temp, ignore_errors=True)
    return truth


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give WIDTHxHEIGHT, e.g. 640x480") from None
    return width, height


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m singleshot6d.capture.synth",
        description="Render photos of the object standing on the printed board (board.json's page), with "
                    "a known truth (truth.json: camera K, per photo the board and object poses, the true "
                    "placement), to test `singleshot6d label`.",
        epilog="truth.json: K (3x3, px), image_size [width, height], placement {R, t} (the true model -> board "
               "pose, m), placement_nominal (board.json's), placement_error {shift_mm [x, y], yaw_deg, tilt_deg "
               "[about x, about y]}, print_scale, and photos: per photo file, mask, R_cb, t_cb (board -> camera, "
               "m), R, t (model -> camera, m), view {elevation_deg, azimuth_deg, span_px, roll_deg, distance_m}, "
               "jpeg_quality, blur, noise_sigma, paper_tint, light, visible_px.")
    parser.add_argument("--board", required=True, help="board.json written by `singleshot6d board`")
    parser.add_argument("--mesh", default=None, help="the object's mesh (default: the one board.json names)")
    parser.add_argument("--mesh-scale", type=float, default=None, help="mesh units to metres (default: board.json's)")
    parser.add_argument("--out", required=True, help="output folder (photos/, masks/, truth.json)")
    parser.add_argument("--views", type=int, default=120, help="number of photos (default 120)")
    parser.add_argument("--size", type=_size, default=(640, 480), help="photo size WIDTHxHEIGHT px (default 640x480)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--placement-error-mm", type=float, default=0.0,
                        help="the object stands off its outline by up to ± this in board x and y, mm (default 0)")
    parser.add_argument("--placement-error-deg", type=float, default=0.0,
                        help="… and turned by up to ± this about the board normal, degrees (default 0)")
    parser.add_argument("--tilt-deg", type=float, default=0.0, help="… and tilted by up to ± this, degrees (default 0)")
    parser.add_argument("--focal", type=float, default=None, help="focal length, px (default: LINEMOD's camera scaled)")
    parser.add_argument("--unknown-focal", action="store_true",
                        help="a random focal length (0.8-1.5 x width) and principal point, known only to truth.json")
    parser.add_argument("--no-board", action="store_true", help="the object on a table alone, without the board")
    parser.add_argument("--span-px", type=float, nargs=2, default=(120.0, 300.0), metavar=("MIN", "MAX"),
                        help="projected object diameter, px (default 120 300)")
    parser.add_argument("--elevation-deg", type=float, nargs=2, default=(15.0, 75.0), metavar=("MIN", "MAX"),
                        help="camera elevation above the board, degrees (default 15 75)")
    parser.add_argument("--roll-deg", type=float, default=30.0, help="± camera roll, degrees (default 30)")
    parser.add_argument("--motion-blur-px", type=int, nargs=2, default=(2, 4), metavar=("MIN", "MAX"),
                        help="length of the motion blur of the photos drawn with it (a fifth), px (default 2 4; "
                             "the labeller rejects most photos blurred 5 px or more at 640x480 as too blurred)")
    parser.add_argument("--print-scale", type=float, default=1.0, help="the board as printed at this scale (default 1)")
    parser.add_argument("--page-dpi", type=float, default=300.0, help="resolution of the page image, dpi (default 300)")
    parser.add_argument("--backgrounds", default=None,
                        help="folder of background and table images (default: package photos and textures)")
    parser.add_argument("--overwrite", action="store_true", help="replace a capture already in --out")
    args = parser.parse_args(argv)
    if args.views < 1 or min(args.size) < 16:
        raise InputError(f"--views {args.views} --size {args.size[0]}x{args.size[1]}: give at least 1 view of 16x16 px")
    if not 1 <= args.motion_blur_px[0] <= args.motion_blur_px[1]:
        raise InputError(f"--motion-blur-px {args.motion_blur_px[0]} {args.motion_blur_px[1]}: give 1 <= MIN <= MAX")
    if not 0.5 <= args.print_scale <= 1.5:
        raise InputError(f"--print-scale {args.print_scale}: give a scale near 1 (e.g. 0.95)")
    truth = synthesize_capture(args.board, args.out, args.mesh, args.mesh_scale, args.views, args.size, args.seed,
                               args.placement_error_mm, args.placement_error_deg, args.tilt_deg, args.focal,
                               args.unknown_focal, args.no_board, tuple(args.span_px), tuple(args.elevation_deg),
                               args.roll_deg, args.print_scale, args.page_dpi, args.backgrounds, args.overwrite,
                               motion_blur_px=tuple(args.motion_blur_px))
    error = truth["placement_error"]
    print(f"wrote {args.out}: {args.views} photos, truth.json (placement error {error['shift_mm'][0]:+.1f}, "
          f"{error['shift_mm'][1]:+.1f} mm, {error['yaw_deg']:+.1f} deg)")


if __name__ == "__main__":
    run_tool(main)
