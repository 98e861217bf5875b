"""A held-out benchmark set that resembles a user's own capture, made from material kept apart.

``python -m singleshot6d.benchmarks.heldout OUT [--objects kettle spice_jar] [--num-train 250]
[--num-test 150] [--seed 0] [--width 640 --height 480] [--span-px MIN MAX] [--backgrounds DIR]
[--overwrite]`` writes the singleshotpose LINEMOD layout (what :mod:`singleshot6d.data.linemod` and
``python -m singleshot6d.data.check`` read), one folder per object::

    OUT/kettle/{JPEGImages/000000.jpg, labels/000000.txt, mask/0000.png, kettle.ply, train.txt, test.txt}
    OUT/spice_jar/{… the same, spice_jar.ply …}
    OUT/camera.json      the camera ({fx, fy, cx, cy, width, height}): LINEMOD's at 640×480
    OUT/heldout.json     the settings, the objects, the camera; written last

The objects (:data:`~.heldout_material.HELDOUT_OBJECTS`): a coloured kettle 20 cm across, and a spice
jar 9 cm across that a quarter turn about its vertical axis maps onto itself (evaluated with ADD-S).
Per object, frames 0…num_train−1 are the training split, the next num_test the test split. Each is a
table-top view: the object standing on a textured table in front of a wall, the viewpoint 15–65° above
the table, the camera rolled up to ±15°, the object's diameter spanning a range of px in a 640-wide
image drawn log-uniformly (as many small as large objects; the kettle 30–300 px: a 20 cm object spans
115–290 px at 0.4–1.0 m, so the small ones stand farther away, up to 3.8 m; the spice jar 50–120 px,
0.43–1.03 m away), its origin anywhere in the image at least half a span from the border.
Degradations: random light direction, ambient level, tint and exposure with a vignette; motion or
defocus blur in a third of the images; sensor noise (Gaussian and shot noise); JPEG quality 60–92.

Recipes and defaults must not be tuned on this set (docs/data.md, "The held-out benchmark set"):
it is for measuring them. Everything is determined by the seed (one generator per object and frame, so
an object's frames do not depend on the other objects or on ``--num-train``); a non-empty OUT is
refused without ``--overwrite`` (which replaces only this generator's files).
"""
from __future__ import annotations

import argparse
import json
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from singleshot6d.benchmarks.heldout_material import HELDOUT_OBJECTS, HeldoutObject, HeldoutScenery, heldout_object
from singleshot6d.data.cache import cached_manifest
from singleshot6d.data.linemod import label_line, mask_name, scaled_camera
from singleshot6d.data.render import RenderMesh, render
from singleshot6d.data.sample import write_jpg, write_mask_png
from singleshot6d.data.poses import PoseRanges, sample_pose
from singleshot6d.geometry import LINEMOD_IMAGE_SIZE, control_points, diameter, project

MANIFEST = "heldout.json"
MANIFEST_FORMAT = "singleshot6d-heldout/2"


@dataclass(frozen=True)
class HeldoutSettings:
    """What a held-out set is made with (recorded in its manifest). ``objects`` the names of the objects
    it holds (:data:`~.heldout_material.HELDOUT_OBJECTS`); ``num_train`` and ``num_test`` frames per
    object; ``image_size`` (width, height) px with LINEMOD's camera scaled to it; ``span_px`` range of
    every object's projected diameter in px of a 640-wide image, drawn log-uniformly (None: each
    object's own ``span_px``); ``elevation_deg`` of the viewpoint above the table; ``inplane_deg`` ±
    camera roll; ``blur_fraction`` of the images blurred; ``noise_sigma`` range of the Gaussian noise
    (grey levels); ``jpeg_quality`` range; ``backgrounds`` a folder of your own photos for the walls
    (default: the held-out pictures)."""

    objects: tuple[str, ...] = tuple(HELDOUT_OBJECTS)
    num_train: int = 250
    num_test: int = 150
    seed: int = 0
    image_size: tuple[int, int] = LINEMOD_IMAGE_SIZE
    span_px: tuple[float, float] | None = None
    elevation_deg: tuple[float, float] = (15.0, 65.0)
    inplane_deg: float = 15.0
    blur_fraction: float = 1 / 3
    noise_sigma: tuple[float, float] = (2.0, 7.0)
    jpeg_quality: tuple[int, int] = (60, 92)
    backgrounds: str | None = None

    def __post_init__(self):
        if not self.objects:
            raise ValueError(f"a held-out set holds at least one object; known: {', '.join(HELDOUT_OBJECTS)}")
        for name in self.objects:
            heldout_object(name)  # KeyError naming the known ones

    def span_of(self, obj: HeldoutObject) -> tuple[float, float]:
        """The range of ``obj``'s projected diameter (px of a 640-wide image)."""
        return tuple(obj.span_px if self.span_px is None else self.span_px)

    def as_json(self) -> dict:
        d = asdict(self)
        d = {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}
        d["span_px"] = {name: list(self.span_of(HELDOUT_OBJECTS[name])) for name in self.objects}
        d["backgrounds"] = str(Path(self.backgrounds).resolve()) if self.backgrounds else None
        return d


