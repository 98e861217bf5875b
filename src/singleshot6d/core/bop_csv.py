"""BOP results CSV (``scene_id,im_id,obj_id,score,R,t,time``; R row-major, t in mm, time in s)."""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np


# ----------------------------------------------------------------------------- BOP results CSV
BOP_HEADER = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]


@dataclass
class BopResult:
    """One estimate of a BOP results file. ``t`` is in metres here (mm in the file); ``time`` in
    seconds for the whole image, −1 if unknown."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t: np.ndarray
    time: float = -1.0


def write_bop_csv(path: str | Path, results: Iterable[BopResult], overwrite: bool = False) -> Path:
    """Write results as BOP CSV (``scene_id,im_id,obj_id,score,R,t,time``; R row-major, t in mm).

    Raises FileExistsError if ``path`` exists and ``overwrite`` is False, ValueError on a non-finite pose.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [",".join(BOP_HEADER)]
    for i, r in enumerate(results):
        R = np.asarray(r.R, dtype=np.float64).reshape(9)
        t_mm = 1000.0 * np.asarray(r.t, dtype=np.float64).reshape(3)
        if not (np.isfinite(R).all() and np.isfinite(t_mm).all() and math.isfinite(r.score)):
            raise ValueError(f"result {i} (scene {r.scene_id}, image {r.im_id}, obj {r.obj_id}) is not finite")
        lines.append(
            f"{int(r.scene_id)},{int(r.im_id)},{int(r.obj_id)},{float(r.score):.6g},"
            f"{' '.join(f'{x:.10g}' for x in R)},{' '.join(f'{x:.6f}' for x in t_mm)},{float(r.time):.6g}"
        )
    path.write_text("\n".join(lines) + "\n")
    return path


def read_bop_csv(path: str | Path, rotation_tol: float = 1e-3) -> list[BopResult]:
    """Read a BOP results CSV; every malformed row raises ValueError naming ``file:line``.

    Checks: the header, 7 fields, integer ids ≥ 0, finite score, 9 numbers for R forming a rotation
    (‖RᵀR − I‖ and |det R − 1| ≤ ``rotation_tol``), 3 numbers for t (mm, returned in m), time ≥ 0 or −1.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"BOP results file not found: {path}")
    results = []
    with path.open(newline="") as fh:
        rows = csv.reader(fh)
        header = next(rows, None)
        if header is None or [h.strip() for h in header] != BOP_HEADER:
            raise ValueError(f"{path}:1: header must be {','.join(BOP_HEADER)}, got {header}")
        for row in rows:
            where = f"{path}:{rows.line_num}"
            if not row or all(not c.strip() for c in row):
                continue  # blank line
            if len(row) != 7:
                raise ValueError(f"{where}: expected 7 comma-separated fields, got {len(row)}")
            results.append(_parse_bop_row(row, where, rotation_tol))
    return results


def _parse_bop_row(row: list[str], where: str, rotation_tol: float) -> BopResult:
    def numbers(field: str, name: str, count: int) -> np.ndarray:
        try:
            vals = np.array([float(x) for x in field.split()], dtype=np.float64)
        except ValueError:
            raise ValueError(f"{where}: {name} must be {count} numbers separated by spaces, got {field!r}") from None
        if len(vals) != count or not np.isfinite(vals).all():
            raise ValueError(f"{where}: {name} must be {count} finite numbers, got {field!r}")
        return vals

    ids = []
    for name, field in zip(BOP_HEADER[:3], row[:3]):
        try:
            ids.append(int(field))
        except ValueError:
            raise ValueError(f"{where}: {name} must be an integer, got {field!r}") from None
        if ids[-1] < 0:
            raise ValueError(f"{where}: {name} must be ≥ 0, got {ids[-1]}")
    score = numbers(row[3], "score", 1)[0]
    R = numbers(row[4], "R", 9).reshape(3, 3)
    if np.abs(R.T @ R - np.eye(3)).max() > rotation_tol or abs(np.linalg.det(R) - 1.0) > rotation_tol:
        raise ValueError(f"{where}: R is not a rotation matrix: {row[4]!r}")
    t = numbers(row[5], "t", 3) / 1000.0
    time = numbers(row[6], "time", 1)[0]
    if time < 0 and time != -1:
        raise ValueError(f"{where}: time must be ≥ 0 s or -1 (unknown), got {time}")
    return BopResult(ids[0], ids[1], ids[2], float(score), R, t, float(time))
