"""Training losses: cross-entropy with an auxiliary head, plus the paper's BOM boundary loss.

BOM (boundary optimization module, the paper's section 2.2.3, eqs. 2 to 5), pinned exactly:

- predicted edge probability ``p``: the pixel-wise entropy of ``softmax(logits)`` of the main
  head at output resolution, divided by ``log(C)`` so that it lies in [0, 1];
- ground-truth edges: a pixel is a boundary pixel when any of its 8 neighbours has a different
  label; ignored pixels (``ignore_index``) are never boundary pixels and never make a neighbour
  one; then a 5x5 max-pool (stride 1) dilates the mask, and the outer 6 rows and columns
  (``k_edge + 1``) are set to 0 (they stay valid pixels, as non-boundary);
- binary focal loss (Lin et al. 2017) with alpha = 0.25, gamma = 2.0, ``p`` clamped to
  [1e-6, 1 - 1e-6], averaged over every valid pixel (label != ``ignore_index``);
- ``total = L_seg + 5.0 * L_boundary`` with ``L_seg = CE(main) + 0.4 * CE(aux)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from .constants import IGNORE_INDEX

#: 5x5 dilation of the 1-pixel boundary (the paper's k_edge)
EDGE_KERNEL = 5
#: rows and columns at each image border where the boundary target is 0 (k_edge + 1)
EDGE_BORDER = EDGE_KERNEL + 1
FOCAL_ALPHA = 0.25
FOCAL_GAMMA = 2.0
PROB_EPS = 1e-6


def edge_probability(logits: torch.Tensor) -> torch.Tensor:
    """Normalized entropy of ``softmax(logits)`` over dim 1: ``(N, C, H, W) -> (N, H, W)``."""
    log_p = F.log_softmax(logits.float(), dim=1)
    entropy = -(log_p.exp() * log_p).sum(dim=1)
    return entropy / math.log(logits.shape[1])


def boundary_target(target: torch.Tensor, ignore_index: int = IGNORE_INDEX) -> torch.Tensor:
    """BOM's ground-truth edge mask ``(N, H, W)`` (float 0/1) from a label map ``(N, H, W)``.

    >>> t = torch.zeros(1, 14, 14, dtype=torch.long)
    >>> t[:, :, 7:] = 1
    >>> boundary_target(t)[0, 6:8].int().tolist()
    [[0, 0, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0]]
    """
    if target.dim() != 3:
        raise ValueError(f"target must be (N, H, W), got shape {tuple(target.shape)}")
    _, h, w = target.shape
    valid = target != ignore_index
    padded = F.pad(target[:, None], (1, 1, 1, 1), value=ignore_index)[:, 0]
    edge = torch.zeros_like(valid)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy == 0 and dx == 0:
                continue
            neighbour = padded[:, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
            edge |= (neighbour != target) & (neighbour != ignore_index)
    edge &= valid
    dilated = F.max_pool2d(edge[:, None].float(), EDGE_KERNEL, stride=1, padding=EDGE_KERNEL // 2)[
        :, 0
    ]
    b = EDGE_BORDER
    dilated[:, :b, :] = 0
    dilated[:, h - b :, :] = 0
    dilated[:, :, :b] = 0
    dilated[:, :, w - b :] = 0
    return dilated


def boundary_focal_loss(
    logits: torch.Tensor, target: torch.Tensor, ignore_index: int = IGNORE_INDEX
) -> torch.Tensor:
    """BOM's L_boundary (eq. 2): binary focal loss of the entropy map against the edge mask."""
    logits = _to_size(logits, target.shape[-2:])
    p = edge_probability(logits).clamp(PROB_EPS, 1 - PROB_EPS)
    y = boundary_target(target, ignore_index)
    valid = (target != ignore_index).float()
    p_t = torch.where(y > 0, p, 1 - p)
    alpha_t = torch.where(y > 0, FOCAL_ALPHA, 1 - FOCAL_ALPHA)
    loss = -alpha_t * (1 - p_t) ** FOCAL_GAMMA * torch.log(p_t)
    return (loss * valid).sum() / valid.sum().clamp(min=1)


def _to_size(logits: torch.Tensor, size: Sequence[int]) -> torch.Tensor:
    if tuple(logits.shape[-2:]) == tuple(size):
        return logits
    return F.interpolate(logits, size=tuple(size), mode="bilinear", align_corners=False)


def _cross_entropy(logits: torch.Tensor, target: torch.Tensor, ignore_index: int) -> torch.Tensor:
    """Mean cross-entropy over valid pixels; 0 (with a gradient path) when none is valid."""
    logits = _to_size(logits, target.shape[-2:])
    total = F.cross_entropy(logits.float(), target, ignore_index=ignore_index, reduction="sum")
    return total / (target != ignore_index).sum().clamp(min=1)


class SegmentationLoss(nn.Module):
    """``L_seg + boundary_weight * L_boundary``, ``L_seg = CE(main) + aux_weight * CE(aux)``.

    ``loss(outputs, target)`` takes ``outputs = (logits, aux_logits)`` (``aux_logits`` may be None;
    a bare logits tensor is accepted too) and an integer ``target (N, H, W)``; logits not at the
    target's size are resized bilinearly. Returns ``(total, parts)``: ``parts["seg"]`` is the main
    head's cross-entropy, ``parts["aux"]`` the auxiliary head's (unweighted; 0.0 without one),
    ``parts["boundary"]`` L_boundary (unweighted; 0.0 when ``bom`` is False), ``parts["total"]``.
    """

    def __init__(
        self,
        bom: bool,
        ignore_index: int = IGNORE_INDEX,
        aux_weight: float = 0.4,
        boundary_weight: float = 5.0,
    ):
        super().__init__()
        self.bom = bom
        self.ignore_index = ignore_index
        self.aux_weight = aux_weight
        self.boundary_weight = boundary_weight

    def forward(
        self,
        outputs: torch.Tensor | tuple[torch.Tensor, torch.Tensor | None],
        target: torch.Tensor,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        if isinstance(outputs, torch.Tensor):
            logits, aux = outputs, None
        else:
            logits, aux = outputs
        if target.dim() != 3 or target.dtype != torch.long:
            raise ValueError(
                f"target must be a LongTensor (N, H, W), got {target.dtype} {tuple(target.shape)}"
            )
        seg = _cross_entropy(logits, target, self.ignore_index)
        total = seg
        parts = {"seg": seg.item(), "aux": 0.0, "boundary": 0.0}
        if aux is not None:
            aux_loss = _cross_entropy(aux, target, self.ignore_index)
            total = total + self.aux_weight * aux_loss
            parts["aux"] = aux_loss.item()
        if self.bom:
            boundary = boundary_focal_loss(logits, target, self.ignore_index)
            total = total + self.boundary_weight * boundary
            parts["boundary"] = boundary.item()
        parts["total"] = total.item()
        return total, parts
