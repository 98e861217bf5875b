"""Inference speed: network, decoding, PnP and end-to-end frame rate per backend and input size.

``python -m singleshot6d.benchmarks.inference [--json out.json]`` prints two tables:

1. single-object model (A = 1, C = 1), batch 1, per input size and backend (the released code's way,
   eager float32 PyTorch, the fast path of :mod:`singleshot6d.model.fast`, onnxruntime float32 and int8;
   with ``--backends … torch_int8`` PyTorch's int8, :func:`singleshot6d.predict.quantize.package_pt2e`):
   preprocessing (resize a 640×480 uint8 image, to float), network, decoding
   (:func:`singleshot6d.pose.decode.decode`, 3×3 averaging on), PnP per object (:func:`singleshot6d.pose.decode.estimate_poses`), end-to-end ms and fps;
2. a 13-class 5-anchor model at one size: end-to-end time against the number of objects 1…13 (PNG
   plot beside the JSON).

Each backend runs in its own process, so its peak resident memory (RSS) is its own. Times are medians
(and minima) of the wall clock over ``--repeats`` calls after warm-up, plus the network's process CPU
time, which depends little on other processes' load (``--threads 1`` makes it one core's time). Weights are random (timing does not depend on their values)
unless ``--weights`` gives a darknet file. PnP is timed on points projected from a plausible pose with
1 px noise (a trained network's points; a random network's points are meaningless). CI form:
``--sizes 160 --width 0.125 --repeats 2``.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import importlib.util
import json
import multiprocessing
import os
import platform
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from singleshot6d.benchmarks import results
from singleshot6d.benchmarks.released import released_decode, released_network, released_poses
from singleshot6d.benchmarks.timing import peak_rss_mib, time_ms
from singleshot6d.predict.quantize import TORCHAO_HINT

BACKENDS = ("released", "eager", "fast", "onnx", "onnx_int8", "torch_int8")
#: What runs without ``--backends``: all, less PyTorch's int8 (needs torchao, and compiles for about
#: half a minute per input size and model; ``--backends … torch_int8`` adds it).
DEFAULT_BACKENDS = BACKENDS[:-1]
BACKEND_LABELS = {"released": "released code's way (baseline)", "eager": "eager fp32", "fast": "fast path",
                  "onnx": "onnxruntime fp32", "onnx_int8": "onnxruntime int8",
                  "torch_int8": "PyTorch int8 (PT2E, AOTInductor)"}
#: Random benchmark-like images the int8 models of the benchmark are calibrated on (weights are random too).
CALIBRATION_IMAGES = 4
#: The paper's Table 4 sizes, except its 688, which is no multiple of 32 (the fifth max-pool would
#: halve 43 rows): 672, the released code's test resolution, stands in for it.
SIZES = (416, 480, 544, 608, 672)
IMAGE_SIZE = (640, 480)  # (width, height) of the benchmark image, LINEMOD's
MULTI = dict(num_classes=13, num_anchors=5)


def _box_control_points() -> np.ndarray:
    """Control points (9,3) m of a 10 × 8 × 6 cm box (the size of a LINEMOD object)."""
    from singleshot6d.geometry import control_points

    half = np.array([0.05, 0.04, 0.03])
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    return control_points(corners)


def _posed(detections, object_points, K, rng):
    """Detections whose points are the projections of their class's control points under a random
    pose 0.5–0.8 m in front of the camera, plus N(0, 1 px) noise: what PnP sees from a trained model."""
    from singleshot6d.geometry import project, random_rotation

    out = []
    for d in detections:
        t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.5, 0.8)])
        pts = project(object_points[d.cls], K, random_rotation(rng), t) + rng.normal(0, 1, (9, 2))
        out.append(replace(d, points=pts))
    return out


def _predictor(backend: str, files: dict, variant: str, width: float, threads: int | None):
    """The raw-head callable of ``backend`` for the ``variant`` ("single"/"multi") model in ``files``."""
    if backend in ("onnx", "onnx_int8"):
        from singleshot6d.predict.export import OnnxPredictor

        return OnnxPredictor(files[f"{variant}_{'int8' if backend == 'onnx_int8' else 'onnx'}"], threads=threads)
    from singleshot6d.model import YoloPose, load_darknet_weights
    from singleshot6d.model.fast import FastPredictor

    model = YoloPose(width=width, **(MULTI if variant == "multi" else {}))
    load_darknet_weights(model, files[f"{variant}_weights"])
    model.eval()
    if backend == "fast":
        return FastPredictor(model, "cpu")
    if backend == "released":
        return released_network(model)
    if backend == "torch_int8":
        return _torch_int8(model)

    def eager(x):
        with torch.inference_mode():
            return model(x)
    return eager


def _torch_int8(model: torch.nn.Module):
    """``images → raw head`` through :func:`singleshot6d.predict.quantize.package_pt2e` packages, made on the first
    call at each input size (the benchmark's warm-up calls absorb it) from :func:`calibration_images`."""
    from singleshot6d.predict.quantize import TorchInt8Predictor, package_pt2e, quantize_pt2e

    runners: dict[int, TorchInt8Predictor] = {}
    folder = tempfile.TemporaryDirectory(prefix="ss6d-bench-pt2e-")  # removed with the runner

    def run(images: torch.Tensor) -> torch.Tensor:
        size = int(images.shape[-1])
        if size not in runners:
            path = package_pt2e(quantize_pt2e(model, calibration_images(size)), size,
                                f"{folder.name}/{size}.pt2", {"input_size": size})
            runners[size] = TorchInt8Predictor(path)
        return runners[size](images)
    return run


def bench_backend(backend: str, files: dict, sizes: list[int], object_size: int, max_objects: int,
                  width: float, repeats: int, warmup: int, threads: int | None) -> dict:
    """All measurements of one backend (run in a child process): rows per size, rows per object count,
    peak RSS in MiB."""
    from singleshot6d.pose.decode import decode, estimate_poses
    from singleshot6d.geometry import LINEMOD_K

    if threads:
        torch.set_num_threads(threads)
        cv2.setNumThreads(threads)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (IMAGE_SIZE[1], IMAGE_SIZE[0], 3), dtype=np.uint8)
    points = {c: _box_control_points() for c in range(MULTI["num_classes"])}

    def prep_and_network(predict, size):
        def prep():
            resized = cv2.resize(image, (size, size), interpolation=cv2.INTER_LINEAR)
            return torch.from_numpy(resized).permute(2, 0, 1).unsqueeze(0).float().div_(255.0)

        prep_ms, x = time_ms(prep, repeats, warmup)
        net_ms, raw = time_ms(lambda: predict(x), repeats, warmup)
        return prep_ms, net_ms, raw

    released = backend == "released"
    decoder, poser = (released_decode, released_poses) if released else (decode, estimate_poses)

    def decode_and_pnp(raw, num_classes, num_anchors, counts):
        dec_ms, dets = time_ms(lambda: decoder(raw, num_classes, num_anchors, IMAGE_SIZE), repeats, warmup)
        pnp = []
        for n in counts:
            posed = [_posed(dets[0][:n], points, LINEMOD_K, rng)]
            if len(posed[0]) < n:
                raise RuntimeError(f"decode found {len(posed[0])} objects, {n} needed")
            pnp.append(time_ms(lambda: poser(posed, points, LINEMOD_K), repeats, warmup)[0])
        return dec_ms, pnp

    def row(size, n, *parts):
        """Medians (and, with suffix _min, minima) of the parts and of their sum."""
        (prep, net, dec, pnp), (prep_min, net_min, dec_min, pnp_min), (_, net_cpu, _, _) = zip(*parts)
        total, best = prep + net + dec + pnp, prep_min + net_min + dec_min + pnp_min
        return dict(backend=backend, size=size, objects=n, prep_ms=prep, network_ms=net,
                    network_min_ms=net_min, network_cpu_ms=net_cpu, decode_ms=dec, pnp_ms=pnp,
                    pnp_ms_per_object=pnp / n, end_to_end_ms=total, end_to_end_min_ms=best,
                    fps=1e3 / total, fps_best=1e3 / best)

    single = _predictor(backend, files, "single", width, threads)
    dtype = "int8" if backend.endswith("int8") else str(getattr(single, "dtype", "float32")).replace("torch.", "")
    rows = []
    for size in sizes:
        prep_ms, net_ms, raw = prep_and_network(single, size)
        dec_ms, (pnp_ms,) = decode_and_pnp(raw, 1, 1, [1])
        rows.append(row(size, 1, prep_ms, net_ms, dec_ms, pnp_ms))
    del single
    multi = _predictor(backend, files, "multi", width, threads)
    prep_ms, net_ms, raw = prep_and_network(multi, object_size)
    counts = list(range(1, max_objects + 1))
    dec_ms, pnp = decode_and_pnp(raw, MULTI["num_classes"], MULTI["num_anchors"], counts)
    object_rows = [row(object_size, n, prep_ms, net_ms, dec_ms, p) for n, p in zip(counts, pnp)]
    return dict(backend=backend, dtype=dtype, sizes=rows, objects=object_rows,
                peak_rss_mib=peak_rss_mib())


