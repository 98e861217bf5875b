"""ONNX export of YoloPose (dynamic batch and input size) and an onnxruntime runner.

``python -m singleshot6d.predict.export --weights F.weights --out model.onnx`` (darknet weights) or
``--ckpt F.ckpt`` (a Lightning checkpoint of ``PoseModule``, whose network is its attribute ``net``).
The exported graph takes ``images`` float32 ``(B, 3, H, W)`` RGB in [0, 1] (H, W multiples of 32) and
returns ``raw`` float32 ``(B, A·(19+C), H/32, W/32)``, the same raw head as ``YoloPose.forward``; the
model's ``num_classes``, ``num_anchors``, ``width`` are stored as ONNX metadata. :class:`OnnxPredictor`
has the call signature of :class:`singleshot6d.model.fast.FastPredictor`, so decoding and PnP are shared.
"""
from __future__ import annotations

import argparse
import logging
import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from singleshot6d.model.checkpoint import Checkpoint
from singleshot6d.core.errors import InputError, import_extra, run_tool
from singleshot6d.model import YoloPose, load_darknet_weights
from singleshot6d.model.fast import fold_batchnorm

log = logging.getLogger(__name__)

INPUT_NAME, OUTPUT_NAME = "images", "raw"
_META_KEYS = ("num_classes", "num_anchors", "width")


