"""The printed board: a ChArUco board (``cv2.aruco``) on a page, a free area in its middle where the
object stands on its drawn footprint, and ``board.json``, everything the labeller needs.

``singleshot6d board --mesh widget.ply [--mesh-scale 0.001] [--paper a4|a3|letter] --out board/``
(= ``python -m singleshot6d.capture.board``, :func:`main`) writes ``board.pdf`` (the page at its exact
paper size), ``board.png`` (the same page image, :func:`singleshot6d.capture.page.page_image`) and
``board.json`` (:meth:`BoardSpec.save`). :func:`page_image` is the page both the PDF and the
rendered captures hold. The layout is :mod:`singleshot6d.capture.page`'s, the footprint
:mod:`singleshot6d.capture.footprint`'s.

Frames and units. The *board frame* is OpenCV's ChArUco frame: origin at the outer top-left corner of
the square grid, x along the columns (to the right on the page), y along the rows (down the page),
z = x × y into the paper; metres. The page is addressed in millimetres from its top-left corner;
``origin_mm`` is where the board frame's origin lies on the page. The object's pose on the board,
``placement``, maps model points (m) to board points: ``X_board = R @ X_model + t``.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from singleshot6d.capture import page as layout_page
from singleshot6d.capture.footprint import footprint
from singleshot6d.core.errors import InputError, run_tool

BOARD_FORMAT = "singleshot6d-board/1"
#: Marker side / square side when no marker size is given.
MARKER_RATIO = 0.75
#: The files ``board`` writes into its output folder.
BOARD_FILES = ("board.pdf", "board.png", "board.json")

#: Paper sizes (width, height) in mm, portrait.
PAPER_MM = {"a4": (210.0, 297.0), "a3": (297.0, 420.0), "letter": (215.9, 279.4)}


class BoardFileError(InputError):
    """A board.json that cannot be used (the message names the file and the key)."""


@dataclass(frozen=True)
class Placement:
    """The object's pose on the board: ``R`` (3,3) and ``t`` (3,) m, model frame → board frame."""

    R: np.ndarray
    t: np.ndarray

    def matrix(self) -> np.ndarray:
        """(4,4) homogeneous model → board transform."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.t
        return T

    def to_dict(self) -> dict:
        return {"R": np.asarray(self.R).tolist(), "t": np.asarray(self.t).tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> "Placement":
        return cls(np.asarray(data["R"], dtype=np.float64).reshape(3, 3),
                   np.asarray(data["t"], dtype=np.float64).reshape(3))


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board on a page. ``squares`` (columns, rows); ``square_mm``/``marker_mm`` the square
    and marker sides; ``free_squares`` (c0, r0, c1, r1), the half-open range of squares left blank
    for the object; ``footprint_mm`` (N,2) the object's outline in board x, y (mm) and
    ``front_mm`` (2,2) the front mark (from, to), both drawn in the free area; ``placement`` the
    object's pose on the board (None: no object)."""

    dictionary: str
    squares: tuple[int, int]
    square_mm: float
    marker_mm: float
    paper: str
    paper_mm: tuple[float, float]
    origin_mm: tuple[float, float]
    free_squares: tuple[int, int, int, int]
    placement: Placement | None = None
    footprint_mm: np.ndarray | None = None
    front_mm: np.ndarray | None = None
    mesh: dict = field(default_factory=dict)  # the mesh file and its scale, as given to `board`

    # -- the OpenCV board --------------------------------------------------------------------
    def aruco_dictionary(self):
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    def cv_board(self) -> "cv2.aruco.CharucoBoard":
        """The ``cv2.aruco.CharucoBoard`` (lengths in metres) of the full grid, free area included."""
        return cv2.aruco.CharucoBoard(tuple(self.squares), self.square_mm / 1000.0, self.marker_mm / 1000.0,
                                      self.aruco_dictionary())

    def corner_points(self) -> np.ndarray:
        """(N,3) board-frame points (m) of the chessboard corners, indexed by ChArUco corner id."""
        return np.asarray(self.cv_board().getChessboardCorners(), dtype=np.float64).reshape(-1, 3)

    def usable_corner_ids(self) -> np.ndarray:
        """Ids of the corners the printed board really has: those on and inside the free area's border
        are left out (a blank square beside them: no chessboard corner there)."""
        cols, rows = self.squares
        c0, r0, c1, r1 = self.free_squares
        ids = []
        for k in range((cols - 1) * (rows - 1)):  # inner corner k sits at the grid point (k % (cols-1) + 1, k // (cols-1) + 1)
            gx, gy = k % (cols - 1) + 1, k // (cols - 1) + 1
            if not (c0 <= gx <= c1 and r0 <= gy <= r1):
                ids.append(k)
        return np.asarray(ids, dtype=np.int64)

    def marker_ids(self) -> np.ndarray:
        """Ids of the markers printed (those in the free area's squares are blank)."""
        c0, r0, c1, r1 = self.free_squares
        cols = self.squares[0]
        ids = np.asarray(self.cv_board().getIds()).ravel()
        # markers sit in the white squares, in row-major order
        white = [(c, r) for r in range(self.squares[1]) for c in range(cols) if (c + r) % 2 == 1]
        return np.asarray([i for i, (c, r) in zip(ids, white) if not (c0 <= c < c1 and r0 <= r < r1)])

    def free_area_m(self) -> tuple[float, float, float, float]:
        """The free area (x0, y0, x1, y1) in board metres."""
        c0, r0, c1, r1 = self.free_squares
        s = self.square_mm / 1000.0
        return c0 * s, r0 * s, c1 * s, r1 * s

    # -- the page -----------------------------------------------------------------------------
    def page_size_px(self, dpi: float) -> tuple[int, int]:
        """(width, height) px of the page at ``dpi``."""
        w, h = self.paper_mm
        return int(round(w / 25.4 * dpi)), int(round(h / 25.4 * dpi))

    def board_to_page(self, dpi: float) -> np.ndarray:
        """(3,3) affine map of board points (x, y, 1) in metres to page pixels at ``dpi``, measured from
        the page's top-left corner (pixel (i, j) spans [i, i+1) x [j, j+1); OpenCV's drawing and warping
        put pixel centres at integers: subtract 0.5 for those). The same for every ``dpi``: a page
        halved by 2x2 pixel averaging is the page at ``dpi / 2``."""
        px_per_m = dpi / 0.0254
        ox, oy = (np.asarray(self.origin_mm) / 25.4 * dpi)
        return np.array([[px_per_m, 0, ox], [0, px_per_m, oy], [0, 0, 1]])

    def pattern_image(self, dpi: float) -> np.ndarray:
        """uint8 (H,W) page at ``dpi``: white, the ChArUco grid at its place, the free area blank, the
        footprint and front mark drawn (no ruler or text: :func:`page_image` adds those)."""
        width, height = self.page_size_px(dpi)
        page = np.full((height, width), 255, dtype=np.uint8)
        A = self.board_to_page(dpi)
        cols, rows = self.squares
        bw = int(round(cols * self.square_mm / 25.4 * dpi))
        bh = int(round(rows * self.square_mm / 25.4 * dpi))
        grid = self.cv_board().generateImage((bw, bh), marginSize=0, borderBits=1)
        x0, y0 = int(round(A[0, 2])), int(round(A[1, 2]))
        page[y0:y0 + bh, x0:x0 + bw] = grid[: height - y0, : width - x0]
        fx0, fy0, fx1, fy1 = self.free_area_m()
        p0 = (A @ [fx0, fy0, 1])[:2].round().astype(int)
        p1 = (A @ [fx1, fy1, 1])[:2].round().astype(int)
        page[p0[1]:p1[1], p0[0]:p1[0]] = 255
        line = max(1, int(round(0.5 / 25.4 * dpi)))  # 0.5 mm lines
        if self.footprint_mm is not None:
            pts = self._page_points(self.footprint_mm, A)
            cv2.polylines(page, [pts], True, 0, line, cv2.LINE_AA, 4)
        if self.front_mm is not None:
            a, b = self._page_points(self.front_mm, A) / 16.0
            cv2.arrowedLine(page, tuple(np.round(a).astype(int)), tuple(np.round(b).astype(int)), 0, line,
                            cv2.LINE_AA, 0, 0.3)
        return page

    @staticmethod
    def _page_points(points_mm: np.ndarray, A: np.ndarray) -> np.ndarray:
        """(N,2) board mm → (N,2) int32 page pixel centres at 1/16 px (for cv2's ``shift=4``)."""
        p = np.asarray(points_mm, dtype=np.float64) / 1000.0
        uv = p @ A[:2, :2].T + A[:2, 2] - 0.5
        return np.round(uv * 16).astype(np.int32)

    # -- board.json ---------------------------------------------------------------------------
    def to_dict(self) -> dict:
        data = {"format": BOARD_FORMAT}
        for key, value in asdict(self).items():
            if key == "placement":
                value = None if self.placement is None else self.placement.to_dict()
            elif isinstance(value, np.ndarray):
                value = value.tolist()
            elif isinstance(value, tuple):
                value = list(value)
            data[key] = value
        data["units"] = "mm on the page and for the squares; placement R, t: model frame -> board frame, metres"
        return data

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> "BoardSpec":
        """Read a board.json; a missing file, another format or a missing/bad key names the file."""
        path = Path(path)
        if not path.is_file():
            raise BoardFileError(f"{path}: no such board file (write one with: singleshot6d board --mesh MESH --out DIR)")
        try:
            data = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise BoardFileError(f"{path}: not a JSON file ({error})") from None
        if not isinstance(data, dict) or data.get("format") != BOARD_FORMAT:
            raise BoardFileError(f"{path}: not a board file of format {BOARD_FORMAT!r}")
        try:
            spec = cls(
                dictionary=str(data["dictionary"]), squares=tuple(int(v) for v in data["squares"]),
                square_mm=float(data["square_mm"]), marker_mm=float(data["marker_mm"]),
                paper=str(data["paper"]), paper_mm=tuple(float(v) for v in data["paper_mm"]),
                origin_mm=tuple(float(v) for v in data["origin_mm"]),
                free_squares=tuple(int(v) for v in data["free_squares"]),
                placement=None if data.get("placement") is None else Placement.from_dict(data["placement"]),
                footprint_mm=None if data.get("footprint_mm") is None else np.asarray(data["footprint_mm"], float),
                front_mm=None if data.get("front_mm") is None else np.asarray(data["front_mm"], float),
                mesh=dict(data.get("mesh") or {}),
            )
        except KeyError as error:
            raise BoardFileError(f"{path}: key {error.args[0]!r} is missing") from None
        except (TypeError, ValueError) as error:
            raise BoardFileError(f"{path}: a value has the wrong type or shape ({error})") from None
        if not hasattr(cv2.aruco, spec.dictionary):
            raise BoardFileError(f"{path}: dictionary {spec.dictionary!r} is not one of cv2.aruco's (e.g. DICT_5X5_250)")
        return spec

    def scaled(self, factor: float) -> "BoardSpec":
        """The same board printed at ``factor`` of its size (0.95: a 95 % print): squares, markers and
        the placement's x, y scaled (the object stands on the shrunken outline; its height above the
        paper, z, is its own); the page's layout and the object itself are unchanged."""
        placement = None if self.placement is None else Placement(
            self.placement.R, self.placement.t * np.array([factor, factor, 1.0]))
        return replace(self, square_mm=self.square_mm * factor, marker_mm=self.marker_mm * factor,
                       placement=placement)


