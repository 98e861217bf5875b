"""The long pose pretraining of the packaged trunk, run in chunks that each end in a kept checkpoint.

``python -m singleshot6d.benchmarks.trunk next [--minutes 120] [--cooldown] [OVERRIDES…]`` runs the
next chunk: ::

    python train.py experiment=<experiment> data.synthetic.seed=<k> data.synthetic.camera=<camera k> \\
        trainer.budget_minutes=<minutes> [model.init_weights=<chunk k-1> loss.pretrain_epochs=0] \\
        [optim=adam_cosine] [OVERRIDES…] hydra.run.dir=logs/trunk/chunk_<k>_<time>

(OVERRIDES: more ``train.py`` overrides, e.g. ``data.loader.num_workers=4``; recorded in the command.)

A chunk folder holds one pretraining: its experiment (``--experiment`` of its first chunk, default
:data:`EXPERIMENT`; ``trunk_long`` for a log that names none) and where it started (``--from FILE
--from-hours H`` of its first chunk: a trained trunk and its training hours, recorded in the log
with the file's SHA-256; from scratch without). Chunk k renders its own frames of the 223 objects
(data seed k) through its own camera (:data:`CAMERAS`, taken in turn), starts from the weights chunk
k−1 ended with (the first from ``--from`` or scratch), trains at the constant learning rate of
``optim=adam_constant`` (``trunk_continue``: AdamW) so that any number of chunks continue one
schedule, and ``--cooldown`` makes a chunk the last: its cosine decay ends the schedule. When the
chunk's run has ended, its last weights are kept in the chunk folder (``chunk_<k>.pt``, float16, the
whole network) and ``log.json`` gets the chunk: the exact command, the commit, the processor, the
start and end, the steps and every validation. A chunk cut off
before it ends writes nothing there: the next ``next`` runs it again from chunk k−1, so a restarted
machine loses that chunk at most.

``status`` prints the chunks; ``plot`` draws the validation curve against the cumulative training
hours (``--out``, default ``docs/images/trunk_curve.png``); ``ship`` writes the last chunk's trunk as
the packaged ``pretrained`` trunk (:func:`singleshot6d.model.pretrained.save_trunk`) with its
provenance beside it (``trunk_w0.25.json``: every chunk's command, processor and validations); when
the file it replaces is the folder's start trunk, that is first copied into the folder
(:data:`START_COPY`) and the log names the copy.

The chunk folders (default :data:`CHUNK_DIR`, ``--dir``; the pretraining from scratch of
``experiment=trunk_long`` is in :data:`SCRATCH_DIR`) are inside the source tree so that the kept
checkpoints are committed with the code; the wheel leaves them out. Times are wall-clock hours of
training (the data rendering not counted: the chunk's training time is its budget's, read from its
checkpoint), spread evenly over the chunk's steps and counted from the start trunk's hours.
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from singleshot6d.benchmarks.accuracy import REPOSITORY, entry_command
from singleshot6d.core.hardware import cpu_info
from singleshot6d.data.linemod import scaled_camera
from singleshot6d.model.files import read_torch_file
from singleshot6d.model.pretrained import PACKAGED_DIR, save_trunk

#: Network width of the trunk (``model/cpu.yaml``).
WIDTH = 0.25
#: Where the kept chunks of the pretraining that continues a trained trunk and their log are
#: (committed with the code; not in the wheel).
CHUNK_DIR = PACKAGED_DIR / f"trunk_w{WIDTH:g}.continued"
#: The kept chunks of the pretraining from scratch (``experiment=trunk_long``).
SCRATCH_DIR = PACKAGED_DIR / f"trunk_w{WIDTH:g}.chunks"
#: The experiment of a new chunk folder's chunks (``--experiment``).
EXPERIMENT = "trunk_continue"
#: The experiment of a chunk log that names none (the logs written before logs named it).
LOG_DEFAULT_EXPERIMENT = "trunk_long"
#: Format of ``log.json``.
LOG_FORMAT = "singleshot6d-trunk-chunks/1"
#: The rendered images' size (width, height) px (``experiment=trunk_long``).
IMAGE_SIZE = (320, 240)
#: The chunks' cameras, taken in turn: (focal length factor, principal point shift x, y in px of
#: :data:`IMAGE_SIZE`) relative to LINEMOD's camera scaled to that size. The focal lengths 0.7–1.4×
#: are those of phone main cameras and LINEMOD's Kinect; they change the perspective of near objects.
CAMERAS = ((1.0, 0.0, 0.0), (0.7, 6.0, -4.0), (1.4, -5.0, 3.0), (0.85, -3.0, -5.0), (1.2, 4.0, 5.0))
#: A chunk folder's copy of its start trunk, made when ``ship`` replaces the packaged file it started from.
START_COPY = "start.pt"
#: Validation metrics kept in the log and drawn by ``plot`` (``val/`` keys of the run's metrics.csv).
CURVE_METRICS = ("proj5", "proj_auc", "proj_err_median_px", "iou50")


@dataclass(frozen=True)
class ChunkPlan:
    """What chunk ``index`` (1-based) runs: its ``overrides`` of ``python train.py`` and ``run_dir``."""

    index: int
    overrides: tuple[str, ...]
    run_dir: Path
    init_weights: str | None
    camera: tuple[float, float, float, float]


@dataclass(frozen=True)
class Start:
    """A trained trunk ``file`` and its ``hours`` of training: where a chunk folder's pretraining (or
    a learning-curve point, :mod:`.learning_curve`) starts."""

    file: Path
    hours: float

    def record(self) -> dict:
        """The log's ``start``: the file as given, its SHA-256 and hours, the commit it was read at."""
        if not self.file.is_file():
            raise FileNotFoundError(f"{self.file}: no such file (a trunk or a kept chunk, .pt)")
        return {"file": _relative(str(self.file)), "sha256": file_sha256(self.file),
                "hours": self.hours, "commit": git_commit()}


