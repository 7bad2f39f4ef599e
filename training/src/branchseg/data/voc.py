"""The Tree Dataset of Urban Street (branch subset) in its published Pascal VOC layout.

Layout (``ROOT`` may be the folder holding ``VOCdevkit`` or the ``VOC2012`` folder itself)::

    VOCdevkit/VOC2012/JPEGImages/STEM.jpg
    VOCdevkit/VOC2012/SegmentationClass/STEM.png     one RGB colour per class
    VOCdevkit/VOC2012/ImageSets/Segmentation/{train,val,test}.txt
    class_names.txt                                  first line: background

The masks use the standard Pascal VOC colour map (class ``k`` gets the bit-interleaved colour
of index ``k``; labelme's ``labelme2voc`` writes exactly this) and VOC's cream ``(224, 224, 192)``
for "void". As in the paper, every tree species becomes ``branch`` (1); void becomes 255. A
colour outside the map is an error. File stems contain spaces and parentheses, and a stem can end
in a space: list files are split on line breaks only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from branchseg.data.folder import IGNORE_INDEX, DatasetError, PairDataset, read_image

__all__ = ["VOID_COLOUR", "VOCDataset", "voc_colormap"]

VOID_COLOUR = (224, 224, 192)


def voc_colormap(n: int = 256) -> np.ndarray:
    """The Pascal VOC colour map, ``(n, 3)`` ``uint8`` RGB.

    >>> voc_colormap(4).tolist()
    [[0, 0, 0], [128, 0, 0], [0, 128, 0], [128, 128, 0]]
    """
    cmap = np.zeros((n, 3), np.uint8)
    for i in range(n):
        c, r, g, b = i, 0, 0, 0
        for j in range(8):
            r |= ((c >> 0) & 1) << (7 - j)
            g |= ((c >> 1) & 1) << (7 - j)
            b |= ((c >> 2) & 1) << (7 - j)
            c >>= 3
        cmap[i] = (r, g, b)
    return cmap


def _voc_dir(root: Path) -> Path:
    for cand in (root, root / "VOCdevkit" / "VOC2012", root / "VOC2012"):
        if (cand / "JPEGImages").is_dir():
            return cand
    raise DatasetError(f"no Pascal VOC layout under {root}: expected VOCdevkit/VOC2012/JPEGImages/")


def _class_names(root: Path, voc: Path) -> list[str]:
    for folder in dict.fromkeys((root, voc, voc.parent, voc.parent.parent)):
        cand = folder / "class_names.txt"
        if cand.is_file():
            names = [n.strip() for n in cand.read_text(encoding="utf-8").splitlines() if n.strip()]
            if len(names) < 2:
                raise DatasetError(f"{cand} needs background plus at least one class")
            return names
    raise DatasetError(f"no class_names.txt in {root} or {voc}")


class VOCDataset(PairDataset):
    """One split of a VOC-layout data set, with every non-background class mapped to branch.

    Parameters
    ----------
    root
        Folder holding ``VOCdevkit`` (or the ``VOC2012`` folder).
    split
        ``train``, ``val`` or ``test`` (a file in ``ImageSets/Segmentation``).
    strict
        Raise if files are missing; else keep the pairs found and list the rest in
        ``problems``.
    """

    def __init__(self, root: str | Path, split: str, strict: bool = True) -> None:
        self.root = Path(root)
        self.voc = _voc_dir(self.root)
        self.class_names = _class_names(self.root, self.voc)
        list_file = self.voc / "ImageSets" / "Segmentation" / f"{split}.txt"
        if not list_file.is_file():
            raise DatasetError(f"no split {split!r}: {list_file} does not exist")
        # Line breaks only: a stem may end in a space.
        stems = [s.rstrip("\r\n") for s in list_file.read_text(encoding="utf-8").splitlines()]
        self._collect(
            [s for s in stems if s.strip()],
            lambda s: self.voc / "JPEGImages" / f"{s}.jpg",
            lambda s: self.voc / "SegmentationClass" / f"{s}.png",
            list_file,
            strict=strict,
        )
        cmap = voc_colormap(len(self.class_names)).astype(np.int64)
        # Colour code r*65536 + g*256 + b -> label.
        self._codes = {
            int(c[0] << 16 | c[1] << 8 | c[2]): (0 if k == 0 else 1) for k, c in enumerate(cmap)
        }
        self._codes[VOID_COLOUR[0] << 16 | VOID_COLOUR[1] << 8 | VOID_COLOUR[2]] = IGNORE_INDEX

    def read_stored(self, path: Path) -> np.ndarray:
        """Labels 0/1/255 of the RGB class-colour mask at ``path`` (the ``0-1`` convention)."""
        return self.mask_to_labels(read_image(path), path)

    def mask_to_labels(self, rgb: np.ndarray, where: Path) -> np.ndarray:
        """Map an ``(H, W, 3)`` RGB class-colour mask to 0/1/255 labels."""
        code = (
            (rgb[..., 0].astype(np.int64) << 16) | (rgb[..., 1].astype(np.int64) << 8) | rgb[..., 2]
        )
        values, inverse = np.unique(code, return_inverse=True)
        unknown = [v for v in values.tolist() if v not in self._codes]
        if unknown:
            cols = [((v >> 16) & 255, (v >> 8) & 255, v & 255) for v in unknown[:5]]
            raise DatasetError(
                f"mask {where} has colours {cols} that are not classes of class_names.txt "
                f"({len(self.class_names)} classes, Pascal VOC colour map)"
            )
        lut = np.array([self._codes[v] for v in values.tolist()], np.uint8)
        return lut[inverse.reshape(code.shape)]
