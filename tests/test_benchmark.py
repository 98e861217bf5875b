"""The inference benchmark's reduced (CI) form runs and reports every column; no timing assertions."""
import json

import numpy as np
import pytest
import torch

from singleshot6d.benchmarks import inference
from singleshot6d.benchmarks.released import released_decode
from singleshot6d.pose.decode import decode
from singleshot6d.core.hardware import FAKE_ENV

from conftest import spread_batchnorm_statistics


@pytest.mark.slow
def test_reduced_benchmark_writes_tables_json_and_plot(tmp_path, capsys):
    out = tmp_path / "bench.json"
    inference.main(["--sizes", "160", "--width", "0.125", "--repeats", "2", "--warmup", "1",
                    "--max-objects", "3", "--in-process", "--json", str(out)])
    printed = capsys.readouterr().out
    for backend in inference.DEFAULT_BACKENDS:
        assert inference.BACKEND_LABELS[backend] in printed
    assert "network ms" in printed and "peak RSS" in printed
    assert "speed-up vs released" in printed and "% of fp32 peak" in printed and "backend=auto here:" in printed
    assert "FLOP/cycle" in printed and "GFLOP at 160" in printed
    result = json.loads(out.read_text())
    assert [b["backend"] for b in result["backends"]] == list(inference.DEFAULT_BACKENDS)
    for b in result["backends"]:
        (row,) = b["sizes"]
        assert row["size"] == 160 and row["objects"] == 1
        for key in ("prep_ms", "network_ms", "network_min_ms", "network_cpu_ms", "decode_ms", "pnp_ms_per_object",
                    "end_to_end_ms", "end_to_end_min_ms", "fps", "fps_best"):
            assert row[key] > 0, (b["backend"], key)
        # end to end is the sum of the timed parts, and fps its inverse
        parts = row["prep_ms"] + row["network_ms"] + row["decode_ms"] + row["pnp_ms"]
        assert row["end_to_end_ms"] == pytest.approx(parts, rel=1e-12)
        assert row["pnp_ms"] == pytest.approx(row["pnp_ms_per_object"] * row["objects"], rel=1e-12)
        assert row["fps"] == pytest.approx(1e3 / row["end_to_end_ms"], rel=1e-12)
        assert [r["objects"] for r in b["objects"]] == [1, 2, 3]
        assert all(r["size"] == 160 for r in b["objects"])
        assert b["peak_rss_mib"] > 0
    png = out.with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_arguments():
    with pytest.raises(ValueError, match="multiples of 32"):
        inference.run(sizes=[100])
    with pytest.raises(ValueError, match="max_objects"):
        inference.run(sizes=[64], max_objects=14)
    with pytest.raises(ValueError, match="unknown backends"):
        inference.run(sizes=[64], backends=["tensorrt"])


def test_network_gflop_is_the_issue_figure():
    assert 29.0 < inference.network_gflop(1.0, 416) < 29.6  # ≈ 29 GFLOP at 416, full width
    assert inference.network_gflop(1.0, 832) == pytest.approx(4 * inference.network_gflop(1.0, 416))


@pytest.mark.parametrize("num_classes, num_anchors", [(1, 1), (13, 5)])
def test_released_loop_finds_the_best_cell_like_the_decoder(num_classes, num_anchors):
    """The baseline's per-cell Python loop gives the plain best cell of every class (what
    decode(neighbourhood=False) gives vectorised), so it times equivalent work."""
    raw = torch.randn(2, num_anchors * (19 + num_classes), 5, 4, generator=torch.Generator().manual_seed(0))
    slow = released_decode(raw, num_classes, num_anchors, (640, 480))
    fast = decode(raw, num_classes, num_anchors, (640, 480), detection_threshold=0.0, neighbourhood=False)
    for a, b in zip(slow, fast):
        assert len(a) == len(b) == num_classes
        for d in a:
            (e,) = [e for e in b if e.cls == d.cls]
            assert d.score == pytest.approx(e.score, abs=1e-6)
            np.testing.assert_allclose(d.points, e.points, atol=1e-3)


