"""Reader of the BOP layout (lm, lmo, train_pbr and any dataset in that format; docs/method.md, "BOP layout").

Per-image intrinsics from ``scene_camera.json``, poses from ``scene_gt.json`` (mm → m), visible
masks ``mask_visib/{im:06d}_{gt:06d}.png``, several objects per image. The 9 points are the
projections of each object's control points with its pose. Objects are mapped to class indices by
``class_map`` (obj_id → cls); objects whose id is not in it are left out of the records.
"""
from __future__ import annotations

import json
import logging
from collections import Counter
from pathlib import Path

import numpy as np

from singleshot6d.geometry import ObjectModel, load_mesh, project
from singleshot6d.data.sample import FrameRecord, ObjectRecord, image_size as read_image_size

LAYOUT_HELP = """expected the BOP layout:
  <root>/models/obj_000001.ply, models_info.json     meshes in mm; diameter (mm), symmetries
  <root>/<split>/<scene:06d>/rgb/000000.png|jpg       images
  <root>/<split>/<scene:06d>/mask_visib/000000_000000.png   visible mask per image and GT index
  <root>/<split>/<scene:06d>/scene_camera.json        per image: cam_K (row-major)
  <root>/<split>/<scene:06d>/scene_gt.json            per image: [{obj_id, cam_R_m2c, cam_t_m2c (mm)}]
No data? Generate a synthetic dataset in this layout:
  python -m singleshot6d.data.synthesize --out DIR --objects duck   (then root = DIR/bop)"""

IMAGE_DIRS = ("rgb", "gray")

log = logging.getLogger(__name__)


def _require(path: Path, what: str) -> None:
    if not path.exists():
        raise FileNotFoundError(f"{what} not found: {path}\n{LAYOUT_HELP}")


def _read_json(path: Path) -> dict:
    _require(path, "BOP file")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: invalid JSON ({err})") from err


def read_models_info(root: str | Path, models_dir: str = "models") -> dict[int, dict]:
    """``models_info.json`` keyed by obj_id (values as stored: mm)."""
    info = _read_json(Path(root) / models_dir / "models_info.json")
    return {int(k): v for k, v in info.items()}


def bop_object_models(
    root: str | Path,
    class_map: dict[int, int] | None = None,
    models_dir: str = "models",
    names: dict[int, str] | None = None,
) -> dict[int, ObjectModel]:
    """ObjectModels keyed by class index: mesh ``obj_{id:06d}.ply`` (mm → m), diameter from
    ``models_info.json`` (else the mesh's), symmetric when it lists discrete or continuous symmetries.

    ``class_map`` obj_id → cls defaults to :func:`default_class_map`; ``names`` obj_id → name
    (default ``obj_{id:06d}``).
    """
    root = Path(root)
    _require(root, "BOP root")
    info = read_models_info(root, models_dir)
    class_map = class_map if class_map is not None else default_class_map(info)
    unknown = sorted(set(class_map) - set(info))
    if unknown:
        raise ValueError(f"obj_id {', '.join(map(str, unknown))} not in {root / models_dir / 'models_info.json'}; "
                         f"the dataset's obj_ids: {', '.join(map(str, sorted(info)))}")
    models = {}
    for obj_id, cls in class_map.items():
        mesh = load_mesh(root / models_dir / f"obj_{obj_id:06d}.ply", scale=0.001)
        entry = info[obj_id]
        d = entry.get("diameter")
        symmetric = bool(entry.get("symmetries_discrete") or entry.get("symmetries_continuous"))
        name = (names or {}).get(obj_id, f"obj_{obj_id:06d}")
        models[cls] = ObjectModel.from_mesh(name, cls, mesh, d / 1000.0 if d else None, symmetric, obj_id)
    return models


def default_class_map(info: dict[int, dict]) -> dict[int, int]:
    """obj_id → class index: the dataset's obj_ids in increasing order → 0, 1, …"""
    return {obj_id: cls for cls, obj_id in enumerate(sorted(info))}


def read_targets(path: str | Path) -> dict[int, list[int]]:
    """Image ids per scene of a BOP targets file (e.g. ``test_targets_bop19.json``)."""
    entries = _read_json(Path(path))
    ids: dict[int, set[int]] = {}
    for n, e in enumerate(entries):
        try:
            ids.setdefault(int(e["scene_id"]), set()).add(int(e["im_id"]))
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{path}, entry {n}: expected scene_id and im_id, got {e!r}") from None
    return {scene: sorted(v) for scene, v in ids.items()}


