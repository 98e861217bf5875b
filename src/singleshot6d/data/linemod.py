"""Reader of the singleshotpose LINEMOD layout and its Occlusion labels (docs/data.md).

The layout stores no pose: each object's (R, t) is recovered at load time by PnP from its 9
labelled points and the object's control points. Construction only parses the list and label files
and reads image headers; images and masks are read by :meth:`FrameRecord.load`.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from singleshot6d.geometry import LINEMOD_IMAGE_SIZE, LINEMOD_K, ObjectModel, load_mesh
from singleshot6d.data.sample import FrameRecord, ObjectRecord, image_size as read_image_size
from singleshot6d.model.head import LABEL_COLUMNS, label_points

log = logging.getLogger(__name__)

#: The 13 LINEMOD objects in the order of their class index in the multi-object model.
LINEMOD_OBJECTS = ("ape", "benchvise", "cam", "can", "cat", "driller", "duck", "eggbox", "glue",
                   "holepuncher", "iron", "lamp", "phone")
#: Objects evaluated with ADD-S.
LINEMOD_SYMMETRIC = ("eggbox", "glue")
#: BOP obj_id of each LINEMOD object.
LINEMOD_BOP_IDS = {"ape": 1, "benchvise": 2, "cam": 4, "can": 5, "cat": 6, "driller": 8, "duck": 9,
                   "eggbox": 10, "glue": 11, "holepuncher": 12, "iron": 13, "lamp": 14, "phone": 15}
#: Occlusion LINEMOD objects.
OCCLUSION_OBJECTS = ("ape", "can", "cat", "driller", "duck", "eggbox", "glue", "holepuncher")
#: fixed[i] = stored[OCCLUSION_ORDER[i]] (docs/data.md): the Occlusion label files' point order.
OCCLUSION_ORDER = (0, 1, 3, 5, 7, 2, 4, 6, 8)
#: Numbers of a label line: a target row (class and the 9 points) and the box ranges x_range, y_range.
LABEL_FILE_COLUMNS = LABEL_COLUMNS + 2
#: Columns of x_range, y_range in a label line.
LABEL_RANGES = slice(LABEL_COLUMNS, LABEL_FILE_COLUMNS)


def mask_name(image_stem: str) -> str:
    """LINEMOD mask file stem: the JPEG's stem with its leading "00" removed (``000123`` → ``0123``)."""
    return image_stem[2:] if image_stem.startswith("00") else image_stem

LAYOUT_HELP = """expected the singleshotpose LINEMOD layout:
  <root>/<obj>/JPEGImages/000123.jpg      images
  <root>/<obj>/labels/000123.txt          21 numbers per object: class x0 y0 ... x8 y8 x_range y_range (normalised)
  <root>/<obj>/mask/0123.png              mask, the JPEG's name without its leading "00"
  <root>/<obj>/<obj>.ply                  mesh in metres
  <root>/<obj>/train.txt, test.txt        image paths relative to <root>'s parent folder
  <root>/<obj>/labels_occlusion/, test_occlusion.txt   Occlusion labels (in benchvise/)
No data? Generate a synthetic dataset in this layout:
  python -m singleshot6d.data.synthesize --out DIR --objects duck   (then root = DIR/linemod)"""


def _require_dir(path: Path, what: str) -> None:
    if not path.is_dir():
        raise FileNotFoundError(f"{what} not found: {path}\n{LAYOUT_HELP}")


def linemod_object(
    root: str | Path,
    name: str,
    cls: int = 0,
    diameter: float | None = None,
    symmetric: bool | None = None,
    obj_id: int | None = None,
) -> ObjectModel:
    """The :class:`ObjectModel` of ``root/name/name.ply`` (metres).

    ``diameter`` (m) defaults to the mesh's; ``symmetric`` to membership of :data:`LINEMOD_SYMMETRIC`;
    ``obj_id`` to :data:`LINEMOD_BOP_IDS` (0 for other names).
    """
    root = Path(root)
    _require_dir(root, "LINEMOD root")
    mesh_path = root / name / f"{name}.ply"
    if not mesh_path.is_file():
        present = sorted(p.name for p in root.iterdir() if (p / f"{p.name}.ply").is_file())
        raise FileNotFoundError(
            f"mesh of object {name!r} not found: {mesh_path}\n"
            f"object folders with a mesh under {root}: {', '.join(present) or 'none'}\n"
            f"LINEMOD objects: {', '.join(LINEMOD_OBJECTS)}\n{LAYOUT_HELP}")
    mesh = load_mesh(mesh_path)
    return ObjectModel.from_mesh(
        name, cls, mesh, diameter,
        name in LINEMOD_SYMMETRIC if symmetric is None else symmetric,
        LINEMOD_BOP_IDS.get(name, 0) if obj_id is None else obj_id,
    )


