"""Geometry: control points, diameter, projection, PnP, mesh loading (docs/method.md)."""
import pickle
import warnings

import cv2
import numpy as np
import pytest
import trimesh

from singleshot6d.geometry import (
    LINEMOD_IMAGE_SIZE,
    LINEMOD_K,
    Mesh,
    ObjectModel,
    PNP_METHODS,
    PnPResult,
    bbox_2d,
    bbox_corners,
    camera_matrix,
    control_points,
    diameter,
    load_mesh,
    project,
    random_rotation,
    rotation_matrix,
    solve_pnp,
    solve_pnp_batch,
)

from singleshot6d.core.lm import refine_pose_lm, rotation_from_vectors


def brute_diameter(v):
    return float(np.sqrt(((v[:, None] - v[None]) ** 2).sum(-1).max()))


def random_pose(rng):
    return random_rotation(rng), np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.4, 1.0)])


# ----------------------------------------------------------------------------- control points
def test_control_point_order_is_origin_then_binary_xyz_z_fastest():
    v = np.array([[-1.0, -2.0, -3.0], [4.0, 5.0, 6.0], [0.0, 0.0, 0.0]])
    expected = np.array(
        [
            [0, 0, 0],
            [-1, -2, -3], [-1, -2, 6], [-1, 5, -3], [-1, 5, 6],
            [4, -2, -3], [4, -2, 6], [4, 5, -3], [4, 5, 6],
        ],
        dtype=float,
    )
    np.testing.assert_array_equal(control_points(v), expected)
    np.testing.assert_array_equal(bbox_corners(v), expected[1:])


def test_corners_match_reference_get_3D_corners(reference_dir):
    v = np.load(reference_dir / "metrics" / "vertices.npy")
    ref = np.load(reference_dir / "metrics" / "metrics_ref.npz")["corners3D"]
    np.testing.assert_allclose(bbox_corners(v), ref, atol=1e-9)


def test_bad_vertex_shape_is_a_clear_error():
    with pytest.raises(ValueError, match=r"\(N,3\)"):
        bbox_corners(np.zeros((5, 2)))


# ----------------------------------------------------------------------------- diameter
@pytest.mark.parametrize("seed", range(4))
def test_diameter_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(700, 3)) * [0.05, 0.02, 0.1]
    assert diameter(v) == pytest.approx(brute_diameter(v), rel=1e-12)


@pytest.mark.parametrize(
    "points",
    [
        np.c_[np.random.default_rng(1).random((300, 2)), np.zeros(300)],  # flat
        np.outer(np.random.default_rng(2).random(50), [1.0, 2.0, -1.0]),  # collinear
        np.ones((3, 3)),  # one point, repeated
        np.array([[0.0, 0.0, 0.0]]),
    ],
)
def test_diameter_of_degenerate_point_sets(points):
    assert diameter(points) == pytest.approx(brute_diameter(points), rel=1e-12, abs=1e-15)


def test_diameter_matches_reference_calc_pts_diameter(reference_dir):
    v = np.load(reference_dir / "metrics" / "vertices.npy")
    assert diameter(v) == pytest.approx(0.11136413108880233, abs=1e-9)


def test_diameter_of_a_large_mesh():
    # 100k points (a brute-force pass would need 10^10 distances) with a known farthest pair
    rng = np.random.default_rng(0)
    v = rng.uniform(-0.05, 0.05, size=(100_000, 3))
    v[[10, 20_000]] = [[0.2, 0.0, 0.0], [-0.2, 0.0, 0.0]]
    assert diameter(v) == pytest.approx(0.4, rel=1e-12)


# ----------------------------------------------------------------------------- projection
def test_camera_matrix_and_linemod_constants():
    K = camera_matrix(572.4114, 573.5704, 325.2611, 242.0489)
    np.testing.assert_array_equal(K, LINEMOD_K)
    assert LINEMOD_IMAGE_SIZE == (640, 480)


