"""Gather the ``metrics.json`` of a Hydra multirun's jobs into one table (Markdown and CSV).

As a Hydra callback (the sweep configs in the repository's ``sweeps/`` folder add it)::

    hydra:
      callbacks:
        gather:
          _target_: singleshot6d.tasks.sweeps.GatherMetrics
          columns: [test/proj5, test/add10, test/fps]
          name: resolution

it writes ``<name>.md`` and ``<name>.csv`` (``summary`` unless ``name`` is given) into the sweep
directory when the multirun ends. By hand, for any multirun directory:
``python sweeps/gather.py logs/eval/multiruns/<time> [column …]``.

One row per job: a link to the job's folder, the swept keys (those the sweep varies: the sweeper's
``params``, comma lists and ranges on the command line, any key whose value differs between jobs; not
the overrides every job shares) and the chosen metric columns. The thresholded accuracies (``proj5``,
``add10`` …) sit at 0 in short runs, so the defaults also show continuous ones: ``proj_auc`` (%), the
median 2D error (px) and the median ADD(-S) error (mm). In the Markdown table each metric column
shows as many decimals as it takes to tell different values apart (2 to 6), and the best value of a
column whose values differ is in bold (the lowest for errors, counts missing and losses, else the
highest).
"""
from __future__ import annotations

import csv
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import yaml
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.experimental.callback import Callback

DEFAULT_COLUMNS = ("test/proj5", "test/add10", "test/5cm5deg", "test/iou50", "test/proj_auc",
                   "test/proj_err_median_px", "test/add_err_median_mm", "test/fps")
#: Metric names with any of these parts are better when lower.
LOWER_IS_BETTER = ("err", "n_missing", "loss")


def _split(item: str) -> tuple[str, str]:
    key, _, value = str(item).partition("=")
    return key.lstrip("+~"), value


def swept_keys(sweep_dir: Path, job_overrides: list[list[str]]) -> list[str]:
    """The keys a multirun varies, in command-line order (see the module docstring)."""
    keys: list[str] = []
    # the multirun's Hydra settings: multirun.yaml (the Optuna sweeper writes none), else a job's copy
    multirun = next((p for p in [sweep_dir / "multirun.yaml", *sorted(sweep_dir.glob("*/.hydra/hydra.yaml"))]
                     if p.is_file()), None)
    if multirun is not None:
        hydra = (yaml.safe_load(multirun.read_text()) or {}).get("hydra", {})
        parsed = OverridesParser.create().parse_overrides([str(o) for o in
                                                           (hydra.get("overrides") or {}).get("task") or []])
        keys += [o.key_or_group for o in parsed if o.is_sweep_override()]
        keys += [str(k) for k in ((hydra.get("sweeper") or {}).get("params") or {})]
    values: dict[str, list[str]] = {}
    for overrides in job_overrides:
        for item in overrides:
            key, value = _split(item)
            values.setdefault(key, []).append(value)
    # a value that differs between jobs, or a key that only some jobs have
    keys += [k for k, v in values.items() if len(set(v)) > 1 or len(v) < len(job_overrides)]
    return list(dict.fromkeys(keys))


def gather(sweep_dir: str | Path, columns: Sequence[str] = DEFAULT_COLUMNS) -> list[dict[str, Any]]:
    """Rows ``{"job": n, "job_dir": path, <swept key>: value, …, <column>: metric}`` of every job with a
    metrics.json."""
    sweep_dir = Path(sweep_dir)
    jobs = sorted((p.parent for p in sweep_dir.glob("*/metrics.json")), key=_job_number)
    if not jobs:
        raise FileNotFoundError(f"no */metrics.json under {sweep_dir}: did the jobs finish?")
    overrides = []
    for job in jobs:
        path = job / ".hydra" / "overrides.yaml"
        overrides.append([str(o) for o in (yaml.safe_load(path.read_text()) if path.is_file() else None) or []])
    keys = swept_keys(sweep_dir, overrides)
    rows = []
    for job, job_overrides in zip(jobs, overrides):
        metrics = json.loads((job / "metrics.json").read_text())
        given = dict(map(_split, job_overrides))
        row: dict[str, Any] = {"job": job.name, "job_dir": str(job.resolve())}
        row.update({key: given.get(key) for key in keys})
        row.update({column: metrics.get(column) for column in columns})
        rows.append(row)
    return rows


def _job_number(job: Path) -> tuple[int, str]:
    return (int(job.name), "") if job.name.isdigit() else (1 << 30, job.name)


def _decimals(values: list[float]) -> int:
    """The fewest decimals (2 to 6) at which the distinct ``values`` print distinct."""
    distinct = {round(v, 6) for v in values}
    return next((d for d in range(2, 7) if len({f"{v:.{d}f}" for v in distinct}) == len(distinct)), 6)


def _best(key: str, values: list[float]) -> float | None:
    """The best of a metric column's ``values`` (None when they are all equal or fewer than two)."""
    if len({round(v, 6) for v in values}) < 2:
        return None
    return min(values) if any(part in key for part in LOWER_IS_BETTER) else max(values)


def _markdown_column(rows: list[dict[str, Any]], key: str, out_dir: Path) -> list[str]:
    """The cells of column ``key``: the job links to its folder, floats with :func:`_decimals` and the
    best in bold (:func:`_best`), a missing value as "–"."""
    if key == "job":
        return [_job_link(row, out_dir) for row in rows]
    numbers = [v for row in rows if isinstance(v := row.get(key), float) and v == v]
    decimals, best = _decimals(numbers), _best(key, numbers) if "/" in key else None
    cells = []
    for row in rows:
        value = row.get(key)
        if isinstance(value, float):
            text = f"{value:.{decimals}f}"
            cells.append(f"**{text}**" if value == best else text)
        else:
            cells.append("–" if value is None else str(value))
    return cells


def _job_link(row: dict[str, Any], out_dir: Path) -> str:
    if not row.get("job_dir"):
        return str(row["job"])
    job_dir = Path(row["job_dir"])
    link = job_dir.relative_to(out_dir.resolve()) if job_dir.is_relative_to(out_dir.resolve()) else job_dir
    return f"[{row['job']}]({link}/)"


def write_tables(rows: list[dict[str, Any]], out_dir: str | Path, name: str = "summary") -> tuple[Path, Path]:
    """``<out_dir>/<name>.md`` and ``<name>.csv`` of ``rows`` (columns: the union of the rows' keys)."""
    out_dir = Path(out_dir)
    keys: list[str] = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    md = out_dir / f"{name}.md"
    shown = [k for k in keys if k != "job_dir"]  # the job column links to the folder instead
    lines = ["| " + " | ".join(shown) + " |", "|" + "---|" * len(shown)]
    columns = [_markdown_column(rows, k, out_dir) for k in shown]
    lines += ["| " + " | ".join(cells) + " |" for cells in zip(*columns)]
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


def main(argv: list[str]) -> int:
    """``python sweeps/gather.py MULTIRUN_DIR [column …]`` (or ``python -m singleshot6d.tasks.sweeps …``)."""
    if not argv:
        print("usage: python sweeps/gather.py MULTIRUN_DIR [column ...]", file=sys.stderr)
        return 2
    md, _ = write_tables(gather(argv[0], argv[1:] or DEFAULT_COLUMNS), argv[0])
    print(md.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
