"""The topology-guided structural filter in plain numpy, OpenCV and scikit-image.

This is the executable form of ``shared/spec/topology-filter.md``: one function per stage,
serial, obviously right, and never calling the Rust core. The fast implementation
(:func:`branchfilter.filter_mask`) must equal it bit for bit; the tests prove that.

Needs scikit-image 0.26 (``pip install 'branchfilter[reference]'``).
"""

from __future__ import annotations

import time
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._types import FilterParams, FilterResult
from ._validation import as_mask, check_max_num_iter

try:
    from skimage.morphology import skeletonize as _skimage_skeletonize
    from skimage.morphology import thin as _skimage_thin
except ImportError as exc:  # pragma: no cover - exercised in a subprocess test
    raise ImportError(
        "branchfilter.reference needs scikit-image 0.26: pip install 'branchfilter[reference]'"
    ) from exc

__all__ = [
    "column_runs",
    "filter_mask",
    "junction_buffer",
    "junction_map",
    "open_mask",
    "overlap_buffer",
    "refine_mask",
    "remove_small_components",
    "skeletonize",
    "thin",
]

#: A 2-D uint8 array of 0 and 1 (OpenCV's return types are too loose to say more).
Mask = NDArray[Any]

#: The 3x3 "ellipse" of OpenCV, which is the cross [[0,1,0],[1,1,1],[0,1,0]].
CROSS = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
#: Junction kernel of stage 4: the pixel weighs 10, each neighbour 1.
JUNCTION_KERNEL = np.array([[1, 1, 1], [1, 10, 1], [1, 1, 1]], dtype=np.float32)


def open_mask(mask: Mask) -> Mask:
    """Stage 1: opening by the 3x3 cross with OpenCV's default borders."""
    return cv2.morphologyEx(mask, cv2.MORPH_OPEN, CROSS)


def remove_small_components(mask: Mask, max_area: int) -> Mask:
    """Stages 2 and 8: drop 8-connected components of at most ``max_area`` pixels."""
    _, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] > max_area
    keep[0] = False
    return keep[labels].astype(np.uint8)


def junction_map(skeleton: Mask, threshold: int) -> Mask:
    """Stage 4: ``correlate(S, K) >= threshold`` with zeros outside the image."""
    response = cv2.filter2D(
        skeleton.astype(np.float32), -1, JUNCTION_KERNEL, borderType=cv2.BORDER_CONSTANT
    )
    return (response >= threshold).astype(np.uint8)


def column_runs(mask: Mask) -> NDArray[np.int32]:
    """Stage 5: ``N(x)``, the number of vertical foreground runs in each column."""
    starts = (mask[:-1] == 0) & (mask[1:] == 1)
    return (mask[0].astype(np.int32) + starts.sum(axis=0)).astype(np.int32)


def overlap_buffer(
    runs: NDArray[np.int32], shape: tuple[int, int], min_runs: int, radius: int
) -> Mask:
    """Stage 5: every pixel of the columns within ``radius`` of an overlap column."""
    covered = np.zeros(shape[1], dtype=np.bool_)
    for x in np.flatnonzero(runs >= min_runs):
        covered[max(0, x - radius) : x + radius + 1] = True
    return np.broadcast_to(covered, shape).astype(np.uint8)


def junction_buffer(junctions: Mask, box: int) -> Mask:
    """Stage 6: ``cv2.dilate`` of the junctions by a ``box`` x ``box`` square (anchor box // 2)."""
    if box > 2 * max(junctions.shape) + 2:
        # The box reaches past every edge from any pixel: one junction covers the whole image
        # (and a kernel this large is not worth allocating).
        return np.full_like(junctions, int(junctions.any()))
    return cv2.dilate(junctions, np.ones((box, box), np.uint8))


def refine_mask(safe_mask: Mask, skeleton_refined: Mask) -> Mask:
    """Stage 9: components of the safe mask that contain a pixel of the refined skeleton."""
    count, labels = cv2.connectedComponents(safe_mask, connectivity=8)
    keep = np.zeros(count, dtype=np.bool_)
    keep[labels[skeleton_refined > 0]] = True
    keep[0] = False
    return keep[labels].astype(np.uint8)


