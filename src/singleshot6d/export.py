"""ONNX export of YoloPose (dynamic batch and input size) and an onnxruntime runner.

``python -m singleshot6d.export --weights F.weights --out model.onnx`` (darknet weights) or
``--ckpt F.ckpt`` (a Lightning checkpoint of ``PoseModule``, whose network is its attribute ``net``).
The exported graph takes ``images`` float32 ``(B, 3, H, W)`` RGB in [0, 1] (H, W multiples of 32) and
returns ``raw`` float32 ``(B, A·(19+C), H/32, W/32)``, the same raw head as ``YoloPose.forward``; the
model's ``num_classes``, ``num_anchors``, ``width`` are stored as ONNX metadata. :class:`OnnxPredictor`
has the call signature of :class:`singleshot6d.model.fast.FastPredictor`, so decoding and PnP are shared.
"""
from __future__ import annotations

import argparse
import logging
import pickle
import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from .model import YoloPose, load_darknet_weights
from .model.fast import fold_batchnorm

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
    import onnx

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
        import onnxruntime as ort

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
        self.session = ort.InferenceSession(str(path), options, providers=providers)
        meta = self.session.get_modelmeta().custom_metadata_map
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


def _find_key(tree, key):
    """First value of ``key`` in a nested dict/list (e.g. Lightning ``hyper_parameters``), else None."""
    if isinstance(tree, Mapping):
        if key in tree:
            return tree[key]
        children = tree.values()
    elif isinstance(tree, (list, tuple)):
        children = tree
    else:
        return None
    for child in children:
        found = _find_key(child, key)
        if found is not None:
            return found
    return None


#: YoloPose arguments beyond A, C and width that a checkpoint's model config may set (not in the weights)
ARCHITECTURE_KEYS = ("leaky_slope", "bn_eps", "bn_momentum")


def model_from_state_dict(state_dict: Mapping[str, torch.Tensor], num_classes: int | None = None,
                          num_anchors: int | None = None, width: float | None = None,
                          prefix: str = "net.", **architecture) -> YoloPose:
    """Build a YoloPose and load ``state_dict`` (keys optionally prefixed with ``prefix``, as in a
    PoseModule checkpoint). Width defaults to what the first conv implies; A and C must be given unless
    the head has 20 channels (single object: A = C = 1); ``architecture``: other YoloPose arguments
    (:data:`ARCHITECTURE_KEYS`, e.g. ``leaky_slope``)."""
    if any(k.startswith(prefix) for k in state_dict):
        state_dict = {k[len(prefix):]: v for k, v in state_dict.items() if k.startswith(prefix)}
    try:
        first, head = state_dict["stage1.0.conv.weight"], state_dict["head.weight"]
    except KeyError as err:
        raise ValueError(f"not a YoloPose state_dict: no {err} (keys start {sorted(state_dict)[:3]})") from None
    if width is None:
        width = first.shape[0] / 32
    if num_classes is None and num_anchors is None and head.shape[0] == 20:
        num_classes, num_anchors = 1, 1
    if num_classes is None or num_anchors is None:
        raise ValueError(f"the head has {head.shape[0]} channels = A·(19 + C); give num_classes and num_anchors")
    model = YoloPose(num_classes=num_classes, num_anchors=num_anchors, width=width, **architecture)
    model.load_state_dict(state_dict, strict=True)
    return model


def load_checkpoint(path: str | Path, num_classes: int | None = None, num_anchors: int | None = None,
                    width: float | None = None) -> YoloPose:
    """The YoloPose of a Lightning checkpoint (``state_dict`` keys ``net.*``) or of a plain state_dict
    file; A, C and width are taken from the checkpoint (its ``singleshot6d`` metadata, else its
    hyper-parameters) when not given, and so are :data:`ARCHITECTURE_KEYS` (the leaky slope, the
    BatchNorm epsilon …: not stored in the weights, they change the outputs)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:  # Lightning checkpoints may pickle config objects in hyper-parameters
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    state = ckpt.get("state_dict", ckpt) if isinstance(ckpt, Mapping) else None
    if not isinstance(state, Mapping):
        raise ValueError(f"{path}: no state_dict in the checkpoint")
    # PoseModule writes its architecture under "singleshot6d"; Lightning keeps "hyper_parameters"
    meta = [ckpt.get("singleshot6d", {}), ckpt.get("hyper_parameters", {})]
    num_classes = num_classes if num_classes is not None else _find_key(meta, "num_classes")
    num_anchors = num_anchors if num_anchors is not None else _find_key(meta, "num_anchors")
    width = width if width is not None else _find_key(meta, "width")
    architecture = {k: v for k in ARCHITECTURE_KEYS if (v := _find_key(meta, k)) is not None}
    try:
        return model_from_state_dict(state, num_classes, num_anchors, width, **architecture)
    except (ValueError, RuntimeError) as err:
        raise ValueError(f"{path}: {err}") from err


def main(argv: list[str] | None = None) -> float:
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.export", description=__doc__.split("\n\n")[0])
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
        model = load_checkpoint(args.ckpt, args.num_classes, args.num_anchors, args.width)
    size = args.size
    diff = export_onnx(model.eval(), args.out, opset=args.opset, sample_size=size,
                       check_sizes=((1, size, size), (2, size - 32 * (size > 32), size)), dynamo=args.dynamo,
                       overwrite=args.overwrite)
    print(f"wrote {args.out}: max |onnxruntime - torch| = {diff:.3g}")
    return diff


if __name__ == "__main__":
    main()
