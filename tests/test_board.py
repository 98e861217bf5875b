"""`singleshot6d board`: the printed page at exact scale (PDF MediaBox, squares measured in the PNG),
board.json's round trip, the object's footprint and placement, and the one-line errors of bad input."""
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from PIL import Image

from singleshot6d.capture.board import BoardSpec, main, page_image
from singleshot6d.capture.footprint import footprint
from singleshot6d.core.errors import run_tool
from singleshot6d.data.meshes import get_mesh
from singleshot6d.geometry import Mesh

DPI = 300.0


def write_ply(path: Path, mesh: Mesh, scale: float = 1.0) -> Path:
    trimesh.Trimesh(mesh.vertices * scale, mesh.faces, process=False).export(path)
    return path


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    """(folder written by the console script as a user types it, the mesh in metres) for the bracket."""
    tmp = tmp_path_factory.mktemp("board")
    mesh = get_mesh("bracket")
    ply = write_ply(tmp / "widget.ply", mesh)
    script = Path(sys.executable).with_name("singleshot6d")
    proc = subprocess.run([str(script), "board", "--mesh", str(ply), "--out", str(tmp / "board")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return tmp / "board", mesh


def test_console_script_writes_the_three_files(board):
    folder, _ = board
    assert sorted(p.name for p in folder.iterdir()) == ["board.json", "board.pdf", "board.png"]
    assert not [p for p in folder.parent.iterdir() if p.name.startswith(".")]  # no temporary folder left


def test_pdf_page_is_the_paper_size_in_points(board):
    folder, _ = board
    spec = BoardSpec.load(folder / "board.json")
    box = re.search(rb"/MediaBox \[ *([\d.]+) +([\d.]+) +([\d.]+) +([\d.]+) *\]", (folder / "board.pdf").read_bytes())
    x0, y0, x1, y1 = (float(v) for v in box.groups())
    assert (x0, y0) == (0.0, 0.0)
    np.testing.assert_allclose([x1, y1], np.asarray(spec.paper_mm) / 25.4 * 72.0, atol=0.01)


def test_png_is_the_page_image_and_its_squares_measure_square_mm(board):
    folder, _ = board
    spec = BoardSpec.load(folder / "board.json")
    with Image.open(folder / "board.png") as im:
        assert im.info["dpi"][0] == pytest.approx(DPI, abs=0.01)  # (PNG keeps pixels per metre)
        png = np.asarray(im.convert("L"))
    dpi = DPI
    np.testing.assert_array_equal(png, page_image(spec, dpi))
    detector = cv2.aruco.CharucoDetector(spec.cv_board())
    corners, ids, _, _ = detector.detectBoard(png)
    keep = np.isin(ids.ravel(), spec.usable_corner_ids())
    corners, ids = corners[keep], ids.ravel()[keep]
    assert set(ids) == set(spec.usable_corner_ids())  # every printed corner found
    board_xy = spec.corner_points()[ids, :2]
    px = corners.reshape(-1, 2) + 0.5  # detections at pixel centres → page coordinates from the corner
    A = np.column_stack([board_xy, np.ones(len(ids))])
    fit, *_ = np.linalg.lstsq(A, px, rcond=None)  # px = [x y 1] @ fit
    px_per_m = (fit[0, 0] + fit[1, 1]) / 2
    assert abs(fit[0, 1]) < 1e-3 * px_per_m and abs(fit[1, 0]) < 1e-3 * px_per_m  # not rotated or sheared
    measured_mm = px_per_m * spec.square_mm / 1000.0 / dpi * 25.4
    assert measured_mm == pytest.approx(spec.square_mm, rel=5e-4)
    np.testing.assert_allclose(fit[2] / dpi * 25.4, spec.origin_mm, atol=0.1)  # the grid where board.json says
    assert np.abs(A @ fit - px).max() < 1.0  # squares are whole pixels: 0.08 mm at 300 dpi


def test_board_json_round_trips(board, tmp_path):
    folder, _ = board
    spec = BoardSpec.load(folder / "board.json")
    spec.save(tmp_path / "again.json")
    assert (tmp_path / "again.json").read_text() == (folder / "board.json").read_text()
    assert spec.mesh["scale"] == 1.0 and spec.mesh["file"].endswith("widget.ply")
    assert spec.paper == "a4" and spec.square_mm == 20.0 and spec.marker_mm == 15.0


def test_placement_stands_the_mesh_on_the_paper_inside_the_free_area_and_its_outline(board):
    folder, mesh = board
    spec = BoardSpec.load(folder / "board.json")
    R, t = spec.placement.R, spec.placement.t
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)
    p = mesh.vertices @ R.T + t
    assert p[:, 2].max() == pytest.approx(0.0, abs=1e-9)  # the lowest point on the paper (up is −z)
    assert p[:, 2].min() < -0.02
    x0, y0, x1, y1 = spec.free_area_m()
    assert (p[:, 0] > x0).all() and (p[:, 0] < x1).all() and (p[:, 1] > y0).all() and (p[:, 1] < y1).all()
    outline = spec.footprint_mm.astype(np.float32).reshape(-1, 1, 2)
    inside = [cv2.pointPolygonTest(outline, (float(x), float(y)), False) for x, y in p[:, :2] * 1000.0]
    assert min(inside) >= 0
    # the outline follows the projection closely: its area is near that of the projected silhouette
    assert cv2.contourArea(outline) < 1.1 * _silhouette_area_mm2(p[:, :2] * 1000.0, mesh.faces)
    front_from, front_to = spec.front_mm
    for end in (front_from, front_to):  # the arrow lies inside the outline
        assert cv2.pointPolygonTest(outline, tuple(map(float, end)), False) > 0
    assert np.linalg.norm(front_to - front_from) > 5


def _silhouette_area_mm2(xy_mm: np.ndarray, faces: np.ndarray) -> float:
    lo = xy_mm.min(axis=0) - 1
    mask = np.zeros((400, 400), np.uint8)  # 0.5 mm pixels
    for tri in np.round((xy_mm - lo) / 0.5 * 16).astype(np.int32)[faces]:
        cv2.fillConvexPoly(mask, tri, 1, cv2.LINE_8, 4)
    return float(mask.sum()) * 0.25


def test_a_box_rests_on_its_largest_face_its_long_side_down_the_page():
    box = trimesh.creation.box(extents=(0.06, 0.02, 0.04))
    fp = footprint(Mesh(vertices=np.asarray(box.vertices), faces=np.asarray(box.faces), path="", colors=None))
    p = box.vertices @ fp.R.T + fp.t
    np.testing.assert_allclose(np.ptp(p, axis=0), [0.04, 0.06, 0.02], atol=1e-9)
    np.testing.assert_allclose(fp.size_mm, [40.0, 60.0], atol=1e-6)
    lo, hi = fp.outline_mm.min(axis=0), fp.outline_mm.max(axis=0)
    np.testing.assert_allclose(hi - lo, [40.0, 60.0], atol=1.2)  # grown by under a millimetre


# -- bad input: one line naming the file, exit status 1, nothing written -----------------------------------
def run_board(argv: list[str], capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as exit_info:
        run_tool(lambda: main(argv))
    return exit_info.value.code, capsys.readouterr().err


def assert_one_error(code: int, err: str, names: str) -> None:
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and names in lines[0], err


@pytest.fixture
def bracket_ply(tmp_path):
    return write_ply(tmp_path / "bracket.ply", get_mesh("bracket"))


def test_unreadable_mesh(tmp_path, capsys):
    bad = tmp_path / "broken.ply"
    bad.write_text("ply\nthis is not a mesh\n")
    code, err = run_board(["--mesh", str(bad), "--out", str(tmp_path / "out")], capsys)
    assert_one_error(code, err, str(bad))
    assert not (tmp_path / "out").exists()


def test_mesh_in_millimetres_without_scale(tmp_path, capsys):
    mm = write_ply(tmp_path / "widget_mm.ply", get_mesh("bracket"), scale=1000.0)
    code, err = run_board(["--mesh", str(mm), "--out", str(tmp_path / "out")], capsys)
    assert_one_error(code, err, str(mm))
    assert "millimetres" in err and "--mesh-scale" in err
    assert not (tmp_path / "out").exists()
    run_board_ok = main(["--mesh", str(mm), "--mesh-scale", "0.001", "--out", str(tmp_path / "out"), "--dpi", "60"])
    assert run_board_ok is None and (tmp_path / "out" / "board.json").is_file()


def test_footprint_too_large_names_the_paper_that_fits(tmp_path, capsys):
    big = write_ply(tmp_path / "drill.ply", get_mesh("drill"))
    code, err = run_board(["--mesh", str(big), "--square-mm", "30", "--out", str(tmp_path / "out")], capsys)
    assert_one_error(code, err, str(big))
    assert "does not fit a4" in err and "--paper a3" in err
    huge = write_ply(tmp_path / "huge.ply", get_mesh("drill"), scale=4.0)
    code, err = run_board(["--mesh", str(huge), "--paper", "a3", "--out", str(tmp_path / "out")], capsys)
    assert_one_error(code, err, str(huge))
    assert "too large for any paper" in err
    assert not (tmp_path / "out").exists()


def test_out_folder_holding_a_board_is_kept(bracket_ply, tmp_path, capsys):
    out = tmp_path / "out"
    main(["--mesh", str(bracket_ply), "--out", str(out), "--dpi", "60"])
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    code, err = run_board(["--mesh", str(bracket_ply), "--out", str(out), "--paper", "a3", "--dpi", "60"], capsys)
    assert_one_error(code, err, str(out / "board.pdf"))
    assert "--overwrite" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    main(["--mesh", str(bracket_ply), "--out", str(out), "--paper", "a3", "--dpi", "60", "--overwrite"])
    assert BoardSpec.load(out / "board.json").paper == "a3"


def test_the_ruler_has_101_mm_ticks_100_mm_apart(board):
    from singleshot6d.capture.page import MARGIN_MM, band_top_mm

    folder, _ = board
    spec = BoardSpec.load(folder / "board.json")
    page = page_image(spec, DPI)
    row = page[int((band_top_mm(spec.paper_mm) + 7.0 - 1.0) / 25.4 * DPI)]  # 1 mm above the baseline
    dark = np.flatnonzero(row < 128)
    runs = np.split(dark, np.flatnonzero(np.diff(dark) > 1) + 1)
    ticks_mm = np.array([(r.mean() + 0.5) / DPI * 25.4 for r in runs])  # page mm of each tick's centre
    assert len(ticks_mm) == 101
    np.testing.assert_allclose(ticks_mm, MARGIN_MM + np.arange(101), atol=0.05)


@pytest.mark.parametrize("args, names", [
    (["--mesh", "no_such_widget.ply"], "no_such_widget.ply"),
    (["--mesh", "bracket", "--dictionary", "DICT_9X9_1"], "--dictionary DICT_9X9_1"),
    (["--mesh", "bracket", "--dictionary", "DICT_4X4_50"], "--dictionary DICT_4X4_50"),
    (["--mesh", "bracket", "--square-mm", "-5"], "--square-mm -5"),
])
def test_bad_options_name_themselves(args, names, tmp_path, capsys):
    code, err = run_board([*args, "--out", str(tmp_path / "out")], capsys)
    assert_one_error(code, err, names)
    assert not (tmp_path / "out").exists()
