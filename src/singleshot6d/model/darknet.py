"""Darknet ``.weights`` files in and out (the layout read by darknet and the released code).

A file is a header followed by float32 little-endian arrays, one group per conv layer in network order
(:meth:`YoloPose.darknet_layers`):

* conv + BN: ``beta[out], gamma[out], running_mean[out], running_var[out], weight[out, in, kh, kw]``;
* the linear head: ``bias[out], weight[out, in, 1, 1]``.

Header: ``major, minor, revision`` int32, then ``seen`` (images seen in training) as int32 when
``major·10 + minor < 2`` (or major/minor ≥ 1000), else as int64 — darknet's convention. The released
code's files and the parity fixtures use ``[0, 0, 0, 0]`` (16 bytes).

A file may stop after any layer (a trunk such as ``darknet19_448.conv.23``, which covers the first
:data:`DARKNET19_TRUNK_LAYERS` = 18 conv layers); the remaining layers keep their initialisation and a
warning says how many were loaded.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from singleshot6d.core.errors import InputError

from .yolo import ConvBNLeaky, YoloPose

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DarknetHeader:
    """The header of a ``.weights`` file; ``nbytes`` is its size (16 or 20)."""

    major: int = 0
    minor: int = 0
    revision: int = 0
    seen: int = 0

    @property
    def seen_is_int64(self) -> bool:
        return self.major * 10 + self.minor >= 2 and self.major < 1000 and self.minor < 1000

    @property
    def nbytes(self) -> int:
        return 12 + (8 if self.seen_is_int64 else 4)

    def to_bytes(self) -> bytes:
        head = np.array([self.major, self.minor, self.revision], dtype="<i4").tobytes()
        return head + np.array([self.seen], dtype="<i8" if self.seen_is_int64 else "<i4").tobytes()


@dataclass(frozen=True)
class LoadReport:
    """What :func:`load_darknet_weights` did."""

    path: str
    header: DarknetHeader
    layers_loaded: int
    layers_total: int

    @property
    def complete(self) -> bool:
        return self.layers_loaded == self.layers_total


def _layer_tensors(layer: nn.Module) -> list[torch.Tensor]:
    """The tensors of one conv layer in file order."""
    if isinstance(layer, ConvBNLeaky):
        if not isinstance(layer.bn, nn.BatchNorm2d):
            raise TypeError("darknet weights need the BatchNorm layers; save before folding them")
        bn = layer.bn
        return [bn.bias, bn.weight, bn.running_mean, bn.running_var, layer.conv.weight]
    if isinstance(layer, nn.Conv2d) and layer.bias is not None:
        return [layer.bias, layer.weight]
    raise TypeError(f"not a darknet conv layer: {layer!r}")


def _layer_sizes(model: YoloPose) -> list[int]:
    return [sum(t.numel() for t in _layer_tensors(layer)) for layer in model.darknet_layers()]


def read_header(path: str | Path) -> DarknetHeader:
    """Read the header of a ``.weights`` file."""
    with open(path, "rb") as fh:
        raw = fh.read(20)
    if len(raw) < 16:
        raise InputError(f"{path}: {len(raw)} bytes is too short for a darknet header (16 or 20 bytes)")
    major, minor, revision = (int(v) for v in np.frombuffer(raw[:12], dtype="<i4"))
    probe = DarknetHeader(major, minor, revision)
    if probe.seen_is_int64:
        if len(raw) < 20:
            raise InputError(f"{path}: version {major}.{minor} needs a 20-byte header, file has {len(raw)} bytes")
        seen = int(np.frombuffer(raw[12:20], dtype="<i8")[0])
    else:
        seen = int(np.frombuffer(raw[12:16], dtype="<i4")[0])
    return DarknetHeader(major, minor, revision, seen)


def load_darknet_weights(model: YoloPose, path: str | Path) -> LoadReport:
    """Load a darknet ``.weights`` file into ``model`` (in place) and report what was loaded.

    The file may hold all 23 conv layers or only the first k (a trunk); it must end exactly at a layer
    boundary. Layers not in the file keep their current values, and a warning names how many were
    loaded. Raises :class:`~singleshot6d.core.errors.InputError` (naming the file, the expected and the
    actual number of floats) when the size does not fit the model.
    """
    path = Path(path)
    header = read_header(path)
    nbytes = path.stat().st_size - header.nbytes
    if nbytes % 4:
        raise InputError(f"{path}: {nbytes} bytes after the {header.nbytes}-byte header are not a whole "
                         f"number of float32 values")
    body = (np.memmap(path, dtype="<f4", mode="r", offset=header.nbytes) if nbytes
            else np.empty(0, dtype="<f4"))
    n_layers = load_darknet_floats(model, body, source=str(path))
    report = LoadReport(str(path), header, n_layers, len(model.darknet_layers()))
    if report.complete:
        log.info("loaded all %d darknet layers from %s", n_layers, path)
    else:
        log.warning("loaded %d of %d darknet layers from %s; the other %d keep their initialisation",
                    n_layers, report.layers_total, path, report.layers_total - n_layers)
    return report


def load_darknet_floats(model: YoloPose, floats: np.ndarray, source: str = "weights") -> int:
    """Copy the float32 body of a darknet file (everything after the header) into ``model``.

    ``floats`` is 1-D, the arrays of the first k conv layers in file order. Returns k. Raises InputError
    naming ``source``, the expected and the actual number of floats unless ``floats`` ends at a layer
    boundary.
    """
    floats = np.asarray(floats).reshape(-1)
    nfloats = floats.size
    sizes = _layer_sizes(model)
    bounds = np.cumsum([0, *sizes])
    if nfloats not in bounds[1:]:
        k = int(np.searchsorted(bounds, nfloats, side="right")) - 1
        near = f"{k} layers = {bounds[k]:,} floats" + (
            f" or {k + 1} layers = {bounds[k + 1]:,} floats" if k + 1 < len(bounds) else "")
        raise InputError(
            f"{source}: holds {nfloats:,} floats after its header, which is not a layer boundary of "
            f"{_describe(model)}: the full model needs {bounds[-1]:,} floats ({len(sizes)} layers); "
            f"nearest boundaries: {near}")
    n_layers = int(np.flatnonzero(bounds == nfloats)[0])
    pos = 0
    with torch.no_grad():
        for layer in model.darknet_layers()[:n_layers]:
            for t in _layer_tensors(layer):
                chunk = np.array(floats[pos:pos + t.numel()], dtype=np.float32).reshape(t.shape)
                t.copy_(torch.from_numpy(chunk))
                pos += t.numel()
    return n_layers


def save_darknet_weights(model: YoloPose, path: str | Path, num_layers: int | None = None,
                         header: DarknetHeader = DarknetHeader(), overwrite: bool = False) -> int:
    """Write ``model`` (its first ``num_layers`` conv layers; all by default) as a darknet file.

    The default header ``[0, 0, 0, 0]`` is the one the released code reads. Returns the file size in
    bytes. ``load_darknet_weights`` of the file restores the tensors bit for bit. An existing file is
    an error unless ``overwrite``.
    """
    layers = model.darknet_layers()
    n = len(layers) if num_layers is None else int(num_layers)
    if not 1 <= n <= len(layers):
        raise ValueError(f"num_layers must be in 1..{len(layers)}, got {num_layers}")
    tensors = [t for layer in layers[:n] for t in _layer_tensors(layer)]  # raises before writing
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; remove it or pass overwrite=True")
    with open(path, "wb") as fh:
        fh.write(header.to_bytes())
        for t in tensors:
            fh.write(t.detach().to("cpu", torch.float32).contiguous().numpy().astype("<f4").tobytes())
    return path.stat().st_size


def _describe(model: YoloPose) -> str:
    return (f"YoloPose(num_classes={model.num_classes}, num_anchors={model.num_anchors}, "
            f"width={model.width:g})")