def calibration_images(size: int, seed: int = 0) -> list[np.ndarray]:
    """:data:`CALIBRATION_IMAGES` random float32 images (1,3,size,size) in [0, 1], the same for every
    int8 backend."""
    rng = np.random.default_rng(seed)
    return [rng.random((1, 3, size, size), dtype=np.float32) for _ in range(CALIBRATION_IMAGES)]


def prepare_models(folder: Path, width: float, weights: str | None, export_size: int, seed: int = 0,
                   int8: bool = True) -> dict:
    """Write the single and multi models as darknet weights and ONNX (and with ``int8`` their int8 QDQ
    models, :func:`singleshot6d.predict.quantize.quantize_onnx` calibrated on :data:`CALIBRATION_IMAGES` random
    images) into ``folder``; paths by key."""
    from singleshot6d.predict.export import export_onnx
    from singleshot6d.model import YoloPose, load_darknet_weights, save_darknet_weights
    from singleshot6d.predict.quantize import quantize_onnx

    calibration = calibration_images(export_size, seed)
    torch.manual_seed(seed)
    files = {}
    for variant, kwargs in (("single", {}), ("multi", MULTI)):
        model = YoloPose(width=width, **kwargs).eval()
        if weights and variant == "single":
            load_darknet_weights(model, weights)
        files[f"{variant}_weights"] = str(folder / f"{variant}.weights")
        files[f"{variant}_onnx"] = str(folder / f"{variant}.onnx")
        save_darknet_weights(model, files[f"{variant}_weights"])
        export_onnx(model, files[f"{variant}_onnx"], sample_size=export_size,
                    check_sizes=((1, export_size, export_size),))
        if int8:
            files[f"{variant}_int8"] = str(quantize_onnx(files[f"{variant}_onnx"], folder / f"{variant}_int8.onnx",
                                                         calibration))
    return files


