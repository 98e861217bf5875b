"""The one hardware probe and what follows from it (precision, peak), on both processor kinds.

The real probe runs on whatever CPU this is; the other kind is covered by faking it
(``SINGLESHOT6D_CPU``), so every test passes on an AMX Xeon and on an AVX2-only EPYC alike.
"""
from __future__ import annotations

import logging

import pytest
import torch
from omegaconf import OmegaConf

from singleshot6d.core import hardware
from singleshot6d.core.hardware import FAKE_ENV, choose_precision, cpu_info, peak_gflops
from singleshot6d.training.trainer import make_trainer


def test_the_real_probe_describes_this_cpu(monkeypatch):
    monkeypatch.delenv(FAKE_ENV, raising=False)
    info = cpu_info()
    assert info.model_name and info.cores == torch.get_num_threads() and info.faked is None
    assert info.simd in hardware.FLOP_PER_CYCLE and info.kind in ("AMX", "AVX-512", "AVX2", "SSE")
    assert isinstance(info.native_bf16, bool) and (info.native_bf16 or not info.amx)
    assert info.model_name in info.describe()


@pytest.mark.parametrize("kind, bf16, precision", [("amx", True, "bf16-mixed"), ("avx512", False, 32),
                                                   ("avx2", False, 32)])
def test_auto_precision_follows_the_faked_cpu(monkeypatch, kind, bf16, precision):
    monkeypatch.setenv(FAKE_ENV, kind)
    assert hardware.cpu_native_bf16() is bf16 and cpu_info().faked == kind
    chosen, reason = choose_precision("auto", "cpu")
    assert chosen == precision
    assert ("emulated" in reason) is not bf16 and kind.upper().replace("AVX512", "AVX-512") in reason


def test_explicit_precision_wins_and_warns_when_bf16_is_emulated(monkeypatch, caplog):
    monkeypatch.setenv(FAKE_ENV, "avx2")
    with caplog.at_level(logging.WARNING, logger="singleshot6d.core.hardware"):
        assert choose_precision("bf16-mixed", "cpu")[0] == "bf16-mixed"
    assert "emulated" in caplog.text and "10x slower" in caplog.text
    caplog.clear()
    monkeypatch.setenv(FAKE_ENV, "amx")
    with caplog.at_level(logging.WARNING, logger="singleshot6d.core.hardware"):
        assert choose_precision("bf16-mixed", "cpu")[0] == "bf16-mixed"
        assert choose_precision(32, "cpu")[0] == 32
    assert not caplog.text


def test_auto_precision_on_a_gpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda *a: "Fake GPU")
    for bf16, expected in ((True, "bf16-mixed"), (False, 32)):
        monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, b=bf16: b)
        assert choose_precision("auto", "gpu")[0] == expected
        assert choose_precision("auto", "auto")[0] == expected  # auto takes the GPU


def test_a_bad_fake_names_the_variable(monkeypatch):
    monkeypatch.setenv(FAKE_ENV, "m1")
    with pytest.raises(ValueError, match=FAKE_ENV):
        cpu_info()


def test_peak_is_cores_times_flops_per_cycle_times_clock(monkeypatch):
    monkeypatch.setenv(FAKE_ENV, "avx2")
    info = cpu_info()
    fixed = hardware.replace(info, cores=2, clock_ghz=2.45)
    peak, how = peak_gflops(fixed)
    assert peak == pytest.approx(2 * 32 * 2.45) and "2 cores × 32 FLOP/cycle" in how and "2.45 GHz" in how
    avx512 = hardware.replace(fixed, simd="avx512")
    assert peak_gflops(avx512)[0] == pytest.approx(2 * 64 * 2.45)
    assert peak_gflops(hardware.replace(fixed, clock_ghz=None))[0] is None


@pytest.mark.parametrize("kind, expected", [("amx", "bf16-mixed"), ("avx2", "32-true")])
def test_make_trainer_resolves_auto_and_logs_why(monkeypatch, caplog, kind, expected):
    monkeypatch.setenv(FAKE_ENV, kind)
    cfg = OmegaConf.create({"_target_": "lightning.pytorch.Trainer", "accelerator": "cpu", "precision": "auto",
                            "budget_minutes": None, "budget_calibration_steps": 30, "max_epochs": 1})
    with caplog.at_level(logging.INFO, logger="singleshot6d.training.trainer"):
        trainer = make_trainer(cfg, callbacks=[], logger=False)
    assert trainer.precision == expected
    assert "precision" in caplog.text and ("emulated" in caplog.text) == (kind == "avx2")