def test_project_known_point():
    R, t = np.eye(3), np.array([0.0, 0.0, 1.0])
    uv = project(np.array([[0.1, -0.2, 1.0]]), LINEMOD_K, R, t)  # camera point (0.1, -0.2, 2)
    np.testing.assert_allclose(uv, [[325.2611 + 572.4114 * 0.05, 242.0489 - 573.5704 * 0.1]])


def test_bbox_2d():
    np.testing.assert_array_equal(bbox_2d(np.array([[3.0, 4.0], [-1.0, 10.0], [2.0, 2.0]])), [-1, 2, 3, 10])


def test_project_of_several_poses_equals_one_at_a_time():
    rng = np.random.default_rng(4)
    obj = rng.normal(size=(3, 9, 3)) * 0.05
    poses = [random_pose(rng) for _ in range(3)]
    R, t = np.stack([p[0] for p in poses]), np.stack([p[1] for p in poses])
    Ks = np.stack([LINEMOD_K * [[1 + 0.1 * i], [1 + 0.1 * i], [1]] for i in range(3)])
    Ks[:, 2] = [0, 0, 1]
    batch = project(obj, Ks, R, t)
    assert batch.shape == (3, 9, 2)
    for i in range(3):
        np.testing.assert_allclose(batch[i], project(obj[i], Ks[i], R[i], t[i]), rtol=1e-12, atol=1e-9)
    shared = project(obj[0], LINEMOD_K, R, t)  # one point set, one camera, n poses
    np.testing.assert_allclose(shared[2], project(obj[0], LINEMOD_K, R[2], t[2]), rtol=1e-12, atol=1e-9)


def test_rotations_are_proper():
    rng = np.random.default_rng(0)
    for R in [random_rotation(rng) for _ in range(5)] + [rotation_matrix([1, 2, 3], 0.7)]:
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
    R = rotation_matrix([0, 0, 1], np.pi / 2)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)


# ----------------------------------------------------------------------------- PnP
@pytest.mark.parametrize("method", ["epnp_lm", "sqpnp"])
@pytest.mark.parametrize("seed", range(5))
def test_pnp_recovers_random_pose_from_exact_projections(seed, method):
    rng = np.random.default_rng(seed)
    obj = control_points(rng.normal(size=(200, 3)) * [0.04, 0.06, 0.03])
    R, t = random_pose(rng)
    res = solve_pnp(obj, project(obj, LINEMOD_K, R, t), LINEMOD_K, method=method)
    assert res.ok, res.reason
    R_est, t_est = res  # unpacks like a tuple
    np.testing.assert_allclose(R_est, R, atol=1e-6)
    np.testing.assert_allclose(t_est, t, atol=1e-6)


@pytest.mark.parametrize("method", ["sqpnp_lm", "sqpnp"])
def test_pnp_of_an_object_a_few_pixels_across(method):
    """A 1.6 cm object 2.4 m away through a 400 px focal length spans 2.5 px: OpenCV's SQPnP refuses such
    image points (POINT_VARIANCE_THRESHOLD); the SQPnP methods start from EPnP there and still solve,
    alone and in a batch beside a large object."""
    K = np.array([[400.7, 0, 157.6], [0, 401.5, 124.0], [0, 0, 1]])
    obj = control_points(np.array([[-0.008, -0.0016, -0.0012], [0.008, 0.0016, 0.0012]]))
    R = rotation_matrix([1, 2, 3], 0.7)
    t = np.array([0.006, -0.246, 2.396])
    img = project(obj, K, R, t)
    assert np.ptp(img, axis=0).max() < 3
    res = solve_pnp(obj, img, K, method=method)
    assert res.ok, res.reason
    np.testing.assert_allclose(res.t, t, rtol=1e-4)
    np.testing.assert_allclose(res.R, R, atol=1e-3)
    near = np.array([0.0, 0.0, 0.3])
    batch = solve_pnp_batch(np.stack([obj, obj]), np.stack([img, project(obj, K, R, near)]), K, method=method)
    assert [r.ok for r in batch] == [True, True]
    np.testing.assert_allclose(batch[0].t, t, rtol=1e-4)
    np.testing.assert_allclose(batch[1].t, near, atol=1e-6)


