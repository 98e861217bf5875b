"""The material of the held-out benchmark set, kept apart from everything recipes are tuned on.

* The objects (:data:`HELDOUT_OBJECTS`) are built from constructions the built-in objects
  (:mod:`singleshot6d.data.meshes`: trimesh boxes, cylinders, cones, ellipsoids) never use, and painted
  in their own colours and patterns:

  * a kettle about 20 cm across: a revolved body and lid knob, a capsule spout and a torus handle, with
    a painted band and a side logo;
  * a spice jar 9 cm across, symmetric under quarter turns about its vertical axis: lofted sections (a
    rounded-square glass body, a round ridged lid), an amber body with the same mint-and-violet label on
    each of its four faces and a gold lid.
* Backgrounds are table-tops and walls of families the training backgrounds
  (:mod:`singleshot6d.data.backgrounds`: scikit-image's photos, smooth noise, stripes, random shapes)
  do not have: wood grain, tiles with grout, gingham cloth, plaster and brick walls, and as pictures
  the sample photo and terrain maps that matplotlib ships (``mpl-data/sample_data``), shaded as relief.

Nothing here is imported by the training code; tests/test_benchmark_heldout.py checks the separation.
Images are uint8 RGB (H,W,3); sizes are (width, height) px; mesh units metres.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from singleshot6d.geometry import Mesh, diameter, rotation_matrix


# ----------------------------------------------------------------------------------------------- mesh
def kettle_mesh(diameter_m: float) -> Mesh:
    """The kettle (vertices (N,3) metres, box-centred, diameter ``diameter_m``, z up, spout towards +x,
    logo on the +y side) with per-vertex colours; deterministic."""
    import trimesh

    body = trimesh.creation.revolve(np.array([[0.0, 0.0], [0.070, 0.0], [0.084, 0.025], [0.086, 0.055],
                                              [0.074, 0.092], [0.046, 0.114], [0.0, 0.118]]), sections=64)
    knob = trimesh.creation.revolve(np.array([[0.0, 0.112], [0.016, 0.112], [0.013, 0.126], [0.006, 0.134],
                                              [0.0, 0.135]]), sections=24)
    spout = trimesh.creation.capsule(height=0.075, radius=0.011, count=[16, 16])
    spout.apply_transform(_pose(rotation_matrix(np.array([0.0, 1.0, 0.0]), np.deg2rad(50)), [0.095, 0.0, 0.052]))
    handle = trimesh.creation.torus(major_radius=0.036, minor_radius=0.008, major_sections=40, minor_sections=12)
    handle.apply_transform(_pose(rotation_matrix(np.array([1.0, 0.0, 0.0]), np.pi / 2), [-0.088, 0.0, 0.064]))
    parts = [(body, "body"), (knob, "knob"), (spout, "spout"), (handle, "handle")]
    vertices, faces, kinds, offset = [], [], [], 0
    for mesh, kind in parts:
        mesh = mesh.subdivide_to_size(max_edge=0.007, max_iter=6)
        vertices.append(np.asarray(mesh.vertices, dtype=np.float64))
        faces.append(np.asarray(mesh.faces, dtype=np.int64) + offset)
        kinds += [kind] * len(mesh.vertices)
        offset += len(mesh.vertices)
    v = np.concatenate(vertices)
    colours = _paint(v, np.array(kinds))
    return _scaled(Mesh(vertices=v, faces=np.concatenate(faces), path="heldout:kettle", colors=colours), diameter_m)


def _scaled(mesh: Mesh, diameter_m: float) -> Mesh:
    """``mesh`` centred on its box and scaled to the diameter ``diameter_m`` (in place; returned)."""
    mesh.vertices -= (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0)) / 2
    mesh.vertices *= diameter_m / diameter(mesh.vertices)
    return mesh


def _pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _paint(v: np.ndarray, kinds: np.ndarray) -> np.ndarray:
    """uint8 (N,3) colours: an enamel body with a cream band and a red logo on +y, black knob, copper
    spout tip, dark wooden handle, each with a fine pattern so that the colours vary over the surface."""
    enamel, cream, red = np.array([35, 120, 140.0]), np.array([235, 225, 195.0]), np.array([200, 40, 45.0])
    c = np.tile(enamel, (len(v), 1))
    z, angle = v[:, 2], np.arctan2(v[:, 1], v[:, 0])
    c[(z > 0.045) & (z < 0.07)] = cream
    logo = (np.abs(angle - np.pi / 2) < 0.35) & (z > 0.02) & (z < 0.045)
    c[logo] = red
    c[(np.abs(angle - np.pi / 2) < 0.12) & (z > 0.075) & (z < 0.085)] = red  # a small mark above the band
    c[kinds == "knob"] = (25, 25, 28)
    spout = kinds == "spout"
    c[spout] = enamel
    c[spout & (v[:, 0] > 0.115)] = (190, 110, 60)  # copper tip
    c[kinds == "handle"] = (90, 55, 30)
    pattern = 0.88 + 0.12 * np.sin(v[:, 0] * 150 + 1.0) * np.sin(v[:, 1] * 170 + 2.0) * np.sin(v[:, 2] * 130)
    return np.clip(c * pattern[:, None], 0, 255).astype(np.uint8)


#: Points per section of the spice jar, a multiple of 4 (a quarter turn maps the points onto each other).
JAR_SECTION_POINTS = 96
#: Ridges around the jar's lid, a multiple of 4.
JAR_LID_RIDGES = 24
#: The spice jar's sections from the bottom's centre up the side to the lid's centre (metres before scaling):
#: ``(z, half-size s, squareness p, ridge depth, part)``, the section's radius at angle θ from +x
#: ``s·(1 − depth·(1 − cos(JAR_LID_RIDGES·θ))/2) / (|cos θ|^p + |sin θ|^p)^(1/p)`` (p = 2 a circle, p = 4 a
#: rounded square); the part (``glass``, ``lid``, ``top``) picks the paint.
JAR_PROFILE = (
    (0.0, 0.007, 4.0, 0.0, "glass"), (0.0, 0.014, 4.0, 0.0, "glass"), (0.0, 0.019, 4.0, 0.0, "glass"),
    (0.0012, 0.0208, 4.0, 0.0, "glass"), (0.0035, 0.0215, 4.0, 0.0, "glass"),
    *((0.006 + 0.002 * k, 0.0215, 4.0, 0.0, "glass") for k in range(23)),
    (0.0525, 0.0208, 4.0, 0.0, "glass"), (0.055, 0.019, 3.5, 0.0, "glass"), (0.057, 0.0165, 3.0, 0.0, "glass"),
    (0.0585, 0.014, 2.4, 0.0, "glass"), (0.06, 0.013, 2.0, 0.0, "glass"),
    (0.06, 0.016, 2.0, 0.0, "lid"), *((0.0605 + 0.0015 * k, 0.0165, 2.0, 0.06, "lid") for k in range(8)),
    (0.0725, 0.0158, 2.0, 0.0, "lid"), (0.073, 0.015, 2.0, 0.0, "top"), (0.073, 0.011, 2.0, 0.0, "top"),
    (0.073, 0.007, 2.0, 0.0, "top"), (0.073, 0.003, 2.0, 0.0, "top"),
)


def spice_jar_mesh(diameter_m: float) -> Mesh:
    """The spice jar (vertices (N,3) metres, box-centred, diameter ``diameter_m``, z up, a face of the
    body towards +x) with per-vertex colours; deterministic. A quarter turn about z maps its vertices,
    faces and colours exactly onto themselves."""
    n, quarter = JAR_SECTION_POINTS, JAR_SECTION_POINTS // 4
    theta = 2 * np.pi * np.arange(quarter) / n  # one quarter; the others by exact quarter turns
    sections = []
    for z, half, p, depth, _ in JAR_PROFILE:
        radius = half * (1 - depth * (1 - np.cos(JAR_LID_RIDGES * theta)) / 2)
        radius /= (np.abs(np.cos(theta)) ** p + np.abs(np.sin(theta)) ** p) ** (1 / p)
        x, y = radius * np.cos(theta), radius * np.sin(theta)
        xy = np.concatenate([np.stack([x, y], 1), np.stack([-y, x], 1), np.stack([-x, -y], 1), np.stack([y, -x], 1)])
        sections.append(np.column_stack([xy, np.full(n, z)]))
    vertices, faces = _loft(np.stack(sections))
    # per vertex (the sections' points, then the bottom and top poles): the angle from its face's centre,
    # its part and its section's half-size
    folded = np.where(theta > np.pi / 4, theta - np.pi / 2, theta)
    face_angle = np.concatenate([np.tile(folded, 4 * len(JAR_PROFILE)), [0.0, 0.0]])
    part = np.concatenate([np.repeat([row[4] for row in JAR_PROFILE], n), ["glass", "top"]])
    half = np.concatenate([np.repeat([row[1] for row in JAR_PROFILE], n), [0.0, 0.0]])
    colours = _paint_jar(vertices[:, 2], face_angle, part, half)
    return _scaled(Mesh(vertices=vertices, faces=faces, path="heldout:spice_jar", colors=colours), diameter_m)


def _loft(sections: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed surface through ``sections`` (K,n,3): rings of n points each, counter-clockwise seen from
    +z, ordered from one end to the other, each end closed by a pole at its ring's centre. Returns
    vertices (K·n + 2, 3), the rings then the two poles, and outward-wound faces (2·n·K, 3)."""
    k, n = sections.shape[:2]
    poles = np.stack([sections[0].mean(axis=0), sections[-1].mean(axis=0)])
    ring = np.arange(n)
    nxt = (ring + 1) % n
    rows = np.arange(k - 1)[:, None] * n
    a, b, c, d = rows + ring, rows + nxt, rows + n + nxt, rows + n + ring  # (K−1, n) each
    sides = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    bottom, top = k * n, k * n + 1
    caps = np.concatenate([np.stack([np.full(n, bottom), nxt, ring], 1),
                           np.stack([np.full(n, top), (k - 1) * n + ring, (k - 1) * n + nxt], 1)])
    return np.concatenate([sections.reshape(-1, 3), poles]), np.concatenate([sides, caps]).astype(np.int64)


