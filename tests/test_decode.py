"""Decoding raw heads into detections and poses: released-decoder parity and behaviour by definition."""
import json

import numpy as np
import pytest
import torch

from singleshot6d.pose.decode import decode, estimate_poses
from singleshot6d.geometry import LINEMOD_K, control_points, project, rotation_matrix

W_IMG, H_IMG = 640, 480
BOX = control_points(np.array([[-0.04, -0.03, -0.05], [0.04, 0.03, 0.05]]))


def _logit(p):
    return float(np.log(p / (1 - p)))


def raw_from_points(points_px, cells, grid=13, num_anchors=1, num_classes=1, conf=0.9, image_size=(W_IMG, H_IMG),
                    background_conf=-12.0):
    """A raw head (1, A·(19+C), S, S) whose listed predictions decode to given points.

    ``points_px``: list of (9,2) px; ``cells``: list of (anchor, row, col, cls, conf)."""
    per = 19 + num_classes
    raw = torch.zeros(num_anchors, per, grid, grid, dtype=torch.float64)
    raw[:, 18] = background_conf
    for pts, (a, j, i, c, cf) in zip(points_px, cells):
        g = np.asarray(pts, dtype=np.float64) / np.asarray(image_size) * grid  # grid units
        off = g - np.array([i, j])
        raw[a, 0, j, i] = _logit(off[0, 0])
        raw[a, 1, j, i] = _logit(off[0, 1])
        raw[a, 2:18:2, j, i] = torch.tensor(off[1:, 0])
        raw[a, 3:18:2, j, i] = torch.tensor(off[1:, 1])
        raw[a, 18, j, i] = _logit(cf)
        if num_classes > 1:
            raw[a, 19:, j, i] = -10.0
            raw[a, 19 + c, j, i] = 10.0
    return raw.reshape(1, num_anchors * per, grid, grid)


def _pose_points(t, angle=0.4):
    R = rotation_matrix(np.array([0.3, 1.0, 0.2]), angle)
    return R, np.asarray(t, dtype=np.float64), project(BOX, LINEMOD_K, R, np.asarray(t, dtype=np.float64))


@pytest.mark.parametrize("case", ["single_s0_416", "single_s0_544"])
def test_single_matches_released_decoder(reference_dir, case):
    d = reference_dir / "forward" / case
    output = torch.tensor(np.load(d / "output.npy"))
    box = np.load(d / "decoded_box.npy")
    meta = json.loads((d / "meta.json").read_text())["decode"]
    (det,) = decode(output, 1, 1, (W_IMG, H_IMG), neighbourhood=False)[0]
    assert det.cell == tuple(meta["best_cell_row_col"])
    np.testing.assert_allclose(det.points / [W_IMG, H_IMG], box[:18].reshape(9, 2), atol=1e-5)
    np.testing.assert_allclose(det.points, meta["corners_px_640x480"], atol=1e-3)
    assert det.confidence == pytest.approx(box[18], abs=1e-6)
    assert det.class_prob == pytest.approx(box[19]) and det.cls == int(box[20])
    assert det.num_averaged == 1


def test_multi_matches_released_selection(reference_dir):
    d = reference_dir / "forward" / "multi_s0_416"
    output = torch.tensor(np.load(d / "output.npy"))
    by_class = np.load(d / "selected_box_by_class.npy")
    np.testing.assert_array_equal(np.load(d / "selected_box_cls0.npy"), by_class[0])
    dets = decode(output, 13, 5, (W_IMG, H_IMG), neighbourhood=False, selection="released", detection_threshold=0.05)[0]
    assert sorted(x.cls for x in dets) == list(range(13))
    for det in dets:
        row = by_class[det.cls]
        assert det.cls == int(row[20])
        np.testing.assert_allclose(det.points / [W_IMG, H_IMG], row[:18].reshape(9, 2), atol=1e-5)
        assert det.confidence == pytest.approx(row[18], abs=1e-6)
        assert det.class_prob == pytest.approx(row[19], abs=1e-6)
        assert det.score == pytest.approx(row[18] * row[19], abs=1e-6)
    # the paper's class-specific score picks other cells on this random network
    paper = {x.cls: x for x in decode(output, 13, 5, (W_IMG, H_IMG), neighbourhood=False)[0]}
    released = {x.cls: x for x in dets}
    assert any(paper[c].cell != released[c].cell for c in range(13))
    assert all(paper[c].score >= released[c].score - 1e-7 for c in range(13))


