"""Data pipeline throughput per core: ``python -m singleshot6d.benchmarks.data [--images N]``.

Prints images/s with one OpenCV and one torch thread for
* the synthetic generator at 640×480 (render + background + JPEG/PNG/labels of both layouts),
  single-object frames and 3-object Occlusion-style frames;
* the training pipeline (load JPEG + mask → background replacement → HSV jitter → random
  scale/translation → squash to 416 → float tensor), ours (OpenCV/numpy) next to a PIL pipeline
  doing the same steps the way the released singleshotpose code did (PIL crop/resize, PIL HSV
  conversion and per-channel point operations), written here for comparison only;
* training's data check (``data.validate``, :mod:`singleshot6d.data.check.training`) in CPU-seconds
  per 1,000 frames (the budget is 2 s).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from singleshot6d.benchmarks import results
from singleshot6d.data.augment import Augmentation
from singleshot6d.data.backgrounds import BackgroundSource, package_photos
from singleshot6d.data.check.training import SplitRecords, check_records
from singleshot6d.data.batch import RecordDataset
from singleshot6d.data.linemod import linemod_object, read_linemod
from singleshot6d.data.synthesize import synthesize


class PilPipeline:
    """The same training augmentation with PIL, in the released code's manner (for comparison only)."""

    def __init__(self, backgrounds: list, out_size: int, jitter=0.2, hue=0.1, saturation=1.5, exposure=1.5):
        from PIL import Image

        self.Image = Image
        self.backgrounds = [Image.fromarray(b) for b in backgrounds]
        self.out_size, self.jitter = out_size, jitter
        self.hue, self.saturation, self.exposure = hue, saturation, exposure

    def _scale(self, rng, s):
        f = rng.uniform(1, s)
        return f if rng.random() < 0.5 else 1 / f

    def __call__(self, image_path: str, mask_path: str, label: np.ndarray, rng) -> tuple[torch.Tensor, np.ndarray]:
        Image = self.Image
        img = Image.open(image_path).convert("RGB")
        mask = Image.open(mask_path).convert("L")
        w, h = img.size
        # background replacement through the mask with a random photo resized to the image
        bg = self.backgrounds[int(rng.integers(len(self.backgrounds)))].resize((w, h))
        img = Image.composite(img, bg, mask)
        # random crop (scale + translation) then resize to the network input
        dw, dh = int(w * self.jitter), int(h * self.jitter)
        left, right = int(rng.integers(-dw, dw + 1)), int(rng.integers(-dw, dw + 1))
        top, bottom = int(rng.integers(-dh, dh + 1)), int(rng.integers(-dh, dh + 1))
        cw, ch = w - left - right, h - top - bottom
        img = img.crop((left, top, left + cw, top + ch)).resize((self.out_size, self.out_size))
        # HSV jitter with PIL's HSV mode and per-channel point operations
        dhue = rng.uniform(-self.hue, self.hue)
        s, v = self._scale(rng, self.saturation), self._scale(rng, self.exposure)
        hh, ss, vv = img.convert("HSV").split()
        ss = ss.point(lambda x: min(255, int(x * s)))
        vv = vv.point(lambda x: min(255, int(x * v)))
        hh = hh.point(lambda x: int(x + dhue * 255) % 256)
        img = Image.merge("HSV", (hh, ss, vv)).convert("RGB")
        # labels: the same crop moves every point
        pts = label[1:19].reshape(9, 2) * (w, h)
        pts = (pts - (left, top)) / (cw, ch)
        tensor = torch.from_numpy(np.asarray(img, dtype=np.float32) / 255.0).permute(2, 0, 1)
        return tensor, pts


def _rate(fn, n: int) -> float:
    """Images per CPU-second of this process (one thread: per core, even on a shared machine)."""
    start = time.process_time()
    for i in range(n):
        fn(i)
    return n / (time.process_time() - start)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.benchmarks.data", description=__doc__.split("\n")[0])
    parser.add_argument("--images", type=int, default=80, help="images per measurement")
    parser.add_argument("--size", type=int, default=416, help="network input side")
    results.add_option(parser)
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    n = args.images
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "synthetic"
        BackgroundSource(seed=0)  # decode the package photos before timing
        single = _rate(lambda i: synthesize(out, objects=["duck"], num_train=n, num_test=0, seed=0, progress=False), 1) * n
        multi = _rate(lambda i: synthesize(Path(tmp) / "multi", objects=["duck", "drill", "camera"], num_train=0,
                                           num_test=0, seed=0, multi_object=3, num_occlusion=n // 2, progress=False), 1) * (n // 2)

        model = linemod_object(out / "linemod", "duck")
        records = read_linemod(out / "linemod", "duck", "train", model)
        ours = RecordDataset(records, args.size, 50, Augmentation(BackgroundSource(seed=0)))
        rng = np.random.default_rng(0)
        ours_rate = _rate(lambda i: ours[(i % len(records), args.size, i)], n)

        fresh = read_linemod(out / "linemod", "duck", "train", model)  # no pose solved yet
        check = SplitRecords("train", "train", fresh, [])
        check_rate = _rate(lambda i: check_records([check], {model.cls: model}, {}, "metres", str(out), "linemod"), 1)
        check_s = 1000.0 / (check_rate * len(fresh))

        pil = PilPipeline(list(BackgroundSource(seed=0).photos), args.size)
        labels = [np.loadtxt(Path(r.image_path).parent.parent / "labels" / (Path(r.image_path).stem + ".txt")) for r in records]
        pil_rate = _rate(lambda i: pil(records[i % len(records)].image_path, records[i % len(records)].objects[0].mask_path,
                                       labels[i % len(records)], rng), n)
    out = results.Printer()
    out(f"data pipeline throughput per core (images per CPU-second, cv2 and torch threads = 1), {n} images each; "
        f"{len(package_photos())} package photos as backgrounds")
    out("| stage | images/s |\n|---|---:|")
    out(f"| generator 640x480, single-object frames (both layouts) | {single:.1f} |")
    out(f"| generator 640x480, 3-object occlusion frames | {multi:.1f} |")
    out(f"| training pipeline -> {args.size}, OpenCV/numpy (this package) | {ours_rate:.1f} |")
    out(f"| training pipeline -> {args.size}, PIL (released-code style) | {pil_rate:.1f} |")
    out(f"| speed-up over PIL | {ours_rate / pil_rate:.2f}x |")
    out(f"| training data check, s per 1,000 frames ({len(fresh)} timed) | {check_s:.2f} |")
    results.write(args.results, "data", "Data generator and training pipeline, one core", out.lines, argv)


if __name__ == "__main__":
    main()
