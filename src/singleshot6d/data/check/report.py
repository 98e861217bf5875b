"""The data checker's findings, report and limits."""
from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

from singleshot6d.geometry import PLAUSIBLE_DIAMETER_M



ERROR, WARNING = "error", "warning"
LAYOUTS = ("auto", "linemod", "bop")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


# ----------------------------------------------------------------------------------------- report
@dataclass(frozen=True)
class Finding:
    """One problem: ``severity`` error|warning, a short ``code`` (e.g. ``corner-order``), the
    ``message``, and where: ``path`` and, for text files, the 1-based ``line``."""

    severity: str
    code: str
    message: str
    path: str = ""
    line: int | None = None

    def __str__(self) -> str:
        where = self.path + (f":{self.line}" if self.line is not None else "")
        return f"{where}: [{self.code}] {self.message}" if where else f"[{self.code}] {self.message}"


@dataclass
class CheckReport:
    """All findings of one run, with counts of what was looked at."""

    root: str
    layout: str = ""
    findings: list[Finding] = field(default_factory=list)
    frames: int = 0
    annotations: int = 0
    objects: list[str] = field(default_factory=list)
    overlays: list[str] = field(default_factory=list)
    camera: str = ""  # where the LINEMOD layout's intrinsics came from
    replaced: str = ""  # note when an earlier report in the output folder was replaced
    residual: str = ""  # the PnP reprojection-residual statistic of the labels (checks.residual_summary)
    duplicates: str = ""  # how many test images nearly duplicate a training image (_Checker.near_duplicates)

    def add(self, severity: str, code: str, message: str, path: str | Path = "", line: int | None = None) -> None:
        self.findings.append(Finding(severity, code, message, str(path), line))

    @property
    def errors(self) -> list[Finding]:
        return [f for f in self.findings if f.severity == ERROR]

    @property
    def warnings(self) -> list[Finding]:
        return [f for f in self.findings if f.severity == WARNING]

    @property
    def ok(self) -> bool:
        return not self.errors

    def codes(self, severity: str | None = None) -> Counter:
        """Number of findings per code (of one severity, or all)."""
        return Counter(f.code for f in self.findings if severity is None or f.severity == severity)

    def format(self, max_per_code: int = 10) -> str:
        """ERRORS, WARNINGS (at most ``max_per_code`` lines per code, then a count) and a SUMMARY."""
        lines = []
        for title, items in (("ERRORS", self.errors), ("WARNINGS", self.warnings)):
            if not items:
                continue
            lines.append(f"{title} ({len(items)})")
            shown = Counter()
            for f in items:
                shown[f.code] += 1
                if shown[f.code] <= max_per_code:
                    lines.append(f"  {f}")
            for code, n in shown.items():
                if n > max_per_code:
                    lines.append(f"  … and {n - max_per_code} more [{code}] (all in report.txt)")
            lines.append("")
        lines.append("SUMMARY")
        lines.append(f"  root: {self.root} (layout {self.layout or 'unknown'})")
        lines.append(f"  checked: {len(self.objects)} object(s) {', '.join(self.objects)}; "
                     f"{self.frames} image(s), {self.annotations} annotation(s)")
        if self.camera:
            lines.append(f"  intrinsics: {self.camera}")
        if self.residual:
            lines.append(f"  reprojection residual: {self.residual}")
        if self.duplicates:
            lines.append(f"  near-duplicates: {self.duplicates}")
        for title, severity in (("errors", ERROR), ("warnings", WARNING)):
            counts = self.codes(severity)
            detail = ", ".join(f"{c} {n}" for c, n in sorted(counts.items()))
            lines.append(f"  {title}: {sum(counts.values())}" + (f" ({detail})" if detail else ""))
        if self.overlays:
            lines.append(f"  overlays: {len(self.overlays)} PNG(s) in {Path(self.overlays[0]).parent}")
        if self.replaced:
            lines.append(f"  note: {self.replaced}")
        lines.append("  result: " + ("OK" if self.ok else "FAILED (fix the errors above)"))
        return "\n".join(lines)

    def write(self, out: str | Path) -> None:
        """``report.txt`` (every finding) and ``report.json`` in ``out``."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "report.txt").write_text(self.format(max_per_code=10**9) + "\n")
        data = {"root": self.root, "layout": self.layout, "frames": self.frames, "annotations": self.annotations,
                "objects": self.objects, "ok": self.ok, "residual": self.residual,
                "duplicates": self.duplicates, "findings": [asdict(f) for f in self.findings]}
        (out / "report.json").write_text(json.dumps(data, indent=1))


@dataclass(frozen=True)
class CheckLimits:
    """Thresholds of the checks (pixels of the original image, metres)."""

    residual_warning_px: float = 2.0  # mean PnP reprojection error of the 9 labelled points
    residual_error_px: float = 5.0
    residual_relative: float = 0.05  # … or this fraction of the diagonal of the corners' 2D box
    order_fit_px: float = 2.0  # an alternative corner order "fits" below this residual
    mask_iou_warning: float = 0.7  # IoU of the mesh silhouette under the pose with the mask
    mask_iou_error: float = 0.5
    max_translation_m: float = 20.0
    diameter_m: tuple[float, float] = PLAUSIBLE_DIAMETER_M
    range_tolerance_px: float = 2.0  # label x_range / y_range against the box of the 8 corners
    origin_offset: float = 0.5  # model origin farther than this × diameter from the box centre
    duplicate_angle_deg: float = 5.0  # a test pose this close to a training pose (rotation) …
    duplicate_translation: float = 0.05  # … and this close (fraction of the distance) nearly duplicates it