def network_gflop(width: float, size: int, **kwargs) -> float:
    """GFLOP of one forward pass at ``size`` × ``size`` (2 × multiply-adds of every convolution; the
    leaky ReLUs, pools and the reorg are left out). Counted by hooks at 64 px and scaled by the pixel
    count, which is exact for this all-convolutional network."""
    from singleshot6d.model import YoloPose

    model, total = YoloPose(width=width, **kwargs).eval(), []

    def hook(conv, _inputs, output):
        per_pixel = 2 * conv.in_channels // conv.groups * conv.kernel_size[0] * conv.kernel_size[1]
        total.append(per_pixel * output.numel())
    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, torch.nn.Conv2d)]
    with torch.inference_mode():
        model(torch.zeros(1, 3, 64, 64))
    for h in handles:
        h.remove()
    return sum(total) * (size / 64) ** 2 / 1e9


def _best_of_rounds(rounds: list[dict]) -> dict:
    """One backend's result from several rounds: every timing the minimum over the rounds."""
    best = dict(rounds[0])
    for key in ("sizes", "objects"):
        best[key] = [{k: (min(r[i][k] for r in (rd[key] for rd in rounds)) if isinstance(v, float) else v)
                      for k, v in row.items()} for i, row in enumerate(rounds[0][key])]
    for rows in (best["sizes"], best["objects"]):  # fps from the best times
        for row in rows:
            row["fps"], row["fps_best"] = 1e3 / row["end_to_end_ms"], 1e3 / row["end_to_end_min_ms"]
    best["peak_rss_mib"] = max(r["peak_rss_mib"] for r in rounds)
    best["rounds"] = len(rounds)
    return best


