"""Gather the ``metrics.json`` of a Hydra multirun's jobs into one table (Markdown and CSV).

As a Hydra callback (the sweep configs in this folder add it)::

    hydra:
      callbacks:
        gather:
          _target_: sweeps.gather.GatherMetrics
          columns: [test/proj5, test/add10, test/fps]

it writes ``summary.md`` and ``summary.csv`` into the sweep directory when the multirun ends. By hand,
for any multirun directory: ``python sweeps/gather.py logs/eval/multiruns/<time> [column …]``.
One row per job: the job's overrides (the swept values) and the chosen metric columns.
"""
from __future__ import annotations

import csv
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import yaml
from hydra.experimental.callback import Callback

DEFAULT_COLUMNS = ("test/proj5", "test/add10", "test/5cm5deg", "test/iou50", "test/fps")


def gather(sweep_dir: str | Path, columns: Sequence[str] = DEFAULT_COLUMNS) -> list[dict[str, Any]]:
    """Rows ``{"job": n, <override key>: value, …, <column>: metric}`` of every job with a metrics.json."""
    sweep_dir = Path(sweep_dir)
    rows = []
    for metrics_path in sorted(sweep_dir.glob("*/metrics.json"), key=lambda p: _job_number(p.parent)):
        job = metrics_path.parent
        metrics = json.loads(metrics_path.read_text())
        overrides_path = job / ".hydra" / "overrides.yaml"
        overrides = yaml.safe_load(overrides_path.read_text()) if overrides_path.is_file() else []
        row: dict[str, Any] = {"job": job.name}
        for item in overrides or []:
            key, _, value = str(item).partition("=")
            row[key.lstrip("+~")] = value
        for column in columns:
            row[column] = metrics.get(column)
        rows.append(row)
    if not rows:
        raise FileNotFoundError(f"no */metrics.json under {sweep_dir}: did the jobs finish?")
    return rows


def _job_number(job: Path) -> tuple[int, str]:
    return (int(job.name), "") if job.name.isdigit() else (1 << 30, job.name)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.2f}"
    return "–" if value is None else str(value)


def write_tables(rows: list[dict[str, Any]], out_dir: str | Path, name: str = "summary") -> tuple[Path, Path]:
    """``<out_dir>/<name>.md`` and ``<name>.csv`` of ``rows`` (columns: the union of the rows' keys)."""
    out_dir = Path(out_dir)
    keys: list[str] = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    md = out_dir / f"{name}.md"
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(_fmt(row.get(k)) for k in keys) + " |" for row in rows]
    md.write_text("\n".join(lines) + "\n")
    path_csv = out_dir / f"{name}.csv"
    with path_csv.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    return md, path_csv


class GatherMetrics(Callback):
    """Hydra callback: at the end of a multirun, the jobs' metrics in one table in the sweep directory."""

    def __init__(self, columns: Sequence[str] = DEFAULT_COLUMNS, name: str = "summary") -> None:
        self.columns = list(columns)
        self.name = name

    def on_multirun_end(self, config, **kwargs) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        md, _ = write_tables(gather(sweep_dir, self.columns), sweep_dir, self.name)
        print(md.read_text())
        print(f"table: {md} (and .csv)")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: python sweeps/gather.py MULTIRUN_DIR [column ...]")
    md, _ = write_tables(gather(sys.argv[1], sys.argv[2:] or DEFAULT_COLUMNS), sys.argv[1])
    print(md.read_text())