def make_heldout(out: str | Path, settings: HeldoutSettings = HeldoutSettings(), overwrite: bool = False,
                 progress: bool = True) -> dict:
    """Write a held-out set into ``out`` (module doc) and return its manifest."""
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise FileExistsError(f"output folder {out} is not empty; pass overwrite=True (--overwrite) to replace it")
        for name in HELDOUT_OBJECTS:
            shutil.rmtree(out / name, ignore_errors=True)
        for name in (MANIFEST, "camera.json"):
            (out / name).unlink(missing_ok=True)
    size = (int(settings.image_size[0]), int(settings.image_size[1]))
    K = scaled_camera(size)
    scenery = HeldoutScenery(settings.seed, pool=12, table_side=int(np.clip(1.2 * size[0], 256, 768)),
                             wall_size=(size[0] * 5 // 4, size[1] * 5 // 4), folder=settings.backgrounds)
    objects = [write_object(out, HELDOUT_OBJECTS[name], K, size, settings, scenery, progress)
               for name in settings.objects]
    camera = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": size[0], "height": size[1]}
    (out / "camera.json").write_text(json.dumps(camera, indent=1))
    manifest = {"format": MANIFEST_FORMAT, "settings": settings.as_json(), "objects": objects,
                "K": K.tolist(), "image_size": list(size)}
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1))
    return manifest


def write_object(out: Path, obj: HeldoutObject, K: np.ndarray, size: tuple[int, int], settings: HeldoutSettings,
                 scenery: HeldoutScenery, progress: bool = True) -> dict:
    """Write ``obj``'s folder ``out/<name>`` (its frames, mesh and lists) and return its manifest entry
    ``{name, obj_id, diameter_m, symmetric}``."""
    import trimesh

    mesh = obj.mesh()
    folder = out / obj.name
    for sub in ("JPEGImages", "labels", "mask"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_colors=mesh.colors, process=False).export(folder / f"{obj.name}.ply")
    scene = _Scene(mesh, K, size, settings, scenery, settings.span_of(obj))
    total = settings.num_train + settings.num_test
    lists = {"train": [], "test": []}
    for i in tqdm(range(total), desc=f"held-out {obj.name}", unit="img", disable=not progress):
        rgb, mask, R, t, quality = scene.frame(np.random.default_rng([settings.seed, obj.stream, i]))
        stem = f"{i:06d}"
        write_jpg(folder / "JPEGImages" / f"{stem}.jpg", rgb, quality)
        write_mask_png(folder / "mask" / f"{mask_name(stem)}.png", mask)
        (folder / "labels" / f"{stem}.txt").write_text(label_line(0, project(scene.points, K, R, t), size) + "\n")
        lists["train" if i < settings.num_train else "test"].append(f"{out.name}/{obj.name}/JPEGImages/{stem}.jpg")
    for split, lines in lists.items():
        (folder / f"{split}.txt").write_text("".join(line + "\n" for line in lines))
    return {"name": obj.name, "obj_id": obj.obj_id, "diameter_m": diameter(mesh.vertices), "symmetric": obj.symmetric}


def ensure_heldout(root: str | Path, settings: HeldoutSettings = HeldoutSettings(), progress: bool = True) -> dict:
    """The manifest of the held-out set in ``root``, made there first when ``root`` is missing or empty;
    ValueError when it was made with other settings, FileExistsError when ``root`` is not empty but
    holds no manifest."""
    manifest = cached_manifest(root, MANIFEST, MANIFEST_FORMAT, settings.as_json(), "held-out set")
    if manifest is not None:
        return manifest
    return make_heldout(root, settings, progress=progress)