def run(sizes=SIZES, width: float = 1.0, repeats: int = 10, warmup: int = 3, backends=DEFAULT_BACKENDS,
        max_objects: int = 13, object_size: int | None = None, weights: str | None = None,
        threads: int | None = None, isolate: bool = True, rounds: int = 1) -> dict:
    """Run the benchmark; returns the JSON-able result dict (see the module docstring). ``rounds``:
    the backends run one after the other that many times (interleaved), and each timing is the
    minimum over the rounds (a shared machine's load changes from minute to minute)."""
    from singleshot6d.core.hardware import cpu_info, peak_gflops
    from singleshot6d.predict.auto import choose_backend

    sizes = [int(s) for s in sizes]
    for s in sizes:
        if s <= 0 or s % 32:
            raise ValueError(f"input sizes must be positive multiples of 32, got {s} "
                             f"(nearest: {max(32, s // 32 * 32)} or {(s // 32 + 1) * 32})")
    if not 1 <= max_objects <= MULTI["num_classes"]:
        raise ValueError(f"max_objects must be in 1..{MULTI['num_classes']}, got {max_objects}")
    unknown = set(backends) - set(BACKENDS)
    if unknown:
        raise ValueError(f"unknown backends {sorted(unknown)}; choose from {BACKENDS}")
    if "torch_int8" in backends and importlib.util.find_spec("torchao") is None:
        raise ImportError(TORCHAO_HINT)
    object_size = object_size or (416 if 416 in sizes else sizes[0])
    per_backend: dict[str, list[dict]] = {b: [] for b in backends}
    load = [os.getloadavg()]
    with tempfile.TemporaryDirectory(prefix="ss6d-bench-") as tmp:
        files = prepare_models(Path(tmp), width, weights, object_size, int8="onnx_int8" in backends)
        args = (files, sizes, object_size, max_objects, width, repeats, warmup, threads)
        for _ in tqdm(range(max(int(rounds), 1)), desc="rounds", unit="round"):
            for backend in backends:
                if isolate:
                    ctx = multiprocessing.get_context("spawn")
                    with concurrent.futures.ProcessPoolExecutor(1, mp_context=ctx) as pool:
                        per_backend[backend].append(pool.submit(bench_backend, backend, *args).result())
                else:
                    per_backend[backend].append(bench_backend(backend, *args))
                load.append(os.getloadavg())
    import onnxruntime

    info = cpu_info()
    peak, how = peak_gflops(info)
    auto, why = choose_backend("cpu", tuple(b for b in backends if b.endswith("int8")))
    return dict(
        config=dict(sizes=sizes, width=width, repeats=repeats, warmup=warmup, batch=1, rounds=rounds,
                    object_size=object_size, max_objects=max_objects, weights=weights,
                    image_size=IMAGE_SIZE, isolated_processes=isolate),
        machine=dict(platform=platform.platform(), processor=platform.processor(), cpus=os.cpu_count(),
                     cpu=info.describe(), cpu_kind=info.kind, peak_gflops=peak, peak_how=how,
                     torch_threads=threads or torch.get_num_threads(), torch=torch.__version__,
                     onnxruntime=onnxruntime.__version__, load_average=os.getloadavg(),
                     load_average_during=[min(x[0] for x in load), max(x[0] for x in load)]),
        gflop={s: network_gflop(width, s) for s in sizes},
        auto=dict(backend=auto, why=why),
        backends=[_best_of_rounds(per_backend[b]) for b in backends],
    )


