"""Pose metrics against their definitions (docs/metrics.md) and the released code's numbers."""
import numpy as np
import pytest
import trimesh
import cv2

from singleshot6d.geometry import LINEMOD_IMAGE_SIZE as LINEMOD_SIZE, LINEMOD_K, ObjectModel, project, random_rotation, rotation_matrix
from singleshot6d.core.bop_csv import BopResult, read_bop_csv, write_bop_csv
from singleshot6d.core.detection import DetectionEvaluator, average_precision, box_iou, detection_box, match_detections
from singleshot6d.core.raster import is_closed_outward, rasterize_triangles, render_mask
from singleshot6d.metrics import (
    PoseEvaluator,
    add_error,
    add_errors,
    adds_error,
    adds_errors,
    mask_iou,
    projection_error,
    projection_errors,
    rotation_error_deg,
    rotation_errors_deg,
    translation_error,
)

K = LINEMOD_K
T0 = np.array([0.01, -0.02, 0.5])


@pytest.fixture(scope="module")
def duck():
    """An asymmetric closed mesh (a sphere with a bump), metres."""
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    v = np.asarray(m.vertices).copy()
    v[:, 0] *= 1.5
    v[v[:, 2] > 0.03] += [0.0, 0.02, 0.0]
    return v, np.asarray(m.faces)


@pytest.fixture(scope="module")
def reference(reference_dir):
    d = reference_dir / "metrics"
    poses = np.load(d / "poses.npz")
    return {
        "vertices": np.load(d / "vertices.npy"),
        "K": np.load(d / "K.npy"),
        "poses": tuple(poses[k] for k in ("R_gt", "t_gt", "R_est", "t_est")),
        "ref": np.load(d / "metrics_ref.npz"),
        "diameter": 0.11136413108880233,
    }


# ----------------------------------------------------------------------------- definitions
def test_identity_pose_gives_zero_errors(duck):
    v, f = duck
    R = random_rotation(np.random.default_rng(0))
    assert projection_error(v, K, R, T0, R, T0) == 0.0
    assert add_error(v, R, T0, R, T0) == 0.0
    assert adds_error(v, R, T0, R, T0) == pytest.approx(0.0, abs=1e-15)  # R̂ᵀR rounds
    assert rotation_error_deg(R, R) == pytest.approx(0.0, abs=1e-5)
    assert translation_error(T0, T0) == 0.0
    assert mask_iou(v, f, K, R, T0, R, T0) == 1.0


@pytest.mark.parametrize("angle_deg", [0.5, 5.0, 37.0, 90.0, 179.0, 180.0])
def test_known_rotation_gives_known_angle(angle_deg):
    R_gt = random_rotation(np.random.default_rng(1))
    R_est = rotation_matrix([0.3, -1.0, 0.2], np.radians(angle_deg)) @ R_gt
    assert rotation_error_deg(R_gt, R_est) == pytest.approx(angle_deg, abs=1e-5)


def test_rotation_error_clips_rounding():
    R = np.eye(3) * (1 + 1e-12)  # trace slightly above 3: arccos would give NaN without the clip
    assert rotation_error_deg(R, R) == 0.0
    assert rotation_error_deg(np.eye(3), -np.eye(3)) == pytest.approx(180.0)  # trace −3 → arccos(−2) clipped


def test_pure_translation_gives_add_equal_to_the_shift(duck):
    v, _ = duck
    R = random_rotation(np.random.default_rng(2))
    shift = np.array([0.003, -0.004, 0.012])  # 13 mm
    d = np.linalg.norm(shift)
    assert add_error(v, R, T0, R, T0 + shift) == pytest.approx(d, rel=1e-12)
    assert translation_error(T0, T0 + shift) == pytest.approx(d, rel=1e-12)
    assert 0 < adds_error(v, R, T0, R, T0 + shift) <= d
    # the 2D projection error of a pure depth shift is smaller than of a lateral one of the same size
    assert projection_error(v, K, R, T0, R, T0 + [0, 0, d]) < projection_error(v, K, R, T0, R, T0 + [d, 0, 0])


