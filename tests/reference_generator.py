"""The seeded random darknet weights and inputs the reference parity fixtures were made with.

The released code's outputs in ``fixtures/reference/forward/`` are for weights drawn, layer by layer in
darknet file order, from ``numpy.random.default_rng(seed)`` (float64 draws cast to float32):

* a conv layer with BatchNorm: β ~ U(−0.1, 0.1), γ ~ U(0.8, 1.2), running mean ~ U(−0.1, 0.1), running
  variance ~ U(0.8, 1.25) (each ``[out]``), then the kernel ~ N(0, 1)·√(2 / fan_in), ``[out, in, k, k]``;
* the final 1×1 head: bias ~ U(−0.5, 0.5), then the kernel ~ N(0, 1)·2 / √fan_in;

and for inputs ``default_rng(seed + 1000).random((1, 3, S, S), dtype=float32)``. This module draws the
same streams from the layer shapes of :class:`singleshot6d.model.YoloPose`; the tests compare what it
makes with the fixtures' SHA-256 digests, so a change of numpy's streams (or of this module) fails
loudly instead of comparing noise. A ``make_darknet_weights.py`` beside the fixtures is used instead
when there is one (tests/test_model.py).
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from singleshot6d.model import YoloPose

VARIANTS = {"single": dict(num_classes=1, num_anchors=1), "multi": dict(num_classes=13, num_anchors=5)}
BN_RANGES = {"bn.beta": (-0.1, 0.1), "bn.gamma": (0.8, 1.2), "bn.running_mean": (-0.1, 0.1),
             "bn.running_var": (0.8, 1.25)}
HEAD_BIAS = (-0.5, 0.5)
HEAD_GAIN = 2.0
HEADER = np.zeros(4, dtype="<i4")  # major, minor, revision, seen: all 0


def make_weights(variant: str, seed: int) -> list[tuple[int, str, np.ndarray]]:
    """Every array of the ``variant`` ("single" | "multi") network in file order: (layer index, name,
    float32 array)."""
    rng = np.random.default_rng(seed)
    out = []
    for index, layer in enumerate(YoloPose(**VARIANTS[variant]).darknet_layers()):
        conv = getattr(layer, "conv", layer)
        cout, cin, k, _ = conv.weight.shape
        fan_in = cin * k * k
        if conv is layer:  # the head: a biased conv, no BatchNorm
            out.append((index, "conv.bias", rng.uniform(*HEAD_BIAS, size=cout).astype(np.float32)))
            std = HEAD_GAIN / np.sqrt(fan_in)
        else:
            out += [(index, name, rng.uniform(*bounds, size=cout).astype(np.float32))
                    for name, bounds in BN_RANGES.items()]
            std = np.sqrt(2.0 / fan_in)
        out.append((index, "conv.weight", (rng.standard_normal(size=(cout, cin, k, k)) * std).astype(np.float32)))
    return out


def write_weights(path: str | Path, arrays: list[tuple[int, str, np.ndarray]]) -> int:
    """Write a darknet ``.weights`` file (the all-zero header, then the arrays as little-endian float32);
    returns its size in bytes."""
    with open(path, "wb") as f:
        f.write(HEADER.tobytes())
        for _, _, a in arrays:
            f.write(np.ascontiguousarray(a, dtype="<f4").tobytes())
    return Path(path).stat().st_size


def make_input(seed: int, size: int) -> np.ndarray:
    """The fixtures' network input: float32 (1, 3, size, size), uniform in [0, 1)."""
    return np.random.default_rng(seed + 1000).random((1, 3, size, size), dtype=np.float32)


def sha256_file(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            digest.update(block)
    return digest.hexdigest()