def format_ratios(result: dict) -> str:
    """Speed-ups against the released code's way, GFLOP/s and % of the float32 peak, ``auto``'s choice
    and the cost of 13 objects against 1, as Markdown."""
    machine, backends = result["machine"], result["backends"]
    lines = [f"Processor: {machine['cpu']}; float32 peak: {machine['peak_how']}",
             f"backend=auto here: {result['auto']['backend']} ({result['auto']['why']})", ""]
    base = next((b for b in backends if b["backend"] == "released"), None)
    lines += ["| size | backend | end-to-end ms (min) | speed-up vs released (from min) | network GFLOP/s (min) | "
              "% of fp32 peak |", "|---:|---|---:|---:|---:|---:|"]
    for size in result["config"]["sizes"]:
        gflop = result["gflop"][size]
        ref = next(r for r in base["sizes"] if r["size"] == size) if base else None
        for b in backends:
            r = next(r for r in b["sizes"] if r["size"] == size)
            speed = (f"{ref['end_to_end_ms'] / r['end_to_end_ms']:.2f}× "
                     f"({ref['end_to_end_min_ms'] / r['end_to_end_min_ms']:.2f}×)") if ref else "–"
            rate = gflop / (r["network_min_ms"] / 1e3)
            share = f"{100 * rate / machine['peak_gflops']:.0f} %" if machine.get("peak_gflops") else "–"
            auto = " ← auto" if b["backend"] == result["auto"]["backend"] else ""
            lines.append(f"| {size} | {BACKEND_LABELS[b['backend']]}{auto} | {r['end_to_end_ms']:.1f} "
                         f"({r['end_to_end_min_ms']:.1f}) | {speed} | {rate:.0f} | {share} |")
    lines += ["", f"network: {', '.join(f'{g:.1f} GFLOP at {s}' for s, g in result['gflop'].items())} "
                  f"(2 × multiply-adds); % of the float32 peak can pass 100 for int8 / bf16", ""]
    rows = [(b, b["objects"][0], b["objects"][-1]) for b in backends if len(b["objects"]) > 1]
    if rows:
        lines += ["| backend | 1 object ms | " + f"{rows[0][2]['objects']} objects ms | added |", "|---|---:|---:|---:|"]
        lines += [f"| {BACKEND_LABELS[b['backend']]} | {one['end_to_end_min_ms']:.1f} | {last['end_to_end_min_ms']:.1f} | "
                  f"{100 * (last['end_to_end_min_ms'] / one['end_to_end_min_ms'] - 1):+.1f} % |"
                  for b, one, last in rows]
        lines.append("(minima: the network is the same call for every count, so only decode + PnP differ)")
    return "\n".join(lines)


def format_tables(result: dict) -> str:
    """The two tables as Markdown."""
    lines = ["Wall-clock medians over the repeats (minimum in brackets: the least disturbed run on a shared "
             "machine); network CPU ms = CPU time of all threads per call", "",
             "| size | backend | dtype | prep ms | network ms | network CPU ms | decode ms | PnP ms/object | "
             "end-to-end ms | fps |",
             "|---:|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    by_size = sorted(((r["size"], BACKENDS.index(b["backend"]), b, r) for b in result["backends"]
                      for r in b["sizes"]), key=lambda item: item[:2])
    for size, _, b, r in by_size:
        lines.append(f"| {size} | {BACKEND_LABELS[b['backend']]} | {b['dtype']} | {r['prep_ms']:.2f} | "
                     f"{r['network_ms']:.1f} ({r['network_min_ms']:.1f}) | {r['network_cpu_ms']:.1f} | "
                     f"{r['decode_ms']:.2f} | "
                     f"{r['pnp_ms_per_object']:.2f} | {r['end_to_end_ms']:.1f} ({r['end_to_end_min_ms']:.1f}) | "
                     f"{r['fps']:.1f} ({r['fps_best']:.1f}) |")
    lines += ["", f"13-class 5-anchor model at {result['config']['object_size']}: end-to-end ms "
                  f"(prep + network + decode + PnP; network and decode measured once) by number of "
                  f"objects, PnP ms in brackets", ""]
    backends = result["backends"]
    lines.append("| objects | " + " | ".join(BACKEND_LABELS[b["backend"]] for b in backends) + " |")
    lines.append("|---:|" + "---:|" * len(backends))
    for i, row in enumerate(backends[0]["objects"]):
        cells = " | ".join(f"{b['objects'][i]['end_to_end_ms']:.1f} ({b['objects'][i]['pnp_ms']:.2f})"
                           for b in backends)
        lines.append(f"| {row['objects']} | {cells} |")
    lines.append("| decode ms | " + " | ".join(f"{b['objects'][0]['decode_ms']:.2f}" for b in backends) + " |")
    lines += ["", "| backend | peak RSS MiB |", "|---|---:|"]
    lines += [f"| {BACKEND_LABELS[b['backend']]} | {b['peak_rss_mib']:.0f} |" for b in backends]
    return "\n".join(lines)


