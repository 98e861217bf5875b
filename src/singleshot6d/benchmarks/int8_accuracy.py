"""The int8 accuracy guard: a checkpoint's test split through onnxruntime float32 and int8, same decode
and PnP, the 2D projection accuracy of both (docs/model.md, "int8").

``python -m singleshot6d.benchmarks.int8_accuracy --ckpt logs/train/runs/<run>/checkpoints/last.ckpt``
prints ``proj5`` (and proj10 / proj20 / the median error) for float32 and for each int8 variant
(``--variants``: ``head_fp32`` keeps the final head convolution in float32, ``all_int8`` quantizes it
too), calibrated on ``--calibration-images`` training images of the checkpoint's own dataset. The
guard: int8's proj5 within 1 point of float32's.
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from singleshot6d.quantize import DEFAULT_CALIBRATION

VARIANTS = {"head_fp32": True, "all_int8": False}  # name → exclude_head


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


def run(ckpt: str, calibration_images: int = 64, variants=tuple(VARIANTS), max_images: int | None = None,
        input_size: int | None = None, method: str = DEFAULT_CALIBRATION) -> dict:
    """float32 and int8 ``variants`` of ``ckpt`` on its test split: proj2/5/10/15/20 (%) and the median
    2D projection error (px) of each, and each variant's proj5 drop in points."""
    from singleshot6d.checkpoint import load_checkpoint_model, stored_data_hparams
    from singleshot6d.data.datamodule import PoseDataModule
    from singleshot6d.export import OnnxPredictor
    from singleshot6d.predict.backends import DEFAULT_INPUT_SIZE
    from singleshot6d.predict.int8 import build_int8, fp32_onnx
    from singleshot6d.predict.predictor import Predictor

    net, spec = load_checkpoint_model(ckpt)
    size = int(input_size or spec.input_size or DEFAULT_INPUT_SIZE)
    hp = stored_data_hparams(ckpt)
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
            folder = Path(tmp) / name
            runners[name] = OnnxPredictor(build_int8(net, spec, ckpt, folder, size, dict(
                calibration_images=calibration_images, exclude_head=VARIANTS[name], method=method)))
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
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--method", default=DEFAULT_CALIBRATION, help="activation calibration: minmax | entropy | percentile")
    parser.add_argument("--max-images", type=int, help="only the first N test images")
    parser.add_argument("--input-size", type=int, help="network input (default: the checkpoint's)")
    parser.add_argument("--json", help="write the result here")
    args = parser.parse_args(argv)
    result = run(args.ckpt, args.calibration_images, args.variants, max_images=args.max_images,
                 input_size=args.input_size, method=args.method)
    print(json.dumps(result, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
