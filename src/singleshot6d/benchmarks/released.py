"""The released code's way of running the network, re-implemented as the benchmark's baseline.

The released code ran the darknet network eagerly in float32 NCHW (BatchNorm not folded), turned the
head into probabilities with tensor operations, then walked every grid cell and anchor in Python to
build its box list (its ``get_region_boxes``), and solved PnP one object at a time with OpenCV's
iterative solver. This module does the same steps with this project's network and head layout
(docs/method.md, "Head layout"), so the benchmark can report every backend's speed-up against it in
the same run. It is a timing baseline, not a decoder to use: :mod:`singleshot6d.pose.decode` is the real one.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from singleshot6d.pose.decode import Detection
from singleshot6d.geometry import solve_pnp
from singleshot6d.model.head import BOX_CHANNELS, CONF_CHANNEL, NUM_KEYPOINTS, split_head


def released_network(model: torch.nn.Module):
    """Eager float32 NCHW inference of ``model`` as it is (BatchNorm layers kept, no folding, no
    channels_last, no tracing): ``images (B,3,S,S) → raw head``."""
    net = model.float().eval()

    def run(images):
        with torch.no_grad():
            return net(torch.as_tensor(images, dtype=torch.float32).contiguous())
    return run


def released_decode(raw: torch.Tensor, num_classes: int, num_anchors: int,
                    image_size: tuple[int, int]) -> list[list[Detection]]:
    """Per image, the best cell of every class found by a Python loop over cells and anchors.

    Sigmoid of the confidence and softmax of the classes are tensor operations (as in the released
    code); then, cell by cell, anchor by anchor and class by class in Python, the score
    ``σ(conf) · p(class)`` is compared with that class's best so far, and the winner's 9 points are decoded in
    Python floats: centroid ``(σ(t) + i) / W``, corners ``(t + i) / W``, times the image size.
    """
    width_px, height_px = image_size
    heads = split_head(raw.detach().float().cpu(), num_classes, num_anchors)  # (B, A, 19 + C, H, W)
    conf = torch.sigmoid(heads[:, :, CONF_CHANNEL]).numpy()
    probs = torch.softmax(heads[:, :, BOX_CHANNELS:], dim=2).numpy()
    values = heads.numpy()
    B, A, _, H, W = values.shape
    C = probs.shape[2]
    out = []
    for b in range(B):
        best: dict[int, tuple[float, int, int, int]] = {}
        for j in range(H):
            for i in range(W):
                for a in range(A):
                    objectness = float(conf[b, a, j, i])
                    for cls in range(C):
                        score = objectness * float(probs[b, a, cls, j, i])
                        if cls not in best or score > best[cls][0]:
                            best[cls] = (score, a, j, i)
        detections = []
        for cls, (score, a, j, i) in sorted(best.items()):
            points = np.empty((NUM_KEYPOINTS, 2))
            for k in range(NUM_KEYPOINTS):
                tx, ty = float(values[b, a, 2 * k, j, i]), float(values[b, a, 2 * k + 1, j, i])
                if k == 0:
                    tx, ty = 1.0 / (1.0 + math.exp(-tx)), 1.0 / (1.0 + math.exp(-ty))
                points[k] = ((tx + i) / W * width_px, (ty + j) / H * height_px)
            detections.append(Detection(cls=cls, score=score, points=points))
        out.append(sorted(detections, key=lambda d: -d.score))
    return out


def released_poses(detections: list[list[Detection]], object_points: dict[int, np.ndarray],
                   K: np.ndarray) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """One OpenCV iterative PnP per detection (the released code's ``SOLVEPNP_ITERATIVE``, no batching)."""
    return [[tuple(solve_pnp(object_points[d.cls], d.points, K, method="iterative")) for d in dets]
            for dets in detections]