def test_adds_is_zero_for_a_rotation_by_the_symmetry_while_add_is_not():
    # a box grid is symmetric under 180° about z: the vertex set maps onto itself
    g = np.linspace(-1, 1, 5)
    v = np.stack(np.meshgrid(g * 0.05, g * 0.03, g * 0.02), -1).reshape(-1, 3)
    R_gt = random_rotation(np.random.default_rng(3))
    R_est = R_gt @ rotation_matrix([0, 0, 1], np.pi)
    assert adds_error(v, R_gt, T0, R_est, T0) == pytest.approx(0.0, abs=1e-12)
    assert add_error(v, R_gt, T0, R_est, T0) > 0.02
    assert rotation_error_deg(R_gt, R_est) == pytest.approx(180.0)


def test_adds_equals_brute_force_nearest_neighbour(duck):
    v, _ = duck
    rng = np.random.default_rng(4)
    R_gt, R_est = random_rotation(rng), random_rotation(rng)
    gt, est = v @ R_gt.T + T0, v @ R_est.T + T0 + 0.01
    brute = np.sqrt(((gt[:, None] - est[None]) ** 2).sum(-1)).min(1).mean()
    assert adds_error(v, R_gt, T0, R_est, T0 + 0.01) == pytest.approx(brute, rel=1e-12)


def _brute_adds(v, R_gt, t_gt, R_est, t_est):
    """ADD-S by its definition: the full pairwise distance matrix between both posed vertex sets."""
    gt, est = v @ R_gt.T + t_gt, v @ R_est.T + t_est
    return np.sqrt(((gt[:, None] - est[None]) ** 2).sum(-1)).min(1).mean()


def test_adds_equals_brute_force_on_random_poses_and_a_symmetric_object(duck):
    v_duck, _ = duck
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.08, sections=24).vertices  # symmetric about z
    rng = np.random.default_rng(11)
    for v in (v_duck[:700], cyl):
        for k in range(6):
            R_gt = random_rotation(rng)
            t_gt = T0 + rng.normal(size=3) * 0.02
            # small and large errors, and (for the cylinder) a rotation about its own axis
            R_est = R_gt @ rotation_matrix([0, 0, 1], rng.uniform(0, 2 * np.pi)) if k == 0 else random_rotation(rng)
            t_est = t_gt + rng.normal(size=3) * (0.001 if k < 2 else 0.03)
            assert adds_error(v, R_gt, t_gt, R_est, t_est) == pytest.approx(_brute_adds(v, R_gt, t_gt, R_est, t_est), rel=1e-12)
    # rotated about the symmetry axis by a multiple of 360°/24: every vertex lands on one
    R = random_rotation(rng)
    assert adds_error(cyl, R, T0, R @ rotation_matrix([0, 0, 1], 5 * 2 * np.pi / 24), T0) == pytest.approx(0.0, abs=1e-12)


def test_cached_model_grid_never_changes_the_result():
    from singleshot6d.core.nearest import model_grid

    rng = np.random.default_rng(12)
    v = rng.normal(size=(300, 3)) * 0.05
    pose = (random_rotation(rng), T0, random_rotation(rng), T0 + 0.01)
    first = adds_error(v, *pose)
    assert model_grid(v) is model_grid(v.copy())  # the same points: one index
    v[5:50] += 0.02  # changed in place, first/middle/last vertex kept: the cache key is the same
    changed = adds_error(v, *pose)
    assert changed == pytest.approx(_brute_adds(v, *pose), rel=1e-12) and changed != pytest.approx(first)
    w = v.copy()
    w[1:-1] = rng.normal(size=(298, 3)) * 0.05  # another mesh sharing the key vertices
    assert adds_error(w, *pose) == pytest.approx(_brute_adds(w, *pose), rel=1e-12)
    assert adds_error(v, *pose) == pytest.approx(_brute_adds(v, *pose), rel=1e-12)
    assert adds_error(v.astype(np.float32), *pose) == pytest.approx(_brute_adds(v.astype(np.float32).astype(np.float64), *pose), rel=1e-12)