def chunk_camera(index: int) -> tuple[float, float, float, float]:
    """``[fx, fy, cx, cy]`` px of chunk ``index`` (1-based, :data:`CAMERAS` in turn)."""
    factor, dx, dy = CAMERAS[(index - 1) % len(CAMERAS)]
    K = scaled_camera(IMAGE_SIZE)
    return (round(K[0, 0] * factor, 2), round(K[1, 1] * factor, 2), round(K[0, 2] + dx, 2), round(K[1, 2] + dy, 2))


def read_log(folder: Path) -> dict:
    """The chunk log of ``folder`` (an empty one when there is none yet: no experiment, no start)."""
    path = folder / "log.json"
    if not path.is_file():
        return {"format": LOG_FORMAT, "width": WIDTH, "chunks": []}
    log = json.loads(path.read_text())
    if log.get("format") != LOG_FORMAT:
        raise ValueError(f"{path}: not a chunk log of this version ({log.get('format')!r}, expected {LOG_FORMAT!r})")
    return log


def write_log(folder: Path, log: dict) -> None:
    """Write ``log`` as ``folder``'s ``log.json``."""
    (folder / "log.json").write_text(json.dumps(log, indent=1))


def file_sha256(path: Path) -> str:
    """The SHA-256 of the file at ``path`` (hex)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def log_experiment(log: dict) -> str:
    """The experiment of the chunks in ``log``."""
    return log.get("experiment") or LOG_DEFAULT_EXPERIMENT


def begin_log(folder: Path, log: dict, experiment: str | None, start: Start | None) -> dict:
    """``log`` with its pretraining's experiment and start: set for a folder without chunks (the
    defaults :data:`EXPERIMENT` and from scratch), checked against the log's for the next ones."""
    if not log["chunks"]:
        return {**log, "experiment": experiment or EXPERIMENT, "start": start.record() if start else None}
    if start is not None:
        raise ValueError(f"{folder}: --from names the first chunk's start; chunk {len(log['chunks']) + 1} "
                         f"continues chunk {log['chunks'][-1]['index']}")
    if experiment is not None and experiment != log_experiment(log):
        raise ValueError(f"{folder}: its chunks are experiment={log_experiment(log)}, not {experiment} "
                         f"(a new pretraining goes into another --dir)")
    return log


