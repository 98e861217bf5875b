"""``backend=auto`` and the backends by name (docs/model.md, "Backends").

The rule, from the benchmark on both processor kinds seen (the timings: docs/results.md):

* CUDA → the fast path (float16).
* a CPU with native bf16 (AMX / AVX512-BF16) → the fast path in bfloat16;
* any other CPU (AVX2, AVX-512 without bf16) → an int8 model of this checkpoint where one exists
  (``export=torch_int8`` or ``export=onnx_int8`` made it; with both, the faster by measurement, below,
  and where nothing is measurable PyTorch's before onnxruntime's); else onnxruntime float32. The fast path there
  falls back to float32 PyTorch, slower than onnxruntime float32, so ``auto`` never picks it without
  native bf16.

The rule's preference between the two int8 backends is a measurement of one afternoon on one machine
(they swap places from hour to hour), so where both int8 models of the checkpoint exist, ``auto``
measures instead (:func:`measure_backends`): it times each for a few calls on this machine, takes the
fastest and caches the choice in ``<cache folder of the model>/auto_backend.json``, keyed by the
machine (:meth:`CpuInfo.describe`) and the input size. Everywhere else (one candidate, no cache
folder, a candidate that fails to load) the rule decides without timing.
"""
from __future__ import annotations

import importlib.util
import json
import logging
import statistics
import tempfile
import time
from pathlib import Path
from typing import Callable

import torch

from singleshot6d.core.errors import ConfigError
from singleshot6d.model.checkpoint import ModelSpec
from singleshot6d.predict.export import OnnxPredictor
from singleshot6d.core.hardware import cpu_info
from singleshot6d.predict.backends import make_backend
from singleshot6d.predict.models import export_model
from singleshot6d.predict.int8 import INT8_FORMATS, build_int8, cache_folder, cached_int8, fp32_onnx
from singleshot6d.predict.quantize import TorchInt8Predictor

log = logging.getLogger(__name__)

#: Every backend ``predict.py backend=…`` and :meth:`Predictor.from_checkpoint` accept.
BACKENDS = ("auto", "eager", "fast", "onnx", "onnx_int8", "torch_int8")
#: Timed calls per candidate (after one untimed warm-up call) and the seconds one candidate may take.
TIMED_CALLS = 5
TIME_BUDGET_S = 2.0
#: The file in a model's cache folder that keeps auto's measured choices.
CHOICES_FILE = "auto_backend.json"


def choose_backend(device: str = "cpu", int8: tuple[str, ...] = ()) -> tuple[str, str]:
    """``(backend name, why)`` for ``backend=auto`` on this machine (:func:`singleshot6d.core.hardware.cpu_info`,
    which ``SINGLESHOT6D_CPU=amx|avx512|avx2`` fakes); ``int8``: the int8 backends (``torch_int8``,
    ``onnx_int8``) with a model of this checkpoint at hand."""
    if torch.device(device).type == "cuda":
        return "fast", "CUDA device: the fast path in float16"
    info = cpu_info()
    if info.native_bf16:
        return "fast", f"{info.describe()}: the fast path in bfloat16 is the fastest (about 2.3x onnxruntime fp32)"
    why = f"{info.describe()}: the fast path would run float32 PyTorch, about 2x slower than onnxruntime"
    if "torch_int8" in int8:
        return "torch_int8", (f"{why}; a PyTorch int8 model of this checkpoint exists (as fast as onnxruntime "
                              "int8 or up to 1.3x faster, about 1.8x onnxruntime fp32)")
    if importlib.util.find_spec("onnxruntime") is None:
        return "eager", (f"{why}, but onnxruntime is not installed (pip install -e '.[onnx]'); eager float32 "
                         "PyTorch meanwhile")
    if "onnx_int8" in int8:
        return "onnx_int8", (f"{why}; an onnxruntime int8 model of this checkpoint exists (about 1.6x onnxruntime "
                             "fp32; export=torch_int8 makes one that is as fast or faster, and steadier)")
    return "onnx", (f"{why}; onnxruntime float32 (no int8 model of this checkpoint yet: make one with "
                    f"export=torch_int8 or export=onnx_int8, about 1.6-1.8x faster)")


def backend_name(cfg) -> str:
    """The ``backend`` of a predict config; the old ``fast=true|false`` still works (with a warning naming
    ``backend=``) when ``backend`` is left at auto."""
    name = str(cfg.get("backend") or "auto")
    if name not in BACKENDS:
        raise ConfigError(f"backend={name!r}: choose one of {', '.join(BACKENDS)}")
    fast = cfg.get("fast")
    if fast is not None:
        old = "fast" if bool(fast) else "eager"
        if name != "auto" and name != old:
            raise ConfigError(f"fast={fast} contradicts backend={name}; fast= is replaced by backend=, drop it")
        log.warning("fast=%s is deprecated: use backend=%s (or leave backend=auto)", fast, old)
        name = old
    return name


def resolve_backend(name: str, device: str = "cpu", int8: tuple[str, ...] = ()) -> str:
    """The backend ``name`` stands for: itself, or for ``auto`` the choice of :func:`choose_backend`
    (``int8``: the int8 backends with a cached model of the checkpoint at the input size), logged
    with why."""
    if name not in BACKENDS:
        raise ConfigError(f"backend={name!r}: choose one of {', '.join(BACKENDS)}")
    if name != "auto":
        return name
    name, why = choose_backend(device, int8)
    log.info("backend=auto chose %s: %s (force one with backend=…: %s)", name, why, ", ".join(BACKENDS[1:]))
    return name


