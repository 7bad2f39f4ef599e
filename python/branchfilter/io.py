"""Reading segmentation masks from image files and writing PNGs, with OpenCV.

Files go through ``numpy.fromfile`` / ``cv2.imdecode`` (and ``cv2.imencode`` / ``tofile``)
rather than ``cv2.imread`` / ``cv2.imwrite``, which cannot open non-ASCII paths on Windows.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["read_mask", "write_png"]


def read_mask(path: str | os.PathLike[str]) -> NDArray[np.uint8]:
    """Read a mask image; any non-zero colour is foreground, transparent pixels are background.

    Parameters
    ----------
    path : str or path-like
        Any image OpenCV decodes: 8- or 16-bit (or float) grey, palette, RGB or RGBA, in any
        format OpenCV supports (PNG, TIFF, BMP, JPEG, ...). For an image with an alpha channel,
        a pixel is foreground when one of its colour channels is non-zero and its alpha is not 0.

    Returns
    -------
    ndarray of uint8, shape (H, W)
        1 for foreground, 0 for background.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    IsADirectoryError
        If ``path`` is a folder.
    OSError
        If the file cannot be opened (permissions, for instance).
    ValueError
        If OpenCV cannot decode the file (not an image, or truncated), or a float image holds
        NaN or infinity.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder, not an image file")
    if not path.exists():
        raise FileNotFoundError(f"no such file: {path}")
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise OSError(f"cannot open {path}: {exc.strerror or exc}") from exc
    # imdecode rejects an empty buffer with cv2.error instead of returning None.
    with _opencv_warnings_off():
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise ValueError(f"cannot read {path} as an image")
    if image.dtype.kind == "f" and not np.isfinite(image).all():
        raise ValueError(f"{path} holds NaN or infinity; threshold it into a mask first")
    if image.ndim == 2:
        foreground = image != 0
    elif image.shape[2] in (2, 4):
        # Grey + alpha or BGRA: the last channel is alpha, and a transparent pixel is background
        # whatever colour it stores (editors often keep colour under alpha 0).
        foreground = (image[..., :-1] != 0).any(axis=2) & (image[..., -1] != 0)
    else:
        foreground = (image != 0).any(axis=2)
    return foreground.astype(np.uint8)


@contextmanager
def _opencv_warnings_off() -> Iterator[None]:
    """Silence OpenCV's warnings for the duration of the block.

    A truncated file makes the decoder log a warning of its own, beside the ValueError that
    already reports it.
    """
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(level)


def write_png(path: str | os.PathLike[str], image: NDArray[np.uint8] | NDArray[np.uint16]) -> None:
    """Write ``image`` (grey ``(H, W)``, BGR ``(H, W, 3)`` or BGRA ``(H, W, 4)``) as a PNG.

    Parameters
    ----------
    path : str or path-like
        Destination; its folder must exist. The ``.png`` format is used whatever the suffix.
    image : ndarray of uint8 or uint16
        Pixels in OpenCV's channel order.

    Raises
    ------
    OSError
        If OpenCV cannot encode the image or the file cannot be written.
    """
    path = Path(path)
    try:
        ok, encoded = cv2.imencode(".png", image)
    except cv2.error as exc:  # unsupported dtype or channel count
        raise OSError(f"cannot encode {image.dtype} image of shape {image.shape} as PNG") from exc
    if not ok:
        raise OSError(f"cannot encode {image.dtype} image of shape {image.shape} as PNG")
    try:
        encoded.tofile(path)
    except OSError as exc:
        raise OSError(f"cannot write {path}: {exc.strerror or exc}") from exc