@pytest.mark.parametrize("num_points", [4, 5, 9])
def test_pnp_recovers_poses_of_coplanar_points(num_points):
    """EPnP is inaccurate for coplanar points (cm errors on exact data); IPPE takes over there."""
    rng = np.random.default_rng(num_points)
    obj = np.c_[rng.normal(size=(num_points, 2)) * 0.05, np.zeros(num_points)]
    R, t = random_pose(rng)
    res = solve_pnp(obj, project(obj, LINEMOD_K, R, t), LINEMOD_K)
    assert res.ok
    np.testing.assert_allclose(res.R, R, atol=1e-6)
    np.testing.assert_allclose(res.t, t, atol=1e-6)


@pytest.mark.parametrize("method", PNP_METHODS)
def test_batched_pnp_equals_one_problem_at_a_time(method):
    """solve_pnp_batch on good and degenerate problems with per-problem K gives, problem by problem,
    what solve_pnp gives alone (same flags and reasons, same poses; to 1e-5 for the ``_lm`` methods,
    which refine a batch of 7 with refine_pose_lm and one problem with OpenCV's LM: both stop within
    ~1e-9 of the least-squares error, where the pose is determined to ~1e-6)."""
    rng = np.random.default_rng(11)
    obj, img = [], []
    for _ in range(4):
        o = control_points(rng.normal(size=(50, 3)) * [0.04, 0.06, 0.03])
        R, t = random_pose(rng)
        obj.append(o)
        img.append(project(o, LINEMOD_K, R, t) + rng.normal(size=(9, 2)))
    line = np.outer(np.linspace(0, 1, 9), [0.1, 0.05, 0.02])
    obj.append(line)  # collinear object points
    img.append(project(line, LINEMOD_K, np.eye(3), np.array([0, 0, 0.7])))
    obj.append(obj[0])  # a non-finite image point
    img.append(np.where(np.arange(9)[:, None] == 3, np.nan, img[0]))
    obj.append(obj[1])  # a pose behind the camera: the points mirrored through the centre
    img.append(2 * LINEMOD_K[:2, 2] - img[1])
    Ks = np.stack([LINEMOD_K * [[1 + 0.1 * i], [1 + 0.1 * i], [1]] for i in range(len(obj))])
    Ks[:, 2] = [0, 0, 1]
    batch = solve_pnp_batch(np.stack(obj), np.stack(img), Ks, method=method)
    single = [solve_pnp(o, u, k, method=method) for o, u, k in zip(obj, img, Ks)]
    assert [r.ok for r in batch] == [r.ok for r in single]
    assert [r.reason for r in batch] == [r.reason for r in single]
    assert all(r.ok for r in batch[:4]) and not any(r.ok for r in batch[4:6])
    tol = 1e-5 if method.endswith("_lm") else 1e-12
    for b, s in zip(batch, single):
        np.testing.assert_allclose(b.R, s.R, atol=tol)
        np.testing.assert_allclose(b.t, s.t, atol=tol)
        np.testing.assert_allclose(b.reprojection_px, s.reprojection_px, atol=1e-4 if method.endswith("_lm") else 1e-9)
    with pytest.raises(ValueError, match=r"\(7,3,3\)"):
        solve_pnp_batch(np.stack(obj), np.stack(img), Ks[:2], method=method)


def _lm_problems(rng, n, noise_px):
    """n noisy problems (object (n,9,3), image (n,9,2)) and OpenCV's EPnP poses (R (n,3,3), t (n,3))."""
    obj = np.stack([control_points(rng.normal(size=(50, 3)) * [0.04, 0.06, 0.03]) for _ in range(n)])
    poses = [random_pose(rng) for _ in range(n)]
    img = np.stack([project(o, LINEMOD_K, R, t) for o, (R, t) in zip(obj, poses)]) + rng.normal(size=(n, 9, 2)) * noise_px
    R0, t0 = [], []
    for o, u in zip(obj, img):
        _, rvec, tvec = cv2.solvePnP(o, u, LINEMOD_K, None, flags=cv2.SOLVEPNP_EPNP)
        R0.append(cv2.Rodrigues(rvec)[0])
        t0.append(tvec.ravel())
    return obj, img, np.stack(R0), np.stack(t0)