def time_runner(runner: Callable[[torch.Tensor], torch.Tensor], input_size: int, calls: int = TIMED_CALLS,
                budget_s: float = TIME_BUDGET_S) -> float:
    """Median milliseconds of one call of ``runner`` on a zero batch ``(1, 3, input_size, input_size)``
    after a warm-up call: ``calls`` calls, fewer once ``budget_s`` seconds have passed (at least one)."""
    x = torch.zeros(1, 3, input_size, input_size)
    with torch.no_grad():
        runner(x)
        times: list[float] = []
        deadline = time.perf_counter() + budget_s
        while len(times) < calls and (not times or time.perf_counter() < deadline):
            start = time.perf_counter()
            runner(x)
            times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def measure_backends(made: dict[str, Path], input_size: int, cache_dir: str | Path, model_file: str | Path,
                     threads: int | None = None) -> tuple[str, object] | None:
    """``(backend name, its raw-head callable)`` of the fastest of the int8 models ``made`` (backend →
    file) by :func:`time_runner` on this machine, the choice cached in :data:`CHOICES_FILE` of the model's
    cache folder per machine and input size (a cached choice is taken without timing); logged with the
    timings and how to force a backend. None when fewer than two of them load and run."""
    path = cache_folder(cache_dir, model_file) / CHOICES_FILE
    choices = json.loads(path.read_text()) if path.is_file() else {}
    key = f"{cpu_info().describe()} | {int(input_size)} px"
    force = f"force one with backend={'|'.join(made)}"
    cached = choices.get(key)
    if cached and cached.get("backend") in made:
        timings = ", ".join(f"{b} {ms:.1f} ms" for b, ms in cached["timings_ms"].items())
        log.info("backend=auto chose %s: the fastest when measured on this machine (%s per image at %d px; "
                 "cached in %s, delete it to measure again; %s)", cached["backend"], timings, input_size, path, force)
        return cached["backend"], int8_runner(cached["backend"], made[cached["backend"]], threads)
    runners, timings_ms = {}, {}
    for name, file in made.items():
        try:
            runners[name] = int8_runner(name, file, threads)
            timings_ms[name] = round(time_runner(runners[name], input_size), 3)
        except Exception as error:  # noqa: BLE001 - a model that cannot run here is no candidate
            log.warning("backend=auto: %s (%s) does not run here (%s); not a candidate", name, file, error)
    if len(timings_ms) < 2:
        return None
    best = min(timings_ms, key=timings_ms.get)
    choices[key] = {"backend": best, "timings_ms": timings_ms, "calls": TIMED_CALLS}
    path.write_text(json.dumps(choices, indent=1))
    log.info("backend=auto chose %s: the fastest measured on this machine (%s per image at %d px, median of "
             "%d calls; cached in %s; %s)", best, ", ".join(f"{b} {ms:.1f} ms" for b, ms in timings_ms.items()),
             input_size, TIMED_CALLS, path, force)
    return best, runners[best]


def int8_runner(backend: str, path: Path, threads: int | None = None):
    """The raw-head callable of an int8 model file of ``backend`` (``onnx_int8`` or ``torch_int8``)."""
    return TorchInt8Predictor(path) if backend == "torch_int8" else OnnxPredictor(path, threads=threads)


def build_backend(name: str, net: torch.nn.Module, spec: ModelSpec, input_size: int,
                  model_file: str | Path | None = None, cache_dir: str | Path | None = None,
                  device: str = "cpu", fast_dtype: str = "auto", threads: int | None = None,
                  int8: dict | None = None):
    """The raw-head callable of backend ``name`` (one of :data:`BACKENDS`) for a PyTorch ``net``.

    ``model_file`` (the checkpoint) and ``cache_dir`` key the ONNX models (:mod:`singleshot6d.predict.int8`);
    without ``cache_dir`` the float32 export goes to a temporary folder and int8 is never picked by auto.
    The int8 backends (``onnx_int8``, ``torch_int8``) need a checkpoint (its training images calibrate the
    model; ``int8``: those settings); ``torch_int8`` runs on torch's threads, not ``threads``.
    """
    if name == "torch_int8" and torch.device(device).type != "cpu":
        raise ValueError(f"backend=torch_int8 is compiled for the CPU, not device={device}; on a GPU use "
                         "backend=fast (float16) or auto")
    made = {} if name != "auto" else {
        b: path for b in INT8_FORMATS if (path := cached_int8(cache_dir, model_file, input_size, backend=b))}
    if len(made) > 1 and torch.device(device).type == "cpu" and not cpu_info().native_bf16:
        measured = measure_backends(made, input_size, cache_dir, model_file, threads)
        if measured is not None:
            return measured[1]
    name = resolve_backend(name, device, tuple(made))
    if name in made:  # auto: the int8 model the user made, as it is
        return int8_runner(name, made[name], threads)
    if name in ("eager", "fast"):
        return make_backend(net, fast=name == "fast", device=device, fast_dtype=fast_dtype)
    if name in INT8_FORMATS:
        if model_file is None:
            raise ValueError(f"backend={name} needs a checkpoint (ckpt_path=) to calibrate on"
                             + (", or onnx=<int8 model>" if name == "onnx_int8" else ""))
        if cache_dir is None:
            with tempfile.TemporaryDirectory(prefix="ss6d-int8-") as tmp:
                return int8_runner(name, build_int8(net, spec, model_file, tmp, input_size, int8, name), threads)
        return int8_runner(name, build_int8(net, spec, model_file, cache_dir, input_size, int8, name), threads)
    if cache_dir is None or model_file is None:
        with tempfile.TemporaryDirectory(prefix="ss6d-onnx-") as tmp:
            return OnnxPredictor(export_model(net, spec, tmp, input_size), threads=threads)
    return OnnxPredictor(fp32_onnx(net, spec, model_file, cache_dir, input_size), threads=threads)