# -- singleshot6d board ------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="singleshot6d board",
        description="Write a ChArUco board to print (board.pdf at exact scale, board.png) with the object's "
                    "footprint drawn to scale in its middle, and board.json (the board and the object's pose "
                    "on it) for `singleshot6d label`. Print board.pdf at 100 % and stand the object on its "
                    "outline, its front along the arrow.")
    parser.add_argument("--mesh", required=True,
                        help="the object's mesh (PLY, OBJ or STL; or a built-in object name such as duck)")
    parser.add_argument("--mesh-scale", type=float, default=1.0,
                        help="multiplies the mesh coordinates to metres (0.001 for a mesh in millimetres; default 1)")
    parser.add_argument("--paper", choices=sorted(PAPER_MM), default="a4", help="paper size, portrait (default a4)")
    parser.add_argument("--dictionary", default="DICT_5X5_250",
                        help="cv2.aruco dictionary of the markers (default DICT_5X5_250)")
    parser.add_argument("--square-mm", type=float, default=20.0, help="side of a chessboard square, mm (default 20)")
    parser.add_argument("--marker-mm", type=float, default=None,
                        help="side of a marker, mm (default 0.75 x the square)")
    parser.add_argument("--dpi", type=float, default=300.0, help="resolution of the page image, dots per inch (default 300)")
    parser.add_argument("--out", required=True, help="output folder for board.pdf, board.png and board.json")
    parser.add_argument("--overwrite", action="store_true", help="replace a board already in --out")
    return parser