def _sq_error(obj, img, R, t):
    return ((project(obj, np.broadcast_to(LINEMOD_K, (len(obj), 3, 3)), R, t) - img) ** 2).sum((1, 2))


@pytest.mark.parametrize("noise_px", [0.5, 3.0, 8.0])
def test_batched_lm_reaches_the_optimum_of_opencvs_lm(noise_px):
    """From EPnP's poses, refine_pose_lm (all problems at once) ends where cv2.solvePnPRefineLM does
    (one at a time): no higher squared reprojection error (to 1e-8 relative), the same pose to OpenCV's
    own convergence (~1e-5), and within 5e-6 of the pose a run to 1e-10 steps finds."""
    rng = np.random.default_rng(int(noise_px * 10))
    obj, img, R0, t0 = _lm_problems(rng, 12, noise_px)
    Ks = np.broadcast_to(LINEMOD_K, (12, 3, 3))
    R, t = refine_pose_lm(obj, img, Ks, R0, t0)
    R_tight, t_tight = refine_pose_lm(obj, img, Ks, R0, t0, max_iterations=100, rtol=1e-15, xtol=1e-10)
    np.testing.assert_allclose(R, R_tight, atol=5e-6)
    np.testing.assert_allclose(t, t_tight, atol=5e-7)
    for i in range(12):
        rvec, tvec = cv2.solvePnPRefineLM(obj[i], img[i], LINEMOD_K, None, cv2.Rodrigues(R0[i])[0], t0[i].reshape(3, 1))
        R_cv, t_cv = cv2.Rodrigues(rvec)[0], tvec.ravel()
        np.testing.assert_allclose(R[i], R_cv, atol=5e-5)
        np.testing.assert_allclose(t[i], t_cv, atol=5e-6)
        assert _sq_error(obj[i : i + 1], img[i : i + 1], R[i : i + 1], t[i : i + 1])[0] <= (
            _sq_error(obj[i : i + 1], img[i : i + 1], R_cv[None], t_cv[None])[0] * (1 + 1e-8))
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), (12, 3, 3)), atol=1e-12)
    assert (_sq_error(obj, img, R, t) < _sq_error(obj, img, R0, t0)).all()


def test_batched_lm_converges_from_far_and_leaves_non_finite_problems_alone():
    """Starting 20° and 5 cm off, the refinement reaches the pose it reaches from the truth; a problem
    with a non-finite image point in the same batch comes back unchanged, without warnings."""
    rng = np.random.default_rng(4)
    obj, img, R0, t0 = _lm_problems(rng, 5, 1.0)
    Ks = np.broadcast_to(LINEMOD_K, (5, 3, 3))
    R_ref, t_ref = refine_pose_lm(obj, img, Ks, R0, t0)
    R_far = np.stack([rotation_matrix(rng.normal(size=3), np.radians(20)) @ r for r in R0])
    t_far = t0 + rng.normal(size=(5, 3)) * 0.05 / np.sqrt(3)
    img_bad = img.copy()
    img_bad[2, 4] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        R, t = refine_pose_lm(obj, img_bad, Ks, R_far, t_far)
    ok = [0, 1, 3, 4]
    np.testing.assert_allclose(R[ok], R_ref[ok], atol=1e-7)
    np.testing.assert_allclose(t[ok], t_ref[ok], atol=1e-8)
    np.testing.assert_array_equal(R[2], R_far[2])
    np.testing.assert_array_equal(t[2], t_far[2])


