"""Synthetic LINEMOD: render objects on random backgrounds and write BOTH dataset layouts at once.

``python -m singleshot6d.data.synthesize --out DIR --objects duck,bracket --num-train N --num-test M``
writes (docs/method.md, "Data layouts"):

* ``DIR/linemod/<obj>/{JPEGImages,labels,mask,<obj>.ply,train.txt,test.txt}`` — the singleshotpose
  layout, one object per image; with ``--multi-object K`` also an Occlusion-style split of K objects
  per image in the FIRST object's folder (as real Occlusion lives in ``benchvise/``):
  ``labels_occlusion/`` (points in the stored, permuted order) and ``test_occlusion.txt``.
* ``DIR/bop/{models/obj_XXXXXX.ply (mm), models_info.json, camera.json, train/, test/}`` — scenes
  ``train/{obj_id:06d}`` and ``test/{obj_id:06d}`` hold the single-object frames (same ``im_id`` as
  the LINEMOD frame number), ``test/000000`` the multi-object frames. Images and identical masks are
  hard links to the LINEMOD files (copies where the file system has no links).
* ``DIR/manifest.json`` — format, settings, objects (name, class index, obj_id, diameter), camera;
  written last, so a folder without it is an unfinished run.

Frame numbers (file stems, BOP ``im_id``): training ``000000`` …, test ``500000`` …, multi-object
``800000`` …, each split drawn from its own generators (:mod:`.frame_numbers`).

Poses are LINEMOD-like: viewpoints on the upper hemisphere, in-plane rotation, distance such that
the object spans ``span_px`` pixels (of a 640-wide image), random placement, random Lambertian
lighting. Everything is determined by ``seed``.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from singleshot6d.geometry import (
    LINEMOD_IMAGE_SIZE,
    Mesh,
    bbox_2d,
    control_points,
    diameter,
    project,
)
from singleshot6d.core.camera import camera_from_config
from singleshot6d.core.errors import ConfigError, run_tool
from singleshot6d.core.resolvers import SYNTHETIC_FORMAT
from singleshot6d.data.backgrounds import BackgroundSource
from singleshot6d.data.cache import cached_manifest
from singleshot6d.data.frame_numbers import OCCLUSION_FRAMES, TEST_FRAMES, TRAIN_FRAMES
from singleshot6d.data.linemod import OCCLUSION_ORDER, label_line, mask_name, scaled_camera
from singleshot6d.data.meshes import available_objects, get_mesh
from singleshot6d.data.poses import PoseRanges, sample_pose
from singleshot6d.data.render import RenderMesh, render
from singleshot6d.data.sample import write_jpg, write_mask_png

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
#: ``format`` of the manifest: a cached dataset of another format is not reused (:func:`ensure_synthetic`).
MANIFEST_FORMAT = f"singleshot6d-synthetic/{SYNTHETIC_FORMAT}"
#: BOP scene id of the multi-object (Occlusion-style) frames.
MULTI_OBJECT_SCENE = 0


def random_light(rng: np.random.Generator) -> dict:
    """Random light (camera frame, towards the camera side), ambient level and tinted intensity."""
    direction = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), -rng.uniform(0.3, 1.0)])
    return {
        "light_dir": direction,
        "ambient": float(rng.uniform(0.25, 0.6)),
        "light_color": rng.uniform(0.7, 1.2) * (1 + rng.uniform(-0.1, 0.1, size=3)),
    }


def _link(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def _box_xywh(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


class _BopScene:
    """Accumulates one BOP scene's JSON files; :meth:`write` saves them."""

    def __init__(self, folder: Path, K: np.ndarray):
        self.folder = folder
        self.K = K
        for sub in ("rgb", "mask", "mask_visib"):
            (folder / sub).mkdir(parents=True, exist_ok=True)
        self.camera, self.gt, self.info = {}, {}, {}

    def add(self, im_id: int, entries: list[dict], infos: list[dict]) -> None:
        self.camera[str(im_id)] = {"cam_K": self.K.reshape(-1).tolist(), "depth_scale": 1.0}
        self.gt[str(im_id)] = entries
        self.info[str(im_id)] = infos

    def write(self) -> None:
        for name, data in (("scene_camera", self.camera), ("scene_gt", self.gt), ("scene_gt_info", self.info)):
            (self.folder / f"{name}.json").write_text(json.dumps(data, indent=1))


