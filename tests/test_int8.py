"""backend=auto and int8 post-training quantization (singleshot6d.predict.quantize, singleshot6d.predict.auto/int8).

A tiny width-1/8 network with non-trivial BatchNorm statistics on a few synthetic 160×120 images; nothing
is trained and nothing is timed. The processor kind is faked with SINGLESHOT6D_CPU.
"""
from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import singleshot6d.core.resolvers  # noqa: F401 - registers the config resolvers
from singleshot6d.model.checkpoint import ObjectInfo
from singleshot6d.data.meshes import builtin_mesh
from singleshot6d.data.sample import read_rgb
from singleshot6d.pose.decode import decode
from singleshot6d.predict.export import OnnxPredictor, export_onnx
from singleshot6d.geometry import LINEMOD_K, ObjectModel
from singleshot6d.core.hardware import FAKE_ENV
from singleshot6d.training.module import PoseModule
from singleshot6d.predict import Predictor, backend_name, choose_backend, preprocess, run_predict
from singleshot6d.predict.quantize import head_nodes, quantize_onnx

from conftest import small_duck_set, spread_batchnorm_statistics

REPO = Path(__file__).resolve().parents[1]
SIZE = (160, 120)
INPUT = 96


pytestmark = pytest.mark.usefixtures("torch_one_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return small_duck_set(tmp_path_factory.mktemp("int8") / "syn", num_train=6, num_test=2, size=SIZE)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, data):
    """A width-1/8 PoseModule checkpoint whose datamodule settings point at the synthetic images (as
    train.py stores them), with BatchNorm statistics away from 0/1 so that folding matters."""
    folder = tmp_path_factory.mktemp("int8_models")
    torch.manual_seed(0)
    module = PoseModule(objects=[{"name": "duck"}], net={"width": 0.125}, loss={})
    spread_batchnorm_statistics(module.net)
    module.metadata = [ObjectInfo.of(ObjectModel.from_mesh("duck", 0, builtin_mesh("duck"))).to_dict()]
    checkpoint = {"state_dict": module.state_dict(),
                  "datamodule_hyper_parameters": {"root": str(data["root"] / "linemod"), "layout": "linemod",
                                                  "objects": ["duck"], "input_size": INPUT,
                                                  "camera": str(data["root"] / "bop" / "camera.json")}}
    module.on_save_checkpoint(checkpoint)
    torch.save(checkpoint, folder / "tiny.ckpt")
    return {"ckpt": folder / "tiny.ckpt", "net": module.net.eval(), "folder": folder}


def predict_cfg(out_dir: Path, *overrides: str):
    with initialize_config_dir(version_base="1.3", config_dir=str(REPO / "conf")):
        return compose("predict", overrides=[f"paths.root_dir={out_dir.parent}", f"paths.output_dir={out_dir}",
                                             f"input_size={INPUT}", *overrides])


# ------------------------------------------------------------------------------------------ the auto rule

BOTH = ("onnx_int8", "torch_int8")


@pytest.mark.parametrize("kind, int8, expected", [
    ("amx", (), "fast"), ("amx", BOTH, "fast"),
    ("avx512", (), "onnx"), ("avx512", ("onnx_int8",), "onnx_int8"), ("avx512", BOTH, "torch_int8"),
    ("avx2", (), "onnx"), ("avx2", ("onnx_int8",), "onnx_int8"), ("avx2", ("torch_int8",), "torch_int8"),
    ("avx2", BOTH, "torch_int8"),
])
def test_auto_rule_on_each_processor_kind(monkeypatch, kind, int8, expected):
    monkeypatch.setenv(FAKE_ENV, kind)
    name, why = choose_backend("cpu", int8)
    assert name == expected and why
    assert ("bf16" in why) if kind == "amx" else ("2x slower" in why)


def test_auto_without_onnxruntime_falls_back_to_eager_and_says_how_to_install_it(monkeypatch):
    """README command 1 installs no [onnx] extra: predict.py must still run there."""
    import importlib.util

    monkeypatch.setenv(FAKE_ENV, "avx2")
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "onnxruntime" else real(name, *a))
    name, why = choose_backend("cpu", ("onnx_int8",))
    assert name == "eager" and "[onnx]" in why
    assert choose_backend("cpu", BOTH)[0] == "torch_int8"  # runs on torch alone


