"""Extra training views of a dataset's own object, rendered from the mesh the dataset ships.

LINEMOD and BOP come with each object's mesh. :func:`ensure_mesh_views` puts it to work for training
(the BOP-PBR idea, made automatic from a labelled folder):

1. the ground-truth poses of the training records (stored, or by PnP from the 9 labelled points);
2. vertex colours baked from the labelled photos when the mesh has none (:mod:`.bake`);
3. the pose distribution of the labels (:func:`.pose_prior.estimate_pose_ranges`);
4. ``num_views`` renders with the real data's camera and image size, over random backgrounds, written
   by the synthetic generator (:func:`.synthesize.synthesize`) in the LINEMOD layout under
   ``<out>/render/linemod/<name>/`` (and the BOP layout beside it).

``<out>/mesh_views.json`` records the settings and is written last. A folder whose manifest has other
settings is an error naming the folder and the differences (nothing is overwritten); so is a non-empty
folder without one (an interrupted run). :meth:`MeshViews.records` reads the views back as records to
mix with the real photos (:func:`views_for_mix` sizes them for a mixing fraction).
"""
from __future__ import annotations

import hashlib
import json
import logging
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from singleshot6d.data.bake import bake_vertex_colors, frames_from_records, has_colors, record_poses
from singleshot6d.data.linemod import linemod_object, read_linemod
from singleshot6d.data.pose_prior import estimate_pose_ranges
from singleshot6d.data.sample import FrameRecord
from singleshot6d.data.cache import cached_manifest
from singleshot6d.data.synthesize import synthesize
from singleshot6d.data.poses import PoseRanges, pose_ranges
from singleshot6d.geometry import LINEMOD_K, Mesh, ObjectModel, diameter, load_mesh

log = logging.getLogger(__name__)

MANIFEST = "mesh_views.json"
MANIFEST_FORMAT = "singleshot6d-mesh-views/1"
#: Photos the colours are baked from at most (evenly spaced over the training records).
BAKE_FRAMES = 60


@dataclass
class MeshViews:
    """Rendered views of one object: ``folder`` the cache, ``linemod_root`` the LINEMOD root holding
    ``<name>/{JPEGImages,labels,mask,<name>.ply,train.txt}``, the camera ``K`` (3,3) px and
    ``image_size`` (width, height) of the real data, ``num_views``, whether the colours were ``baked``,
    and the ``pose_ranges`` the poses were drawn from."""

    folder: Path
    linemod_root: Path
    name: str
    K: np.ndarray
    image_size: tuple[int, int]
    num_views: int
    baked: bool
    pose_ranges: PoseRanges

    def records(self, model: ObjectModel | None = None) -> list[FrameRecord]:
        """The views as LINEMOD records (split ``train``) read with their camera; ``model``: the object as
        the real records have it (class index, obj_id; the mesh, hence the control points, is the same),
        default the rendered folder's own."""
        return read_linemod(self.linemod_root, self.name, "train", model=model, K=self.K, image_size=self.image_size)


def views_for_mix(num_real: int, mix: float) -> int:
    """How many rendered views make ``mix`` (in [0, 1)) of a training set with ``num_real`` photos:
    ``round(num_real · mix / (1 − mix))`` (mix 0.5: as many views as photos)."""
    if not 0.0 <= mix < 1.0:
        raise ValueError(f"the share of rendered views must be in [0, 1), got {mix}")
    return int(round(num_real * mix / (1.0 - mix)))


def ensure_linemod_mesh_views(root: str | Path, name: str, out: str | Path, num_views: int,
                              K: np.ndarray = LINEMOD_K, split: str = "train", **kwargs) -> MeshViews:
    """:func:`ensure_mesh_views` for a LINEMOD-layout object folder ``root/name`` (``name.ply`` in metres,
    the labels of ``split``.txt, read with camera ``K``); keyword arguments as :func:`ensure_mesh_views`."""
    model = linemod_object(root, name)
    records = read_linemod(root, name, split, model=model, K=K, allow_missing_masks=True)
    return ensure_mesh_views(out, name, Path(root) / name / f"{name}.ply", records, num_views, **kwargs)