@dataclass
class _Object:
    name: str
    cls: int
    obj_id: int
    mesh: Mesh
    render_mesh: RenderMesh
    diameter: float
    control_points: np.ndarray


def _clean_meshes(meshes: dict[str, str | None] | None) -> dict[str, str]:
    """``{name: mesh file}`` without entries whose file is None (a built-in of that name is meant)."""
    return {str(k): str(v) for k, v in (meshes or {}).items() if v}


def _load_objects(objects: list[str], meshes: dict[str, str] | None, mesh_scale: float) -> list[_Object]:
    meshes = _clean_meshes(meshes)
    names = list(objects) + [n for n in meshes if n not in objects]
    if not names:
        raise ValueError(f"no objects given; built-in objects: {', '.join(available_objects())}")
    if len(set(names)) != len(names):
        raise ValueError(f"object names repeat: {names}")
    out = []
    for cls, name in enumerate(names):
        mesh = get_mesh(meshes.get(name, name), scale=mesh_scale if name in meshes else 1.0)
        out.append(
            _Object(name, cls, cls + 1, mesh, RenderMesh.from_mesh(mesh), diameter(mesh.vertices), control_points(mesh.vertices))
        )
    return out


def _settings(**kwargs) -> dict:
    """JSON-able settings of a run (what :func:`ensure_synthetic` compares)."""
    s = dict(kwargs)
    s["objects"] = list(s["objects"])
    s["image_size"] = list(s["image_size"])
    s["meshes"] = {k: str(Path(v).resolve()) for k, v in _clean_meshes(s["meshes"]).items()}
    s["backgrounds"] = str(Path(s["backgrounds"]).resolve()) if s["backgrounds"] else None
    s["pose_ranges"] = s["pose_ranges"].settings()
    s["camera"] = None if s.get("camera") is None else np.asarray(s["camera"], dtype=np.float64).reshape(3, 3).tolist()
    return s