def test_fast_flag_still_works_and_names_the_new_key(caplog):
    with caplog.at_level(logging.WARNING):
        assert backend_name(OmegaConf.create({"backend": "auto", "fast": True})) == "fast"
    assert "backend=fast" in caplog.text
    assert backend_name(OmegaConf.create({"backend": "auto", "fast": False})) == "eager"
    assert backend_name(OmegaConf.create({"backend": "onnx", "fast": None})) == "onnx"
    with pytest.raises(ValueError, match="backend="):
        backend_name(OmegaConf.create({"backend": "onnx", "fast": True}))
    with pytest.raises(ValueError, match="onnx_int8"):
        backend_name(OmegaConf.create({"backend": "tensorrt"}))


# ------------------------------------------------------------------------------------------ int8

def test_int8_stays_close_to_float32_and_is_deterministic(tmp_path, data, tiny):
    fp32 = tmp_path / "fp32.onnx"
    export_onnx(tiny["net"], fp32, sample_size=INPUT, check_sizes=((1, INPUT, INPUT),))
    assert head_nodes(fp32) == ["/head/Conv"]
    images = [read_rgb(p) for p in data["files"]]
    calibration = [preprocess([im], INPUT).numpy() for im in images]
    a = quantize_onnx(fp32, tmp_path / "a.onnx", calibration)
    b = quantize_onnx(fp32, tmp_path / "b.onnx", calibration)
    assert hashlib.sha256(a.read_bytes()).digest() == hashlib.sha256(b.read_bytes()).digest()
    x = preprocess(images, INPUT)
    ref, got = OnnxPredictor(fp32)(x), OnnxPredictor(a)(x)
    assert OnnxPredictor(a).num_classes == 1  # the metadata is carried over
    assert np.corrcoef(ref.flatten(), got.flatten())[0, 1] > 0.999
    # the decoded points of the best cell (detection threshold 0: one detection per image)
    for r, g in zip(decode(ref, 1, 1, SIZE, detection_threshold=0.0), decode(got, 1, 1, SIZE, detection_threshold=0.0)):
        assert np.abs(r[0].points - g[0].points).max() < 2.0
    with pytest.raises(ValueError, match="at least one image"):
        quantize_onnx(fp32, tmp_path / "none.onnx", [])


def test_calibration_reads_the_checkpoints_training_images_and_names_settings_it_drops(data, tiny, caplog):
    """Evenly spaced training images, preprocessed as the Predictor does; a stored data setting this
    version no longer has is named in a warning, not dropped silently."""
    from singleshot6d.model.checkpoint import Checkpoint
    from singleshot6d.predict.int8 import calibration_batches

    stored = Checkpoint(tiny["ckpt"]).data
    batches = list(calibration_batches(stored, INPUT, 3))
    assert len(batches) == 3 and all(b.shape == (1, 3, INPUT, INPUT) and b.dtype == np.float32 for b in batches)
    assert not np.array_equal(batches[0], batches[-1])  # different images, first and last of the split
    with caplog.at_level(logging.WARNING, logger="singleshot6d.predict.int8"):
        again = list(calibration_batches({**stored, "retired_option": 1}, INPUT, 3))
    assert "retired_option" in caplog.text and all(np.array_equal(a, b) for a, b in zip(batches, again))


