"""The layout of the network head and of a target row: the one place these numbers live.

Raw head ``(B, A·(2K+1+C), H, W)``, anchor-major; per anchor the channels
``[x0,y0, x1,y1, …, x8,y8, conf, cls_0 … cls_{C-1}]`` before activation (docs/method.md, "Head
layout"). In cell (row j, column i) the centroid is ``(σ(t) + i) / W`` and the corners ``(t + i) / W``
(same for y with H), in normalised image coordinates.

A target row (the datamodule's ``targets`` (B, N, :data:`LABEL_COLUMNS`), the loss's input) is
``[cls, x0, y0, …, x8, y8]`` with the points normalised by the original image's width and height;
padding rows have ``cls = -1``.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

#: Control points per object: the centroid and the 8 corners of the 3D box.
NUM_KEYPOINTS = 9
#: Head channels per anchor that are points: K × (x, y).
POINT_CHANNELS = 2 * NUM_KEYPOINTS
#: Index of the confidence channel within an anchor's channels.
CONF_CHANNEL = POINT_CHANNELS
#: Head channels per anchor that are not class scores: the points and the confidence.
BOX_CHANNELS = POINT_CHANNELS + 1

#: Column of the class index in a target row; the points follow it.
LABEL_CLASS = 0
#: Columns of the K (x, y) points in a target row.
LABEL_POINTS = slice(1, 1 + POINT_CHANNELS)
#: Columns of a target row.
LABEL_COLUMNS = 1 + POINT_CHANNELS


def channels_per_anchor(num_classes: int, num_keypoints: int = NUM_KEYPOINTS) -> int:
    """Head channels of one anchor: ``2K + 1 + C``."""
    return 2 * num_keypoints + 1 + num_classes


def label_points(rows: np.ndarray) -> np.ndarray:
    """The (..., K, 2) normalised points of target rows (..., :data:`LABEL_COLUMNS`)."""
    rows = np.asarray(rows)
    return rows[..., LABEL_POINTS].reshape(*rows.shape[:-1], NUM_KEYPOINTS, 2)


def split_head(output: torch.Tensor, num_classes: int, num_anchors: int, num_keypoints: int = NUM_KEYPOINTS):
    """View the raw head (B, A·(2K+1+C), H, W) as (B, A, 2K+1+C, H, W); clear error on a wrong size."""
    if output.ndim != 4:
        raise ValueError(f"raw output must be (B, A*({BOX_CHANNELS}+C), H, W), got shape {tuple(output.shape)}")
    B, ch, H, W = output.shape
    per_anchor = channels_per_anchor(num_classes, num_keypoints)
    if ch != num_anchors * per_anchor:
        raise ValueError(
            f"raw output has {ch} channels; {num_anchors} anchors x {per_anchor} "
            f"(2*{num_keypoints}+1+{num_classes} classes) = {num_anchors * per_anchor} expected"
        )
    return output.view(B, num_anchors, per_anchor, H, W)


def cell_offsets(H: int, W: int, like: torch.Tensor) -> torch.Tensor:
    """(2,H,W) grid-cell offsets in ``like``'s dtype and device: column i (x) and row j (y) of each cell.
    A cached tensor shared by all callers: read it, never write it."""
    return _cell_offsets(H, W, like.dtype, like.device)


@lru_cache(maxsize=32)
def _cell_offsets(H: int, W: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    return torch.stack(torch.meshgrid(torch.arange(W, device=device, dtype=dtype),
                                      torch.arange(H, device=device, dtype=dtype), indexing="xy"))


def grid_points(raw: torch.Tensor, num_keypoints: int = NUM_KEYPOINTS) -> tuple[torch.Tensor, torch.Tensor]:
    """Point predictions (B,A,K,H,W) x and y in normalised image coordinates from the split head.

    ``x_0 = (σ(t) + i) / W`` for the centroid, ``x_k = (t + i) / W`` for the corners (same for y with
    the row j and H). The two results are views into one (B,A,K,2,H,W) tensor.
    """
    B, A, _, H, W = raw.shape
    K = num_keypoints
    t = raw[:, :, : 2 * K].reshape(B, A, K, 2, H, W)
    offset = cell_offsets(H, W, raw)
    points = t + offset
    torch.sigmoid(t[:, :, 0], out=points[:, :, 0]).add_(offset)
    px, py = points[:, :, :, 0], points[:, :, :, 1]
    return px.mul_(1.0 / W), py.mul_(1.0 / H)
