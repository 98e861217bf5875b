"""Benchmark of the pose metrics: ``python -m singleshot6d.benchmarks.metrics``.

Prints one table (median and best of repeated runs, milliseconds per pose) for a 5,000-vertex mesh at
0.5 m: each per-pose metric, the whole per-pose set except IoU, the batched path
the evaluator uses, and the silhouette IoU at 640×480.
"""
from __future__ import annotations

import argparse

import numpy as np

from singleshot6d.benchmarks import results
from singleshot6d.benchmarks.timing import Timing, time_ms
from singleshot6d.geometry import LINEMOD_K, ObjectModel, random_rotation, rotation_matrix
from singleshot6d.metrics import (
    PoseEvaluator,
    add_error,
    add_errors,
    adds_error,
    adds_errors,
    mask_iou,
    projection_error,
    projection_errors,
    rotation_error_deg,
    rotation_errors_deg,
    translation_error,
    translation_errors,
)


def benchmark_mesh(num_vertices: int = 5000) -> tuple[np.ndarray, np.ndarray]:
    """A closed, non-convex mesh with about ``num_vertices`` vertices (a bumpy ellipsoid), metres."""
    import trimesh

    n = int(round(np.sqrt(num_vertices / 2)))
    m = trimesh.creation.uv_sphere(radius=0.05, count=[n, n])
    m.merge_vertices()  # the poles repeat one point n times
    v = np.asarray(m.vertices) * [1.4, 1.0, 0.7]
    v *= (1 + 0.15 * np.sin(8 * np.arctan2(v[:, 1], v[:, 0])))[:, None]
    return v, np.asarray(m.faces)


def main(argv: list[str] | None = None) -> list[tuple[str, Timing]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vertices", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--batch", type=int, default=256)
    results.add_option(parser)
    args = parser.parse_args(argv)

    rng = np.random.default_rng(0)
    v, f = benchmark_mesh(args.vertices)
    K = LINEMOD_K
    R_gt = random_rotation(rng)
    t_gt = np.array([0.02, -0.01, 0.5])
    R_est = rotation_matrix([1, 2, 3], np.radians(4)) @ R_gt
    t_est = t_gt + [0.004, -0.003, 0.01]
    pose = (R_gt, t_gt, R_est, t_est)

    def all_but_iou():
        projection_error(v, K, *pose)
        add_error(v, *pose)
        adds_error(v, *pose)
        rotation_error_deg(R_gt, R_est)
        translation_error(t_gt, t_est)

    def all_but_iou_adds():
        projection_error(v, K, *pose)
        add_error(v, *pose)
        rotation_error_deg(R_gt, R_est)
        translation_error(t_gt, t_est)

    B = args.batch
    Rg = np.stack([random_rotation(rng) for _ in range(B)])
    tg = np.tile(t_gt, (B, 1))
    Re = np.stack([rotation_matrix(rng.normal(size=3), np.radians(5)) @ r for r in Rg])
    te = tg + rng.normal(size=(B, 3)) * 0.01
    obj = ObjectModel("bench", 0, v, f, 0.15, symmetric=True)
    evaluator = PoseEvaluator({0: obj}, compute_iou=False)
    def batched():
        projection_errors(v, K, Rg, tg, Re, te)
        add_errors(v, Rg, tg, Re, te)
        adds_errors(v, Rg, tg, Re, te)
        rotation_errors_deg(Rg, Re)
        translation_errors(tg, te)

    def evaluate():
        evaluator.reset()
        for i in range(B):
            evaluator.add(0, K, Rg[i], tg[i], Re[i], te[i])
        evaluator.summary()

    r = args.repeats
    rows = [
        ("projection_error", time_ms(lambda: projection_error(v, K, *pose), r)[0]),
        ("add_error", time_ms(lambda: add_error(v, *pose), r)[0]),
        ("adds_error (vertex grid cached per mesh)", time_ms(lambda: adds_error(v, *pose), r)[0]),
        ("rotation_error_deg + translation_error", time_ms(lambda: (rotation_error_deg(R_gt, R_est), translation_error(t_gt, t_est)), r)[0]),
        ("all per-pose metrics except IoU", time_ms(all_but_iou, r)[0]),
        ("all per-pose metrics except IoU and ADD-S (asymmetric object)", time_ms(all_but_iou_adds, r)[0]),
        (f"batched, all except IoU (B={B}, cached grid), per pose", time_ms(batched, max(3, r // 10), per=B)[0]),
        (f"PoseEvaluator add+summary without IoU (B={B}), per pose", time_ms(evaluate, max(3, r // 10), per=B)[0]),
        ("mask_iou 640x480 (all faces)", time_ms(lambda: mask_iou(v, f, K, *pose), r)[0]),
        ("mask_iou 640x480 (closed mesh: front faces, as the evaluator)", time_ms(lambda: mask_iou(v, f, K, *pose, closed=True), r)[0]),
    ]
    out = results.Printer()
    out(f"pose metrics, mesh {len(v)} vertices / {len(f)} faces at 0.5 m, {r} runs")
    out("| what | median ms | best ms |\n|---|---:|---:|")
    for name, timing in rows:
        out(f"| {name} | {timing.median:.3f} | {timing.best:.3f} |")
    results.write(args.results, "metrics", "Pose metrics per pose", out.lines, argv)
    return rows


if __name__ == "__main__":
    main()
