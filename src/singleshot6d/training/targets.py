"""What the region loss (:mod:`singleshot6d.training.loss`) computes with: the term weights, the paper's
confidence function, one batch's targets, and the loss terms' derivatives in the raw head.

Shapes as in :mod:`singleshot6d.training.loss`: ``B`` images, ``N`` object slots, ``A`` anchors,
grid ``H × W``, ``K = 9`` control points, ``C`` classes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
from torch.autograd.function import once_differentiable

from singleshot6d.core.threads import one_thread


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
        return flat_cell_index(self.keep, self.anchor, self.row, self.col, self.conf.shape)


def flat_cell_index(keep, anchor, row, col, shape) -> torch.Tensor:
    """Flat (B·A·H·W) cell index of every kept object slot (B,N) → (B·N,); dropped slots point one
    past the end, so scatters into a buffer of B·A·H·W + 1 entries stay deterministic."""
    B, A, H, W = shape
    b = torch.arange(B, device=anchor.device).view(B, 1).expand_as(anchor)
    flat = ((b * A + anchor) * H + row) * W + col
    return torch.where(keep, flat, B * A * H * W).flatten()


@dataclass
class HeadGradient:
    """The derivatives of the loss terms in the raw head (B, A·D, H, W): ``conf`` (B,A,H,W) of loss_conf
    in channel ``conf_channel`` of every anchor, and ``picked`` (B,N,2K+C) at the flat indices
    ``index`` (B·N·(2K+C),) of the objects' cells, column c the derivative of term ``term[c]``
    (0 loss_x, 1 loss_y, 2 loss_cls). The terms touch disjoint channels."""

    shape: torch.Size
    conf_channel: int
    conf: torch.Tensor
    index: torch.Tensor
    picked: torch.Tensor
    term: torch.Tensor

    def dense(self, g_total, g_x, g_y, g_conf, g_cls) -> torch.Tensor:
        """d(Σ g_i · term_i)/d(head) for the upstream gradients of (total, x, y, conf, cls)."""
        B, _, H, W = self.shape
        A = self.conf.shape[1]
        grad = self.conf.new_zeros(self.shape)
        grad.view(B, A, -1, H, W)[:, :, self.conf_channel] = self.conf * (g_total + g_conf)
        upstream = torch.stack([g_total + g_x, g_total + g_y, g_total + g_cls])[self.term]  # (2K+C,)
        # dropped object slots (zero gradient) may share a kept slot's cell: accumulate
        grad.view(-1).index_add_(0, self.index, (self.picked * upstream).flatten())
        return grad


class AnalyticGradient(torch.autograd.Function):
    """The loss terms of ``terms(output)`` → ((total, x, y, conf, cls), :class:`HeadGradient`), whose
    backward writes the precomputed derivatives (no autograd graph: a few ops on one thread instead of
    the graph's many small ones)."""

    @staticmethod
    def forward(ctx, output: torch.Tensor, terms) -> tuple[torch.Tensor, ...]:
        values, ctx.gradient = terms(output.detach())
        return values

    @staticmethod
    @once_differentiable
    def backward(ctx, *grads: torch.Tensor):
        with one_thread(grads[0].device):
            return ctx.gradient.dense(*grads), None
