"""Where a prediction model comes from: a checkpoint, darknet weights + the ``model/`` and ``objects``
configs, or an ONNX file with its ``model.json``; and the export of a network with its metadata."""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from singleshot6d.core.errors import ConfigError
from singleshot6d.model.checkpoint import ModelSpec, ObjectInfo, Checkpoint, build_net
from singleshot6d.model.runs import resolve_checkpoint
from singleshot6d.data.bop import bop_object_models
from singleshot6d.data.linemod import LINEMOD_BOP_IDS, linemod_object
from singleshot6d.data.meshes import get_mesh, is_builtin
from singleshot6d.predict.backends import make_backend
from singleshot6d.predict.export import export_onnx
from singleshot6d.geometry import control_points
from singleshot6d.model import load_darknet_weights
from singleshot6d.predict.writers import write_new

log = logging.getLogger(__name__)


def spec_sidecar(onnx_path: str | Path) -> Path:
    """Where the metadata of an exported ONNX model lives: ``model.onnx`` → ``model.json``."""
    return Path(onnx_path).with_suffix(".json")


def objects_from_config(objects: Sequence[dict], mesh_scale: float = 1.0,
                        meshes_from: str | Path | None = None) -> list[ObjectInfo]:
    """Class metadata from ``object/`` configs (class index = position in the list).

    Control points come from, in this order: an explicit ``control_points`` (9,3) list (metres), the
    ``mesh`` file (coordinates × ``mesh_scale`` → metres), the dataset ``meshes_from`` (a LINEMOD
    folder with ``<name>/<name>.ply``, or a BOP dataset with ``models/obj_XXXXXX.ply`` in mm, chosen
    by ``obj_id``), the built-in mesh of ``name``. Raises ValueError naming the object when none is
    available.
    """
    infos = []
    for cls, obj in enumerate(objects):
        name = str(obj["name"])
        obj_id = int(obj.get("obj_id") or 0)
        if obj.get("control_points") is not None:
            points = np.asarray(obj["control_points"], dtype=np.float64)
            if points.shape != (9, 3) or not np.isfinite(points).all():
                raise ValueError(f"object {name}: control_points must be 9×3 finite numbers (metres), "
                                 f"got shape {points.shape}")
        elif obj.get("mesh"):
            points = control_points(get_mesh(str(obj["mesh"]), scale=mesh_scale).vertices)
        elif meshes_from:
            root = Path(meshes_from)
            if (root / "models" / "models_info.json").is_file():
                obj_id = obj_id or LINEMOD_BOP_IDS.get(name, 0)
                if not obj_id:
                    raise ValueError(f"object {name}: set object.obj_id to find its mesh in the BOP dataset {root}")
                points = bop_object_models(root, {obj_id: cls})[cls].control_points
            else:
                points = linemod_object(root, name, cls, obj_id=obj_id or None).control_points
        elif is_builtin(name):
            points = control_points(get_mesh(name).vertices)
        else:
            raise ValueError(
                f"object {name}: no mesh to take the control points from; give object.mesh=<file.ply> "
                f"(metres; mm files also mesh_scale=0.001), meshes_from=<LINEMOD or BOP dataset folder>, "
                f"or object.control_points (9×3, metres)")
        infos.append(ObjectInfo(cls, name, points, obj_id))
    return infos


def load_darknet_model(path: str | Path, net_cfg: dict, objects: list[ObjectInfo]) -> tuple[torch.nn.Module, ModelSpec]:
    """A :class:`YoloPose` from a ``model/`` config loaded with a complete darknet ``.weights`` file.

    Raises ValueError when the file holds only a trunk (fewer layers than the model).
    """
    cfg = {k: v for k, v in net_cfg.items() if k != "init_weights"}
    net = build_net(cfg, len(objects))
    report = load_darknet_weights(net, path)
    if not report.complete:
        raise ValueError(f"{path} holds only {report.layers_loaded} of {report.layers_total} layers (a trunk "
                         f"such as darknet19_448.conv.23?); prediction needs a trained full model")
    anchors = net_cfg.get("anchors")
    anchors = [tuple(map(float, a)) for a in anchors] if isinstance(anchors, (list, tuple)) else []
    return net.eval(), ModelSpec(len(objects), net.num_anchors, net.width, objects, anchors)


