"""Open a split of a data set by format name (the ``--format`` option of train and eval)."""

from __future__ import annotations

from pathlib import Path

from branchseg.data.folder import DatasetError, FolderDataset
from branchseg.data.voc import VOCDataset

__all__ = ["FORMATS", "open_split"]

FORMATS: tuple[str, ...] = ("folder", "voc")


def open_split(root: str | Path, fmt: str, split: str) -> FolderDataset | VOCDataset:
    """The ``split`` of the data set at ``root`` in format ``fmt`` (``folder`` or ``voc``)."""
    if not Path(root).is_dir():
        raise DatasetError(f"data set root {root} is not a folder")
    if fmt == "folder":
        return FolderDataset(root, split)
    if fmt == "voc":
        return VOCDataset(root, split)
    raise DatasetError(f"unknown data set format {fmt!r}; expected one of {', '.join(FORMATS)}")