def synthesize(
    out: str | Path,
    objects: list[str] | tuple[str, ...] = ("duck",),
    num_train: int = 1500,
    num_test: int = 200,
    seed: int = 0,
    multi_object: int = 0,
    num_occlusion: int | None = None,
    image_size: tuple[int, int] = LINEMOD_IMAGE_SIZE,
    backgrounds: str | Path | None = None,
    meshes: dict[str, str] | None = None,
    mesh_scale: float = 1.0,
    pose_ranges: PoseRanges = PoseRanges(),
    min_visible: float = 0.15,
    jpeg_quality: int = 95,
    overwrite: bool = False,
    progress: bool = True,
    camera: np.ndarray | None = None,
) -> dict:
    """Generate a synthetic dataset in ``out`` (both layouts, see the module doc) and return its manifest.

    Args:
        objects: built-in object names (:func:`meshes.available_objects`); class index = position.
        num_train, num_test: single-object frames per object.
        multi_object: objects per frame in the Occlusion-style split (0: no such split).
        num_occlusion: frames of that split (default ``num_test``). A count beyond its split's frame
            numbers (:mod:`.frame_numbers`) is a ConfigError.
        image_size: (width, height) px; the camera is LINEMOD_K scaled to it unless ``camera`` is given.
        camera: (3,3) intrinsics of the images (px, for ``image_size``), e.g. a real dataset's camera.
        backgrounds: folder of background images (default: package photos + procedural textures).
        meshes: ``{name: mesh file}`` for objects that are not built-ins (entries with a None file
            are ignored); coordinates times ``mesh_scale`` give metres.
        min_visible: least visible fraction of each object in a multi-object frame (best of 30 tries).
        overwrite: replace an earlier run's ``linemod/``, ``bop/`` and manifest in ``out``; without it
            a non-empty ``out`` is refused.
    """
    if min(num_train, num_test, multi_object, num_occlusion or 0) < 0:
        raise ConfigError(f"the frame and object counts must be >= 0, got num_train={num_train}, "
                          f"num_test={num_test}, multi_object={multi_object}, num_occlusion={num_occlusion}")
    num_occlusion = _occlusion_count(num_test, multi_object, num_occlusion)
    single = (("train", TRAIN_FRAMES, TRAIN_FRAMES.numbers(num_train)),
              ("test", TEST_FRAMES, TEST_FRAMES.numbers(num_test)))
    occlusion = OCCLUSION_FRAMES.numbers(num_occlusion)
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise FileExistsError(f"output folder {out} is not empty; pass overwrite=True (--overwrite) to replace it")
        for sub in ("linemod", "bop"):
            shutil.rmtree(out / sub, ignore_errors=True)
        (out / MANIFEST).unlink(missing_ok=True)
    objs = _load_objects(list(objects), meshes, mesh_scale)
    if multi_object > len(objs):
        raise ValueError(f"multi_object={multi_object} needs at least that many objects, got {len(objs)}")
    image_size = (int(image_size[0]), int(image_size[1]))
    K = scaled_camera(image_size) if camera is None else camera_from_config({"K": camera}, what="synthesize(camera=…)").K
    backgrounds_src = BackgroundSource(backgrounds, seed=seed)
    settings = _settings(
        objects=[o.name for o in objs], num_train=num_train, num_test=num_test, seed=seed,
        multi_object=multi_object, num_occlusion=num_occlusion, image_size=image_size,
        backgrounds=backgrounds, meshes=meshes, mesh_scale=mesh_scale, pose_ranges=pose_ranges,
        min_visible=min_visible, jpeg_quality=jpeg_quality, camera=camera,
    )
    linemod, bop = out / "linemod", out / "bop"
    _write_models(objs, linemod, bop, K, image_size)
    total = len(objs) * (num_train + num_test) + num_occlusion
    if progress:
        log.info("rendering %d images into %s", total, out)
    bar = tqdm(total=total, desc="synthesize", unit="img", disable=not progress)  # a short label
    for o in objs:
        folder = linemod / o.name
        for sub in ("JPEGImages", "labels", "mask"):
            (folder / sub).mkdir(parents=True, exist_ok=True)
        for split, split_frames, numbers in single:
            scene = _BopScene(bop / split / f"{o.obj_id:06d}", K)
            lines = []
            for j, i in enumerate(numbers):
                rng = split_frames.generator(seed, j, o.cls)
                R, t = sample_pose(rng, o.diameter, K, image_size, pose_ranges)
                rgb, rendering = _compose(rng, [o], [(R, t)], K, image_size, backgrounds_src)
                stem = f"{i:06d}"
                jpg = folder / "JPEGImages" / f"{stem}.jpg"
                write_jpg(jpg, rgb, jpeg_quality)
                pts = project(o.control_points, K, R, t)
                (folder / "labels" / f"{stem}.txt").write_text(label_line(o.cls, pts, image_size) + "\n")
                mask_path = folder / "mask" / f"{mask_name(stem)}.png"
                write_mask_png(mask_path, rendering.visible_mask(0))
                _link(jpg, scene.folder / "rgb" / f"{stem}.jpg")
                _link(mask_path, scene.folder / "mask" / f"{stem}_000000.png")
                _link(mask_path, scene.folder / "mask_visib" / f"{stem}_000000.png")
                scene.add(i, [_gt_entry(o, R, t)], [_gt_info(rendering, 0, o, K, R, t)])
                lines.append(f"linemod/{o.name}/JPEGImages/{stem}.jpg")
                bar.update()
            scene.write()
            (folder / f"{split}.txt").write_text("".join(line + "\n" for line in lines))
    if num_occlusion:
        _write_occlusion(objs, linemod, bop, K, image_size, occlusion, multi_object, seed, pose_ranges,
                         min_visible, jpeg_quality, backgrounds_src, bar)
    bar.close()
    manifest = {
        "format": MANIFEST_FORMAT,
        "settings": settings,
        "objects": [{"name": o.name, "cls": o.cls, "obj_id": o.obj_id, "diameter_m": o.diameter} for o in objs],
        "K": K.tolist(),
        "image_size": list(image_size),
        "occlusion_folder": objs[0].name if num_occlusion else None,
        "multi_object_scene": MULTI_OBJECT_SCENE if num_occlusion else None,
    }
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1))
    return manifest


