"""Raw network head → detections → poses: the one pipeline behind training, evaluation and predict.

:class:`PosePipeline` holds the ``decode/`` config (:func:`singleshot6d.pose.decode.decode` keyword
arguments) and the PnP method (its key ``pnp_method``); both :meth:`PoseModule.predict_poses
<singleshot6d.training.module.PoseModule.predict_poses>` and :class:`singleshot6d.predict.predictor.Predictor`
run it.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from singleshot6d.pose.decode import Detection, decode, estimate_poses
from singleshot6d.geometry import DEFAULT_PNP_METHOD


class PosePipeline:
    """Decode a raw head and solve PnP for every detection.

    Args:
        num_classes: C of the network.
        num_anchors: A of the network.
        decode_options: the ``decode/`` config: :func:`~singleshot6d.pose.decode.decode` keyword arguments
            and optionally ``pnp_method``.
        pnp_method: :func:`singleshot6d.geometry.solve_pnp` method unless ``decode_options`` names one.
    """

    def __init__(self, num_classes: int, num_anchors: int, decode_options: Mapping[str, Any] | None = None,
                 pnp_method: str = DEFAULT_PNP_METHOD):
        options = dict(decode_options or {})
        self.num_classes = int(num_classes)
        self.num_anchors = int(num_anchors)
        self.pnp_method = options.pop("pnp_method", pnp_method)
        self.decode_options = options

    def __call__(self, raw: torch.Tensor, image_sizes, object_points: Mapping[int, np.ndarray],
                 K) -> list[list[Detection]]:
        """Per image the detections sorted by score with ``points`` (9,2) px of the original image,
        ``R`` (3,3), ``t`` (3,) metres and ``pnp_ok``.

        ``raw`` (B, A·(19+C), H, W) head (any float dtype; decoded in float32); ``image_sizes`` the
        original (width, height) px, one pair or (B, 2); ``object_points`` class → (9,3) control points
        (metres); ``K`` (3,3) or (B,3,3) intrinsics in px.
        """
        with torch.autocast(device_type=raw.device.type, enabled=False):  # decode in float32
            detections = decode(raw.float(), self.num_classes, self.num_anchors, image_sizes,
                                **self.decode_options)
        return estimate_poses(detections, object_points, K, method=self.pnp_method)