def filter_mask(mask: ArrayLike, **params: int) -> FilterResult:
    """The whole filter, stage by stage; the same signature and result as the fast one."""
    p = FilterParams(**params)
    laps = _Laps()
    m = (as_mask(mask) != 0).astype(np.uint8)
    mask_clean = remove_small_components(open_mask(m), p.min_area)
    laps.lap("preprocess")
    skeleton = _skimage_skeletonize(mask_clean.astype(bool)).astype(np.uint8)
    laps.lap("skeletonize")
    junctions = junction_map(skeleton, p.junction_threshold)
    laps.lap("junction")
    runs = column_runs(mask_clean)
    b_overlap = overlap_buffer(runs, m.shape, p.overlap_min_runs, p.overlap_radius)
    laps.lap("overlap")
    b_junction = junction_buffer(junctions, p.junction_box)

    unsafe = (b_overlap | b_junction).astype(bool)
    skeleton_safe = (skeleton.astype(bool) & ~unsafe).astype(np.uint8)
    skeleton_refined = remove_small_components(skeleton_safe, p.min_spur_area)
    mask_filtered = refine_mask(
        (mask_clean.astype(bool) & ~unsafe).astype(np.uint8), skeleton_refined
    )
    laps.lap("removal")

    skeleton_length = int(skeleton.sum())
    refined_length = int(skeleton_refined.sum())
    stats = {
        "skeleton_length": skeleton_length,
        "refined_length": refined_length,
        "safe_ratio": refined_length / skeleton_length if skeleton_length else 0.0,
        "junction_pixels": int(junctions.sum()),
        "junction_count": cv2.connectedComponents(junctions, connectivity=8)[0] - 1,
        "overlap_columns": int((runs >= p.overlap_min_runs).sum()),
        "removed_overlap_area": int((mask_clean & b_overlap).sum()),
        "removed_area": int(mask_clean.sum()) - int(mask_filtered.sum()),
    }
    as_bool = np.ascontiguousarray
    result = FilterResult(
        mask_clean=as_bool(mask_clean, dtype=np.bool_),
        skeleton=as_bool(skeleton, dtype=np.bool_),
        junctions=as_bool(junctions, dtype=np.bool_),
        overlap_buffer=as_bool(b_overlap, dtype=np.bool_),
        junction_buffer=as_bool(b_junction, dtype=np.bool_),
        skeleton_refined=as_bool(skeleton_refined, dtype=np.bool_),
        mask_filtered=as_bool(mask_filtered, dtype=np.bool_),
        column_runs=runs,
        stats=stats,
        params=p,
        timings=laps.times,
    )
    laps.lap("output")
    return result


class _Laps:
    """Milliseconds between successive calls of :meth:`lap`, by name."""

    def __init__(self) -> None:
        self.times: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.times[name] = (now - self._last) * 1e3
        self._last = now


def skeletonize(image: ArrayLike, *, method: str | None = None) -> NDArray[np.bool_]:
    """``skimage.morphology.skeletonize`` (or ``cv2.ximgproc.thinning``) behind the input rules."""
    if method not in (None, "zhang", "opencv"):
        raise ValueError(
            f"skeletonize method must be one of (None, 'zhang', 'opencv'), got {method!r}"
        )
    mask = as_mask(image, "image") != 0
    if method == "opencv":
        return _opencv_thinning(mask, cv2.ximgproc.THINNING_ZHANGSUEN)
    return np.asarray(_skimage_skeletonize(mask), dtype=np.bool_)


def thin(
    image: ArrayLike, max_num_iter: int | None = None, *, method: str = "guo-hall"
) -> NDArray[np.bool_]:
    """``skimage.morphology.thin`` (or ``cv2.ximgproc.thinning``) behind the input rules."""
    if method not in ("guo-hall", "opencv"):
        raise ValueError(f"thin method must be one of ('guo-hall', 'opencv'), got {method!r}")
    limit = check_max_num_iter(max_num_iter)
    mask = as_mask(image, "image") != 0
    if method == "opencv":
        if limit is not None:
            raise ValueError("cv2.ximgproc.thinning has no iteration limit: use max_num_iter=None")
        return _opencv_thinning(mask, cv2.ximgproc.THINNING_GUOHALL)
    return np.asarray(_skimage_thin(mask, max_num_iter=limit), dtype=np.bool_)


def _opencv_thinning(mask: NDArray[np.bool_], kind: int) -> NDArray[np.bool_]:
    """OpenCV's thinning fed the mask as 0/255, its output read back as bool."""
    return cv2.ximgproc.thinning(mask.astype(np.uint8) * 255, thinningType=kind) != 0