def plan_chunk(folder: Path, log: dict, minutes: float, cooldown: bool, log_dir: Path,
               extra: tuple[str, ...] = ()) -> ChunkPlan:
    """The next chunk after those in ``log``: experiment, seed, camera, start weights (the last kept
    chunk; the log's start for the first), budget, then the ``extra`` overrides."""
    index = len(log["chunks"]) + 1
    camera = chunk_camera(index)
    overrides = [f"experiment={log_experiment(log)}", f"data.synthetic.seed={index}",
                 "data.synthetic.camera=[" + ",".join(f"{v:g}" for v in camera) + "]",
                 f"trainer.budget_minutes={minutes:g}"]
    init = (log.get("start") or {}).get("file")
    if log["chunks"]:
        last = log["chunks"][-1]
        if last.get("cooldown"):
            raise ValueError(f"{folder}: chunk {last['index']} cooled the schedule down; it is the last "
                             f"(ship it with `python -m singleshot6d.benchmarks.trunk ship`)")
        init = str(folder / last["file"])
    if init is not None:
        overrides += [f"model.init_weights={init}", "loss.pretrain_epochs=0"]
    if cooldown:
        overrides.append("optim=adam_cosine")
    overrides += list(extra)
    run_dir = log_dir / "trunk" / f"chunk_{index:02d}_{time.strftime('%Y-%m-%d_%H-%M-%S')}"
    overrides.append(f"hydra.run.dir={run_dir}")
    return ChunkPlan(index, tuple(overrides), run_dir, init, camera)


def validations(metrics_csv: Path) -> list[dict]:
    """The validation rows of a run's ``csv/metrics.csv``: ``step``, ``epoch`` and :data:`CURVE_METRICS`."""
    rows = []
    with open(metrics_csv, newline="") as f:
        for row in csv.DictReader(f):
            if row.get("val/proj5"):
                rows.append({"step": int(float(row["step"])), "epoch": int(float(row["epoch"])),
                             **{k: float(row[f"val/{k}"]) for k in CURVE_METRICS if row.get(f"val/{k}")}})
    return rows


def keep_weights(ckpt: Path, out: Path) -> dict:
    """Write the network tensors of the Lightning checkpoint ``ckpt`` (the head too) to ``out`` as
    float16; returns ``{"steps": global step, "train_hours": the budget's training time (h) or None,
    "bytes": size of out, "sha256": of out}``."""
    blob = read_torch_file(ckpt)
    net = {k[len("net."):]: (v.half() if v.is_floating_point() else v)
           for k, v in blob["state_dict"].items() if k.startswith("net.")}
    if out.exists():
        raise FileExistsError(f"{out} exists; a kept chunk is never overwritten")
    torch.save(net, out)
    budget = next((v for k, v in blob.get("callbacks", {}).items() if "TimeBudget" in str(k)), None) or {}
    spent = budget.get("spent_s") if isinstance(budget, dict) else None
    return {"steps": int(blob.get("global_step", 0)), "train_hours": spent / 3600 if spent else None,
            "bytes": out.stat().st_size, "sha256": file_sha256(out)}


def git_commit() -> str | None:
    """The repository's HEAD commit (``+dirty`` when it has uncommitted changes), or None outside git."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPOSITORY, capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPOSITORY,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return head.stdout.strip() + ("+dirty" if dirty else "")


def _relative(text: str) -> str:
    """``text`` with the working directory's absolute path left out of the paths in it (the log names
    files as seen from where ``next`` ran, the repository root in the documented use)."""
    return text.replace(f"{Path.cwd()}/", "")


def run_next(folder: Path, minutes: float, cooldown: bool, log_dir: Path, extra: tuple[str, ...] = (),
             dry_run: bool = False, experiment: str | None = None, start: Start | None = None) -> dict | None:
    """Run the next chunk and keep it (module doc); returns its log entry (None with ``dry_run``)."""
    folder.mkdir(parents=True, exist_ok=True)
    log = begin_log(folder, read_log(folder), experiment, start)
    plan = plan_chunk(folder, log, minutes, cooldown, log_dir, extra)
    command = entry_command("train", list(plan.overrides))
    print(f"chunk {plan.index}: {' '.join(command)}", flush=True)
    if dry_run:
        return None
    started, commit = time.time(), git_commit()  # the code the chunk runs
    proc = subprocess.run(command)
    wall = time.time() - started
    last = plan.run_dir / "checkpoints" / "last.ckpt"
    if proc.returncode != 0 or not last.is_file():
        raise RuntimeError(f"chunk {plan.index} did not end (exit {proc.returncode}; {last} "
                           f"{'exists' if last.is_file() else 'missing'}): nothing kept; run `next` again")
    file = f"chunk_{plan.index:02d}.pt"
    kept = keep_weights(last, folder / file)
    processor = cpu_info()
    entry = {"index": plan.index, "file": file, "command": "python train.py " + _relative(" ".join(plan.overrides)),
             "init_weights": Path(plan.init_weights).name if plan.init_weights else None,
             "seed": plan.index, "camera": list(plan.camera), "budget_minutes": minutes, "cooldown": cooldown,
             "commit": commit, "processor": f"{processor.model_name}, {processor.simd}, {processor.cores} cores",
             "started": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(started)), "wall_s": round(wall),
             **kept, "validations": validations(plan.run_dir / "csv" / "metrics.csv"), "run_dir": _relative(str(plan.run_dir))}
    log["chunks"].append(entry)
    write_log(folder, log)
    print(f"kept {folder / file} ({kept['bytes'] / 1e6:.1f} MB); {folder / 'log.json'}", flush=True)
    return entry


def start_hours(log: dict) -> float:
    """The training hours of the trunk the log's first chunk started from (0 from scratch)."""
    return float((log.get("start") or {}).get("hours") or 0.0)


