"""Contact sheets: every labelled photo with the mesh's outline and the label's cuboid drawn on it, in a
grid, for a person to look over the labels at a glance.

Tiles are ``tile_width`` px wide (the photo's aspect kept); a sheet holds ``columns × rows`` tiles.
Colours follow :mod:`singleshot6d.pose.viz`: the label (the ground truth a model is trained on) green,
the outline white over a dark edge.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from singleshot6d.pose.viz import GT_COLOR, OUTLINE_COLOR, draw_cuboid, draw_label, save_png


@dataclass
class Tile:
    """One photo of a sheet: ``rgb`` uint8 (H,W,3), ``mask`` bool (H,W) the mesh's silhouette,
    ``points`` (9,2) px the label's control points, ``caption`` its name."""

    rgb: np.ndarray
    mask: np.ndarray
    points: np.ndarray
    caption: str


def draw_tile(tile: Tile, width: int) -> np.ndarray:
    """The tile's photo scaled to ``width`` px with the outline, the cuboid and the caption."""
    h, w = tile.rgb.shape[:2]
    zoom = width / w
    image = cv2.resize(tile.rgb, (width, int(round(h * zoom))), interpolation=cv2.INTER_AREA)
    mask = cv2.resize(tile.mask.astype(np.uint8), (image.shape[1], image.shape[0]), interpolation=cv2.INTER_NEAREST)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(image, contours, -1, OUTLINE_COLOR, 3, cv2.LINE_AA)
    cv2.drawContours(image, contours, -1, (255, 255, 255), 1, cv2.LINE_AA)
    image = draw_cuboid(image, (np.asarray(tile.points) + 0.5) * zoom - 0.5, GT_COLOR, thickness=1, centroid_radius=2)
    return draw_label(image, tile.caption, (2, 2))


def write_sheets(tiles: list[Tile], folder: Path, prefix: str = "contact_sheet", columns: int = 6, rows: int = 5,
                 tile_width: int = 320) -> list[Path]:
    """The tiles in sheets of ``columns × rows`` as ``folder/prefix_1.png``, ``_2.png``, … (one sheet:
    ``prefix.png``); returns the files."""
    per_sheet = columns * rows
    chunks = [tiles[i:i + per_sheet] for i in range(0, len(tiles), per_sheet)]
    written = []
    for number, chunk in enumerate(chunks, start=1):
        drawn = [draw_tile(t, tile_width) for t in chunk]
        tile_h = max(d.shape[0] for d in drawn)
        cols = min(columns, len(drawn))
        grid_rows = -(-len(drawn) // cols)
        sheet = np.full((grid_rows * (tile_h + 2) + 2, cols * (tile_width + 2) + 2, 3), 32, np.uint8)
        for k, image in enumerate(drawn):
            r, c = divmod(k, cols)
            y, x = 2 + r * (tile_h + 2), 2 + c * (tile_width + 2)
            sheet[y:y + image.shape[0], x:x + image.shape[1]] = image
        name = prefix if len(chunks) == 1 else f"{prefix}_{number}"
        written.append(save_png(folder / f"{name}.png", sheet))
    return written