def read_label_file(path: str | Path) -> np.ndarray:
    """(M,21) label rows of a singleshotpose label file; ValueError naming the file and line."""
    return read_label_lines(path)[0]


def read_label_lines(path: str | Path) -> tuple[np.ndarray, list[int]]:
    """:func:`read_label_file` and the 1-based line number of each row."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"label file not found: {path}")
    rows, numbers = [], []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        fields = line.split()
        if len(fields) != LABEL_FILE_COLUMNS:
            raise ValueError(f"{path}, line {number}: expected {LABEL_FILE_COLUMNS} numbers "
                             f"(class x0 y0 ... x8 y8 x_range y_range), got {len(fields)}")
        try:
            values = np.array([float(f) for f in fields])
        except ValueError:
            raise ValueError(f"{path}, line {number}: not a number in {line.strip()!r}") from None
        if not np.isfinite(values).all():
            raise ValueError(f"{path}, line {number}: non-finite value in {line.strip()!r}")
        if values[0] != int(values[0]) or values[0] < 0:
            raise ValueError(f"{path}, line {number}: class {fields[0]!r} is not a non-negative integer")
        rows.append(values)
        numbers.append(number)
    return np.array(rows).reshape(-1, LABEL_FILE_COLUMNS), numbers


def _resolve_image(root: Path, name: str, line: str, list_file: Path, number: int) -> Path:
    """An image path of a list file: relative to root's parent, else with its first folder replaced by
    root (a renamed dataset folder), else by basename in ``<obj>/JPEGImages``."""
    rel = Path(line)
    candidates = [root.parent / rel]
    if len(rel.parts) > 1:
        candidates.append(root.joinpath(*rel.parts[1:]))
    candidates.append(root / name / "JPEGImages" / rel.name)
    for c in candidates:
        if c.is_file():
            return c
    raise FileNotFoundError(f"{list_file}, line {number}: image {line!r} not found (tried {candidates[0]})")


def _list_images(root: Path, name: str, split: str) -> list[Path]:
    folder = root / name
    _require_dir(folder, f"object folder {name!r}")
    list_file = folder / f"{split}.txt"
    if not list_file.is_file():
        raise FileNotFoundError(f"image list not found: {list_file}\n{LAYOUT_HELP}")
    return [
        _resolve_image(root, name, line.strip(), list_file, n)
        for n, line in enumerate(list_file.read_text().splitlines(), start=1)
        if line.strip()
    ]


def read_linemod(
    root: str | Path,
    name: str,
    split: str = "train",
    model: ObjectModel | None = None,
    K: np.ndarray = LINEMOD_K,
    image_size: tuple[int, int] | None = None,
    allow_missing_masks: bool = False,
) -> list[FrameRecord]:
    """Records of ``root/name/{split}.txt`` (one object per image).

    Args:
        root: the LINEMOD folder (holding one folder per object).
        model: the object (class index, control points); default :func:`linemod_object` with cls 0.
            The label's own class field is ignored: the image shows this object.
        K: intrinsics (LINEMOD's by default; the layout does not store them).
        image_size: (width, height) the labels are normalised by; None reads each image's header.
        allow_missing_masks: False (default): a frame without its mask file is a FileNotFoundError
            naming the first missing mask and how many are missing. True: such frames get
            ``mask_path=None`` (no background replacement or pasting for them) and their number
            is logged as a warning.
    """
    root = Path(root)
    _require_dir(root, "LINEMOD root")
    model = model if model is not None else linemod_object(root, name)
    mask_dir = root / name / "mask"
    images = _list_images(root, name, split)
    records, missing = [], []
    for image_path in images:
        label_path = image_path.parent.parent / "labels" / f"{image_path.stem}.txt"
        size = image_size or read_image_size(image_path)
        mask_path = mask_dir / f"{mask_name(image_path.stem)}.png"
        if not mask_path.is_file():
            missing.append(mask_path)
        rows, lines = read_label_lines(label_path)
        objects = [
            ObjectRecord(model.cls, model.obj_id, _pixels(row, size),
                         mask_path=str(mask_path) if mask_path.is_file() else None,
                         control_points=model.control_points, label=(str(label_path), line))
            for row, line in zip(rows, lines)
        ]
        records.append(FrameRecord(str(image_path), np.asarray(K, dtype=np.float64), size, objects,
                                   scene_id=model.obj_id, im_id=_frame_id(image_path)))
    if missing:
        what = f"{len(missing)} of {len(images)} frames of {root / name / f'{split}.txt'} have no mask"
        if not allow_missing_masks:
            raise FileNotFoundError(f"{what} (first: {missing[0]}); give allow_missing_masks=True "
                                    f"to use them without mask (no background replacement)\n{LAYOUT_HELP}")
        log.warning("%s (first: %s): used without mask (no background replacement)", what, missing[0])
    return records


def read_occlusion(
    root: str | Path,
    models: dict[int, ObjectModel],
    folder: str = "benchvise",
    split: str = "test_occlusion",
    labels: str = "labels_occlusion",
    order: tuple[int, ...] = OCCLUSION_ORDER,
    K: np.ndarray = LINEMOD_K,
    image_size: tuple[int, int] | None = None,
    scene_id: int | None = None,
) -> list[FrameRecord]:
    """Records of the Occlusion split: ``root/folder/{split}.txt`` with labels in ``labels/``.

    ``models`` maps the label files' class field to the object; objects of other classes are left
    out (Occlusion labels only the 8 Occlusion objects). Points are reordered with
    ``fixed = stored[order]``. No masks (the layout has none for these frames). ``scene_id``: the BOP
    scene of the frames (their BOP CSV rows); None: the LINEMOD id of ``folder`` (benchvise → 2, the
    scene of BOP's lmo), 0 for a folder of another name.
    """
    scene_id = LINEMOD_BOP_IDS.get(folder, 0) if scene_id is None else int(scene_id)
    root = Path(root)
    _require_dir(root, "LINEMOD root")
    index = list(order)
    records = []
    for image_path in _list_images(root, folder, split):
        label_path = image_path.parent.parent / labels / f"{image_path.stem}.txt"
        size = image_size or read_image_size(image_path)
        objects = []
        for row, line in zip(*read_label_lines(label_path)):
            stored_cls = int(row[0])
            if stored_cls in models:
                m = models[stored_cls]
                points = _pixels(row, size)[index]
                objects.append(ObjectRecord(m.cls, m.obj_id, points, control_points=m.control_points,
                                            label=(str(label_path), line)))
        records.append(FrameRecord(str(image_path), np.asarray(K, dtype=np.float64), size, objects,
                                   scene_id=scene_id, im_id=_frame_id(image_path)))
    return records


def _pixels(row: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(9,2) pixels of a label row normalised by ``size`` (width, height)."""
    return label_points(row) * np.array(size, dtype=np.float64)


def _frame_id(path: Path) -> int:
    digits = "".join(ch for ch in path.stem if ch.isdigit())
    return int(digits) if digits else 0


def scaled_camera(image_size: tuple[int, int]) -> np.ndarray:
    """LINEMOD_K scaled from 640×480 to ``image_size`` (width, height)."""
    sx = image_size[0] / LINEMOD_IMAGE_SIZE[0]
    sy = image_size[1] / LINEMOD_IMAGE_SIZE[1]
    return np.diag([sx, sy, 1.0]) @ LINEMOD_K


def label_line(cls: int, points: np.ndarray, image_size: tuple[int, int], order=None) -> str:
    """A singleshotpose label line: class, 9 points and the corner box ranges, normalised by the image size."""
    width, height = image_size
    norm = points / np.array([width, height])
    lo, hi = norm[1:].min(axis=0), norm[1:].max(axis=0)
    stored = norm if order is None else _to_stored_order(norm, order)
    values = list(stored.reshape(-1)) + [hi[0] - lo[0], hi[1] - lo[1]]
    return f"{cls} " + " ".join(f"{v:.6f}" for v in values)


def _to_stored_order(fixed: np.ndarray, order) -> np.ndarray:
    stored = np.empty_like(fixed)
    stored[list(order)] = fixed
    return stored
