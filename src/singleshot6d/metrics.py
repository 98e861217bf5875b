"""Pose metrics of the paper (docs/metrics.md) and the evaluator. Detection AP is
:mod:`singleshot6d.core.detection`, the BOP results CSV :mod:`singleshot6d.core.bop_csv`.

Conventions: ``x_cam = R @ x_model + t``; rotations (3,3), translations (3,) in metres, image points
in pixels, angles in degrees where the name says so. Accuracies are percentages (0–100). Every pose
metric has a per-pose function (the contract in docs/metrics.md) and a batched version over B poses
(``R`` (B,3,3), ``t`` (B,3)) that the evaluator uses; the per-pose one is the batched one with B = 1.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Hashable, Mapping, Sequence

import numpy as np

from singleshot6d.geometry import ObjectModel
from singleshot6d.core.raster import as_vertices, is_closed_outward, render_mask

if TYPE_CHECKING:
    from singleshot6d.core.nearest import VertexGrid


# ----------------------------------------------------------------------------- input checks
def _rotations(R: np.ndarray, name: str) -> np.ndarray:
    """(B,3,3) float64 matrices (rotations or camera matrices) or a clear error."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3) or R.ndim != 3:
        raise ValueError(f"{name} must be a (B,3,3) stack of matrices, got shape {R.shape}")
    return R


def _translations(t: np.ndarray, name: str) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"{name} must be (B,3) translations, got shape {t.shape}")
    return t


def _batch(R_gt, t_gt, R_est, t_est):
    R_gt, R_est = _rotations(R_gt, "R_gt"), _rotations(R_est, "R_est")
    t_gt, t_est = _translations(t_gt, "t_gt"), _translations(t_est, "t_est")
    if not len(R_gt) == len(t_gt) == len(R_est) == len(t_est):
        raise ValueError(
            f"pose batches differ in length: R_gt {len(R_gt)}, t_gt {len(t_gt)}, "
            f"R_est {len(R_est)}, t_est {len(t_est)}"
        )
    return R_gt, t_gt, R_est, t_est


