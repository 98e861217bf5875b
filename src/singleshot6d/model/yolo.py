"""The YOLOv2 pose network of Tekin et al. (docs/method.md), layer for layer the released ``yolo-pose.cfg``.

Darknet-19 trunk (18 conv layers, 5 max-pools, stride 32), two more 3×3×1024 convs, a passthrough from
the stride-16 feature (1×1×64 conv + space-to-depth "reorg") concatenated *before* the deep feature,
a 3×3×1024 conv and a linear 1×1 head with bias. Every conv but the head is conv (no bias) → BN → leaky.
"""
from __future__ import annotations

import torch
from torch import nn

from singleshot6d.core.errors import ConfigError

from .head import channels_per_anchor


# (out_channels, kernel) of the conv layers of the two trunk stages; "M" = 2×2 max-pool, stride 2.
# Stage 1 ends at stride 16 (the passthrough source, cfg layer 16); stage 2 continues to stride 32 and
# holds Darknet-19's last 5 conv layers plus the two extra 3×3×1024 convs of YOLOv2 (cfg 23, 24).
_STAGE1 = [(32, 3), "M", (64, 3), "M", (128, 3), (64, 1), (128, 3), "M",
           (256, 3), (128, 1), (256, 3), "M", (512, 3), (256, 1), (512, 3), (256, 1), (512, 3)]
_STAGE2 = ["M", (1024, 3), (512, 1), (1024, 3), (512, 1), (1024, 3), (1024, 3), (1024, 3)]
_PASSTHROUGH = 64
_FUSE = 1024
#: Conv layers of a Darknet-19 ImageNet trunk file such as ``darknet19_448.conv.23`` (its 23 *layers*
#: are these 18 convs and the 5 max-pools), i.e. the first 18 conv layers of this network.
DARKNET19_TRUNK_LAYERS = 18


def scale_channels(channels: int, width: float) -> int:
    """``channels × width`` rounded to the nearest integer, at least 1."""
    return max(1, int(round(channels * width)))


#: Below this many channels a channels_last CPU tensor is batch-normalised in NCHW while training:
#: PyTorch's channels_last BatchNorm kernels are 5–7× slower than its NCHW ones there (AMD EPYC AVX2,
#: torch 2.13; 8 channels, 256² × 8: 55 against 8 ms forward + backward) and faster from 16 on.
CHANNELS_LAST_BN_MIN_CHANNELS = 16


class BatchNorm2d(nn.BatchNorm2d):
    """``nn.BatchNorm2d`` that, while training on the CPU, computes a channels_last input with fewer
    than :data:`CHANNELS_LAST_BN_MIN_CHANNELS` channels on an NCHW copy and returns channels_last.

    The same parameters, buffers and results (the arithmetic is PyTorch's NCHW kernel's); the two
    copies cost less than the slow kernel saves: the demo's ¼-width training step is ≈ 1.2× faster
    (docs/training.md, "Training speed").
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if (self.training and x.device.type == "cpu" and x.dim() == 4
                and self.num_features < CHANNELS_LAST_BN_MIN_CHANNELS
                and not x.is_contiguous() and x.is_contiguous(memory_format=torch.channels_last)):
            return super().forward(x.contiguous()).contiguous(memory_format=torch.channels_last)
        return super().forward(x)


class ConvBNLeaky(nn.Sequential):
    """3×3 or 1×1 "same" conv without bias → BatchNorm → LeakyReLU (a darknet ``[convolutional]`` block).

    Children are named ``conv``, ``bn``, ``act``; :func:`singleshot6d.model.fast.fold_batchnorm`
    replaces ``bn`` by an identity and gives ``conv`` the folded bias.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int,
                 bn_momentum: float = 0.1, bn_eps: float = 1e-4, leaky_slope: float = 0.1):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size, padding=kernel_size // 2, bias=False)
        self.bn = BatchNorm2d(out_channels, eps=bn_eps, momentum=bn_momentum)
        self.act = nn.LeakyReLU(leaky_slope, inplace=True)


