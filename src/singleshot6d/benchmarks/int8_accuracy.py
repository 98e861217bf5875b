"""The int8 accuracy guard: a checkpoint's test split through onnxruntime float32 and the int8 models,
same decode and PnP, the 2D projection accuracy of each (docs/model.md, "int8").

``python -m singleshot6d.benchmarks.int8_accuracy --ckpt logs/train/runs/<run>/checkpoints/last.ckpt``
prints ``proj5`` (and proj10 / proj20 / the median error) for float32 and for each int8 variant
(``--variants``: onnxruntime's ``head_fp32``, which keeps the final head convolution in float32, and
``all_int8``, which quantizes it too; PyTorch's ``torch_int8``, by default where torchao is installed),
calibrated on ``--calibration-images`` training images of the checkpoint's own dataset. The guard:
int8's proj5 within 1 point of float32's.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from singleshot6d.benchmarks import results
from singleshot6d.predict.quantize import DEFAULT_CALIBRATION

#: name → (backend, its int8 settings; ``--method`` is added for onnxruntime's)
VARIANTS = {"head_fp32": ("onnx_int8", {"exclude_head": True}), "all_int8": ("onnx_int8", {"exclude_head": False}),
            "torch_int8": ("torch_int8", {})}


def default_variants() -> tuple[str, ...]:
    """Every variant, less ``torch_int8`` where torchao (needed to make it) is not installed."""
    return tuple(v for v in VARIANTS if v != "torch_int8" or importlib.util.find_spec("torchao"))


def _evaluate(predictor, data, records) -> dict:
    from singleshot6d.metrics import PoseEvaluator

    evaluator = PoseEvaluator(data.objects, compute_iou=False)
    for rec in tqdm(records, desc="test", unit="img", leave=False):
        sample = rec.load(masks=False)
        predictor.K = sample.K
        found = {d.cls: d for d in predictor([sample.image])[0]}
        for obj in sample.objects:
            d = found.get(obj.cls)
            evaluator.add(obj.cls, sample.K, obj.R, obj.t, None if d is None else d.R, None if d is None else d.t,
                          image_key=rec.image_path)
    summary = evaluator.summary()
    per_object = [o for o in summary["objects"].values() if o["n"] > 0]
    curve = np.mean([o["proj_curve"]["accuracy"] for o in per_object], axis=0)
    thresholds = per_object[0]["proj_curve"]["thresholds_px"]
    at = {f"proj{t:g}": float(curve[thresholds.index(float(t))]) for t in (2, 5, 10, 15, 20)}
    at["proj_err_median_px"] = float(np.mean([o.get("proj_err_median_px", np.nan) for o in per_object]))
    return at


def run(ckpt: str, calibration_images: int = 64, variants=None, max_images: int | None = None,
        input_size: int | None = None, method: str = DEFAULT_CALIBRATION) -> dict:
    """float32 and int8 ``variants`` of ``ckpt`` on its test split: proj2/5/10/15/20 (%) and the median
    2D projection error (px) of each, and each variant's proj5 drop in points."""
    from singleshot6d.model.checkpoint import Checkpoint
    from singleshot6d.data.datamodule import PoseDataModule
    from singleshot6d.predict.export import OnnxPredictor
    from singleshot6d.model.yolo import resolve_input_size
    from singleshot6d.predict.auto import int8_runner
    from singleshot6d.predict.int8 import build_int8, fp32_onnx
    from singleshot6d.predict.predictor import Predictor

    variants = default_variants() if variants is None else tuple(variants)

    checkpoint = Checkpoint(ckpt)
    spec, net, hp = checkpoint.spec(), checkpoint.network(), checkpoint.data
    size = resolve_input_size(input_size, spec.test_size, spec.input_size)
    data = PoseDataModule(**hp)
    data.setup()
    records = data.records["test"]
    if max_images:
        records = records[: int(max_images)]
    out = dict(ckpt=ckpt, input_size=size, test_images=len(records), calibration_images=calibration_images,
               method=method)
    with tempfile.TemporaryDirectory(prefix="ss6d-int8-acc-") as tmp:
        runners = {"fp32": OnnxPredictor(fp32_onnx(net, spec, ckpt, tmp, size))}
        for name in variants:
            backend, settings = VARIANTS[name]
            settings = {**settings, "calibration_images": calibration_images,
                        **({"method": method} if backend == "onnx_int8" else {})}
            path = build_int8(net, spec, ckpt, Path(tmp) / name, size, settings, backend)
            runners[name] = int8_runner(backend, path)
        for name, runner in runners.items():
            out[name] = _evaluate(Predictor(runner, spec, np.eye(3), size), data, records)
    for name in variants:
        out[name]["proj5_drop_points"] = out["fp32"]["proj5"] - out[name]["proj5"]
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.benchmarks.int8_accuracy",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--ckpt", required=True, help="a PoseModule checkpoint written by train.py")
    parser.add_argument("--calibration-images", type=int, default=64)
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS),
                        help="default: all (torch_int8 only where torchao is installed)")
    parser.add_argument("--method", default=DEFAULT_CALIBRATION,
                        help="onnxruntime's activation calibration: minmax | entropy | percentile")
    parser.add_argument("--max-images", type=int, help="only the first N test images")
    parser.add_argument("--input-size", type=int, help="network input (default: the checkpoint's)")
    parser.add_argument("--json", help="write the result here")
    results.add_option(parser)
    args = parser.parse_args(argv)
    result = run(args.ckpt, args.calibration_images, args.variants, max_images=args.max_images,
                 input_size=args.input_size, method=args.method)
    print(json.dumps(result, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    if args.results:
        results.write(args.results, "int8_accuracy", "int8 accuracy against onnxruntime float32", format_table(result), argv)
    return result


def format_table(result: dict) -> list[str]:
    """The Markdown lines of :func:`run`'s result: one row per model, proj5 / proj10 (%), median 2D
    error (px) and the proj5 drop against float32 (points)."""
    lines = [f"{result['ckpt']}: {result['test_images']} test images at {result['input_size']} px, "
             f"calibrated on {result['calibration_images']} training images",
             "| model | proj5 | proj10 | median 2D error | proj5 drop |", "|---|---:|---:|---:|---:|"]
    for name, value in result.items():
        if isinstance(value, dict) and "proj5" in value:
            drop = f"{value['proj5_drop_points']:.1f}" if "proj5_drop_points" in value else ""
            lines.append(f"| {name} | {value['proj5']:.1f} % | {value['proj10']:.1f} % | "
                         f"{value['proj_err_median_px']:.2f} px | {drop} |")
    return lines


if __name__ == "__main__":
    main()
