"""Training's data check: the checker's rules on the records the datamodule has read, before the
first step (``data.validate=strict|warn|off``, docs/data.md).

Cheap by construction: no image is decoded. It reads the last bytes of every image (JPEG end marker,
PNG IEND), checks the intrinsics against each image size (from the header the reader has read),
the mesh's unit, every label's normalisation, and solves the PnP of every LINEMOD label once, in one
batch: the residual and corner-order checks use it, and the pose is handed to the record so that
loading the frame does not solve it again.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from singleshot6d.core.camera import Camera
from singleshot6d.data.sample import FrameRecord
from singleshot6d.geometry import ObjectModel, diameter

from singleshot6d.data.check.checks import (_Checker, _Model, _Overlay, _truncation, diameter_problem,
                                            normalisation_problem, pnp_residuals, residual_summary)
from singleshot6d.data.check.report import CheckLimits, CheckReport, ERROR

log = logging.getLogger(__name__)

#: ``data.validate`` values: stop on an error, log the errors and go on, no check.
VALIDATE_MODES = ("strict", "warn", "off")
#: Labels that fit the mesh badly and fit no known corner order get the full 95-order search only
#: this many times per split (each search is 95 PnPs); the rest are counted.
MAX_ORDER_SEARCHES = 10
#: Lines per finding code in the message of a failed check (the checker's report has them all).
MAX_LINES_PER_CODE = 5


class DataCheckError(ValueError):
    """Training's data check found errors; the message lists them, one line each."""


@dataclass
class SplitRecords:
    """The records of one split and where they were listed: ``sources`` (list file or split folder,
    number of images it gave); ``required``: an empty split is an error (false for a split the task
    does not use, e.g. the training split of a folder that is only tested on)."""

    which: str  # train | val | test
    split: str  # the list-file stem or BOP split folder
    records: list[FrameRecord]
    sources: list[tuple[str, int]]
    required: bool = True


def check_records(splits: list[SplitRecords], objects: dict[int, ObjectModel], mesh_paths: dict[int, str],
                  mesh_unit: str, root: str, layout: str, camera: Camera | None = None,
                  camera_note: str = "", limits: CheckLimits = CheckLimits()) -> CheckReport:
    """A :class:`CheckReport` of the splits' records (the same finding codes as
    ``python -m singleshot6d.data.check``). Stores the PnP pose of each well-fitting LINEMOD label in
    its record. ``camera``: the configured camera (its declared image size is checked);
    ``camera_note``: where the intrinsics come from, for the summary."""
    report = CheckReport(root, layout)
    report.camera = camera_note or (camera.source if camera is not None else "")
    checker = _Checker(report, limits)
    models = {}
    for cls, m in objects.items():
        report.objects.append(m.name)
        problem = diameter_problem(diameter(m.vertices), limits, mesh_unit)
        if problem:
            report.add(ERROR, "mesh-units", problem, mesh_paths.get(cls, m.name))
        models[cls] = _Model(m.name, m.vertices, m.faces, m.control_points, m.diameter)
    seen: set[int] = set()
    for s in splits:
        for source, count in s.sources:
            if count == 0 and s.required:
                report.add(ERROR, "empty-split", f"the {s.which} split ({s.split}) is empty: no image listed",
                           source)
        fresh = [r for r in s.records if id(r) not in seen]
        seen.update(id(r) for r in fresh)
        _check_split(checker, fresh, models, camera, "train" if s.which == "train" else "test")
    report.residual = residual_summary(checker.residuals)
    report.duplicates = checker.near_duplicates()
    return report


