"""The printed board: a ChArUco board (``cv2.aruco``) on a page, a free area in its middle where the
object stands on its drawn footprint, and ``board.json``, everything the labeller needs.

Frames and units. The *board frame* is OpenCV's ChArUco frame: origin at the outer top-left corner of
the square grid, x along the columns (to the right on the page), y along the rows (down the page),
z = x × y into the paper; metres. The page is addressed in millimetres from its top-left corner;
``origin_mm`` is where the board frame's origin lies on the page. The object's pose on the board,
``placement``, maps model points (m) to board points: ``X_board = R @ X_model + t``.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from singleshot6d.core.errors import InputError

BOARD_FORMAT = "singleshot6d-board/1"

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
        """(3,3) affine map of board points (x, y, 1) in metres to page pixels at ``dpi``."""
        px_per_m = dpi / 0.0254
        ox, oy = (np.asarray(self.origin_mm) / 25.4 * dpi)
        return np.array([[px_per_m, 0, ox], [0, px_per_m, oy], [0, 0, 1]])

    def pattern_image(self, dpi: float) -> np.ndarray:
        """uint8 (H,W) page at ``dpi``: white, the ChArUco grid at its place, the free area blank, the
        footprint and front mark drawn (no ruler or text: ``board.page_image`` adds those)."""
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
        """(N,2) board mm → (N,2) int32 page pixels at 1/16 px (for cv2's ``shift=4``)."""
        p = np.asarray(points_mm, dtype=np.float64) / 1000.0
        uv = p @ A[:2, :2].T + A[:2, 2]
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
        the placement's translation scaled; the page's layout and the object itself are unchanged."""
        placement = None if self.placement is None else Placement(self.placement.R, self.placement.t * factor)
        return replace(self, square_mm=self.square_mm * factor, marker_mm=self.marker_mm * factor,
                       placement=placement)
