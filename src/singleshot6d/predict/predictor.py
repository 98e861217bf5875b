"""Images in, detections with poses out: the :class:`Predictor`."""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from singleshot6d.model.checkpoint import Checkpoint, ModelSpec
from singleshot6d.data.batch import preprocess
from singleshot6d.pose.decode import Detection
from singleshot6d.geometry import DEFAULT_PNP_METHOD
from singleshot6d.model.yolo import check_input_size, resolve_input_size
from singleshot6d.pose.pipeline import PosePipeline


class Predictor:
    """Images in, detections with poses out; one decode and PnP for every backend.

    Args:
        backend: ``images (B,3,S,S) float32 → raw head (B, A·(19+C), S/32, S/32)``.
        spec: classes and control points (:class:`ModelSpec`).
        K: (3,3) intrinsics of the input images (pixels of the original image).
        input_size: S, the square network input side (multiple of 32).
        decode_options: :func:`singleshot6d.pose.decode.decode` keyword arguments (the ``decode/`` config;
            a ``pnp_method`` key there is used for PnP).
        pnp_method: :func:`singleshot6d.geometry.solve_pnp` method unless the options name one.
    """

    def __init__(self, backend: Callable[[torch.Tensor], torch.Tensor], spec: ModelSpec, K: np.ndarray,
                 input_size: int, decode_options: dict | None = None, pnp_method: str = DEFAULT_PNP_METHOD):
        check_input_size(input_size)
        self.backend = backend
        self.spec = spec
        self.K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        self.input_size = int(input_size)
        self.pipeline = PosePipeline(spec.num_classes, spec.num_anchors, decode_options, pnp_method)

    def raw(self, images: Sequence[np.ndarray]) -> torch.Tensor:
        """The backend's raw head for RGB uint8 images."""
        return self.backend(preprocess(images, self.input_size))

    def __call__(self, images: Sequence[np.ndarray]) -> list[list[Detection]]:
        """Per image (uint8 (H,W,3) RGB, sizes may differ) the detections sorted by score, with
        ``points`` (9,2) px of that image, ``R`` (3,3), ``t`` (3,) metres and ``pnp_ok``."""
        if not len(images):
            return []
        sizes = [(int(im.shape[1]), int(im.shape[0])) for im in images]
        return self.pipeline(self.raw(images), sizes, self.spec.object_points, self.K)

    @classmethod
    def from_checkpoint(cls, ckpt_path: str | Path, K: np.ndarray | None = None, input_size: int | None = None,
                        backend: str = "auto", cache_dir: str | Path | None = None, device: str = "cpu",
                        decode_options: dict | None = None, threads: int | None = None,
                        int8: dict | None = None) -> "Predictor":
        """A predictor for a PoseModule checkpoint with backend ``backend`` (``auto`` by default: the
        fastest for this machine, see :func:`singleshot6d.predict.auto.choose_backend`; or ``eager``,
        ``fast``, ``onnx``, ``onnx_int8``, ``torch_int8``). ``K`` default: :data:`singleshot6d.geometry.LINEMOD_K`;
        ``input_size`` default: :func:`~singleshot6d.model.yolo.resolve_input_size` (the checkpoint's test
        size, else its training size, else 416); ``cache_dir``: where ONNX / int8
        models of the checkpoint are kept (``auto`` uses a cached int8 model)."""
        from singleshot6d.geometry import LINEMOD_K
        from singleshot6d.predict.auto import build_backend

        checkpoint = Checkpoint(ckpt_path)
        spec = checkpoint.spec()
        size = resolve_input_size(input_size, spec.test_size, spec.input_size)
        runner = build_backend(backend, checkpoint.network(), spec, size, ckpt_path, cache_dir, device=device,
                               threads=threads, int8=int8)
        return cls(runner, spec, LINEMOD_K if K is None else K, size, decode_options)

    @property
    def pnp_method(self) -> str:
        return self.pipeline.pnp_method

    @property
    def decode_options(self) -> dict:
        return self.pipeline.decode_options