def _compose(rng, objs, poses, K, image_size, backgrounds_src):
    """Render ``objs`` at ``poses`` over a random background; returns (rgb, Rendering)."""
    rendering = render([o.render_mesh for o in objs], poses, K, image_size, **random_light(rng))
    rgb = backgrounds_src.sample(rng, image_size).copy()
    hit = rendering.object_index >= 0
    rgb[hit] = rendering.rgb[hit]
    return rgb, rendering


def _gt_entry(o: _Object, R: np.ndarray, t: np.ndarray) -> dict:
    return {"cam_R_m2c": R.reshape(-1).tolist(), "cam_t_m2c": (t * 1000.0).tolist(), "obj_id": o.obj_id}


def _gt_info(rendering, i: int, o: _Object, K, R, t) -> dict:
    full, visible = rendering.full_masks[i], rendering.visible_mask(i)
    box = bbox_2d(project(o.mesh.vertices, K, R, t))
    n_all, n_vis = int(full.sum()), int(visible.sum())
    return {
        "bbox_obj": [int(box[0]), int(box[1]), int(box[2] - box[0]), int(box[3] - box[1])],
        "bbox_visib": _box_xywh(visible),
        "px_count_all": n_all,
        "px_count_visib": n_vis,
        "visib_fract": n_vis / n_all if n_all else 0.0,
    }


def _write_models(objs, linemod: Path, bop: Path, K: np.ndarray, image_size) -> None:
    import trimesh

    (bop / "models").mkdir(parents=True, exist_ok=True)
    info = {}
    for o in objs:
        (linemod / o.name).mkdir(parents=True, exist_ok=True)
        for path, scale in ((linemod / o.name / f"{o.name}.ply", 1.0), (bop / "models" / f"obj_{o.obj_id:06d}.ply", 1000.0)):
            tm = trimesh.Trimesh(o.mesh.vertices * scale, o.mesh.faces, vertex_colors=o.mesh.colors, process=False)
            tm.export(path)
        lo, hi = o.mesh.vertices.min(axis=0) * 1000, o.mesh.vertices.max(axis=0) * 1000
        info[str(o.obj_id)] = {
            "diameter": o.diameter * 1000,
            **{f"min_{a}": float(lo[k]) for k, a in enumerate("xyz")},
            **{f"size_{a}": float(hi[k] - lo[k]) for k, a in enumerate("xyz")},
        }
    (bop / "models" / "models_info.json").write_text(json.dumps(info, indent=1))
    camera = {"cx": K[0, 2], "cy": K[1, 2], "fx": K[0, 0], "fy": K[1, 1],
              "width": image_size[0], "height": image_size[1], "depth_scale": 1.0}
    (bop / "camera.json").write_text(json.dumps(camera, indent=1))