class _Scene:
    """Draws one degraded table-top frame of the object, its diameter spanning ``span_px`` (lo, hi) px of a
    640-wide image."""

    def __init__(self, mesh, K: np.ndarray, size: tuple[int, int], settings: HeldoutSettings, scenery: HeldoutScenery,
                 span_px: tuple[float, float]):
        self.mesh, self.K, self.size, self.s, self.scenery, self.span_px = mesh, K, size, settings, scenery, span_px
        self.render_mesh = RenderMesh.from_mesh(mesh)
        self.points = control_points(mesh.vertices)
        self.diameter = diameter(mesh.vertices)
        self.z_table = float(mesh.vertices[:, 2].min())
        height = float(np.ptp(mesh.vertices[:, 2]))
        self.foot = mesh.vertices[mesh.vertices[:, 2] < self.z_table + 0.2 * height].copy()
        self.foot[:, 2] = self.z_table
        yy, xx = np.mgrid[0 : size[1], 0 : size[0]].astype(np.float64)
        self.rays = np.linalg.inv(K) @ np.stack([xx.ravel(), yy.ravel(), np.ones(xx.size)])  # (3, H·W)

    def frame(self, rng: np.random.Generator):
        """``(rgb uint8 (H,W,3), mask bool (H,W), R, t, jpeg quality)``."""
        s, (width, height) = self.s, self.size
        span = float(np.exp(rng.uniform(*np.log(self.span_px))))
        ranges = PoseRanges(span_px=(span, span), elevation_deg=s.elevation_deg, inplane_deg=s.inplane_deg, margin=0.5)
        R, t = sample_pose(rng, self.diameter, self.K, self.size, ranges)
        rgb = self._table_top(rng, R, t)
        self._shadow(rng, rgb, R, t, span * width / LINEMOD_IMAGE_SIZE[0])
        light = {"light_dir": np.array([rng.uniform(-1, 1), rng.uniform(-1, 0.3), -rng.uniform(0.2, 1.0)]),
                 "ambient": float(rng.uniform(0.15, 0.55)),
                 "light_color": rng.uniform(0.75, 1.25) * rng.uniform(0.88, 1.12, size=3)}
        rendering = render([self.render_mesh], [(R, t)], self.K, self.size, **light)
        mask = rendering.visible_mask(0)
        rgb[mask] = rendering.rgb[mask]
        return degrade(rng, rgb, s), mask, R, t, int(rng.integers(s.jpeg_quality[0], s.jpeg_quality[1] + 1))

    def _table_top(self, rng, R, t) -> np.ndarray:
        """A wall crop with a textured table (the plane z = the object's lowest point, model frame) on it."""
        width, height = self.size
        rgb = self.scenery.wall(rng, self.size).astype(np.float32)
        rgb *= rng.uniform(0.6, 1.0)  # the wall is farther from the light
        normal, point = R[:, 2], R @ np.array([0.0, 0.0, self.z_table]) + t
        denom = normal @ self.rays
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (normal @ point) / denom
        hit = np.isfinite(lam) & (lam > 0)
        model = R.T @ (self.rays * np.where(hit, lam, 0.0) - t[:, None])
        angle = rng.uniform(0, np.pi)
        centre = rng.uniform(-0.15, 0.15, size=2)
        half = rng.uniform(0.35, 1.2, size=2)
        c, s_ = np.cos(angle), np.sin(angle)
        a = c * (model[0] - centre[0]) + s_ * (model[1] - centre[1])
        b = -s_ * (model[0] - centre[0]) + c * (model[1] - centre[1])
        on = hit & (np.abs(a) < half[0]) & (np.abs(b) < half[1])
        texture = self.scenery.table(rng)
        m_per_px = 2 * half.max() / texture.shape[0]
        map_x = ((a + half[0]) / m_per_px).astype(np.float32).reshape(height, width)
        map_y = ((b + half[1]) / m_per_px).astype(np.float32).reshape(height, width)
        table = cv2.remap(texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT).astype(np.float32)
        gradient = 1.0 + rng.uniform(-0.25, 0.25) * (np.linspace(-1, 1, width)[None, :] * rng.uniform(-1, 1)
                                                    + np.linspace(-1, 1, height)[:, None] * rng.uniform(-1, 1))
        on = on.reshape(height, width)
        rgb[on] = (table * gradient[..., None].astype(np.float32))[on]
        return np.clip(rgb, 0, 255).astype(np.uint8)

    def _shadow(self, rng, rgb: np.ndarray, R, t, span_here: float) -> None:
        """Darkens a soft contact shadow under the object's foot in place."""
        pts = project(self.foot, self.K, R, t)
        if not np.isfinite(pts).all():
            return
        shadow = np.zeros(rgb.shape[:2], dtype=np.float32)
        hull = cv2.convexHull(np.round(pts).astype(np.int32))
        cv2.fillConvexPoly(shadow, hull, 1.0)
        sigma = max(1.0, 0.06 * span_here)
        shadow = cv2.GaussianBlur(shadow, (0, 0), sigma)
        rgb[:] = np.clip(rgb * (1 - rng.uniform(0.3, 0.6) * shadow[..., None]), 0, 255).astype(np.uint8)


