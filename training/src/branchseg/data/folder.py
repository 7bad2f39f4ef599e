"""The folder data set format: images beside single-channel masks, one folder (or list) per split.

Layout (either form; list files win when present)::

    ROOT/SPLIT/images/STEM.{png,jpg,jpeg,bmp,tif,tiff}
    ROOT/SPLIT/masks/STEM.png

    ROOT/images/STEM.ext      ROOT/masks/STEM.png      ROOT/SPLIT.txt  (one STEM per line)

Mask pixels are 0 (background), 1 (branch) or 255 (ignored by the loss and the metrics); a mask
must have the image's height and width. Any other value is an error, not silently remapped.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

__all__ = [
    "IGNORE_INDEX",
    "IMAGE_SUFFIXES",
    "DatasetError",
    "FolderDataset",
    "PairDataset",
    "Sample",
    "read_image",
    "read_mask",
    "write_sample",
]

IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
IGNORE_INDEX = 255


class DatasetError(ValueError):
    """A data set on disk is malformed (missing file, size mismatch, bad mask values)."""


@dataclass(frozen=True)
class Sample:
    """One image/mask pair on disk."""

    stem: str
    image: Path
    mask: Path


def read_image(path: Path) -> np.ndarray:
    """Read an image as ``(H, W, 3)`` ``uint8`` RGB.

    ``cv2.imdecode`` on the raw bytes rather than ``cv2.imread``: paths with spaces, parentheses or
    non-ASCII characters then work on every platform.
    """
    data = np.fromfile(str(path), np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if img is None:
        raise DatasetError(f"cannot decode image {path}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_mask(path: Path) -> np.ndarray:
    """Read a single-channel label mask as ``(H, W)`` ``uint8``."""
    data = np.fromfile(str(path), np.uint8)
    mask = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if mask is None:
        raise DatasetError(f"cannot decode mask {path}")
    if mask.ndim != 2 or mask.dtype != np.uint8:
        raise DatasetError(
            f"mask {path} must be single-channel 8-bit, got shape {mask.shape} {mask.dtype}"
        )
    return mask


def write_sample(root: Path, split: str, stem: str, image: np.ndarray, mask: np.ndarray) -> None:
    """Write an RGB ``uint8`` image and its mask as PNGs in the folder layout."""
    for sub, arr in (("images", cv2.cvtColor(image, cv2.COLOR_RGB2BGR)), ("masks", mask)):
        folder = Path(root) / split / sub
        folder.mkdir(parents=True, exist_ok=True)
        ok, buf = cv2.imencode(".png", arr)
        if not ok:
            raise OSError(f"cannot encode {stem} as PNG")
        buf.tofile(str(folder / f"{stem}.png"))


def _find_image(folder: Path, stem: str) -> Path | None:
    for suffix in IMAGE_SUFFIXES:
        for cand in (folder / f"{stem}{suffix}", folder / f"{stem}{suffix.upper()}"):
            # A broken link is returned too, so that the error can name it.
            if cand.is_file() or cand.is_symlink():
                return cand
    return None


def _why(path: Path | None) -> str:
    """Why a looked-for file cannot be read, for an error message (empty when it is absent)."""
    if path is None:
        return ""
    if path.is_symlink() and not path.exists():
        return f": {path} is a broken symbolic link (to {os.readlink(path)})"
    if path.exists():
        return f": {path} is not a file"
    return f": {path} does not exist"


def _read_list(path: Path) -> list[str]:
    # Only line breaks are stripped: stems may end in a space.
    lines = path.read_text(encoding="utf-8").splitlines()
    return [line for line in lines if line.strip()]


class PairDataset:
    """Image/label pairs on disk: ``samples``, ``len()``, ``load(i)`` (subclasses read labels)."""

    samples: list[Sample]

    @staticmethod
    def _collect(
        stems: list[str],
        image_of: Callable[[str], Path | None],
        mask_of: Callable[[str], Path],
        where: Path,
    ) -> list[Sample]:
        """Samples for ``stems``; a missing image or mask is an error naming the path."""
        samples = []
        for stem in stems:
            image = image_of(stem)
            if image is None or not image.is_file():
                raise DatasetError(f"image {stem!r} listed in {where} not found" + _why(image))
            mask = mask_of(stem)
            if not mask.is_file():
                raise DatasetError(f"missing mask for image {image}: expected {mask}" + _why(mask))
            samples.append(Sample(stem, image, mask))
        if not samples:
            raise DatasetError(f"split {where} is empty")
        return samples

    def read_labels(self, path: Path) -> np.ndarray:
        """The ``(H, W)`` ``uint8`` labels stored at ``path``."""
        return read_mask(path)

    def __len__(self) -> int:
        return len(self.samples)

    def load(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(image, mask)``: ``(H, W, 3)`` RGB ``uint8`` and ``(H, W)`` ``uint8`` labels."""
        s = self.samples[index]
        image, mask = read_image(s.image), self.read_labels(s.mask)
        check_pair(image, mask, s.mask)
        return image, mask

    def __getitem__(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        return self.load(index)


class FolderDataset(PairDataset):
    """Image/mask pairs of one split in the folder format.

    Parameters
    ----------
    root
        Data set root.
    split
        Split name (``train``, ``val``, ``test`` or any folder/list name).

    Raises
    ------
    DatasetError
        If the split does not exist, is empty, or an image has no mask.
    """

    def __init__(self, root: str | Path, split: str) -> None:
        self.root, self.split = Path(root), split
        list_file = self.root / f"{split}.txt"
        where = list_file
        if list_file.is_file():
            img_dir, mask_dir = self.root / "images", self.root / "masks"
            stems = _read_list(list_file)
        elif (self.root / split / "images").is_dir():
            img_dir, mask_dir = self.root / split / "images", self.root / split / "masks"
            stems = sorted(p.stem for p in img_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            where = img_dir
        else:
            raise DatasetError(
                f"no split {split!r} under {self.root}: expected {list_file} "
                f"or {self.root / split / 'images'}/"
            )
        self.samples = self._collect(
            stems, lambda s: _find_image(img_dir, s), lambda s: mask_dir / f"{s}.png", where
        )


def check_pair(image: np.ndarray, mask: np.ndarray, where: Path, num_classes: int = 2) -> None:
    """Raise :class:`DatasetError` unless ``mask`` matches ``image`` and holds valid labels."""
    if image.shape[:2] != mask.shape:
        raise DatasetError(
            f"size mismatch for {where}: image is {image.shape[1]}x{image.shape[0]}, "
            f"mask is {mask.shape[1]}x{mask.shape[0]}"
        )
    bad = np.setdiff1d(np.unique(mask), [*range(num_classes), IGNORE_INDEX])
    if bad.size:
        raise DatasetError(
            f"mask {where} has values {bad.tolist()}; allowed 0..{num_classes - 1} and 255"
        )