def read_bop(
    root: str | Path,
    split: str = "test",
    models: dict[int, ObjectModel] | None = None,
    scenes: list[int] | None = None,
    mask_dir: str = "mask_visib",
    image_ids: dict[int, list[int]] | None = None,
    targets: str | None = None,
    allow_missing_masks: bool = False,
) -> list[FrameRecord]:
    """Records of ``root/split`` (all scenes, or ``scenes``; all images, or ``image_ids[scene]``,
    or the images listed in the targets file ``root/targets``, e.g. ``test_targets_bop19.json``).

    ``models`` (cls → ObjectModel, with ``obj_id`` set) decides which objects are kept and gives
    their control points; default :func:`bop_object_models` of the dataset. Annotations of other
    objects are left out, and their number per obj_id is logged (one line for the split). Image
    size comes from the first image of each scene (checked again when an image is loaded).
    An annotation without its mask file ``<scene>/<mask_dir>/<im>_<gt>.png`` is a FileNotFoundError
    naming the first missing file and how many are missing, unless ``allow_missing_masks``: then it
    gets ``mask_path=None`` (no background replacement or pasting for it) and the number is logged
    as a warning.
    """
    root = Path(root)
    _require(root, "BOP root")
    split_dir = root / split
    _require(split_dir, f"BOP split {split!r}")
    models = models if models is not None else bop_object_models(root)
    if targets is not None:
        image_ids = read_targets(root / targets)
        scenes = sorted(image_ids) if scenes is None else scenes
    by_obj_id = {m.obj_id: m for m in models.values()}
    scene_dirs = sorted(p for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit())
    if scenes is not None:
        wanted = {int(s) for s in scenes}
        missing = wanted - {int(p.name) for p in scene_dirs}
        if missing:
            raise FileNotFoundError(f"scenes {sorted(missing)} not found in {split_dir}")
        scene_dirs = [p for p in scene_dirs if int(p.name) in wanted]
    records, left_out, missing = [], Counter(), []
    for scene_dir in scene_dirs:
        only = None if image_ids is None else image_ids.get(int(scene_dir.name), [])
        records += _read_scene(scene_dir, by_obj_id, mask_dir, only, left_out, missing)
    if missing:
        what = (f"{len(missing)} of {sum(len(r.objects) for r in records)} annotations of {split_dir} have no "
                f"mask file {mask_dir}/<im>_<gt>.png (first: {missing[0]})")
        if not allow_missing_masks:
            raise FileNotFoundError(f"{what}; give allow_missing_masks=True (data.allow_missing_masks=true) to "
                                    f"use them without mask (no background replacement)\n{LAYOUT_HELP}")
        log.warning("%s: used without mask (no background replacement)", what)
    if left_out:
        counts = ", ".join(f"{n} of obj_id {obj_id}" for obj_id, n in sorted(left_out.items()))
        log.info("%s: %d annotations left out (objects not among the models %s): %s",
                 split_dir, sum(left_out.values()), sorted(by_obj_id), counts)
    return records


def _read_scene(scene_dir: Path, by_obj_id: dict[int, ObjectModel], mask_dir: str, only: list[int] | None,
                left_out: Counter, missing: list[Path]) -> list[FrameRecord]:
    """Records of one scene; ``left_out`` counts (per obj_id) the annotations of other objects and
    ``missing`` collects the mask files that do not exist."""
    scene_id = int(scene_dir.name)
    cameras = _read_json(scene_dir / "scene_camera.json")
    gts = _read_json(scene_dir / "scene_gt.json")
    images = {}
    for sub in IMAGE_DIRS:
        if (scene_dir / sub).is_dir():
            images = {int(p.stem): p for p in (scene_dir / sub).iterdir() if p.stem.isdigit()}
            break
    if not images:
        raise FileNotFoundError(f"no images in {scene_dir}/{'|'.join(IMAGE_DIRS)}\n{LAYOUT_HELP}")
    size = None
    records = []
    keys = sorted(gts, key=int) if only is None else [str(i) for i in only]
    for key in keys:
        im_id = int(key)
        where = f"{scene_dir / 'scene_gt.json'}, image {key}"
        if im_id not in images:
            raise FileNotFoundError(f"{where}: no image file {im_id:06d}.* in {scene_dir}")
        if key not in cameras:
            raise ValueError(f"{where}: no entry in scene_camera.json")
        K = _matrix(cameras[key].get("cam_K"), (3, 3), f"{scene_dir / 'scene_camera.json'}, image {key}, cam_K")
        size = size or read_image_size(images[im_id])
        objects = []
        for gt_index, gt in enumerate(gts[key]):
            try:
                obj_id = int(gt["obj_id"])
            except (KeyError, TypeError, ValueError):
                raise ValueError(f"{where}, gt {gt_index}: expected an integer obj_id, got {gt!r}") from None
            model = by_obj_id.get(obj_id)
            if model is None:
                left_out[obj_id] += 1
                continue
            R = _matrix(gt.get("cam_R_m2c"), (3, 3), f"{where}, gt {gt_index}, cam_R_m2c")
            t = _matrix(gt.get("cam_t_m2c"), (3,), f"{where}, gt {gt_index}, cam_t_m2c") / 1000.0
            mask = scene_dir / mask_dir / f"{im_id:06d}_{gt_index:06d}.png"
            if not mask.is_file():
                missing.append(mask)
            objects.append(ObjectRecord(model.cls, model.obj_id, project(model.control_points, K, R, t), R, t,
                                        str(mask) if mask.is_file() else None,
                                        label=(f"{where}, gt {gt_index}", None)))
        records.append(FrameRecord(str(images[im_id]), K, size, objects, scene_id=scene_id, im_id=im_id))
    return records


def _matrix(values, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        m = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: not numbers: {values!r}") from None
    if m.size != int(np.prod(shape)) or not np.isfinite(m).all():
        raise ValueError(f"{where}: expected {int(np.prod(shape))} finite numbers, got {values!r}")
    return m.reshape(shape)