def _transform(vertices: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Transformed points component-major (B,3,N): ``R[b] @ x + t[b]`` for model points (N,3).

    One BLAS product (3B,3)·(3,N); the component-major layout keeps the per-point norms cheap.
    """
    B = len(R)
    out = (R.reshape(3 * B, 3) @ vertices.T).reshape(B, 3, len(vertices))
    out += t[:, :, None]
    return out


def _norms(d: np.ndarray) -> np.ndarray:
    """Euclidean norms (B,N) of component-major vectors (B,3,N)."""
    return np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + d[:, 2] ** 2)


def _one(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(R, dtype=np.float64)[None], np.asarray(t, dtype=np.float64).reshape(1, -1)


# ----------------------------------------------------------------------------- batched errors
def projection_errors(vertices, K, R_gt, t_gt, R_est, t_est) -> np.ndarray:
    """2D projection error (B,) px: mean over vertices of the pixel distance between both projections.

    ``vertices`` (N,3) m; ``K`` (3,3) or (B,3,3); ``R_*`` (B,3,3); ``t_*`` (B,3) m.
    """
    v = as_vertices(vertices)
    R_gt, t_gt, R_est, t_est = _batch(R_gt, t_gt, R_est, t_est)
    K = np.asarray(K, dtype=np.float64)
    K = np.broadcast_to(K, (len(R_gt), 3, 3)) if K.shape == (3, 3) else _rotations(K, "K")
    # project through P = K [R | t], then divide by depth
    uvw_gt = _transform(v, K @ R_gt, (K @ t_gt[:, :, None])[:, :, 0])
    uvw_est = _transform(v, K @ R_est, (K @ t_est[:, :, None])[:, :, 0])
    du = uvw_gt[:, 0] / uvw_gt[:, 2] - uvw_est[:, 0] / uvw_est[:, 2]
    dv = uvw_gt[:, 1] / uvw_gt[:, 2] - uvw_est[:, 1] / uvw_est[:, 2]
    return np.sqrt(du**2 + dv**2).mean(-1)


def add_errors(vertices, R_gt, t_gt, R_est, t_est) -> np.ndarray:
    """ADD (B,) in the vertices' unit (m): mean over vertices of ‖(R x + t) − (R̂ x + t̂)‖.

    Uses ``(R − R̂) x + (t − t̂)``, one transform instead of two.
    """
    v = as_vertices(vertices)
    R_gt, t_gt, R_est, t_est = _batch(R_gt, t_gt, R_est, t_est)
    return _norms(_transform(v, R_gt - R_est, t_gt - t_est)).mean(-1)


def adds_errors(vertices, R_gt, t_gt, R_est, t_est, grid: VertexGrid | None = None) -> np.ndarray:
    """ADD-S (B,) m: mean over x of min over y ‖(R x + t) − (R̂ y + t̂)‖ (exact nearest neighbour).

    The distance is rigid-invariant, so each ground-truth point is mapped into the estimated model
    frame, ``R̂ᵀ (R x + t − t̂)``, and looked up in one index of the model vertices, the same for
    every pose (:mod:`singleshot6d.core.nearest`): :func:`~singleshot6d.core.nearest.model_grid` builds it
    once per vertex array and caches it. ``grid`` (:func:`~singleshot6d.core.nearest.vertex_grid` of exactly ``vertices``) overrides
    the cache.
    """
    from singleshot6d.core.nearest import model_grid, nearest_distances  # numba: imported when ADD-S is first needed

    v = as_vertices(vertices)
    R_gt, t_gt, R_est, t_est = _batch(R_gt, t_gt, R_est, t_est)
    grid = model_grid(v) if grid is None else grid
    R_rel = np.transpose(R_est, (0, 2, 1)) @ R_gt
    t_rel = np.einsum("bji,bj->bi", R_est, t_gt - t_est)
    query = _transform(v, R_rel, t_rel).transpose(0, 2, 1).reshape(-1, 3)
    return nearest_distances(grid, query).reshape(len(R_gt), len(v)).mean(-1)


def rotation_errors_deg(R_gt, R_est) -> np.ndarray:
    """Rotation angle (B,) deg of ``R_gt R_estᵀ``: arccos((tr − 1)/2), argument clipped to [−1, 1]."""
    R_gt, R_est = _rotations(R_gt, "R_gt"), _rotations(R_est, "R_est")
    trace = np.einsum("bij,bij->b", R_gt, R_est)  # tr(A Bᵀ) = Σ A∘B
    return np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))


def translation_errors(t_gt, t_est) -> np.ndarray:
    """Euclidean distance (B,) between translations (B,3), in their unit (m)."""
    t_gt, t_est = _translations(t_gt, "t_gt"), _translations(t_est, "t_est")
    return np.linalg.norm(t_gt - t_est, axis=-1)


# ----------------------------------------------------------------------------- per-pose contract
def projection_error(vertices, K, R_gt, t_gt, R_est, t_est) -> float:
    """2D projection error in px of one pose (see :func:`projection_errors`)."""
    return float(projection_errors(vertices, K, *_one(R_gt, t_gt), *_one(R_est, t_est))[0])


def add_error(vertices, R_gt, t_gt, R_est, t_est) -> float:
    """ADD of one pose in m (see :func:`add_errors`)."""
    return float(add_errors(vertices, *_one(R_gt, t_gt), *_one(R_est, t_est))[0])


def adds_error(vertices, R_gt, t_gt, R_est, t_est) -> float:
    """ADD-S of one pose in m (see :func:`adds_errors`)."""
    return float(adds_errors(vertices, *_one(R_gt, t_gt), *_one(R_est, t_est))[0])


def rotation_error_deg(R_gt, R_est) -> float:
    """Angle in degrees of the rotation between ``R_gt`` (3,3) and ``R_est`` (3,3)."""
    return float(rotation_errors_deg(np.asarray(R_gt)[None], np.asarray(R_est)[None])[0])


def translation_error(t_gt, t_est) -> float:
    """Distance between two translations (3,), in their unit (m)."""
    return float(translation_errors(np.reshape(t_gt, (1, 3)), np.reshape(t_est, (1, 3)))[0])


# ----------------------------------------------------------------------------- silhouettes and IoU
def mask_iou(
    vertices, faces, K, R_gt, t_gt, R_est, t_est, image_size=(640, 480), closed: bool = False
) -> float:
    """IoU of the rendered silhouettes (see :func:`render_mask`) under both poses, in [0, 1].

    ``faces`` (F,3) must be non-empty. Returns 0 when neither silhouette reaches the image.
    """
    f = np.asarray(faces)
    if f.size == 0:
        raise ValueError("mask_iou needs mesh faces; this object has none (a point cloud)")
    a = render_mask(vertices, f, K, R_gt, t_gt, image_size, closed)
    b = render_mask(vertices, f, K, R_est, t_est, image_size, closed)
    union = int(np.count_nonzero(a | b))
    return float(np.count_nonzero(a & b)) / union if union else 0.0


# ----------------------------------------------------------------------------- evaluator
def _percent(correct: np.ndarray, n: int) -> float | None:
    return 100.0 * float(np.count_nonzero(correct)) / n if n else None


def _stat(values: np.ndarray, fn) -> float | None:
    return float(fn(values)) if len(values) else None


@dataclass
class _Record:
    K: np.ndarray
    R_gt: np.ndarray
    t_gt: np.ndarray
    R_est: np.ndarray | None
    t_est: np.ndarray | None
    image_key: Hashable
    image_size: tuple[int, int] | None


class PoseEvaluator:
    """Accumulates ground-truth / estimated poses per object and summarises the paper's metrics.

    Args:
        objects: class index → :class:`~singleshot6d.geometry.ObjectModel` (vertices, faces,
            diameter in m, ``symmetric`` selects ADD-S).
        proj_threshold_px: 2D projection threshold (paper 5 px), key ``proj5``.
        proj_curve_px: thresholds of the 2D projection accuracy curve (0…50 px).
        add_fractions: ADD(-S) thresholds as fractions of the diameter, keys ``add10`` ``add30`` ``add50``.
        add_curve_fractions: thresholds of the ADD(-S) accuracy curve (fractions of the diameter).
        max_translation_m, max_rotation_deg: the 5cm5° criterion, key ``5cm5deg``.
        iou_threshold: silhouette IoU must exceed it (0.5), key ``iou50``.
        adds_for_symmetric: ADD-S for objects flagged symmetric (True); False reproduces the
            released code, which scored eggbox and glue with plain ADD.
        compute_iou: render silhouettes (the slowest metric, docs/metrics.md); False leaves ``iou50`` None.
            Watertight outward meshes are rendered front faces only (:func:`is_closed_outward`).
        image_size: (width, height) px of the silhouettes for the ``add`` calls that give none; the mask
            IoU (``compute_iou``) needs one of the two.

    ``add`` with no estimate (``R_est`` None, or a non-finite one) records a failure: it counts in
    every accuracy (as incorrect) and in ``n_missing``, but not in the mean/median errors, which are
    over the poses that have an estimate. Objects without faces get ``iou50`` None (IoU skipped).
    Correct means: projection < threshold, ADD(-S) < fraction·diameter, translation < 5 cm and
    rotation < 5°, IoU > threshold.
    """

    def __init__(
        self,
        objects: Mapping[int, ObjectModel],
        proj_threshold_px: float = 5.0,
        proj_curve_px: Sequence[float] = tuple(range(51)),
        add_fractions: Sequence[float] = (0.1, 0.3, 0.5),
        add_curve_fractions: Sequence[float] = tuple(i / 100 for i in range(51)),
        max_translation_m: float = 0.05,
        max_rotation_deg: float = 5.0,
        iou_threshold: float = 0.5,
        adds_for_symmetric: bool = True,
        compute_iou: bool = True,
        image_size: tuple[int, int] | None = None,
    ) -> None:
        self.objects = dict(objects)
        self.proj_threshold_px = float(proj_threshold_px)
        self.proj_curve_px = np.asarray(proj_curve_px, dtype=np.float64)
        self.add_fractions = tuple(float(f) for f in add_fractions)
        self.add_curve_fractions = np.asarray(add_curve_fractions, dtype=np.float64)
        self.max_translation_m = float(max_translation_m)
        self.max_rotation_deg = float(max_rotation_deg)
        self.iou_threshold = float(iou_threshold)
        self.adds_for_symmetric = bool(adds_for_symmetric)
        self.compute_iou = bool(compute_iou)
        self.image_size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        self._records: dict[int, list[_Record]] = {cls: [] for cls in self.objects}
        self._closed: dict[int, bool] = {}

    # keys ---------------------------------------------------------------------------------
    @property
    def proj_key(self) -> str:
        return f"proj{self.proj_threshold_px:g}"

    def add_key(self, fraction: float) -> str:
        return f"add{round(100 * fraction):d}"

    @property
    def iou_key(self) -> str:
        return f"iou{round(100 * self.iou_threshold):d}"

    @property
    def cm_deg_key(self) -> str:
        return f"{100 * self.max_translation_m:g}cm{self.max_rotation_deg:g}deg"

    def metric_keys(self) -> list[str]:
        """The scalar accuracy keys (percentages): ``proj5 add10 add30 add50 5cm5deg iou50`` by default."""
        return [self.proj_key, *map(self.add_key, self.add_fractions), self.cm_deg_key, self.iou_key]

    def scalar_keys(self) -> list[str]:
        """:meth:`metric_keys` and ``proj_auc``, the mean of the 2D projection accuracy curve (%, over
        ``proj_curve_px``): a smooth summary that still moves when ``proj5`` ties."""
        return [*self.metric_keys(), "proj_auc"]

    # accumulation -------------------------------------------------------------------------
    def add(
        self,
        cls: int,
        K: np.ndarray,
        R_gt: np.ndarray,
        t_gt: np.ndarray,
        R_est: np.ndarray | None = None,
        t_est: np.ndarray | None = None,
        image_key: Hashable = None,
        image_size: tuple[int, int] | None = None,
    ) -> None:
        """Record one ground-truth instance of class ``cls`` and its estimate (None = no estimate)."""
        if cls not in self.objects:
            raise KeyError(f"class {cls} is not one of the evaluated objects {sorted(self.objects)}")
        R_gt = np.asarray(R_gt, dtype=np.float64).reshape(3, 3)
        t_gt = np.asarray(t_gt, dtype=np.float64).reshape(3)
        if not (np.isfinite(R_gt).all() and np.isfinite(t_gt).all()):
            raise ValueError(f"ground-truth pose of class {cls} (image {image_key!r}) is not finite")
        if (R_est is None) != (t_est is None):
            raise ValueError("give both R_est and t_est, or neither (no estimate)")
        if R_est is not None:
            R_est = np.asarray(R_est, dtype=np.float64).reshape(3, 3)
            t_est = np.asarray(t_est, dtype=np.float64).reshape(3)
            if not (np.isfinite(R_est).all() and np.isfinite(t_est).all()):
                R_est = t_est = None  # a non-finite estimate is no estimate
        size = self.image_size if image_size is None else (int(image_size[0]), int(image_size[1]))
        if size is None and self.compute_iou:
            raise ValueError("PoseEvaluator: the mask IoU needs the image size (width, height) px: give image_size "
                             "to PoseEvaluator or to add()")
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        self._records[cls].append(_Record(K, R_gt, t_gt, R_est, t_est, image_key, size))

    def __len__(self) -> int:
        return sum(len(r) for r in self._records.values())

    def reset(self) -> None:
        """Forget all recorded poses (e.g. at the start of a validation epoch)."""
        self._records = {cls: [] for cls in self.objects}

    def state(self) -> dict[int, list]:
        """The recorded poses (picklable), to send to another process and :meth:`merge` there."""
        return self._records

    def merge(self, states: Sequence[dict[int, list]]) -> None:
        """Replace the records by the concatenation of ``states`` (e.g. every DDP rank's, in rank order)."""
        self._records = {cls: [r for st in states for r in st.get(cls, [])] for cls in self.objects}

    # computation --------------------------------------------------------------------------
    def uses_adds(self, cls: int) -> bool:
        return self.adds_for_symmetric and self.objects[cls].symmetric

    def errors(self, cls: int, chunk: int = 32) -> dict[str, np.ndarray]:
        """Per-pose errors of class ``cls`` over the poses with an estimate, in record order.

        Keys: ``index`` (record indices), ``proj_px``, ``add_m`` (ADD or ADD-S, as evaluated),
        ``rot_deg``, ``trans_m`` and, when computed, ``iou``; all (M,).
        """
        obj = self.objects[cls]
        recs = self._records[cls]
        index = np.array([i for i, r in enumerate(recs) if r.R_est is not None], dtype=np.int64)
        out: dict[str, list[np.ndarray]] = {"proj_px": [], "add_m": [], "rot_deg": [], "trans_m": []}
        adds = self.uses_adds(cls)
        for start in range(0, len(index), chunk):
            sel = [recs[i] for i in index[start : start + chunk]]
            K = np.stack([r.K for r in sel])
            R_gt, t_gt = np.stack([r.R_gt for r in sel]), np.stack([r.t_gt for r in sel])
            R_est, t_est = np.stack([r.R_est for r in sel]), np.stack([r.t_est for r in sel])
            out["proj_px"].append(projection_errors(obj.vertices, K, R_gt, t_gt, R_est, t_est))
            if adds:
                out["add_m"].append(adds_errors(obj.vertices, R_gt, t_gt, R_est, t_est))
            else:
                out["add_m"].append(add_errors(obj.vertices, R_gt, t_gt, R_est, t_est))
            out["rot_deg"].append(rotation_errors_deg(R_gt, R_est))
            out["trans_m"].append(translation_errors(t_gt, t_est))
        result = {k: np.concatenate(v) if v else np.zeros(0) for k, v in out.items()}
        result["index"] = index
        if self.compute_iou and len(obj.faces):
            if cls not in self._closed:
                self._closed[cls] = is_closed_outward(obj.vertices, obj.faces)
            closed = self._closed[cls]
            result["iou"] = np.array(
                [
                    mask_iou(obj.vertices, obj.faces, r.K, r.R_gt, r.t_gt, r.R_est, r.t_est, r.image_size, closed)
                    for r in (recs[i] for i in index)
                ],
                dtype=np.float64,
            )
        return result

    def object_summary(self, cls: int) -> dict:
        """Summary of one object: accuracies (%), curves, mean/median errors, counts."""
        obj = self.objects[cls]
        n = len(self._records[cls])
        err = self.errors(cls)
        m = len(err["index"])
        has_iou = "iou" in err
        res: dict = {
            "name": obj.name,
            "cls": int(cls),
            "obj_id": int(obj.obj_id),
            "diameter_m": float(obj.diameter),
            "add_metric": "ADD-S" if self.uses_adds(cls) else "ADD",
            "n": n,
            "n_missing": n - m,
            self.proj_key: _percent(err["proj_px"] < self.proj_threshold_px, n),
        }
        for f in self.add_fractions:
            res[self.add_key(f)] = _percent(err["add_m"] < f * obj.diameter, n)
        res[self.cm_deg_key] = _percent(
            (err["trans_m"] < self.max_translation_m) & (err["rot_deg"] < self.max_rotation_deg), n
        )
        res[self.iou_key] = _percent(err["iou"] > self.iou_threshold, n) if has_iou else None
        res["proj_curve"] = {
            "thresholds_px": self.proj_curve_px.tolist(),
            "accuracy": [_percent(err["proj_px"] < th, n) for th in self.proj_curve_px],
        }
        res["proj_auc"] = float(np.mean(res["proj_curve"]["accuracy"])) if n else None
        res["add_curve"] = {
            "fractions": self.add_curve_fractions.tolist(),
            "accuracy": [_percent(err["add_m"] < f * obj.diameter, n) for f in self.add_curve_fractions],
        }
        for key, unit in (("proj", "px"), ("add", "m"), ("rot", "deg"), ("trans", "m")):
            values = err[f"{key}_{unit}"]
            res[f"{key}_err_mean_{unit}"] = _stat(values, np.mean)
            res[f"{key}_err_median_{unit}"] = _stat(values, np.median)
        res["iou_mean"] = _stat(err["iou"], np.mean) if has_iou else None
        return res

    def summary(self) -> dict:
        """``{"objects": {name: object summary}, "mean": {...}}``.

        ``mean`` averages each accuracy and curve over the objects that have poses (``iou50`` over
        those that have faces; None if none), and sums ``n`` and ``n_missing``. Accuracies are
        percentages; an object without poses has None accuracies and is left out of the mean.
        """
        per = {}
        for cls, obj in self.objects.items():
            name = obj.name if obj.name not in per else f"{obj.name}_{cls}"
            per[name] = self.object_summary(cls)
        used = [s for s in per.values() if s["n"] > 0]
        mean: dict = {"n": sum(s["n"] for s in per.values()), "n_missing": sum(s["n_missing"] for s in per.values())}
        for key in self.scalar_keys():
            vals = [s[key] for s in used if s[key] is not None]
            mean[key] = float(np.mean(vals)) if vals else None
        for curve in ("proj_curve", "add_curve"):
            if used:
                axis = "thresholds_px" if curve == "proj_curve" else "fractions"
                acc = np.mean([s[curve]["accuracy"] for s in used], axis=0)
                mean[curve] = {axis: used[0][curve][axis], "accuracy": acc.tolist()}
        return {"objects": per, "mean": mean}

    def flat_summary(self, summary: dict | None = None) -> dict[str, float]:
        """Scalar metrics for a logger: ``proj5`` … (mean over objects) and ``<name>/proj5`` …;
        keys whose value is None or NaN are left out."""
        summary = self.summary() if summary is None else summary
        flat: dict[str, float] = {}
        for prefix, block in [("", summary["mean"])] + [(f"{k}/", v) for k, v in summary["objects"].items()]:
            for key in self.scalar_keys() + ["n_missing"]:
                value = block.get(key)
                if value is not None and not (isinstance(value, float) and math.isnan(value)):
                    flat[prefix + key] = float(value)
        return flat