def _write_occlusion(objs, linemod, bop, K, image_size, numbers: range, per_frame, seed,
                     pose_ranges, min_visible, jpeg_quality, backgrounds_src, bar) -> None:
    """The multi-object frames of these frame ``numbers`` (:data:`OCCLUSION_FRAMES`): LINEMOD
    ``labels_occlusion/`` + ``test_occlusion.txt`` in the first object's folder (points in the stored
    order), and BOP scene ``test/000000``."""
    host = linemod / objs[0].name
    (host / "labels_occlusion").mkdir(parents=True, exist_ok=True)
    scene = _BopScene(bop / "test" / f"{MULTI_OBJECT_SCENE:06d}", K)
    width, height = image_size
    lines = []
    for j, i in enumerate(numbers):
        rng = OCCLUSION_FRAMES.generator(seed, j)
        chosen = [objs[k] for k in sorted(rng.choice(len(objs), size=per_frame, replace=False))]
        best = None
        for _ in range(30):
            spread = 0.2 * sum(pose_ranges.span_px) * width / LINEMOD_IMAGE_SIZE[0]  # 0.4 × mean span
            m = 0.25 * min(width, height)
            centre = np.array([rng.uniform(m, width - m), rng.uniform(m, height - m)])
            poses = []
            for o in chosen:
                c = np.clip(centre + rng.normal(0, spread, 2), 1, [width - 2, height - 2])
                poses.append(sample_pose(rng, o.diameter, K, image_size, pose_ranges, centre_px=c))
            rgb, rendering = _compose(rng, chosen, poses, K, image_size, backgrounds_src)
            vis = min(rendering.visible_mask(k).sum() / max(rendering.full_masks[k].sum(), 1) for k in range(len(chosen)))
            if best is None or vis > best[0]:
                best = (vis, poses, rgb, rendering)
            if vis >= min_visible:
                break
        _, poses, rgb, rendering = best
        stem = f"{i:06d}"
        jpg = host / "JPEGImages" / f"{stem}.jpg"
        write_jpg(jpg, rgb, jpeg_quality)
        _link(jpg, scene.folder / "rgb" / f"{stem}.jpg")
        label_lines, entries, infos = [], [], []
        for k, (o, (R, t)) in enumerate(zip(chosen, poses)):
            pts = project(o.control_points, K, R, t)
            label_lines.append(label_line(o.cls, pts, image_size, order=OCCLUSION_ORDER))
            write_mask_png(scene.folder / "mask" / f"{stem}_{k:06d}.png", rendering.full_masks[k])
            write_mask_png(scene.folder / "mask_visib" / f"{stem}_{k:06d}.png", rendering.visible_mask(k))
            entries.append(_gt_entry(o, R, t))
            infos.append(_gt_info(rendering, k, o, K, R, t))
        (host / "labels_occlusion" / f"{stem}.txt").write_text("".join(line + "\n" for line in label_lines))
        scene.add(i, entries, infos)
        lines.append(f"linemod/{objs[0].name}/JPEGImages/{stem}.jpg")
        bar.update()
    scene.write()
    (host / "test_occlusion.txt").write_text("".join(line + "\n" for line in lines))


def ensure_synthetic(root: str | Path, progress: bool = True, **settings) -> dict:
    """Generate a synthetic dataset in ``root`` once and reuse it afterwards.

    When ``root/manifest.json`` exists with the same settings (as :func:`synthesize` records them) and
    :data:`MANIFEST_FORMAT`, it is reused as is; otherwise a ValueError lists the differences (nothing is
    regenerated behind the caller's back: choose another root or delete it). A non-empty ``root``
    without a manifest (an interrupted run) is also an error. Keyword arguments: as :func:`synthesize`.
    """
    manifest = cached_manifest(root, MANIFEST, MANIFEST_FORMAT, _requested_settings(settings), "synthetic dataset")
    return manifest if manifest is not None else synthesize(root, progress=progress, **settings)


def _occlusion_count(num_test: int, multi_object: int, num_occlusion: int | None) -> int:
    """Frames of the multi-object split: ``num_occlusion`` (None: ``num_test``), 0 without ``multi_object``."""
    if multi_object < 1:
        return 0
    return num_test if num_occlusion is None else num_occlusion