def curve(log: dict) -> list[dict]:
    """Every validation of every chunk with ``hours``: cumulative training hours at that step, from
    the start trunk's (each chunk's training time spread evenly over its steps; its budget when the
    time is not recorded)."""
    points, before = [], start_hours(log)
    for chunk in log["chunks"]:
        hours = chunk.get("train_hours") or chunk["budget_minutes"] / 60
        steps = max(chunk.get("steps") or 1, 1)
        for v in chunk["validations"]:
            points.append({**v, "chunk": chunk["index"], "hours": before + hours * min(v["step"] / steps, 1.0)})
        before += hours
    return points


def plot(log: dict, out: Path) -> Path:
    """Draw proj5, the 2D projection AUC, iou50 (percent) and the median 2D error of the trunk's validation against
    the cumulative training hours from 0, chunk boundaries dotted, the start trunk's end dashed; PNG ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = curve(log)
    fig, (acc, err) = plt.subplots(1, 2, figsize=(10, 3.6))
    hours = [p["hours"] for p in points]
    for key, label in (("proj5", "2D projection < 5 px"), ("proj_auc", "2D projection AUC (0–50 px)"),
                       ("iou50", "silhouette IoU > 0.5")):
        acc.plot(hours, [p.get(key, math.nan) for p in points], marker="o", ms=3, label=label)  # percent
    err.plot(hours, [p.get("proj_err_median_px", math.nan) for p in points], marker="o", ms=3, color="C2")
    edge = start_hours(log)
    for ax in (acc, err):
        ax.set_xlim(0, None)
        if edge:  # where the start trunk's training ended
            ax.axvline(edge, color="grey", lw=0.8, ls="--")
            ax.annotate("start trunk", (edge, 0.02), xycoords=("data", "axes fraction"), fontsize=8,
                        xytext=(-3, 0), textcoords="offset points", ha="right")
    for chunk in log["chunks"]:
        edge += chunk.get("train_hours") or chunk["budget_minutes"] / 60
        for ax in (acc, err):
            ax.axvline(edge, color="grey", lw=0.6, ls=":")
    acc.set(xlabel="training hours (2 CPU cores)", ylabel="% of validation images", ylim=(0, 100),
            title="trunk pretraining: validation accuracy")
    acc.legend(loc="upper left", fontsize=8)
    err.set(xlabel="training hours (2 CPU cores)", ylabel="px (320×240 images)", yscale="log",
            title="median 2D projection error")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def ship(folder: Path, log: dict, replace: bool = False) -> Path:
    """Write the last kept chunk's trunk to the packaged trunk file and its provenance beside it
    (``trunk_w<width>.json``); an existing trunk is replaced only with ``replace``."""
    if not log["chunks"]:
        raise ValueError(f"{folder}: no kept chunk to ship (run `python -m singleshot6d.benchmarks.trunk next`)")
    out = PACKAGED_DIR / f"trunk_w{WIDTH:g}.pt"
    if out.exists() and not replace:
        raise FileExistsError(f"{out} exists; pass --replace to ship the trunk of chunk {log['chunks'][-1]['index']}")
    log = keep_start(folder, log, out)
    out.unlink(missing_ok=True)
    written = save_trunk(folder / log["chunks"][-1]["file"], out)
    provenance = {**log, "shipped_from": log["chunks"][-1]["file"], "bytes": written["bytes"],
                  "sha256": file_sha256(out),
                  "train_hours": start_hours(log) + sum(c.get("train_hours") or c["budget_minutes"] / 60
                                                        for c in log["chunks"])}
    out.with_suffix(".json").write_text(json.dumps(provenance, indent=1))
    return out


def keep_start(folder: Path, log: dict, out: Path) -> dict:
    """``log`` with its start trunk copied into ``folder`` (:data:`START_COPY`) when ``out``, the file
    ``ship`` is about to replace, holds it (the same SHA-256), so that the log and the shipped
    provenance go on naming a file with the weights the pretraining started from; ``log.json`` is
    rewritten with the copy's path (``copied_from``: the path before). Any other log is returned as is."""
    start = log.get("start")
    if not start or not out.is_file() or file_sha256(out) != start["sha256"]:
        return log
    copy = folder / START_COPY
    if copy.exists() and file_sha256(copy) != start["sha256"]:
        raise FileExistsError(f"{copy} exists and is not the start trunk {start['file']} of {folder / 'log.json'} "
                              f"(another SHA-256); move it away before shipping")
    shutil.copyfile(out, copy)
    log = {**log, "start": {**start, "file": _relative(str(copy)), "copied_from": start["file"]}}
    write_log(folder, log)
    print(f"kept the start trunk {start['file']} as {copy} before replacing it", flush=True)
    return log


