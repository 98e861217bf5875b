"""Your own object from photos, end to end, against the same photos' true labels.

``python -m singleshot6d.benchmarks.own_object [--mesh duck] [--views 200] [--test-views 100]
[--epochs 60] [--work DIR] [--results DIR]``

1. ``singleshot6d board`` for the mesh; a rendered capture of it on the board
   (``python -m singleshot6d.capture.synth``: the object misplaced by up to ±10 mm / ±10°, an unknown
   focal length) and photos of it **without** the board (``--no-board``);
2. ``singleshot6d label`` (calibration from the photos, the placement refined) writes the dataset; the
   same photos with the generator's true poses and camera, in the same train/test split, make the
   ground-truth dataset; the photos without the board, with their true poses, the test set;
3. ``python train.py experiment=custom_cpu …`` on each dataset, the same fixed number of epochs
   (``trainer.budget_minutes=null``: a budget would give the two runs different step counts on a
   machine whose speed varies), then ``python eval.py ckpt_path=<run> data.root=<photos without the board>``;
4. prints both models' accuracy on the photos without the board: what the labels cost.
"""
from __future__ import annotations

import argparse
import json
import subprocess
from contextlib import redirect_stdout
from io import StringIO
from pathlib import Path

import numpy as np

from singleshot6d.benchmarks import results
from singleshot6d.benchmarks.accuracy import entry_command, format_duration, read_run, run_variant, train_command
from singleshot6d.benchmarks.capture import label_quietly
from singleshot6d.capture import board as board_tool
from singleshot6d.capture.dataset import LabelledPhoto, write_linemod, write_ply
from singleshot6d.capture.synth import synthesize_capture
from singleshot6d.data.meshes import get_mesh
from singleshot6d.data.sample import read_rgb

NAME = "widget"