def test_batched_functions_equal_the_per_pose_ones(duck):
    v, _ = duck
    rng = np.random.default_rng(5)
    R_gt = np.stack([random_rotation(rng) for _ in range(6)])
    R_est = np.stack([random_rotation(rng) for _ in range(6)])
    t_gt = T0 + rng.normal(size=(6, 3)) * 0.01
    t_est = T0 + rng.normal(size=(6, 3)) * 0.01
    Ks = np.stack([K * [[1 + 0.1 * i], [1], [1]] for i in range(6)])
    Ks[:, 2] = [0, 0, 1]
    np.testing.assert_allclose(
        projection_errors(v, Ks, R_gt, t_gt, R_est, t_est),
        [projection_error(v, Ks[i], R_gt[i], t_gt[i], R_est[i], t_est[i]) for i in range(6)],
    )
    np.testing.assert_allclose(add_errors(v, R_gt, t_gt, R_est, t_est), [add_error(v, *p) for p in zip(R_gt, t_gt, R_est, t_est)])
    np.testing.assert_allclose(adds_errors(v, R_gt, t_gt, R_est, t_est), [adds_error(v, *p) for p in zip(R_gt, t_gt, R_est, t_est)])
    np.testing.assert_allclose(rotation_errors_deg(R_gt, R_est), [rotation_error_deg(a, b) for a, b in zip(R_gt, R_est)])
    with pytest.raises(ValueError, match="differ in length"):
        add_errors(v, R_gt, t_gt[:3], R_est, t_est)


def test_projection_error_matches_its_definition(duck):
    v, _ = duck
    rng = np.random.default_rng(6)
    R_gt, R_est = random_rotation(rng), random_rotation(rng)
    expected = np.linalg.norm(project(v, K, R_gt, T0) - project(v, K, R_est, T0 + 0.005), axis=1).mean()
    assert projection_error(v, K, R_gt, T0, R_est, T0 + 0.005) == pytest.approx(expected, rel=1e-12)


# ----------------------------------------------------------------------------- silhouettes
def test_iou_of_disjoint_poses_is_zero_and_of_a_shift_is_in_between(duck):
    v, f = duck
    R = random_rotation(np.random.default_rng(7))
    assert mask_iou(v, f, K, R, T0, R, T0 + [0.2, 0, 0]) == 0.0
    partial = mask_iou(v, f, K, R, T0, R, T0 + [0.03, 0, 0])
    assert 0.0 < partial < 1.0
    assert mask_iou(v, f, K, R, T0, R, [5.0, 0, 0.5]) == 0.0  # estimate out of view
    assert mask_iou(v, f, K, R, [5.0, 0, 0.5], R, [5.0, 0, 0.5]) == 0.0  # nothing visible at all


