"""The inference benchmark's reduced (CI) form runs and reports every column; no timing assertions."""
import json

import pytest

from singleshot6d.benchmarks import inference


@pytest.mark.slow
def test_reduced_benchmark_writes_tables_json_and_plot(tmp_path, capsys):
    out = tmp_path / "bench.json"
    inference.main(["--sizes", "160", "--width", "0.125", "--repeats", "2", "--warmup", "1",
                    "--max-objects", "3", "--in-process", "--json", str(out)])
    printed = capsys.readouterr().out
    for label in inference.BACKEND_LABELS.values():
        assert label in printed
    assert "network ms" in printed and "peak RSS" in printed
    result = json.loads(out.read_text())
    assert [b["backend"] for b in result["backends"]] == list(inference.BACKENDS)
    for b in result["backends"]:
        (row,) = b["sizes"]
        assert row["size"] == 160 and row["objects"] == 1
        for key in ("prep_ms", "network_ms", "network_min_ms", "network_cpu_ms", "decode_ms", "pnp_ms_per_object",
                    "end_to_end_ms", "end_to_end_min_ms", "fps", "fps_best"):
            assert row[key] > 0, (b["backend"], key)
        assert row["end_to_end_ms"] >= row["network_ms"]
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
