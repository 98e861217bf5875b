"""Built-in asymmetric procedural objects (trimesh primitives) and meshes of installed packages.

Besides the named objects there are two families of random ones, the many shapes the pose-pretrained
trunk is trained on (docs/training.md):

* ``shape_<n>`` (:func:`random_shape_parts`): 3–6 primitives of random kinds, sizes, places and
  colours around a box body, 5–25 cm across;
* ``form_<n>`` (:func:`random_form_parts`): objects of widely varied proportions, 3–30 cm across, of
  five kinds taken in turn (:data:`~singleshot6d.core.families.FORM_KINDS`: flat, long, round,
  rotationally symmetric, with thin parts), painted with stripes, checks or blotches fine enough to
  be seen (the parts are subdivided).
  Every fifth one (``n % 5 == 3``) is symmetric about its z axis
  (:func:`singleshot6d.core.families.is_symmetric_builtin`).

Both are built from boxes, cylinders, cones and ellipsoids only.

Every named built-in is 8–15 cm across, in metres, origin at the centre of its axis-aligned box (as LINEMOD
models), with per-vertex colours so the renderer shades and "textures" it. None of them has a proper
rotational symmetry, so every pose is identifiable from the image (of the random families, only the
symmetric ``form_<n>`` have one).
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from singleshot6d.core.families import FORM_NAME, SHAPE_NAME, form_kind
from singleshot6d.geometry import Mesh, load_mesh, rotation_matrix

Part = tuple  # (trimesh.Trimesh, colour) of one primitive: (r, g, b), or (N,3) one per vertex


def _box(size, centre, colour, rot=None):
    import trimesh

    m = trimesh.creation.box(extents=size)
    if rot is not None:
        m.apply_transform(_homogeneous(rot))
    m.apply_translation(centre)
    return m, colour


def _cylinder(radius, height, centre, colour, axis=(0, 0, 1), sections=20):
    import trimesh

    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    m.apply_transform(_homogeneous(_align_z(axis)))
    m.apply_translation(centre)
    return m, colour


def _cone(radius, height, base_centre, colour, axis=(0, 0, 1), sections=20):
    import trimesh

    m = trimesh.creation.cone(radius=radius, height=height, sections=sections)
    m.apply_transform(_homogeneous(_align_z(axis)))
    m.apply_translation(base_centre)
    return m, colour


def _ellipsoid(radii, centre, colour, subdivisions=2):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    m.apply_scale(radii)
    m.apply_translation(centre)
    return m, colour


def _homogeneous(R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    return T


def _align_z(axis) -> np.ndarray:
    """Rotation taking +z to ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ a)
    if c > 1 - 1e-12:
        return np.eye(3)
    if c < -1 + 1e-12:
        return rotation_matrix(np.array([1.0, 0.0, 0.0]), np.pi)
    return rotation_matrix(np.cross(z, a), float(np.arccos(c)))


def _bracket() -> list[Part]:
    """An L-bracket (base plate + upright) with a knob on the upright and a screw head off-centre."""
    steel, red, dark = (150, 160, 175), (200, 40, 30), (60, 60, 70)
    return [
        _box((0.11, 0.045, 0.012), (0.0, 0.0, -0.03), steel),
        _box((0.012, 0.045, 0.07), (-0.049, 0.0, 0.005), steel),
        _cylinder(0.009, 0.025, (-0.03, 0.008, 0.02), red, axis=(1, 0, 0)),
        _ellipsoid((0.012, 0.012, 0.012), (-0.012, 0.008, 0.02), red),
        _cylinder(0.007, 0.006, (0.035, -0.01, -0.021), dark),
    ]