def test_known_points_come_back_exactly():
    _, _, p1 = _pose_points([0.05, 0.02, 0.7])
    _, _, p2 = _pose_points([-0.12, -0.05, 0.9], angle=1.2)
    cells = []
    for p, a, c, cf in ((p1, 1, 2, 0.95), (p2, 0, 0, 0.8)):
        i, j = (p[0] / [W_IMG, H_IMG] * 13).astype(int)
        cells.append((a, j, i, c, cf))
    raw = raw_from_points([p1, p2], cells, num_anchors=2, num_classes=3)
    for nb in (True, False):
        dets = decode(raw, 3, 2, (W_IMG, H_IMG), neighbourhood=nb, detection_threshold=0.5)[0]
        assert [d.cls for d in dets] == [2, 0]  # sorted by score; class 1 has no cell above 0.5
        np.testing.assert_allclose(dets[0].points, p1, atol=1e-6)
        np.testing.assert_allclose(dets[1].points, p2, atol=1e-6)
        assert dets[0].anchor == 1 and dets[0].cell == cells[0][1:3]
        assert dets[0].score == pytest.approx(0.95, abs=1e-4)
    # per-image sizes: the same raw head in a batch of two images of different sizes
    both = decode(torch.cat([raw, raw]), 3, 2, torch.tensor([[W_IMG, H_IMG], [2 * W_IMG, H_IMG]]))
    np.testing.assert_allclose(both[1][0].points, p1 * [2, 1], atol=1e-6)


def test_averaging_across_two_cells_beats_the_best_cell():
    """The object straddles cells (6,6) and (6,7); both predict it with opposite errors."""
    R, t, truth = _pose_points([0.0, 0.0, 0.8])
    shift = (6.99 / 13 * W_IMG) - truth[0, 0]  # the centroid lies just left of the boundary x = 7 cells
    truth = truth + [shift, 0.0]
    j = int(truth[0, 1] / H_IMG * 13)
    rng = np.random.default_rng(1)
    err = rng.normal(0, 3.0, (9, 2))
    err[0] = [-6.0, 0.5]  # each cell's centroid stays inside its own cell (6: 6.87, 7: 7.09 cells)
    a_pts, b_pts = truth + err, truth - 0.8 * err  # cell 6 (best, 0.9) and cell 7 (0.8)
    cells = [(0, j, 6, 0, 0.9), (0, j, 7, 0, 0.8)]
    raw = raw_from_points([a_pts, b_pts], cells)
    raw_weak = raw_from_points([a_pts, b_pts], [cells[0], (0, j, 7, 0, 0.4)])
    best = decode(raw, 1, 1, (W_IMG, H_IMG), neighbourhood=False)[0][0]
    avg = decode(raw, 1, 1, (W_IMG, H_IMG))[0][0]
    np.testing.assert_allclose(best.points, a_pts, atol=1e-6)
    np.testing.assert_allclose(avg.points, (0.9 * a_pts + 0.8 * b_pts) / 1.7, atol=1e-5)
    assert avg.num_averaged == 2 and avg.cell == (j, 6)
    err_best = np.linalg.norm(best.points - truth, axis=1).mean()
    err_avg = np.linalg.norm(avg.points - truth, axis=1).mean()
    assert err_avg < 0.2 * err_best
    # a neighbour below the 0.5 threshold is ignored; the threshold is an argument
    weak = decode(raw_weak, 1, 1, (W_IMG, H_IMG))[0][0]
    np.testing.assert_allclose(weak.points, a_pts, atol=1e-6)
    assert decode(raw_weak, 1, 1, (W_IMG, H_IMG), neighbourhood_threshold=0.3)[0][0].num_averaged == 2


