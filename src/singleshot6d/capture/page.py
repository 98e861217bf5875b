"""The printed page's layout and drawing: the ChArUco grid filling the paper within the margins, the
free area sized to the object's footprint with the footprint centred in it (:func:`layout`), the band
below the grid with a ruler and text lines (:func:`draw_ruler`, :func:`draw_text`), and the PDF/PNG
files (:func:`write_page`). :func:`singleshot6d.capture.board.page_image` composes the page from these.

Units: page and board lengths in mm (the page from its top-left corner, portrait), images at ``dpi``
pixels per inch, uint8 grey (H,W).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from singleshot6d.capture.footprint import Footprint

#: Least blank border of the paper (printers cannot print to the edge), mm.
MARGIN_MM = 10.0
#: Height of the band below the grid that holds the ruler and the text, mm.
BAND_MM = 27.0
#: Blank paper kept around the footprint inside the free area (at least), mm.
FREE_MARGIN_MM = 5.0
#: Squares of the grid kept beside the free area on two opposite sides at least (there are chessboard
#: corners only where two squares lie between the free area and the edge); one on the other two.
RING_SQUARES = 2
#: Length of the printed ruler, mm.
RULER_MM = 100.0


class LayoutError(ValueError):
    """The footprint (with its margin and ring of squares) does not fit the paper."""


@dataclass(frozen=True)
class PageLayout:
    """The grid on the page: ``squares`` (columns, rows), ``origin_mm`` the page point of its outer
    top-left corner, ``free_squares`` (c0, r0, c1, r1) half-open, ``footprint`` centred in the free area
    (board frame)."""

    squares: tuple[int, int]
    origin_mm: tuple[float, float]
    free_squares: tuple[int, int, int, int]
    footprint: Footprint


def _grid(paper_mm: tuple[float, float], square_mm: float) -> tuple[tuple[int, int], tuple[float, float]]:
    """(cols, rows) of the grid that fills the paper within the margins above the band, and the page
    point (mm) of its top-left corner (the grid centred in that area)."""
    width = paper_mm[0] - 2 * MARGIN_MM
    height = paper_mm[1] - 2 * MARGIN_MM - BAND_MM
    cols, rows = int(width // square_mm), int(height // square_mm)
    return (cols, rows), (MARGIN_MM + (width - cols * square_mm) / 2, MARGIN_MM + (height - rows * square_mm) / 2)


def _free_squares(size_mm: np.ndarray, square_mm: float) -> tuple[int, int]:
    """(columns, rows) of squares of the free area holding a footprint box ``size_mm`` (x, y) with its margin."""
    return tuple(max(2, math.ceil((float(s) + 2 * FREE_MARGIN_MM) / square_mm - 1e-9)) for s in size_mm)


def fits(size_mm: np.ndarray, paper_mm: tuple[float, float], square_mm: float) -> bool:
    """A footprint box ``size_mm`` (x, y) mm fits the paper: its free area leaves at least one square
    on each side and :data:`RING_SQUARES` on two opposite sides."""
    (cols, rows), _ = _grid(paper_mm, square_mm)
    nc, nr = _free_squares(size_mm, square_mm)
    return min(cols - nc, rows - nr) >= 2 and max(cols - nc, rows - nr) >= 2 * RING_SQUARES


def layout(fp: Footprint, paper_mm: tuple[float, float], square_mm: float) -> PageLayout:
    """The grid of ``square_mm`` squares on the paper, the free area in its middle and the footprint
    centred in it; :class:`LayoutError` when it does not fit (:func:`fits`)."""
    if not fits(fp.size_mm, paper_mm, square_mm):
        w, h = fp.size_mm
        raise LayoutError(f"the object's footprint ({w:.0f} x {h:.0f} mm) with {FREE_MARGIN_MM:.0f} mm around it, "
                          f"one row of {square_mm:g} mm squares on each side and {RING_SQUARES} on two, does not fit")
    squares, origin = _grid(paper_mm, square_mm)
    nc, nr = _free_squares(fp.size_mm, square_mm)
    c0, r0 = (squares[0] - nc) // 2, (squares[1] - nr) // 2
    centre = np.array([(c0 + nc / 2) * square_mm, (r0 + nr / 2) * square_mm]) / 1000.0
    return PageLayout(squares, origin, (c0, r0, c0 + nc, r0 + nr), fp.moved(centre))


def band_top_mm(paper_mm: tuple[float, float]) -> float:
    """Page height (mm) where the band of the ruler and the text begins."""
    return paper_mm[1] - MARGIN_MM - BAND_MM


# -- the page image ---------------------------------------------------------------------------------
def _px(mm: float, dpi: float) -> float:
    """A page length or coordinate in mm → px; as a coordinate, from the page's corner."""
    return mm / 25.4 * dpi


def draw_text(page: np.ndarray, text: str, at_mm: tuple[float, float], height_mm: float, dpi: float,
          centred: bool = False) -> None:
    """Black text of cap height ``height_mm`` with its baseline's left end (or centre) at ``at_mm``."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    scale = _px(height_mm, dpi) / 22.0  # Hershey simplex: 22 px cap height at scale 1
    thickness = max(1, int(round(_px(height_mm * 0.11, dpi))))
    width = cv2.getTextSize(text, font, scale, thickness)[0][0]
    x, y = _px(at_mm[0], dpi) - 0.5, _px(at_mm[1], dpi) - 0.5  # cv2 draws at pixel centres
    if centred:
        x -= width / 2
    cv2.putText(page, text, (int(round(x)), int(round(y))), font, scale, 0, thickness, cv2.LINE_AA)


def draw_ruler(page: np.ndarray, left_mm: float, base_mm: float, dpi: float) -> None:
    """A :data:`RULER_MM` ruler: a baseline at page height ``base_mm``, a tick every mm (longer every 5
    and 10 mm) rising from it, the centimetres labelled below it."""
    line = max(1, int(round(_px(0.2, dpi))))

    def seg(x0, y0, x1, y1):
        pts = np.round((np.array([[x0, y0], [x1, y1]]) / 25.4 * dpi - 0.5) * 16).astype(int)  # pixel centres
        cv2.line(page, tuple(pts[0]), tuple(pts[1]), 0, line, cv2.LINE_AA, 4)

    seg(left_mm, base_mm, left_mm + RULER_MM, base_mm)
    for mm in range(int(RULER_MM) + 1):
        length = 4.5 if mm % 10 == 0 else 3.0 if mm % 5 == 0 else 1.8
        seg(left_mm + mm, base_mm, left_mm + mm, base_mm - length)
        if mm % 10 == 0:
            draw_text(page, str(mm), (left_mm + mm, base_mm + 3.2), 2.0, dpi, centred=True)
    draw_text(page, "mm", (left_mm + RULER_MM + 3.0, base_mm + 3.2), 2.0, dpi)


def write_page(page: np.ndarray, paper_mm: tuple[float, float], pdf: Path, png: Path, dpi: float) -> None:
    """``pdf`` with the page image at its exact paper size (MediaBox = ``paper_mm`` in points) and
    ``png`` (``dpi`` noted)."""
    image = Image.fromarray(page)
    w_in, h_in = (np.asarray(paper_mm) / 25.4).tolist()
    # dpi per axis makes the MediaBox the paper exactly (a Pillow without it reads resolution: 0.03 mm off)
    image.save(pdf, format="PDF", resolution=dpi, dpi=(page.shape[1] / w_in, page.shape[0] / h_in))
    image.save(png, format="PNG", dpi=(dpi, dpi))
