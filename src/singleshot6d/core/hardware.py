"""The one hardware probe: what this machine's processor computes natively, and what follows from it.

Training (``trainer.precision=auto``), the inference fast path and the benchmarks all ask here, so a
test can fake one processor kind for all of them with :func:`fake_cpu` (or the environment variable
``SINGLESHOT6D_CPU=amx|avx512|avx2``, which subprocesses inherit).

* :func:`cpu_info` — model name, vendor, core count, clock, SIMD class and bf16 support, read from
  ``/proc/cpuinfo`` / ``lscpu`` and torch's oneDNN probes.
* :func:`cpu_native_bf16` — True when bfloat16 convolutions run in hardware (AMX or AVX512-BF16).
  Without it oneDNN emulates bf16, far slower than float32 (docs/training.md, "Training details").
* :func:`choose_precision` — the Lightning ``precision`` for ``"auto"``, with its reason.
* :func:`peak_gflops` — the float32 peak of the cores torch uses: cores × FLOP/cycle × clock.
"""
from __future__ import annotations

import functools
import logging
import os
import re
import subprocess
from dataclasses import dataclass, replace
from pathlib import Path

import torch

log = logging.getLogger(__name__)

#: float32 FLOP per cycle and core for each SIMD class: 2 FMA units × (vector width / 32 bit) × 2.
FLOP_PER_CYCLE = {"avx512": 64, "avx2": 32, "sse": 8}
#: Environment variable that fakes the processor kind (for tests and for trying the other kind's path).
FAKE_ENV = "SINGLESHOT6D_CPU"
_FAKES = {
    "amx": dict(simd="avx512", native_bf16=True, amx=True),
    "avx512": dict(simd="avx512", native_bf16=False, amx=False),
    "avx2": dict(simd="avx2", native_bf16=False, amx=False),
}
#: Lightning precision names that run (part of) the network in bfloat16.
BF16_PRECISIONS = ("bf16-mixed", "bf16", "bf16-true")


@dataclass(frozen=True)
class CpuInfo:
    """What the probe found.

    Attributes:
        model_name: ``lscpu``'s model name (e.g. "AMD EPYC", "Intel(R) Xeon(R) Platinum 8481C").
        cores: CPU cores torch uses (``torch.get_num_threads()``).
        clock_ghz: nominal clock in GHz (from the model name, else ``cpu MHz``), None if unknown.
        simd: ``"avx512"``, ``"avx2"`` or ``"sse"``: the widest float32 FMA class.
        native_bf16: bf16 matrix work in hardware (AMX or AVX512-BF16).
        amx: AMX tiles present.
        faked: the kind faked through :data:`FAKE_ENV`, or None.
    """

    model_name: str
    cores: int
    clock_ghz: float | None
    simd: str
    native_bf16: bool
    amx: bool
    faked: str | None = None

    @property
    def kind(self) -> str:
        """Short class name used in reports: ``"AMX"``, ``"AVX-512"``, ``"AVX2"`` or ``"SSE"``."""
        return "AMX" if self.amx else {"avx512": "AVX-512", "avx2": "AVX2"}.get(self.simd, "SSE")

    def describe(self) -> str:
        clock = f" @ {self.clock_ghz:.2f} GHz" if self.clock_ghz else ""
        bf16 = "native bf16" if self.native_bf16 else "no bf16 hardware"
        fake = f" (faked: {FAKE_ENV}={self.faked})" if self.faked else ""
        return f"{self.model_name}, {self.cores} cores{clock}, {self.kind}, {bf16}{fake}"


def _read_cpuinfo() -> tuple[str, set[str], float | None]:
    """(model name, flags, MHz) from /proc/cpuinfo ('' and empty set where it cannot be read)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return "", set(), None
    name = re.search(r"^model name\s*:\s*(.+)$", text, re.M)
    flags = re.search(r"^flags\s*:\s*(.+)$", text, re.M)
    mhz = re.search(r"^cpu MHz\s*:\s*([\d.]+)$", text, re.M)
    return (name.group(1).strip() if name else "", set(flags.group(1).split()) if flags else set(),
            float(mhz.group(1)) if mhz else None)


def _lscpu_model_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=5).stdout
    except (OSError, subprocess.SubprocessError):
        return ""
    match = re.search(r"^Model name:\s*(.+)$", out, re.M)
    return match.group(1).strip() if match else ""


def _torch_bf16_probe(flags: set[str]) -> tuple[bool, bool]:
    """(native bf16, AMX) from torch's oneDNN probes, falling back to the CPU flags."""
    try:
        amx = bool(torch.cpu._is_amx_tile_supported())
        native = bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported()
                      and (torch.cpu._is_avx512_bf16_supported() or amx))
        return native, amx
    except (AttributeError, RuntimeError):  # private probes missing in this torch build
        amx = "amx_bf16" in flags
        return amx or "avx512_bf16" in flags, amx