def test_iou_of_the_same_square_shifted_by_half():
    v = np.array([[-0.05, -0.05, 0], [0.05, -0.05, 0], [0.05, 0.05, 0], [-0.05, 0.05, 0]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    Kp = np.array([[1000.0, 0, 320], [0, 1000.0, 240], [0, 0, 1]])
    # 100×100 px square shifted 50 px: IoU = 50/150 (±1 px of boundary pixels)
    iou = mask_iou(v, f, Kp, np.eye(3), [0, 0, 1.0], np.eye(3), [0.05, 0, 1.0])
    assert iou == pytest.approx(1 / 3, abs=0.01)


def test_rasterizer_equals_point_in_triangle_test():
    rng = np.random.default_rng(8)
    pts = rng.uniform([-20, -20], [90, 70], size=(40, 2))
    faces = rng.integers(0, 40, size=(25, 3))
    mask = rasterize_triangles(pts, faces, (80, 60))
    ys, xs = np.mgrid[0:60, 0:80]
    pix = np.stack([xs, ys], -1).reshape(-1, 2).astype(float)
    expected = np.zeros(len(pix), bool)
    # zero-area triangles (repeated index) cover nothing in the rasteriser; drop them from the reference
    for a, b, c in pts[faces]:
        area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        if area == 0:
            continue
        d = [(q[0] - p[0]) * (pix[:, 1] - p[1]) - (q[1] - p[1]) * (pix[:, 0] - p[0]) for p, q in ((a, b), (b, c), (c, a))]
        expected |= np.all([x * np.sign(area) >= 0 for x in d], 0)
    np.testing.assert_array_equal(mask.reshape(-1), expected)


def test_silhouette_agrees_with_per_face_opencv_fill(duck):
    """A per-face cv2.fillConvexPoly loop (slow, independent) gives the same silhouette up to
    boundary pixels; a single cv2.fillPoly over all faces would not (even-odd rule)."""
    v, f = duck
    R = random_rotation(np.random.default_rng(9))
    ours = render_mask(v, f, K, R, T0, LINEMOD_SIZE)
    uv = project(v, K, R, T0)
    ref = np.zeros((480, 640), np.uint8)
    for tri in np.round(uv[f] * 16).astype(np.int32):
        cv2.fillConvexPoly(ref, tri, 1, cv2.LINE_8, 4)
    ref = ref.astype(bool)
    assert (ours & ref).sum() / (ours | ref).sum() > 0.97
    even_odd = np.zeros((480, 640), np.uint8)
    cv2.fillPoly(even_odd, list(np.round(uv[f]).astype(np.int32)), 1)
    assert even_odd.sum() < 0.9 * ref.sum()  # why the rasteriser is not one fillPoly call


def test_silhouette_of_a_torus_keeps_its_hole():
    m = trimesh.creation.torus(major_radius=0.05, minor_radius=0.012)
    mask = render_mask(np.asarray(m.vertices), np.asarray(m.faces), K, np.eye(3), [0, 0, 0.5], LINEMOD_SIZE)
    cx, cy = np.round(LINEMOD_K[:2, 2]).astype(int)
    assert not mask[cy, cx]  # the centre of the ring is background
    assert mask[cy, cx + int(round(572.4 * 0.05 / 0.5))]  # the ring itself is covered


def test_closed_meshes_render_the_same_silhouette_from_front_faces_only(duck):
    v, f = duck
    torus = trimesh.creation.torus(major_radius=0.05, minor_radius=0.012)
    rng = np.random.default_rng(13)
    for verts, faces in ((v, f), (np.asarray(torus.vertices), np.asarray(torus.faces))):
        assert is_closed_outward(verts, faces)
        assert not is_closed_outward(verts, faces[:, ::-1])  # inward faces
        assert not is_closed_outward(verts, faces[10:])  # a hole
        two = np.vstack([faces, faces[:, ::-1] + len(verts)])  # a second body, inside out
        assert not is_closed_outward(np.vstack([verts, 0.5 * verts + 0.3]), two)  # total volume > 0
        for _ in range(4):
            R, t = random_rotation(rng), np.array([0.0, 0.01, rng.uniform(0.3, 0.8)])
            np.testing.assert_array_equal(render_mask(verts, faces, K, R, t, LINEMOD_SIZE, closed=True),
                                          render_mask(verts, faces, K, R, t, LINEMOD_SIZE))


def test_mask_iou_needs_faces(duck):
    v, _ = duck
    with pytest.raises(ValueError, match="faces"):
        mask_iou(v, np.zeros((0, 3), int), K, np.eye(3), T0, np.eye(3), T0)


def test_faces_behind_the_camera_are_dropped():
    """A face in front of the camera, one behind it (its mirror image would fall in view) and one
    reaching behind it: only the first is drawn."""
    v = np.array([[-0.05, -0.05, 0.5], [0.05, -0.05, 0.5], [0.0, 0.05, 0.5],  # in front
                  [-0.05, -0.05, -0.5], [0.05, -0.05, -0.5], [0.0, 0.05, -0.5],  # behind
                  [0.1, 0.0, 0.5], [0.2, 0.0, 0.5], [0.15, 0.05, -0.01]])  # one vertex behind
    front, behind, across = [[0, 1, 2]], [[3, 4, 5]], [[6, 7, 8]]
    draw = lambda faces, vertices=v: render_mask(vertices, faces, K, np.eye(3), np.zeros(3), LINEMOD_SIZE)  # noqa: E731
    mask = draw(front + behind + across)
    assert mask.dtype == bool and mask.shape == (480, 640) and mask.any()
    np.testing.assert_array_equal(mask, draw(front))
    assert not draw(behind).any() and not draw(across).any()
    assert draw(behind, v * [1, 1, -1]).any()  # the behind face, brought in front, is in view
    assert draw(across, np.where(v[:, 2:] < 0, v * [1, 1, -1] + [0, 0, 0.5], v)).any()


# ----------------------------------------------------------------------------- reference parity
def test_per_pose_metrics_match_reference(reference):
    """valid.py's numbers on 20 pose pairs. The reference projects in float32 (atol 1e-4 px)."""
    v, Kr, poses, ref = reference["vertices"], reference["K"], reference["poses"], reference["ref"]
    np.testing.assert_allclose(projection_errors(v, Kr, *poses), ref["pixel_dist_2d_proj"], atol=1e-4)
    np.testing.assert_allclose(add_errors(v, *poses), ref["add_vertex_dist"], atol=1e-9)
    np.testing.assert_allclose(adds_errors(v, *poses), ref["adds_adi_dist"], atol=1e-9)
    np.testing.assert_allclose(rotation_errors_deg(poses[0], poses[2]), ref["angle_dist_deg"], atol=1e-9)
    trans = [translation_error(a, b) for a, b in zip(poses[1], poses[3])]
    np.testing.assert_allclose(trans, ref["trans_dist"], atol=1e-9)
    from singleshot6d.geometry import control_points

    # corner9_mean_px: the same projection error over the 9 control points
    np.testing.assert_allclose(projection_errors(control_points(v), Kr, *poses), ref["corner9_mean_px"], atol=1e-4)
    for i in range(len(poses[0])):
        np.testing.assert_allclose(project(control_points(v), Kr, poses[0][i], poses[1][i]), ref["projected_9pts_gt_px"][i], atol=1e-3)


def _evaluator(reference, symmetric, adds_for_symmetric=True):
    obj = ObjectModel("ref", 0, reference["vertices"], np.zeros((0, 3), int), reference["diameter"], symmetric)
    ev = PoseEvaluator({0: obj}, adds_for_symmetric=adds_for_symmetric, image_size=LINEMOD_SIZE)
    for i, pose in enumerate(zip(*reference["poses"])):
        ev.add(0, reference["K"], *pose, image_key=i)
    return ev


def test_accuracy_flags_match_reference(reference):
    """The reference counts a pose correct at ≤ threshold, the definition (and this code) at <;
    no pair lies within 0.29 px / 0.07 mm / 0.086° of a threshold, so the flags agree."""
    ref = reference["ref"]
    s = _evaluator(reference, symmetric=False).summary()["objects"]["ref"]
    assert s["proj5"] == pytest.approx(100 * ref["acc_2d_proj"].mean()) == 50.0
    assert s["add10"] == pytest.approx(100 * ref["acc_add_10pct"].mean()) == 75.0
    assert s["5cm5deg"] == pytest.approx(100 * ref["acc_5cm5deg"].mean()) == 65.0
    assert s["iou50"] is None  # no faces: IoU skipped
    assert s["proj_err_mean_px"] == pytest.approx(7.391205769777298, abs=1e-4)
    assert s["add_err_mean_m"] == pytest.approx(0.009467118248135151, abs=1e-9)
    assert s["rot_err_mean_deg"] == pytest.approx(4.294274117043473, abs=1e-9)
    assert s["trans_err_mean_m"] == pytest.approx(0.0085420159375801, abs=1e-9)


def test_symmetric_objects_use_adds_unlike_the_released_code(reference):
    """valid.py never called its `adi`: symmetric objects were scored with ADD (docs/method.md, "Released-code differences"). The
    definition uses ADD-S; ``adds_for_symmetric=False`` reproduces the released behaviour."""
    ref = reference["ref"]
    sym = _evaluator(reference, symmetric=True).summary()["objects"]["ref"]
    assert sym["add_metric"] == "ADD-S" and sym["add10"] == pytest.approx(100 * ref["acc_adds_10pct"].mean()) == 100.0
    released = _evaluator(reference, symmetric=True, adds_for_symmetric=False).summary()["objects"]["ref"]
    assert released["add_metric"] == "ADD" and released["add10"] == 75.0


# ----------------------------------------------------------------------------- evaluator
def _perturbed_set(rng, n):
    out = []
    for i in range(n):
        R_gt = random_rotation(rng)
        t_gt = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.4, 0.9)])
        if i % 7 == 3:
            out.append((R_gt, t_gt, None, None))  # no estimate
            continue
        R_est = rotation_matrix(rng.normal(size=3), np.radians(rng.uniform(0, 25))) @ R_gt
        t_est = t_gt + rng.normal(size=3) * rng.uniform(0.0, 0.04)
        out.append((R_gt, t_gt, R_est, t_est))
    return out


