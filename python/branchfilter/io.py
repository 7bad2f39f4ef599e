"""Reading masks, photos and videos and writing PNGs and videos, with OpenCV.

Files go through ``numpy.fromfile`` / ``cv2.imdecode`` (and ``cv2.imencode`` / ``tofile``)
rather than ``cv2.imread`` / ``cv2.imwrite``, which cannot open non-ASCII paths on Windows.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from .errors import BranchfilterValueError

__all__ = [
    "IMAGE_SUFFIXES",
    "VIDEO_SUFFIXES",
    "VideoReader",
    "image_files",
    "open_video_writer",
    "partial_path",
    "read_image",
    "read_mask",
    "write_bytes_atomically",
    "write_png",
]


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
        If OpenCV cannot decode the file (not an image, or truncated), a float image holds NaN
        or infinity, or a colour image looks like a photograph: more than
        :data:`MAX_MASK_COLOURS` distinct colours among its pixels whose channels differ by more
        than a few levels. Grey masks pass, JPEG-compressed ones included; masks with a colour
        per class pass when saved losslessly.
    """
    path = Path(path)
    image = _decode(path, cv2.IMREAD_UNCHANGED)
    if image.dtype.kind == "f" and not np.isfinite(image).all():
        raise BranchfilterValueError(
            f"{path} holds NaN or infinity; threshold it into a mask first"
        )
    if image.ndim == 3 and image.shape[2] >= 3:
        _refuse_photographs(path, image[..., :3])
    if image.ndim == 2:
        foreground = image != 0
    elif image.shape[2] in (2, 4):
        # Grey + alpha or BGRA: the last channel is alpha, and a transparent pixel is background
        # whatever colour it stores (editors often keep colour under alpha 0).
        foreground = (image[..., :-1] != 0).any(axis=2) & (image[..., -1] != 0)
    else:
        foreground = (image != 0).any(axis=2)
    return foreground.astype(np.uint8)


#: A colour image with more distinct colours than this (among its clearly coloured pixels, at
#: 32 levels a channel) is a photograph, not a mask.
MAX_MASK_COLOURS = 16


def _refuse_photographs(path: Path, colour: NDArray[Any]) -> None:
    """Raise if a 3-channel image looks like a photograph rather than a mask.

    A mask has one colour per class; JPEG noise on a grey mask moves its channels apart by a
    few levels only, so only pixels whose channels differ by more than 8 levels (of 255) count.
    """
    full = float(np.iinfo(colour.dtype).max) if colour.dtype.kind in "ui" else 1.0
    levels = colour.astype(np.float64) * (32.0 / full)  # 32 levels a channel
    spread = levels.max(axis=2) - levels.min(axis=2)
    coloured = levels[spread > 1.0].astype(np.int64)
    if coloured.size == 0:
        return
    distinct = np.unique(coloured[:, 0] * 1024 + coloured[:, 1] * 32 + coloured[:, 2]).size
    if distinct > MAX_MASK_COLOURS:
        raise BranchfilterValueError(
            f"{path} looks like a photograph ({distinct} distinct colours), not a mask; to find "
            f"the branches in a photograph, run 'branchfilter run {path}'. A mask is grey, or "
            f"has at most {MAX_MASK_COLOURS} colours and is saved losslessly (PNG)."
        )