def degrade(rng: np.random.Generator, rgb: np.ndarray, settings: HeldoutSettings) -> np.ndarray:
    """A camera's faults on a uint8 (H,W,3) image: exposure, tint and vignette; motion or defocus blur
    in ``blur_fraction`` of the calls; Gaussian plus shot noise. Kernel sizes scale with the width."""
    height, width = rgb.shape[:2]
    scale = width / LINEMOD_IMAGE_SIZE[0]
    img = rgb.astype(np.float32) * (rng.uniform(0.65, 1.25) * rng.uniform(0.9, 1.1, size=3)).astype(np.float32)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((xx - width / 2) / (width / 2)) ** 2 + ((yy - height / 2) / (height / 2)) ** 2
    img *= (1 - rng.uniform(0, 0.35) * r2 / 2)[..., None]
    if rng.random() < settings.blur_fraction:
        if rng.random() < 0.5:  # motion: a line kernel at a random angle
            length = max(2, int(round(rng.uniform(4, 14) * scale)))
            kernel = np.zeros((length, length), np.float32)
            kernel[length // 2, :] = 1
            rot = cv2.getRotationMatrix2D(((length - 1) / 2, (length - 1) / 2), rng.uniform(0, 180), 1.0)
            kernel = cv2.warpAffine(kernel, rot, (length, length))
        else:  # defocus: a disk
            radius = max(1.0, rng.uniform(1.5, 4.0) * scale)
            n = 2 * int(np.ceil(radius)) + 1
            kernel = (((np.mgrid[0:n, 0:n] - n // 2) ** 2).sum(axis=0) <= radius**2).astype(np.float32)
        img = cv2.filter2D(img, -1, kernel / max(float(kernel.sum()), 1e-6))
    sigma = rng.uniform(*settings.noise_sigma)
    shot = rng.uniform(0.2, 0.6)
    noise = rng.standard_normal(img.shape).astype(np.float32)
    img += noise * (sigma + shot * np.sqrt(np.clip(img, 0, None)))
    return np.clip(img, 0, 255).astype(np.uint8)


def main(argv: list[str] | None = None) -> None:
    default = HeldoutSettings()
    own_spans = ", ".join(f"{o.name} {o.span_px[0]:g}–{o.span_px[1]:g}" for o in HELDOUT_OBJECTS.values())
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.benchmarks.heldout",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("out", help="output folder (must be empty unless --overwrite)")
    parser.add_argument("--objects", nargs="+", choices=list(HELDOUT_OBJECTS), default=list(default.objects),
                        help="the objects to make, one folder each (default: all)")
    parser.add_argument("--num-train", type=int, default=default.num_train, help="training frames per object")
    parser.add_argument("--num-test", type=int, default=default.num_test, help="test frames per object")
    parser.add_argument("--seed", type=int, default=default.seed)
    parser.add_argument("--width", type=int, default=default.image_size[0])
    parser.add_argument("--height", type=int, default=default.image_size[1])
    parser.add_argument("--span-px", type=float, nargs=2, default=default.span_px, metavar=("MIN", "MAX"),
                        help=f"every object's diameter in px of a 640-wide image, drawn log-uniformly "
                             f"(default: each object's own range, {own_spans})")
    parser.add_argument("--backgrounds", default=None, help="a folder of your own photos for the walls")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier held-out set in OUT")
    args = parser.parse_args(argv)
    settings = HeldoutSettings(objects=tuple(dict.fromkeys(args.objects)), num_train=args.num_train,
                               num_test=args.num_test, seed=args.seed, image_size=(args.width, args.height),
                               span_px=None if args.span_px is None else tuple(args.span_px),
                               backgrounds=args.backgrounds)
    try:
        manifest = make_heldout(args.out, settings, overwrite=args.overwrite)
    except FileExistsError as err:
        parser.error(str(err))
    spans = settings.as_json()["span_px"]
    made = ", ".join(f"{o['name']} ({o['diameter_m'] * 100:.1f} cm{', symmetric' if o['symmetric'] else ''}, "
                     f"{spans[o['name']][0]:g}–{spans[o['name']][1]:g} px)" for o in manifest["objects"])
    print(f"wrote {args.out}: {made}, {settings.num_train} train + {settings.num_test} test images each at "
          f"{args.width}x{args.height}; LINEMOD root {args.out}, camera {Path(args.out) / 'camera.json'}")


if __name__ == "__main__":
    main()