def test_evaluator_summary_equals_a_per_pose_loop(duck):
    v, f = duck
    rng = np.random.default_rng(10)
    objects = {
        0: ObjectModel("duck", 0, v, f, 0.12, symmetric=False, obj_id=9),
        3: ObjectModel("bowl", 3, v[::2], np.zeros((0, 3), int), 0.1, symmetric=True, obj_id=10),
        5: ObjectModel("unused", 5, v, f, 0.1),
    }
    data = {0: _perturbed_set(rng, 30), 3: _perturbed_set(rng, 22)}
    ev = PoseEvaluator(objects, image_size=LINEMOD_SIZE)
    for cls, poses in data.items():
        for i, p in enumerate(poses):
            ev.add(cls, K, *p, image_key=(cls, i))
    summary = ev.summary()
    for cls, poses in data.items():
        obj = objects[cls]
        s = summary["objects"][obj.name]
        n = len(poses)
        proj, add, rot, trans, iou = [], [], [], [], []
        for R_gt, t_gt, R_est, t_est in poses:
            if R_est is None:
                continue
            proj.append(projection_error(obj.vertices, K, R_gt, t_gt, R_est, t_est))
            add.append((adds_error if obj.symmetric else add_error)(obj.vertices, R_gt, t_gt, R_est, t_est))
            rot.append(rotation_error_deg(R_gt, R_est))
            trans.append(translation_error(t_gt, t_est))
            if len(obj.faces):
                iou.append(mask_iou(obj.vertices, obj.faces, K, R_gt, t_gt, R_est, t_est))
        proj, add, rot, trans, iou = map(np.array, (proj, add, rot, trans, iou))
        pct = lambda ok: 100.0 * np.sum(ok) / n  # noqa: E731  missing estimates count as failures
        assert s["n"] == n and s["n_missing"] == sum(p[2] is None for p in poses) > 0
        assert s["proj5"] == pytest.approx(pct(proj < 5))
        for frac, key in ((0.1, "add10"), (0.3, "add30"), (0.5, "add50")):
            assert s[key] == pytest.approx(pct(add < frac * obj.diameter))
        assert s["5cm5deg"] == pytest.approx(pct((trans < 0.05) & (rot < 5)))
        assert s["proj_curve"]["accuracy"] == pytest.approx([pct(proj < th) for th in range(51)])
        assert s["add_curve"]["accuracy"] == pytest.approx([pct(add < k / 100 * obj.diameter) for k in range(51)])
        assert s["proj_err_median_px"] == pytest.approx(np.median(proj))
        assert s["add_err_mean_m"] == pytest.approx(add.mean())
        assert s["rot_err_median_deg"] == pytest.approx(np.median(rot))
        assert s["trans_err_mean_m"] == pytest.approx(trans.mean())
        if len(obj.faces):
            assert s["iou50"] == pytest.approx(pct(iou > 0.5)) and 0 < s["iou50"] < 100
        else:
            assert s["iou50"] is None and s["iou_mean"] is None
        assert 0 < s["proj5"] < 100 and 0 < s["add10"] < 100  # the set exercises both outcomes
    # objects without poses are left out of the mean; IoU is averaged over objects with faces
    mean = summary["mean"]
    assert summary["objects"]["unused"]["n"] == 0 and summary["objects"]["unused"]["proj5"] is None
    assert mean["proj5"] == pytest.approx((summary["objects"]["duck"]["proj5"] + summary["objects"]["bowl"]["proj5"]) / 2)
    assert mean["iou50"] == pytest.approx(summary["objects"]["duck"]["iou50"])
    assert mean["n"] == 52
    flat = ev.flat_summary(summary)
    assert {"proj5", "add10", "add30", "add50", "iou50", "5cm5deg", "duck/proj5", "bowl/add10"} <= set(flat)
    assert "bowl/iou50" not in flat and "unused/proj5" not in flat


