"""End to end on two synthetic images: a tiny YoloPose, RegionLoss with the two-phase schedule, decode
and PnP. Overfitting must drive the coordinate loss to ~0 and give poses within 2 px of the truth."""
import cv2
import numpy as np
import pytest
import torch

from singleshot6d.pose.decode import decode, estimate_poses
from singleshot6d.geometry import camera_matrix, control_points, project, rotation_matrix
from singleshot6d.training.loss import RegionLoss
from singleshot6d.training.targets import LossWeights
from singleshot6d.model import YoloPose

SIZE = 128  # image = network input, grid 4
K = camera_matrix(1.25 * SIZE, 1.25 * SIZE, SIZE / 2, SIZE / 2)
POINTS_3D = control_points(np.array([[-0.04, -0.03, -0.05], [0.04, 0.03, 0.05]]))
# the six faces of the box as indices into the 8 corners (control points 1..8)
FACES = [[1, 3, 7, 5], [0, 2, 6, 4], [0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6]]
COLOURS = [(230, 40, 40), (40, 200, 60), (40, 60, 220), (230, 200, 40), (200, 40, 200), (40, 200, 200)]
POSES = [
    (rotation_matrix(np.array([1.0, 0.5, 0.2]), 0.6), np.array([-0.03, 0.02, 0.30])),
    (rotation_matrix(np.array([-0.3, 1.0, 0.4]), 1.1), np.array([0.04, -0.03, 0.32])),
]


def render_box(seed: int, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """uint8 (S,S,3) image of a box with coloured, dotted faces on a smooth random background, and
    its 9 projected control points (9,2) px."""
    rng = np.random.default_rng(seed)
    coarse = rng.uniform(0, 255, (6, 6, 3)).astype(np.float32)
    background = cv2.resize(coarse, (SIZE, SIZE), interpolation=cv2.INTER_CUBIC)
    image = np.clip(background + rng.normal(0, 12, background.shape), 0, 255).astype(np.uint8)
    points = project(POINTS_3D, K, R, t)
    depth = (POINTS_3D[1:] @ R.T + t)[:, 2]
    for f in sorted(range(6), key=lambda f: -depth[FACES[f]].mean()):  # painter's order
        corners = points[1:][FACES[f]]
        cv2.fillConvexPoly(image, np.round(corners * 16).astype(np.int32), COLOURS[f], cv2.LINE_AA, shift=4)
        cx, cy = corners.mean(0)
        cv2.circle(image, (int(cx), int(cy)), 3, (255, 255, 255), -1)
    return image, points


@pytest.fixture
def one_thread():
    """Tiny convs run faster on one thread, and far faster when other processes share the cores."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.mark.slow
def test_overfit_two_images(one_thread):
    images, points = zip(*(render_box(i, R, t) for i, (R, t) in enumerate(POSES)))
    x = torch.tensor(np.stack(images)).permute(0, 3, 1, 2).float() / 255
    rows = [np.concatenate([[0.0], (p / SIZE).reshape(-1)]) for p in points]
    targets = torch.tensor(np.stack(rows), dtype=torch.float32)[:, None]  # (2, 1, 19)

    torch.manual_seed(0)
    net = YoloPose(num_classes=1, num_anchors=1, width=1 / 8)
    loss_fn = RegionLoss()  # paper defaults: d_th 30 px, λ_conf 5 / 0.1
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-3)
    pretrain_steps, steps = 100, 160
    first = None
    for step in range(steps):
        weights = LossWeights() if step >= pretrain_steps else LossWeights().without_confidence()
        res = loss_fn(net(x), targets, (SIZE, SIZE), weights)
        if first is None:
            first = res
            assert res["loss_conf"].item() == 0.0  # pretraining: no confidence term
        optimiser.zero_grad()
        res["loss"].backward()
        optimiser.step()

    # Decode with batch statistics (the network saw only this batch; eval-mode BN running averages
    # lag behind the last weights, which is a property of BN, not of the loss or the decoder).
    with torch.no_grad():
        out = net(x)
    final = loss_fn(out, targets, (SIZE, SIZE))
    coord = (final["loss_x"] + final["loss_y"]).item()
    assert coord < 1e-3 * (first["loss_x"] + first["loss_y"]).item()
    assert coord < 2e-3
    assert final["tconf_mean"].item() > 0.9

    detections = estimate_poses(decode(out, 1, 1, (SIZE, SIZE)), {0: POINTS_3D}, K)
    for dets, truth, (R, t) in zip(detections, points, POSES):
        (det,) = dets
        assert det.cell == tuple((truth[0] / SIZE * 4).astype(int)[::-1])  # responsible cell (row, col)
        assert det.score > 0.5
        assert np.linalg.norm(det.points - truth, axis=1).max() < 2.0
        assert det.pnp_ok
        reprojected = project(POINTS_3D, K, det.R, det.t)
        assert np.linalg.norm(reprojected - truth, axis=1).mean() < 2.0
        assert np.linalg.norm(det.t - t) < 0.01
