"""What a task says when its data is missing: the expected layout of each real-data config and the
synthetic alternative, raised before anything is built."""
from __future__ import annotations

from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from singleshot6d.data.meshes import available_objects, is_builtin

#: Shown when a real-data config finds no data (keyed by the `data=` choice).
DATA_HELP = {
    "linemod": (
        "LINEMOD in the singleshotpose layout (the paper's preprocessed download, docs/data.md):\n"
        "  <root>/<object>/JPEGImages/000123.jpg, labels/000123.txt (21 numbers a line), mask/0123.png,\n"
        "  <object>.ply (metres), train.txt, test.txt\n"
        "Pass its folder: data.root=/path/to/LINEMOD (and object=cat or object=custom object.name=…)."
    ),
    "occlusion": (
        "LINEMOD-Occlusion in the singleshotpose layout: <root>/<object>/ as for LINEMOD, the Occlusion\n"
        "frames in <root>/benchvise/labels_occlusion/ and test_occlusion.txt.\n"
        "Pass its folder: data.root=/path/to/LINEMOD.\n"
        "Without it, experiment=occlusion_synthetic runs the same multi-object pipeline on rendered scenes\n"
        "of the 4 built-in objects."
    ),
    "bop": (
        "A BOP dataset (lm, lmo, train_pbr or your own, docs/data.md): <root>/models/obj_000001.ply (mm),\n"
        "models/models_info.json, <root>/<split>/<scene>/rgb/, scene_camera.json, scene_gt.json, ...\n"
        "Pass its folder: data.root=/path/to/lm (and object=… with its obj_id)."
    ),
}
SYNTHETIC_HINT = (
    "No real data? `python train.py` trains on a synthetic dataset of a built-in object that it renders "
    "itself (data=synthetic, object=builtin_duck | builtin_drill | builtin_bracket | builtin_camera)."
)


def check_data(cfg: DictConfig) -> None:
    """Raise FileNotFoundError with the expected layout when a real-data config has no data folder,
    when a LINEMOD-layout config names an object without a folder there (one line, the folders that
    are there), or when a synthetic config names an object that has neither a built-in nor a given mesh."""
    choice = _choice("data")
    root = cfg.data.get("root") if "root" in cfg.data else None
    if cfg.data.get("layout") == "synthetic":
        _check_synthetic_objects(cfg.data)
    if choice not in DATA_HELP:
        return
    if not root or not Path(str(root)).is_dir():
        what = "no data folder given (data.root=null)" if not root else f"data folder not found: {root}"
        raise FileNotFoundError(f"data={choice}: {what}.\n{DATA_HELP[choice]}\n{SYNTHETIC_HINT}")
    if cfg.data.get("layout") == "linemod":
        _check_object_folders(Path(str(root)), list(cfg.data.get("objects") or []))


def _check_object_folders(root: Path, names: list[str]) -> None:
    """One line naming the first object without a folder under ``root`` and the folders that are there."""
    for name in names:
        if not (root / name).is_dir():
            there = sorted(p.name for p in root.iterdir() if p.is_dir())
            raise FileNotFoundError(f"object {name!r} has no folder under data.root={root}; "
                                    f"folders there: {', '.join(there) or 'none'}")


def _check_synthetic_objects(data: DictConfig) -> None:
    meshes = (data.get("synthetic") or {}).get("meshes") or {}
    for name in data.get("objects") or []:
        if is_builtin(name) or meshes.get(name):
            continue
        raise FileNotFoundError(
            f"object {name!r} has no built-in mesh, so data=synthetic cannot render it "
            f"(built-in: {', '.join(available_objects())}, shape_<n>).\n"
            f"Real data: python train.py object={name} data=linemod data.root=/path/to/LINEMOD\n"
            f"{DATA_HELP['linemod']}\n"
            f"A synthetic stand-in from its CAD model: python train.py object={name} object.mesh=/path/to/{name}.ply "
            "(object.mesh in metres; data.synthetic.mesh_scale=0.001 for millimetres)."
        )


def _choice(group: str) -> str | None:
    if not HydraConfig.initialized():
        return None
    return HydraConfig.get().runtime.choices.get(group)