def test_evaluator_identity_poses_give_100_percent(duck):
    v, f = duck
    ev = PoseEvaluator({0: ObjectModel("duck", 0, v, f, 0.12)}, image_size=LINEMOD_SIZE)
    rng = np.random.default_rng(11)
    for _ in range(5):
        R = random_rotation(rng)
        ev.add(0, K, R, T0, R, T0)
    s = ev.summary()["mean"]
    assert all(s[k] == 100.0 for k in ("proj5", "add10", "add30", "add50", "iou50", "5cm5deg"))
    assert s["proj_curve"]["accuracy"][0] == 0.0  # "< 0 px" is never true
    ev.add(0, K, np.eye(3), T0, np.full((3, 3), np.nan), T0)  # a garbage estimate is a missing one
    s = ev.summary()["objects"]["duck"]
    assert s["n_missing"] == 1 and s["proj5"] == pytest.approx(500 / 6)


def test_evaluator_rejects_bad_input(duck):
    v, f = duck
    ev = PoseEvaluator({0: ObjectModel("duck", 0, v, f, 0.12)}, image_size=LINEMOD_SIZE)
    with pytest.raises(KeyError, match="class 4"):
        ev.add(4, K, np.eye(3), T0)
    with pytest.raises(ValueError, match="both"):
        ev.add(0, K, np.eye(3), T0, np.eye(3), None)
    with pytest.raises(ValueError, match="not finite"):
        ev.add(0, K, np.eye(3), [0, np.nan, 1])