def onnx_spec(path: str | Path, runner, objects: list[ObjectInfo] | None) -> ModelSpec:
    """Metadata of an ONNX model: its sidecar ``.json`` (written by ``export=onnx``) if present, else the
    ``objects`` from the config checked against the class/anchor counts stored in the ONNX file."""
    sidecar = spec_sidecar(path)
    if sidecar.is_file():
        spec = ModelSpec.from_dict(json.loads(sidecar.read_text()), source=str(sidecar))
    elif objects is None:
        raise ValueError(f"{path}: no metadata file {sidecar.name} beside it; give object=/objects= for its classes")
    else:
        spec = ModelSpec(len(objects), runner.num_anchors or 1, runner.width or 1.0, objects)
    for key in ("num_classes", "num_anchors"):
        stored = getattr(runner, key, None)
        if stored is not None and stored != getattr(spec, key):
            raise ValueError(f"{path}: the ONNX model has {key}={stored} but its metadata/config says "
                             f"{getattr(spec, key)}")
    return spec


def load_model(source, threads: int | None = None) -> tuple[torch.nn.Module | None, ModelSpec, object | None, str | None]:
    """``(net, spec, onnx_runner, model_file)`` of a :class:`~singleshot6d.predict.settings.ModelSource`:
    exactly one of its checkpoint (``last`` / ``best`` resolved), darknet weights or ONNX file. ``net``
    is None for ONNX; ``model_file`` (what the int8 and ONNX caches are keyed by) is the checkpoint or
    weights file, None for ONNX."""
    given = [k for k in ("ckpt_path", "weights", "onnx") if getattr(source, k)]
    if len(given) != 1:
        raise ConfigError("predict.py needs exactly one of ckpt_path=<file.ckpt>, weights=<file.weights> "
                         f"(with object=/model=) or onnx=<file.onnx>; got {given or 'none'}")
    if source.ckpt_path:
        path = resolve_checkpoint(source.ckpt_path, source.search_dir)
        checkpoint = Checkpoint(path)
        spec = checkpoint.spec()  # first: names a file that is no PoseModule checkpoint
        return checkpoint.network(), spec, None, path
    objects = lambda: objects_from_config(source.objects, source.mesh_scale, source.meshes_from)  # noqa: E731
    if source.weights:
        net, spec = load_darknet_model(source.weights, source.net, objects())
        return net, spec, None, source.weights
    runner = make_backend(onnx=source.onnx, threads=threads)
    sidecar = spec_sidecar(source.onnx).is_file()
    return None, onnx_spec(source.onnx, runner, None if sidecar else objects()), runner, None


def export_model(net: torch.nn.Module, spec: ModelSpec, out_dir: str | Path, input_size: int) -> Path:
    """Write ``model.onnx`` (checked against PyTorch by :func:`singleshot6d.predict.export.export_onnx`) and its
    metadata ``model.json`` (classes, names, control points) into ``out_dir``; returns the ONNX path."""
    path = Path(out_dir) / "model.onnx"
    for p in (path, spec_sidecar(path)):
        if p.exists():
            raise FileExistsError(f"{p} exists; every run writes into a new Hydra run directory")
    spec = ModelSpec(spec.num_classes, spec.num_anchors, spec.width, spec.objects, spec.anchors, input_size)
    diff = export_onnx(net, path, sample_size=input_size, check_sizes=((1, input_size, input_size),))
    write_new(spec_sidecar(path), json.dumps(spec.to_dict(), indent=1))
    log.info("wrote %s and %s (max |onnxruntime - torch| = %.3g)", path, spec_sidecar(path).name, diff)
    return path