def test_rounds_keep_each_timing_s_best():
    def result(ms):
        row = dict(size=416, objects=1, end_to_end_ms=ms, end_to_end_min_ms=ms - 1, network_ms=ms, fps=0.0,
                   fps_best=0.0)
        return dict(backend="onnx", sizes=[row], objects=[dict(row)], peak_rss_mib=ms)

    best = inference._best_of_rounds([result(30.0), result(20.0), result(25.0)])
    assert best["sizes"][0]["end_to_end_ms"] == 20.0 and best["sizes"][0]["fps"] == pytest.approx(50.0)
    assert best["rounds"] == 3 and best["peak_rss_mib"] == 30.0


def _tiny_net():
    """A width-1/8 network with BatchNorm statistics away from 0/1 (folding and ranges matter)."""
    from singleshot6d.model import YoloPose

    torch.manual_seed(0)
    return spread_batchnorm_statistics(YoloPose(width=0.125)).eval()


def test_pytorch_int8_stays_close_to_float32():
    pytest.importorskip("torchao")
    from singleshot6d.predict.quantize import quantize_pt2e

    net = _tiny_net()
    images = inference.calibration_images(64)
    x = torch.from_numpy(np.concatenate(images[:2]))  # a batch of 2: the batch dimension stays dynamic
    with torch.no_grad():
        ref = net(x)
        out = quantize_pt2e(net, images)(x)
    assert out.shape == ref.shape
    assert np.corrcoef(out.flatten().numpy(), ref.flatten().numpy())[0, 1] > 0.99
    assert (out - ref).abs().max() > 0  # it is quantized, not the float32 network
    with pytest.raises(ValueError, match="at least one"):
        quantize_pt2e(net, [])


@pytest.mark.slow
def test_benchmark_times_pytorch_int8_beside_onnxruntime_int8(tmp_path, capsys, monkeypatch):
    """Both int8 kinds are timed, and ``auto`` picks PyTorch's on a CPU without native bf16 (faked, so that
    an AMX machine, where auto picks the bf16 fast path, tests the same; that choice: tests/test_int8.py)."""
    pytest.importorskip("torchao")
    monkeypatch.setenv(FAKE_ENV, "avx2")
    inference.main(["--sizes", "64", "--width", "0.125", "--repeats", "2", "--warmup", "1", "--max-objects", "1",
                    "--in-process", "--backends", "released", "onnx_int8", "torch_int8"])
    printed = capsys.readouterr().out
    assert "PyTorch int8 (PT2E, AOTInductor)" in printed and "onnxruntime int8" in printed
    assert "backend=auto here: torch_int8 (" in printed


def test_ceiling_benchmark_prints_the_four_kernels(capsys):
    from singleshot6d.benchmarks import ceiling

    rows = ceiling.main(["--size", "64", "--channels", "8", "--spatial", "8", "--repeats", "2"])
    assert [name.split(" (")[0] for name, _ in rows] == ["float32 matmul", "float32 conv 3x3", "int8 matmul", "int8 conv 3x3"]
    assert all(rate > 0 for _, rate in rows)
    printed = capsys.readouterr().out
    assert "FLOP/cycle" in printed and "| int8 conv 3x3" in printed


def test_ceiling_benchmark_restores_the_quantized_engine():
    from singleshot6d.benchmarks import ceiling

    before = torch.backends.quantized.engine
    other = next(e for e in torch.backends.quantized.supported_engines if e not in ("x86", "none"))
    torch.backends.quantized.engine = other
    try:
        ceiling.measure(size=32, channels=4, spatial=4, repeats=1)
        assert torch.backends.quantized.engine == other
    finally:
        torch.backends.quantized.engine = before
