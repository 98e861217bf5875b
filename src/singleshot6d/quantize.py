"""int8 post-training quantization of an exported ONNX model (onnxruntime static QDQ).

:func:`quantize_onnx` calibrates the activation ranges on images preprocessed exactly as the predictor
preprocesses them (float32 ``(1, 3, S, S)`` in [0, 1]) and writes a QDQ model: weights int8 per output
channel, activations uint8 (what onnxruntime's x86 int8 convolution kernels take), every convolution and
leaky ReLU in int8. ``exclude_head`` keeps the last 1×1 convolution (the raw head) in float32; on the
demo checkpoint that did not measurably improve accuracy, so it is off by default (docs/model.md, "int8").

``python predict.py ckpt_path=… export=onnx_int8`` calibrates on the checkpoint's own training images
(:mod:`singleshot6d.predict.int8`); this module knows nothing about datasets.
"""
from __future__ import annotations

import itertools
import logging
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from .export import INPUT_NAME, OUTPUT_NAME

log = logging.getLogger(__name__)

#: onnxruntime calibration methods by config name.
CALIBRATION_METHODS = ("minmax", "entropy", "percentile")
#: The default: percentile ranges (onnxruntime's 99.999th percentile of |activation|) kept the demo's
#: proj5 within 1 point of float32 where min/max ranges lost 1.5–4.5 points (docs/model.md, "int8").
DEFAULT_CALIBRATION = "percentile"


def head_nodes(path: str | Path) -> list[str]:
    """Names of the nodes from the last convolution to the graph output (the raw head conv and any
    reshape after it): what ``exclude_head`` leaves in float32."""
    import onnx

    graph = onnx.load(str(path)).graph
    producer = {out: node for node in graph.node for out in node.output}
    names, tensor = [], OUTPUT_NAME
    while tensor in producer:
        node = producer[tensor]
        names.append(node.name)
        if node.op_type == "Conv":
            return names
        tensor = node.input[0]
    raise ValueError(f"{path}: no convolution feeds the output {OUTPUT_NAME!r}")


class _Reader:
    """An onnxruntime CalibrationDataReader over float32 image batches."""

    def __init__(self, batches: Iterable[np.ndarray]):
        self._batches: Iterator[np.ndarray] = iter(batches)
        self.count = 0

    def get_next(self) -> dict | None:
        batch = next(self._batches, None)
        if batch is None:
            return None
        self.count += 1
        return {INPUT_NAME: np.ascontiguousarray(batch, dtype=np.float32)}

    def rewind(self) -> None:  # onnxruntime calls it between passes of some methods
        pass


def quantize_onnx(fp32_path: str | Path, out_path: str | Path, calibration: Iterable[np.ndarray],
                  per_channel: bool = True, exclude_head: bool = False, method: str = DEFAULT_CALIBRATION,
                  overwrite: bool = False) -> Path:
    """Write the int8 QDQ model of ``fp32_path`` (an :func:`singleshot6d.export.export_onnx` file) to
    ``out_path``, with activation ranges calibrated on ``calibration``.

    Args:
        fp32_path: the float32 ONNX model.
        out_path: where the int8 model goes (its metadata — classes, anchors, width — is copied).
        calibration: float32 images ``(B, 3, S, S)`` in [0, 1], preprocessed like the predictor does;
            at least one batch. Deterministic for the same images.
        per_channel: one weight scale per output channel (recommended; per-tensor loses accuracy).
        exclude_head: keep the final convolution (the raw head) in float32.
        method: activation range calibration, one of :data:`CALIBRATION_METHODS`.
        overwrite: replace an existing ``out_path``.
    """
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    if method not in CALIBRATION_METHODS:
        raise ValueError(f"calibration method must be one of {CALIBRATION_METHODS}, got {method!r}")
    fp32_path, out_path = Path(fp32_path), Path(out_path)
    if out_path.exists() and not overwrite:
        raise FileExistsError(f"{out_path} exists; remove it or pass overwrite=True")
    batches = iter(calibration)
    first = next(batches, None)
    if first is None:
        raise ValueError("int8 calibration needs at least one image")
    reader = _Reader(itertools.chain([first], batches))
    excluded = head_nodes(fp32_path) if exclude_head else []
    with tempfile.TemporaryDirectory(prefix="ss6d-int8-") as tmp:
        prepared = Path(tmp) / "prepared.onnx"
        quant_pre_process(str(fp32_path), str(prepared), skip_symbolic_shape=True)
        quantize_static(str(prepared), str(out_path), reader, quant_format=QuantFormat.QDQ,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        per_channel=per_channel, nodes_to_exclude=excluded,
                        calibrate_method={"minmax": CalibrationMethod.MinMax,
                                          "entropy": CalibrationMethod.Entropy,
                                          "percentile": CalibrationMethod.Percentile}[method])
    source, proto = onnx.load(str(fp32_path)), onnx.load(str(out_path))
    have = {p.key for p in proto.metadata_props}
    for prop in source.metadata_props:
        if prop.key not in have:
            entry = proto.metadata_props.add()
            entry.key, entry.value = prop.key, prop.value
    entry = proto.metadata_props.add()
    entry.key, entry.value = "quantization", (f"int8 QDQ, {reader.count} calibration batches, {method}, "
                                              f"per_channel={per_channel}, head excluded={exclude_head}")
    onnx.save(proto, str(out_path))
    log.info("wrote %s: int8 QDQ calibrated on %d batches (%s, per-channel weights %s, head %s)", out_path,
             reader.count, method, per_channel, "float32" if exclude_head else "int8")
    return out_path
