"""The folder data set format: images beside single-channel masks, one folder (or list) per split.

Layout (either form; list files win when present)::

    ROOT/SPLIT/images/STEM.{png,jpg,jpeg,bmp,tif,tiff}
    ROOT/SPLIT/masks/STEM.png

    ROOT/images/STEM.ext      ROOT/masks/STEM.png      ROOT/SPLIT.txt  (one STEM per line)

A mask is a single-channel 8-bit PNG of the image's height and width, in one of two conventions
(``--mask-values``):

- ``0-1``: 0 background, 1 branch, 255 ignored by the loss and the metrics;
- ``0-255``: 0 background, 255 branch (what most drawing programs save); no ignored value.

Any other value is an error, not silently remapped. :mod:`branchseg.data.check` reads a whole
data set before training and reports every problem at once.
"""

from __future__ import annotations

import glob
import os
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

__all__ = [
    "IGNORE_INDEX",
    "IMAGE_SUFFIXES",
    "MASK_VALUES",
    "DatasetError",
    "FolderDataset",
    "PairDataset",
    "Sample",
    "bad_values",
    "read_image",
    "read_mask",
    "report",
    "to_labels",
    "value_counts",
    "values_message",
    "write_sample",
]

IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
IGNORE_INDEX = 255
#: mask-value convention -> {value stored in the mask: label}
MASK_VALUES: dict[str, dict[int, int]] = {
    "0-1": {0: 0, 1: 1, IGNORE_INDEX: IGNORE_INDEX},
    "0-255": {0: 0, 255: 1},
}


