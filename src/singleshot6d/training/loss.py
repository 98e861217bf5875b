"""Training targets and the region loss of the single-shot pose network (docs/method.md).

One code path serves single-object models (A = 1 anchor, C = 1 class) and multi-object models
(A anchors, C classes). Everything is vectorised over batch, objects, anchors and grid cells.

Shapes used throughout: ``B`` images, ``N`` object slots per image (padding rows have ``cls = -1``),
``A`` anchors, ``C`` classes, grid ``H × W`` cells (``S × S`` for square inputs), ``K = 9`` control
points. The raw head is ``(B, A·(2K+1+C), H, W)`` with per-anchor channels
``[x0,y0, …, x8,y8, conf, cls_0 … cls_{C-1}]`` before any activation.

Loss (all squared errors carry the conventional ½, as in the released code)::

    L = λ_pt · Σ_resp Σ_k [ρ(x̂_k − tx_k) + ρ(ŷ_k − ty_k)]
      + ½ Σ_cells w_conf · (σ(conf) − tconf)²
      + λ_id · Σ_resp CE(cls logits, class)

``ρ(e) = ½ e²`` (the paper's MSE; ``point_loss="smooth_l1"``: the Huber form of :data:`POINT_LOSSES`),
``x̂_0 = σ(t)`` for the centroid, ``x̂_k = t`` for the corners; targets in grid-cell units relative to the
responsible cell (the cell holding the projected centroid, anchor chosen by centre-aligned IoU).
``w_conf`` is λ_conf,obj at responsible cells, 0 at other cells whose prediction already scores above
``sil_thresh`` against some ground truth, and λ_conf,noobj elsewhere. ``tconf`` is the confidence
function of the current (detached) prediction at responsible cells and 0 elsewhere.
"""
from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn

from singleshot6d.model.anchors import BOX_POINTS, centred_iou, parse_anchors
from singleshot6d.model.head import NUM_KEYPOINTS, cell_offsets, split_head
from singleshot6d.core.threads import one_thread
from singleshot6d.training.targets import (AnalyticGradient, HeadGradient, LossWeights, RegionTargets,
                                           confidence_function, flat_cell_index)


REDUCTIONS = ("image_mean", "sum")
#: Per-coordinate point losses: ``mse`` (the paper's ½ e²) or ``smooth_l1`` (½ e²/β for |e| < β, else
#: |e| − ½β; β = 0 is L1), e in grid cells.
POINT_LOSSES = ("mse", "smooth_l1")


