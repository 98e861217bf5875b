"""The capture benchmarks: `benchmarks.capture` measures the labeller against a rendered capture's truth
(its table, the rejections, the 95 % print named), `benchmarks.own_object` writes the same photos with
their true labels as a dataset the checker passes, in the labeller's split."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from singleshot6d.benchmarks import capture as capture_benchmark
from singleshot6d.benchmarks.own_object import NAME, truth_dataset
from singleshot6d.capture import board as board_tool
from singleshot6d.capture.dataset import write_ply
from singleshot6d.capture.synth import synthesize_capture
from singleshot6d.data.check import check_dataset
from singleshot6d.data.linemod import read_label_file
from singleshot6d.data.meshes import get_mesh
from singleshot6d.geometry import control_points, project


def test_projection_errors_are_zero_at_the_truth_and_grow_with_a_wrong_focal_length():
    vertices = np.random.default_rng(0).uniform(-0.05, 0.05, (50, 3))
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    pose = (np.eye(3), np.array([0.0, 0.0, 0.5]))
    assert capture_benchmark.projection_errors(vertices, K, [pose], K, [pose])[0] == pytest.approx(0.0, abs=1e-9)
    wider = K.copy()
    wider[0, 0] = wider[1, 1] = 606.0  # 1 % more focal length: points 1 % farther from the centre
    error = capture_benchmark.projection_errors(vertices, wider, [pose], K, [pose])[0]
    expected = np.linalg.norm(vertices[:, :2] / (vertices[:, 2:] + 0.5) * 6.0, axis=1).mean()
    assert error == pytest.approx(expected, rel=1e-9)


@pytest.mark.slow
def test_the_capture_benchmark_prints_its_table_the_rejections_and_the_95_percent_print(tmp_path, capsys):
    results = tmp_path / "results"
    capture_benchmark.main(["--views", "10", "--work", str(tmp_path / "work"), "--results", str(results)])
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| none") or line.startswith("| +")
            or line.startswith("| -")]
    assert len(rows) == 2, out  # no placement error, and the misplaced object
    assert "Rejected photos (exact placement):" in out and "Rejected photos (misplaced placement):" in out
    assert "printed at 95%" in out and "--board-scale 0.95" in out
    record = json.loads(next(results.glob("capture-*.json")).read_text())
    assert record["command"].startswith("python -m singleshot6d.benchmarks.capture --views 10")


def test_the_true_labels_of_a_capture_are_a_dataset_in_the_given_split(tmp_path):
    mesh = tmp_path / "camera.ply"
    write_ply(get_mesh("camera"), mesh)
    board_tool.main(["--mesh", str(mesh), "--out", str(tmp_path / "board")])
    capture = tmp_path / "capture"
    truth = synthesize_capture(tmp_path / "board" / "board.json", capture, mesh=str(mesh), views=4, size=(320, 240),
                               span_px=(80.0, 120.0), progress=False)
    camera = truth_dataset(capture, tmp_path / "truth", str(mesh), ["000000.jpg", "000002.jpg"],
                           ["000001.jpg", "000003.jpg"])
    folder = tmp_path / "truth" / NAME
    assert camera == folder / "camera.json"
    assert [Path(line).name for line in (folder / "train.txt").read_text().split()] == ["000000.jpg", "000002.jpg"]
    assert len((folder / "test.txt").read_text().split()) == 2
    report = check_dataset(tmp_path / "truth", samples=0, K=np.asarray(truth["K"]))
    assert report.ok, report.format()
    # the dataset's frames are the photos in their order: frame 1 is photo 1, with its true pose
    label = read_label_file(folder / "labels" / "000001.txt")[0]
    photo = truth["photos"][1]
    points = project(control_points(board_tool.read_mesh(str(mesh), 1.0).vertices), np.asarray(truth["K"]),
                     np.asarray(photo["R"]), np.asarray(photo["t"]))
    assert np.allclose(label[1:19].reshape(9, 2) * [320, 240], points, atol=1e-3)
