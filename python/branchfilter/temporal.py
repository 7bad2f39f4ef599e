"""Temporal consistency for video: a stable mask from the current frame and the recent past,
and a health record for every frame (``docs/temporal.md``).

:class:`TemporalFilter` follows one ordered sequence of frames. For each it takes the frame's
image and the filter's :class:`~branchfilter.FilterResult` (layers ``mask_clean``,
``junction_buffer``, ``overlap_buffer`` and ``mask_filtered``) and returns the stable mask and a
:class:`FrameHealth`:

* the global motion since the previous frame is estimated by phase correlation on a grey image
  downscaled by ``motion_scale``, and the previous decisions are moved by it (whole pixels:
  the masks, and the running mean of the margin);
* **hysteresis of the network mask** (with ``mask_relief`` > 0, off by default):
  :meth:`TemporalFilter.steady_mask` grows the frame's branch mask into its weak mask (the
  pixels whose branch logit is within ``mask_relief`` of the best other class's) where the
  previous frame's mask, moved, was branch; the mask only grows, so every pixel the frame's
  own network mask marks stays in it;
* **a running mean of the network's margin** (with ``mask_smoothing`` > 0, off by default):
  :meth:`TemporalFilter.smooth_mask` decides the pixels the network is unsure of (margin
  within ``mask_band`` of 0) by the mean of the margin over the recent frames, moved with the
  content; the pixels it marks surely keep its decision;
* **hysteresis of the clearance:** :meth:`TemporalFilter.hint` gives the filter the previous
  stable mask, moved, as its ``stable_hint``: there the clearance test needs only
  ``D - clearance_relief``, elsewhere ``D`` (call it before filtering the frame);
* **safety:** no pixel of the current frame's junction or overlap buffers is ever stable;
* **keep and admit:** a stable pixel stays stable while the current clean mask is within
  ``keep_radius`` px of it and no buffer is, even when the per-frame rule drops its piece (a
  spur near its length limit, a piece left without refined skeleton) or the mask's edge moves;
  a pixel the per-frame filter newly calls stable needs support from the previous frame (a
  stable or per-frame stable pixel within ``confirm_radius`` px) and, with
  ``release_frames`` > 1, that many frames in a row outside the buffers;
* **health:** brightness, sharpness, the branch area against the previous sound frame and the
  motion's confidence raise the ``degraded`` flag with its reasons; a degraded frame falls back
  to the per-frame decision and restarts the history.

A :class:`branchfilter.Pipeline` made with ``temporal=True`` runs one for its frames.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ._types import FilterResult
from ._validation import check_float, check_int
from .errors import BranchfilterTypeError, BranchfilterValueError

__all__ = [
    "REASONS",
    "REQUIRED_LAYERS",
    "FrameHealth",
    "TemporalFilter",
    "TemporalParams",
    "TemporalResult",
]

#: The filter layers :meth:`TemporalFilter.update` reads.
REQUIRED_LAYERS = ("mask_clean", "junction_buffer", "overlap_buffer", "mask_filtered")
#: The reasons a frame can be degraded, in the order :attr:`FrameHealth.reasons` lists them.
REASONS = ("too_dark", "too_blurred", "branch_area_loss", "motion_failed")

Mask = NDArray[np.bool_]
#: A mask as 0/1 bytes, for OpenCV's byte operations (whose stubs return untyped arrays).
Bytes = NDArray[Any]


@dataclass(frozen=True, kw_only=True)
class TemporalParams:
    """Parameters of :class:`TemporalFilter` (``docs/temporal.md`` says how they were set).

    Parameters
    ----------
    motion_scale : int, default 4
        The motion is estimated on the green channel downscaled by this factor (1..16).
    keep_radius : int, default 3
        A stable pixel stays stable while a pixel of the current clean mask is this close (px,
        square) and no pixel of the current buffers is (0..15).
    confirm_radius : int or None, default 25
        A newly stable pixel needs a stable or per-frame stable pixel of the previous frame
        this close, after the motion (px, square; 0..255; None: no such need).
    release_frames : int, default 1
        A pixel of a junction or overlap buffer becomes stable again only after this many
        frames in a row outside the buffers, the current one included (1: at once; 1..255).
    clearance_relief : int, default 2
        ``delta``, px: where the previous frame was stable (moved by the motion), the filter's
        clearance test needs only ``D - delta`` (:meth:`TemporalFilter.hint`; 0..255, 0: off).
    mask_relief : float, default 0
        Logits: where the previous frame's network mask (moved) had branch, a pixel is branch
        when its branch logit is within this of the best other class's
        (:meth:`TemporalFilter.steady_mask`; ``Pipeline`` makes the weak mask; 0..1000, 0: off).
        Off by default: it flickers less but can join branches that run close together, which
        then leak (``docs/temporal.md``).
    mask_smoothing : float, default 0
        The weight of the past in a running mean of the network's branch margin (the branch
        logit less the best other class's), moved with the content: the frame's mask is where
        the mean is above 0 (:meth:`TemporalFilter.smooth_mask`; 0..0.95, 0: off). Not with
        ``mask_relief``.
    mask_band : float, default 3
        Logits: the running mean decides only the pixels whose own margin is within this of 0;
        a pixel the network marks more surely keeps the network's decision, so the past never
        hides what the frame sees clearly (above 0, up to 1000).
    min_confidence : float, default 0.06
        A motion estimate whose phase-correlation response is below this failed (0..1).
    dark_level : float, default 16
        A frame whose mean green level (0..255) is below this is too dark.
    blur_ratio : float, default 0.25
        A frame whose sharpness (variance of the Laplacian of the green channel downscaled by
        ``2 * motion_scale``) is below this share of the previous sound frame's is too blurred
        (0..1).
    area_loss : float, default 0.5
        A frame whose clean branch area is below this share of the previous sound frame's has
        lost branch area (0..1) ...
    min_area_share : float, default 0.002
        ... when that area was at least this share of the frame (0..1).
    rebase_after : int, default 10
        After this many degraded frames in a row, the references (area, sharpness) are taken
        from the current frame, so that a lasting change of scene stops being a failure (>= 1).

    Raises
    ------
    TypeError
        A value of the wrong type.
    ValueError
        A value out of its range.
    """

    motion_scale: int = 4
    keep_radius: int = 3
    confirm_radius: int | None = 25
    release_frames: int = 1
    clearance_relief: int = 2
    mask_relief: float = 0.0
    mask_smoothing: float = 0.0
    mask_band: float = 3.0
    min_confidence: float = 0.06
    dark_level: float = 16.0
    blur_ratio: float = 0.25
    area_loss: float = 0.5
    min_area_share: float = 0.002
    rebase_after: int = 10

    def __post_init__(self) -> None:
        for name, low, high in (
            ("motion_scale", 1, 16),
            ("keep_radius", 0, 15),
            ("release_frames", 1, 255),
            ("clearance_relief", 0, 255),
            ("rebase_after", 1, 1 << 30),
        ):
            object.__setattr__(self, name, check_int(name, getattr(self, name), low, high))
        if self.confirm_radius is not None:
            object.__setattr__(
                self, "confirm_radius", check_int("confirm_radius", self.confirm_radius, 0, 255)
            )
        for name, top in (
            ("mask_relief", 1000.0),
            ("mask_smoothing", 0.95),
            ("min_confidence", 1.0),
            ("dark_level", 255.0),
            ("blur_ratio", 1.0),
            ("area_loss", 1.0),
            ("min_area_share", 1.0),
        ):
            object.__setattr__(self, name, check_float(name, getattr(self, name), 0.0, top))
        band = check_float("mask_band", self.mask_band, 0.0, 1000.0)
        if band == 0:
            raise BranchfilterValueError("mask_band must be above 0, got 0")
        object.__setattr__(self, "mask_band", band)
        if self.mask_relief > 0 and self.mask_smoothing > 0:
            raise BranchfilterValueError(
                "mask_relief and mask_smoothing are two ways to steady the network's mask; "
                "set one of them"
            )

    def as_dict(self) -> dict[str, int | float]:
        """The parameters as a plain, JSON-ready dict."""
        return asdict(self)


@dataclass(frozen=True, kw_only=True)
class FrameHealth:
    """What :class:`TemporalFilter` saw of one frame.

    Attributes
    ----------
    frame : int
        Frames since the last reset, from 0.
    motion : tuple of float or None
        ``(dx, dy)``, px: where the content of the previous frame moved to in this one. None
        on the first frame, after a reset, or after a frame that was too dark, too blurred or
        lost its branch area (nothing sound to compare with).
    motion_confidence : float or None
        The phase-correlation response, 0..1 (None with ``motion``).
    brightness : float
        Mean green level, 0..255.
    sharpness : float
        Variance of the Laplacian of the green channel downscaled by ``2 * motion_scale``.
    sharpness_ratio : float or None
        ``sharpness`` over the previous sound frame's.
    branch_area : int
        Pixels of the clean branch mask (``mask_clean``).
    branch_continuity : float or None
        ``branch_area`` over the previous sound frame's.
    stable_area : int
        Pixels of the stable mask.
    stable_continuity : float or None
        ``stable_area`` over the previous frame's.
    stable_changed : float or None
        The share of the stable mask that changed: ``|S ^ S'| / |S | S'|`` with ``S'`` the
        previous stable mask moved by ``motion`` (0 when both are empty; None without motion).
    degraded : bool
        True when any reason holds; the stable mask is then the per-frame one.
    reasons : tuple of str
        Those of :data:`REASONS` that hold.
    """

    frame: int
    motion: tuple[float, float] | None
    motion_confidence: float | None
    brightness: float
    sharpness: float
    sharpness_ratio: float | None
    branch_area: int
    branch_continuity: float | None
    stable_area: int
    stable_continuity: float | None
    stable_changed: float | None
    degraded: bool
    reasons: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready fields (lists for tuples)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["motion"] = None if self.motion is None else list(self.motion)
        out["reasons"] = list(self.reasons)
        return out


@dataclass(frozen=True, eq=False)
class TemporalResult:
    """The output of :meth:`TemporalFilter.update` for one frame.

    Attributes
    ----------
    mask_stable : ndarray of bool, shape (H, W)
        The stable mask.
    health : FrameHealth
        The frame's health record.
    time_ms : float
        Milliseconds the update took.
    """

    mask_stable: Mask
    health: FrameHealth
    time_ms: float


@dataclass(frozen=True)
class _Look:
    """What the image alone says about a frame: the small grey image and its signals."""

    image: NDArray[np.uint8]
    grey: NDArray[np.float32]
    brightness: float
    sharpness: float
    motion: tuple[tuple[float, float], float] | None
    ms: float
    #: The previous stable mask moved by the motion, when :meth:`TemporalFilter.hint` made it.
    before: Bytes | None = None
    #: Whether the image alone degrades the frame (too dark, too blurred, motion failed).
    unsound: bool = False
    #: The network mask :meth:`TemporalFilter.steady_mask` made, for the next frame.
    steady: Bytes | None = None
    #: The running mean of the margin :meth:`TemporalFilter.smooth_mask` made, for the next.
    mean: NDArray[np.float32] | None = None


def _sharpness(grey: NDArray[np.float32]) -> float:
    """Variance of the Laplacian of ``grey`` halved again (sensor noise averages out there)."""
    height, width = grey.shape
    half: NDArray[Any] = grey
    if min(height, width) >= 4:
        half = cv2.resize(grey, (width // 2, height // 2), interpolation=cv2.INTER_AREA)
    return float(cv2.Laplacian(half, cv2.CV_32F).var())


def _ratio(part: float, whole: float | None) -> float | None:
    return None if whole is None or whole <= 0 else part / whole


def _square(radius: int) -> NDArray[np.uint8]:
    return np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)


def _bytes(mask: Mask) -> Bytes:
    """A bool layer as 0/1 bytes (a view)."""
    return mask.view(np.uint8)


def _dilate(mask: Bytes, kernel: NDArray[np.uint8]) -> Bytes:
    """``mask`` dilated by ``kernel``; a 1x1 kernel returns ``mask`` itself."""
    return mask if kernel.shape == (1, 1) else cv2.dilate(mask, kernel)


def shift_mask(mask: NDArray[Any], dx: int, dy: int, fill: int | NDArray[Any] = 0) -> NDArray[Any]:
    """``mask`` moved by ``(dx, dy)`` whole pixels; what comes in from outside is ``fill``.

    Parameters
    ----------
    mask : ndarray, shape (H, W)
        Any dtype.
    dx, dy : int
        Columns to the right, rows down.
    fill : int or ndarray
        The value of the pixels that come in from outside, or an array of ``mask``'s shape
        and dtype whose pixels they take.

    Returns
    -------
    ndarray
        A new array of the same shape and dtype: ``out[y + dy, x + dx] = mask[y, x]``.
    """
    height, width = mask.shape
    if abs(dx) >= width or abs(dy) >= height:
        return fill.copy() if isinstance(fill, np.ndarray) else np.full_like(mask, fill)
    src_y = slice(max(0, -dy), height - max(0, dy))
    src_x = slice(max(0, -dx), width - max(0, dx))
    dst_y = slice(max(0, dy), height - max(0, -dy))
    dst_x = slice(max(0, dx), width - max(0, -dx))
    if not isinstance(fill, np.ndarray):
        out = np.full_like(mask, fill)
        out[dst_y, dst_x] = mask[src_y, src_x]
        return out
    out = np.empty_like(mask)
    out[dst_y, dst_x] = mask[src_y, src_x]
    # Only the strips that came in from outside take the fill's pixels.
    for strip in (
        np.s_[: dst_y.start],
        np.s_[dst_y.stop :],
        np.s_[:, : dst_x.start],
        np.s_[:, dst_x.stop :],
    ):
        out[strip] = fill[strip]
    return out


def _check_image(image: object, shape: tuple[int, ...] | None) -> None:
    """``image`` is a uint8 grey or RGB frame of ``shape`` (H, W) (any size for None)."""
    if not isinstance(image, np.ndarray):
        raise BranchfilterTypeError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise BranchfilterTypeError(f"image must have dtype uint8, got {image.dtype}")
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)) or (
        shape is not None and image.shape[:2] != shape
    ):
        size = "(H, W)" if shape is None else f"{shape} or {(*shape, 3)} (the filter's layers)"
        raise BranchfilterValueError(f"image must have shape {size}, got {image.shape}")


class TemporalFilter:
    """Stable masks consistent across the frames of one video, and a health record per frame.

    Parameters
    ----------
    params : TemporalParams, optional
        Thresholds and radii; default ``TemporalParams()``.
    stabilize : bool
        False: the stable mask is always the per-frame one and only the health is tracked.

    Notes
    -----
    One instance follows one ordered sequence; call :meth:`reset` before another. It keeps the
    previous frame's downscaled grey image and its decisions (one byte per pixel).

    Examples
    --------
    >>> import numpy as np
    >>> import branchfilter as bf
    >>> from branchfilter.temporal import TemporalFilter
    >>> mask = np.zeros((120, 160), bool)
    >>> mask[10:110, 75:85] = True
    >>> frame = np.full((120, 160, 3), 128, np.uint8)
    >>> tracker = TemporalFilter()
    >>> out = tracker.update(frame, bf.filter_mask(mask))
    >>> out.health.degraded, out.mask_stable.shape
    (False, (120, 160))
    """

    def __init__(self, params: TemporalParams | None = None, *, stabilize: bool = True) -> None:
        if params is None:
            params = TemporalParams()
        elif not isinstance(params, TemporalParams):
            raise BranchfilterTypeError(
                f"params must be a TemporalParams, got {type(params).__name__}"
            )
        self.params = params
        self.stabilize = bool(stabilize)
        self._keep_kernel = _square(params.keep_radius)
        self._confirm_kernel = (
            None if params.confirm_radius is None else _square(params.confirm_radius)
        )
        self._window: NDArray[Any] | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the past: the next frame starts a new sequence."""
        self._frame = 0
        self._grey: NDArray[np.float32] | None = None
        #: Previous frame's decisions as 0/1 bytes: stable, and per-frame stable.
        self._stable: Bytes | None = None
        #: Previous frame's network mask after :meth:`steady_mask`, 0/1 bytes.
        self._steady: Bytes | None = None
        #: Previous frame's running mean of the branch margin (:meth:`smooth_mask`).
        self._mean: NDArray[np.float32] | None = None
        self._stable_now: Bytes | None = None
        #: Frames in a row outside the buffers, up to 255.
        self._clear: NDArray[np.uint8] | None = None
        self._shape: tuple[int, int] | None = None
        self._area: int | None = None
        self._sharpness: float | None = None
        self._stable_area: int | None = None
        self._degraded_run = 0
        #: The frame :meth:`hint` looked at, for :meth:`update` to reuse.
        self._look: _Look | None = None

    def _small_grey(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        """The green channel (or the grey image) downscaled by ``motion_scale``, float32."""
        scale = self.params.motion_scale
        plane = image[..., 1] if image.ndim == 3 else image
        height, width = plane.shape
        size = (max(width // scale, 1), max(height // scale, 1))
        if scale > 1:
            # Every other pixel first: the area average then reads a quarter of the bytes.
            step = 2 if scale % 2 == 0 and min(height, width) >= 2 * scale else 1
            source = np.ascontiguousarray(plane[::step, ::step])
            small = cv2.resize(source, size, interpolation=cv2.INTER_AREA)
        else:
            small = np.ascontiguousarray(plane)
        return small.astype(np.float32)

    def _motion(self, grey: NDArray[np.float32]) -> tuple[tuple[float, float], float] | None:
        """Phase correlation of the previous and the current small image: shift (px), response."""
        previous = self._grey
        if previous is None or previous.shape != grey.shape or min(grey.shape) < 2:
            return None
        if self._window is None or self._window.shape != grey.shape:
            self._window = cv2.createHanningWindow(grey.shape[::-1], cv2.CV_32F)
        (dx, dy), response = cv2.phaseCorrelate(previous, grey, self._window)
        scale = self.params.motion_scale
        if not (math.isfinite(dx) and math.isfinite(dy) and math.isfinite(response)):
            return (0.0, 0.0), 0.0
        return (float(dx) * scale, float(dy) * scale), float(min(max(response, 0.0), 1.0))

    def _see(self, image: NDArray[np.uint8]) -> _Look:
        """The image's signals and the motion since the previous sound frame."""
        start = time.perf_counter()
        grey = self._small_grey(image)
        brightness = float(grey.mean())
        sharpness = _sharpness(grey)
        motion = self._motion(grey)
        ms = (time.perf_counter() - start) * 1e3
        return _Look(image, grey, brightness, sharpness, motion, ms)

    def _image_reasons(self, look: _Look) -> list[str]:
        """The reasons to degrade the frame that its image alone gives."""
        p = self.params
        reasons = []
        if look.brightness < p.dark_level:
            reasons.append("too_dark")
        ratio = _ratio(look.sharpness, self._sharpness)
        if ratio is not None and ratio < p.blur_ratio:
            reasons.append("too_blurred")
        if look.motion is not None and look.motion[1] < p.min_confidence:
            reasons.append("motion_failed")
        return reasons

    def hint(self, image: NDArray[np.uint8]) -> Mask | None:
        """The filter's ``stable_hint`` for the next frame: the previous stable mask moved by
        the motion, so that the frame's clearance test needs only ``D - clearance_relief``
        where the sequence was stable (``docs/temporal.md``, rule 3).

        Call it before filtering the frame, then :meth:`update` with the same image and the
        filter's result; the motion is estimated once.

        Parameters
        ----------
        image : ndarray of uint8, shape (H, W, 3) or (H, W)
            The frame, as for :meth:`update`.

        Returns
        -------
        ndarray of bool, shape (H, W), or None
            None when there is nothing to hint: ``clearance_relief`` is 0, the filter does not
            stabilize, there is no previous sound frame, or the frame is degraded by what its
            image shows (too dark, too blurred, a failed motion estimate).

        Raises
        ------
        TypeError, ValueError
            As :meth:`update`, for the image.
        """
        _check_image(image, self._shape)
        look = self._see(image)
        look = replace(look, unsound=bool(self._image_reasons(look)))
        self._look = look
        if (
            not self.stabilize
            or self.params.clearance_relief == 0
            or look.motion is None
            or self._stable is None
            or look.unsound
        ):
            return None
        (dx, dy), _ = look.motion
        before = shift_mask(self._stable, round(dx), round(dy))
        self._look = replace(look, before=before)
        hint = before.view(np.bool_)
        hint.flags.writeable = False  # update() reuses it
        return hint

    def steady_mask(self, mask: NDArray[Any], weak: NDArray[Any]) -> Mask:
        """The frame's network mask with hysteresis (``docs/temporal.md``, rule 2): ``mask``,
        grown into ``weak`` where the previous frame's steady mask, moved, was branch.

        Call it after :meth:`hint` for the frame and filter what it returns. A pixel the
        network marks only weakly stays branch while it was branch in the previous frame; a new
        one needs the network's own decision. The mask only grows: every pixel of ``mask`` is
        in the result, so what the frame's network sees is never hidden by the past.

        Parameters
        ----------
        mask : ndarray of bool, shape (H, W)
            The frame's network mask (``argmax == branch``).
        weak : ndarray of bool, shape (H, W)
            The frame's weak mask: the pixels whose branch logit is within
            ``params.mask_relief`` of the best other class's
            (:meth:`branchfilter.Pipeline.branch_mask` with ``relief``); usually a superset of
            ``mask``.

        Returns
        -------
        ndarray of bool, shape (H, W)
            Read-only. Equal to ``mask`` (a copy) when there is no previous steady mask (the
            first frame, after a frame that is no reference, or a frame that did not call
            this), when the image degrades the frame or its motion failed, or when the filter
            does not stabilize.

        Raises
        ------
        TypeError
            ``mask`` or ``weak`` is not a numpy bool array.
        ValueError
            Their shapes differ from each other or from the frame's, or :meth:`hint` was not
            called for the frame.
        """
        look = self._frame_look("steady_mask", mask=(mask, np.bool_), weak=(weak, np.bool_))
        start = time.perf_counter()
        previous = self._steady
        shift = self._shift_from(look, previous)
        if shift is not None:
            assert previous is not None
            weak_bytes = np.ascontiguousarray(_bytes(weak))
            held = cv2.bitwise_and(shift_mask(previous, *shift), weak_bytes)
            steady = cv2.bitwise_or(np.ascontiguousarray(_bytes(mask)), held)
        else:
            steady = mask.astype(np.uint8)  # remembered: never the caller's array
        ms = (time.perf_counter() - start) * 1e3
        self._look = replace(look, steady=steady, ms=look.ms + ms)
        out = steady.view(np.bool_)
        out.flags.writeable = False  # remembered for the next frame
        return out

    def smooth_mask(self, mask: NDArray[Any], margin: NDArray[Any]) -> Mask:
        """The frame's network mask from a running mean of its branch margin
        (``docs/temporal.md``, rule 2, with ``params.mask_smoothing``).

        The mean is ``(1 - w) * margin + w * previous mean`` (moved by the motion; where the
        content comes in from outside the frame, the margin alone), ``w = mask_smoothing``.
        A pixel whose margin is within ``mask_band`` of 0 is branch where the mean is above 0;
        every other pixel keeps ``mask``. So a pixel the network is unsure of follows the
        recent frames, both ways, and what the frame marks surely is never changed by the past.
        Call it after :meth:`hint` for the frame and filter what it returns.

        Parameters
        ----------
        mask : ndarray of bool, shape (H, W)
            The frame's network mask (``argmax == branch``).
        margin : ndarray of float32, shape (H, W)
            The branch logit less the best other class's
            (:meth:`branchfilter.Pipeline.branch_margin`).

        Returns
        -------
        ndarray of bool, shape (H, W)
            Read-only. Equal to ``mask`` (a copy) when there is no previous mean (the first
            frame, after a frame that is no reference, or a frame that did not call this), when
            the image degrades the frame or its motion failed, or when the filter does not
            stabilize.

        Raises
        ------
        TypeError
            ``mask`` is not a numpy bool array, or ``margin`` not a float32 one.
        ValueError
            Their shapes differ from the frame's, ``margin`` is not finite, or :meth:`hint` was
            not called for the frame.
        """
        look = self._frame_look("smooth_mask", mask=(mask, np.bool_), margin=(margin, np.float32))
        start = time.perf_counter()
        margin = np.ascontiguousarray(margin)
        if not math.isfinite(cv2.sumElems(margin)[0]):
            raise BranchfilterValueError("margin must be finite (NaN or inf found)")
        previous = self._mean
        shift = self._shift_from(look, previous)
        if shift is None:
            mean = margin.copy()
            smooth = mask.copy()
        else:
            assert previous is not None
            weight = self.params.mask_smoothing
            past = shift_mask(previous, *shift, fill=margin)
            mean = cv2.addWeighted(margin, 1.0 - weight, past, weight, 0.0)
            # The mean decides where the frame is unsure, the frame's own mask elsewhere.
            band = self.params.mask_band
            smooth = mask.copy()
            unsure = cv2.inRange(margin, -band, band)
            cv2.copyTo(np.greater(mean, 0.0).view(np.uint8), unsure, smooth.view(np.uint8))
        ms = (time.perf_counter() - start) * 1e3
        self._look = replace(look, mean=mean, ms=look.ms + ms)
        smooth.flags.writeable = False
        return smooth

    def _frame_look(self, method: str, **arrays: tuple[object, type]) -> _Look:
        """The frame :meth:`hint` looked at, with ``arrays`` checked against it."""
        look = self._look
        if look is None:
            raise BranchfilterValueError(f"call hint(image) for the frame before {method}()")
        for name, (value, dtype) in arrays.items():
            if not isinstance(value, np.ndarray) or value.dtype != dtype:
                kind = "bool" if dtype is np.bool_ else np.dtype(dtype).name
                raise BranchfilterTypeError(
                    f"{name} must be a numpy {kind} array, got "
                    f"{getattr(value, 'dtype', type(value).__name__)}"
                )
            if value.shape != look.image.shape[:2]:
                raise BranchfilterValueError(
                    f"{name} has shape {value.shape}; the frame is {look.image.shape[:2]}"
                )
        return look

    def _shift_from(self, look: _Look, previous: NDArray[Any] | None) -> tuple[int, int] | None:
        """The whole-pixel motion by which ``previous`` (the last frame's) moves to this
        frame, or None when it must not be used: no previous, no sound motion, no
        stabilizing, or another frame size."""
        if (
            not self.stabilize
            or previous is None
            or look.motion is None
            or look.unsound
            or previous.shape != look.image.shape[:2]
        ):
            return None
        (dx, dy), _ = look.motion
        return round(dx), round(dy)

    def update(self, image: NDArray[np.uint8], result: FilterResult) -> TemporalResult:
        """Decide the stable mask of the next frame of the sequence and record its health.

        Parameters
        ----------
        image : ndarray of uint8, shape (H, W, 3) or (H, W)
            The frame (RGB, or grey), at the size of the filter's layers.
        result : FilterResult
            The filter's result for the frame's mask, with the layers of
            :data:`REQUIRED_LAYERS`.

        Returns
        -------
        TemporalResult

        Raises
        ------
        TypeError
            ``image`` is not a numpy ``uint8`` array, or ``result`` not a FilterResult.
        ValueError
            ``image`` has the wrong shape, ``result`` lacks a layer, or the frame size changed
            without a :meth:`reset`.
        """
        start = time.perf_counter()
        clean, stable_now, junction, overlap = (_bytes(m) for m in self._check(image, result))
        p = self.params
        look, self._look = self._look, None
        if look is None or look.image is not image:
            look = self._see(image)
            hint_ms = 0.0
        else:
            hint_ms = look.ms
        brightness, sharpness, motion = look.brightness, look.sharpness, look.motion
        area = cv2.countNonZero(clean)

        reasons = self._image_reasons(look)
        sharpness_ratio = _ratio(sharpness, self._sharpness)
        continuity = _ratio(area, self._area)
        if (
            continuity is not None
            and self._area is not None
            and self._area >= p.min_area_share * clean.size
            and continuity < p.area_loss
        ):
            reasons.append("branch_area_loss")
        degraded = bool(reasons)

        # Masks are 0/1 bytes here: cv2's byte operations, then views as bool.
        stable = stable_now
        changed: float | None = None
        clear: NDArray[np.uint8] | None = None
        hazard = cv2.bitwise_or(junction, overlap)
        shift = None if motion is None else (round(motion[0][0]), round(motion[0][1]))
        if self.stabilize and p.release_frames > 1:
            # Frames in a row outside the buffers, moved with the content.
            if shift is not None and self._clear is not None:
                clear = shift_mask(self._clear, *shift, fill=255)
                np.minimum(clear, 254, out=clear)
                clear += 1
            else:
                clear = np.full(hazard.shape, 255, np.uint8)
            clear[hazard.view(np.bool_)] = 0
        before: Bytes | None = None
        if shift is not None and self._stable is not None and self._stable_now is not None:
            before = look.before if look.before is not None else shift_mask(self._stable, *shift)
            if self.stabilize and not degraded:
                before_now = shift_mask(self._stable_now, *shift)
                near_hazard = _dilate(hazard, self._keep_kernel)
                near = _dilate(clean, self._keep_kernel)
                keep = cv2.subtract(cv2.bitwise_and(before, near), near_hazard)
                admitted = stable_now
                if self._confirm_kernel is not None:
                    support = _dilate(cv2.bitwise_or(before, before_now), self._confirm_kernel)
                    admitted = cv2.bitwise_and(admitted, support)
                if clear is not None:
                    released = (clear >= p.release_frames).view(np.uint8)
                    admitted = cv2.bitwise_and(admitted, released)
                stable = cv2.bitwise_or(keep, admitted)
        # The filter's own decision never meets its buffers; a hand-made result might.
        stable = cv2.subtract(stable, hazard)
        stable_area = cv2.countNonZero(stable)
        if before is not None:
            both = cv2.countNonZero(cv2.bitwise_and(stable, before))
            union = stable_area + cv2.countNonZero(before) - both
            changed = (union - both) / union if union else 0.0

        health = FrameHealth(
            frame=self._frame,
            motion=None if motion is None else motion[0],
            motion_confidence=None if motion is None else motion[1],
            brightness=brightness,
            sharpness=sharpness,
            sharpness_ratio=sharpness_ratio,
            branch_area=area,
            branch_continuity=continuity,
            stable_area=stable_area,
            stable_continuity=_ratio(stable_area, self._stable_area),
            stable_changed=changed,
            degraded=degraded,
            reasons=tuple(r for r in REASONS if r in reasons),
        )
        self._remember(look, stable, stable_now, stable_area, clear, area, sharpness, reasons)
        mask = stable.view(np.bool_)
        return TemporalResult(mask, health, (time.perf_counter() - start) * 1e3 + hint_ms)

    def _check(self, image: object, result: object) -> tuple[Mask, Mask, Mask, Mask]:
        if not isinstance(result, FilterResult):
            raise BranchfilterTypeError(
                f"result must be a FilterResult, got {type(result).__name__}"
            )
        layers = tuple(result.layer(name) for name in REQUIRED_LAYERS)
        shape = layers[0].shape
        _check_image(image, shape)
        if self._shape is not None and self._shape != shape:
            raise BranchfilterValueError(
                f"the frame size changed from {self._shape} to {shape}; call reset() to start "
                "a new sequence"
            )
        clean, junction, overlap, stable_now = layers
        return clean, stable_now, junction, overlap

    def _remember(
        self,
        look: _Look,
        stable: Bytes,
        stable_now: Bytes,
        stable_area: int,
        clear: NDArray[np.uint8] | None,
        area: int,
        sharpness: float,
        reasons: list[str],
    ) -> None:
        self._frame += 1
        self._shape = stable.shape
        self._stable_area = stable_area
        unsound = [r for r in reasons if r != "motion_failed"]
        if unsound:
            # Nothing of this frame is a reference: the next one starts afresh, with no motion.
            self._grey = self._stable = self._stable_now = self._steady = self._clear = None
            self._mean = None
            self._degraded_run += 1
            if self._degraded_run >= self.params.rebase_after:
                self._area, self._sharpness, self._degraded_run = area, sharpness, 0
            return
        # A failed motion estimate only breaks the chain: this frame starts a new history.
        self._degraded_run = 0
        self._grey = look.grey
        self._stable, self._stable_now, self._clear = stable, stable_now, clear
        self._steady, self._mean = look.steady, look.mean
        self._area, self._sharpness = area, sharpness