def read_mesh(name: str, scale: float):
    """The mesh in metres, or :class:`InputError` naming the file (unreadable, or in another unit)."""
    from singleshot6d.data.check.checks import diameter_problem
    from singleshot6d.data.check.report import CheckLimits
    from singleshot6d.data.meshes import available_objects, get_mesh
    from singleshot6d.geometry import diameter

    if not (np.isfinite(scale) and scale > 0):
        raise InputError(f"--mesh-scale {scale}: give a positive number (0.001 for a mesh in millimetres)")
    try:
        with warnings.catch_warnings():  # an implausible size is reported below, as an error
            warnings.simplefilter("ignore")
            mesh = get_mesh(name, scale)
    except FileNotFoundError:
        raise InputError(f"{name}: no such mesh file (give a PLY, OBJ or STL file, or a built-in object: "
                         f"{', '.join(available_objects())})") from None
    except (OSError, ValueError) as error:
        raise InputError(f"{name}: cannot read the mesh ({error}); give a PLY, OBJ or STL file") from None
    if len(mesh.faces) == 0:
        raise InputError(f"{name}: the mesh has no faces (a point cloud); give a surface mesh")
    problem = diameter_problem(diameter(mesh.vertices), CheckLimits(), "metres")
    if problem:
        raise InputError(f"{name}: {problem}; give --mesh-scale (0.001 for millimetres) so that it is in metres")
    return mesh