def export_onnx(model: YoloPose, path: str | Path, opset: int = 17, sample_size: int = 416,
                check_sizes: tuple[tuple[int, int, int], ...] = ((1, 416, 416), (2, 320, 384)),
                atol: float = 1e-4, dynamo: bool = False, overwrite: bool = False) -> float:
    """Export ``model`` (BatchNorm folded, float32, eval) to ``path`` and check it against PyTorch.

    Args:
        model: the network (not modified).
        path: output ``.onnx`` file.
        opset: ONNX opset (≥ 17).
        sample_size: square input size used for tracing; the graph is dynamic in batch, height, width.
        check_sizes: ``(batch, height, width)`` inputs on which onnxruntime is compared with PyTorch.
        atol: largest allowed absolute difference of the raw outputs.
        dynamo: use the torch.export-based exporter instead of the TorchScript one (slower, same graph).
        overwrite: replace an existing ``path`` (otherwise FileExistsError).

    Returns the largest absolute difference over ``check_sizes`` (also logged); raises RuntimeError if it
    exceeds ``atol``.
    """
    if opset < 17:
        raise ValueError(f"opset must be >= 17, got {opset}")
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; remove it or pass overwrite=True (--overwrite)")
    import_extra("onnx", "onnx")  # before the export: a missing extra is named, not a torch.onnx error
    net = fold_batchnorm(model).cpu()
    model.check_input(torch.zeros(1, 3, sample_size, sample_size))
    sample = torch.rand(1, 3, sample_size, sample_size, generator=torch.Generator().manual_seed(0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", (DeprecationWarning, FutureWarning, torch.jit.TracerWarning))
        if dynamo:
            from torch.export import Dim

            shapes = {"x": {0: Dim("batch", min=1, max=4096), 2: 32 * Dim("rows", min=1, max=1024),
                            3: 32 * Dim("cols", min=1, max=1024)}}
            program = torch.onnx.export(net, (sample,), dynamo=True, opset_version=max(opset, 18),
                                        input_names=[INPUT_NAME], output_names=[OUTPUT_NAME],
                                        dynamic_shapes=shapes, verbose=False)
            program.save(str(path))
        else:
            axes = {INPUT_NAME: {0: "batch", 2: "height", 3: "width"},
                    OUTPUT_NAME: {0: "batch", 2: "rows", 3: "cols"}}
            torch.onnx.export(net, (sample,), str(path), dynamo=False, opset_version=opset,
                              input_names=[INPUT_NAME], output_names=[OUTPUT_NAME], dynamic_axes=axes)
    _write_metadata(path, {k: getattr(model, k) for k in _META_KEYS})
    diff = check_onnx(net, path, check_sizes)
    log.info("exported %s; max |onnxruntime - torch| = %.3g over inputs %s", path, diff, list(check_sizes))
    if not diff <= atol:
        raise RuntimeError(f"{path}: onnxruntime differs from PyTorch by {diff:.3g} > atol {atol:g}")
    return diff


def check_onnx(model: torch.nn.Module, path: str | Path,
               sizes: tuple[tuple[int, int, int], ...] = ((1, 416, 416),)) -> float:
    """Largest absolute difference of the raw outputs of onnxruntime (``path``) and ``model`` (eval)
    on random images of the given ``(batch, height, width)`` sizes."""
    runner = OnnxPredictor(path)
    g = torch.Generator().manual_seed(1)
    worst = 0.0
    for batch, height, width in sizes:
        x = torch.rand(batch, 3, height, width, generator=g)
        with torch.inference_mode():
            ref = model.eval()(x)
        worst = max(worst, float((runner(x) - ref).abs().max()))
    return worst


def _write_metadata(path: Path, values: Mapping[str, object]) -> None:
    onnx = import_extra("onnx", "onnx")

    proto = onnx.load(str(path))
    for key, value in values.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, str(value)
    onnx.save(proto, str(path))


class OnnxPredictor:
    """Raw-head inference with onnxruntime: ``predictor(images)`` → float32 tensor, like FastPredictor.

    Args:
        path: an ``.onnx`` file written by :func:`export_onnx`.
        providers: onnxruntime execution providers (default: CUDA if available, else CPU).
        threads: intra-op threads (default: onnxruntime's choice, the physical cores).

    ``images``: float32 ``(B, 3, H, W)`` in [0, 1] (tensor or numpy). Returns ``(B, A·(19+C), H/32, W/32)``.
    ``num_classes``, ``num_anchors``, ``width`` come from the file's metadata (None when absent).
    """

    stride = YoloPose.stride

    def __init__(self, path: str | Path, providers: list[str] | None = None, threads: int | None = None):
        ort = import_extra("onnxruntime", "onnx")
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"ONNX model not found: {path}")
        options = ort.SessionOptions()
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        if threads:
            options.intra_op_num_threads = int(threads)
        if providers is None:
            available = ort.get_available_providers()
            providers = [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in available]
        try:
            self.session = ort.InferenceSession(str(path), options, providers=providers)
        except Exception as error:  # noqa: BLE001 - onnxruntime's own error types, one per failure
            reason = str(error).splitlines()[0]
            raise InputError(f"{path}: not an ONNX model that onnxruntime can load ({reason})") from error
        meta = self.session.get_modelmeta().custom_metadata_map
        #: the backend name (singleshot6d.predict.auto.BACKENDS): int8 models carry ``quantization`` metadata
        self.name = "onnx_int8" if "quantization" in meta else "onnx"
        self.num_classes = int(meta["num_classes"]) if "num_classes" in meta else None
        self.num_anchors = int(meta["num_anchors"]) if "num_anchors" in meta else None
        self.width = float(meta["width"]) if "width" in meta else None
        self.input_name = self.session.get_inputs()[0].name

    def __call__(self, images) -> torch.Tensor:
        x = images.detach().cpu().numpy() if isinstance(images, torch.Tensor) else np.asarray(images)
        if x.ndim != 4 or x.shape[1] != 3 or x.shape[2] % self.stride or x.shape[3] % self.stride \
                or 0 in x.shape:
            raise ValueError(f"OnnxPredictor expects images (B, 3, H, W) with H and W positive multiples "
                             f"of {self.stride}, got shape {x.shape}")
        out = self.session.run(None, {self.input_name: np.ascontiguousarray(x, dtype=np.float32)})[0]
        return torch.from_numpy(out)


def main(argv: list[str] | None = None) -> float:
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.predict.export", description=__doc__.split("\n\n")[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--weights", help="darknet .weights file (full model)")
    source.add_argument("--ckpt", help="Lightning checkpoint of PoseModule (or a YoloPose state_dict)")
    parser.add_argument("--out", required=True, help="output .onnx file")
    parser.add_argument("--num-classes", type=int, help="C (default: from the checkpoint, else 1)")
    parser.add_argument("--num-anchors", type=int, help="A (default: from the checkpoint, else 1)")
    parser.add_argument("--width", type=float, help="channel width multiplier (default: checkpoint / 1.0)")
    parser.add_argument("--size", type=int, default=416, help="tracing and check input size (multiple of 32)")
    parser.add_argument("--opset", type=int, default=17)
    parser.add_argument("--dynamo", action="store_true", help="use the torch.export-based exporter")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.weights:
        model = YoloPose(num_classes=args.num_classes or 1, num_anchors=args.num_anchors or 1,
                         width=args.width or 1.0)
        report = load_darknet_weights(model, args.weights)
        if not report.complete:
            parser.error(f"{args.weights} holds only {report.layers_loaded} of {report.layers_total} layers "
                         f"(a trunk?); export needs a full model")
    else:
        model = Checkpoint(args.ckpt).network(args.num_classes, args.num_anchors, args.width)
    size = args.size
    diff = export_onnx(model.eval(), args.out, opset=args.opset, sample_size=size,
                       check_sizes=((1, size, size), (2, size - 32 * (size > 32), size)), dynamo=args.dynamo,
                       overwrite=args.overwrite)
    print(f"wrote {args.out}: max |onnxruntime - torch| = {diff:.3g}")
    return diff


if __name__ == "__main__":
    run_tool(main)
