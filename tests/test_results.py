"""docs/results.md is generated from docs/results/*.json, and the benchmarks write those files."""
from __future__ import annotations

import json
import shlex
from pathlib import Path

import pytest

from singleshot6d.benchmarks import ceiling, report, results

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"


def test_results_page_is_generated_from_the_json_files():
    expected = report.render(RESULTS)
    assert (ROOT / "docs" / "results.md").read_text() == expected, (
        "docs/results.md differs from docs/results/*.json: run python -m singleshot6d.benchmarks.report")


@pytest.mark.parametrize("path", sorted(RESULTS.glob("*.json")), ids=lambda p: p.name)
def test_every_result_file_names_what_command_processor_and_date(path):
    record = results.read(path)
    assert record["processor"]["simd"] in {"AMX", "AVX-512", "AVX2", "SSE"}
    assert path.stem.endswith("-" + record["processor"]["simd"].lower())
    assert record["command"].startswith(("python", "python3"))
    assert len(record["date"]) == 10 and record["date"][4] == "-"
    assert any(isinstance(item, dict) for item in record["figures"]), "no table of figures"


def test_markdown_output_becomes_paragraphs_and_tables():
    figures = results.parse_markdown(["first line", "second line", "", "| a | b |", "|---|---:|", "| 1 | 2 |", "end"])
    assert figures == ["first line second line",
                       {"columns": ["a", "b"], "align": ["left", "right"], "rows": [["1", "2"]]}, "end"]


def test_a_benchmark_writes_its_result_and_replaces_only_its_own(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SINGLESHOT6D_CPU", "avx2")
    other = tmp_path / "inference-avx2.json"
    other.write_text("{}")
    argv = ["--size", "32", "--channels", "4", "--spatial", "4", "--repeats", "1", "--results", str(tmp_path)]
    ceiling.main(argv)
    first = json.loads((tmp_path / "ceiling-avx2.json").read_text())
    ceiling.main(argv)
    out = capsys.readouterr().out
    assert f"replacing {tmp_path / 'ceiling-avx2.json'} (measured {first['date']})" in out
    assert other.read_text() == "{}"
    record = results.read(tmp_path / "ceiling-avx2.json")
    assert record["command"] == "python -m singleshot6d.benchmarks.ceiling --size 32 --channels 4 --spatial 4 --repeats 1"
    assert record["processor"]["simd"] == "AVX2"
    assert [row[0] for row in record["figures"][-1]["rows"]][0].startswith("float32 matmul")


def test_a_malformed_result_file_is_named(tmp_path):
    bad = tmp_path / "x-avx2.json"
    bad.write_text(json.dumps({"what": "x", "command": "python", "processor": {"model": "m", "simd": "AVX2"},
                               "date": "2026-01-01", "figures": [{"columns": ["a", "b"], "align": ["left"], "rows": []}]}))
    with pytest.raises(ValueError, match="x-avx2.json"):
        report.render(tmp_path)
    assert report.main(["--results", str(tmp_path), "--out", str(tmp_path / "r.md")]) == 1


@pytest.mark.parametrize("benchmark, argv", [
    ("metrics", ["--vertices", "200", "--repeats", "2", "--batch", "4"]),
    ("loss", ["--repeats", "1", "--warmup", "0", "--batch", "2", "--objects", "1"]),
])
def test_the_timing_benchmarks_write_a_table_of_what_and_milliseconds(benchmark, argv, tmp_path, monkeypatch):
    import importlib

    monkeypatch.setenv("SINGLESHOT6D_CPU", "amx")
    importlib.import_module(f"singleshot6d.benchmarks.{benchmark}").main([*argv, "--results", str(tmp_path)])
    record = results.read(tmp_path / f"{benchmark}-amx.json")
    table = next(item for item in record["figures"] if isinstance(item, dict))
    assert table["columns"][0] == "what" and table["align"][1] == "right" and len(table["rows"]) >= 5
    assert all(float(row[1]) >= 0 for row in table["rows"])
    assert "target" not in " ".join(table["columns"])
    assert record["command"] == shlex.join(["python", "-m", f"singleshot6d.benchmarks.{benchmark}", *argv])
    assert report.render(tmp_path).count("| what |") == 1


def test_the_int8_accuracy_result_is_one_row_per_model():
    from singleshot6d.benchmarks.int8_accuracy import format_table

    scores = dict(proj5=58.0, proj10=94.0, proj_err_median_px=4.55)
    result = dict(ckpt="last.ckpt", input_size=256, test_images=200, calibration_images=64, fp32=scores,
                  all_int8={**dict(scores, proj5=59.0), "proj5_drop_points": -1.0})
    table = results.parse_markdown(format_table(result))[1]
    assert table["rows"] == [["fp32", "58.0 %", "94.0 %", "4.55 px", ""], ["all_int8", "59.0 %", "94.0 %", "4.55 px", "-1.0"]]


def test_the_readme_quotes_command_1_as_its_result_file_records_it():
    import re

    readme = (ROOT / "README.md").read_text()
    table = readme[readme.index("| command 1 from a fresh clone"):].split("\n\n")[0]
    rows = [line.strip("|").split("|") for line in table.splitlines()[2:]]
    for column, kind in ((1, "avx-512"), (2, "avx2")):  # each processor's column, from its own result file
        record = (RESULTS / f"demo-{kind}.json").read_text()
        figures = re.findall(r"\d+(?:[.,]\d+)*(?: min \d+ s| %)?", " ".join(row[column] for row in rows))
        assert len(figures) >= 7, kind
        assert [f for f in figures if f not in record] == [], kind