def status(log: dict) -> str:
    """One line per kept chunk: index, hours, steps, processor, last validation."""
    start = log.get("start")
    origin = f"from {start['file']} ({start['hours']:g} h)" if start else "from scratch"
    lines = [f"{len(log['chunks'])} chunk(s) of experiment={log_experiment(log)}, {origin}"]
    for c in log["chunks"]:
        v = c["validations"][-1] if c["validations"] else {}
        lines.append(f"  {c['index']:2d}  {c['file']}  {(c.get('train_hours') or 0):.2f} h  {c['steps']} steps  "
                     f"{c['processor']}  proj5 {v.get('proj5', math.nan):.1f} %  AUC {v.get('proj_auc', math.nan):.1f} %  "
                     f"median {v.get('proj_err_median_px', math.nan):.1f} px{'  (cool-down)' if c['cooldown'] else ''}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.benchmarks.trunk", description=__doc__.split("\n")[0])
    parser.add_argument("--dir", type=Path, default=CHUNK_DIR, help=f"the chunk folder (default {CHUNK_DIR})")
    sub = parser.add_subparsers(dest="command", required=True)
    nxt = sub.add_parser("next", help="run and keep the next chunk")
    nxt.add_argument("--minutes", type=float, default=120.0, help="its training budget (at most 120)")
    nxt.add_argument("--cooldown", action="store_true", help="the last chunk: the cosine decay ends the schedule")
    nxt.add_argument("--log-dir", type=Path, default=Path("logs"), help="where its run folder goes (logs/trunk/…)")
    nxt.add_argument("--dry-run", action="store_true", help="print the command only")
    nxt.add_argument("--experiment", help=f"the chunks' experiment (the first chunk's; default {EXPERIMENT})")
    nxt.add_argument("--from", dest="start", type=Path, help="the first chunk starts from this trunk (.pt)")
    nxt.add_argument("--from-hours", type=float, help="the training hours of --from's trunk (counted in the curve)")
    nxt.add_argument("overrides", nargs="*", help="more train.py overrides (key=value)")
    sub.add_parser("status", help="list the kept chunks")
    plt = sub.add_parser("plot", help="draw the validation curve")
    plt.add_argument("--out", type=Path, default=REPOSITORY / "docs" / "images" / "trunk_curve.png")
    shp = sub.add_parser("ship", help="write the last chunk's trunk into the package")
    shp.add_argument("--replace", action="store_true", help="replace the packaged trunk")
    args = parser.parse_args(argv)
    if args.command == "next":
        if not 0 < args.minutes <= 120:
            parser.error(f"--minutes {args.minutes:g}: a chunk trains at most 120 minutes (a cut-off chunk loses only itself)")
        if (args.start is None) != (args.from_hours is None):
            parser.error("--from FILE and --from-hours H go together (the start trunk and its training hours)")
        start = Start(args.start, args.from_hours) if args.start else None
        run_next(args.dir, args.minutes, args.cooldown, args.log_dir.resolve(), tuple(args.overrides), args.dry_run,
                 args.experiment, start)
    elif args.command == "status":
        print(status(read_log(args.dir)))
    elif args.command == "plot":
        print(f"wrote {plot(read_log(args.dir), args.out)}")
    else:
        print(f"wrote {ship(args.dir, read_log(args.dir), args.replace)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