def plot_objects(result: dict, path: str | Path) -> None:
    """PNG: end-to-end and decode + PnP time against the number of objects, per backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for b in result["backends"]:
        n = [r["objects"] for r in b["objects"]]
        ax1.plot(n, [r["end_to_end_ms"] for r in b["objects"]], marker="o", label=BACKEND_LABELS[b["backend"]])
        ax2.plot(n, [r["decode_ms"] + r["pnp_ms"] for r in b["objects"]], marker="o",
                 label=BACKEND_LABELS[b["backend"]])
    size = result["config"]["object_size"]
    ax1.set(xlabel="objects in the image", ylabel="ms per frame",
            title=f"end to end, 13 classes × 5 anchors, {size}px")
    ax2.set(xlabel="objects in the image", ylabel="ms per frame", title="decode + PnP")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.benchmarks.inference",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help="square input sizes")
    parser.add_argument("--width", type=float, default=1.0, help="channel width multiplier (1 = paper)")
    parser.add_argument("--repeats", type=int, default=10, help="timed calls per measurement (median)")
    parser.add_argument("--warmup", type=int, default=3, help="untimed calls before timing")
    parser.add_argument("--backends", nargs="+", default=list(DEFAULT_BACKENDS), choices=BACKENDS,
                        help="torch_int8 (PyTorch's int8) needs torchao and is not in the default set")
    parser.add_argument("--max-objects", type=int, default=13, help="object counts 1..N for the multi model")
    parser.add_argument("--object-size", type=int, help="input size of the object sweep (default 416)")
    parser.add_argument("--weights", help="darknet weights for the single-object model (default: random)")
    parser.add_argument("--threads", type=int,
                        help="intra-op threads of torch, onnxruntime and OpenCV (default: theirs)")
    parser.add_argument("--in-process", action="store_true", help="no child process per backend (RSS shared)")
    parser.add_argument("--rounds", type=int, default=1,
                        help="run the backends in turn this many times; each timing is the best round's")
    parser.add_argument("--json", help="write the results here (and the plot beside it as .png)")
    parser.add_argument("--plot", help="PNG of runtime vs number of objects (default: beside --json)")
    results.add_option(parser)
    args = parser.parse_args(argv)
    result = run(args.sizes, args.width, args.repeats, args.warmup, args.backends, args.max_objects,
                 args.object_size, args.weights, args.threads, isolate=not args.in_process, rounds=args.rounds)
    out = results.Printer()
    out(format_tables(result))
    out()
    out(format_ratios(result))
    low, high = result["machine"]["load_average_during"]
    out(f"\nload average (1 min) {low:.2f}–{high:.2f} during the run on {result['machine']['cpus']} CPUs "
        "(a shared machine gives noisy numbers)")
    results.write(args.results, "inference", "Inference speed per backend, batch 1", out.lines, argv)
    plot = args.plot or (str(Path(args.json).with_suffix(".png")) if args.json else None)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1))
        print(f"wrote {args.json}")
    if plot:
        plot_objects(result, plot)
        result["plot"] = plot
        print(f"wrote {plot}")
    return result


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