class RegionLoss(nn.Module):
    """Targets + loss for the raw head of :class:`singleshot6d.model.YoloPose`.

    Args:
        num_classes: C.
        num_anchors: A. With ``anchors=None`` a 5-anchor model gets :data:`~singleshot6d.model.anchors.OCCLUSION_ANCHORS` and a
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
        point_loss: ``"mse"`` (the paper) or ``"smooth_l1"`` (:data:`POINT_LOSSES`), per coordinate in
            grid cells.
        point_beta: β of ``smooth_l1``, grid cells (the half-width of its quadratic zone; 0: L1).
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
        point_loss: str = "mse",
        point_beta: float = 0.0,
        weights: LossWeights | None = None,
        num_keypoints: int = NUM_KEYPOINTS,
    ) -> None:
        super().__init__()
        if num_classes < 1 or num_anchors < 1:
            raise ValueError(f"num_classes and num_anchors must be >= 1, got {num_classes}, {num_anchors}")
        if anchor_box_points not in BOX_POINTS:
            raise ValueError(f"anchor_box_points must be one of {BOX_POINTS}, got {anchor_box_points!r}")
        if reduction not in REDUCTIONS:
            raise ValueError(f"reduction must be one of {REDUCTIONS}, got {reduction!r}")
        if point_loss not in POINT_LOSSES:
            raise ValueError(f"point_loss must be one of {POINT_LOSSES}, got {point_loss!r}")
        if point_beta < 0:
            raise ValueError(f"point_beta must be >= 0 (grid cells), got {point_beta}")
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
        self.point_loss = point_loss
        self.point_beta = float(point_beta)
        self.weights = weights if weights is not None else LossWeights()
        self.register_buffer("anchors", parse_anchors(anchors, self.num_anchors), persistent=False)
        # the channels the loss reads at an object's cell (all but conf), and the term each one feeds:
        # 0 loss_x, 1 loss_y, 2 loss_cls
        K, C = self.num_keypoints, self.num_classes
        self.register_buffer("_object_channels", torch.cat([torch.arange(2 * K), torch.arange(2 * K + 1, 2 * K + 1 + C)]),
                             persistent=False)
        self.register_buffer("_channel_term", torch.tensor([0, 1] * K + [2] * C), persistent=False)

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
        points = torch.stack([gx, gy], -1).mul_(size.view(B, 1, 1, 2))  # (B,N,K,2) px
        cb, cn, cl = self._silence_candidates(raw, points, size, valid)
        pb = torch.arange(B, device=device).repeat_interleave(N)
        pn = torch.arange(N, device=device).repeat(B)
        scores = self._pair_confidence(raw, torch.cat([pb, cb]), torch.cat([pn, cn]),
                                       torch.cat([key.flatten(), cl]), points, size)
        tconf = scores[: B * N].view(B, N)
        L = A * H * W
        best = torch.zeros(B * L, dtype=dtype, device=device)
        best.scatter_reduce_(0, cb * L + cl, scores[B * N :], reduce="amax")
        silenced = (best > self.sil_thresh).view(B, A, H, W)

        tx = gx * W - col.unsqueeze(-1).to(dtype)
        ty = gy * H - row.unsqueeze(-1).to(dtype)
        responsible = torch.zeros(B * L + 1, dtype=torch.bool, device=device)
        responsible[flat_cell_index(keep, anchor, row, col, conf.shape)] = True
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
        """The loss terms for prebuilt targets ``t`` (see :meth:`forward`).

        The gradient is analytic: the terms are computed once, without an autograd graph, together with
        their derivatives in the head's channels, and :class:`AnalyticGradient` writes those into the
        output's gradient in backward.
        """
        w = weights if weights is not None else self.weights
        with one_thread(output.device):
            if output.requires_grad and torch.is_grad_enabled():
                values = AnalyticGradient.apply(output, lambda out: self._terms(out, t, w))
            else:
                values = self._terms(output.detach(), t, w)[0]
        out = dict(zip(("loss", "loss_x", "loss_y", "loss_conf", "loss_cls"), values))
        with torch.no_grad():
            keep = t.keep.to(output.dtype)
            out["n_gt"] = t.valid.sum().to(output.dtype)
            out["n_correct"] = ((t.tconf > 0.5) & t.valid).sum().to(output.dtype)
            out["tconf_mean"] = (t.tconf * keep).sum() / keep.sum().clamp(min=1)
            out["n_proposals"] = (t.conf > 0.25).sum().to(output.dtype)
            out["n_silenced"] = (t.silenced & ~t.responsible).sum().to(output.dtype)
        return out

    @torch.no_grad()
    def _terms(self, output: torch.Tensor, t: RegionTargets, w: LossWeights):
        """The loss terms (total, loss_x, loss_y, loss_conf, loss_cls) of raw ``output`` and their
        :class:`HeadGradient`.

        Derivatives with respect to the raw channels (s = 1/B for ``image_mean``, else 1; σ' = σ(1 − σ)):
        a confidence logit  s·w_conf·(σ(c) − tconf)·σ'(c); a centroid coordinate at a kept object's cell
        s·λ_pt·ρ'(σ(t) − target)·σ'(t); a corner coordinate  s·λ_pt·ρ'(t − target) (ρ'(e) = e for
        ``mse``, clamp(e/β, −1, 1) for ``smooth_l1``, sign(e) at β = 0); the class logits
        s·λ_id·(softmax − one-hot). All other channels get 0.
        """
        raw = self._split(output)
        B, A, D, H, W = raw.shape
        K = self.num_keypoints
        dev = output.device
        scale = 1.0 / B if self.reduction == "image_mean" else 1.0
        keep = t.keep.to(output.dtype).unsqueeze(-1)  # (B,N,1)

        # confidence of every cell
        conf = torch.sigmoid(raw[:, :, 2 * K])  # (B,A,H,W)
        err = conf - t.conf_target()
        conf_grad = t.conf_weight(w).mul_(err)  # w·(σ − tconf)
        loss_conf = (0.5 * scale) * torch.dot(conf_grad.flatten(), err.flatten())
        conf_grad.mul_(conf).mul_(1.0 - conf).mul_(scale)

        # points and class logits at the responsible cells: (B,N,2K+C) read with one take
        first = ((torch.arange(B, device=dev).view(B, 1) * A + t.anchor) * D) * (H * W) + t.row * W + t.col
        index = (first.unsqueeze(-1) + self._object_channels * (H * W)).flatten()
        picked = torch.take(output, index).view(B, -1, D - 1)
        centroid = torch.sigmoid(picked[..., :2])
        diff = torch.cat([centroid, picked[..., 2 : 2 * K]], -1)  # x̂0, ŷ0, x̂1, … (B,N,2K)
        diff.sub_(torch.stack([t.tx, t.ty], dim=-1).flatten(-2)).mul_(keep)
        rho, diff = self._point_loss(diff)
        loss_x, loss_y = (w.point * scale) * rho.sum((0, 1)).view(K, 2).sum(0)  # Σ over x and over y
        diff.mul_(w.point * scale)
        diff[..., :2].mul_(centroid * (1.0 - centroid))

        logits = picked[..., 2 * K :]  # (B,N,C); cross-entropy = logsumexp − logit of the class
        log_p = torch.log_softmax(logits, dim=-1)
        loss_cls = -(w.cls * scale) * (torch.gather(log_p, -1, t.cls.unsqueeze(-1)) * keep).sum()
        cls_grad = log_p.exp_().scatter_add_(-1, t.cls.unsqueeze(-1), torch.full_like(keep, -1.0))
        cls_grad.mul_(keep * (w.cls * scale))

        total = loss_x + loss_y + loss_conf + loss_cls
        gradient = HeadGradient(
            shape=output.shape, conf_channel=2 * K, conf=conf_grad, index=index,
            picked=torch.cat([diff, cls_grad], -1), term=self._channel_term,
        )
        return (total, loss_x, loss_y, loss_conf, loss_cls), gradient

    # ------------------------------------------------------------------ helpers
    def _point_loss(self, e: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """ρ(e) and ρ'(e) of the point errors ``e`` (grid cells, any shape; ``e`` is reused)."""
        if self.point_loss == "mse":
            return 0.5 * e.square(), e
        beta, size = self.point_beta, e.abs()
        if beta == 0:
            return size, e.sign_()
        rho = torch.where(size < beta, (0.5 / beta) * e.square(), size - 0.5 * beta)
        return rho, e.div_(beta).clamp_(-1.0, 1.0)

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

    def _pair_confidence(self, raw, b, n, l, points, size) -> torch.Tensor:
        """(M,) mean over the K points of the confidence function of prediction ``l`` (index a·H·W +
        cell) of image ``b`` against object ``n`` — index tensors (M,) — from the split head ``raw``
        (B,A,D,H,W), the objects' ``points`` (B,N,K,2) px and image sizes ``size`` (B,2) px."""
        B, A, D, H, W = raw.shape
        K = self.num_keypoints
        cell = l % (H * W)
        first = (b * A + l // (H * W)) * (D * H * W) + cell  # x0 of the prediction
        channels = torch.arange(2 * K, device=raw.device).view(K, 2).T * (H * W)  # (2,K): x and y rows
        p = torch.take(raw, first.view(-1, 1, 1) + channels)  # (M,2,K)
        p[:, :, 0].sigmoid_()
        p.add_(torch.stack([cell % W, cell // W], -1).to(raw.dtype).unsqueeze(-1))  # + the cell: grid units
        p.mul_((size / torch.tensor([W, H], dtype=raw.dtype, device=raw.device)).index_select(0, b).unsqueeze(-1))
        p.sub_(points.transpose(-1, -2).flatten(0, 1).index_select(0, b * points.shape[1] + n))  # px from the object
        distance = torch.mul(p[:, 0], p[:, 0]).addcmul_(p[:, 1], p[:, 1]).sqrt_()  # (M,K)
        return confidence_function(distance, self.conf_threshold_px, self.conf_sharpness).mean(dim=-1)

    def _silence_candidates(self, raw, points, size, valid) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(image, object, prediction) index triples (M,) that may score > ``sil_thresh``: a superset of
        the pairs that do, whose exact score :meth:`_pair_confidence` then computes.

        A mean over K points exceeds ``sil_thresh`` only if more than K·sil_thresh of them lie within
        d_th (each contributes at most 1/K): at least ``need`` = ⌊K·sil_thresh⌋ + 1 points, so at least
        r = need − (K − s) of any s points. The screen counts, for the first s = min(K, K − need + 3)
        points (r = 3, or need when need < 3), those within d_th of every (prediction, object) pair.
        The squared distances of all pairs and points come from one batched matrix product,
        |p − g|² − d_th² = [px, py, |p|², 1] · [−2gx, −2gy, 1, |g|² − d_th²], images in chunks of ~2^21
        distances. Why r = 3: docs/loss.md, "Measured".
        """
        B, A, _, H, W = raw.shape
        K, N = self.num_keypoints, points.shape[1]
        need = max(1, math.floor(K * self.sil_thresh - 1e-6) + 1)  # (rounded down: conservative)
        if N == 0 or need > K:
            empty = torch.zeros(0, dtype=torch.long, device=raw.device)
            return empty, empty, empty
        s = min(K, K - need + 3)  # the points screened
        r = need - (K - s)
        HW, L = H * W, A * H * W
        # per prediction and point (B,s,4,A·H·W): [px, py, |p|², 1], p in px
        pred = raw.new_empty(B, s, 4, A, HW)
        xy = pred[:, :, :2]
        t = raw[:, :, : 2 * s].reshape(B, A, s, 2, HW).permute(0, 2, 3, 1, 4)  # (B,s,2,A,H·W)
        grid = cell_offsets(H, W, raw).view(1, 2, 1, HW)
        torch.add(t, grid, out=xy)
        torch.sigmoid(t[:, 0], out=xy[:, 0]).add_(grid)
        xy.mul_((size / torch.tensor([W, H], dtype=raw.dtype, device=raw.device)).view(B, 1, 2, 1, 1))
        torch.mul(xy[:, :, 0], xy[:, :, 0], out=pred[:, :, 2]).addcmul_(xy[:, :, 1], xy[:, :, 1])
        pred[:, :, 3] = 1.0
        # per object and point (B,s,N,4): [−2gx, −2gy, 1, |g|² − d_th²]. The threshold is widened by a
        # bound on the product's rounding error (|p| < |g| + d_th for a pair within d_th); padding
        # objects are infinitely far, so that no pair with them passes.
        g = points[:, :, :s]  # (B,N,s,2)
        g_norm2 = g.square().sum(-1, keepdim=True)
        slack = 16 * torch.finfo(raw.dtype).eps * (2 * g_norm2.sqrt() + self.conf_threshold_px) ** 2
        offset = g_norm2 - self.conf_threshold_px ** 2 * (1 + 1e-4) - slack
        obj = torch.cat([g * -2.0, torch.ones_like(offset), offset.masked_fill_(~valid[:, :, None, None], float("inf"))], -1)
        obj = obj.transpose(1, 2).reshape(B * s, N, 4)
        pred = pred.view(B * s, 4, L)
        chunk = max(1, (1 << 21) // (s * N * L))
        found = []
        for start in range(0, B, chunk):
            c = slice(start * s, min(B, start + chunk) * s)
            inside = torch.bmm(obj[c], pred[c]).lt_(0)  # (b·s,N,L) 1 where within d_th
            count = inside.view(-1, s, N * L).sum(1).view(-1, N, L)
            # predictions near some object first (a (b, L) test), then their objects
            b, l = torch.nonzero(count.amax(1) > r - 0.5, as_tuple=True)
            i, n = torch.nonzero(count[b, :, l] > r - 0.5, as_tuple=True)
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


def _image_size(image_size, batch: int, dtype, device) -> torch.Tensor:
    """(B,2) tensor of original (width, height) px from a pair or per-image sizes."""
    size = torch.as_tensor(image_size, dtype=dtype, device=device)
    if size.shape == (2,):
        size = size.expand(batch, 2)
    if size.shape != (batch, 2):
        raise ValueError(f"image_size must be (width, height) or ({batch}, 2), got shape {tuple(size.shape)}")
    return size
