"""The logit-offset search of ``branchseg calibrate`` against a plain argmax of shifted logits."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from branchseg.calibrate import _parse_offsets, choose, offset_confusions
from branchseg.metrics import confusion_matrix


@pytest.mark.parametrize("cls", [0, 1, 2])
def test_offset_confusions_equal_the_argmax_of_shifted_logits(cls: int) -> None:
    rng = np.random.default_rng(cls)
    # Logits and offsets on a grid of halves, so that many pixels tie exactly.
    logits = rng.integers(-4, 5, size=(3, 9, 11)).astype(np.float32) / 2
    mask = rng.integers(0, 3, size=(9, 11)).astype(np.uint8)
    mask[rng.random((9, 11)) < 0.2] = 255
    offsets = [-1.5, -0.5, 0.0, 0.5, 2.0]
    got = offset_confusions(logits, mask, cls, offsets)
    for offset, cm in zip(offsets, got, strict=True):
        shifted = logits.copy()
        shifted[cls] += np.float32(offset)
        assert cm.tolist() == confusion_matrix(shifted.argmax(axis=0), mask, 3).tolist(), offset


def test_choose_takes_the_best_miou_and_the_smaller_offset_of_a_tie() -> None:
    offsets = [-1.0, -0.5, 0.0, 0.5, 1.0]
    assert choose(offsets, [0.1, 0.2, 0.3, 0.6, 0.2]) == 3
    assert choose(offsets, [0.5, 0.2, 0.3, 0.5, 0.1]) == 3
    assert choose(offsets, [0.5, 0.5, 0.5, 0.5, 0.5]) == 2


def test_offset_grid_always_holds_zero_and_rejects_nonsense() -> None:
    assert _parse_offsets("-1:1:0.5") == [-1.0, -0.5, 0.0, 0.5, 1.0]
    assert _parse_offsets("0.25:0.75:0.25") == [0.0, 0.25, 0.5, 0.75]
    for bad in ("1:0:0.5", "0:1:0", "0:1", "a:b:c", "0:nan:1", "0:1000:0.01"):
        with pytest.raises(argparse.ArgumentTypeError, match=r"offsets|START|too many"):
            _parse_offsets(bad)
