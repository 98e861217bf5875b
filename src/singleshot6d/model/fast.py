"""Inference fast path: BatchNorm folded into the convolutions, channels_last, reduced precision.

* :func:`fold_batchnorm` returns an eval-mode copy whose ``ConvBNLeaky`` blocks are a conv with bias
  followed by the leaky ReLU (exact in float32 to ~1e-5; the folding is computed in float64).
* :class:`FastPredictor` runs the folded copy in channels_last memory format, in bfloat16 on CPUs with
  native bf16 (AVX512-BF16 or AMX), in float16 on CUDA, in float32 otherwise. It returns the raw head in
  float32, so decoding and PnP are the same as for the eager model.
"""
from __future__ import annotations

import copy
import logging

import torch
from torch import nn

from singleshot6d.core.hardware import cpu_native_bf16
from .yolo import ConvBNLeaky, YoloPose

log = logging.getLogger(__name__)

DTYPES = {"float32": torch.float32, "fp32": torch.float32, "bfloat16": torch.bfloat16,
          "bf16": torch.bfloat16, "float16": torch.float16, "fp16": torch.float16}


def fold_batchnorm(model: YoloPose) -> YoloPose:
    """An eval-mode float32 copy of ``model`` with every BatchNorm folded into the conv before it.

    With ``s = γ / sqrt(running_var + eps)``: ``W' = W·s`` (per output channel), ``b' = β − running_mean·s``.
    The input model is not modified. The copy cannot be saved as darknet weights (no BN left).
    """
    folded = copy.deepcopy(model).float().eval()
    for block in folded.modules():
        if isinstance(block, ConvBNLeaky) and isinstance(block.bn, nn.BatchNorm2d):
            conv, bn = block.conv, block.bn
            scale = bn.weight.double() / torch.sqrt(bn.running_var.double() + bn.eps)
            fused = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
                              conv.padding, conv.dilation, conv.groups, bias=True)
            with torch.no_grad():
                fused.weight.copy_(conv.weight.double() * scale.view(-1, 1, 1, 1))
                bias = conv.bias.double() if conv.bias is not None else torch.zeros_like(scale)
                fused.bias.copy_(bn.bias.double() + (bias - bn.running_mean.double()) * scale)
            block.conv = fused.to(conv.weight.device)
            block.bn = nn.Identity()
    return folded


def resolve_dtype(device: torch.device, dtype: str | torch.dtype = "auto") -> torch.dtype:
    """The compute dtype for ``device``: ``"auto"`` = float16 on CUDA, bfloat16 on a CPU with native
    bf16, float32 otherwise; names (``"bf16"``, ``"float32"``, …) and torch dtypes are accepted."""
    if isinstance(dtype, torch.dtype):
        return dtype
    if dtype == "auto":
        if device.type == "cuda":
            return torch.float16
        return torch.bfloat16 if device.type == "cpu" and cpu_native_bf16() else torch.float32
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be 'auto' or one of {sorted(DTYPES)}, got {dtype!r}")
    return DTYPES[dtype]


class FastPredictor:
    """Raw-head inference with the fast path.

    Args:
        model: a YoloPose (left untouched; a folded copy is made).
        device: where to run (``"cpu"``, ``"cuda"``, …).
        dtype: compute dtype, see :func:`resolve_dtype`.
        channels_last: use the channels_last memory format (faster with oneDNN and on tensor cores).
        jit: trace and freeze the folded network on the first call (TorchScript; lets oneDNN prepack
            the weights, docs/model.md). The traced graph is shape-generic.

    ``predictor(images)`` takes float32 RGB images ``(B, 3, H, W)`` in [0, 1] (tensor or numpy, H and W
    multiples of 32) and returns the raw head ``(B, A·(19+C), H/32, W/32)`` as a float32 CPU tensor.
    """

    def __init__(self, model: YoloPose, device: str | torch.device = "cpu", dtype: str | torch.dtype = "auto",
                 channels_last: bool = True, jit: bool = True):
        self.device = torch.device(device)
        self.dtype = resolve_dtype(self.device, dtype)
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        net = fold_batchnorm(model)
        self.net = net.to(device=self.device, dtype=self.dtype, memory_format=self.memory_format)
        self.num_classes, self.num_anchors, self.stride = model.num_classes, model.num_anchors, model.stride
        self.jit = jit
        self._run = None if jit else self.net
        self.name = "fast"  # the backend name (singleshot6d.predict.auto.BACKENDS)
        log.info("FastPredictor on %s in %s", self.device, self.dtype)

    @torch.inference_mode()
    def __call__(self, images) -> torch.Tensor:
        x = torch.as_tensor(images)
        self.net.check_input(x)
        x = x.to(device=self.device, dtype=self.dtype).contiguous(memory_format=self.memory_format)
        if self._run is None:
            self._run = torch.jit.freeze(torch.jit.trace(self.net, x, check_trace=False))
        return self._run(x).float().cpu().contiguous()