class DatasetError(ValueError):
    """A data set on disk is malformed (missing file, size mismatch, bad mask values).

    ``problems`` lists every problem found, one line each (just the message when there is one).
    """

    def __init__(self, message: str, problems: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.problems = list(problems) or [message]


def report(problems: Sequence[str], what: str, limit: int = 20) -> str:
    """One message listing ``problems`` under a head line, at most ``limit`` of them."""
    head = f"{what}: {len(problems)} problem{'s' if len(problems) != 1 else ''}"
    lines = [f"  {p}" for p in problems[:limit]]
    if len(problems) > limit:
        lines.append(f"  ... and {len(problems) - limit} more")
    return "\n".join([head, *lines])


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


def _mode(mask: np.ndarray) -> str:
    """What a decoded mask is: ``RGB 8-bit``, ``single-channel 16-bit``, ..."""
    channels = 1 if mask.ndim == 2 else mask.shape[2]
    kind = {1: "single-channel", 3: "RGB", 4: "RGBA"}.get(channels, f"{channels}-channel")
    return f"{kind} {8 * mask.dtype.itemsize}-bit"


def read_mask(path: Path) -> np.ndarray:
    """Read a single-channel 8-bit mask as ``(H, W)`` ``uint8``, its values as stored."""
    data = np.fromfile(str(path), np.uint8)
    mask = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if mask is None:
        raise DatasetError(f"cannot decode mask {path}")
    if mask.ndim != 2 or mask.dtype != np.uint8:
        raise DatasetError(
            f"mask {path} is {_mode(mask)}; masks must be single-channel 8-bit "
            "(grayscale PNG, not RGB or 16-bit)"
        )
    return mask


def value_counts(mask: np.ndarray) -> np.ndarray:
    """How many pixels of a ``uint8`` mask hold each value 0..255."""
    return np.bincount(mask.ravel(), minlength=256)


def bad_values(counts: np.ndarray, mask_values: str) -> list[int]:
    """The values present in ``counts`` that the convention ``mask_values`` does not allow."""
    return [int(v) for v in np.flatnonzero(counts) if int(v) not in MASK_VALUES[mask_values]]


def values_message(where: Path, bad: list[int], mask_values: str) -> str:
    """The error for a mask holding the values ``bad``."""
    *first, last = map(str, MASK_VALUES[mask_values])
    allowed = f"{', '.join(first)} and {last}"
    shown = ", ".join(map(str, bad[:8])) + (", ..." if len(bad) > 8 else "")
    return f"mask {where} has values [{shown}]; {mask_values} masks allow only {allowed}"


def to_labels(mask: np.ndarray, mask_values: str, where: Path) -> np.ndarray:
    """Labels 0 (background), 1 (branch), 255 (ignore) of a mask stored as ``mask_values``."""
    bad = bad_values(value_counts(mask), mask_values)
    if bad:
        raise DatasetError(values_message(where, bad, mask_values))
    if mask_values == "0-255":
        return (mask == 255).astype(np.uint8)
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


def _not_png(mask: Path) -> str:
    """A hint when a mask was saved in another format than PNG."""
    others = sorted(mask.parent.glob(f"{glob.escape(mask.stem)}.*")) if mask.parent.is_dir() else []
    return f" (found {others[0].name}: masks must be PNG files)" if others else ""


def _read_list(path: Path) -> list[str]:
    # Only line breaks are stripped: stems may end in a space.
    lines = path.read_text(encoding="utf-8").splitlines()
    return [line for line in lines if line.strip()]


class PairDataset:
    """Image/label pairs on disk: ``samples``, ``len()``, ``load(i)`` (subclasses read labels)."""

    samples: list[Sample]
    #: what is wrong with the split on disk (empty unless opened with ``strict=False``)
    problems: list[str]
    #: how the values stored in the masks map to labels (a key of :data:`MASK_VALUES`)
    mask_values: str = "0-1"

    def _collect(
        self,
        stems: list[str],
        image_of: Callable[[str], Path | None],
        mask_of: Callable[[str], Path],
        where: Path,
        problems: Sequence[str] = (),
        strict: bool = True,
    ) -> None:
        """Set ``samples`` to the pairs of ``stems`` found and ``problems`` to every missing
        image or mask, every stem listed twice and the ``problems`` found before; ``strict``:
        raise one :class:`DatasetError` listing them, if any."""
        self.samples, self.problems = [], list(problems)
        for stem, count in Counter(stems).items():
            if count > 1:
                self.problems.append(f"{stem!r} appears {count} times in {where}")
            image = image_of(stem)
            if image is None or not image.is_file():
                self.problems.append(f"image {stem!r} listed in {where} not found" + _why(image))
                continue
            mask = mask_of(stem)
            if not mask.is_file():
                self.problems.append(
                    f"missing mask for image {image}: expected {mask}" + _why(mask) + _not_png(mask)
                )
                continue
            self.samples.append(Sample(stem, image, mask))
        if not stems:
            self.problems.append(f"split {where} is empty")
        if strict and self.problems:
            raise DatasetError(report(self.problems, f"split {where}"), self.problems)

    def read_stored(self, path: Path) -> np.ndarray:
        """The ``(H, W)`` ``uint8`` mask at ``path`` with its values as stored."""
        return read_mask(path)

    def read_labels(self, path: Path) -> np.ndarray:
        """The ``(H, W)`` ``uint8`` labels (0, 1, 255) of the mask at ``path``."""
        return to_labels(self.read_stored(path), self.mask_values, path)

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
    mask_values
        How the masks store their labels: ``0-1`` or ``0-255`` (:data:`MASK_VALUES`).
    strict
        Raise if files are missing; else keep the pairs found and list the rest in
        ``problems``.

    Raises
    ------
    DatasetError
        If the split does not exist, or (``strict``) is empty or names files that are not there
        (every such problem in one error).
    """

    def __init__(
        self, root: str | Path, split: str, mask_values: str = "0-1", strict: bool = True
    ) -> None:
        if mask_values not in MASK_VALUES:
            raise DatasetError(f"mask values must be one of {', '.join(MASK_VALUES)}")
        self.root, self.split, self.mask_values = Path(root), split, mask_values
        list_file = self.root / f"{split}.txt"
        problems: list[str] = []
        if list_file.is_file():
            img_dir, mask_dir = self.root / "images", self.root / "masks"
            stems = _read_list(list_file)
            where = list_file
        elif (self.root / split / "images").is_dir():
            img_dir, mask_dir = self.root / split / "images", self.root / split / "masks"
            images = [p for p in img_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES]
            stems, where = sorted(p.stem for p in images), img_dir
            problems = _orphan_masks(mask_dir, set(stems))
        else:
            raise DatasetError(
                f"no split {split!r} under {self.root}: expected {list_file} "
                f"or {self.root / split / 'images'}/"
            )
        self._collect(
            stems,
            lambda s: _find_image(img_dir, s),
            lambda s: mask_dir / f"{s}.png",
            where,
            problems,
            strict,
        )


def _orphan_masks(mask_dir: Path, stems: set[str]) -> list[str]:
    """A line for each PNG in ``mask_dir`` that no image in the split has."""
    if not mask_dir.is_dir():
        return []
    return [
        f"orphan mask {p}: no image {p.stem}.* in {mask_dir.parent / 'images'}"
        for p in sorted(mask_dir.iterdir())
        if p.suffix.lower() == ".png" and p.stem not in stems
    ]


def check_pair(image: np.ndarray, mask: np.ndarray, where: Path) -> None:
    """Raise :class:`DatasetError` unless ``mask`` has ``image``'s height and width."""
    if image.shape[:2] != mask.shape:
        raise DatasetError(
            f"size mismatch for {where}: image is {image.shape[1]}x{image.shape[0]}, "
            f"mask is {mask.shape[1]}x{mask.shape[0]}"
        )
