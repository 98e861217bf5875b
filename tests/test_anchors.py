"""k-means anchors with the 1 − IoU distance, box sizes, and the dataset command."""
import numpy as np
import pytest

from singleshot6d.data.anchors import main
from singleshot6d.model.anchors import box_sizes, kmeans_anchors, mean_iou
from singleshot6d.model.anchors import OCCLUSION_ANCHORS

TRUE = np.array([[1.0, 2.0], [3.0, 3.0], [2.0, 5.5]])  # (w, h) grid cells, sorted by area


def clustered(seed=0, per=200, noise=0.05):
    rng = np.random.default_rng(seed)
    boxes = np.concatenate([c * np.exp(rng.normal(0, noise, (per, 2))) for c in TRUE])
    return boxes[rng.permutation(len(boxes))]


def test_kmeans_recovers_known_clusters():
    anchors = kmeans_anchors(clustered(), 3, seed=0)
    np.testing.assert_allclose(anchors, TRUE, rtol=0.03)
    assert mean_iou(clustered(), anchors) > 0.9
    assert mean_iou(clustered(), anchors) > mean_iou(clustered(), TRUE[[0, 0, 0]])


def test_kmeans_is_deterministic_and_sorted_by_area():
    boxes = np.random.default_rng(5).uniform(0.5, 6.0, (300, 2))
    a = kmeans_anchors(boxes, 5, seed=3)
    np.testing.assert_array_equal(a, kmeans_anchors(boxes, 5, seed=3))
    area = a[:, 0] * a[:, 1]
    assert (np.diff(area) >= 0).all() and a.shape == (5, 2)


def test_kmeans_on_occlusion_like_boxes_is_close_to_released_anchors():
    """Boxes drawn around the released Occlusion anchors give those anchors back (IoU-wise)."""
    rng = np.random.default_rng(1)
    centres = np.array(OCCLUSION_ANCHORS)
    boxes = np.concatenate([c * np.exp(rng.normal(0, 0.03, (150, 2))) for c in centres])
    anchors = kmeans_anchors(boxes, 5, seed=0)
    assert mean_iou(boxes, anchors) == pytest.approx(mean_iou(boxes, centres), abs=0.01)


def test_box_sizes_in_grid_cells():
    pts = np.zeros((1, 9, 2))
    pts[0, 1:] = [[100, 50], [300, 50], [100, 250], [300, 250]] * 2  # a 200 × 200 px box of corners
    pts[0, 0] = [20, 150]  # centroid outside the corners' box
    np.testing.assert_allclose(box_sizes(pts, (640, 480), 13, "corners"), [[200 / 640 * 13, 200 / 480 * 13]])
    np.testing.assert_allclose(box_sizes(pts, (640, 480), 13, "all"), [[280 / 640 * 13, 200 / 480 * 13]])
    with pytest.raises(ValueError, match="points"):
        box_sizes(pts, (640, 480), 13, "mask")


def test_bad_input_raises():
    with pytest.raises(ValueError, match="at least 5"):
        kmeans_anchors(np.ones((3, 2)), 5)
    with pytest.raises(ValueError, match="positive"):
        kmeans_anchors(np.zeros((10, 2)), 2)
    with pytest.raises(ValueError, match=r"\(N,2\)"):
        kmeans_anchors(np.ones((10, 3)), 2)


def test_command_reads_both_layouts(tmp_path, capsys):
    from singleshot6d.data.synthesize import synthesize

    synthesize(tmp_path, objects=("duck", "bracket"), num_train=3, num_test=1, image_size=(160, 120), progress=False)
    outputs = []
    for layout in ("linemod", "bop"):
        assert main([str(tmp_path / layout), "--layout", layout, "--num", "2", "--grid", "5"]) == 0
        outputs.append(capsys.readouterr().out)
    assert "6 boxes" in outputs[0] and "anchors: [[" in outputs[0]
    assert outputs[0].splitlines()[-1] == outputs[1].splitlines()[-1]  # same frames, same anchors
    with pytest.raises(FileNotFoundError, match="train.txt"):
        main([str(tmp_path / "bop"), "--layout", "linemod"])