def test_export_onnx_int8_then_auto_uses_it(tmp_path, data, tiny, monkeypatch, caplog):
    monkeypatch.setenv(FAKE_ENV, "avx2")
    cache = tmp_path / "cache"
    ckpt = f"ckpt_path={tiny['ckpt']}"
    with caplog.at_level(logging.INFO):
        run_predict(predict_cfg(tmp_path / "before", ckpt, f"input={data['images']}", f"cache_dir={cache}"))
    assert "backend=auto chose onnx:" in caplog.text
    summary = run_predict(predict_cfg(tmp_path / "export", ckpt, "export=onnx_int8", f"cache_dir={cache}",
                                      "int8.calibration_images=4"))
    out = Path(summary["onnx"])
    assert out.name == "model_int8.onnx" and out.with_suffix(".json").is_file()
    assert "calibration" in OnnxPredictor(out).session.get_modelmeta().custom_metadata_map["quantization"]
    assert OnnxPredictor(out).name == "onnx_int8"
    caplog.clear()
    with caplog.at_level(logging.INFO):
        run_predict(predict_cfg(tmp_path / "after", ckpt, f"input={data['images']}", f"cache_dir={cache}"))
    assert "backend=auto chose onnx_int8:" in caplog.text
    monkeypatch.setenv(FAKE_ENV, "amx")
    caplog.clear()
    with caplog.at_level(logging.INFO):
        Predictor.from_checkpoint(tiny["ckpt"], cache_dir=cache)
    assert "backend=auto chose fast:" in caplog.text


class _FakeInt8:
    """An int8 runner stand-in: the tiny float32 network under a backend's name."""

    def __init__(self, name: str, net: torch.nn.Module):
        self.name, self.net = name, net

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.net(x)


def test_auto_times_both_int8_models_picks_the_faster_and_caches_the_choice(tmp_path, data, tiny, monkeypatch,
                                                                              caplog):
    """`predict.py ckpt_path=… cache_dir=…` with both int8 models of the checkpoint made, on an AVX2 CPU:
    auto times each (faked here: onnxruntime's 138.6 ms against PyTorch's 200.0 ms, the EPYC's second
    afternoon run), takes onnx_int8, which the fixed rule never would, says the timings and how to force
    one, and keeps the choice for this machine and size; the next run takes it without timing. With
    other timings it picks the other; with one int8 model it does not time at all."""
    import json

    from singleshot6d.predict import auto
    from singleshot6d.predict.int8 import cache_folder, int8_name

    monkeypatch.setenv(FAKE_ENV, "avx2")
    cache = tmp_path / "cache"
    folder = cache_folder(cache, tiny["ckpt"])
    folder.mkdir(parents=True)
    for backend in ("onnx_int8", "torch_int8"):
        (folder / int8_name(INPUT, backend=backend)).write_bytes(b"int8")
    monkeypatch.setattr(auto, "int8_runner", lambda name, path, threads=None: _FakeInt8(name, tiny["net"]))
    timed: list[str] = []

    def fake_timings(ms):
        def time_runner(runner, input_size):
            assert input_size == INPUT
            timed.append(runner.name)
            return ms[runner.name]
        return time_runner

    monkeypatch.setattr(auto, "time_runner", fake_timings({"onnx_int8": 138.6, "torch_int8": 200.0}))
    args = [f"ckpt_path={tiny['ckpt']}", f"input={data['images']}", f"cache_dir={cache}"]
    with caplog.at_level(logging.INFO):
        summary = run_predict(predict_cfg(tmp_path / "first", *args))
    assert summary["frames"] == len(data["files"])
    assert sorted(timed) == ["onnx_int8", "torch_int8"]
    assert "backend=auto chose onnx_int8: the fastest measured on this machine" in caplog.text
    assert "onnx_int8 138.6 ms, torch_int8 200.0 ms" in caplog.text and "backend=onnx_int8|torch_int8" in caplog.text
    (key, choice), = json.loads((folder / auto.CHOICES_FILE).read_text()).items()
    assert "AVX2" in key and key.endswith(f"{INPUT} px") and choice["backend"] == "onnx_int8"

    timed.clear()
    caplog.clear()
    with caplog.at_level(logging.INFO):
        run_predict(predict_cfg(tmp_path / "again", *args))
    assert timed == [] and "backend=auto chose onnx_int8: the fastest when measured" in caplog.text

    (folder / auto.CHOICES_FILE).unlink()
    monkeypatch.setattr(auto, "time_runner", fake_timings({"onnx_int8": 115.7, "torch_int8": 91.2}))
    caplog.clear()
    with caplog.at_level(logging.INFO):
        run_predict(predict_cfg(tmp_path / "other", *args))
    assert "backend=auto chose torch_int8: the fastest measured" in caplog.text

    timed.clear()
    (folder / int8_name(INPUT, backend="torch_int8")).unlink()
    caplog.clear()
    with caplog.at_level(logging.INFO):
        run_predict(predict_cfg(tmp_path / "one", *args))
    assert timed == [] and "backend=auto chose onnx_int8: " in caplog.text and "measured" not in caplog.text


