"""Torch-side data plumbing: the training data set and its sampler (frames: :mod:`.frames`).

Randomness is a pure function of ``(seed, epoch, index)`` (augmentation) and ``(seed, epoch)``
(sample order), never of worker processes or wall time, so a run resumed in the middle of an
epoch continues exactly as the uninterrupted one would.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from branchseg.data.augment import Augment
from branchseg.data.frames import PairSource, normalize, pad_to_stride

__all__ = ["AugmentedDataset", "EpochSampler", "PairSource", "normalize", "pad_to_stride"]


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
