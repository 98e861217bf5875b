"""What a longer user budget or a longer pretraining buys: the held-out benchmark as a learning curve.

``python -m singleshot6d.benchmarks.learning_curve run --trunk FILE --trunk-hours H [--budget-minutes 30]
[--seed 0] [--object kettle] [--root DIR] [--points FILE] [-- extra overrides]`` trains the own-object
recipe of :mod:`.accuracy` once (``model.init_weights=FILE seed=S``; ``--trunk none`` from scratch,
hours 0) and appends the point to the points file (default :data:`POINTS`): the trunk's file (as
given, the working directory's prefix left out), its SHA-256, its pretraining hours and the commit it
was read at, the budget, the seed, the object, the test metrics, the steps, the wall time, the
processor, the date and the exact command. Each point is kept as soon as its run ends, so a restarted
machine loses one run at most; a point already in the file (same trunk, hours, budget, seed and
object) is refused.

``table`` prints the points as a markdown table; ``plot [--out PNG]`` draws proj5 and the median 2D
error against the user's budget (the points of the most pretrained trunk) and against the pretraining
(the points at :data:`REFERENCE_BUDGET` minutes), each with its fitted trend (:func:`fit_logistic`,
:func:`fit_power`) and the budget or pretraining at which the trend reaches 50 % and 90 % proj5
(:func:`crossing`): an extrapolation of few points, which the table beside the plot states as such.
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from singleshot6d.benchmarks import accuracy
from singleshot6d.benchmarks.heldout import HeldoutSettings
from singleshot6d.benchmarks.trunk import Start

#: The points of the project's curve (committed with the docs).
POINTS = accuracy.REPOSITORY / "docs" / "learning_curve.json"
#: The format of the points file.
POINTS_FORMAT = "singleshot6d-learning-curve/1"
#: The user budget (minutes) of the curve against the pretraining.
REFERENCE_BUDGET = 30.0
#: The proj5 levels whose budget and pretraining the trends are read at (fractions).
LEVELS = (0.5, 0.9)
#: The metrics a point keeps (:func:`singleshot6d.benchmarks.accuracy.read_run`'s keys).
POINT_METRICS = ("proj5", "add10", "add_metric", "iou50", "median_px", "median_deg", "steps")


@dataclass(frozen=True)
class Trunk:
    """The start weights of a point: ``file`` (None: from scratch) and its pretraining ``hours``."""

    file: Path | None
    hours: float

    def override(self) -> str:
        """``model.init_weights=…`` of the recipe's run."""
        return f"model.init_weights={self.file if self.file else 'null'}"

    def record(self) -> dict:
        """The point's ``trunk``: the file as given, its SHA-256, the hours and the commit
        (:meth:`singleshot6d.benchmarks.trunk.Start.record`); file and SHA-256 None from scratch."""
        if self.file is None:
            return {"file": None, "sha256": None, "hours": 0.0}
        return Start(self.file, self.hours).record()


def read_points(path: Path) -> dict:
    """The points file ``path`` (an empty one when there is none yet)."""
    if not path.is_file():
        return {"format": POINTS_FORMAT, "points": []}
    points = json.loads(path.read_text())
    if points.get("format") != POINTS_FORMAT:
        raise ValueError(f"{path}: not a learning-curve file of this version "
                         f"({points.get('format')!r}, expected {POINTS_FORMAT!r})")
    return points


def point_key(point: dict) -> tuple:
    """What makes a point itself: the trunk's SHA-256 and hours, the budget, the seed, the object."""
    return (point["trunk"]["sha256"], point["trunk"]["hours"], point["budget_minutes"], point["seed"],
            point["object"])


def add_point(points: dict, point: dict, path: Path) -> dict:
    """``points`` with ``point`` appended (an equal :func:`point_key` is refused, naming ``path``)."""
    if any(point_key(p) == point_key(point) for p in points["points"]):
        raise ValueError(f"{path}: already holds the point {point_key(point)[1:]} "
                         f"(trunk hours, budget, seed, object); another seed makes another point")
    return {**points, "points": [*points["points"], point]}


def logit(p: np.ndarray, n: int) -> np.ndarray:
    """log(p / (1 − p)) of the fractions ``p``, each clipped to [0.5/n, 1 − 0.5/n] (``n`` images: 0 of
    n and n of n stay finite)."""
    q = np.clip(np.asarray(p, dtype=float), 0.5 / n, 1 - 0.5 / n)
    return np.log(q / (1 - q))


