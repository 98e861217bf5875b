"""The config resolvers (``${s6d.…:}``), registered on import. Light: it imports omegaconf only, so the
entry points register them before Hydra composes anything (``--help`` included).

``s6d.cwd`` is the working directory of the command. ``paths.root_dir`` uses it instead of
``${hydra:runtime.cwd}``, which Hydra cannot resolve when a multirun builds ``hydra.sweep.dir``
(its HydraConfig is set per job, after the sweep folder exists). The jobs do not change directory
(``hydra.job.chdir=false``), so both give the same folder inside a job.
"""
from __future__ import annotations

import os

from omegaconf import OmegaConf


# The `objects` list (object/ configs) is the one place objects are described; the data configs
# derive PoseDataModule's per-name arguments from it with these resolvers.
def _names(objects) -> list[str]:
    return [str(o["name"]) for o in objects]


def _by_name(objects, field: str) -> dict:
    """{name: o[field]} for the objects whose field is set."""
    return {str(o["name"]): o[field] for o in objects if o.get(field) is not None}


def _where(objects, field: str) -> list[str]:
    """Names of the objects whose boolean ``field`` is true."""
    return [str(o["name"]) for o in objects if o.get(field)]


def _obj_ids(objects) -> list[int] | None:
    """BOP ids of the objects, or None (the datamodule derives them from the names) if any is unset (0)."""
    ids = [int(o.get("obj_id") or 0) for o in objects]
    return ids if all(ids) else None


def _positions(objects) -> list[int]:
    """Class index of each object: its position in the list."""
    return list(range(len(objects)))


def _slug(objects) -> str:
    return "-".join(_names(objects))


def _synthetic_root(data_dir: str, objects, synthetic) -> str:
    """The cache folder of a synthetic dataset under ``data_dir``/synthetic, named by its objects and the
    ``data.synthetic`` settings that matter most, e.g.
    ``duck_320x240_train1500_test200_seed0_multi0_span65-120_elev5-85_inplane45`` (the datamodule
    refuses a folder made with other settings)."""
    (width, height), pose = synthetic["image_size"], synthetic["pose"]
    (span_lo, span_hi), (elev_lo, elev_hi) = pose["span_px"], pose["elevation_deg"]
    return (f"{data_dir}/synthetic/{_slug(objects)}_{width}x{height}_train{synthetic['num_train']}"
            f"_test{synthetic['num_test']}_seed{synthetic['seed']}_multi{synthetic['multi_object']}"
            f"_span{span_lo}-{span_hi}_elev{elev_lo}-{elev_hi}_inplane{pose['inplane_deg']}")


def _cwd() -> str:
    return os.getcwd()


def _as_node(fn):
    """Containers as OmegaConf nodes (OmegaConf.resolve cannot store a plain list or dict)."""
    def wrapped(*args):
        value = fn(*args)
        return OmegaConf.create(value) if isinstance(value, (list, dict)) else value
    return wrapped


RESOLVERS = {"s6d.names": _names, "s6d.by_name": _by_name, "s6d.where": _where, "s6d.obj_ids": _obj_ids,
             "s6d.positions": _positions, "s6d.synthetic_root": _synthetic_root, "s6d.cwd": _cwd}
for _name, _fn in RESOLVERS.items():
    if not OmegaConf.has_resolver(_name):
        OmegaConf.register_new_resolver(_name, _as_node(_fn))