def _check_dictionary(name: str, squares: tuple[int, int]) -> None:
    """:class:`InputError` for a name that is not a cv2.aruco dictionary or one with too few markers."""
    if not (name.startswith("DICT_") and hasattr(cv2.aruco, name)):
        raise InputError(f"--dictionary {name}: not a cv2.aruco dictionary (e.g. DICT_5X5_250, DICT_4X4_250)")
    needed = squares[0] * squares[1] // 2
    have = len(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList)
    if have < needed:
        raise InputError(f"--dictionary {name}: has {have} markers, the board needs {needed}; take a larger "
                         f"one (e.g. DICT_5X5_250) or larger --square-mm")


def make_board(mesh_name: str, mesh_scale: float = 1.0, paper: str = "a4", dictionary: str = "DICT_5X5_250",
               square_mm: float = 20.0, marker_mm: float | None = None) -> BoardSpec:
    """The board for the object ``mesh_name`` (file or built-in, times ``mesh_scale`` in metres): its
    footprint at rest, the page layout, the placement. :class:`InputError` (one line naming the mesh
    or option) for a mesh that cannot be used, a footprint that does not fit, bad sizes."""
    if not (np.isfinite(square_mm) and square_mm > 0):
        raise InputError(f"--square-mm {square_mm}: give a positive size in mm")
    marker_mm = round(square_mm * MARKER_RATIO, 2) if marker_mm is None else marker_mm
    if not 0 < marker_mm < square_mm:
        raise InputError(f"--marker-mm {marker_mm}: a marker must be smaller than the square ({square_mm:g} mm)")
    fp = footprint(read_mesh(mesh_name, mesh_scale))
    if Path(mesh_name).is_file():  # board.json names the file wherever it is used from
        mesh_name = str(Path(mesh_name).resolve())
    try:
        placed = layout_page.layout(fp, PAPER_MM[paper], square_mm)
    except layout_page.LayoutError as error:
        others = [p for p in sorted(PAPER_MM, key=lambda p: np.prod(PAPER_MM[p]))
                  if p != paper and layout_page.fits(fp.size_mm, PAPER_MM[p], square_mm)]
        smaller = [s for s in (15.0, 12.0, 10.0) if s < square_mm and layout_page.fits(fp.size_mm, PAPER_MM["a3"], s)]
        hint = (f"use --paper {others[0]}" if others else f"use --paper a3 --square-mm {smaller[0]:g}" if smaller
                else "it is too large for any paper (a4, letter, a3); is --mesh-scale right?")
        raise InputError(f"{mesh_name}: {error} {paper}; {hint}") from None
    _check_dictionary(dictionary, placed.squares)
    fp = placed.footprint
    return BoardSpec(dictionary=dictionary, squares=placed.squares, square_mm=float(square_mm),
                     marker_mm=float(marker_mm), paper=paper, paper_mm=PAPER_MM[paper], origin_mm=placed.origin_mm,
                     free_squares=placed.free_squares, placement=Placement(fp.R, fp.t), footprint_mm=fp.outline_mm,
                     front_mm=fp.front_mm, mesh={"file": mesh_name, "scale": mesh_scale})