def _duck() -> list[Part]:
    """A duck-like blob: ellipsoid body, head, beak pointing forward (+x), tail up at the back."""
    yellow, orange, black = (235, 200, 40), (240, 120, 20), (20, 20, 20)
    return [
        _ellipsoid((0.05, 0.034, 0.03), (0.0, 0.0, 0.0), yellow),
        _ellipsoid((0.022, 0.02, 0.022), (0.032, 0.0, 0.038), yellow),
        _cone(0.009, 0.022, (0.05, 0.0, 0.036), orange, axis=(1, 0, -0.15)),
        _cone(0.014, 0.03, (-0.04, 0.0, 0.01), yellow, axis=(-1, 0, 0.8)),
        _ellipsoid((0.004, 0.004, 0.004), (0.045, 0.013, 0.046), black, subdivisions=1),
        _ellipsoid((0.004, 0.004, 0.004), (0.045, -0.013, 0.046), black, subdivisions=1),
        _ellipsoid((0.02, 0.006, 0.012), (-0.005, 0.032, 0.005), orange, subdivisions=1),
    ]


def _drill() -> list[Part]:
    """A drill-like body: barrel along +x, chuck in front, tilted handle, battery at the bottom."""
    green, black, grey = (40, 150, 70), (30, 30, 30), (120, 120, 125)
    tilt = rotation_matrix(np.array([0.0, 1.0, 0.0]), np.deg2rad(-15))
    return [
        _cylinder(0.022, 0.11, (0.0, 0.0, 0.035), green, axis=(1, 0, 0)),
        _cylinder(0.012, 0.03, (0.07, 0.0, 0.035), black, axis=(1, 0, 0)),
        _cone(0.008, 0.015, (0.085, 0.0, 0.035), grey, axis=(1, 0, 0)),
        _box((0.03, 0.032, 0.075), (-0.02, 0.0, -0.005), black, rot=tilt),
        _box((0.065, 0.055, 0.025), (-0.015, 0.0, -0.05), grey),
        _box((0.012, 0.01, 0.012), (0.005, 0.0, 0.01), (220, 30, 30)),
    ]


def _camera() -> list[Part]:
    """A camera-like box with an off-centre lens, a viewfinder hump and a button on one side."""
    body, lens, silver = (45, 45, 55), (15, 15, 20), (190, 190, 200)
    return [
        _box((0.1, 0.045, 0.065), (0.0, 0.0, 0.0), body),
        _cylinder(0.022, 0.035, (0.018, 0.038, -0.005), lens, axis=(0, 1, 0)),
        _cylinder(0.017, 0.006, (0.018, 0.058, -0.005), silver, axis=(0, 1, 0)),
        _box((0.03, 0.03, 0.018), (-0.025, 0.0, 0.041), body),
        _cylinder(0.006, 0.008, (0.035, -0.008, 0.036), (200, 30, 30)),
    ]


#: Built-in procedural objects by name.
BUILTIN_OBJECTS: dict[str, Callable[[], list[Part]]] = {
    "bracket": _bracket,
    "duck": _duck,
    "drill": _drill,
    "camera": _camera,
}


def random_shape_parts(seed: int) -> list[Part]:
    """3–6 random primitives (box, cylinder, cone, ellipsoid) around a box body, 5–25 cm across in
    all, each with its own random colour: a random asymmetric object (deterministic in ``seed``)."""
    rng = np.random.default_rng([seed, 7])
    size = rng.uniform(0.05, 0.25)
    colours = rng.integers(30, 240, size=(6, 3))
    parts = [_box(tuple(rng.uniform(0.3, 1.0, 3) * size * 0.6), (0.0, 0.0, 0.0), tuple(colours[0]))]
    for i in range(1, int(rng.integers(3, 7))):
        centre = tuple(rng.uniform(-0.45, 0.45, 3) * size)
        axis = rng.normal(size=3)
        kind = rng.integers(4)
        a, b = rng.uniform(0.15, 0.5, 2) * size
        colour = tuple(colours[i])
        if kind == 0:
            parts.append(_box((a, b, rng.uniform(0.15, 0.5) * size), centre, colour,
                              rot=rotation_matrix(axis / np.linalg.norm(axis), rng.uniform(0, np.pi))))
        elif kind == 1:
            parts.append(_cylinder(a / 2, 2 * b, centre, colour, axis=axis))
        elif kind == 2:
            parts.append(_cone(a / 2, 2 * b, centre, colour, axis=axis))
        else:
            parts.append(_ellipsoid(tuple(rng.uniform(0.08, 0.3, 3) * size), centre, colour))
    return parts


