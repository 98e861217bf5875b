"""The data checker for the singleshotpose LINEMOD layout (and its Occlusion split)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from singleshot6d.data import linemod as linemod_reader
from singleshot6d.data.sample import image_size as read_image_size
from singleshot6d.data.linemod import LABEL_RANGES, OCCLUSION_ORDER, mask_name
from singleshot6d.model.head import label_points
from singleshot6d.geometry import LINEMOD_K, control_points, diameter

from singleshot6d.data.check.report import CheckLimits, CheckReport, ERROR, IMAGE_SUFFIXES, WARNING
from singleshot6d.data.check.checks import (_Checker, _Model, _Overlay, _check_image_file, _check_mask_file,
                                            _check_mesh, normalisation_problem)


# -------------------------------------------------------------------------------------- LINEMOD
def _linemod_objects(root: Path) -> tuple[Path, list[str]]:
    """(LINEMOD root, object folder names): ``root`` is the LINEMOD folder or one object's folder."""
    if (root / "JPEGImages").is_dir() or (root / "labels").is_dir():
        return root.parent, [root.name]
    names = sorted(p.name for p in root.iterdir() if p.is_dir() and ((p / "JPEGImages").is_dir() or (p / "labels").is_dir()))
    return root, names


def linemod_camera(lroot: Path) -> tuple[np.ndarray, str]:
    """The camera a LINEMOD folder is read with when none is given, and where it comes from: the
    ``K`` of a synthetic dataset's ``manifest.json`` beside the folder (as PoseDataModule reads it),
    else LINEMOD_K."""
    manifest = lroot.parent / "manifest.json"
    if manifest.is_file():
        try:
            return np.array(json.loads(manifest.read_text())["K"], dtype=np.float64).reshape(3, 3), str(manifest)
        except (ValueError, KeyError, TypeError):
            pass
    return LINEMOD_K, "the LINEMOD camera (pass --camera for another)"


def check_linemod(root: Path, report: CheckReport, limits: CheckLimits, K: np.ndarray | None) -> _Checker:
    """Checks a singleshotpose LINEMOD-layout folder (docs/method.md, "Data layouts"), including an Occlusion split
    (``test_occlusion.txt`` + ``labels_occlusion/``). ``K`` default: :func:`linemod_camera`."""
    checker = _Checker(report, limits)
    lroot, names = _linemod_objects(root)
    K, report.camera = (K, "--camera") if K is not None else linemod_camera(lroot)
    if not names:
        report.add(ERROR, "layout", f"no object folder with JPEGImages/ and labels/ in {root}\n"
                   f"{linemod_reader.LAYOUT_HELP}", root)
        return checker
    models: dict[str, _Model | None] = {}
    for name in names:
        report.objects.append(name)
        mesh = _check_mesh(report, lroot / name / f"{name}.ply", 1.0, "metres", limits)
        models[name] = None if mesh is None else _Model(
            name, mesh.vertices, mesh.faces, control_points(mesh.vertices), diameter(mesh.vertices))
    for name in names:
        occlusion = _list_entries(report, lroot, name, OCCLUSION_LIST)
        excluded = {p.resolve() for p in occlusion}
        images, splits = _linemod_images(report, lroot, name, occlusion)
        images = [p for p in images if p.resolve() not in excluded]
        for image_path in tqdm(images, desc=f"check {name}", unit="img", leave=False):
            _check_linemod_frame(checker, lroot, name, image_path, models[name], K, splits.get(image_path.resolve(), ""))
        if occlusion:
            classes = _stored_classes(lroot, names)
            for image_path in tqdm(occlusion, desc=f"check {name} occlusion", unit="img", leave=False):
                _check_occlusion_frame(checker, image_path, models, classes, K)
    return checker


#: The Occlusion split's list file (its labels live in ``labels_occlusion/``, docs/method.md, "Data layouts").
OCCLUSION_LIST = "test_occlusion"