def _check_split(checker: _Checker, records: list[FrameRecord], models: dict[int, _Model],
                 camera: Camera | None, side: str) -> None:
    """The checks of one split's records; ``side`` ("train" or "test") for the near-duplicate rule."""
    report, limits = checker.report, checker.limits
    labelled = []  # (record, object) of the LINEMOD labels whose pose comes from PnP
    for record in records:
        report.frames += 1
        path = Path(record.image_path)
        truncated = _truncation(path)
        if truncated:
            report.add(ERROR, "unreadable-image", truncated, path)
        if camera is not None:
            try:
                camera.check_image(record.size, str(path))
            except ValueError as err:
                report.add(ERROR, "intrinsics", str(err).split(": ", 1)[-1].replace("camera=path.json", "data.camera"), path)
        if not checker.camera(record.K, record.size, path):
            continue
        for obj in record.objects:
            where, line = obj.label or (str(path), None)
            if obj.R is None and obj.control_points is not None:
                problem = normalisation_problem(obj.points / np.asarray(record.size, dtype=np.float64), record.size)
                if problem:
                    report.add(ERROR, "malformed-label", problem, where, line)
                else:
                    labelled.append((record, obj))
            elif obj.R is not None:
                checker.annotation(_Overlay(path, "", split=side), models[obj.cls], record.K, record.size, where, line,
                                   R=obj.R, t=obj.t)
    if not labelled:
        return
    poses = pnp_residuals(np.stack([o.control_points for _, o in labelled]),
                          np.stack([o.points for _, o in labelled]), np.stack([r.K for r, _ in labelled]))
    searches, skipped = 0, []
    for (record, obj), pose in zip(labelled, poses):
        residual, R, t, _ = pose
        model = models[obj.cls]
        where, line = obj.label or (record.image_path, None)
        diagonal = float(np.linalg.norm(obj.points[1:].max(axis=0) - obj.points[1:].min(axis=0)))
        misfit = R is not None and residual > min(limits.residual_warning_px, limits.residual_relative * diagonal)
        if misfit and model.order_hint is None:
            if searches >= MAX_ORDER_SEARCHES:
                skipped.append((where, line, residual))
                checker.residuals.append(residual)
                continue
            searches += 1
        checker.annotation(_Overlay(Path(record.image_path), model.name, split=side), model, record.K, record.size, where,
                           line, points=obj.points, pose=pose)
        if R is not None and not misfit:
            obj.R, obj.t = R, t  # the reader's PnP, done: FrameRecord.load uses it
    if skipped:
        where, line, residual = skipped[0]
        report.add(ERROR, "points-mismatch", f"{len(skipped)} more label(s) fit the mesh badly (first: PnP residual "
                   f"{residual:.1f} px) and were not diagnosed further; python -m singleshot6d.data.check "
                   "gives each", where, line)


def enforce(report: CheckReport, mode: str, hint: str = "") -> None:
    """Log the check's summary (frames, labels, the reprojection residual, the near-duplicates); ``strict``: raise
    :class:`DataCheckError` listing the errors when there is one; ``warn``: log them and go on."""
    if mode not in VALIDATE_MODES:
        raise ValueError(f"data.validate must be one of {'|'.join(VALIDATE_MODES)}, got {mode!r}")
    residual = f"; reprojection residual {report.residual}" if report.residual else ""
    duplicates = f"; near-duplicates: {report.duplicates}" if report.duplicates else ""
    log.info("data check (data.validate=%s): %d image(s), %d annotation(s), %d error(s), %d warning(s)%s%s",
             mode, report.frames, report.annotations, len(report.errors), len(report.warnings), residual, duplicates)
    problems = _lines(report)
    if report.errors and mode == "strict":
        raise DataCheckError(
            f"data check failed: {len(report.errors)} error(s) in {report.root} (layout {report.layout})\n"
            + "\n".join(problems) + (f"\n  intrinsics: {report.camera}" if report.camera else "")
            + (f"\n  reprojection residual: {report.residual}" if report.residual else "")
            + "\nFix the data (all findings: python -m singleshot6d.data.check " + report.root
            + (f" {hint}" if hint else "") + "), or train anyway with data.validate=warn")
    for text in problems:
        log.warning("data check: %s", text.strip())


def _lines(report: CheckReport) -> list[str]:
    lines, shown = [], {}
    for f in report.errors + report.warnings:
        shown[f.code] = shown.get(f.code, 0) + 1
        if shown[f.code] <= MAX_LINES_PER_CODE:
            lines.append(f"  {f.severity}: {f}")
    for f_code, n in shown.items():
        if n > MAX_LINES_PER_CODE:
            lines.append(f"  … and {n - MAX_LINES_PER_CODE} more [{f_code}]")
    return lines
