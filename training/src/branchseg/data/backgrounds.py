"""Real photographs without nearby woody structure, used as backgrounds of the ``photo`` domain.

Each photograph was checked by eye: sky, sea, fields, rock, paths, interiors and man-made
objects, and no trees or branches (a tree in a "background" would teach the network that real
trunks are not branches). They come from Debian's wallpaper packages, installed by
``training/install-backgrounds.sh``; the licences are those of the packages' copyright files.

``$BRANCHSEG_BACKGROUNDS`` names a folder of images to use instead (the tests use a small
generated one).
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

__all__ = ["BACKGROUNDS", "Background", "BackgroundError", "load_backgrounds"]

#: Photographs are shrunk so that their longer side is at most this (a scene is ~512 px).
_MAX_SIDE = 1280


class BackgroundError(RuntimeError):
    """The background photographs are not installed (or the override folder is empty)."""


@dataclass(frozen=True)
class Background:
    """One catalogued photograph.

    Attributes
    ----------
    path
        Where the Debian package installs it.
    package
        The Debian package.
    licence
        SPDX identifier, from the package's copyright file.
    role
        ``"sky"`` (the upper part is open sky), ``"ground"`` (no sky: fields, rock, water,
        objects) or ``"any"`` (a whole scene, used as it is).
    """

    path: str
    package: str
    licence: str
    role: str


_LOMIRI = "/usr/share/backgrounds/"
_MATE = "/usr/share/backgrounds/mate/nature/"
_PLASMA = "/usr/share/wallpapers/"

BACKGROUNDS: tuple[Background, ...] = (
    Background(
        _LOMIRI + "Bridge_by_Sander_Klootwijk.jpg", "lomiri-wallpapers-16.04", "CC-BY-SA-4.0", "sky"
    ),
    Background(
        _LOMIRI + "sunset_by_Aitzol_Berasategi.jpg", "lomiri-wallpapers-16.04", "CC-BY-4.0", "sky"
    ),
    Background(
        _LOMIRI + "picosdeeuropa_by_Aitzol_Berasategi.jpg",
        "lomiri-wallpapers-16.04",
        "CC-BY-4.0",
        "sky",
    ),
    Background(_MATE + "Storm.jpg", "mate-backgrounds", "GPL-2+", "sky"),
    Background(
        _PLASMA + "Kite/contents/images/2560x1600.jpg",
        "plasma-workspace-wallpapers",
        "GPL-2+",
        "sky",
    ),
    Background(
        _PLASMA + "summer_1am/contents/images/2560x1600.jpg",
        "plasma-workspace-wallpapers",
        "GPL-2+",
        "sky",
    ),
    Background(
        _PLASMA + "ColdRipple/contents/images/2560x1600.jpg",
        "plasma-workspace-wallpapers",
        "GPL-2+",
        "sky",
    ),
    Background(_MATE + "Dune.jpg", "mate-backgrounds", "GPL-2+", "ground"),
    Background(_MATE + "GreenMeadow.jpg", "mate-backgrounds", "GPL-2+", "ground"),
    Background(_MATE + "Wood.jpg", "mate-backgrounds", "GPL-2+", "ground"),
    Background(_MATE + "Aqua.jpg", "mate-backgrounds", "GPL-2+", "ground"),
    Background(
        _PLASMA + "Volna/contents/images/5120x2880.jpg",
        "plasma-workspace-wallpapers",
        "GPL-2+",
        "ground",
    ),
    Background(
        _PLASMA + "DarkestHour/contents/images/2560x1600.jpg",
        "plasma-workspace-wallpapers",
        "GPL-2+",
        "any",
    ),
    Background(
        _LOMIRI + "Picture_1A_by_freespace.jpg", "lomiri-wallpapers-16.04", "CC-BY-4.0", "any"
    ),
    Background(
        _LOMIRI + "Picture_0B_by_freespace.jpg", "lomiri-wallpapers-16.04", "CC-BY-4.0", "any"
    ),
    Background(_LOMIRI + "Wine_by_Jakkub_Mede.jpg", "lomiri-wallpapers-16.04", "CC-BY-4.0", "any"),
    Background(
        _LOMIRI + "friends_by_Aitzol_Berasategi.jpg", "lomiri-wallpapers-16.04", "CC-BY-4.0", "any"
    ),
    Background(
        _LOMIRI + "greentock_by_Peter_Nerlich.jpg", "lomiri-wallpapers-16.04", "CC-BY-SA-4.0", "any"
    ),
    Background(
        _LOMIRI + "analogpattern_by_Peter_Nerlich.jpg",
        "lomiri-wallpapers-16.04",
        "CC-BY-SA-4.0",
        "any",
    ),
)

_IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


def _read(path: Path) -> np.ndarray:
    """RGB float32 in [0, 1], the longer side at most ``_MAX_SIDE``."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise BackgroundError(f"cannot read background photograph {path}")
    scale = _MAX_SIDE / max(bgr.shape[:2])
    if scale < 1:
        bgr = cv2.resize(bgr, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0


@functools.lru_cache(maxsize=2)
def load_backgrounds(folder: str | None = None) -> dict[str, tuple[np.ndarray, ...]]:
    """The photographs by role (``sky``, ``ground``, ``any``), decoded once per process.

    Parameters
    ----------
    folder
        A folder of images to use instead of the catalogue; default ``$BRANCHSEG_BACKGROUNDS``
        if set. Every image there serves in every role.

    Raises
    ------
    BackgroundError
        A catalogued photograph is missing (the message names the install script), or the
        folder holds no image.
    """
    folder = folder or os.environ.get("BRANCHSEG_BACKGROUNDS") or None
    if folder is not None:
        files = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES)
        if not files:
            raise BackgroundError(f"no .jpg or .png images in background folder {folder}")
        photos = tuple(_read(p) for p in files)
        return {"sky": photos, "ground": photos, "any": photos}
    missing = [b.path for b in BACKGROUNDS if not Path(b.path).is_file()]
    if missing:
        raise BackgroundError(
            f"{len(missing)} background photographs are not installed (first: {missing[0]}); "
            "run 'bash training/install-backgrounds.sh' (Debian's wallpaper packages), or set "
            "BRANCHSEG_BACKGROUNDS to a folder of tree-free photographs"
        )
    return {
        role: tuple(_read(Path(b.path)) for b in BACKGROUNDS if b.role == role)
        for role in ("sky", "ground", "any")
    }
