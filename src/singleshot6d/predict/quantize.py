"""int8 post-training quantization: of an exported ONNX model (onnxruntime static QDQ) and of the
PyTorch network (PT2E with the X86 Inductor quantizer, compiled ahead of time into a ``.pt2`` package).

:func:`quantize_onnx` calibrates the activation ranges on images preprocessed exactly as the predictor
preprocesses them (float32 ``(1, 3, S, S)`` in [0, 1]) and writes a QDQ model: weights int8 per output
channel, activations uint8 (what onnxruntime's x86 int8 convolution kernels take), every convolution and
leaky ReLU in int8. ``exclude_head`` keeps the last 1×1 convolution (the raw head) in float32; on the
demo checkpoint that did not measurably improve accuracy, so it is off by default (docs/model.md, "int8").

:func:`quantize_pt2e` is PyTorch's flow: ``torch.export`` of the network, ``prepare_pt2e`` with the X86
Inductor quantizer's default configuration (int8 weights per output channel, uint8 activations with
static ranges from histogram observers, BatchNorm folded), calibration, ``convert_pt2e``.
:func:`package_pt2e` compiles that with AOTInductor (constant freezing on: the int8 weights are packed for oneDNN's int8 convolutions —
AVX2, AVX-512 VNNI or AMX) into one ``.pt2`` file, which :class:`TorchInt8Predictor` loads in a
fraction of a second and runs with torch alone. Making the package needs torchao (``pip install -e
".[torchao]"``: the flow moved there from ``torch.ao``) and a C++ compiler; running it needs neither.
On the AVX2 EPYC it ran 0.97–1.28× the speed of onnxruntime int8 in three runs, and steadier (93–100
against 92–120 ms at 416; docs/model.md, "int8").

``python predict.py ckpt_path=… export=onnx_int8|torch_int8`` calibrates on the checkpoint's own
training images (:mod:`singleshot6d.predict.int8`); this module knows nothing about datasets.
"""
from __future__ import annotations

import itertools
import logging
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np
import torch

from singleshot6d.predict.export import INPUT_NAME, OUTPUT_NAME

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
    """Write the int8 QDQ model of ``fp32_path`` (an :func:`singleshot6d.predict.export.export_onnx` file) to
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


# ----------------------------------------------------------------------------- PyTorch (PT2E) int8
#: What to install when torchao is missing.
TORCHAO_HINT = 'PyTorch int8 (PT2E) needs torchao to make the model: pip install -e ".[torchao]"'
#: The largest batch a :func:`package_pt2e` model takes (the batch dimension is dynamic up to it).
MAX_BATCH = 64


def _batch_dim():
    return torch.export.Dim("batch", min=1, max=MAX_BATCH)


def quantize_pt2e(model: torch.nn.Module, calibration: Iterable[np.ndarray | torch.Tensor]) -> torch.nn.Module:
    """The int8 (PT2E, X86 Inductor quantizer) graph module of ``model`` (float32; put in eval mode, its
    weights not changed), exported at the image size of the first calibration batch (the batch
    dimension dynamic, 1 … :data:`MAX_BATCH`) and calibrated on all of them.

    ``calibration``: float32 images ``(1, 3, S, S)`` in [0, 1], all of one size; at least one. The result
    runs eagerly (reference int8 arithmetic, slow); :func:`package_pt2e` makes it fast. ImportError with
    :data:`TORCHAO_HINT` without torchao.
    """
    try:
        from torchao.quantization.pt2e.quantize_pt2e import convert_pt2e, prepare_pt2e
        from torchao.quantization.pt2e.quantizer import x86_inductor_quantizer as x86
    except ImportError as err:
        raise ImportError(TORCHAO_HINT) from err
    batches = (torch.as_tensor(b, dtype=torch.float32) for b in calibration)
    first = next(batches, None)
    if first is None:
        raise ValueError("int8 calibration needs at least one image")
    quantizer = x86.X86InductorQuantizer()
    quantizer.set_global(x86.get_default_x86_inductor_quantization_config())
    count = 1
    with torch.no_grad():
        # a batch of 2 to export from: size 1 would be specialised (the batch stays dynamic)
        sample = torch.cat([first, first])
        program = torch.export.export(model.eval(), (sample,), dynamic_shapes=({0: _batch_dim()},))
        prepared = prepare_pt2e(program.module(), quantizer)
        prepared(first)
        for batch in batches:
            prepared(batch)
            count += 1
        converted = convert_pt2e(prepared)
    log.info("PT2E int8: calibrated on %d images at %d px", count, first.shape[-1])
    return converted


def package_pt2e(quantized: torch.nn.Module, input_size: int, out_path: str | Path,
                 metadata: dict[str, str] | None = None, overwrite: bool = False) -> Path:
    """Compile a :func:`quantize_pt2e` module for inputs ``(B, 3, S, S)``, S = ``input_size``, B = 1 …
    :data:`MAX_BATCH`, into the AOTInductor package ``out_path`` (``.pt2``) with ``metadata`` (strings)
    stored in it. Takes about half a minute for the full-width network on 2 cores."""
    import torch._inductor.config as inductor

    out_path = Path(out_path)
    if out_path.exists() and not overwrite:
        raise FileExistsError(f"{out_path} exists; remove it or pass overwrite=True")
    sample = torch.zeros(2, 3, input_size, input_size)
    with torch.no_grad(), inductor.patch(freezing=True):  # freezing: weights packed for oneDNN int8
        program = torch.export.export(quantized, (sample,), dynamic_shapes=({0: _batch_dim()},))
        torch._inductor.aoti_compile_and_package(
            program, package_path=str(out_path),
            inductor_configs={"aot_inductor.metadata": {k: str(v) for k, v in (metadata or {}).items()}})
    return out_path


class TorchInt8Predictor:
    """Raw-head inference of a :func:`package_pt2e` package: ``predictor(images)`` → float32 tensor,
    like :class:`singleshot6d.predict.export.OnnxPredictor`.

    ``images``: float32 ``(B, 3, S, S)`` in [0, 1], S the package's input size, 1 ≤ B ≤ :data:`MAX_BATCH`.
    Runs on torch's intra-op threads (``torch.set_num_threads``). ``num_classes``, ``num_anchors``,
    ``width``, ``input_size`` come from the package's metadata.
    """

    name = "torch_int8"

    def __init__(self, path: str | Path):
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"PyTorch int8 model not found: {path}")
        self.runner = torch._inductor.aoti_load_package(str(path))
        meta = self.runner.get_metadata()
        self.num_classes = int(meta["num_classes"]) if "num_classes" in meta else None
        self.num_anchors = int(meta["num_anchors"]) if "num_anchors" in meta else None
        self.width = float(meta["width"]) if "width" in meta else None
        if "input_size" not in meta:
            raise ValueError(f"{path} is no singleshot6d PyTorch int8 model (no input_size in its metadata)")
        self.input_size = int(meta["input_size"])

    def __call__(self, images) -> torch.Tensor:
        x = torch.as_tensor(images, dtype=torch.float32)
        if x.ndim != 4 or tuple(x.shape[1:]) != (3, self.input_size, self.input_size) \
                or not 1 <= x.shape[0] <= MAX_BATCH:
            raise ValueError(f"this PyTorch int8 model takes images (B, 3, {self.input_size}, {self.input_size}) "
                             f"with 1 ≤ B ≤ {MAX_BATCH} (it was compiled for that size), got {tuple(x.shape)}")
        with torch.no_grad():
            return self.runner(x.contiguous())
