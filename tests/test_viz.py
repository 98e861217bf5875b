"""Cuboid overlays, tiling, PNG output and curve plots."""
import cv2
import numpy as np
import pytest

from singleshot6d.geometry import LINEMOD_IMAGE_SIZE, LINEMOD_K, ObjectModel, bbox_corners, control_points, project, rotation_matrix
from singleshot6d.core.detection import DetectionEvaluator
from singleshot6d.metrics import PoseEvaluator
from singleshot6d.pose.viz import (
    CUBOID_EDGES,
    GT_COLOR,
    PRED_COLOR,
    draw_cuboid,
    draw_poses,
    overlay_grid,
    plot_add_curves,
    plot_pr_curves,
    plot_projection_curves,
    save_png,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_cuboid_edges_are_the_12_box_edges():
    corners = bbox_corners(np.array([[0.0, 0, 0], [1, 2, 3]]))
    assert len(CUBOID_EDGES) == 12 and len(set(CUBOID_EDGES)) == 12
    degree = np.bincount(np.array(CUBOID_EDGES).ravel(), minlength=9)
    assert degree[0] == 0 and (degree[1:] == 3).all()
    for a, b in CUBOID_EDGES:  # each edge is parallel to one axis of the box
        assert np.count_nonzero(corners[a - 1] != corners[b - 1]) == 1


def _points():
    v = np.array([[-0.05, -0.04, -0.03], [0.05, 0.04, 0.03]])
    R = rotation_matrix([1, 1, 0], 0.4)
    return project(control_points(v), LINEMOD_K, R, [0, 0, 0.6])


def test_draw_cuboid_draws_edges_and_centroid_in_color_on_a_copy():
    image = np.full((480, 640, 3), 30, np.uint8)
    pts = _points()
    out = draw_cuboid(image, pts, PRED_COLOR)
    assert (image == 30).all()  # pure: the input is untouched
    assert out.shape == image.shape and out.dtype == np.uint8
    for a, b in CUBOID_EDGES:
        mid = np.round((pts[a] + pts[b]) / 2).astype(int)
        assert tuple(out[mid[1], mid[0]]) == PRED_COLOR
    c = np.round(pts[0]).astype(int)
    assert tuple(out[c[1], c[0]]) == PRED_COLOR
    assert PRED_COLOR == (0, 0, 255) and GT_COLOR == (0, 255, 0)


def test_draw_poses_puts_prediction_over_ground_truth():
    image = np.zeros((480, 640, 3), np.uint8)
    pts = _points()
    out = draw_poses(image, points_gt=pts, points_pred=pts + [40, 0])
    c_gt, c_pred = np.round(pts[0]).astype(int), np.round(pts[0] + [40, 0]).astype(int)
    assert tuple(out[c_gt[1], c_gt[0]]) == GT_COLOR and tuple(out[c_pred[1], c_pred[0]]) == PRED_COLOR
    assert draw_poses(image) is not image


def test_draw_cuboid_skips_non_finite_points_and_checks_input():
    image = np.zeros((100, 100, 3), np.uint8)
    pts = np.full((9, 2), np.nan)
    assert (draw_cuboid(image, pts) == 0).all()
    far = np.array([[1e12, -1e12]] * 9)
    draw_cuboid(image, far)  # huge coordinates do not overflow
    with pytest.raises(ValueError, match=r"\(9,2\)"):
        draw_cuboid(image, np.zeros((8, 2)))
    with pytest.raises(ValueError, match="RGB uint8"):
        draw_cuboid(image.astype(np.float32), np.zeros((9, 2)))


def test_overlay_grid_tiles_images():
    imgs = [np.full((20, 30, 3), i * 40, np.uint8) for i in range(5)]
    imgs.append(np.full((10, 10, 3), 250, np.uint8))
    grid = overlay_grid(imgs, ncols=4, pad=2)
    assert grid.shape == (2 * 20 + 2, 4 * 30 + 3 * 2, 3)
    assert (grid[0:20, 32:62] == 40).all()  # second tile
    assert (grid[22:42, 0:30] == 160).all()  # fifth tile starts the second row
    assert (grid[22:32, 32:42] == 250).all() and (grid[32:42, 32:42] == 0).all()  # small tile, black fill
    assert (grid[22:42, 64:] == 255).all()  # empty cells stay white
    with pytest.raises(ValueError):
        overlay_grid([])


def test_save_png_round_trip(tmp_path):
    image = np.random.default_rng(0).integers(0, 256, size=(12, 16, 3), dtype=np.uint8)
    path = save_png(tmp_path / "sub" / "x.png", image)
    back = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(back, image)
    with pytest.raises(ValueError, match=".png"):
        save_png(tmp_path / "x.jpg", image)


def test_curve_plots_write_png(tmp_path):
    rng = np.random.default_rng(1)
    v = rng.normal(size=(200, 3)) * 0.03
    objects = {0: ObjectModel("ape", 0, v, np.zeros((0, 3), int), 0.1), 1: ObjectModel("glue", 1, v, np.zeros((0, 3), int), 0.1, True)}
    ev = PoseEvaluator(objects, image_size=LINEMOD_IMAGE_SIZE)
    for cls in objects:
        for _ in range(10):
            t = np.array([0, 0, 0.6])
            ev.add(cls, LINEMOD_K, np.eye(3), t, rotation_matrix([0, 1, 0], rng.uniform(0, 0.2)), t + rng.normal(size=3) * 0.01)
    summary = ev.summary()
    det = DetectionEvaluator(class_names={0: "ape"})
    det.add([0, 0], [0.9, 0.3], [[0, 0, 10, 10], [50, 50, 60, 60]], [0], [[0, 0, 10, 10]])
    for path in (
        plot_projection_curves(tmp_path / "proj.png", summary),
        plot_add_curves(tmp_path / "add.png", summary),
        plot_pr_curves(tmp_path / "pr.png", det.summary()),
    ):
        data = path.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000
        assert cv2.imread(str(path)).shape[0] > 200


def test_cuboids_have_a_dark_outline_and_labels_a_dark_backing():
    from singleshot6d.pose.viz import OUTLINE_COLOR, draw_label, draw_legend

    white = np.full((480, 640, 3), 255, np.uint8)
    pts = _points()
    out = draw_cuboid(white, pts, PRED_COLOR, thickness=2)
    a, b = CUBOID_EDGES[0]
    mid = (pts[a] + pts[b]) / 2
    normal = np.array([-(pts[b] - pts[a])[1], (pts[b] - pts[a])[0]])
    normal /= np.linalg.norm(normal)
    edge = np.round(mid + 2.0 * normal).astype(int)  # just beside the blue line: the outline
    assert out[edge[1], edge[0]].max() < 120
    assert (draw_cuboid(white, pts, outline=False) == 255).any(axis=2).sum() > 0
    legend = draw_legend(np.full((100, 200, 3), 255, np.uint8))
    assert tuple(legend[2, 2]) == OUTLINE_COLOR and (legend[:36, :16] == GT_COLOR).all(axis=2).any()
    assert (legend[:36, :16] == PRED_COLOR).all(axis=2).any()
    label = draw_label(np.full((60, 200, 3), 255, np.uint8), "score 0.93  2D err 3.1 px", (2, 40))
    assert (label[40:, :] == OUTLINE_COLOR).all(axis=2).sum() > 100  # clipped into the image, dark box


def test_pose_axes_point_along_the_rotated_axes():
    from singleshot6d.pose.viz import AXIS_COLORS, draw_axes

    image = np.zeros((480, 640, 3), np.uint8)
    out = draw_axes(image, LINEMOD_K, np.eye(3), np.array([0.0, 0.0, 0.6]), length=0.05)
    u0, v0 = LINEMOD_K[0, 2], LINEMOD_K[1, 2]
    x_end = int(round(u0 + LINEMOD_K[0, 0] * 0.05 / 0.6 * 0.5)), int(round(v0))
    assert tuple(out[x_end[1], x_end[0]]) == AXIS_COLORS[0]  # halfway along +x: the x colour
    behind = draw_axes(image, LINEMOD_K, np.eye(3), np.array([0.0, 0.0, -0.6]), length=0.05)
    assert (behind == 0).all()


def test_curves_mark_the_thresholds(tmp_path, monkeypatch):
    from singleshot6d.pose import viz

    seen = {}
    original = viz.plot_curves

    def spy(*args, **kwargs):
        seen.update(kwargs)
        return original(*args, **kwargs)

    monkeypatch.setattr(viz, "plot_curves", spy)
    summary = {"objects": {"duck": {"n": 2, "proj_curve": {"thresholds_px": [0, 5, 10], "accuracy": [0, 50, 100]},
                                    "add_metric": "ADD",
                                    "add_curve": {"fractions": [0.0, 0.1, 0.2], "accuracy": [0, 40, 90]}}},
               "mean": {}}
    assert viz.plot_projection_curves(tmp_path / "p.png", summary).stat().st_size > 1000
    assert seen["threshold"] == 5.0 and seen["threshold_label"] == "5 px"
    viz.plot_add_curves(tmp_path / "a.png", summary)
    assert seen["threshold"] == 0.1 and seen["threshold_label"] == "10% d"


def _pr_figure(tmp_path, monkeypatch, classes: dict):
    """The matplotlib figure :func:`plot_pr_curves` saves for ``classes``."""
    from singleshot6d.pose import viz

    saved = {}
    original = viz._save

    def keep(fig, path):
        saved["fig"] = fig
        return original(fig, path)

    monkeypatch.setattr(viz, "_save", keep)
    assert plot_pr_curves(tmp_path / "pr.png", {"classes": classes, "map50": 0.0}).stat().st_size > 1000
    ax = saved["fig"].axes[0]
    return [t.get_text() for t in ax.texts], ax.get_legend(), len(ax.lines)


def test_precision_recall_plot_says_when_nothing_was_detected(tmp_path, monkeypatch):
    """An untrained model: no empty plot reading "AP 0.0", but what happened, in words."""
    none = {"ape": {"cls": 0, "ap50": 0.0, "precision": [], "recall": [], "n_gt": 4, "n_det": 0},
            "cat": {"cls": 1, "ap50": 0.0, "precision": [], "recall": [], "n_gt": 4, "n_det": 0}}
    texts, legend, lines = _pr_figure(tmp_path, monkeypatch, none)
    assert texts == ["no detections yet"] and legend is None and lines == 0
    wrong = {**none, "cat": {"cls": 1, "ap50": 0.0, "precision": [0.0, 0.0], "recall": [0.0, 0.0], "n_gt": 4,
                             "n_det": 2}}
    texts, legend, lines = _pr_figure(tmp_path, monkeypatch, wrong)
    assert texts == ["no correct detection yet\n(2 match no ground truth)"] and legend is None
    found = {**none, "cat": {"cls": 1, "ap50": 25.0, "precision": [1.0, 0.5], "recall": [0.25, 0.25], "n_gt": 4,
                             "n_det": 2}}
    texts, legend, lines = _pr_figure(tmp_path, monkeypatch, found)
    assert texts == [] and lines == 1 and [t.get_text() for t in legend.get_texts()] == ["cat (AP 25.0)"]


def test_multi_object_tiles_name_the_object_of_each_label():
    from singleshot6d.evaluation.run import EvaluationRun, EvaluationSettings

    cube = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.05, 0.05) for z in (-0.05, 0.05)])
    objects = {c: ObjectModel(name, c, cube, np.zeros((0, 3), dtype=int), 0.17) for c, name in enumerate(["ape", "cat"])}
    errors = [(0.91, 3.14, 12.0), (None, None, None)]
    run = EvaluationRun("val", objects, {c: o.control_points for c, o in objects.items()}, "sqpnp_lm",
                        EvaluationSettings(), num_overlays=1)
    assert run.tile_labels([1, 0], errors) == ["cat: score 0.91  2D err 3.1 px", "ape: no estimate"]
    one = EvaluationRun("val", {0: objects[0]}, {0: objects[0].control_points}, "sqpnp_lm", EvaluationSettings(),
                        num_overlays=1)
    assert one.tile_labels([0], errors[:1]) == ["score 0.91  2D err 3.1 px"]