def truth_dataset(capture: Path, out_root: Path, mesh_file: str, train: list[str], test: list[str]) -> Path:
    """The photos of ``capture`` (its truth.json) as a LINEMOD object folder ``out_root/NAME`` with the
    generator's true poses and camera; ``train``/``test``: photo file names of each split (all photos
    not in ``train`` go to test when ``train`` is empty). Returns the camera file."""
    truth = json.loads((capture / "truth.json").read_text())
    photos = truth["photos"]
    names = [Path(p["file"]).name for p in photos]
    if not train:
        test = names
    keep = [i for i, n in enumerate(names) if n in set(train) | set(test)]
    labelled = [LabelledPhoto(read_rgb(capture / photos[i]["file"]), np.asarray(photos[i]["R"]),
                              np.asarray(photos[i]["t"])) for i in keep]
    index = {names[i]: k for k, i in enumerate(keep)}
    folder = out_root / NAME
    write_linemod(folder, NAME, f"{out_root.name}/{NAME}", labelled, board_tool.read_mesh(mesh_file, 1.0),
                  np.asarray(truth["K"]), [index[n] for n in train], [index[n] for n in test])
    return folder / "camera.json"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.benchmarks.own_object",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--mesh", default="duck", help="the object: a built-in name or a mesh file in metres (default duck)")
    parser.add_argument("--views", type=int, default=200, help="photos of the object on the board (default 200)")
    parser.add_argument("--test-views", type=int, default=100, help="photos of it without the board (default 100)")
    parser.add_argument("--epochs", type=int, default=60, help="training epochs of each model (default 60)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", type=Path, default=Path("logs") / "own_object",
                        help="boards, captures, datasets and runs (default logs/own_object)")
    results.add_option(parser)
    args = parser.parse_args(argv)
    work = args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    mesh = args.mesh if Path(args.mesh).is_file() else str(work / f"{args.mesh}.ply")
    if not Path(mesh).is_file():
        write_ply(get_mesh(args.mesh), Path(mesh))
    board_json = work / "board" / "board.json"
    if not board_json.exists():
        with redirect_stdout(StringIO()):
            board_tool.main(["--mesh", mesh, "--out", str(board_json.parent)])
    capture, noboard = work / "capture", work / "noboard"
    for folder, no_board, views, seed in ((capture, False, args.views, args.seed),
                                          (noboard, True, args.test_views, args.seed + 100)):
        if not (folder / "truth.json").exists():
            synthesize_capture(board_json, folder, mesh=mesh, views=views, seed=seed, error_mm=10.0,
                               error_deg=10.0, unknown_focal=True, no_board=no_board)
    labelled_root = work / "labelled"
    if not (labelled_root / NAME / "label_report.json").exists():
        label_quietly([str(capture / "photos"), "--board", str(board_json), "--mesh", mesh,
                       "--out", str(labelled_root / NAME)])
    report = json.loads((labelled_root / NAME / "label_report.json").read_text())
    split = {s: [p["name"] for p in report["photos"] if p.get("split") == s] for s in ("train", "test")}
    truth_root, test_root = work / "truth", work / "test"
    if not (truth_root / NAME).exists():
        truth_dataset(capture, truth_root, mesh, split["train"], split["test"])
    if not (test_root / NAME).exists():
        truth_dataset(noboard, test_root, mesh, [], [])
    rows = []
    for label, root in (("singleshot6d label (calibrated, refined)", labelled_root), ("the generator's truth", truth_root)):
        run_dir = work / "runs" / root.name
        overrides = ["experiment=custom_cpu", f"object.name={NAME}", "object.obj_id=1", f"data.root={root}",
                     f"data.camera={root / NAME / 'camera.json'}", "trainer.budget_minutes=null",
                     f"trainer.max_epochs={args.epochs}", f"loss.pretrain_epochs={max(1, args.epochs // 6)}",
                     f"seed={args.seed}", f"hydra.run.dir={run_dir}"]
        if not (run_dir / "metrics.json").exists():
            trained = run_variant(label, train_command(overrides), run_dir, work / "runs" / f"{root.name}.log")
            if trained.returncode != 0:
                raise SystemExit(f"training failed (exit {trained.returncode}): see {work / 'runs' / f'{root.name}.log'}")
            wall = trained.wall_s
        else:
            wall = float("nan")
        eval_dir, eval_log = work / "eval" / root.name, work / "eval" / f"{root.name}.log"
        eval_log.parent.mkdir(parents=True, exist_ok=True)
        with open(eval_log, "w") as log:
            code = subprocess.run(entry_command("eval", [f"ckpt_path={run_dir}", f"data.root={test_root}",
                                                f"data.camera={test_root / NAME / 'camera.json'}",
                                                f"hydra.run.dir={eval_dir}"]), stdout=log, stderr=subprocess.STDOUT).returncode
        if code != 0:
            raise SystemExit(f"eval failed (exit {code}): see {eval_log}")
        rows.append((label, read_run(run_dir), read_run(eval_dir), wall))
    out = results.Printer()
    out(f"`{args.mesh}` photographed on its board ({args.views} rendered photos, 640×480, placed up to ±10 mm / "
        f"±10° off its footprint, unknown focal length), trained with `experiment=custom_cpu` for {args.epochs} "
        f"epochs on each dataset, tested on {args.test_views} photos of the object without the board.")
    out()
    out("| labels from | steps | training time | no-board proj5 | no-board ADD < 0.1 d | no-board IoU > 0.5 | no-board median 2D error | own test split proj5 |")
    out("|---|---:|---:|---:|---:|---:|---:|---:|")
    def pct(m: dict, key: str) -> str:
        return f"{m[key]:.1f} %" if key in m else "n/a"

    for label, trained, tested, wall in rows:
        median = f"{tested['median_px']:.1f} px" if "median_px" in tested else "n/a"
        out(f"| {label} | {trained.get('steps', 'n/a')} | {format_duration(wall) if np.isfinite(wall) else 'n/a'} "
            f"| {pct(tested, 'proj5')} | {pct(tested, 'add10')} | {pct(tested, 'iou50')} | {median} "
            f"| {pct(trained, 'proj5')} |")
    results.write(args.results, "own_object", "board → label → custom_cpu → photos without the board, beside "
                  "the same photos' true labels", out.lines, argv)


if __name__ == "__main__":
    main()
