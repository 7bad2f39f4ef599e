"""Open a split of a data set by format name (the ``--format`` option of train and eval)."""

from __future__ import annotations

from pathlib import Path

from branchseg.data.folder import DatasetError, FolderDataset
from branchseg.data.voc import VOCDataset, _voc_dir

__all__ = ["FORMATS", "has_split", "open_split"]

FORMATS: tuple[str, ...] = ("folder", "voc")


def open_split(
    root: str | Path, fmt: str, split: str, mask_values: str = "0-1", strict: bool = True
) -> FolderDataset | VOCDataset:
    """The ``split`` of the data set at ``root`` in format ``fmt`` (``folder`` or ``voc``).

    ``mask_values`` is the folder format's mask convention (``0-1`` or ``0-255``); VOC masks are
    class colours. ``strict=False`` lists missing files in ``problems`` instead of raising.
    :func:`branchseg.data.check.open_checked` reads every file first.
    """
    if not Path(root).is_dir():
        raise DatasetError(f"data set root {root} is not a folder")
    if fmt == "folder":
        return FolderDataset(root, split, mask_values, strict)
    if fmt == "voc":
        return VOCDataset(root, split, strict)
    raise DatasetError(f"unknown data set format {fmt!r}; expected one of {', '.join(FORMATS)}")


def has_split(root: str | Path, fmt: str, split: str) -> bool:
    """Whether the data set at ``root`` has a split called ``split`` (well formed or not)."""
    root = Path(root)
    if fmt == "voc":
        try:
            return (_voc_dir(root) / "ImageSets" / "Segmentation" / f"{split}.txt").is_file()
        except DatasetError:
            return False
    return (root / f"{split}.txt").is_file() or (root / split / "images").is_dir()
