"""Data sets: the folder format, Pascal VOC (Tree Dataset of Urban Street), synthetic scenes."""

from branchseg.data.folder import (
    IGNORE_INDEX,
    DatasetError,
    FolderDataset,
    read_image,
    read_mask,
    write_sample,
)

__all__ = [
    "IGNORE_INDEX",
    "DatasetError",
    "FolderDataset",
    "read_image",
    "read_mask",
    "write_sample",
]
