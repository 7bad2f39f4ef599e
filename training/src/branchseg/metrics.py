"""Segmentation metrics of the paper (section 3.1.3, eqs. 8 and 9) from one confusion matrix.

The confusion matrix is accumulated over every pixel of a split, then the metrics are computed
once (mmsegmentation's convention, which the paper's tables follow); nothing is averaged per
image. Rows are the true class, columns the predicted class; ignored pixels are left out.

- ``aAcc``: all correctly classified pixels over all pixels (eq. 8 over the whole split);
- ``Acc_c``: per-class accuracy, ``TP_c / (TP_c + FN_c)``; ``mAcc`` is their mean;
- ``IoU_c = TP_c / (TP_c + FP_c + FN_c)`` (eq. 9); ``mIoU`` is their mean.

A class that occurs neither in the ground truth nor in the predictions has no defined IoU or
accuracy; it is reported as NaN and left out of the means.

Beyond the paper, :class:`WidthRecall` splits the recall of one class by how wide the
structure is where each pixel lies: a thin twig and a trunk weigh the same per pixel in IoU,
but not for a drone. A pixel is at least ``D`` pixels wide when a disk of diameter ``D`` inside
the class's mask covers it (it survives the opening with that disk, the granulometry
definition of local width).
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

__all__ = [
    "WIDTHS",
    "ConfusionMatrix",
    "WidthRecall",
    "confusion_matrix",
    "scores",
    "width_classes",
]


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


#: Disk diameters (pixels) that bound the width classes: under 3, 3 to 4, 5 to 8, ..., 33 and more.
WIDTHS: tuple[int, ...] = (3, 5, 9, 17, 33)


def width_classes(mask: np.ndarray, widths: tuple[int, ...] = WIDTHS) -> np.ndarray:
    """Per pixel of boolean ``mask``: ``k`` when ``widths[k - 1]`` is the largest diameter
    whose disk (OpenCV's elliptic structuring element) covers it inside the mask, 0 when none
    does (narrower than ``widths[0]``), ``-1`` outside the mask.

    >>> bar = np.zeros((12, 20), bool); bar[2:9, 2:18] = True; bar[10, :] = True
    >>> width_classes(bar)[[5, 10], 10].tolist()  # a 7-pixel bar and a 1-pixel line
    [2, 0]
    """
    import cv2

    mask = np.asarray(mask, bool)
    out = np.where(mask, 0, -1).astype(np.int8)
    u8 = mask.astype(np.uint8)
    for k, d in enumerate(widths, start=1):
        disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))
        # Outside the frame counts as inside the mask: a branch cut by the border keeps its width.
        opened = cv2.morphologyEx(u8, cv2.MORPH_OPEN, disk, borderType=cv2.BORDER_REPLICATE)
        if not opened.any():
            break
        out[opened.astype(bool)] = k
    return out


class WidthRecall:
    """Accumulates, per width class of the true pixels of class ``positive``, how many there
    are and how many were predicted as ``positive`` (see :func:`width_classes`)."""

    def __init__(self, positive: int = 1, widths: tuple[int, ...] = WIDTHS) -> None:
        self.positive, self.widths = positive, widths
        self.total = np.zeros(len(widths) + 1, np.int64)
        self.found = np.zeros(len(widths) + 1, np.int64)

    def update(self, pred: Any, target: Any) -> None:
        """Add one image's predicted and true labels (2-D, the same shape)."""
        pred, target = _numpy(pred), _numpy(target)
        if pred.shape != target.shape or target.ndim != 2:
            raise ValueError(
                f"need two 2-D label images of one shape, got {pred.shape} and {target.shape}"
            )
        classes = width_classes(target == self.positive, self.widths)
        inside = classes >= 0
        n = len(self.total)
        self.total += np.bincount(classes[inside], minlength=n)
        self.found += np.bincount(classes[inside & (pred == self.positive)], minlength=n)

    def labels(self) -> list[str]:
        """The classes' names: ``"<3"``, ``"3-4"``, ..., ``">=33"`` (pixels of width)."""
        w = self.widths
        return [f"<{w[0]}"] + [f"{a}-{b - 1}" for a, b in itertools.pairwise(w)] + [f">={w[-1]}"]

    def scores(self) -> dict[str, dict[str, float | int]]:
        """Per class: the recall (NaN for an empty class) and the share of all true pixels."""
        all_pixels = max(int(self.total.sum()), 1)
        return {
            name: {
                "recall": float(f / t) if t else float("nan"),
                "share": float(t / all_pixels),
                "pixels": int(t),
            }
            for name, t, f in zip(self.labels(), self.total, self.found, strict=True)
        }