# ----------------------------------------------------------------------------- detection
def test_box_iou():
    a = np.array([[0, 0, 10, 10], [0, 0, 2, 2]])
    b = np.array([[5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 10, 10]])
    np.testing.assert_allclose(box_iou(a, b), [[50 / 150, 0, 1], [0, 0, 4 / 100]])


def test_match_detections_by_descending_score():
    gt = np.array([[0, 0, 10, 10], [100, 100, 110, 110]])
    det = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [100, 100, 110, 110], [50, 50, 60, 60]])
    scores = np.array([0.3, 0.9, 0.5, 0.99])
    # the 0.9 box takes the first GT (IoU 0.82); the better-aligned 0.3 box is then a duplicate
    np.testing.assert_array_equal(match_detections(det, scores, gt), [False, True, True, False])
    # IoU exactly at the threshold is not a match (> 0.5)
    half = np.array([[0, 0, 10, 10]]), np.array([[0, 0, 10, 20]])
    assert box_iou(*half)[0, 0] == 0.5 and not match_detections(half[1], [1.0], half[0]).any()


def test_average_precision_of_a_known_ranking():
    # 3 GT; ranked TP, FP, TP, FP: precision 1, 1/2, 2/3, 1/2; recall 1/3, 1/3, 2/3, 2/3
    ap, precision, recall = average_precision(np.array([0.9, 0.8, 0.7, 0.6]), np.array([1, 0, 1, 0], bool), 3)
    np.testing.assert_allclose(precision, [1, 1 / 2, 2 / 3, 1 / 2])
    np.testing.assert_allclose(recall, [1 / 3, 1 / 3, 2 / 3, 2 / 3])
    assert ap == pytest.approx(1 / 3 * 1 + 1 / 3 * 2 / 3)
    assert average_precision(np.array([0.5]), np.array([True]), 1)[0] == 1.0
    assert average_precision(np.array([0.5]), np.array([False]), 0)[0] is None


def test_detection_evaluator_over_images_and_classes():
    ev = DetectionEvaluator(class_names={0: "ape", 1: "can"})
    box = np.array([10, 10, 50, 60])
    # image 1: ape found, a can false positive; image 2: ape missed (wrong place), can found
    ev.add([0, 1], [0.9, 0.4], [box, box + 200], [0], [box])
    ev.add([0, 1], [0.8, 0.7], [box + 300, box], [0, 1], [box, box])
    s = ev.summary()
    ape, can = s["classes"]["ape"], s["classes"]["can"]
    assert ape["n_gt"] == 2 and ape["n_det"] == 2 and ape["ap50"] == pytest.approx(50.0)
    assert can["n_gt"] == 1 and can["ap50"] == pytest.approx(100.0)  # the TP outranks the FP
    assert can["precision"] == pytest.approx([1.0, 0.5]) and can["recall"] == pytest.approx([1.0, 1.0])
    assert s["map50"] == pytest.approx(75.0)
    with pytest.raises(ValueError, match="differ in length"):
        ev.add([0], [0.5, 0.2], [box], [], np.zeros((0, 4)))


def test_detection_box_is_the_box_of_the_corners():
    pts = np.array([[500, 500]] + [[i, 2 * i] for i in range(8)], float)  # centroid outside is ignored
    np.testing.assert_array_equal(detection_box(pts), [0, 0, 7, 14])


# ----------------------------------------------------------------------------- BOP CSV
def _bop_rows():
    rng = np.random.default_rng(12)
    return [
        BopResult(2, i, obj, float(rng.random()), random_rotation(rng), rng.normal(size=3) * [0.1, 0.1, 0.3] + [0, 0, 0.8], t)
        for i, (obj, t) in enumerate([(1, 0.05), (5, -1.0), (12, 0.125)])
    ]


