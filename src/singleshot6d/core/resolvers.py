"""The config resolvers (``${s6d.…:}``), registered on import. Light: it imports omegaconf and
core.families only, so the entry points register them before Hydra composes anything (``--help``
included).

``s6d.cwd`` is the working directory of the command. ``paths.root_dir`` uses it instead of
``${hydra:runtime.cwd}``, which Hydra cannot resolve when a multirun builds ``hydra.sweep.dir``
(its HydraConfig is set per job, after the sweep folder exists). The jobs do not change directory
(``hydra.job.chdir=false``), so both give the same folder inside a job.
"""
from __future__ import annotations

import hashlib
import os

from omegaconf import OmegaConf

from singleshot6d.core.families import is_symmetric_builtin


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


def _config_error(message: str) -> ValueError:
    """A ValueError marked as the user's config error: the entry points print it as one line
    (``singleshot6d_input_error``, :func:`singleshot6d.core.errors.as_input_error`; this module imports
    nothing of the package)."""
    error = ValueError(message)
    error.singleshot6d_input_error = True
    return error


#: The keys of an object config (conf/object/custom.yaml) that an entry of ``custom_objects`` may set.
OBJECT_KEYS = ("name", "obj_id", "diameter", "symmetric", "mesh")


def _custom_objects(entries) -> list[dict]:
    """The object configs of ``custom_objects`` (conf/objects/custom.yaml): each entry a folder name or a
    mapping with ``name`` and any of :data:`OBJECT_KEYS`. Class index = position; ``obj_id`` = position
    + 1 unless given; ``diameter`` (m) null (from the mesh), ``symmetric`` false unless given. At least
    two objects (one is ``experiment=custom_cpu``); a bad entry is a one-line config error (:func:`_config_error`)."""
    if isinstance(entries, str) or not hasattr(entries, "__len__"):
        raise _config_error(f"custom_objects={entries}: a list of the object folders under data.root, "
                          "e.g. 'custom_objects=[mug,drill,box]'")
    out = []
    for position, entry in enumerate(entries):
        given = {"name": entry} if isinstance(entry, str) else dict(entry) if hasattr(entry, "keys") else None
        if given is None or not isinstance(given.get("name"), str) or not given["name"]:
            raise _config_error(f"custom_objects entry {position} ({entry}): a folder name or a mapping with a "
                              "name, e.g. {name: box, symmetric: true}")
        unknown = sorted(set(given) - set(OBJECT_KEYS))
        if unknown:
            raise _config_error(f"custom_objects entry {given['name']!r}: unknown key {unknown[0]!r} "
                              f"(an object takes {', '.join(OBJECT_KEYS)})")
        out.append({"name": given["name"], "obj_id": given.get("obj_id") or position + 1,
                    "diameter": given.get("diameter"), "symmetric": bool(given.get("symmetric", False)),
                    "mesh": given.get("mesh")})
    names = _names(out)
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise _config_error(f"custom_objects names {repeated[0]!r} more than once: one folder per object")
    if len(out) < 2:
        one = names[0] if names else "OBJ"
        raise _config_error(f"custom_objects={names}: a model of one object is experiment=custom_cpu "
                          f"object.name={one} data.root=…; custom_objects takes two or more")
    return out


#: Most object names a synthetic cache folder's name lists; a longer set is named by its first and last
#: names, its size and a hash of all names.
SLUG_NAMES = 6


def _slug(objects) -> str:
    names = _names(objects)
    if len(names) <= SLUG_NAMES:
        return "-".join(names)
    digest = hashlib.sha1("-".join(names).encode()).hexdigest()[:8]
    return f"{names[0]}-to-{names[-1]}-{len(names)}objects-{digest}"


def _with_shapes(objects, families) -> list:
    """``objects`` followed by the random built-ins ``families`` names, ``{family: count}`` (e.g.
    ``{shape: 60, form: 160}`` → ``shape_0`` … ``shape_59``, ``form_0`` … ``form_159``), one object
    config each (``symmetric`` as :func:`singleshot6d.core.families.is_symmetric_builtin` says)."""
    out = [dict(o) for o in objects]
    for family, count in dict(families).items():
        for n in range(int(count)):
            name = f"{family}_{n}"
            out.append({"name": name, "obj_id": 0, "diameter": None, "symmetric": is_symmetric_builtin(name),
                        "mesh": None})
    return out


#: Number of the synthetic generator's output format (``singleshot6d.data.synthesize.MANIFEST_FORMAT`` is
#: made from it; it changes when the same settings render other files, such as another frame numbering).
#: It ends the cache folder's name, so a folder rendered in another format is left as it is.
SYNTHETIC_FORMAT = 2


def _synthetic_root(data_dir: str, objects, synthetic) -> str:
    """The cache folder of a synthetic dataset under ``data_dir``/synthetic, named by its objects, the
    ``data.synthetic`` settings that matter most and :data:`SYNTHETIC_FORMAT`, e.g.
    ``duck_320x240_train1500_test200_seed0_multi0_span65-120_elev5-85_inplane45_v2`` (``_cam<fx>-<fy>-<cx>-<cy>``
    before the ``_v2`` when ``camera`` is given; more than :data:`SLUG_NAMES` objects are named by
    :func:`_slug`'s digest; the datamodule refuses a folder made with other settings)."""
    (width, height), pose = synthetic["image_size"], synthetic["pose"]
    (span_lo, span_hi), (elev_lo, elev_hi) = pose["span_px"], pose["elevation_deg"]
    camera = synthetic.get("camera")
    return (f"{data_dir}/synthetic/{_slug(objects)}_{width}x{height}_train{synthetic['num_train']}"
            f"_test{synthetic['num_test']}_seed{synthetic['seed']}_multi{synthetic['multi_object']}"
            f"_span{span_lo}-{span_hi}_elev{elev_lo}-{elev_hi}_inplane{pose['inplane_deg']}"
            + ("" if camera is None else "_cam" + "-".join(f"{float(v):g}" for v in camera))
            + f"_v{SYNTHETIC_FORMAT}")


def _cwd() -> str:
    return os.getcwd()


def _as_node(fn):
    """Containers as OmegaConf nodes (OmegaConf.resolve cannot store a plain list or dict)."""
    def wrapped(*args):
        value = fn(*args)
        return OmegaConf.create(value) if isinstance(value, (list, dict)) else value
    return wrapped


RESOLVERS = {"s6d.names": _names, "s6d.by_name": _by_name, "s6d.where": _where, "s6d.obj_ids": _obj_ids,
             "s6d.positions": _positions, "s6d.custom_objects": _custom_objects, "s6d.with_shapes": _with_shapes,
             "s6d.synthetic_root": _synthetic_root, "s6d.cwd": _cwd}
for _name, _fn in RESOLVERS.items():
    if not OmegaConf.has_resolver(_name):
        OmegaConf.register_new_resolver(_name, _as_node(_fn))
