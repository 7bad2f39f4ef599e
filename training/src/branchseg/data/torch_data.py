"""Torch-side data plumbing: normalization, padding, the training data set and its sampler.

Randomness is a pure function of ``(seed, epoch, index)`` (augmentation) and ``(seed, epoch)``
(sample order), never of worker processes or wall time, so a run resumed in the middle of an
epoch continues exactly as the uninterrupted one would.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Protocol

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from branchseg.data.augment import Augment

__all__ = ["AugmentedDataset", "EpochSampler", "PairSource", "normalize", "pad_to_stride"]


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


class AugmentedDataset(Dataset[tuple[torch.Tensor, torch.Tensor]]):
    """Training samples: load, augment with a per-``(seed, epoch, index)`` generator, normalize."""

    def __init__(
        self,
        source: PairSource,
        augment: Augment,
        mean: tuple[float, ...],
        std: tuple[float, ...],
        seed: int,
    ) -> None:
        self.source, self.augment, self.mean, self.std, self.seed = source, augment, mean, std, seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation stream of ``epoch`` (call before iterating a loader)."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        rng = np.random.default_rng([self.seed, self.epoch, index])
        image, mask = self.source.load(index)
        image, mask = self.augment(image, mask, rng)
        x = torch.from_numpy(normalize(image, self.mean, self.std))
        return x, torch.from_numpy(mask.astype(np.int64))


class EpochSampler(Sampler[int]):
    """A shuffled order per epoch from ``(seed, epoch)``, sharded across ranks, resumable.

    The order is cut to a multiple of ``world * batch_size`` (a different remainder is left out
    each epoch) so that every rank runs the same number of full batches; rank ``r`` takes every
    ``world``-th index from ``r``. ``skip_batches`` drops the batches a resumed run has already
    done.
    """

    def __init__(self, n: int, batch_size: int, seed: int, rank: int = 0, world: int = 1) -> None:
        if n < batch_size * world:
            raise ValueError(
                f"{n} training samples cannot fill one batch of {batch_size} "
                f"on each of {world} processes"
            )
        self.n, self.batch_size, self.seed, self.rank, self.world = n, batch_size, seed, rank, world
        self.epoch, self.skip_batches = 0, 0

    @property
    def batches_per_epoch(self) -> int:
        """Full batches per rank per epoch (a partial last batch is dropped)."""
        return self.n // (self.batch_size * self.world)

    def set_epoch(self, epoch: int, skip_batches: int = 0) -> None:
        self.epoch, self.skip_batches = epoch, skip_batches

    def order(self) -> list[int]:
        g = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
        perm = torch.randperm(self.n, generator=g).tolist()
        used = self.batches_per_epoch * self.batch_size * self.world
        mine = perm[:used][self.rank :: self.world]
        return mine[self.skip_batches * self.batch_size :]

    def __iter__(self) -> Iterator[int]:
        return iter(self.order())

    def __len__(self) -> int:
        return (self.batches_per_epoch - self.skip_batches) * self.batch_size