def _stored_classes(lroot: Path, names: list[str]) -> dict[int, str]:
    """Class field of the Occlusion label files → object name: a synthetic dataset's manifest
    classes, else the LINEMOD class indices (ape 0 … phone 12) of the folders present."""
    manifest = lroot.parent / "manifest.json"
    if manifest.is_file():
        try:
            return {int(o["cls"]): str(o["name"]) for o in json.loads(manifest.read_text())["objects"]}
        except (ValueError, KeyError, TypeError):
            pass
    return {linemod_reader.LINEMOD_OBJECTS.index(n): n for n in names if n in linemod_reader.LINEMOD_OBJECTS}


def _list_entries(report: CheckReport, lroot: Path, name: str, split: str, required: bool = False) -> list[Path]:
    """Images of ``<name>/<split>.txt``, each entry resolved as the reader does; a missing image is
    an error with the list file and line."""
    list_file = lroot / name / f"{split}.txt"
    if not list_file.is_file():
        if required:
            report.add(ERROR, "missing-list", f"image list {split}.txt not found (the reader needs it)", list_file)
        return []
    entries = []
    lines = [(number, line.strip()) for number, line in enumerate(list_file.read_text().splitlines(), start=1)
             if line.strip()]
    if required and not lines:
        report.add(ERROR, "empty-split", f"{split}.txt lists no image: the {split} split is empty "
                   "(training and evaluation need at least one image)", list_file)
    for number, line in lines:
        try:
            entries.append(linemod_reader._resolve_image(lroot, name, line, list_file, number))
        except FileNotFoundError as err:
            report.add(ERROR, "missing-image", str(err).split(": ", 1)[-1], list_file, number)
    return entries