def fit_logistic(x: np.ndarray, p: np.ndarray, n: int) -> tuple[float, float]:
    """``(a, b)`` of the trend p = 1 / (1 + exp(−(a + b ln x))): least squares on :func:`logit` (``x`` > 0,
    minutes or hours; ``p`` fractions of ``n`` images). Needs two distinct ``x``."""
    x, p = np.asarray(x, dtype=float), np.asarray(p, dtype=float)
    if len(np.unique(x)) < 2 or np.any(x <= 0):
        raise ValueError(f"a trend needs points at two positive x at least, got x = {x.tolist()}")
    b, a = np.polyfit(np.log(x), logit(p, n), 1)
    return float(a), float(b)


def fit_power(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """``(c, k)`` of the trend y = c · x^k: least squares on log y against log x (``x``, ``y`` > 0)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if len(np.unique(x)) < 2 or np.any(x <= 0) or np.any(y <= 0):
        raise ValueError(f"a trend needs positive points at two x at least, got x = {x.tolist()}, y = {y.tolist()}")
    k, log_c = np.polyfit(np.log(x), np.log(y), 1)
    return float(math.exp(log_c)), float(k)


def crossing(a: float, b: float, level: float) -> float:
    """The x at which the logistic trend (:func:`fit_logistic`) reaches ``level`` (a fraction); inf
    when the trend does not rise."""
    if b <= 0:
        return math.inf
    return math.exp((math.log(level / (1 - level)) - a) / b)


def series(points: list[dict], against: str, object_name: str) -> tuple[list[dict], str]:
    """The points of one curve of the object ``object_name`` and its x key: ``budget`` — the points of
    the most pretrained trunk, x the budget in minutes; ``pretraining`` — the points at
    :data:`REFERENCE_BUDGET`, x the trunk's hours."""
    points = [p for p in points if p["object"] == object_name]
    if against == "budget":
        top = max((p["trunk"]["hours"] for p in points), default=0.0)
        return [p for p in points if p["trunk"]["hours"] == top], "budget_minutes"
    return [p for p in points if p["budget_minutes"] == REFERENCE_BUDGET], "hours"


def x_of(point: dict, key: str) -> float:
    """The x of a point on the curve whose x key is ``key`` (:func:`series`)."""
    return point["trunk"]["hours"] if key == "hours" else point["budget_minutes"]


def trends(points: list[dict], object_name: str) -> list[dict]:
    """Per curve of the object ``object_name`` (``budget``, ``pretraining``): the fitted trends and where
    proj5 reaches :data:`LEVELS` (``None`` where the curve has too few points with x > 0)."""
    out = []
    for against in ("budget", "pretraining"):
        chosen, key = series(points, against, object_name)
        chosen = [p for p in chosen if x_of(p, key) > 0 and "proj5" in p["metrics"]]
        entry = {"against": against, "points": len(chosen), "logistic": None, "power": None, "levels": {}}
        if len({x_of(p, key) for p in chosen}) >= 2:
            x = [x_of(p, key) for p in chosen]
            n = min(p.get("test_images") or HeldoutSettings().num_test for p in chosen)
            a, b = fit_logistic(x, [p["metrics"]["proj5"] / 100 for p in chosen], n)
            entry["logistic"] = (a, b)
            entry["levels"] = {level: crossing(a, b, level) for level in LEVELS}
            errors = [(xi, p["metrics"]["median_px"]) for xi, p in zip(x, chosen) if p["metrics"].get("median_px")]
            if len({xi for xi, _ in errors}) >= 2:
                entry["power"] = fit_power(*zip(*errors))
        out.append(entry)
    return out


def format_table(points: list[dict]) -> str:
    """The points as a markdown table, ordered by object, trunk hours, budget and seed, then each
    object's trends."""
    rows = ["| trunk (pretraining) | budget | seed | object | steps | proj5 | ADD(-S) < 0.1 d | IoU > 0.5 "
            "| median 2D error | median rotation error | processor | date |",
            "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---|---|"]
    for p in sorted(points, key=lambda p: (p["object"], p["trunk"]["hours"], p["budget_minutes"], p["seed"])):
        m, t = p["metrics"], p["trunk"]
        cells = [f"{Path(t['file']).name} ({t['hours']:.2f} h)" if t["file"] else "none (from scratch)",
                 f"{p['budget_minutes']:g} min", str(p["seed"]), p["object"],
                 f"{m['steps']:,}" if "steps" in m else "n/a",
                 *(f"{m[k]:.1f} %" if k in m else "n/a" for k in ("proj5", "add10", "iou50")),
                 f"{m['median_px']:.1f} px" if "median_px" in m else "n/a",
                 f"{m['median_deg']:.1f}°" if "median_deg" in m else "n/a", p["processor"], p["date"]]
        rows.append("| " + " | ".join(cells) + " |")
    lines = ["\n".join(rows), ""]
    for object_name, t in ((o, t) for o in sorted({p["object"] for p in points}) for t in trends(points, o)):
        unit = "min of budget" if t["against"] == "budget" else "h of pretraining"
        if t["logistic"] is None:
            lines.append(f"* {object_name}, against the {t['against']}: {t['points']} point(s) with x > 0, "
                         "no trend yet")
            continue
        reach = ", ".join(f"{level:.0%} at {x:,.0f} {unit}" if math.isfinite(x) else f"{level:.0%} never"
                          for level, x in t["levels"].items())
        power = f"; median 2D error ∝ x^{t['power'][1]:.2f}" if t["power"] else ""
        lines.append(f"* {object_name}, against the {t['against']} ({t['points']} points, fitted logistic in ln x): "
                     f"proj5 {reach} (extrapolated){power}")
    return "\n".join(lines)


def plot(points: list[dict], out: Path, object_name: str = accuracy.DEFAULT_OBJECT) -> Path:
    """proj5 (%) and the median 2D error (px) of the object ``object_name`` against the budget and the
    pretraining, each with its fitted trend and the 50 % / 90 % levels; PNG ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    for col, (against, fitted) in enumerate(zip(("budget", "pretraining"), trends(points, object_name))):
        chosen, key = series(points, against, object_name)
        x = np.array([x_of(p, key) for p in chosen], dtype=float)
        proj5 = np.array([p["metrics"].get("proj5", math.nan) for p in chosen])
        median = np.array([p["metrics"].get("median_px", math.nan) for p in chosen])
        label = "user budget (min, 2 CPU cores)" if against == "budget" else "trunk pretraining (h, 2 CPU cores)"
        shown = np.where(x > 0, x, 0.1 if against == "pretraining" else 1.0)  # from scratch at the axis' left
        acc, err = axes[0, col], axes[1, col]
        acc.plot(shown, proj5, "o", color="C0", label="runs")
        err.plot(shown, median, "o", color="C2", label="runs")
        for ax, ys in ((acc, proj5), (err, median)):
            for xi, yi in zip(shown[x == 0], ys[x == 0]):
                ax.annotate("from scratch", (xi, yi), fontsize=8, xytext=(4, -10), textcoords="offset points")
        if len(x):
            grid = np.geomspace(max(shown.min(), 1e-2) * 0.8, max(shown.max() * 8, 1.0), 200)
            if fitted["logistic"]:
                a, b = fitted["logistic"]
                acc.plot(grid, 100 / (1 + np.exp(-(a + b * np.log(grid)))), "--", color="C0", label="fitted trend")
                for level, at in fitted["levels"].items():
                    acc.axhline(100 * level, color="grey", lw=0.6, ls=":")
                    if math.isfinite(at):
                        acc.annotate(f"{level:.0%}: {at:,.0f}", (min(at, grid[-1]), 100 * level), fontsize=8,
                                     xytext=(3, 3), textcoords="offset points")
            if fitted["power"]:
                c, k = fitted["power"]
                err.plot(grid, c * grid ** k, "--", color="C2", label=f"fitted trend (∝ x^{k:.2f})")
        top = max((p["trunk"]["hours"] for p in chosen), default=0.0)
        title = object_name + (f", the most pretrained trunk ({top:.2f} h)" if against == "budget"
                               else f", {REFERENCE_BUDGET:g}-minute user budget")
        acc.set(xscale="log", ylim=(0, 100), xlabel=label, ylabel="test proj5 (%)", title=title)
        err.set(xscale="log", yscale="log", xlabel=label, ylabel="median 2D error (px, 640×480)")
        acc.legend(fontsize=8, loc="upper left")
        err.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def run_point(trunk: Trunk, record: dict, budget: float, seed: int, object_name: str, root: Path, runs: Path,
              extra: list[str]) -> dict:
    """Train and test the recipe once (:mod:`.accuracy`) from ``trunk`` (``record``: its
    :meth:`Trunk.record`); the point to keep (module doc)."""
    from singleshot6d.benchmarks.heldout import ensure_heldout
    from singleshot6d.core.hardware import cpu_info

    ensure_heldout(root)
    name = f"{Path(record['file'] or 'scratch').stem}_{trunk.hours:g}h_{budget:g}min_seed{seed}"
    run_dir = runs / f"{time.strftime('%Y-%m-%d_%H-%M-%S')}_{name}"
    overrides = accuracy.recipe_overrides(root, budget, run_dir, [trunk.override(), f"seed={seed}", *extra],
                                          object_name=object_name)
    command = accuracy.train_command(overrides)
    print(f"training {name} on the {object_name} → {run_dir}", flush=True)
    output = run_dir.parent / f"{run_dir.name}.log"
    result = accuracy.run_variant(name, command, run_dir, output)
    if result.returncode != 0 or "proj5" not in result.metrics:
        raise RuntimeError(f"{name}: the run failed (exit {result.returncode}) or tested nothing; its output: {output}")
    test_list = root / object_name / "test.txt"
    return {"trunk": record, "budget_minutes": budget, "seed": seed, "object": object_name,
            "metrics": {k: result.metrics[k] for k in POINT_METRICS if k in result.metrics},
            "test_images": len(test_list.read_text().split()) if test_list.is_file() else None,
            "wall_s": round(result.wall_s), "processor": cpu_info().describe(), "date": time.strftime("%Y-%m-%d"),
            "command": "python train.py " + subprocess.list2cmdline(overrides)}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The options; after ``--``, overrides for the run (``.extra``)."""
    argv, extra = accuracy.split_extra(argv)
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.benchmarks.learning_curve",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--points", type=Path, default=POINTS, help=f"the points file (default {POINTS})")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="train and test one point, keep it")
    run.add_argument("--trunk", required=True, help="the start weights (.pt), or none: from scratch")
    run.add_argument("--trunk-hours", type=float, help="the trunk's pretraining hours (none: 0)")
    run.add_argument("--budget-minutes", type=float, default=REFERENCE_BUDGET, help="the user's budget")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--object", default=accuracy.DEFAULT_OBJECT, choices=list(accuracy.HELDOUT_OBJECTS))
    run.add_argument("--root", type=Path, default=accuracy.DEFAULT_ROOT, help="the held-out set")
    run.add_argument("--runs", type=Path, default=Path("logs") / "learning_curve", help="where the runs go")
    sub.add_parser("table", help="print the points and the trends")
    drawing = sub.add_parser("plot", help="draw the curves")
    drawing.add_argument("--out", type=Path, default=accuracy.REPOSITORY / "docs" / "images" / "learning_curve.png")
    drawing.add_argument("--object", default=accuracy.DEFAULT_OBJECT, choices=list(accuracy.HELDOUT_OBJECTS))
    args = parser.parse_args(argv)
    if args.command == "run":
        if (args.trunk == "none") != (args.trunk_hours is None):
            parser.error("--trunk FILE needs --trunk-hours H (its pretraining); --trunk none takes none")
        if not args.budget_minutes > 0:
            parser.error(f"--budget-minutes must be positive, got {args.budget_minutes}")
    args.extra = extra
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    points = read_points(args.points)
    if args.command == "run":
        trunk = Trunk(None, 0.0) if args.trunk == "none" else Trunk(Path(args.trunk), args.trunk_hours)
        record = trunk.record()
        probe = {"trunk": record, "budget_minutes": args.budget_minutes, "seed": args.seed, "object": args.object}
        add_point(points, probe, args.points)  # refused before the run, not after it
        point = run_point(trunk, record, args.budget_minutes, args.seed, args.object, args.root, args.runs,
                          args.extra)
        args.points.parent.mkdir(parents=True, exist_ok=True)
        args.points.write_text(json.dumps(add_point(read_points(args.points), point, args.points), indent=1))
        print(f"kept the point in {args.points}", flush=True)
    elif args.command == "table":
        print(format_table(points["points"]))
    else:
        print(f"wrote {plot(points['points'], args.out, args.object)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