def _paint_jar(z: np.ndarray, face_angle: np.ndarray, part: np.ndarray, half: np.ndarray) -> np.ndarray:
    """uint8 (N,3) colours of the spice jar from each vertex's height ``z`` (m), angle from its face's
    centre ``face_angle`` (rad, −π/4…π/4), ``part`` and section half-size ``half`` (m): amber glass with
    a mint label on each face (violet borders, a violet diamond in its middle), a gold lid with shaded
    ridges and a violet ring on its top; a fine horizontal grain over all."""
    amber, mint, violet, gold = np.array([172, 88, 24.0]), np.array([206, 232, 214.0]), np.array([104, 58, 150.0]), \
        np.array([198, 162, 90.0])
    c = np.tile(amber, (len(z), 1))
    label = (part == "glass") & (z > 0.012) & (z < 0.046) & (np.abs(face_angle) < 0.62)
    c[label] = mint
    c[label & ((z < 0.015) | (z > 0.043))] = violet
    c[label & (np.abs(face_angle) / 0.3 + np.abs(z - 0.029) / 0.01 < 1)] = violet
    lid = part != "glass"
    c[lid] = gold[None] * (0.9 + 0.1 * np.cos(JAR_LID_RIDGES * face_angle[lid]))[:, None]
    c[(part == "top") & (half > 0.006) & (half < 0.012)] = violet
    grain = 0.93 + 0.07 * np.cos(2 * np.pi * z / 0.0045) * np.cos(6 * face_angle)
    return np.clip(c * grain[:, None], 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class HeldoutObject:
    """An object of the held-out set: ``name`` (its folder; neither a built-in nor a LINEMOD name),
    ``make`` (``diameter_m`` → its :class:`~singleshot6d.geometry.Mesh`), ``diameter_m``, ``symmetric``
    (its appearance repeats under a rotation: evaluated with ADD-S), ``span_px`` (lo, hi) range of its
    projected diameter in px of a 640-wide image, ``stream`` (every frame's generator is seeded
    ``[seed, stream, frame]``) and its BOP ``obj_id``."""

    name: str
    make: Callable[[float], Mesh]
    diameter_m: float
    symmetric: bool
    span_px: tuple[float, float]
    stream: int
    obj_id: int

    def mesh(self) -> Mesh:
        return self.make(self.diameter_m)


#: The held-out objects by name. The kettle spans 30–300 px (115–290 px at 0.4–1.0 m, the small ones up to
#: 3.8 m away); the spice jar 50–120 px (0.43–1.03 m away).
HELDOUT_OBJECTS: dict[str, HeldoutObject] = {
    "kettle": HeldoutObject("kettle", kettle_mesh, 0.20, False, (30.0, 300.0), stream=18, obj_id=1),
    "spice_jar": HeldoutObject("spice_jar", spice_jar_mesh, 0.09, True, (50.0, 120.0), stream=19, obj_id=2),
}


def heldout_object(name: str) -> HeldoutObject:
    """The held-out object ``name``; KeyError naming the known ones."""
    if name not in HELDOUT_OBJECTS:
        raise KeyError(f"unknown held-out object {name!r}; known: {', '.join(HELDOUT_OBJECTS)}")
    return HELDOUT_OBJECTS[name]


# ------------------------------------------------------------------------------------------- pictures
def sample_data_folder() -> Path | None:
    """matplotlib's ``mpl-data/sample_data`` folder (read from its files; matplotlib is not imported)."""
    import importlib.util

    spec = importlib.util.find_spec("matplotlib")
    if spec is None or not spec.origin:
        return None
    folder = Path(spec.origin).parent / "mpl-data" / "sample_data"
    return folder if folder.is_dir() else None


@lru_cache(maxsize=1)
def heldout_pictures() -> tuple[np.ndarray, ...]:
    """Pictures for the walls and table-cloths: matplotlib's sample photo and its two terrain maps as
    shaded relief (read-only uint8 RGB arrays; empty where matplotlib's sample data is missing)."""
    folder = sample_data_folder()
    pictures = []
    if folder is not None:
        photo = folder / "grace_hopper.jpg"
        if photo.is_file():
            im = cv2.imread(str(photo), cv2.IMREAD_COLOR)
            if im is not None:
                pictures.append(cv2.cvtColor(im, cv2.COLOR_BGR2RGB))
        for name, key in (("jacksboro_fault_dem.npz", "elevation"), ("topobathy.npz", "topo")):
            if (folder / name).is_file():
                with np.load(folder / name) as data:
                    pictures.append(shaded_relief(np.asarray(data[key], dtype=np.float64)))
    for p in pictures:
        p.setflags(write=False)
    return tuple(pictures)


def shaded_relief(elevation: np.ndarray, min_side: int = 480) -> np.ndarray:
    """uint8 (H,W,3) map of an elevation grid: a terrain palette (water below 0) times a hill shade
    lit from the north-west, enlarged so that its shorter side is at least ``min_side`` px."""
    z = np.asarray(elevation, dtype=np.float64)
    gy, gx = np.gradient(z)
    scale = 4.0 / max(float(np.ptp(z)), 1e-9) * max(z.shape)
    normal = np.stack([-gx * scale, -gy * scale, np.ones_like(z)], axis=-1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    shade = np.clip(normal @ (np.array([-1.0, -1.0, 1.5]) / np.sqrt(4.25)), 0, 1)
    stops = np.array([0.0, 0.3, 0.5, 0.75, 1.0])
    palette = np.array([[30, 70, 140], [70, 140, 80], [200, 190, 120], [150, 110, 80], [245, 245, 245]], dtype=np.float64)
    level = (z - z.min()) / max(float(np.ptp(z)), 1e-9)
    if z.min() < 0 < z.max():  # bathymetry: water blue below sea level
        level = np.where(z < 0, 0.3 * (z - z.min()) / -z.min(), 0.3 + 0.7 * z / z.max())
    rgb = np.stack([np.interp(level, stops, palette[:, k]) for k in range(3)], axis=-1)
    out = np.clip(rgb * (0.35 + 0.75 * shade[..., None]), 0, 255).astype(np.uint8)
    factor = max(1.0, min_side / min(out.shape[:2]))
    return cv2.resize(out, None, fx=factor, fy=factor, interpolation=cv2.INTER_CUBIC) if factor > 1 else out


# ------------------------------------------------------------------------------------------- textures
def _noise(rng: np.random.Generator, size: tuple[int, int], cells: int, channels: int = 1) -> np.ndarray:
    """Smooth float32 noise (H,W[,C]) in [0, 1] from a ``cells``-wide random grid, cubic-upsampled."""
    width, height = size
    low = rng.random((max(2, cells * height // width) + 1, cells + 1, channels)).astype(np.float32)
    out = cv2.resize(low, (width, height), interpolation=cv2.INTER_CUBIC)
    return out if channels > 1 else out.reshape(height, width)


def _octaves(rng, size, cells=(3, 9, 27), weights=(0.6, 0.3, 0.1)) -> np.ndarray:
    return sum(w * _noise(rng, size, c) for c, w in zip(cells, weights))


def wood(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    """Wood planks: growth rings around a far axis, distorted by noise, with a fine grain along them."""
    width, height = size
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    plank = rng.uniform(60, 160)
    centre = rng.uniform(-3, 3) * width
    r = np.sqrt((xx - centre) ** 2 * 0.02 + (yy % plank) ** 2) + 40 * _octaves(rng, size)
    rings = 0.5 + 0.5 * np.sin(r / rng.uniform(4, 12))
    grain = cv2.resize(rng.random((height, max(2, width // 40))).astype(np.float32), (width, height))
    light = rng.uniform([150, 95, 50], [215, 160, 110])
    dark = light * rng.uniform(0.45, 0.7)
    t = np.clip(0.7 * rings + 0.3 * grain, 0, 1)[..., None]
    out = dark + (light - dark) * t
    seams = (yy % plank) < 2  # gaps between planks
    out[seams] *= 0.5
    return np.clip(out, 0, 255).astype(np.uint8)


def tiles(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    """Square tiles with a colour jitter per tile, grout lines and a little glaze noise."""
    width, height = size
    side = int(rng.integers(36, 110))
    grout = int(rng.integers(2, 6))
    base = rng.uniform(90, 240, size=3)
    ny, nx = height // side + 2, width // side + 2
    per_tile = np.clip(base * rng.uniform(0.85, 1.15, size=(ny, nx, 1)), 0, 255)
    yy, xx = np.mgrid[0:height, 0:width]
    out = per_tile[yy // side, xx // side].astype(np.float32)
    out *= (0.94 + 0.12 * _noise(rng, size, 40))[..., None]
    lines = ((yy % side) < grout) | ((xx % side) < grout)
    out[lines] = rng.uniform(60, 180) * np.ones(3)
    return np.clip(out, 0, 255).astype(np.uint8)


def gingham(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    """A checked table-cloth: two crossing stripe sets of one colour on white, with a woven texture."""
    width, height = size
    period = rng.uniform(14, 60)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    sx, sy = ((xx % period) < period / 2), ((yy % period) < period / 2)
    colour = rng.uniform(40, 220, size=3)
    white = np.array([245.0, 242.0, 235.0])
    mix = (sx.astype(np.float32) + sy.astype(np.float32))[..., None] / 2
    out = white * (1 - mix) + colour * mix
    weave = 0.92 + 0.08 * np.sin(xx * 2.2) * np.sin(yy * 2.2)
    return np.clip(out * weave[..., None], 0, 255).astype(np.uint8)


def plaster(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    """A painted plaster wall: a pale colour with cloudy low-frequency shading and a fine grain."""
    base = rng.uniform(150, 245, size=3)
    shade = 0.8 + 0.25 * _octaves(rng, size) + 0.05 * rng.standard_normal(size[::-1]).astype(np.float32)
    return np.clip(base * shade[..., None], 0, 255).astype(np.uint8)


def brick(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    """A brick wall: offset rows of bricks, each its own shade, in mortar."""
    width, height = size
    bh = int(rng.integers(14, 40))
    bw = int(bh * rng.uniform(2.2, 3.2))
    mortar = max(2, bh // 8)
    yy, xx = np.mgrid[0:height, 0:width]
    row = yy // bh
    shifted = xx + (row % 2) * (bw // 2)
    col = shifted // bw
    base = rng.uniform([120, 40, 30], [190, 90, 70])
    shades = rng.uniform(0.75, 1.2, size=(height // bh + 2, width // bw + 3, 1))
    out = (base * shades[row, col]).astype(np.float32)
    out *= (0.9 + 0.2 * _noise(rng, size, 60))[..., None]
    out[((yy % bh) < mortar) | ((shifted % bw) < mortar)] = rng.uniform(150, 200) * np.ones(3)
    return np.clip(out, 0, 255).astype(np.uint8)


TABLE_TEXTURES = (wood, tiles, gingham)
WALL_TEXTURES = (plaster, brick)


def hang_picture(rng: np.random.Generator, wall: np.ndarray, picture: np.ndarray) -> np.ndarray:
    """``wall`` with ``picture`` hung on it in a dark frame (30–70 % of the wall's height)."""
    out = wall.copy()
    h, w = wall.shape[:2]
    ph = int(h * rng.uniform(0.3, 0.7))
    pw = max(8, int(ph * picture.shape[1] / picture.shape[0]))
    pw = min(pw, w - 4)
    x0, y0 = int(rng.integers(0, max(1, w - pw))), int(rng.integers(0, max(1, h - ph)))
    frame = max(2, ph // 25)
    out[max(0, y0 - frame): y0 + ph + frame, max(0, x0 - frame): x0 + pw + frame] = rng.uniform(20, 70)
    out[y0: y0 + ph, x0: x0 + pw] = cv2.resize(picture, (pw, min(ph, h - y0)), interpolation=cv2.INTER_AREA)[: h - y0]
    return out


class HeldoutScenery:
    """Seeded pools of table textures and walls (``pool`` each, made once), drawn per frame.

    ``folder``: background photos of your own for the walls instead of the held-out pictures."""

    def __init__(self, seed: int = 0, pool: int = 12, table_side: int = 768, wall_size: tuple[int, int] = (800, 600),
                 folder: str | Path | None = None):
        rng = np.random.default_rng([seed, 77])
        pictures = list(heldout_pictures()) if folder is None else _folder_pictures(Path(folder))
        self.tables = [TABLE_TEXTURES[k % len(TABLE_TEXTURES)](rng, (table_side, table_side)) for k in range(pool)]
        if pool > 3 and pictures:  # a picture as a table-cloth now and then
            self.tables[-1] = cv2.resize(pictures[0], (table_side, table_side), interpolation=cv2.INTER_AREA)
        walls = []
        for k in range(pool):
            wall = WALL_TEXTURES[k % len(WALL_TEXTURES)](rng, wall_size)
            if pictures and k % 3 != 2:
                wall = hang_picture(rng, wall, pictures[k % len(pictures)])
            walls.append(wall)
        self.walls = walls + [cv2.resize(p, wall_size, interpolation=cv2.INTER_AREA) for p in pictures]

    def table(self, rng: np.random.Generator) -> np.ndarray:
        return self.tables[int(rng.integers(len(self.tables)))]

    def wall(self, rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
        """A random crop of a random wall resized to ``size`` (width, height), mirrored half the time."""
        from singleshot6d.data.backgrounds import random_crop

        return random_crop(rng, self.walls[int(rng.integers(len(self.walls)))], size)


def _folder_pictures(folder: Path) -> list[np.ndarray]:
    from singleshot6d.data.backgrounds import IMAGE_SUFFIXES
    from singleshot6d.data.sample import read_rgb

    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise ValueError(f"background folder {folder} holds no images ({', '.join(IMAGE_SUFFIXES)})")
    return [read_rgb(p, 800) for p in files[:64]]