@functools.lru_cache(maxsize=None)
def _probe() -> CpuInfo:
    name, flags, mhz = _read_cpuinfo()
    name = _lscpu_model_name() or name or "unknown CPU"
    simd = "avx512" if "avx512f" in flags else "avx2" if {"avx2", "fma"} <= flags else "sse"
    native, amx = _torch_bf16_probe(flags)
    ghz = re.search(r"@\s*([\d.]+)\s*GHz", name)
    clock = float(ghz.group(1)) if ghz else (mhz / 1000 if mhz else None)
    return CpuInfo(name, torch.get_num_threads(), clock, simd, native, amx)


def cpu_info() -> CpuInfo:
    """The processor as probed (cached), or as faked by :data:`FAKE_ENV`."""
    info = replace(_probe(), cores=torch.get_num_threads())
    fake = os.environ.get(FAKE_ENV, "").strip().lower()
    if not fake:
        return info
    if fake not in _FAKES:
        raise ValueError(f"{FAKE_ENV}={fake!r}: expected one of {sorted(_FAKES)}")
    return replace(info, faked=fake, **_FAKES[fake])


def cpu_native_bf16() -> bool:
    """True when this CPU runs bfloat16 matrix work natively (AMX or AVX512-BF16)."""
    return cpu_info().native_bf16


def cuda_bf16() -> bool:
    """True when a CUDA GPU is present and supports bfloat16."""
    return torch.cuda.is_available() and torch.cuda.is_bf16_supported()


def peak_gflops(info: CpuInfo | None = None) -> tuple[float | None, str]:
    """float32 peak GFLOP/s of the cores torch uses, and how it was computed (None if the clock is unknown)."""
    info = info or cpu_info()
    per_cycle = FLOP_PER_CYCLE[info.simd]
    if not info.clock_ghz:
        return None, f"{info.cores} cores × {per_cycle} FLOP/cycle ({info.simd}) × unknown clock"
    peak = info.cores * per_cycle * info.clock_ghz
    return peak, (f"{info.cores} cores × {per_cycle} FLOP/cycle ({info.simd.upper()} FMA, float32) × "
                  f"{info.clock_ghz:.2f} GHz = {peak:.0f} GFLOP/s")


def uses_gpu(accelerator: str | None) -> bool:
    """Whether a Lightning ``accelerator`` setting ends up on a CUDA GPU."""
    accelerator = str(accelerator or "auto")
    return accelerator in ("gpu", "cuda") or (accelerator == "auto" and torch.cuda.is_available())


def choose_precision(requested, accelerator: str | None = "auto") -> tuple[str | int, str]:
    """The Lightning ``precision`` to train or evaluate with, and why.

    ``"auto"``: ``"bf16-mixed"`` on a GPU with bf16 and on a CPU with native bf16, else ``32``. Any other
    value is returned as it is; asking for bf16 on a CPU that emulates it logs a warning.
    """
    gpu = uses_gpu(accelerator)
    info = None if gpu else cpu_info()
    if str(requested) != "auto":
        if not gpu and str(requested) in BF16_PRECISIONS and not info.native_bf16:
            log.warning("trainer.precision=%s on %s: bf16 is emulated there and about 10x slower than "
                        "float32; trainer.precision=auto (or 32) picks float32", requested, info.describe())
        return requested, f"trainer.precision={requested} as configured"
    if gpu:
        if cuda_bf16():
            return "bf16-mixed", f"GPU {torch.cuda.get_device_name()} supports bf16"
        return 32, "GPU without bf16"
    if info.native_bf16:
        return "bf16-mixed", f"{info.describe()}: bf16 autocast is faster than float32"
    return 32, f"{info.describe()}: bf16 would be emulated (about 10x slower), so float32"