#: Range of the largest side of a ``form_<n>`` (metres), drawn log-uniformly.
FORM_SIZE_M = (0.03, 0.30)


def _paint(mesh, palette: np.ndarray, rng: np.random.Generator, size: float, axial: bool) -> np.ndarray:
    """(N,3) vertex colours of ``mesh``: two colours of ``palette`` (K,3) in stripes, checks or blotches
    a few cm wide (``size`` m: the object's); ``axial``: stripes across z only (keeps a z symmetry)."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    a, b = palette[rng.choice(len(palette), size=2, replace=False)].astype(np.float64)
    freq = 2 * np.pi / (size * rng.uniform(0.08, 0.35))
    style = 0 if axial else int(rng.integers(3))
    if style == 0:  # stripes (across z when axial, else across a random direction)
        d = np.array([0.0, 0.0, 1.0]) if axial else rng.normal(size=3)
        field_ = np.sin(v @ (d / np.linalg.norm(d)) * freq + rng.uniform(0, 2 * np.pi))
    elif style == 1:  # checks
        field_ = np.prod(np.sin(v * freq + rng.uniform(0, 2 * np.pi, 3)), axis=1)
    else:  # blotches: a sum of random plane waves, thresholded
        waves = rng.normal(size=(4, 3))
        field_ = np.sin(v @ waves.T * freq + rng.uniform(0, 2 * np.pi, 4)).sum(axis=1)
    share = rng.uniform(-0.4, 0.4)  # how much of the surface is the first colour
    return np.where((field_ > share)[:, None], a, b)


def random_form_parts(seed: int) -> list[Part]:
    """A random object of the kind :func:`form_kind` (``seed``): its largest side log-uniform in
    :data:`FORM_SIZE_M`, 1–4 parts, each subdivided and painted (:func:`_paint`); deterministic in ``seed``.

    * flat: a plate or disc 3–12 % as thick as it is wide, with low parts on it;
    * long: a bar or rod 3–12 times as long as it is thick, with end and side parts;
    * round: an ellipsoid body with stubs;
    * symmetric: 2–4 coaxial cylinders and cones stacked along z (rotationally symmetric, colour bands);
    * thin: a small body with 2–4 thin rods or fins sticking out.
    """
    rng = np.random.default_rng([seed, 11])
    kind = form_kind(seed)
    size = float(np.exp(rng.uniform(*np.log(FORM_SIZE_M))))
    palette = rng.integers(20, 245, size=(4, 3))
    u = rng.uniform
    parts = []
    if kind == "flat":
        thick = size * u(0.03, 0.12)
        parts.append(_box((size, size * u(0.4, 1.0), thick), (0, 0, 0), None) if rng.random() < 0.6
                     else _cylinder(size / 2, thick, (0, 0, 0), None))
        for _ in range(int(rng.integers(1, 4))):
            h = thick * u(0.5, 2.5)
            parts.append(_box((size * u(0.1, 0.35), size * u(0.1, 0.35), h),
                              (u(-0.3, 0.3) * size, u(-0.15, 0.15) * size, (thick + h) / 2), None))
    elif kind == "long":
        thick = size / u(3, 12)
        along = rotation_matrix(np.array([0.0, 1.0, 0.0]), np.pi / 2)
        parts.append(_box((size, thick, thick * u(0.6, 1.0)), (0, 0, 0), None) if rng.random() < 0.5
                     else _cylinder(thick / 2, size, (0, 0, 0), None, axis=along[:, 2]))
        parts.append(_cone(thick * u(0.5, 1.0), size * u(0.08, 0.2), (size / 2, 0, 0), None, axis=(1, 0, 0)))
        for _ in range(int(rng.integers(0, 3))):
            parts.append(_box((thick * u(0.5, 2), thick * u(0.8, 2.5), thick * u(0.5, 1.5)),
                              (u(-0.45, 0.3) * size, thick * u(0.3, 0.8), 0), None))
    elif kind == "round":
        radii = size / 2 * np.array([1.0, u(0.55, 1.0), u(0.55, 1.0)])
        parts.append(_ellipsoid(tuple(radii), (0, 0, 0), None, subdivisions=3))
        for _ in range(int(rng.integers(1, 4))):
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            parts.append(_cylinder(size * u(0.05, 0.15), size * u(0.15, 0.4), tuple(d * radii * 0.9), None, axis=d))
    elif kind == "symmetric":
        z, sections = 0.0, int(rng.integers(2, 5))
        heights = rng.uniform(0.3, 1.0, sections)
        heights *= size / heights.sum()
        radius = size * u(0.15, 0.45)
        for k, h in enumerate(heights):
            r = radius * u(0.5, 1.3)
            if k == sections - 1 and rng.random() < 0.5:
                parts.append(_cone(r, h, (0, 0, z), None, sections=32))
            else:
                parts.append(_cylinder(r, h, (0, 0, z + h / 2), None, sections=32))
            z += h
    else:  # thin
        body = size * u(0.2, 0.45)
        parts.append(_box((body, body * u(0.5, 1.0), body * u(0.5, 1.0)), (0, 0, 0), None) if rng.random() < 0.5
                     else _ellipsoid((body / 2, body * u(0.25, 0.5), body * u(0.25, 0.5)), (0, 0, 0), None))
        for _ in range(int(rng.integers(2, 5))):
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            length = size * u(0.3, 0.55)
            if rng.random() < 0.7:  # a rod
                parts.append(_cylinder(size * u(0.01, 0.03), length, tuple(d * length / 2), None, axis=d, sections=10))
            else:  # a fin
                parts.append(_box((length, size * u(0.1, 0.25), size * u(0.01, 0.025)), tuple(d * length / 2), None,
                                  rot=_align_z(d) @ rotation_matrix(np.array([0.0, 1.0, 0.0]), np.pi / 2)))
    axial = kind == "symmetric"
    painted = []
    for mesh, _ in parts:
        mesh = mesh.subdivide_to_size(max_edge=size / 12, max_iter=6)
        painted.append((mesh, _paint(mesh, palette, rng, size, axial)))
    return painted


def is_builtin(name: str) -> bool:
    """``name`` is a built-in object: a named one, a package mesh, ``shape_<n>`` or ``form_<n>``."""
    return (name in BUILTIN_OBJECTS or name in PACKAGE_MESHES or SHAPE_NAME.fullmatch(name) is not None
            or FORM_NAME.fullmatch(name) is not None)


def _assemble(parts: list[Part], seed: int, pattern: bool = True) -> Mesh:
    """Concatenate parts, centre on the box, colour vertices with the part colour ((3,) for the part or
    (N,3) per vertex) and, with ``pattern``, a soft positional pattern."""
    rng = np.random.default_rng(seed)
    vertices, faces, colours, offset = [], [], [], 0
    for mesh, colour in parts:
        v = np.asarray(mesh.vertices, dtype=np.float64)
        vertices.append(v)
        faces.append(np.asarray(mesh.faces, dtype=np.int64) + offset)
        colours.append(np.broadcast_to(np.asarray(colour, dtype=np.float64), (len(v), 3)))
        offset += len(v)
    v = np.concatenate(vertices)
    v -= (v.min(axis=0) + v.max(axis=0)) / 2
    c = np.concatenate(colours)
    if not pattern:
        return Mesh(vertices=v, faces=np.concatenate(faces), path="", colors=np.clip(c, 0, 255).astype(np.uint8))
    freq = rng.uniform(60, 140, size=3)
    phase = rng.uniform(0, 2 * np.pi, size=3)
    pattern = 0.85 + 0.15 * np.sin(v * freq + phase).mean(axis=1, keepdims=True)
    c = np.clip(c * pattern, 0, 255).astype(np.uint8)
    return Mesh(vertices=v, faces=np.concatenate(faces), path="", colors=c)


def _pybullet_duck() -> Mesh:
    """pybullet_data's duck, rescaled to 12 cm across and box-centred, its vertices welded.

    The OBJ file repeats a vertex for every texture coordinate it carries, so as read it is a set of
    open patches; welding the coincident vertices makes it the closed surface it is, which the
    renderer needs to cull back faces (:attr:`singleshot6d.data.render.RenderMesh.closed`).
    """
    import pybullet_data
    import trimesh

    mesh = load_mesh(Path(pybullet_data.getDataPath()) / "duck.obj")
    welded = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    welded.merge_vertices()
    mesh = Mesh(vertices=np.asarray(welded.vertices, dtype=np.float64),
                faces=np.asarray(welded.faces, dtype=np.int64), path=mesh.path, colors=None)
    return colour_mesh(normalise_mesh(mesh, 0.12), (230, 190, 40), seed=1)


def _package_meshes() -> dict[str, Callable[[], Mesh]]:
    """Meshes shipped by installed packages (optional): ``pybullet_duck`` with pybullet."""
    found = {}
    try:
        import pybullet_data  # noqa: F401

        found["pybullet_duck"] = _pybullet_duck
    except ImportError:
        pass
    return found


PACKAGE_MESHES = _package_meshes()


def available_objects() -> list[str]:
    """The named objects accepted by :func:`builtin_mesh` (the procedural ones, then package meshes);
    ``shape_<n>`` and ``form_<n>`` names (any n ≥ 0) are accepted too."""
    return list(BUILTIN_OBJECTS) + list(PACKAGE_MESHES)


def builtin_mesh(name: str) -> Mesh:
    """The built-in object ``name`` (:func:`is_builtin`), metres, with vertex colours."""
    if name in PACKAGE_MESHES:
        return PACKAGE_MESHES[name]()
    shape, form = SHAPE_NAME.fullmatch(name), FORM_NAME.fullmatch(name)
    if name not in BUILTIN_OBJECTS and shape is None and form is None:
        raise KeyError(f"unknown built-in object {name!r}; choose one of {available_objects()}, shape_<n> or form_<n>")
    if form:
        mesh = _assemble(random_form_parts(int(form.group(1))), seed=0, pattern=False)
    else:
        mesh = _assemble(random_shape_parts(int(shape.group(1))) if shape else BUILTIN_OBJECTS[name](),
                         seed=sum(map(ord, name)))
    mesh.path = f"builtin:{name}"
    return mesh


def normalise_mesh(mesh: Mesh, size_m: float) -> Mesh:
    """Centre ``mesh`` on its box and scale it so that its largest box side is ``size_m`` metres."""
    v = mesh.vertices - (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0)) / 2
    v *= size_m / float(np.ptp(v, axis=0).max())
    return Mesh(vertices=v, faces=mesh.faces, path=mesh.path, colors=mesh.colors)


def colour_mesh(mesh: Mesh, base: tuple[int, int, int] | None = None, seed: int = 0) -> Mesh:
    """Give a mesh without vertex colours a base colour with a soft positional pattern (keeps existing ones)."""
    if mesh.colors is not None:
        return mesh
    rng = np.random.default_rng(seed)
    base_c = np.asarray(base if base is not None else rng.integers(60, 230, size=3), dtype=np.float64)
    v = mesh.vertices
    scale = 2 * np.pi * 3 / max(float(np.ptp(v, axis=0).max()), 1e-9)
    pattern = 0.8 + 0.2 * np.sin(v * scale + rng.uniform(0, 2 * np.pi, size=3)).mean(axis=1, keepdims=True)
    colours = np.clip(base_c * pattern, 0, 255).astype(np.uint8)
    return Mesh(vertices=mesh.vertices, faces=mesh.faces, path=mesh.path, colors=colours)


def get_mesh(name_or_path: str, scale: float = 1.0) -> Mesh:
    """A built-in object by name, or a mesh file (PLY/OBJ/STL) times ``scale`` (to metres), coloured."""
    if is_builtin(name_or_path):
        return builtin_mesh(name_or_path)
    path = Path(name_or_path)
    if not path.is_file():
        raise FileNotFoundError(
            f"{name_or_path!r} is neither a built-in object ({', '.join(available_objects())}) nor a mesh file"
        )
    return colour_mesh(load_mesh(path, scale=scale), seed=sum(map(ord, path.stem)))
