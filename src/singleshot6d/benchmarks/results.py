"""Measurements as JSON files: one per benchmark and processor kind, the single source of docs/results.md.

Every benchmark takes ``--results DIR`` (in the repository: ``--results docs/results``). It then also
writes ``DIR/<benchmark>-<kind>.json`` (``kind``: ``amx``, ``avx-512``, ``avx2`` or ``sse``, from
:func:`singleshot6d.core.hardware.cpu_info`), which replaces that benchmark's earlier result on that processor
kind; the benchmark prints which file it replaced and that file's date. A result file holds

* ``what``: one line, what was measured;
* ``command``: the command that measured it;
* ``processor``: ``model`` (``lscpu``'s model name), ``simd`` (the SIMD class: ``AMX``, ``AVX-512``,
  ``AVX2``, ``SSE``) and ``description`` (cores, clock, bf16);
* ``date``: the day of the measurement, ISO 8601 (``YYYY-MM-DD``);
* ``figures``: the output in order, each item a paragraph (a string) or a table
  (``{"columns": [...], "align": [...], "rows": [[...], ...]}``; ``align`` per column: ``"left"`` or
  ``"right"``).

``python -m singleshot6d.benchmarks.report`` turns the folder into ``docs/results.md``.
"""
from __future__ import annotations

import datetime
import json
import shlex
import sys
from pathlib import Path

REQUIRED_KEYS = ("what", "command", "processor", "date", "figures")


def add_option(parser) -> None:
    """The ``--results DIR`` option of every benchmark."""
    parser.add_argument("--results", type=Path, metavar="DIR",
                        help="also write the result as DIR/<benchmark>-<processor kind>.json (e.g. docs/results; "
                             "replaces this benchmark's earlier file for this processor kind there)")


class Printer:
    """Prints lines as a benchmark's output and keeps them for :func:`write`."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def __call__(self, text: str = "") -> None:
        print(text, flush=True)
        self.lines.extend(str(text).split("\n"))


def parse_markdown(lines: list[str]) -> list:
    """Markdown output lines → ``figures``: runs of ``|``-lines become tables (header, separator, rows),
    runs of other non-empty lines paragraphs."""
    figures, paragraph, table = [], [], []

    def flush() -> None:
        if paragraph:
            figures.append(" ".join(paragraph))
            paragraph.clear()
        if table:
            cells = [[c.strip() for c in line.strip().strip("|").split("|")] for line in table]
            align = ["right" if c.endswith(":") else "left" for c in cells[1]] if len(cells) > 1 else []
            figures.append({"columns": cells[0], "align": align, "rows": cells[2:]})
            table.clear()

    for line in lines:
        is_row = line.lstrip().startswith("|")
        if not line.strip() or is_row != bool(table):
            flush()
        if is_row:
            table.append(line)
        elif line.strip():
            paragraph.append(line.strip())
    flush()
    return figures


def file_name(benchmark: str, kind: str) -> str:
    """``<benchmark>-<kind>.json``, e.g. ``inference-avx2.json``."""
    return f"{benchmark}-{kind.lower()}.json"


def write(directory: Path | str | None, benchmark: str, what: str, lines: list[str],
          argv: list[str] | None = None, name: str | None = None) -> Path | None:
    """Write ``lines`` (a benchmark's Markdown output) as ``directory/<name>-<kind>.json``; nothing
    when ``directory`` is None. ``benchmark``: the module under ``singleshot6d.benchmarks``; ``argv``:
    its arguments (default ``sys.argv[1:]``), for ``command``; ``name``: the file's stem (default
    ``benchmark``: one file per benchmark and processor kind). Returns the file written."""
    if directory is None:
        return None
    from singleshot6d.core.hardware import cpu_info

    info = cpu_info()
    args = [a for a in (sys.argv[1:] if argv is None else argv)]
    if "--results" in args:  # the command that reproduces the figures, not where they were written
        i = args.index("--results")
        del args[i:i + 2]
    record = dict(
        what=what,
        command=shlex.join(["python", "-m", f"singleshot6d.benchmarks.{benchmark}", *args]),
        processor=dict(model=info.model_name, simd=info.kind, description=info.describe()),
        date=datetime.date.today().isoformat(),
        figures=parse_markdown(lines),
    )
    path = Path(directory) / file_name(name or benchmark, info.kind)
    if path.exists():
        old = json.loads(path.read_text())
        print(f"replacing {path} (measured {old.get('date', 'on an unknown date')})", flush=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=1, ensure_ascii=False) + "\n")
    print(f"wrote {path}", flush=True)
    return path


def read(path: Path | str) -> dict:
    """One result file, checked: a missing key or a malformed table is a one-line error naming the file."""
    path = Path(path)
    try:
        record = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    missing = [k for k in REQUIRED_KEYS if k not in record]
    if missing:
        raise ValueError(f"{path}: missing key(s) {', '.join(missing)}")
    for key in ("model", "simd"):
        if key not in record["processor"]:
            raise ValueError(f"{path}: processor has no {key!r}")
    for item in record["figures"]:
        if isinstance(item, dict):
            n = len(item["columns"])
            bad = [r for r in item["rows"] if len(r) != n]
            if bad or len(item.get("align", [])) != n:
                raise ValueError(f"{path}: a table of {n} columns has a row or alignment of another length")
    return record