class Reorg(nn.Module):
    """Space-to-depth with the released code's channel order (offset-major).

    ``(B, C, H, W) → (B, s²·C, H/s, W/s)`` with
    ``out[:, (dy·s + dx)·C + c, i, j] = x[:, c, s·i + dy, s·j + dx]``.
    This is *not* ``pixel_unshuffle``'s order (``c·s² + dy·s + dx``); the darknet weights depend on it.
    """

    def __init__(self, stride: int = 2):
        super().__init__()
        self.stride = stride

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        s = self.stride
        x = x.reshape(b, c, h // s, s, w // s, s).permute(0, 3, 5, 1, 2, 4)
        return x.reshape(b, s * s * c, h // s, w // s)


def _stage(spec: list, in_channels: int, width: float, **block_args) -> tuple[nn.Sequential, int]:
    layers: list[nn.Module] = []
    for item in spec:
        if item == "M":
            layers.append(nn.MaxPool2d(2, 2))
        else:
            out, k = item
            out = scale_channels(out, width)
            layers.append(ConvBNLeaky(in_channels, out, k, **block_args))
            in_channels = out
    return nn.Sequential(*layers), in_channels


class YoloPose(nn.Module):
    """YOLOv2 single-shot 6D pose network.

    Args:
        num_classes: C, class scores per anchor (1 for a single-object model).
        num_anchors: A (1 single-object, 5 for the released Occlusion model).
        width: multiplies every channel count (1.0 = the paper's network; ¼ or ⅛ for tests and CPU
            demos), see :func:`scale_channels`. The head always has ``A·(19 + C)`` channels.
        bn_momentum: PyTorch BatchNorm momentum (the released code used the default 0.1).
        bn_eps: BatchNorm epsilon (1e-4 as in darknet / the released code).
        leaky_slope: negative slope of the leaky ReLUs (0.1).

    Starting weights (``model.init_weights``) are loaded after construction by
    :func:`singleshot6d.model.pretrained.load_init_weights`.

    ``forward(x)`` takes RGB images ``(B, 3, H, W)`` in [0, 1] with H, W multiples of 32 and returns the
    raw head ``(B, A·(19+C), H/32, W/32)`` (no activation), per anchor (anchor-major) the channels
    ``[x0, y0, …, x8, y8, conf, cls_0, …, cls_{C-1}]``.
    """

    stride = 32

    def __init__(self, num_classes: int = 1, num_anchors: int = 1, width: float = 1.0,
                 bn_momentum: float = 0.1, bn_eps: float = 1e-4, leaky_slope: float = 0.1):
        super().__init__()
        if num_classes < 1 or num_anchors < 1:
            raise ValueError(f"num_classes and num_anchors must be >= 1, got {num_classes}, {num_anchors}")
        if not width > 0:
            raise ValueError(f"width must be > 0, got {width}")
        self.num_classes = int(num_classes)
        self.num_anchors = int(num_anchors)
        self.width = float(width)
        block = dict(bn_momentum=bn_momentum, bn_eps=bn_eps, leaky_slope=leaky_slope)
        self.stage1, c16 = _stage(_STAGE1, 3, width, **block)
        self.stage2, c32 = _stage(_STAGE2, c16, width, **block)
        cpass = scale_channels(_PASSTHROUGH, width)
        self.passthrough = ConvBNLeaky(c16, cpass, 1, **block)
        self.reorg = Reorg(2)
        self.fuse = ConvBNLeaky(4 * cpass + c32, scale_channels(_FUSE, width), 3, **block)
        self.head = nn.Conv2d(scale_channels(_FUSE, width), self.num_outputs, 1, bias=True)

    @property
    def num_outputs(self) -> int:
        """Head channels ``A·(19 + C)``."""
        return self.num_anchors * channels_per_anchor(self.num_classes)

    def darknet_layers(self) -> list[nn.Module]:
        """The 23 conv layers in darknet file order: ``ConvBNLeaky`` blocks, then the head ``Conv2d``."""
        blocks = [m for m in (*self.stage1, *self.stage2) if isinstance(m, ConvBNLeaky)]
        return [*blocks, self.passthrough, self.fuse, self.head]

    def check_input(self, x: torch.Tensor) -> None:
        """Raise ValueError unless ``x`` is ``(B, 3, H, W)`` with H and W multiples of 32."""
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"YoloPose expects images (B, 3, H, W), got shape {tuple(x.shape)}")
        h, w = x.shape[-2:]
        if h % self.stride or w % self.stride or h == 0 or w == 0:
            raise ValueError(f"YoloPose input height and width must be positive multiples of "
                             f"{self.stride}, got {h}×{w}")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (torch.jit.is_tracing() or torch.onnx.is_in_onnx_export() or torch.compiler.is_compiling()):
            self.check_input(x)  # graph capture sees symbolic shapes; callers check the real input
        x16 = self.stage1(x)
        x32 = self.stage2(x16)
        passthrough = self.reorg(self.passthrough(x16))
        return self.head(self.fuse(torch.cat([passthrough, x32], dim=1)))


def check_input_size(input_size: int, stride: int = YoloPose.stride) -> None:
    """Raise :class:`~singleshot6d.core.errors.ConfigError` unless ``input_size`` is a positive multiple of the network stride (32)."""
    if int(input_size) != input_size or input_size <= 0 or input_size % stride:
        raise ConfigError(f"input_size must be a positive multiple of {stride} (e.g. 416), got {input_size}")


#: The network input side when neither the caller nor the checkpoint gives one (the paper's test size).
DEFAULT_INPUT_SIZE = 416


def resolve_input_size(explicit: int | None = None, test_size: int | None = None,
                       train_size: int | None = None) -> int:
    """The square network input side (px) that a test or a prediction runs at: the first given of

    1. ``explicit``: what the caller asks for (``predict.py input_size=…``, ``eval.py data.test_size=…``);
    2. ``test_size``: the side the checkpoint's run tested at (its ``data.test_size``);
    3. ``train_size``: the side it trained and validated at (its ``data.input_size``);
    4. :data:`DEFAULT_INPUT_SIZE`.

    ConfigError unless the result is a positive multiple of the stride (32).
    """
    size = next((int(v) for v in (explicit, test_size, train_size) if v), DEFAULT_INPUT_SIZE)
    check_input_size(size)
    return size