def ensure_mesh_views(
    out: str | Path,
    name: str,
    mesh_path: str | Path,
    records: Sequence[FrameRecord],
    num_views: int,
    mesh_scale: float = 1.0,
    obj_id: int | None = None,
    seed: int = 0,
    backgrounds: str | Path | None = None,
    bake_frames: int = BAKE_FRAMES,
    jpeg_quality: int = 95,
    progress: bool = True,
) -> MeshViews:
    """Render ``num_views`` training views of object ``name`` into ``out`` once, and reuse them after.

    Args:
        mesh_path: the object's mesh file; coordinates × ``mesh_scale`` are metres (BOP: 0.001).
        records: the labelled training records (the first object of each, or the one with ``obj_id``):
            their poses give the pose distribution and, for a mesh without vertex colours
            (:func:`.bake.has_colors`), the photos the colours are baked from (``bake_frames`` at most).
            Their most common camera and image size are those of the views.
        seed: the renders' seed; ``backgrounds``: a folder of background photos (default: the
            generator's package photos and textures).
    Returns the :class:`MeshViews`. Raises ValueError when ``out`` holds views made with other settings,
    FileExistsError when ``out`` is not empty but has no manifest.
    """
    out = Path(out)
    mesh_path = Path(mesh_path)
    mesh = load_mesh(mesh_path, scale=mesh_scale)
    chosen = [r for r in records if any(obj_id is None or o.obj_id == obj_id for o in r.objects)]
    poses = record_poses(chosen, obj_id)
    posed = [(r, p) for r, p in zip(chosen, poses) if p is not None]
    if not posed:
        raise ValueError(f"no training record of {name!r} has a pose (stored or by PnP): nothing to render views like")
    K, image_size = _camera_of([r for r, _ in posed])
    prior = estimate_pose_ranges(np.stack([p[0] for _, p in posed]), np.stack([p[1] for _, p in posed]), K,
                                 image_size, diameter(mesh.vertices))
    bake = not has_colors(mesh)
    settings = {  # what the cache is keyed on: the mesh and labels by content, so a moved dataset matches
        "name": name, "mesh_sha256": _sha256(mesh_path), "mesh_scale": mesh_scale,
        "labels_sha256": _labels_digest([r for r, _ in posed], obj_id), "obj_id": obj_id, "num_views": int(num_views),
        "seed": seed, "backgrounds": str(Path(backgrounds).resolve()) if backgrounds else None,
        "bake_frames": bake_frames if bake else None, "jpeg_quality": jpeg_quality,
        "K": K.tolist(), "image_size": list(image_size),
    }
    derived = {"mesh": str(mesh_path.resolve()), "baked": bake, "pose_ranges": prior.settings()}  # recorded only
    views = _cached(out, settings)
    if views is not None:
        return views
    if bake:
        mesh = _baked_mesh(mesh, [r for r, _ in posed], obj_id, bake_frames, progress)
    mesh_file = out / "mesh" / f"{name}.ply"
    _write_mesh(mesh, mesh_file)
    synthesize(out / "render", objects=(), num_train=num_views, num_test=0, seed=seed, image_size=image_size,
               backgrounds=backgrounds, meshes={name: str(mesh_file)}, pose_ranges=prior, jpeg_quality=jpeg_quality,
               camera=K, progress=progress)
    manifest = {"format": MANIFEST_FORMAT, "settings": settings, **derived}
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1))
    log.info("rendered %d views of %s into %s (%s colours, poses like %d labels)", num_views, name, out,
             "baked" if bake else "the mesh's", len(posed))
    return _views(out, manifest)


def _cached(out: Path, settings: dict) -> MeshViews | None:
    """The views in ``out`` when its manifest has ``settings``; None when ``out`` is empty or missing."""
    manifest = cached_manifest(out, MANIFEST, MANIFEST_FORMAT, settings, "mesh-view cache")
    return None if manifest is None else _views(out, manifest)


def _views(out: Path, manifest: dict) -> MeshViews:
    s = manifest["settings"]
    return MeshViews(out, out / "render" / "linemod", s["name"], np.array(s["K"], dtype=np.float64),
                     tuple(s["image_size"]), s["num_views"], manifest["baked"], pose_ranges(manifest["pose_ranges"]))


def _camera_of(records: Sequence[FrameRecord]) -> tuple[np.ndarray, tuple[int, int]]:
    """The most common camera (3,3) and image size (width, height) of records (logged when they vary)."""
    cams = Counter((tuple(np.round(np.asarray(r.K, dtype=np.float64).ravel(), 9)), tuple(int(s) for s in r.size))
                   for r in records)
    (k, size), count = cams.most_common(1)[0]
    if count < len(records):
        log.warning("the training records have %d cameras/image sizes; the views use the most common one "
                    "(%d of %d records)", len(cams), count, len(records))
    return np.array(k, dtype=np.float64).reshape(3, 3), size


def _baked_mesh(mesh: Mesh, records, obj_id, bake_frames: int, progress: bool) -> Mesh:
    total = min(len(records), bake_frames)
    frames = tqdm(frames_from_records(records, obj_id, bake_frames), total=total, desc="bake colours",
                  unit="img", disable=not progress)
    baked = bake_vertex_colors(mesh.vertices, mesh.faces, frames)
    log.info("baked vertex colours from %d photos: %.0f %% of the vertices seen", total, 100 * baked.seen_fraction)
    return Mesh(mesh.vertices, mesh.faces, mesh.path, baked.colors)


def _write_mesh(mesh: Mesh, path: Path) -> None:
    import trimesh

    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_colors=mesh.colors, process=False).export(path)


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _labels_digest(records: Sequence[FrameRecord], obj_id: int | None) -> str:
    """A digest of the records' image paths and labelled points (what the poses and colours come from)."""
    h = hashlib.sha256()
    for r in records:
        obj = next(o for o in r.objects if obj_id is None or o.obj_id == obj_id)
        h.update(Path(r.image_path).name.encode())
        h.update(np.round(np.asarray(obj.points, dtype=np.float64), 6).tobytes())
    return h.hexdigest()
