"""Several objects of one's own in one model, on rendered scenes where they occlude each other.

``python -m singleshot6d.benchmarks.custom_multi [--budget-minutes M] [--root DIR] [--run DIR]
[--num-train N] [--num-test N] [--num-occlusion N] [--results docs/results]``

1. renders into ``--root`` (default ``data/custom_multi``; reused when its manifest is there) three objects
   that are no built-in and that the packaged trunk never saw (:data:`MESHES`: the duck and two random
   shapes, written as ``mug.ply``, ``widget.ply``, ``gizmo.ply``), each alone (a LINEMOD-layout folder
   per object: train and test frames) and 3 per frame, partly occluding each other (the Occlusion-style
   split ``labels_occlusion/``, ``test_occlusion.txt``), 640×480
   (``python -m singleshot6d.data.synthesize --mesh … --multi-object 3``);
2. trains the command of docs/training.md, "Several objects of your own in one model" (:data:`COMMAND`,
   ``ROOT`` filled in) with ``trainer.budget_minutes=M``, validation and test on the occlusion frames;
3. prints per object the test's proj5, ADD(-S) < 0.1 d and detection AP50, the mAP50, the wall time,
   the steps, the load average and the processor.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from singleshot6d.benchmarks.accuracy import _max_step, format_duration, run_variant, train_command
from singleshot6d.benchmarks.results import Printer, add_option, write as write_result

#: The objects: folder name → the built-in mesh written as its PLY file.
MESHES = {"mug": "duck", "widget": "shape_20", "gizmo": "shape_21"}
#: The documented command (docs/training.md), ``ROOT`` the folder the generator wrote.
COMMAND = ["experiment=custom_multi_cpu", "custom_objects=[mug,widget,{name: gizmo, symmetric: true}]",
           "data.root=ROOT/linemod", "data.camera=ROOT/bop/camera.json",
           "data.val_split=test_occlusion", "data.test_split=test_occlusion"]


def write_scenes(root: Path, num_train: int, num_test: int, num_occlusion: int,
                 image_size: tuple[int, int] = (640, 480)) -> Path:
    """Render :data:`MESHES` (PLY files beside ``root``) into ``root``: a LINEMOD-layout folder per object
    and the Occlusion-style split of 3 objects per frame in the first one's folder; returns ``root``."""
    import trimesh

    from singleshot6d.data.meshes import builtin_mesh
    from singleshot6d.data.synthesize import synthesize

    root = Path(root)
    root.parent.mkdir(parents=True, exist_ok=True)
    files = {}
    for name, builtin in MESHES.items():
        mesh = builtin_mesh(builtin)
        files[name] = str(root.parent / f"{name}.ply")
        trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_colors=mesh.colors, process=False).export(files[name])
    synthesize(root, objects=[], meshes=files, num_train=num_train, num_test=num_test, multi_object=len(files),
               num_occlusion=num_occlusion, image_size=image_size, progress=False)
    return root


def command(root: Path) -> list[str]:
    """:data:`COMMAND` for the scenes in ``root``."""
    return [o.replace("ROOT", str(Path(root).resolve())) for o in COMMAND]


def table(run_dir: Path) -> list[str]:
    """The Markdown table of a run's test: one row per object and the mean (with the mAP50)."""
    metrics = json.loads((run_dir / "metrics.json").read_text())
    summary = json.loads((run_dir / "test_summary.json").read_text())
    classes = (summary.get("detections") or {}).get("classes", {})
    rows = ["| object | occlusion frames | proj5 | add10 (ADD(-S) < 0.1 d) | AP50 (2D box) | median 2D error |",
            "|---|---:|---:|---:|---:|---:|"]
    for name, block in summary["poses"]["objects"].items():
        median = block.get("proj_err_median_px")
        rows.append(f"| {name} | {block['n']} | {metrics[f'test/{name}/proj5']:.1f} % | "
                    f"{metrics[f'test/{name}/add10']:.1f} % | {100 * classes[name]['ap50']:.1f} % | "
                    + (f"{median:.1f} px |" if median is not None else "n/a |"))
    rows.append(f"| mean | | {metrics['test/proj5']:.1f} % | {metrics['test/add10']:.1f} % | "
                f"mAP50 {100 * metrics['test/map50']:.1f} % | |")  # AP: fractions
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.benchmarks.custom_multi",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--budget-minutes", type=float, default=10.0, help="trainer.budget_minutes of the run")
    parser.add_argument("--root", type=Path, default=Path("data") / "custom_multi", help="the rendered scenes")
    parser.add_argument("--run", type=Path, default=Path("logs") / "custom_multi", help="the run directory")
    parser.add_argument("--num-train", type=int, default=150, help="training frames per object")
    parser.add_argument("--num-test", type=int, default=30, help="test frames per object")
    parser.add_argument("--num-occlusion", type=int, default=100, help="frames of 3 objects occluding each other")
    add_option(parser)
    args = parser.parse_args(argv)
    if not (args.root / "manifest.json").is_file():
        write_scenes(args.root, args.num_train, args.num_test, args.num_occlusion)
    from singleshot6d.core.hardware import cpu_info

    load = os.getloadavg()[0]
    overrides = [*command(args.root), f"trainer.budget_minutes={args.budget_minutes:g}",
                 f"hydra.run.dir={args.run.resolve()}"]
    result = run_variant("custom_multi", train_command(overrides), args.run, args.run.parent / "custom_multi.log")
    if result.returncode != 0:
        print(f"error: the run failed (exit {result.returncode}); its output: {args.run.parent / 'custom_multi.log'}")
        return 1
    end = os.getloadavg()[0]
    out = Printer()
    out(f"3 objects of one's own ({', '.join(MESHES)}; gizmo symmetric, ADD-S) as one model: "
        f"{args.num_train} training frames per object (+ as many views rendered from its mesh, objects of the "
        f"other folders pasted in), tested on {args.num_occlusion} 640×480 frames of all 3 partly occluding each "
        f"other. {args.budget_minutes:g}-minute budget: {format_duration(result.wall_s)} wall in all "
        f"(rendering the mesh views and the test included), {_max_step(args.run / 'csv' / 'metrics.csv') or 'n/a'} "
        f"steps; load average {load:.1f} at the start, {end:.1f} at the end on {os.cpu_count()} cores"
        f"{' (contended: other jobs shared the cores)' if max(load, end) > os.cpu_count() else ''}; "
        f"{cpu_info().describe()}.")
    out()
    for line in table(args.run):
        out(line)
    write_result(args.results, "custom_multi", "Several objects of one's own in one model (experiment=custom_multi_cpu) "
                 "on rendered occlusion scenes", out.lines, argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