def _requested_settings(settings: dict) -> dict:
    """The settings :func:`synthesize` would record for these keyword arguments (defaults filled in)."""
    import inspect

    params = inspect.signature(synthesize).parameters
    full = {k: p.default for k, p in params.items() if k not in ("out", "overwrite", "progress")}
    full.update(settings)
    objects = list(full["objects"]) + [n for n in _clean_meshes(full["meshes"]) if n not in full["objects"]]
    full["objects"] = objects
    full["num_occlusion"] = _occlusion_count(full["num_test"], full["multi_object"], full["num_occlusion"])
    full["image_size"] = (int(full["image_size"][0]), int(full["image_size"][1]))
    return _settings(**full)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m singleshot6d.data.synthesize",
        description="Render a synthetic LINEMOD-style dataset in both the singleshotpose and the BOP layout.",
    )
    parser.add_argument("--out", required=True, help="output folder (must be empty unless --overwrite)")
    parser.add_argument("--objects", default="duck",
                        help=f"comma-separated built-in objects ({', '.join(available_objects())}); "
                             "default duck, or none when --mesh is given")
    parser.add_argument("--num-train", type=int, default=1500, help="training frames per object")
    parser.add_argument("--num-test", type=int, default=200, help="test frames per object")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--backgrounds", default=None, help="folder of background images (e.g. VOC JPEGImages)")
    parser.add_argument("--multi-object", type=int, default=0, help="objects per frame of the Occlusion-style split")
    parser.add_argument("--num-occlusion", type=int, default=None, help="frames of that split (default --num-test)")
    parser.add_argument("--mesh", action="append", default=[], metavar="[NAME=]FILE",
                        help="your own mesh (PLY/OBJ/STL), repeatable; name defaults to the file stem")
    parser.add_argument("--mesh-scale", type=float, default=1.0, help="multiplies mesh coordinates to metres (mm: 0.001)")
    parser.add_argument("--width", type=int, default=LINEMOD_IMAGE_SIZE[0])
    parser.add_argument("--height", type=int, default=LINEMOD_IMAGE_SIZE[1])
    default = PoseRanges()
    parser.add_argument("--span-px", type=float, nargs=2, default=default.span_px, metavar=("MIN", "MAX"),
                        help="projected object diameter in px of a 640-wide image")
    parser.add_argument("--elevation-deg", type=float, nargs=2, default=default.elevation_deg, metavar=("MIN", "MAX"),
                        help="viewpoint elevation above the object's xy plane")
    parser.add_argument("--inplane-deg", type=float, default=default.inplane_deg, help="± in-plane rotation")
    parser.add_argument("--margin", type=float, default=default.margin,
                        help="fraction of the span kept between the projected origin and the image border")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier run in --out")
    args = parser.parse_args(argv)
    meshes = {}
    for spec in args.mesh:
        name, _, path = spec.rpartition("=")
        meshes[name or Path(path).stem] = path
    objects = [o for o in args.objects.split(",") if o]
    if meshes and args.objects == parser.get_default("objects"):
        objects = []
    manifest = synthesize(
        args.out, objects, args.num_train, args.num_test, args.seed, args.multi_object, args.num_occlusion,
        (args.width, args.height), args.backgrounds, meshes, args.mesh_scale, overwrite=args.overwrite,
        pose_ranges=PoseRanges(span_px=tuple(args.span_px), elevation_deg=tuple(args.elevation_deg),
                               inplane_deg=args.inplane_deg, margin=args.margin),
    )
    names = ", ".join(f"{o['name']} (cls {o['cls']}, obj_id {o['obj_id']}, {o['diameter_m'] * 100:.1f} cm)"
                      for o in manifest["objects"])
    print(f"wrote {args.out}: {names}")


if __name__ == "__main__":
    run_tool(main)
