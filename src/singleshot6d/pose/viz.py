"""Pictures: cuboid overlays (predicted blue, ground truth green, each over a dark outline so it stays
visible on any background), optional pose axes, labels on a dark backing, a legend, and accuracy / PR
curves as PNG with the thresholds marked.

Overlay functions are pure: an RGB uint8 image (H,W,3) in, a new image out. Points are pixels in
the control-point order of docs/method.md (centroid, then the 8 box corners, binary xyz, z fastest).
Curves are drawn with matplotlib's Agg backend (no display needed).
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import cv2
import numpy as np

from singleshot6d.model.head import NUM_KEYPOINTS

#: RGB colours of predicted and ground-truth cuboids.
PRED_COLOR = (0, 0, 255)
GT_COLOR = (0, 255, 0)
#: The dark outline under every coloured line and the backing of text.
OUTLINE_COLOR = (0, 0, 0)
#: Pose axes x, y, z (RGB).
AXIS_COLORS = ((255, 60, 60), (255, 220, 0), (0, 220, 255))

#: The 12 box edges as pairs of control-point indices (1…8): corners whose binary xyz index
#: (index − 1) differs in exactly one bit.
CUBOID_EDGES = tuple(
    (1 + a, 1 + b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1
)

# cv2 drawing needs int coordinates; clamp far-away points (cv2 clips the lines to the image)
_COORD_LIMIT = 1 << 20


def _check_image(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image must be RGB uint8 (H,W,3), got {img.dtype} {img.shape}")
    return img


def draw_cuboid(
    image: np.ndarray,
    points: np.ndarray,
    color: tuple[int, int, int] = PRED_COLOR,
    thickness: int = 2,
    centroid_radius: int = 3,
    outline: bool = True,
) -> np.ndarray:
    """A copy of ``image`` (H,W,3) RGB uint8 with the cuboid of ``points`` (9,2) px drawn in ``color``.

    Draws the 12 edges between the 8 corners (points 1…8) and a filled dot at the centroid
    (point 0), over a dark outline 2 px wider (``outline``) so the colour shows on dark and light
    backgrounds. Edges or the dot with a non-finite end point are left out.
    """
    out = _check_image(image).copy()
    p = np.asarray(points, dtype=np.float64)
    if p.shape != (NUM_KEYPOINTS, 2):
        raise ValueError(f"points must be (9,2) pixels (centroid + 8 corners), got shape {p.shape}")
    finite = np.isfinite(p).all(axis=1)
    q = np.round(np.clip(np.nan_to_num(p), -_COORD_LIMIT, _COORD_LIMIT)).astype(np.int64)
    color = tuple(int(c) for c in color)
    layers = ([(OUTLINE_COLOR, thickness + 2, centroid_radius + 1)] if outline else []) + [(color, thickness, centroid_radius)]
    for colour, width, radius in layers:  # the dark outline first, the colour on top
        for a, b in CUBOID_EDGES:
            if finite[a] and finite[b]:
                cv2.line(out, (int(q[a, 0]), int(q[a, 1])), (int(q[b, 0]), int(q[b, 1])), colour, width, cv2.LINE_AA)
        if finite[0]:
            cv2.circle(out, (int(q[0, 0]), int(q[0, 1])), radius, colour, -1, cv2.LINE_AA)
    return out


def draw_axes(image: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray, length: float,
              thickness: int = 2) -> np.ndarray:
    """A copy of ``image`` with the object's x, y, z axes (:data:`AXIS_COLORS`, ``length`` metres from its
    origin) projected with K under the pose (R, t), each over a dark outline."""
    out = _check_image(image).copy()
    ends = np.vstack([np.zeros(3), np.eye(3) * float(length)]) @ np.asarray(R, np.float64).T + np.asarray(t, np.float64)
    if (ends[:, 2] <= 1e-6).any():
        return out  # behind the camera
    uv = ends @ np.asarray(K, np.float64).T
    q = np.round(np.clip(uv[:, :2] / uv[:, 2:], -_COORD_LIMIT, _COORD_LIMIT)).astype(np.int64)
    for colour, width in ((OUTLINE_COLOR, thickness + 2), (None, thickness)):
        for axis in range(3):
            c = colour or AXIS_COLORS[axis]
            cv2.line(out, (int(q[0, 0]), int(q[0, 1])), (int(q[axis + 1, 0]), int(q[axis + 1, 1])), c, width, cv2.LINE_AA)
    return out


def draw_label(image: np.ndarray, text: str, origin: tuple[int, int], color=(255, 255, 255),
               scale: float = 0.4) -> np.ndarray:
    """``text`` with its top-left corner at ``origin`` (clipped into the image) on a dark box, in place."""
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    x = int(np.clip(origin[0], 0, max(image.shape[1] - w - 2, 0)))
    y = int(np.clip(origin[1], 0, max(image.shape[0] - h - base - 2, 0)))
    cv2.rectangle(image, (x, y), (x + w + 2, y + h + base + 2), OUTLINE_COLOR, -1)
    cv2.putText(image, text, (x + 1, y + h + 1), cv2.FONT_HERSHEY_SIMPLEX, scale, tuple(int(c) for c in color), 1,
                cv2.LINE_AA)
    return image


def draw_legend(image: np.ndarray) -> np.ndarray:
    """The colour key at the top-left corner, in place: a green and a blue swatch (each outlined) before
    ``ground truth`` and ``prediction`` in white on a dark box (blue text on dark would not read)."""
    for row, (text, colour) in enumerate((("ground truth", GT_COLOR), ("prediction", PRED_COLOR))):
        y = 2 + 16 * row
        cv2.rectangle(image, (2, y), (15, y + 13), OUTLINE_COLOR, -1)
        cv2.rectangle(image, (4, y + 2), (13, y + 11), colour, -1)
        draw_label(image, text, (16, y))
    return image


def draw_poses(
    image: np.ndarray, points_gt: np.ndarray | None = None, points_pred: np.ndarray | None = None, thickness: int = 2
) -> np.ndarray:
    """Ground-truth cuboid (green) under the predicted one (blue); either may be None."""
    out = _check_image(image)
    if points_gt is not None:
        out = draw_cuboid(out, points_gt, GT_COLOR, thickness)
    if points_pred is not None:
        out = draw_cuboid(out, points_pred, PRED_COLOR, thickness)
    return out.copy() if out is image else out


def overlay_tile(original: np.ndarray, K: np.ndarray, gt_points: Sequence[np.ndarray], detections: Sequence,
                 labels: Sequence[str] = (), tile_size: int = 320,
                 diameters: Mapping[int, float] | None = None) -> np.ndarray:
    """One evaluation tile in the image's own aspect ratio: ``original`` (H,W,3) RGB uint8 shrunk to at
    most ``tile_size`` px wide or high, the GT cuboids ``gt_points`` ((9,2) px each) green, the
    detections' cuboids blue (each over a dark outline), a legend, and ``labels`` (one line each, from
    the bottom). ``diameters``: per class the object's diameter (m) → pose axes half as long on the
    detections with a pose (K (3,3) of ``original``)."""
    H, W = original.shape[:2]
    s = min(1.0, float(tile_size) / max(W, H))
    out = cv2.resize(original, (max(round(W * s), 1), max(round(H * s), 1)), interpolation=cv2.INTER_AREA)
    scale = np.array([out.shape[1] / W, out.shape[0] / H])
    K_tile = np.diag([scale[0], scale[1], 1.0]) @ np.asarray(K, np.float64)
    for p in gt_points:
        out = draw_cuboid(out, p * scale, GT_COLOR)
    for d in detections:
        out = draw_cuboid(out, d.points * scale, PRED_COLOR)
        if diameters is not None and d.pnp_ok and d.cls in diameters:
            out = draw_axes(out, K_tile, d.R, d.t, 0.5 * diameters[d.cls])
    draw_legend(out)
    for k, text in enumerate(labels):
        draw_label(out, text, (2, out.shape[0] - 16 * (k + 1)))
    return out


def overlay_grid(images: Sequence[np.ndarray], ncols: int = 4, pad: int = 2) -> np.ndarray:
    """Tile RGB uint8 images into one (rows × ``ncols``) image, ``pad`` px of white between them.

    Images of different sizes are placed top-left in cells of the largest size (black fill).
    """
    if len(images) == 0:
        raise ValueError("overlay_grid needs at least one image")
    if ncols < 1:
        raise ValueError(f"ncols must be ≥ 1, got {ncols}")
    imgs = [_check_image(i) for i in images]
    h = max(i.shape[0] for i in imgs)
    w = max(i.shape[1] for i in imgs)
    ncols = min(ncols, len(imgs))
    nrows = -(-len(imgs) // ncols)
    grid = np.full((nrows * h + (nrows - 1) * pad, ncols * w + (ncols - 1) * pad, 3), 255, dtype=np.uint8)
    for k, img in enumerate(imgs):
        r, c = divmod(k, ncols)
        y, x = r * (h + pad), c * (w + pad)
        grid[y : y + h, x : x + w] = 0
        grid[y : y + img.shape[0], x : x + img.shape[1]] = img
    return grid


def save_png(path: str | Path, image: np.ndarray) -> Path:
    """Write an RGB uint8 image (H,W,3) as PNG (parent folders are created). Returns the path."""
    img = _check_image(image)
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"save_png writes .png files, got {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
    return path


# ----------------------------------------------------------------------------- curves
def _figure():
    """A matplotlib Figure on an Agg canvas (no pyplot state, no display) and its axes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4.5), dpi=100)
    FigureCanvasAgg(fig)
    return fig, fig.subplots()


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", bbox_inches="tight")
    return path


