"""Metrics against confusion matrices computed by hand (paper eqs. 8 and 9)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from branchseg.metrics import (
    ConfusionMatrix,
    WidthRecall,
    confusion_matrix,
    scores,
    width_classes,
)


def test_confusion_matrix_counts_by_hand() -> None:
    # true:  0 0 0 1 1 1 1 255
    # pred:  0 0 1 1 1 0 1 1
    target = np.array([0, 0, 0, 1, 1, 1, 1, 255])
    pred = np.array([0, 0, 1, 1, 1, 0, 1, 1])
    cm = confusion_matrix(pred, target, 2)
    assert cm.tolist() == [[2, 1], [1, 3]]


def test_scores_by_hand() -> None:
    cm = np.array([[2, 1], [1, 3]])
    s = scores(cm, ["background", "branch"])
    assert s["aAcc"] == pytest.approx(5 / 7)
    assert s["Acc"] == {"background": pytest.approx(2 / 3), "branch": pytest.approx(3 / 4)}
    assert s["mAcc"] == pytest.approx((2 / 3 + 3 / 4) / 2)
    # IoU = TP / (TP + FP + FN): background 2 / (2 + 1 + 1), branch 3 / (3 + 1 + 1)
    assert s["IoU"]["background"] == pytest.approx(0.5)
    assert s["IoU"]["branch"] == pytest.approx(0.6)
    assert s["mIoU"] == pytest.approx(0.55)
    assert s["pixels"] == 7


def test_three_classes_and_absent_class() -> None:
    cm = np.array([[5, 0, 1], [2, 3, 0], [0, 0, 0]])  # class 2 never true, predicted once
    s = scores(cm)
    assert s["IoU"]["2"] == 0.0  # TP 0, FP 1: defined and zero
    assert s["IoU"]["0"] == pytest.approx(5 / (5 + 2 + 1))
    assert math.isnan(s["Acc"]["2"])  # no true pixel: accuracy undefined, left out of mAcc
    assert s["mAcc"] == pytest.approx((5 / 6 + 3 / 5) / 2)
    empty = scores(np.array([[4, 0, 0], [0, 0, 0], [0, 0, 0]]))
    assert math.isnan(empty["IoU"]["1"]) and empty["mIoU"] == 1.0


def test_accumulated_over_split_not_averaged_per_image() -> None:
    # Image 1: perfect, almost all background. Image 2: the branch is missed completely.
    t1, p1 = np.zeros((4, 4), int), np.zeros((4, 4), int)
    t1[0, 0] = p1[0, 0] = 1
    t2, p2 = np.zeros((4, 4), int), np.zeros((4, 4), int)
    t2[:2] = 1
    acc = ConfusionMatrix(2)
    acc.update(p1, t1)
    acc.update(p2, t2)
    assert acc.matrix.tolist() == [[23, 0], [8, 1]]
    split = acc.scores()["mIoU"]
    per_image = (
        scores(confusion_matrix(p1, t1, 2))["mIoU"] + scores(confusion_matrix(p2, t2, 2))["mIoU"]
    ) / 2
    assert split == pytest.approx((23 / 31 + 1 / 9) / 2)
    assert split != pytest.approx(per_image)


def test_torch_input_and_errors() -> None:
    torch = pytest.importorskip("torch")
    acc = ConfusionMatrix(2)
    acc.update(torch.tensor([[0, 1]]), torch.tensor([[1, 1]]))
    assert acc.matrix.tolist() == [[0, 0], [1, 1]]
    with pytest.raises(ValueError, match="labels must lie"):
        confusion_matrix(np.array([2]), np.array([0]), 2)
    with pytest.raises(ValueError, match="pixels"):
        confusion_matrix(np.zeros(3), np.zeros(4), 2)
    with pytest.raises(ValueError, match="at least 2"):
        ConfusionMatrix(1)


def test_width_classes_follow_the_largest_disk_inside() -> None:
    mask = np.zeros((40, 60), bool)
    mask[5, 5:50] = True  # 1 px wide
    mask[10:14, 5:50] = True  # 4 px
    mask[20:32, 5:50] = True  # 12 px
    mask[36:40, 20:30] = True  # 4 px, cut by the bottom edge: as wide as it is inside
    classes = width_classes(mask)
    assert (classes[~mask] == -1).all()
    assert (classes[5, 5:50] == 0).all()
    assert (classes[11, 10:45] == 1).all()  # a 3-disk fits, a 5-disk does not
    assert (classes[26, 10:45] == 3).all()  # a 9-disk fits, a 17-disk does not
    assert (classes[20, 10:45] == 3).all()  # edge rows of the 12 px bar are as wide as its middle
    assert (classes[38:40, 22:28] >= 2).all()  # replicated past the frame


def test_width_recall_by_hand() -> None:
    target = np.zeros((30, 40), np.uint8)
    target[3, 2:38] = 1  # a 1 px twig: 36 pixels, missed
    target[10:21, 2:38] = 1  # an 11 px limb, found
    target[25, :] = 255  # ignored
    pred = (target == 1).astype(np.uint8)
    pred[3] = 0
    wr = WidthRecall()
    wr.update(pred, target)
    s = wr.scores()
    assert list(s) == ["<3", "3-4", "5-8", "9-16", "17-32", ">=33"]
    # The twig, and the limb's four corners, which no disk of 3 covers; only the corners found.
    assert s["<3"]["pixels"] == 36 + 4 and s["<3"]["recall"] == pytest.approx(4 / 40)
    limb = {k: v for k, v in s.items() if k != "<3" and v["pixels"]}
    assert sum(v["pixels"] for v in limb.values()) == 11 * 36 - 4
    assert all(v["recall"] == 1.0 for v in limb.values())
    assert math.isnan(s[">=33"]["recall"]) and s[">=33"]["share"] == 0.0
    assert sum(v["share"] for v in s.values()) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="2-D"):
        wr.update(pred[None], target[None])
