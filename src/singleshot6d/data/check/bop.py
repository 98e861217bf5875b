"""The data checker for the BOP layout."""
from __future__ import annotations

import json
from pathlib import Path

from tqdm import tqdm

from singleshot6d.data import bop as bop_reader
from singleshot6d.geometry import control_points, diameter

from singleshot6d.data.check.report import CheckLimits, CheckReport, ERROR, IMAGE_SUFFIXES, WARNING
from singleshot6d.data.check.checks import (_Checker, _Model, _Overlay, _check_image_file, _check_mask_file,
                                            _check_mesh)


# ------------------------------------------------------------------------------------------ BOP
def _load_json(report: CheckReport, path: Path):
    """Parsed JSON, or None after recording a missing/invalid file (with its line)."""
    if not path.is_file():
        report.add(ERROR, "missing-file", f"{path.name} not found\n{bop_reader.LAYOUT_HELP}", path)
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        report.add(ERROR, "malformed-json", f"invalid JSON: {err.msg} (column {err.colno})", path, err.lineno)
        return None


def _bop_splits(root: Path) -> list[Path]:
    """Folders of ``root`` that hold BOP scenes (digit-named folders with a scene_gt.json)."""
    return sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("models")
                  and any(s.is_dir() and s.name.isdigit() and (s / "scene_gt.json").is_file() for s in p.iterdir()))


def check_bop(root: Path, report: CheckReport, limits: CheckLimits) -> _Checker:
    """Checks a BOP-layout dataset (docs/method.md, "BOP layout"): models in mm, per-image cam_K, poses in mm, masks."""
    checker = _Checker(report, limits)
    info_path = root / "models" / "models_info.json"
    info = _load_json(report, info_path) or {}
    models: dict[int, _Model | None] = {}
    splits = _bop_splits(root)
    if not splits:
        report.add(ERROR, "layout", f"no split folder with scenes (<split>/<scene:06d>/scene_gt.json) in {root}\n"
                   f"{bop_reader.LAYOUT_HELP}", root)
    for split in splits:
        for scene_dir in sorted(p for p in split.iterdir() if p.is_dir() and p.name.isdigit()):
            _check_bop_scene(checker, root, scene_dir, info, models)
    report.objects = [f"obj_{i:06d}" for i in sorted(models)]
    return checker


def _bop_model(checker: _Checker, root: Path, obj_id: int, info: dict, models: dict) -> _Model | None:
    if obj_id in models:
        return models[obj_id]
    report, limits = checker.report, checker.limits
    path = root / "models" / f"obj_{obj_id:06d}.ply"
    known = sorted(int(k) for k in info) if info else sorted(
        int(p.stem[4:]) for p in (root / "models").glob("obj_*.ply") if p.stem[4:].isdigit())
    model = None
    if str(obj_id) not in info and not path.is_file():
        report.add(ERROR, "unknown-object", f"obj_id {obj_id} has neither a mesh nor a models_info.json entry; "
                   f"known obj_ids: {known}", root / "models")
    else:
        mesh = _check_mesh(report, path, 0.001, "millimetres", limits)
        if mesh is not None:
            d = diameter(mesh.vertices)
            stated = info.get(str(obj_id), {}).get("diameter")
            if stated and abs(stated / 1000.0 - d) > 0.1 * d:
                report.add(WARNING, "diameter-mismatch",
                           f"models_info.json gives obj {obj_id} a diameter of {stated:.4g} mm, the mesh measures "
                           f"{d * 1000:.4g} mm (evaluation thresholds use the stated one)", root / "models" / "models_info.json")
            model = _Model(f"obj_{obj_id:06d}", mesh.vertices, mesh.faces, control_points(mesh.vertices), d)
    models[obj_id] = model
    return model


def _split_side(split: str) -> str:
    """The side of a BOP split folder for the near-duplicate rule: train* "train", test*/val* "test"."""
    if split.startswith("train"):
        return "train"
    return "test" if split.startswith(("test", "val")) else ""


def _check_bop_scene(checker: _Checker, root: Path, scene_dir: Path, info: dict, models: dict) -> None:
    report = checker.report
    gt_path, cam_path = scene_dir / "scene_gt.json", scene_dir / "scene_camera.json"
    gts, cameras = _load_json(report, gt_path), _load_json(report, cam_path)
    if gts is None or cameras is None:
        return
    image_dir = next((scene_dir / d for d in bop_reader.IMAGE_DIRS if (scene_dir / d).is_dir()), None)
    if image_dir is None:
        report.add(ERROR, "missing-image", f"no image folder ({'|'.join(bop_reader.IMAGE_DIRS)}/) in the scene", scene_dir)
        return
    mask_dir = next((scene_dir / d for d in ("mask", "mask_visib") if (scene_dir / d).is_dir()), None)
    if mask_dir is None:
        report.add(WARNING, "no-masks", "no mask/ or mask_visib/ folder: poses are not compared with masks", scene_dir)
    split = scene_dir.parent.name
    for key in tqdm(sorted(gts, key=lambda k: int(k) if str(k).isdigit() else -1), desc=f"check {split}/{scene_dir.name}",
                    unit="img", leave=False):
        where = f"{gt_path}, image {key}"
        if not str(key).isdigit():
            report.add(ERROR, "malformed-json", f"image key {key!r} is not an integer", gt_path)
            continue
        im_id = int(key)
        report.frames += 1
        image_path = next((image_dir / f"{im_id:06d}{s}" for s in IMAGE_SUFFIXES if (image_dir / f"{im_id:06d}{s}").is_file()),
                          image_dir / f"{im_id:06d}.png")
        image = _check_image_file(report, image_path)
        if image is None:
            continue
        size = (image.shape[1], image.shape[0])
        if key not in cameras:
            report.add(ERROR, "missing-camera", f"image {key} has no entry in scene_camera.json", cam_path)
            continue
        try:
            K = bop_reader._matrix(cameras[key].get("cam_K"), (3, 3), f"image {key}, cam_K")
        except (ValueError, AttributeError) as err:
            report.add(ERROR, "malformed-camera", str(err), cam_path)
            continue
        if not checker.camera(K, size, f"{cam_path}, image {key}"):
            continue
        frame = _Overlay(image_path, f"{split}_{scene_dir.name}", split=_split_side(split))
        entries = gts[key]
        if not isinstance(entries, list):
            report.add(ERROR, "malformed-pose", f"{where}: expected a list of objects, got {type(entries).__name__}", gt_path)
            continue
        for gt_index, gt in enumerate(entries):
            at = f"{where}, gt {gt_index}"
            try:
                obj_id = int(gt["obj_id"])
                R = bop_reader._matrix(gt.get("cam_R_m2c"), (3, 3), f"{at}, cam_R_m2c")
                t = bop_reader._matrix(gt.get("cam_t_m2c"), (3,), f"{at}, cam_t_m2c") / 1000.0
            except (KeyError, TypeError, ValueError, AttributeError) as err:
                report.add(ERROR, "malformed-pose", f"{at}: {err}" if isinstance(err, KeyError) else str(err), gt_path)
                continue
            model = _bop_model(checker, root, obj_id, info, models)
            if model is None:
                continue
            mask, full = None, True
            if mask_dir is not None:
                mask_path = mask_dir / f"{im_id:06d}_{gt_index:06d}.png"
                frame.mask_paths.append(mask_path)
                mask, full = _check_mask_file(report, mask_path, (size[1], size[0])), mask_dir.name == "mask"
            checker.annotation(frame, model, K, size, at, None, R=R, t=t, mask=mask, full_mask=full)
        checker.frames.append(frame)