def plot_curves(
    path: str | Path,
    x: Sequence[float],
    curves: Mapping[str, Sequence[float]],
    xlabel: str,
    ylabel: str = "correct poses (%)",
    title: str = "",
    mean: Sequence[float] | None = None,
    threshold: float | None = None,
    threshold_label: str = "",
) -> Path:
    """Line plot, one line per entry of ``curves`` (name → values at ``x``), plus a bold ``mean`` and a
    dashed vertical line at ``threshold`` (the metric's default, labelled ``threshold_label``)."""
    fig, ax = _figure()
    if threshold is not None:
        ax.axvline(float(threshold), color="grey", linestyle="--", linewidth=1.2,
                   label=threshold_label or f"threshold {threshold:g}")
    for name, y in curves.items():
        ax.plot(x, y, label=name, linewidth=1.2)
    if mean is not None:
        ax.plot(x, mean, label="mean", color="black", linewidth=2.5)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 100)
    ax.set_xlim(min(x), max(x))
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    if curves or mean is not None or threshold is not None:
        ax.legend(fontsize=7, ncol=2, loc="lower right")
    return _save(fig, path)


def plot_projection_curves(path: str | Path, summary: Mapping, threshold_px: float | None = 5.0) -> Path:
    """2D projection accuracy vs pixel threshold, one line per object, from ``PoseEvaluator.summary()``;
    ``threshold_px`` (proj5's 5 px) marked."""
    objects = {k: v["proj_curve"] for k, v in summary["objects"].items() if v["n"] > 0}
    x = next(iter(objects.values()))["thresholds_px"] if objects else [0, 1]
    mean = summary["mean"].get("proj_curve", {}).get("accuracy")
    return plot_curves(
        path, x, {k: v["accuracy"] for k, v in objects.items()}, "threshold (px)",
        title="2D projection", mean=mean if len(objects) > 1 else None,
        threshold=threshold_px, threshold_label=f"{threshold_px:g} px" if threshold_px is not None else "",
    )