def test_detection_threshold_and_empty_images():
    raw = torch.zeros(2, 20, 13, 13)
    raw[:, 18] = -5.0  # conf 0.0067 everywhere
    assert decode(raw, 1, 1, (W_IMG, H_IMG), detection_threshold=0.01) == [[], []]
    assert [len(d) for d in decode(raw, 1, 1, (W_IMG, H_IMG))] == [1, 1]  # threshold 0: the best cell is always reported


def test_several_instances_per_class_with_nms():
    _, _, p1 = _pose_points([-0.15, 0.0, 0.8])
    _, _, p2 = _pose_points([0.15, 0.05, 0.8])
    cells = []
    for p, cf in ((p1, 0.9), (p2, 0.85)):
        i, j = (p[0] / [W_IMG, H_IMG] * 13).astype(int)
        cells.append((0, j, i, 0, cf))
    # a near-duplicate of instance 1 from the other anchor of its cell must be suppressed
    _, j, i, c, _ = cells[0]
    raw = raw_from_points([p1, p2, p1 + 2.0], cells + [(1, j, i, c, 0.7)], num_anchors=2)
    kw = dict(num_classes=1, num_anchors=2, image_size=(W_IMG, H_IMG), neighbourhood=False, detection_threshold=0.5)
    dets = decode(raw, max_per_class=3, **kw)[0]
    assert len(dets) == 2
    np.testing.assert_allclose(dets[0].points, p1, atol=1e-6)
    np.testing.assert_allclose(dets[1].points, p2, atol=1e-6)
    assert len(decode(raw, max_per_class=3, nms_iou=0.99, **kw)[0]) == 3
    assert len(decode(raw, max_per_class=1, **kw)[0]) == 1


def test_estimate_poses_recovers_the_pose():
    R, t, pts = _pose_points([0.03, -0.02, 0.75])
    i, j = (pts[0] / [W_IMG, H_IMG] * 13).astype(int)
    raw = raw_from_points([pts], [(0, j, i, 0, 0.9)])
    dets = decode(raw, 1, 1, (W_IMG, H_IMG))
    for method in ("epnp_lm", "iterative"):
        (det,) = estimate_poses(dets, {0: BOX}, LINEMOD_K, method=method)[0]
        assert det.pnp_ok
        np.testing.assert_allclose(det.R, R, atol=1e-5)
        np.testing.assert_allclose(det.t, t, atol=1e-6)
    assert dets[0][0].R is None  # the input detections are not modified
    (det_b,) = estimate_poses(dets, {0: BOX}, LINEMOD_K[None])[0]
    assert det_b.pnp_ok


def test_failed_pnp_is_flagged_never_nan():
    R, t, pts = _pose_points([0.0, 0.0, 0.8])
    i, j = (pts[0] / [W_IMG, H_IMG] * 13).astype(int)
    raw = raw_from_points([pts], [(0, j, i, 0, 0.9)])
    collapsed = raw.clone().view(20, 13, 13)
    collapsed[2:18, j, i] = 0.3  # all 8 corners on one spot, centroid elsewhere: collinear
    nan_raw = raw.clone().view(20, 13, 13)
    nan_raw[4, j, i] = float("nan")
    for bad in (collapsed, nan_raw):
        (det,) = estimate_poses(decode(bad.view(1, 20, 13, 13), 1, 1, (W_IMG, H_IMG), neighbourhood=False), {0: BOX}, LINEMOD_K)[0]
        assert not det.pnp_ok and det.pnp_reason
        assert np.isfinite(det.R).all() and np.isfinite(det.t).all()
        np.testing.assert_array_equal(det.R, np.eye(3))


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="channels"):
        decode(torch.zeros(1, 20, 13, 13), num_classes=13, num_anchors=5, image_size=(W_IMG, H_IMG))
    with pytest.raises(ValueError, match="selection"):
        decode(torch.zeros(1, 20, 13, 13), 1, 1, (W_IMG, H_IMG), selection="best")
    dets = decode(torch.zeros(1, 20, 13, 13), 1, 1, (W_IMG, H_IMG))
    with pytest.raises(ValueError, match="class 0"):
        estimate_poses(dets, {3: BOX}, LINEMOD_K)
    with pytest.raises(ValueError, match="K must be"):
        estimate_poses(dets, {0: BOX}, np.zeros((2, 3, 3)))