def _linemod_images(report: CheckReport, lroot: Path, name: str, other_lists: list[Path]) -> tuple[list[Path], dict]:
    """Images of train.txt/test.txt and the images of JPEGImages/ in no list (``other_lists``: the
    entries of the other list files), a warning counting the latter; and the split ("train" or
    "test") of each listed image by resolved path (an image in both lists: "test")."""
    folder = lroot / name
    entries = {split: _list_entries(report, lroot, name, split, required=True) for split in ("train", "test")}
    listed = entries["train"] + entries["test"]
    splits = {p.resolve(): split for split, paths in entries.items() for p in paths}
    on_disk = sorted(p for p in (folder / "JPEGImages").glob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    seen = {p.resolve() for p in listed + other_lists}
    unlisted = [p for p in on_disk if p.resolve() not in seen]
    if unlisted and listed:
        report.add(WARNING, "unlisted-image", f"{len(unlisted)} image(s) of JPEGImages/ are in neither train.txt "
                   f"nor test.txt and will not be used (first: {unlisted[0].name})", folder / "JPEGImages")
    labels_dir = folder / "labels"
    stems = {p.stem for p in on_disk} | {p.stem for p in listed}
    orphans = sorted(p.name for p in labels_dir.glob("*.txt") if p.stem not in stems) if labels_dir.is_dir() else []
    if orphans:
        report.add(WARNING, "orphan-label", f"{len(orphans)} label file(s) without an image (first: {orphans[0]})", labels_dir)
    return list(dict.fromkeys(listed + unlisted)), splits


def _check_occlusion_frame(checker: _Checker, image_path: Path, models: dict[str, _Model | None],
                           classes: dict[int, str], K: np.ndarray) -> None:
    """An Occlusion frame: several objects, points stored in the Occlusion order, no masks."""
    report = checker.report
    report.frames += 1
    image = _check_image_file(report, image_path)
    label_path = image_path.parent.parent / "labels_occlusion" / f"{image_path.stem}.txt"
    rows = _check_label_file(report, label_path)
    if rows is None or image is None:
        return
    size = (image.shape[1], image.shape[0])
    if not checker.camera(K, size, f"camera from {report.camera}"):
        return
    frame = _Overlay(image_path, f"{image_path.parent.parent.name}_occlusion", split="test")
    for line, row in rows:
        cls = int(row[0])
        name = classes.get(cls)
        if name is None:
            report.add(ERROR, "unknown-object", f"class {cls} is none of the known classes "
                       f"{ {c: n for c, n in sorted(classes.items())} }", label_path, line)
            continue
        if models.get(name) is None:
            report.add(WARNING, "unknown-object", f"class {cls} ({name}) has no object folder here: not checked",
                       label_path, line)
            continue
        points = _check_label_values(report, checker.limits, row, size, label_path, line)
        if points is not None:
            checker.annotation(frame, models[name], K, size, label_path, line, points=points[list(OCCLUSION_ORDER)])
    checker.frames.append(frame)


def _check_linemod_frame(checker: _Checker, lroot: Path, name: str, image_path: Path, model: _Model | None,
                         K: np.ndarray, split: str = "") -> None:
    report = checker.report
    report.frames += 1
    frame = _Overlay(image_path, name, split=split)
    image = _check_image_file(report, image_path)
    if image is not None:
        size = (image.shape[1], image.shape[0])
    else:
        try:
            size = read_image_size(image_path)
        except (OSError, ValueError):
            size = None
    label_path = image_path.parent.parent / "labels" / f"{image_path.stem}.txt"
    mask_path = lroot / name / "mask" / f"{mask_name(image_path.stem)}.png"
    mask = _check_mask_file(report, mask_path, None if size is None else (size[1], size[0]))
    frame.mask_paths.append(mask_path)
    rows = _check_label_file(report, label_path)
    if rows is None or size is None or model is None:
        return
    if not checker.camera(K, size, f"camera from {report.camera}"):
        return
    for line, row in rows:
        points = _check_label_values(report, checker.limits, row, size, label_path, line)
        if points is not None:
            checker.annotation(frame, model, K, size, label_path, line, points=points, mask=mask, full_mask=True)
    checker.frames.append(frame)


def _check_label_file(report: CheckReport, path: Path) -> list[tuple[int, np.ndarray]] | None:
    """(line number, 21 values) of each object line, parsed by the LINEMOD reader; None after an error."""
    if not path.is_file():
        report.add(ERROR, "missing-label", "label file not found", path)
        return None
    try:
        rows = linemod_reader.read_label_file(path)
    except ValueError as err:
        message = str(err)
        line = None
        prefix = f"{path}, line "
        if message.startswith(prefix):
            number, message = message[len(prefix):].split(": ", 1)
            line = int(number)
        report.add(ERROR, "malformed-label", message, path, line)
        return None
    numbers = [n for n, text in enumerate(path.read_text().splitlines(), start=1) if text.strip()]
    if not len(rows):
        report.add(WARNING, "empty-label", "label file has no object line", path)
    return list(zip(numbers, rows))


def _check_label_values(report: CheckReport, limits: CheckLimits, row: np.ndarray, size: tuple[int, int],
                        path: Path, line: int) -> np.ndarray | None:
    """(9,2) px of a parsed label row, after checking normalisation and the box ranges."""
    coords = label_points(row)
    problem = normalisation_problem(coords, size)
    if problem:
        report.add(ERROR, "malformed-label", problem, path, line)
        return None
    points = coords * np.array(size, dtype=np.float64)
    box = points[1:].max(axis=0) - points[1:].min(axis=0)
    ranges = row[LABEL_RANGES] * np.array(size, dtype=np.float64)
    if np.abs(box - ranges).max() > limits.range_tolerance_px:
        report.add(WARNING, "label-range",
                   f"x_range/y_range ({ranges[0]:.1f}, {ranges[1]:.1f}) px differ from the box of the 8 corners "
                   f"({box[0]:.1f}, {box[1]:.1f}) px", path, line)
    return points