def read_image(path: str | os.PathLike[str]) -> NDArray[np.uint8]:
    """Read a photo as an 8-bit RGB image, the input of :class:`branchfilter.Pipeline`.

    Parameters
    ----------
    path : str or path-like
        Any 8- or 16-bit image OpenCV decodes (PNG, JPEG, TIFF, BMP, WebP, ...): grey is
        repeated into three channels, alpha is dropped, 16-bit values are scaled to 8 bits
        (``round(v / 257)``), and the EXIF orientation of JPEGs is applied.

    Returns
    -------
    ndarray of uint8, shape (H, W, 3)
        RGB (not OpenCV's usual BGR), C-contiguous.

    Raises
    ------
    FileNotFoundError, IsADirectoryError, OSError
        As :func:`read_mask`.
    ValueError
        If OpenCV cannot decode the file, or it holds floating-point pixels.
    """
    path = Path(path)
    # One decoder call does the grey, alpha, palette and BGR -> RGB conversions.
    image = _decode(path, cv2.IMREAD_COLOR_RGB | cv2.IMREAD_ANYDEPTH)
    if image.dtype == np.uint16:
        return ((image.astype(np.uint32) + 128) // 257).astype(np.uint8)
    if image.dtype != np.uint8:
        raise BranchfilterValueError(
            f"{path} has {image.dtype} pixels; convert it to 8 or 16 bits per channel first"
        )
    return image


#: Suffixes of the files :func:`image_files` takes from a folder (formats OpenCV decodes).
IMAGE_SUFFIXES = frozenset(
    {".png", ".jpg", ".jpeg", ".jpe", ".bmp", ".tif", ".tiff", ".webp", ".jp2", ".ppm", ".pgm"}
    | {".pnm", ".pbm"}
)
#: Suffixes ``branchfilter run`` opens as videos (FFmpeg through OpenCV).
VIDEO_SUFFIXES = frozenset(
    {".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv", ".ts"}
)


def image_files(folder: str | os.PathLike[str]) -> list[Path]:
    """The image files of ``folder`` (by suffix, not recursive), in natural order.

    Natural order sorts ``frame_2.png`` before ``frame_10.png``. Hidden files are left out.

    Raises
    ------
    FileNotFoundError
        If ``folder`` does not exist.
    NotADirectoryError
        If it is not a folder.
    OSError
        If it cannot be listed.
    """
    folder = Path(folder)
    if not folder.exists():
        raise FileNotFoundError(f"no such folder: {folder}")
    if not folder.is_dir():
        raise NotADirectoryError(f"{folder} is not a folder")
    try:
        entries = list(folder.iterdir())
    except OSError as exc:
        raise OSError(f"cannot list {folder}: {exc.strerror or exc}") from exc
    images = [
        p
        for p in entries
        if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") and not p.is_dir()
    ]
    return sorted(images, key=_natural_key)


def _natural_key(path: Path) -> list[tuple[int, int | str]]:
    return [(0, int(t)) if t.isdigit() else (1, t) for t in re.split(r"(\d+)", path.name) if t]


class VideoReader:
    """The frames of a video file as RGB images, with OpenCV's FFmpeg backend.

    Iterate over it once; use it as a context manager (or call :meth:`close`).

    Attributes
    ----------
    path : Path
        The file.
    fps : float or None
        The frame rate the container declares (None when it declares none).
    frame_count : int or None
        The number of frames it declares (None when unknown; FFmpeg estimates it from the
        duration for some containers).
    frames_read : int
        Frames decoded so far.

    Raises
    ------
    FileNotFoundError, IsADirectoryError
        A missing path or a folder.
    ValueError
        If OpenCV cannot open the file as a video; during iteration, if no frame can be decoded
        or the video ends more than one frame before its declared frame count (a truncated or
        damaged file), after yielding every frame it could decode.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = _existing_file(Path(path), "a video")
        with _opencv_warnings_off():
            self._capture = cv2.VideoCapture(str(self.path))
        if not self._capture.isOpened():
            self._capture.release()
            raise BranchfilterValueError(f"cannot open {self.path} as a video")
        fps = self._capture.get(cv2.CAP_PROP_FPS)
        count = self._capture.get(cv2.CAP_PROP_FRAME_COUNT)
        self.fps: float | None = fps if math.isfinite(fps) and 0 < fps <= 1000 else None
        self.frame_count: int | None = int(count) if math.isfinite(count) and count > 0 else None
        self.frames_read = 0

    def __iter__(self) -> Iterator[NDArray[np.uint8]]:
        while True:
            with _opencv_warnings_off():
                ok, frame = self._capture.read()
            if not ok:
                break
            self.frames_read += 1
            rgb = np.empty(frame.shape, np.uint8)
            cv2.cvtColor(frame, cv2.COLOR_BGR2RGB, dst=rgb)
            yield rgb
        if self.frames_read == 0:
            raise BranchfilterValueError(f"cannot decode any frame of {self.path}")
        # Declared counts of some containers are estimates: one frame short is not an error.
        if self.frame_count is not None and self.frames_read + 1 < self.frame_count:
            raise BranchfilterValueError(
                f"{self.path} ended after {self.frames_read} of its {self.frame_count} frames: "
                "the file is truncated or damaged"
            )

    def close(self) -> None:
        """Release the file."""
        self._capture.release()

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


#: The codec :func:`open_video_writer` uses for each suffix (what OpenCV's pip wheels encode).
VIDEO_CODECS = {".mp4": "mp4v", ".avi": "MJPG"}


def open_video_writer(
    path: str | os.PathLike[str], fps: float, size: tuple[int, int]
) -> cv2.VideoWriter:
    """Open ``path`` for writing BGR frames of ``size = (width, height)`` at ``fps``.

    ``.mp4`` gets MPEG-4 part 2 (``mp4v``), ``.avi`` Motion JPEG: both are in the FFmpeg that
    OpenCV's wheels ship, unlike H.264.

    Raises
    ------
    ValueError
        For a suffix other than ``.mp4`` and ``.avi``.
    OSError
        If OpenCV cannot open the file for writing.
    """
    path = Path(path)
    codec = VIDEO_CODECS.get(path.suffix.lower())
    if codec is None:
        raise BranchfilterValueError(
            f"cannot write {path}: videos are written as {', '.join(VIDEO_CODECS)}"
        )
    with _opencv_warnings_off():
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*codec), fps, size)
    if not writer.isOpened():
        raise OSError(f"cannot write the video {path} ({codec} at {fps} fps, size {size})")
    return writer


def _existing_file(path: Path, what: str) -> Path:
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder, not {what} file")
    if not path.exists():
        raise FileNotFoundError(f"no such file: {path}")
    return path


def _decode(path: Path, flags: int) -> NDArray[Any]:
    """Read and decode an image file; the errors of :func:`read_mask`."""
    _existing_file(path, "an image")
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise OSError(f"cannot open {path}: {exc.strerror or exc}") from exc
    # imdecode rejects an empty buffer with cv2.error instead of returning None.
    with _opencv_warnings_off():
        image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise BranchfilterValueError(f"cannot read {path} as an image")
    return image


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
        The file is written atomically (:func:`write_bytes_atomically`).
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
    write_bytes_atomically(path, encoded.tobytes())


def partial_path(path: str | os.PathLike[str]) -> Path:
    """The hidden file beside ``path`` that an atomic write fills before renaming it to ``path``.

    It keeps ``path``'s suffix, for writers that choose the format by it (OpenCV's videos), and
    holds this process's id, so that two processes never share one.

    >>> partial_path("out/a_mask.png") == Path(f"out/.a_mask.{os.getpid()}.partial.png")
    True
    """
    path = Path(path)
    return path.with_name(f".{path.stem}.{os.getpid()}.partial{path.suffix}")


def write_bytes_atomically(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` through :func:`partial_path` and a rename.

    Whoever reads ``path``, even after the writer was killed, finds the old file or the whole
    new one, never a part.

    Raises
    ------
    OSError
        If the file cannot be written (nothing is left behind then).
    """
    path = Path(path)
    partial = partial_path(path)
    try:
        partial.write_bytes(data)
        os.replace(partial, path)
    except OSError as exc:
        partial.unlink(missing_ok=True)
        raise OSError(f"cannot write {path}: {exc.strerror or exc}") from exc
    except BaseException:  # Ctrl-C between the write and the rename
        partial.unlink(missing_ok=True)
        raise