def test_rotation_from_vectors_is_rodrigues():
    rng = np.random.default_rng(0)
    w = np.concatenate([rng.normal(size=(20, 3)) * 2, [[1e-12, 0, 0], [0, 0, 0], [np.pi, 0, 0]]])
    expected = np.stack([cv2.Rodrigues(v)[0] for v in w])
    np.testing.assert_allclose(rotation_from_vectors(w), expected, atol=1e-12)
    np.testing.assert_allclose(rotation_matrix([0, 0, 2], np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_pnp_reports_its_reprojection_error():
    obj, img = _pnp_case()
    assert solve_pnp(obj, img, LINEMOD_K).reprojection_px < 1e-6
    noisy = solve_pnp(obj, img + np.random.default_rng(0).normal(size=img.shape) * 3, LINEMOD_K)
    assert 0.5 < noisy.reprojection_px < 6
    assert np.isnan(PnPResult.failure("x").reprojection_px)


def test_iterative_pnp_with_too_few_points_for_dlt_is_a_failure():
    obj, img = _pnp_case()
    res = solve_pnp(obj[:5], img[:5], LINEMOD_K, method="iterative")
    assert not res.ok and "OpenCV" in res.reason and "\n" not in res.reason
    assert solve_pnp(obj[:5], img[:5], LINEMOD_K).ok  # EPnP needs only 4


def test_pnp_iterative_matches_reference_utils_pnp(reference_dir):
    """The released code's cv2 SOLVEPNP_ITERATIVE (float32 inputs) on noisy points, same OpenCV."""
    d = np.load(reference_dir / "metrics" / "pnp.npz")
    K = np.load(reference_dir / "metrics" / "K.npy")
    for i in range(len(d["R"])):
        res = solve_pnp(d["object_points"], d["image_points"][i], K, method="iterative")
        assert res.ok
        np.testing.assert_allclose(res.R, d["R"][i], atol=1e-5)
        np.testing.assert_allclose(res.t, d["t"][i], atol=1e-5)
        # the default (EPnP + LM) converges to the same least-squares pose
        default = solve_pnp(d["object_points"], d["image_points"][i], K)
        np.testing.assert_allclose(default.t, d["t"][i], atol=1e-4)


def _pnp_case():
    rng = np.random.default_rng(3)
    obj = control_points(rng.normal(size=(100, 3)) * 0.05)
    R, t = random_pose(rng)
    return obj, project(obj, LINEMOD_K, R, t)


@pytest.mark.parametrize(
    "mutate, reason",
    [
        (lambda o, i: (o, np.where(np.arange(9)[:, None] == 2, np.nan, i)), "non-finite"),
        (lambda o, i: (o, np.where(np.arange(9)[:, None] == 2, np.inf, i)), "non-finite"),
        (lambda o, i: (np.where(np.arange(9)[:, None] == 0, np.nan, o), i), "non-finite"),
        (lambda o, i: (o[:3], i[:3]), "at least 4"),
        (lambda o, i: (np.outer(np.arange(9.0), [0.01, 0.02, 0.03]), i), "collinear"),
        (lambda o, i: (o, np.outer(np.arange(9.0), [3.0, 1.0]) + 100), "collinear"),
        (lambda o, i: (o, np.full((9, 2), 320.0)), "collinear"),
    ],
)
@pytest.mark.parametrize("method", ["epnp_lm", "iterative", "sqpnp"])
def test_degenerate_pnp_input_is_a_flagged_failure(mutate, reason, method):
    obj, img = mutate(*_pnp_case())
    res = solve_pnp(obj, img, LINEMOD_K, method=method)
    assert not res.ok and reason in res.reason
    np.testing.assert_array_equal(res.R, np.eye(3))  # a defined, finite failure pose
    np.testing.assert_array_equal(res.t, np.zeros(3))


def test_pnp_bad_camera_and_bad_arguments():
    obj, img = _pnp_case()
    assert not solve_pnp(obj, img, np.full((3, 3), np.nan)).ok
    with pytest.raises(ValueError, match="method"):
        solve_pnp(obj, img, LINEMOD_K, method="p3p")
    with pytest.raises(ValueError, match=r"\(N,2\)"):
        solve_pnp(obj, img[:5], LINEMOD_K)


def test_pnp_never_returns_a_pose_behind_the_camera():
    obj, _ = _pnp_case()
    # points seen through a mirrored camera: the least-squares solution lies behind it
    img = project(obj, LINEMOD_K, np.eye(3), [0, 0, 0.5])
    img = 2 * LINEMOD_K[:2, 2] - img
    res = solve_pnp(obj, img, LINEMOD_K)
    assert res.ok is False or res.t[2] > 0


def test_pnp_result_pickles_with_its_flags():
    res = pickle.loads(pickle.dumps(PnPResult.failure("why")))
    assert res.ok is False and res.reason == "why"
    good = pickle.loads(pickle.dumps(solve_pnp(*_pnp_case(), LINEMOD_K)))
    assert good.ok and good.reprojection_px < 1e-6
    R, t = res
    assert R.shape == (3, 3) and t.shape == (3,)


# ----------------------------------------------------------------------------- meshes
@pytest.fixture
def box_mesh():
    return trimesh.creation.box(extents=(0.1, 0.06, 0.04))


@pytest.mark.parametrize("suffix", [".ply", ".obj"])
def test_load_mesh_ply_and_obj(tmp_path, box_mesh, suffix):
    path = tmp_path / f"box{suffix}"
    box_mesh.export(path)
    mesh = load_mesh(path)
    assert isinstance(mesh, Mesh) and mesh.path == str(path)
    assert mesh.faces.shape[1] == 3 and len(mesh.faces) == 12
    np.testing.assert_allclose(mesh.vertices.min(0), [-0.05, -0.03, -0.02], atol=1e-6)
    assert diameter(mesh.vertices) == pytest.approx(np.linalg.norm([0.1, 0.06, 0.04]), rel=1e-6)


def test_load_mesh_scale_and_wrong_unit_warning(tmp_path, box_mesh):
    mm = box_mesh.copy()
    mm.apply_scale(1000.0)  # a BOP-style model in millimetres
    path = tmp_path / "obj_000001.ply"
    mm.export(path)
    with pytest.warns(UserWarning, match="wrong unit"):
        load_mesh(path)  # read as metres: a 117 m object
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mesh = load_mesh(path, scale=0.001)
    np.testing.assert_allclose(mesh.vertices.max(0), [0.05, 0.03, 0.02], atol=1e-6)
    with pytest.warns(UserWarning, match="wrong unit"):
        load_mesh(path, scale=1e-6)  # far too small
    with pytest.raises(ValueError, match="scale"):
        load_mesh(path, scale=0)


def test_load_mesh_point_cloud_has_no_faces(tmp_path):
    path = tmp_path / "cloud.ply"
    pts = np.random.default_rng(0).normal(size=(20, 3)) * 0.05
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 20\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n" + "\n".join(" ".join(f"{c:.6f}" for c in p) for p in pts) + "\n"
    )
    mesh = load_mesh(path)
    assert mesh.vertices.shape == (20, 3) and mesh.faces.shape == (0, 3)


def test_load_mesh_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.ply"):
        load_mesh(tmp_path / "missing.ply")
    bad = tmp_path / "broken.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nend_header\n\x00")
    with pytest.raises(ValueError, match="broken.ply"):
        load_mesh(bad)


def test_object_model_from_mesh(tmp_path, box_mesh):
    mesh = Mesh(np.asarray(box_mesh.vertices), np.asarray(box_mesh.faces))
    obj = ObjectModel.from_mesh("box", 3, mesh, symmetric=True, obj_id=7)
    assert obj.diameter == pytest.approx(np.linalg.norm([0.1, 0.06, 0.04]))
    np.testing.assert_array_equal(obj.control_points, control_points(mesh.vertices))
    assert ObjectModel.from_mesh("box", 3, mesh, diameter_m=0.2).diameter == 0.2
