"""Training targets and the region loss of the single-shot pose network (DESIGN §1).

One code path serves single-object models (A = 1 anchor, C = 1 class) and multi-object models
(A anchors, C classes). Everything is vectorised over batch, objects, anchors and grid cells.

Shapes used throughout: ``B`` images, ``N`` object slots per image (padding rows have ``cls = -1``),
``A`` anchors, ``C`` classes, grid ``H × W`` cells (``S × S`` for square inputs), ``K = 9`` control
points. The raw head is ``(B, A·(2K+1+C), H, W)`` with per-anchor channels
``[x0,y0, …, x8,y8, conf, cls_0 … cls_{C-1}]`` before any activation.

Loss (all squared errors carry the conventional ½, as in the released code)::

    L = λ_pt · ½ Σ_resp Σ_k [(x̂_k − tx_k)² + (ŷ_k − ty_k)²]
      + ½ Σ_cells w_conf · (σ(conf) − tconf)²
      + λ_id · Σ_resp CE(cls logits, class)

``x̂_0 = σ(t)`` for the centroid, ``x̂_k = t`` for the corners; targets in grid-cell units relative to the
responsible cell (the cell holding the projected centroid, anchor chosen by centre-aligned IoU).
``w_conf`` is λ_conf,obj at responsible cells, 0 at other cells whose prediction already scores above
``sil_thresh`` against some ground truth, and λ_conf,noobj elsewhere. ``tconf`` is the confidence
function of the current (detached) prediction at responsible cells and 0 elsewhere.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import torch
from torch import nn

from singleshot6d.decode import NUM_KEYPOINTS, cell_offsets, one_thread, split_head


#: Anchor shapes (w, h) in grid cells of the released Occlusion model (DESIGN §1).
OCCLUSION_ANCHORS: tuple[tuple[float, float], ...] = (
    (1.4820, 2.2412),
    (2.0501, 3.1265),
    (2.3946, 4.6891),
    (3.1018, 3.9910),
    (3.4879, 5.8851),
)

ANCHOR_BOX_POINTS = ("corners", "all")
REDUCTIONS = ("image_mean", "sum")


@dataclass(frozen=True)
class LossWeights:
    """Weights of the loss terms (paper values by default).

    ``point`` = λ_pt, ``conf_object`` / ``conf_noobject`` = λ_conf in cells with / without an object,
    ``cls`` = λ_id. The two-phase schedule pretrains with :meth:`without_confidence`.
    """

    point: float = 1.0
    conf_object: float = 5.0
    conf_noobject: float = 0.1
    cls: float = 1.0

    @classmethod
    def reference(cls) -> "LossWeights":
        """The released code's weights: the no-object weight is 1 (its cfg's 0.1 is never used)."""
        return cls(point=1.0, conf_object=5.0, conf_noobject=1.0, cls=1.0)

    def without_confidence(self) -> "LossWeights":
        """The pretraining phase: λ_conf = 0 everywhere, other weights unchanged."""
        return replace(self, conf_object=0.0, conf_noobject=0.0)


def confidence_function(distance_px: torch.Tensor, threshold_px: float, sharpness: float) -> torch.Tensor:
    """The paper's confidence of a point at ``distance_px`` from its target, elementwise.

    ``c(d) = (exp(α(1 − d/d_th)) − 1) / (exp(α) − 1)`` for ``d < d_th``, else 0; α = ``sharpness``.
    Returns a tensor of the input's shape in [0, 1].
    """
    c = torch.expm1(sharpness * (1.0 - distance_px / threshold_px)) / math.expm1(sharpness)
    return torch.where(distance_px < threshold_px, c, torch.zeros_like(c))


@dataclass
class RegionTargets:
    """Targets built from one batch of ground truth against the current prediction (no gradient).

    Per object slot (B, N): ``keep`` (the object owns its cell and anchor: valid, and no later object
    of the same image takes the same cell and anchor — the later one wins, as in the released code),
    ``valid`` (a real object, not padding), ``anchor``, ``row``, ``col`` (long), ``tx``, ``ty`` (B,N,K)
    grid-cell offsets from the responsible cell, ``tconf`` (B,N) the confidence function of the
    assigned anchor's own prediction, ``cls`` (B,N) long (0 for padding).
    Per cell (B,A,H,W): ``responsible`` and ``silenced`` (bool), ``conf`` (the current σ(conf)).
    """

    valid: torch.Tensor
    keep: torch.Tensor
    anchor: torch.Tensor
    row: torch.Tensor
    col: torch.Tensor
    tx: torch.Tensor
    ty: torch.Tensor
    tconf: torch.Tensor
    cls: torch.Tensor
    responsible: torch.Tensor
    silenced: torch.Tensor
    conf: torch.Tensor

    def conf_weight(self, weights: LossWeights) -> torch.Tensor:
        """(B,A,H,W) weight of each cell's confidence error (the released code's ``conf_mask``)."""
        responsible = self.responsible.to(self.conf.dtype)
        noobject = (~(self.responsible | self.silenced)).to(self.conf.dtype)
        return responsible * float(weights.conf_object) + noobject * float(weights.conf_noobject)

    def conf_target(self) -> torch.Tensor:
        """(B,A,H,W) target confidence: ``tconf`` at responsible cells, 0 elsewhere."""
        n_cells = self.conf.numel()
        out = torch.zeros(n_cells + 1, dtype=self.conf.dtype, device=self.conf.device)
        out.scatter_(0, self._flat_index(), self.tconf.flatten())
        return out[:n_cells].view_as(self.conf)

    def dense(self) -> dict[str, torch.Tensor]:
        """Dense per-cell maps in the released code's layout (for tests and inspection).

        ``coord_mask``, ``cls_mask`` (B,A,H,W) float 0/1; ``tx``, ``ty`` (K,B,A,H,W); ``tconf``;
        ``tcls`` (B,A,H,W) float.
        """
        shape = self.conf.shape
        n_cells = self.conf.numel()
        idx = self._flat_index()

        def scatter(values: torch.Tensor) -> torch.Tensor:
            buf = torch.zeros(n_cells + 1, dtype=values.dtype, device=values.device)
            buf.scatter_(0, idx, values.flatten())
            return buf[:n_cells].view(shape)

        k = self.tx.shape[-1]
        mask = self.keep.to(self.conf.dtype)
        return {
            "coord_mask": scatter(mask),
            "cls_mask": scatter(mask),
            "tx": torch.stack([scatter(self.tx[..., i] * mask) for i in range(k)]),
            "ty": torch.stack([scatter(self.ty[..., i] * mask) for i in range(k)]),
            "tconf": scatter(self.tconf * mask),
            "tcls": scatter(self.cls.to(self.conf.dtype) * mask),
        }

    def _flat_index(self) -> torch.Tensor:
        return _flat_cell_index(self.keep, self.anchor, self.row, self.col, self.conf.shape)


def _flat_cell_index(keep, anchor, row, col, shape) -> torch.Tensor:
    """Flat (B·A·H·W) cell index of every kept object slot (B,N) → (B·N,); dropped slots point one
    past the end, so scatters into a buffer of B·A·H·W + 1 entries stay deterministic."""
    B, A, H, W = shape
    b = torch.arange(B, device=anchor.device).view(B, 1).expand_as(anchor)
    flat = ((b * A + anchor) * H + row) * W + col
    return torch.where(keep, flat, B * A * H * W).flatten()


class RegionLoss(nn.Module):
    """Targets + loss for the raw head of :class:`singleshot6d.model.YoloPose`.

    Args:
        num_classes: C.
        num_anchors: A. With ``anchors=None`` a 5-anchor model gets :data:`OCCLUSION_ANCHORS` and a
            1-anchor model needs none.
        anchors: A (w, h) pairs in grid cells (or a flat list of 2A numbers).
        conf_threshold_px: d_th of the confidence function, pixels of the original image (paper 30;
            released code 80).
        conf_sharpness: α of the confidence function (2).
        sil_thresh: cells whose prediction scores above this against any ground truth get no
            no-object penalty (0.6).
        centroid_clamp: the projected centroid (normalised image coordinates) is clamped to this range
            before choosing its cell and building targets, as the released code does.
        anchor_box_points: which points span the object's 2D box for the anchor choice: ``"corners"``
            (the 8 projected corners, the label files' ranges) or ``"all"`` (all 9 points, as the
            released multi-object code recomputes them).
        reduction: ``"image_mean"`` (sums over cells divided by the batch size, so the gradient scale
            does not depend on the batch size) or ``"sum"`` (the released code).
        weights: default :class:`LossWeights`, used when ``forward`` gets none.
    """

    def __init__(
        self,
        num_classes: int = 1,
        num_anchors: int = 1,
        anchors: Sequence[float] | Sequence[Sequence[float]] | None = None,
        conf_threshold_px: float = 30.0,
        conf_sharpness: float = 2.0,
        sil_thresh: float = 0.6,
        centroid_clamp: Sequence[float] = (0.0, 0.999),
        anchor_box_points: str = "corners",
        reduction: str = "image_mean",
        weights: LossWeights | None = None,
        num_keypoints: int = NUM_KEYPOINTS,
    ) -> None:
        super().__init__()
        if num_classes < 1 or num_anchors < 1:
            raise ValueError(f"num_classes and num_anchors must be >= 1, got {num_classes}, {num_anchors}")
        if anchor_box_points not in ANCHOR_BOX_POINTS:
            raise ValueError(f"anchor_box_points must be one of {ANCHOR_BOX_POINTS}, got {anchor_box_points!r}")
        if reduction not in REDUCTIONS:
            raise ValueError(f"reduction must be one of {REDUCTIONS}, got {reduction!r}")
        if conf_threshold_px <= 0 or conf_sharpness <= 0:
            raise ValueError("conf_threshold_px and conf_sharpness must be positive")
        self.num_classes = int(num_classes)
        self.num_anchors = int(num_anchors)
        self.num_keypoints = int(num_keypoints)
        self.conf_threshold_px = float(conf_threshold_px)
        self.conf_sharpness = float(conf_sharpness)
        self.sil_thresh = float(sil_thresh)
        lo, hi = (float(v) for v in centroid_clamp)
        self.centroid_clamp = (lo, hi)
        self.anchor_box_points = anchor_box_points
        self.reduction = reduction
        self.weights = weights if weights is not None else LossWeights()
        self.register_buffer("anchors", parse_anchors(anchors, self.num_anchors), persistent=False)

    @classmethod
    def reference(
        cls,
        num_classes: int = 1,
        num_anchors: int = 1,
        anchors: Sequence[float] | Sequence[Sequence[float]] | None = None,
        **overrides,
    ) -> "RegionLoss":
        """The released code's loss (train.py / train_multi.py of singleshotpose).

        d_th = 80 px, no-object weight 1, object weight 5, plain sums with the ½, and the anchor chosen
        from the box of all 9 points (its multi-object ``fill_truth_detection`` recomputes the ranges).
        Use it with ``image_size=(640, 480)`` (the released code's hard-coded size).

        One released behaviour is *not* reproduced: its multi-object ``build_targets`` computes the
        confidence target of an object before choosing the anchor (``best_n == -1``), i.e. from the
        prediction of the last anchor in the same cell of the previous image (of the last image for
        b = 0). Here the target is always the assigned anchor's own prediction (the py2 behaviour), so
        multi-object totals differ from the released ones by the conf term at responsible cells; the
        single-object loss is reproduced exactly. The released code also stops reading an image's labels
        at the first object whose x0 is exactly 0 (its end-of-list marker); here padding is ``cls = -1``.
        """
        kwargs = dict(
            conf_threshold_px=80.0,
            anchor_box_points="all",
            reduction="sum",
            weights=LossWeights.reference(),
        )
        kwargs.update(overrides)
        return cls(num_classes=num_classes, num_anchors=num_anchors, anchors=anchors, **kwargs)

    # ------------------------------------------------------------------ targets
    @torch.no_grad()
    def build_targets(
        self, output: torch.Tensor, targets: torch.Tensor, image_size
    ) -> RegionTargets:
        """Targets for raw ``output`` (B, A·(19+C), H, W) and ground truth ``targets`` (B, N, 19).

        ``targets`` rows are ``[cls, x0,y0, …, x8,y8]`` with points normalised by the original image
        width/height and ``cls = -1`` for padding. ``image_size`` is the original ``(width, height)`` in
        pixels: a pair, or a (B,2) tensor/array for per-image sizes; it scales the confidence function's
        distances to pixels.
        """
        with one_thread(output.device):
            return self._build_targets(output, targets, image_size)

    def _build_targets(self, output: torch.Tensor, targets: torch.Tensor, image_size) -> RegionTargets:
        raw = self._split(output).detach()
        B, A, _, H, W = raw.shape
        K = self.num_keypoints
        targets = self._check_targets(targets, B, output)
        dtype, device = output.dtype, output.device
        size = _image_size(image_size, B, dtype, device)  # (B,2) px
        conf = torch.sigmoid(raw[:, :, 2 * K])  # (B,A,H,W)

        N = targets.shape[1]
        valid = targets[..., 0] >= 0  # (B,N)
        targets = torch.where(valid.unsqueeze(-1), targets, torch.zeros_like(targets))  # padding may hold NaN
        gx = targets[..., 1 : 2 * K + 1 : 2].clone()  # (B,N,K)
        gy = targets[..., 2 : 2 * K + 2 : 2].clone()
        lo, hi = self.centroid_clamp
        gx[..., 0] = gx[..., 0].clamp(lo, hi)
        gy[..., 0] = gy[..., 0].clamp(lo, hi)

        # responsible cell (the centroid's) and anchor of every object
        col = torch.floor(gx[..., 0] * W).long().clamp(0, W - 1)
        row = torch.floor(gy[..., 0] * H).long().clamp(0, H - 1)
        anchor = self._assign_anchors(gx, gy, W, H)
        cls = torch.where(valid, targets[..., 0], 0.0).long()

        # a later object with the same cell and anchor overwrites an earlier one (released behaviour)
        key = (anchor * H + row) * W + col  # (B,N) prediction index a·H·W + cell
        later = torch.triu(torch.ones(N, N, dtype=torch.bool, device=device), diagonal=1)
        clash = (key[:, :, None] == key[:, None, :]) & valid[:, None, :] & later
        keep = valid & ~clash.any(dim=2)

        # one confidence-function evaluation for two sets of (image, object, prediction) pairs: every
        # object against its assigned anchor's own current prediction in the responsible cell (tconf),
        # and the pairs the sil_thresh screen lets through
        cb, cn, cl = self._silence_candidates(raw, gx, gy, size, valid)
        pb = torch.arange(B, device=device).repeat_interleave(N)
        pn = torch.arange(N, device=device).repeat(B)
        scores = self._pair_confidence(raw, torch.cat([pb, cb]), torch.cat([pn, cn]),
                                       torch.cat([key.flatten(), cl]), gx, gy, size)
        tconf = scores[: B * N].view(B, N)
        L = A * H * W
        best = torch.zeros(B * L, dtype=dtype, device=device)
        best.scatter_reduce_(0, cb * L + cl, scores[B * N :], reduce="amax")
        silenced = (best > self.sil_thresh).view(B, A, H, W)

        tx = gx * W - col.unsqueeze(-1).to(dtype)
        ty = gy * H - row.unsqueeze(-1).to(dtype)
        responsible = torch.zeros(B * L + 1, dtype=torch.bool, device=device)
        responsible[_flat_cell_index(keep, anchor, row, col, conf.shape)] = True
        responsible = responsible[:-1].view(B, A, H, W)
        return RegionTargets(
            valid=valid, keep=keep, anchor=anchor, row=row, col=col, tx=tx, ty=ty, tconf=tconf,
            cls=cls, responsible=responsible, silenced=silenced, conf=conf,
        )

    # ------------------------------------------------------------------ loss
    def forward(
        self,
        output: torch.Tensor,
        targets: torch.Tensor,
        image_size,
        weights: LossWeights | None = None,
    ) -> dict[str, torch.Tensor]:
        """Loss of raw ``output`` (B, A·(19+C), H, W) against ``targets`` (B, N, 19).

        ``image_size``: original ``(width, height)`` px (pair or (B,2)); ``weights``: this call's
        :class:`LossWeights` (default: the constructor's). Returns scalar tensors: ``loss`` (the total,
        = ``loss_x + loss_y + loss_conf + loss_cls``, each weighted as it enters the total) and, without
        gradient, ``n_gt`` (objects), ``n_correct`` (objects whose tconf > 0.5), ``tconf_mean`` (mean
        tconf over responsible cells), ``n_proposals`` (cells with σ(conf) > 0.25), ``n_silenced``
        (non-responsible cells exempted by ``sil_thresh``).
        """
        t = self.build_targets(output, targets, image_size)
        return self.loss_from_targets(output, t, weights)

    def loss_from_targets(
        self, output: torch.Tensor, t: RegionTargets, weights: LossWeights | None = None
    ) -> dict[str, torch.Tensor]:
        """The loss terms for prebuilt targets ``t`` (see :meth:`forward`)."""
        w = weights if weights is not None else self.weights

        def terms(out: torch.Tensor) -> tuple[torch.Tensor, ...]:
            return self._terms(out, t, w)

        with one_thread(output.device):
            if output.device.type == "cpu" and output.requires_grad and torch.is_grad_enabled():
                values = _OneThreadBackward.apply(output, terms)
            else:
                values = terms(output)
        out = dict(zip(("loss", "loss_x", "loss_y", "loss_conf", "loss_cls"), values))
        with torch.no_grad():
            keep = t.keep.to(output.dtype)
            out["n_gt"] = t.valid.sum().to(output.dtype)
            out["n_correct"] = ((t.tconf > 0.5) & t.valid).sum().to(output.dtype)
            out["tconf_mean"] = (t.tconf * keep).sum() / keep.sum().clamp(min=1)
            out["n_proposals"] = (t.conf > 0.25).sum().to(output.dtype)
            out["n_silenced"] = (t.silenced & ~t.responsible).sum().to(output.dtype)
        return out

    def _terms(self, output: torch.Tensor, t: RegionTargets, w: LossWeights) -> tuple[torch.Tensor, ...]:
        """(total, loss_x, loss_y, loss_conf, loss_cls), differentiable in ``output``."""
        B, A, D, H, W = self._split(output).shape
        K = self.num_keypoints
        keep = t.keep.to(output.dtype)
        # one gather for all the values the loss reads (every conf logit; the responsible cells' points
        # and class logits): its backward writes the gradient in one pass over the output
        dev = output.device
        cells = torch.arange(H * W, device=dev)
        conf_index = ((torch.arange(B * A, device=dev).view(B * A, 1) * D + 2 * K) * (H * W) + cells).flatten()
        d = torch.cat([torch.arange(2 * K, device=dev), torch.arange(2 * K + 1, D, device=dev)])
        first = ((torch.arange(B, device=dev).view(B, 1) * A + t.anchor) * D) * (H * W) + t.row * W + t.col  # (B,N)
        picked_index = (first.unsqueeze(-1) + d * (H * W)).flatten()  # (B·N·(D−1),)
        values = torch.take(output, torch.cat([conf_index, picked_index]))
        conf = torch.sigmoid(values[: conf_index.numel()]).view(B, A, H, W)
        picked = values[conf_index.numel() :].view(B, -1, D - 1)  # (B,N,2K+C) at responsible cells
        # points: σ for the centroid, identity for the corners; (B,N,K,2) squared errors
        pred = torch.cat([torch.sigmoid(picked[..., :2]), picked[..., 2 : 2 * K]], dim=-1)
        target = torch.stack([t.tx, t.ty], dim=-1).flatten(-2)
        sq = (pred - target).square().view(B, -1, K, 2)
        loss_xy = (w.point * 0.5) * torch.einsum("bnkc,bn->c", sq, keep)

        loss_conf = 0.5 * (t.conf_weight(w) * (conf - t.conf_target()).square()).sum()

        logits = picked[..., 2 * K :]  # (B,N,C); cross-entropy = logsumexp − logit of the class
        ce = torch.logsumexp(logits, dim=-1) - torch.gather(logits, -1, t.cls.unsqueeze(-1)).squeeze(-1)
        loss_cls = w.cls * (keep * ce).sum()

        scale = 1.0 / B if self.reduction == "image_mean" else 1.0
        parts = (loss_xy[0] * scale, loss_xy[1] * scale, loss_conf * scale, loss_cls * scale)
        return (parts[0] + parts[1] + parts[2] + parts[3], *parts)

    # ------------------------------------------------------------------ helpers
    def _split(self, output: torch.Tensor) -> torch.Tensor:
        return split_head(output, self.num_classes, self.num_anchors, self.num_keypoints)

    def _check_targets(self, targets: torch.Tensor, batch: int, output: torch.Tensor) -> torch.Tensor:
        width = 1 + 2 * self.num_keypoints
        if targets.ndim != 3 or targets.shape[0] != batch or targets.shape[2] != width:
            raise ValueError(
                f"targets must be (B={batch}, N, {width}) rows [cls, x0,y0, ...], got {tuple(targets.shape)}"
            )
        targets = targets.to(device=output.device, dtype=output.dtype)
        cls = targets[..., 0]
        bad = (cls >= 0) & ((cls >= self.num_classes) | (cls != torch.round(cls)))
        if bool(bad.any()):
            raise ValueError(
                f"targets hold class ids outside 0..{self.num_classes - 1}: "
                f"{sorted(set(cls[bad].tolist()))} (padding rows must have cls = -1)"
            )
        return targets

    def _mean_confidence(self, distance_px: torch.Tensor, dim: int) -> torch.Tensor:
        """Mean over the points along ``dim`` of the confidence function of their distances (px)."""
        return confidence_function(distance_px, self.conf_threshold_px, self.conf_sharpness).mean(dim=dim)

    def _pair_confidence(self, raw, b, n, l, gx, gy, size) -> torch.Tensor:
        """(M,) mean over the K points of the confidence function of prediction ``l`` (index a·H·W +
        cell) of image ``b`` against object ``n`` — index tensors (M,) — from the split head ``raw``
        (B,A,D,H,W), objects ``gx``, ``gy`` (B,N,K) normalised and image sizes ``size`` (B,2) px."""
        B, A, D, H, W = raw.shape
        K = self.num_keypoints
        a, cell = l // (H * W), l % (H * W)
        channel = torch.arange(2 * K, device=raw.device)
        t = torch.take(raw, ((b * A + a).unsqueeze(1) * D + channel) * (H * W) + cell.unsqueeze(1))  # (M,2K)
        i, j = (cell % W).to(raw.dtype).unsqueeze(1), (cell // W).to(raw.dtype).unsqueeze(1)
        tx, ty = t[:, 0::2].clone(), t[:, 1::2].clone()
        tx[:, 0], ty[:, 0] = torch.sigmoid(tx[:, 0]), torch.sigmoid(ty[:, 0])
        obj = b * gx.shape[1] + n
        wh = size.index_select(0, b)
        dx = ((tx + i) * (1.0 / W) - gx.flatten(0, 1).index_select(0, obj)) * wh[:, 0:1]  # (M,K) px
        dy = ((ty + j) * (1.0 / H) - gy.flatten(0, 1).index_select(0, obj)) * wh[:, 1:2]
        return self._mean_confidence(torch.sqrt(dx * dx + dy * dy), dim=-1)

    def _silence_candidates(self, raw, gx, gy, size, valid) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(image, object, prediction) index triples (M,) that may score > ``sil_thresh``: a superset of
        the pairs that do, whose exact score :meth:`_pair_confidence` then computes.

        A mean over K points exceeds ``sil_thresh`` only if more than K·sil_thresh of them lie within
        d_th (each contributes at most 1/K): at least ``need`` = ⌊K·sil_thresh⌋ + 1 points, so at least
        r = need − (K − s) of any s points. The screen counts, for the first s = min(K, K − need + 2)
        points (r = 2, or r = 1 when need = 1), those within d_th of every (prediction, object) pair,
        with squared distances only, one point at a time into reused (B,N,A·H·W) buffers. The dense
        B·N·A·K·H·W computation is several times slower at batch 32 with 8 objects, and a screen with
        r = 1 passes ~5× more pairs.
        """
        B, A, _, H, W = raw.shape
        K, N = self.num_keypoints, gx.shape[1]
        need = max(1, math.floor(K * self.sil_thresh - 1e-6) + 1)  # (rounded down: conservative)
        if N == 0 or need > K:
            empty = torch.zeros(0, dtype=torch.long, device=raw.device)
            return empty, empty, empty
        s = min(K, K - need + 2)  # the points screened
        r = need - (K - s)
        # the first s points of every prediction in px, (B,A,s,2,H·W), in the head's own layout
        t = raw[:, :, : 2 * s].reshape(B, A, s, 2, H * W)
        grid = cell_offsets(H, W, raw).view(2, H * W)
        scale = (size / torch.tensor([W, H], dtype=raw.dtype, device=raw.device)).view(B, 1, 1, 2, 1)
        pts = (t + grid).mul_(scale)
        pts[:, :, 0] = (torch.sigmoid(t[:, :, 0]) + grid).mul_(scale[:, :, 0])
        # (B,N,1,1) px per point; padding objects infinitely far, so that no pair with them passes
        far = torch.where(valid, 0.0, float("inf")).unsqueeze(-1)
        gxs = (gx[..., :s] * size[:, 0:1, None] + far).view(B, N, 1, s, 1)
        gys = (gy[..., :s] * size[:, 1:2, None]).view(B, N, 1, s, 1)
        # the r-th smallest squared distance over the s points, per pair: r = 1 the minimum, r = 2 the
        # second smallest. Images in chunks of ~2^17 pairs, so that the buffers stay in cache (2× faster
        # at batch 32), and in-place clamps only: on the CPU here they are several times faster than
        # minimum/maximum, and comparisons to bool than both.
        L = A * H * W
        chunk = max(1, (1 << 17) // max(1, N * L))
        d2, dy, tmp, first, second = (torch.empty(min(chunk, B), N, A, H * W, dtype=raw.dtype, device=raw.device)
                                      for _ in range(5))
        screen = (self.conf_threshold_px * (1 + 1e-4)) ** 2  # conservative against rounding
        found = []
        for start in range(0, B, chunk):
            c = slice(start, min(B, start + chunk))
            n_img = c.stop - c.start
            d2_, dy_, tmp_, first_, second_ = (x[:n_img] for x in (d2, dy, tmp, first, second))
            second_.fill_(float("inf"))
            for k in range(s):
                out = first_ if k == 0 else d2_
                torch.sub(pts[c, None, :, k, 0], gxs[c, :, :, k], out=out).square_()
                out.addcmul_(torch.sub(pts[c, None, :, k, 1], gys[c, :, :, k], out=dy_), dy_)
                if k:
                    if r == 2:
                        second_.clamp_(max=torch.clamp(first_, min=d2_, out=tmp_))
                    first_.clamp_(max=d2_)
            score = (second_ if r == 2 else first_).view(n_img, N, L)
            # predictions near some object first (a (images, A·H·W) test), then their objects
            b, l = torch.nonzero(score.amin(1) < screen, as_tuple=True)
            i, n = torch.nonzero(score[b, :, l] < screen, as_tuple=True)
            found.append((b[i] + start, n, l[i]))
        return tuple(torch.cat(parts) for parts in zip(*found))

    def _assign_anchors(self, gx: torch.Tensor, gy: torch.Tensor, W: int, H: int) -> torch.Tensor:
        """Anchor (B,N) whose shape has the best centre-aligned IoU with each object's 2D box."""
        if self.num_anchors == 1:
            return torch.zeros(gx.shape[:2], dtype=torch.long, device=gx.device)
        first = 1 if self.anchor_box_points == "corners" else 0
        bw = (gx[..., first:].amax(-1) - gx[..., first:].amin(-1)) * W
        bh = (gy[..., first:].amax(-1) - gy[..., first:].amin(-1)) * H
        anchors = self.anchors.to(gx)
        return centred_iou(torch.stack([bw, bh], -1), anchors).argmax(-1)


class _OneThreadBackward(torch.autograd.Function):
    """``fn(output)`` with its backward, too, run on one intra-op thread (CPU).

    The loss's backward is a few small ops (and one fill of the output's gradient); each parallel
    region costs more than it saves and, when other processes keep the cores busy, can wait
    milliseconds for a thread (measured 30–80 ms instead of ~2 ms). Gradients are unchanged: the
    inner graph is differentiated by autograd as usual.
    """

    @staticmethod
    def forward(ctx, output: torch.Tensor, fn) -> tuple[torch.Tensor, ...]:
        with torch.enable_grad():
            inner = output.detach().requires_grad_(True)
            values = fn(inner)
        ctx.inner, ctx.values = inner, values
        return tuple(v.detach() for v in values)

    @staticmethod
    def backward(ctx, *grads: torch.Tensor):
        inner = ctx.inner
        inner.grad = None
        with one_thread(inner.device):
            # retain: the inner graph lives exactly as long as this node (outer retain_graph works)
            torch.autograd.backward(ctx.values, grads, retain_graph=True)
        grad, inner.grad = inner.grad, None
        return grad, None


def centred_iou(boxes: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """IoU of centre-aligned boxes: ``boxes`` (..., 2) and ``anchors`` (A, 2) as (w, h) → (..., A)."""
    w, h = boxes[..., 0:1], boxes[..., 1:2]
    aw, ah = anchors[:, 0], anchors[:, 1]
    inter = torch.minimum(w, aw) * torch.minimum(h, ah)
    union = w * h + aw * ah - inter
    return torch.where(union > 0, inter / union.clamp(min=1e-12), torch.zeros_like(inter))


def parse_anchors(anchors, num_anchors: int) -> torch.Tensor:
    """(A,2) float tensor of anchor (w, h) in grid cells from pairs or a flat list.

    ``None`` gives :data:`OCCLUSION_ANCHORS` for A = 5 and a unit placeholder for A = 1 (one anchor
    needs no shape); any other A needs explicit anchors.
    """
    if anchors is None or (hasattr(anchors, "__len__") and len(anchors) == 0):
        if num_anchors == 1:
            return torch.ones(1, 2)
        if num_anchors == len(OCCLUSION_ANCHORS):
            return torch.tensor(OCCLUSION_ANCHORS, dtype=torch.float32)
        raise ValueError(f"{num_anchors} anchors need explicit (w, h) anchors (e.g. from singleshot6d.anchors)")
    a = torch.as_tensor([list(p) for p in anchors] if _is_nested(anchors) else list(anchors), dtype=torch.float32)
    a = a.reshape(-1, 2)
    if len(a) != num_anchors:
        raise ValueError(f"got {len(a)} anchors (w, h) but num_anchors = {num_anchors}")
    if not bool((a > 0).all()):
        raise ValueError(f"anchor sizes must be positive, got {a.tolist()}")
    return a


def _is_nested(seq) -> bool:
    try:
        return len(seq) > 0 and hasattr(seq[0], "__len__")
    except TypeError:
        return False


def _image_size(image_size, batch: int, dtype, device) -> torch.Tensor:
    """(B,2) tensor of original (width, height) px from a pair or per-image sizes."""
    size = torch.as_tensor(image_size, dtype=dtype, device=device)
    if size.shape == (2,):
        size = size.expand(batch, 2)
    if size.shape != (batch, 2):
        raise ValueError(f"image_size must be (width, height) or ({batch}, 2), got shape {tuple(size.shape)}")
    return size