def test_time_runner_warms_up_once_then_times_the_calls():
    from singleshot6d.predict.auto import time_runner

    shapes = []
    ms = time_runner(lambda x: shapes.append(tuple(x.shape)), INPUT, calls=3)
    assert shapes == [(1, 3, INPUT, INPUT)] * 4 and ms >= 0.0


@pytest.mark.slow
def test_export_torch_int8_then_auto_uses_it_and_it_stays_close_to_float32(tmp_path, data, tiny, monkeypatch, caplog):
    """PyTorch's int8 (PT2E, AOTInductor package): made once by export=torch_int8 (about 20 s for this
    tiny network), preferred by auto over onnxruntime, within the onnxruntime int8 test's bounds."""
    pytest.importorskip("torchao")
    from singleshot6d.predict.quantize import TorchInt8Predictor

    monkeypatch.setenv(FAKE_ENV, "avx2")
    cache = tmp_path / "cache"
    ckpt = f"ckpt_path={tiny['ckpt']}"
    with pytest.raises(ValueError, match="onnx_int8 only"):
        run_predict(predict_cfg(tmp_path / "bad", ckpt, "export=torch_int8", "int8.method=minmax"))
    summary = run_predict(predict_cfg(tmp_path / "export", ckpt, "export=torch_int8", f"cache_dir={cache}",
                                      "int8.calibration_images=4"))
    out = Path(summary["torch_int8"])
    assert out.name == "model_torch_int8.pt2" and out.with_suffix(".json").is_file()
    runner = TorchInt8Predictor(out)
    assert (runner.name, runner.input_size, runner.num_classes, runner.width) == ("torch_int8", INPUT, 1, 0.125)
    with pytest.raises(ValueError, match=f"3, {INPUT}, {INPUT}"):
        runner(torch.zeros(1, 3, INPUT + 32, INPUT + 32))
    with caplog.at_level(logging.INFO):
        run_predict(predict_cfg(tmp_path / "after", ckpt, f"input={data['images']}", f"cache_dir={cache}"))
    assert "backend=auto chose torch_int8:" in caplog.text
    predictor = Predictor.from_checkpoint(tiny["ckpt"], LINEMOD_K, INPUT, backend="torch_int8", cache_dir=cache)
    assert predictor.backend.name == "torch_int8"  # the cached model, not made again
    x = preprocess([read_rgb(p) for p in data["files"]], INPUT)  # a batch of all images
    with torch.no_grad():
        ref = tiny["net"](x)
    got = predictor.backend(x)
    assert got.shape == ref.shape and np.corrcoef(ref.flatten(), got.flatten())[0, 1] > 0.999
    for r, g in zip(decode(ref, 1, 1, SIZE, detection_threshold=0.0), decode(got, 1, 1, SIZE, detection_threshold=0.0)):
        assert np.abs(r[0].points - g[0].points).max() < 2.0


