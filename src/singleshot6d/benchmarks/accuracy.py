"""Accuracy of the own-object CPU recipe on the held-out set, within its time budget.

``python -m singleshot6d.benchmarks.accuracy [--object kettle|spice_jar] [--budget-minutes M] [--root DIR] [--runs DIR]
[--ablation [VARIANT …]] [--dry-run] [-- extra overrides]``

1. makes the held-out set (:mod:`.heldout`) in ``--root`` (default ``data/heldout``) unless it is there;
2. trains the recipe on ``--object`` (default ``kettle``; :data:`RECIPE`, its placeholders filled in,
   ``trainer.budget_minutes=M``, the extra overrides last) with ``python train.py`` in a subprocess, one
   run directory per variant under ``--runs`` (default ``logs/accuracy/<time>``), the output in
   ``<variant>.log`` beside it;
3. reads each run's ``metrics.json``, ``test_summary.json`` and ``csv/metrics.csv`` and prints a
   markdown table: wall time, steps, test proj5, ADD < 0.1 d (ADD-S for a symmetric object such as the
   spice jar, as the run's evaluation reports it), IoU > 0.5, median 2D and rotation errors, and the
   processor (also written to ``<runs>/accuracy.md``).

``--ablation`` runs every variant of :data:`ABLATIONS` (named overrides on top of the recipe) one after
the other; ``--ablation recipe no_mesh_views`` only those (by :func:`slug`). ``--dry-run`` prints the commands only. The held-out set must not be used to tune the
recipe (docs/data.md, "The held-out benchmark set").
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from singleshot6d.benchmarks.results import add_option, write as write_result
from singleshot6d.benchmarks.heldout_material import HELDOUT_OBJECTS, heldout_object

#: The recipe's overrides (docs/training.md, "Your own object on a CPU"). Placeholders: ``{root}`` the held-out LINEMOD
#: root, ``{object}`` the object's folder, ``{obj_id}`` its BOP id, ``{symmetric}`` ``true`` for an object
#: evaluated with ADD-S, ``{camera}`` the set's camera.json.
RECIPE = [
    "experiment=custom_cpu",
    "object.name={object}",
    "object.obj_id={obj_id}",
    "object.symmetric={symmetric}",
    "data.root={root}",
    "data.camera={camera}",
]
#: The object measured unless ``--object`` names another: the one docs/results.md's measurements are of.
DEFAULT_OBJECT = "kettle"
#: Variants of ``--ablation``: a name and the overrides that turn one part of the recipe off.
ABLATIONS: dict[str, list[str]] = {
    "recipe": [],
    "no mesh views": ["data.mesh_views.mix=0"],
    "no pose-pretrained trunk": ["model.init_weights=null"],
    "demo input sizes (no wide multi-scale)": ["data.input_size=256", "data.train_sizes=[224,256,288]"],
    "no jitter (the demo's augmentation)": ["data/augment=none"],
}
DEFAULT_ROOT = Path("data") / "heldout"
#: The add10 column's metric when the runs report none or both of ADD and ADD-S.
ADD_EITHER = "ADD(-S)"
DEFAULT_BUDGET_MINUTES = 30.0
#: The repository root (an editable install from a clone), where train.py and eval.py are.
REPOSITORY = Path(__file__).resolve().parents[3]


@dataclass
class RunResult:
    """One variant's run: its ``name``, ``run_dir``, the ``wall_s`` of the subprocess, its ``returncode``
    and what :func:`read_run` found (empty when the run wrote nothing)."""

    name: str
    run_dir: Path
    wall_s: float
    returncode: int
    metrics: dict = field(default_factory=dict)


def recipe_overrides(root: Path, budget_minutes: float, run_dir: Path, extra: list[str] = (),
                     recipe: list[str] | None = None, object_name: str = DEFAULT_OBJECT) -> list[str]:
    """The overrides of one run: ``recipe`` (default :data:`RECIPE`) with its placeholders filled in for
    the object ``object_name`` of the held-out set in ``root``, the budget, the run directory, then ``extra``."""
    root = Path(root).resolve()
    obj = heldout_object(object_name)
    values = {"root": str(root), "object": obj.name, "obj_id": obj.obj_id,
              "symmetric": str(obj.symmetric).lower(), "camera": str(root / "camera.json")}
    filled = [o.format(**values) for o in (RECIPE if recipe is None else recipe)]
    return [*filled, f"trainer.budget_minutes={budget_minutes:g}", f"hydra.run.dir={Path(run_dir).resolve()}", *extra]


def entry_command(task: str, overrides: list[str]) -> list[str]:
    """``python <task>.py OVERRIDES`` for ``task`` ``train`` or ``eval`` (the repository's script, else
    the same entry point by ``-c``)."""
    script = REPOSITORY / f"{task}.py"
    if script.is_file():
        return [sys.executable, str(script), *overrides]
    return [sys.executable, "-c", f"from singleshot6d.cli import {task}_main; {task}_main()", *overrides]


def train_command(overrides: list[str]) -> list[str]:
    """``python train.py OVERRIDES``."""
    return entry_command("train", overrides)


def run_variant(name: str, command: list[str], run_dir: Path, log_file: Path) -> RunResult:
    """Run one training command (output into ``log_file``), timed, and read its run directory."""
    log_file.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with open(log_file, "w") as log:
        proc = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT)
    wall = time.perf_counter() - start
    return RunResult(name, run_dir, wall, proc.returncode, read_run(run_dir))


def read_run(run_dir: Path) -> dict:
    """What a training run directory says (absent values left out): ``proj5``, ``add10``, ``iou50`` (test,
    %), ``median_px`` and ``median_deg`` (the test's median 2D projection and rotation errors, mean over
    objects), ``add_metric`` (``ADD`` or ``ADD-S``, as the test evaluated the objects; ``ADD(-S)`` when
    they differ), ``steps`` (the largest ``step`` in ``csv/metrics.csv``) and ``best_checkpoint``."""
    run_dir = Path(run_dir)
    out: dict = {}
    metrics_file = run_dir / "metrics.json"
    if metrics_file.is_file():
        metrics = json.loads(metrics_file.read_text())
        for key in ("proj5", "add10", "iou50"):
            if _finite(metrics.get(f"test/{key}")):
                out[key] = float(metrics[f"test/{key}"])
        if metrics.get("best_checkpoint"):
            out["best_checkpoint"] = metrics["best_checkpoint"]
    summary_file = run_dir / "test_summary.json"
    if summary_file.is_file():
        objects = json.loads(summary_file.read_text()).get("poses", {}).get("objects", {}).values()
        for key, name in (("proj_err_median_px", "median_px"), ("rot_err_median_deg", "median_deg")):
            values = [o[key] for o in objects if _finite(o.get(key))]
            if values:
                out[name] = sum(values) / len(values)
        add_metrics = {o["add_metric"] for o in objects if o.get("add_metric")}
        if add_metrics:
            out["add_metric"] = add_metrics.pop() if len(add_metrics) == 1 else ADD_EITHER
    steps = _max_step(run_dir / "csv" / "metrics.csv")
    if steps is not None:
        out["steps"] = steps
    return out


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def _max_step(path: Path) -> int | None:
    if not path.is_file():
        return None
    with open(path, newline="") as f:
        steps = [int(float(row["step"])) for row in csv.DictReader(f) if row.get("step")]
    return max(steps) if steps else None


def format_duration(seconds: float) -> str:
    """``12 min 05 s`` (``45 s`` under a minute)."""
    minutes, secs = divmod(int(round(seconds)), 60)
    return f"{minutes} min {secs:02d} s" if minutes else f"{secs} s"


def format_table(results: list[RunResult], processor: str) -> str:
    """The markdown table of the runs (``n/a`` where a run wrote no such value, ``failed (exit N)``
    after the name of a run whose command failed). The add10 column names the metric the runs report
    (``ADD`` or ``ADD-S``; ``ADD(-S)`` when they report none or several)."""
    metrics = {r.metrics["add_metric"] for r in results if "add_metric" in r.metrics}
    add = metrics.pop() if len(metrics) == 1 else ADD_EITHER
    head = (f"| run | wall time | steps | test proj5 | add10 ({add} < 0.1 d) | iou50 | median 2D error "
            "| median rotation error | processor |")
    rows = [head, "|---|---:|---:|---:|---:|---:|---:|---:|---|"]

    def pct(key, m):
        return f"{m[key]:.1f} %" if key in m else "n/a"

    for r in results:
        m = r.metrics
        name = r.name if r.returncode == 0 else f"{r.name} (failed: exit {r.returncode})"
        rows.append(" | ".join([
            f"| {name}", format_duration(r.wall_s), f"{m['steps']:,}" if "steps" in m else "n/a",
            pct("proj5", m), pct("add10", m), pct("iou50", m),
            f"{m['median_px']:.1f} px" if "median_px" in m else "n/a",
            f"{m['median_deg']:.1f}°" if "median_deg" in m else "n/a", f"{processor} |",
        ]))
    return "\n".join(rows)


def slug(name: str) -> str:
    """A folder name for a variant: ``no mesh views`` → ``no_mesh_views``."""
    return re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_").lower() or "run"


def split_extra(argv: list[str] | None) -> tuple[list[str], list[str]]:
    """``argv`` (default the command line's) split at ``--``: the options, then the overrides after it."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--" not in argv:
        return argv, []
    cut = argv.index("--")
    return argv[:cut], argv[cut + 1 :]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The options; everything after ``--`` lands in ``.extra`` (overrides for every run)."""
    argv, extra = split_extra(argv)
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.benchmarks.accuracy",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--object", default=DEFAULT_OBJECT, choices=list(HELDOUT_OBJECTS),
                        help="the held-out object to train and test on (the spice jar is scored with ADD-S)")
    parser.add_argument("--budget-minutes", type=float, default=DEFAULT_BUDGET_MINUTES,
                        help="trainer.budget_minutes of every run (the recipe plans its schedule to fit)")
    parser.add_argument("--root", type=Path, default=DEFAULT_ROOT,
                        help="the held-out set (made there when missing; python -m singleshot6d.benchmarks.heldout)")
    parser.add_argument("--runs", type=Path, default=None, help="where the run directories go (default logs/accuracy/<time>)")
    parser.add_argument("--ablation", nargs="*", default=None, metavar="VARIANT",
                        help=f"run every variant ({', '.join(map(slug, ABLATIONS))}), or the ones named")
    parser.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    add_option(parser)
    args = parser.parse_args(argv)
    if not args.budget_minutes > 0:
        parser.error(f"--budget-minutes must be positive, got {args.budget_minutes}")
    unknown = sorted(set(args.ablation or ()) - set(map(slug, ABLATIONS)))
    if unknown:
        parser.error(f"unknown variant(s) {', '.join(unknown)}; known: {', '.join(map(slug, ABLATIONS))}")
    args.extra = extra
    return args


def object_label(name: str) -> str:
    """`` (spice_jar, ADD-S)``: the object and its ADD metric, for a result's title."""
    return f" ({name}, {'ADD-S' if heldout_object(name).symmetric else 'ADD'})"


def result_name(object_name: str, ablation: bool) -> str:
    """The result file's stem: ``accuracy`` or ``accuracy_ablation`` for :data:`DEFAULT_OBJECT`, with
    ``_<object>`` appended for another object (each object's result in its own file)."""
    stem = "accuracy_ablation" if ablation else "accuracy"
    return stem if object_name == DEFAULT_OBJECT else f"{stem}_{object_name}"


def variants(ablation: list[str] | None) -> list[tuple[str, list[str]]]:
    """``[(name, overrides)]``: the recipe alone (None), every entry of :data:`ABLATIONS` (an empty
    list) or those whose :func:`slug` is listed."""
    if ablation is None:
        return [("recipe", [])]
    return [(name, o) for name, o in ABLATIONS.items() if not ablation or slug(name) in ablation]


def main(argv: list[str] | None = None) -> list[RunResult]:
    args = parse_args(argv)
    runs = args.runs or Path("logs") / "accuracy" / time.strftime("%Y-%m-%d_%H-%M-%S")
    plan = []
    for name, overrides in variants(args.ablation):
        run_dir = runs / slug(name)
        command = train_command(recipe_overrides(args.root, args.budget_minutes, run_dir, [*overrides, *args.extra],
                                                 object_name=args.object))
        plan.append((name, command, run_dir))
    if args.dry_run:
        for name, command, _ in plan:
            print(f"# {name}\n{subprocess.list2cmdline(command)}")
        return []
    from singleshot6d.benchmarks.heldout import ensure_heldout
    from singleshot6d.core.hardware import cpu_info

    ensure_heldout(args.root)
    results = []
    for name, command, run_dir in plan:
        print(f"training {name!r} on the {args.object} ({args.budget_minutes:g} min budget) → {run_dir}", flush=True)
        result = run_variant(name, command, run_dir, runs / f"{slug(name)}.log")
        if result.returncode != 0:
            print(f"  {name!r} failed (exit {result.returncode}); its output: {runs / f'{slug(name)}.log'}", flush=True)
        results.append(result)
    table = format_table(results, cpu_info().describe())
    print(table)
    (runs / "accuracy.md").write_text(table + "\n")
    write_result(args.results, "accuracy", f"The own-object CPU recipe on the held-out set{object_label(args.object)}, "
                 f"{args.budget_minutes:g}-minute budget", table.split("\n"), argv,
                 name=result_name(args.object, args.ablation is not None))
    return results


if __name__ == "__main__":
    main()