def plot_add_curves(path: str | Path, summary: Mapping, threshold: float | None = 0.1) -> Path:
    """ADD(-S) accuracy vs threshold as a fraction of the diameter, one line per object; ``threshold``
    (add10's 10 % of the diameter) marked."""
    objects = {k: v for k, v in summary["objects"].items() if v["n"] > 0}
    x = next(iter(objects.values()))["add_curve"]["fractions"] if objects else [0, 1]
    mean = summary["mean"].get("add_curve", {}).get("accuracy")
    return plot_curves(
        path, x, {f"{k} ({v['add_metric']})": v["add_curve"]["accuracy"] for k, v in objects.items()},
        "threshold (fraction of the diameter)", title="ADD(-S)", mean=mean if len(objects) > 1 else None,
        threshold=threshold, threshold_label=f"{threshold:.0%} d" if threshold is not None else "",
    )


def plot_pr_curves(path: str | Path, detection_summary: Mapping) -> Path:
    """Precision-recall curve per class from ``DetectionEvaluator.summary()`` (AP in the legend); a
    class without a correct detection has no curve (it would lie on recall 0), and with none at all the
    plot says so ("no detections yet", or how many detections matched no ground-truth box)."""
    fig, ax = _figure()
    classes = detection_summary["classes"]
    drawn = {name: c for name, c in classes.items() if max(c["recall"], default=0.0) > 0}
    for name, c in drawn.items():
        ap = next((v for k, v in c.items() if k.startswith("ap")), None)
        label = name if ap is None else f"{name} (AP {ap:.1f})"
        ax.plot(c["recall"], c["precision"], label=label, linewidth=1.2)
    if not drawn:
        n_det = sum(int(c["n_det"]) for c in classes.values())
        text = "no detections yet" if n_det == 0 else f"no correct detection yet\n({n_det} match no ground truth)"
        ax.text(0.5, 0.5, text, ha="center", va="center", fontsize=14, color="grey", transform=ax.transAxes)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.grid(True, alpha=0.3)
    ax.set_title("detection precision-recall")
    if drawn:
        ax.legend(fontsize=7, ncol=2, loc="lower left")
    return _save(fig, path)
