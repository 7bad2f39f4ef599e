"""Frames as the models see them: normalized, channels first, padded to the stride (numpy only)."""

from __future__ import annotations

from typing import Protocol

import numpy as np

__all__ = ["PairSource", "normalize", "pad_to_stride", "spread"]


class PairSource(Protocol):
    """Anything with ``len()`` and ``load(i) -> (RGB uint8 image, uint8 mask)``."""

    def __len__(self) -> int: ...

    def load(self, index: int) -> tuple[np.ndarray, np.ndarray]: ...


def normalize(image: np.ndarray, mean: tuple[float, ...], std: tuple[float, ...]) -> np.ndarray:
    """``(H, W, 3)`` ``uint8`` RGB to ``(3, H, W)`` ``float32``: ``(pixel / 255 - mean) / std``."""
    img = image.astype(np.float32) / 255.0
    img = (img - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    return np.ascontiguousarray(img.transpose(2, 0, 1))


def pad_to_stride(x: np.ndarray, stride: int) -> np.ndarray:
    """Zero-pad the last two axes at the bottom and right up to multiples of ``stride``.

    Zeros *after* normalization, as docs/model-format.md prescribes for the consumer.
    """
    h, w = x.shape[-2:]
    ph, pw = -h % stride, -w % stride
    if not (ph or pw):
        return x
    pad = [(0, 0)] * (x.ndim - 2) + [(0, ph), (0, pw)]
    return np.pad(x, pad)


def spread(length: int, count: int) -> list[int]:
    """``min(count, length)`` indices spread evenly over ``range(length)``, first and last included:
    a split may list its sources one after another."""
    n = min(count, length)
    return [int(i) for i in np.linspace(0, length - 1, n).round().astype(int)]
