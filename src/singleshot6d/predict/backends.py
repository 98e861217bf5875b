"""The backends that run a prediction model: ``images (B,3,S,S) float32 → raw head`` (eager PyTorch,
the fast path, onnxruntime); the int8 ones and ``backend=auto`` are :mod:`singleshot6d.predict.auto`."""
from __future__ import annotations

import logging
from pathlib import Path

import torch

from singleshot6d.model.fast import FastPredictor
from singleshot6d.predict.export import OnnxPredictor

log = logging.getLogger(__name__)


class TorchBackend:
    """Eager PyTorch: ``backend(images (B,3,S,S))`` → raw head float32 CPU tensor (eval mode)."""

    name = "eager"  # the backend name (singleshot6d.predict.auto.BACKENDS)

    def __init__(self, net: torch.nn.Module, device: str | torch.device = "cpu"):
        self.device = torch.device(device)
        self.net = net.eval().to(self.device)

    @torch.inference_mode()
    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        return self.net(torch.as_tensor(images).to(self.device)).float().cpu()


def make_backend(net: torch.nn.Module | None = None, onnx: str | Path | None = None, fast: bool = False,
                 device: str = "cpu", fast_dtype: str = "auto", threads: int | None = None):
    """The callable ``images (B,3,S,S) → raw head`` for a torch ``net`` (eager, or
    :class:`singleshot6d.model.fast.FastPredictor` with ``fast``) or an ONNX file
    (:class:`singleshot6d.predict.export.OnnxPredictor`)."""
    if onnx is not None:
        if fast:
            log.info("the fast path has no effect with an ONNX model (onnxruntime optimises the graph itself)")
        return OnnxPredictor(onnx, threads=threads)
    if net is None:
        raise ValueError("make_backend needs a network or an ONNX file")
    if fast:
        return FastPredictor(net, device=device, dtype=fast_dtype)
    return TorchBackend(net, device)