def test_bop_csv_round_trip_and_units(tmp_path):
    path = write_bop_csv(tmp_path / "out" / "res_lmo-test.csv", _bop_rows())
    lines = path.read_text().splitlines()
    assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time"
    fields = lines[1].split(",")
    assert len(fields) == 7 and len(fields[4].split()) == 9 and len(fields[5].split()) == 3
    rows = _bop_rows()
    np.testing.assert_allclose([float(x) for x in fields[5].split()], rows[0].t * 1000, atol=1e-6)  # mm
    back = read_bop_csv(path)
    for a, b in zip(rows, back):
        assert (a.scene_id, a.im_id, a.obj_id, a.time) == (b.scene_id, b.im_id, b.obj_id, b.time)
        assert b.score == pytest.approx(a.score, rel=1e-5)
        np.testing.assert_allclose(b.R, a.R, atol=1e-9)
        np.testing.assert_allclose(b.t, a.t, atol=1e-9)  # metres again
    with pytest.raises(FileExistsError):
        write_bop_csv(path, rows)
    write_bop_csv(path, rows[:1], overwrite=True)
    assert len(read_bop_csv(path)) == 1


@pytest.mark.parametrize(
    "line, message",
    [
        ("2,3,1,0.5,1 0 0 0 1 0 0 0 1,0 0 800", "7 comma-separated"),
        ("2,x,1,0.5,1 0 0 0 1 0 0 0 1,0 0 800,-1", "im_id must be an integer"),
        ("2,3,-1,0.5,1 0 0 0 1 0 0 0 1,0 0 800,-1", "obj_id must be"),
        ("2,3,1,nan,1 0 0 0 1 0 0 0 1,0 0 800,-1", "score"),
        ("2,3,1,0.5,1 0 0 0 1 0 0 0,0 0 800,-1", "R must be 9"),
        ("2,3,1,0.5,1 0 0 0 1 0 0 0 a,0 0 800,-1", "R must be 9"),
        ("2,3,1,0.5,2 0 0 0 1 0 0 0 1,0 0 800,-1", "not a rotation"),
        ("2,3,1,0.5,1 0 0 0 1 0 0 0 1,0 800,-1", "t must be 3"),
        ("2,3,1,0.5,1 0 0 0 1 0 0 0 1,0 0 800,-2", "time"),
    ],
)
def test_bop_csv_reader_names_file_and_line(tmp_path, line, message):
    path = tmp_path / "bad.csv"
    path.write_text("scene_id,im_id,obj_id,score,R,t,time\n2,0,1,0.5,1 0 0 0 1 0 0 0 1,0 0 800,-1\n" + line + "\n")
    with pytest.raises(ValueError, match=f"bad.csv:3: .*{message}"):
        read_bop_csv(path)


def test_bop_csv_reader_checks_the_header(tmp_path):
    path = tmp_path / "noheader.csv"
    path.write_text("2,0,1,0.5,1 0 0 0 1 0 0 0 1,0 0 800,-1\n")
    with pytest.raises(ValueError, match="noheader.csv:1: header"):
        read_bop_csv(path)
    with pytest.raises(FileNotFoundError):
        read_bop_csv(tmp_path / "none.csv")


def test_evaluators_merged_from_shards_equal_one_evaluator(duck):
    """What DDP ranks do: each evaluates a share, the states are merged, the summary is unchanged."""
    v, f = duck
    objects = {0: ObjectModel("duck", 0, v, f, 0.12), 2: ObjectModel("cup", 2, v, f, 0.1, symmetric=True)}
    data = [(cls, p) for cls in objects for p in _perturbed_set(np.random.default_rng(cls), 9)]
    whole, shards = (PoseEvaluator(objects, image_size=LINEMOD_SIZE),
                     [PoseEvaluator(objects, image_size=LINEMOD_SIZE) for _ in range(2)])
    for i, (cls, p) in enumerate(data):
        whole.add(cls, K, *p, image_key=i)
        shards[i % 2].add(cls, K, *p, image_key=i)
    merged = PoseEvaluator(objects, image_size=LINEMOD_SIZE)
    merged.merge([s.state() for s in shards])
    assert len(merged) == len(whole) == len(data)
    assert merged.flat_summary() == pytest.approx(whole.flat_summary(), nan_ok=True)
    box = np.array([10, 10, 50, 60])
    images = [([0, 1], [0.9, 0.4], [box, box + 200], [0], [box]), ([0, 1], [0.8, 0.7], [box + 300, box], [0, 1], [box, box])]
    det_whole, det_shards = DetectionEvaluator(), [DetectionEvaluator(), DetectionEvaluator()]
    for i, image in enumerate(images):
        det_whole.add(*image)
        det_shards[i].add(*image)
    det_merged = DetectionEvaluator()
    det_merged.merge([s.state() for s in det_shards])
    assert det_merged.summary()["map50"] == pytest.approx(det_whole.summary()["map50"]) == pytest.approx(75.0)