def page_image(spec: BoardSpec, dpi: float) -> np.ndarray:
    """uint8 (H,W) page at ``dpi``: the board (:meth:`BoardSpec.pattern_image`: grid, free area,
    footprint, front arrow) and, in the band below it, a 100 mm ruler and the board's description.
    The image ``board.pdf`` holds and the rendered captures warp."""
    page = spec.pattern_image(dpi)
    band = layout_page.band_top_mm(spec.paper_mm)
    left = layout_page.MARGIN_MM
    layout_page.draw_ruler(page, left, band + 7.0, dpi)
    cols, rows = spec.squares
    lines = ["Print at 100 % (actual size, no fit to page): the ruler above must measure 100 mm.",
             f"ChArUco {spec.dictionary}, {cols} x {rows} squares of {spec.square_mm:g} mm, markers "
             f"{spec.marker_mm:g} mm, paper {spec.paper}."]
    if spec.mesh.get("file"):
        lines.append(f"Object {Path(spec.mesh['file']).name} (scale {spec.mesh.get('scale', 1.0):g}): stand it on its "
                     "outline, its front along the arrow.")
    for i, text in enumerate(lines):
        layout_page.draw_text(page, text, (left, band + 15.5 + 4.2 * i), 2.2, dpi)
    return page


def _check_out(out: Path, overwrite: bool) -> None:
    """:class:`InputError` where ``out`` is a file, or holds a board and ``overwrite`` is not set."""
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: is a file; give a folder as --out")
    held = [name for name in BOARD_FILES if (out / name).exists()]
    if held and not overwrite:
        raise InputError(f"{out / held[0]}: the output folder already holds a board; pass --overwrite to replace it "
                         "or give another --out")


def write_board(spec: BoardSpec, out: Path, dpi: float = 300.0, overwrite: bool = False) -> None:
    """Write :data:`BOARD_FILES` into ``out`` all at once (made in a temporary folder beside it, then
    moved in). :class:`InputError` where ``out`` already holds a board and ``overwrite`` is not set."""
    out = Path(out)
    _check_out(out, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    temp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        layout_page.write_page(page_image(spec, dpi), spec.paper_mm, temp / "board.pdf", temp / "board.png", dpi)
        spec.save(temp / "board.json")
        out.mkdir(exist_ok=True)
        for name in BOARD_FILES:
            os.replace(temp / name, out / name)
    finally:
        shutil.rmtree(temp, ignore_errors=True)


def main(argv: list[str] | None = None) -> None:
    """``singleshot6d board …`` (see ``--help``)."""
    args = _parser().parse_args(argv)
    if not (np.isfinite(args.dpi) and 50 <= args.dpi <= 1200):
        raise InputError(f"--dpi {args.dpi}: give a resolution between 50 and 1200")
    out = Path(args.out)
    _check_out(out, args.overwrite)  # before the mesh is read
    spec = make_board(args.mesh, args.mesh_scale, args.paper, args.dictionary, args.square_mm, args.marker_mm)
    write_board(spec, out, args.dpi, args.overwrite)
    cols, rows = spec.squares
    print(f"wrote {out}/board.pdf, board.png, board.json: {spec.paper}, {cols} x {rows} squares of "
          f"{spec.square_mm:g} mm ({spec.dictionary}); print board.pdf at 100 % and check its ruler")


if __name__ == "__main__":
    run_tool(main)
