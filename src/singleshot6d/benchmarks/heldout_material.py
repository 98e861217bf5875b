"""The material of the held-out benchmark set, kept apart from everything recipes are tuned on.

* The object, a kettle about 20 cm across, is assembled from trimesh shapes the built-in objects
  (:mod:`singleshot6d.data.meshes`: boxes, cylinders, cones, ellipsoids) never use: a revolved body and
  lid knob, a capsule spout and a torus handle, with a painted band and a side logo.
* Backgrounds are table-tops and walls of families the training backgrounds
  (:mod:`singleshot6d.data.backgrounds`: scikit-image's photos, smooth noise, stripes, random shapes)
  do not have: wood grain, tiles with grout, gingham cloth, plaster and brick walls, and as pictures
  the sample photo and terrain maps that matplotlib ships (``mpl-data/sample_data``), shaded as relief.

Nothing here is imported by the training code; tests/test_benchmark_heldout.py checks the separation.
Images are uint8 RGB (H,W,3); sizes are (width, height) px; mesh units metres.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from singleshot6d.geometry import Mesh, diameter, rotation_matrix

#: The held-out object's name (not a built-in object, not a LINEMOD object).
HELDOUT_OBJECT = "kettle"
#: Its diameter (metres).
HELDOUT_DIAMETER_M = 0.20


# ----------------------------------------------------------------------------------------------- mesh
def heldout_mesh(diameter_m: float = HELDOUT_DIAMETER_M) -> Mesh:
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
    v -= (v.min(axis=0) + v.max(axis=0)) / 2
    v *= diameter_m / diameter(v)
    return Mesh(vertices=v, faces=np.concatenate(faces), path=f"heldout:{HELDOUT_OBJECT}", colors=colours)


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
