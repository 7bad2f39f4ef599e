"""Segmentation metrics of the paper (section 3.1.3, eqs. 8 and 9) from one confusion matrix.

The confusion matrix is accumulated over every pixel of a split, then the metrics are computed
once (mmsegmentation's convention, which the paper's tables follow); nothing is averaged per
image. Rows are the true class, columns the predicted class; ignored pixels are left out.

- ``aAcc``: all correctly classified pixels over all pixels (eq. 8 over the whole split);
- ``Acc_c``: per-class accuracy, ``TP_c / (TP_c + FN_c)``; ``mAcc`` is their mean;
- ``IoU_c = TP_c / (TP_c + FP_c + FN_c)`` (eq. 9); ``mIoU`` is their mean.

A class that occurs neither in the ground truth nor in the predictions has no defined IoU or
accuracy; it is reported as NaN and left out of the means.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["ConfusionMatrix", "confusion_matrix", "scores"]


def confusion_matrix(
    pred: np.ndarray, target: np.ndarray, num_classes: int, ignore_index: int = 255
) -> np.ndarray:
    """``(num_classes, num_classes)`` ``int64`` counts, ``[true, predicted]``.

    >>> confusion_matrix(np.array([0, 1, 1, 0]), np.array([0, 1, 0, 255]), 2).tolist()
    [[1, 1], [0, 1]]
    """
    pred, target = np.asarray(pred).ravel(), np.asarray(target).ravel()
    if pred.shape != target.shape:
        raise ValueError(f"prediction has {pred.size} pixels, target {target.size}")
    keep = target != ignore_index
    t, p = target[keep].astype(np.int64), pred[keep].astype(np.int64)
    if t.size and (t.min() < 0 or t.max() >= num_classes or p.min() < 0 or p.max() >= num_classes):
        raise ValueError(
            f"labels must lie in 0..{num_classes - 1} (or be {ignore_index} in the target)"
        )
    return np.bincount(t * num_classes + p, minlength=num_classes**2).reshape(
        num_classes, num_classes
    )


def scores(
    cm: np.ndarray, class_names: tuple[str, ...] | list[str] | None = None
) -> dict[str, Any]:
    """aAcc, mAcc, mIoU (fractions in 0..1) and per-class IoU/Acc from a confusion matrix."""
    cm = np.asarray(cm, dtype=np.float64)
    tp = np.diag(cm)
    gt, pr = cm.sum(axis=1), cm.sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        acc = np.where(gt > 0, tp / gt, np.nan)
        union = gt + pr - tp
        iou = np.where(union > 0, tp / union, np.nan)
    names = list(class_names) if class_names is not None else [str(i) for i in range(len(tp))]
    total = cm.sum()
    return {
        "aAcc": float(tp.sum() / total) if total else float("nan"),
        "mAcc": float(np.nanmean(acc)) if np.isfinite(acc).any() else float("nan"),
        "mIoU": float(np.nanmean(iou)) if np.isfinite(iou).any() else float("nan"),
        "IoU": {n: float(v) for n, v in zip(names, iou, strict=True)},
        "Acc": {n: float(v) for n, v in zip(names, acc, strict=True)},
        "pixels": int(total),
    }


class ConfusionMatrix:
    """Accumulates a confusion matrix over batches (numpy or torch label arrays)."""

    def __init__(self, num_classes: int, ignore_index: int = 255) -> None:
        if num_classes < 2:
            raise ValueError(f"num_classes must be at least 2, got {num_classes}")
        self.num_classes, self.ignore_index = num_classes, ignore_index
        self.matrix = np.zeros((num_classes, num_classes), np.int64)

    def update(self, pred: Any, target: Any) -> None:
        """Add a batch of predicted and true labels of the same shape."""
        self.matrix += confusion_matrix(
            _numpy(pred), _numpy(target), self.num_classes, self.ignore_index
        )

    def scores(self, class_names: tuple[str, ...] | list[str] | None = None) -> dict[str, Any]:
        """See :func:`scores`."""
        return scores(self.matrix, class_names)


def _numpy(a: Any) -> np.ndarray:
    if hasattr(a, "detach"):
        return a.detach().cpu().numpy()
    return np.asarray(a)