def test_int8_cache_is_keyed_by_the_calibration_settings(tmp_path):
    """A model calibrated with other settings is never taken for the one asked for; auto takes any."""
    from singleshot6d.predict.int8 import INT8_DEFAULTS, cache_folder, cached_int8, int8_name

    model = tmp_path / "model.ckpt"
    model.write_bytes(b"weights")
    cache = tmp_path / "cache"
    assert int8_name(96) == int8_name(96, dict(INT8_DEFAULTS)) == int8_name(96, {"method": "percentile"})
    assert int8_name(96, {"method": "minmax"}) != int8_name(96) != int8_name(96, {"calibration_images": 4})
    assert int8_name(96) != int8_name(128)
    assert cached_int8(cache, model, 96) is None
    made = cache_folder(cache, model) / int8_name(96, {"method": "minmax"})
    made.parent.mkdir(parents=True)
    made.write_bytes(b"int8")
    assert cached_int8(cache, model, 96, {"method": "minmax"}) == made
    assert cached_int8(cache, model, 96, {}) is None  # the defaults (percentile) were not made
    assert cached_int8(cache, model, 96) == made and cached_int8(cache, model, 128) is None


def test_torch_int8_on_a_gpu_is_a_clear_error(tiny):
    from singleshot6d.predict.auto import build_backend

    with pytest.raises(ValueError, match="compiled for the CPU"):
        build_backend("torch_int8", tiny["net"], None, INPUT, tiny["ckpt"], device="cuda")


def test_model_key_hashes_each_file_version_once(tmp_path):
    from singleshot6d.predict.int8 import _file_digest, model_key

    model = tmp_path / "model.ckpt"
    model.write_bytes(b"weights v1")
    misses = _file_digest.cache_info().misses
    assert model_key(model) == hashlib.sha256(b"weights v1").hexdigest()[:16]
    assert model_key(tmp_path / "." / "model.ckpt") == model_key(model)  # the same file by another path
    assert _file_digest.cache_info().misses == misses + 1
    model.write_bytes(b"weights v2, longer")  # another version: hashed anew
    assert model_key(model) == hashlib.sha256(b"weights v2, longer").hexdigest()[:16]


@pytest.mark.parametrize("net, names", [({"width": 0.125}, ["duck"]),
                                        ({"width": 0.125, "num_anchors": 5}, ["duck", "shape_3"])])
def test_module_spec_is_the_spec_its_checkpoint_reloads_with(tmp_path, net, names):
    """eval.py builds its backend from the loaded module's spec instead of reading the checkpoint again."""
    from singleshot6d.model.checkpoint import Checkpoint

    objects = [ObjectModel.from_mesh(n, i, builtin_mesh(n)) for i, n in enumerate(names)]
    module = PoseModule(objects=[{"name": o.name} for o in objects], net=net, loss={})
    module.metadata = [ObjectInfo.of(o).to_dict() for o in objects]
    checkpoint = {"state_dict": module.state_dict()}
    module.on_save_checkpoint(checkpoint)
    torch.save(checkpoint, tmp_path / "m.ckpt")
    reloaded = Checkpoint(tmp_path / "m.ckpt").spec()
    spec = module.model_spec()
    assert spec.input_size is None and (spec.num_classes, spec.num_anchors) == (len(objects), net.get("num_anchors", 1))
    assert spec.to_dict() == reloaded.to_dict()


def test_every_backend_by_name_gives_the_same_detections(data, tiny):
    images = [read_rgb(p) for p in data["files"][:2]]
    predictors = {name: Predictor.from_checkpoint(tiny["ckpt"], LINEMOD_K, backend=name)
                  for name in ("eager", "fast", "onnx", "onnx_int8")}
    assert all(p.backend.name == name for name, p in predictors.items())  # each runner says what it is
    results = {name: p(images) for name, p in predictors.items()}
    for name, dets in results.items():
        for a, b in zip(results["eager"], dets):
            assert a[0].cls == b[0].cls
            assert np.abs(a[0].points - b[0].points).max() < (2.0 if name == "onnx_int8" else 0.1), name
    with pytest.raises(ValueError, match="backend="):
        Predictor.from_checkpoint(tiny["ckpt"], backend="tensorrt")
