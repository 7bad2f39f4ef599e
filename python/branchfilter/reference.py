"""The topology-guided structural filter in plain numpy, OpenCV and scikit-image.

This is the executable form of the filter's contract, ``docs/filter.md``, and of its
medial-clearance extension, ``docs/clearance.md``: one function per stage, serial, obviously right,
and never calling the Rust core. The fast implementation (:func:`branchfilter.filter_mask`)
must equal it bit for bit; the tests prove that. Medial clearance needs exact integers where
scipy's distance transform gives floats, so its distances and its pair test are written out
here by brute force (vectorized, but over every candidate).

Needs scikit-image 0.26 (``pip install 'branchfilter[reference]'``).
"""

from __future__ import annotations

import collections
import math
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._types import FilterParams, FilterResult
from ._validation import as_mask, check_choice, check_hint, check_max_num_iter
from .errors import BranchfilterValueError

try:
    from skimage.morphology import skeletonize as _skimage_skeletonize
    from skimage.morphology import thin as _skimage_thin
except ImportError as exc:  # pragma: no cover - exercised in a subprocess test
    raise ImportError(
        "branchfilter.reference needs scikit-image 0.26: pip install 'branchfilter[reference]'"
    ) from exc

__all__ = [
    "DEFAULTS",
    "PRESETS",
    "Clearance",
    "arm_line",
    "clearance_conflicts",
    "column_runs",
    "fill_small_holes",
    "filter_mask",
    "filter_params",
    "inscribed_disks",
    "join_knots",
    "junction_buffer",
    "junction_map",
    "junction_points",
    "medial_clearance",
    "merge_junctions",
    "open_mask",
    "overlap_buffer",
    "prune_spurs",
    "refine_mask",
    "remove_small_components",
    "skeletonize",
    "spur_pruning",
    "squared_distance_to_background",
    "thin",
    "widened",
    "widening",
    "width_boxes",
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


def fill_small_holes(mask: Mask, max_area: int) -> Mask:
    """Stage 2: fill the 8-connected background components of at most ``max_area`` pixels that
    have no pixel on the image's edge."""
    if max_area == 0:
        return mask
    _, labels, stats, _ = cv2.connectedComponentsWithStats(1 - mask, connectivity=8)
    fill = stats[:, cv2.CC_STAT_AREA] <= max_area
    fill[np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])] = False
    fill[0] = False  # the foreground
    return (mask | fill[labels]).astype(np.uint8)


def junction_response(skeleton: Mask) -> Mask:
    """``R = correlate(S, K)`` with zeros outside the image (small integers, exact in float32)."""
    return cv2.filter2D(
        skeleton.astype(np.float32), -1, JUNCTION_KERNEL, borderType=cv2.BORDER_CONSTANT
    )


def junction_map(skeleton: Mask, threshold: int) -> Mask:
    """Stage 4: ``correlate(S, K) >= threshold`` with zeros outside the image."""
    return (junction_response(skeleton) >= threshold).astype(np.uint8)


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


#: The parameters' defaults as ``docs/filter.md`` states them, written here rather than taken
#: from the core's contract, so that the parity tests catch a wrong default there.
DEFAULTS: dict[str, int | str] = {
    "min_area": 150,
    "max_hole_area": 0,
    "junction_threshold": 13,
    "overlap_min_runs": 2,
    "overlap_radius": 30,
    "junction_box": 30,
    "min_spur_area": 20,
    "overlap_rule": "clearance",
    "clearance": 30,
    "clearance_spur_length": 20,
    "junction_source": "auto",
    "clearance_width_percent": 0,
    "junction_width_percent": 0,
    "spur_width_percent": 0,
    "junction_merge_percent": 0,
    "clearance_fold_percent": 150,
}

#: The presets as ``docs/filter.md`` states them, over :data:`DEFAULTS`: ``"paper"`` is the
#: paper's Algorithm A1 (overlap columns, the skeleton's junctions, no width adaptation).
PRESETS: dict[str, dict[str, int | str]] = {
    "default": {},
    "paper": {
        "min_area": 150,
        "max_hole_area": 0,
        "junction_threshold": 13,
        "overlap_min_runs": 2,
        "overlap_radius": 30,
        "junction_box": 30,
        "min_spur_area": 20,
        "overlap_rule": "columns",
        "junction_source": "skeleton",
        "clearance_width_percent": 0,
        "junction_width_percent": 0,
        "spur_width_percent": 0,
        "junction_merge_percent": 0,
        "clearance_fold_percent": 0,
    },
}


def filter_params(preset: str | None = None, **params: int | str) -> FilterParams:
    """The parameters of ``preset`` from :data:`PRESETS` and :data:`DEFAULTS`, then ``params``.

    ``junction_source="auto"`` is resolved here, and every value is given to
    :class:`~branchfilter.FilterParams` explicitly, which checks them, so none of the core's
    defaults or resolutions is used.
    """
    name = "default" if preset is None else check_choice("preset", preset, tuple(PRESETS))
    values = {**DEFAULTS, **PRESETS[name], **params}
    if values["junction_source"] == "auto":
        columns = values["overlap_rule"] == "columns"
        values["junction_source"] = "skeleton" if columns else "pruned"
    return FilterParams.from_preset(None, **values)


def filter_mask(
    mask: ArrayLike,
    *,
    preset: str | None = None,
    stable_hint: ArrayLike | None = None,
    hint_relief: int = 0,
    layers: Iterable[str] | None = None,
    **params: int | str,
) -> FilterResult:
    """The whole filter, stage by stage; the same signature and result as the fast one, but
    that every image layer is returned whatever ``layers`` says (it only adds
    ``"junction_points"``)."""
    p = filter_params(preset, **params)
    m = (as_mask(mask) != 0).astype(np.uint8)
    hint, relief = check_hint(m.shape, stable_hint, hint_relief)
    laps = _Laps()
    mask_clean = fill_small_holes(
        remove_small_components(open_mask(m), p.min_area), p.max_hole_area
    )
    laps.lap("preprocess")
    skeleton = _skimage_skeletonize(mask_clean.astype(bool)).astype(np.uint8)
    laps.lap("skeletonize")
    junctions = junction_map(skeleton, p.junction_threshold)
    laps.lap("junction")
    runs = column_runs(mask_clean)
    clearance = None
    if p.overlap_rule == "columns":
        b_overlap = overlap_buffer(runs, m.shape, p.overlap_min_runs, p.overlap_radius)
        b_skeleton = b_overlap
    else:
        clearance = medial_clearance(
            mask_clean,
            skeleton,
            junctions,
            junction_threshold=p.junction_threshold,
            clearance=p.clearance,
            spur_length=p.clearance_spur_length,
            clearance_width=p.clearance_width_percent,
            spur_width=p.spur_width_percent,
            fold=p.clearance_fold_percent,
            relieved=hint,
            relief=relief,
        )
        b_overlap, b_skeleton = clearance.disks, clearance.buffer
    laps.lap("overlap")
    # The junctions stage 6 boxes and the skeleton they lie on: J_p on S_p, or J on S.
    boxed_on, boxed = skeleton, junctions
    if clearance and p.junction_source == "pruned":
        boxed_on, boxed = clearance.pruned, clearance.junctions
    if clearance and p.junction_merge_percent:
        boxed = merge_junctions(boxed_on, boxed, clearance.k, p.junction_merge_percent)
    wanted = layers is not None and "junction_points" in layers
    points = junction_points(boxed_on, boxed, mask_clean) if wanted else None
    if clearance and p.junction_width_percent:
        b_junction = width_boxes(boxed, p.junction_box, clearance.k, p.junction_width_percent)
    else:
        b_junction = junction_buffer(boxed, p.junction_box)

    # The paper's columns leave both the skeleton and the mask; medial clearance takes
    # B_clear off the skeleton and its inscribed disks off the mask.
    skeleton_safe = (skeleton.astype(bool) & ~(b_skeleton | b_junction).astype(bool)).astype(
        np.uint8
    )
    skeleton_refined = remove_small_components(skeleton_safe, p.min_spur_area)
    unsafe = (b_overlap | b_junction).astype(bool)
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
        "clearance_conflicts": clearance.conflicts if clearance else 0,
        "pruned_spurs": clearance.spurs if clearance else 0,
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
        junction_points=points,
        stats=stats,
        params=p,
        timings=laps.times,
    )
    laps.lap("output")
    return result


# --------------------------------------------------------------------------------------------
# Junction points (docs/filter.md, "Junction points")


def junction_points(skeleton: Mask, junctions: Mask, mask_clean: Mask) -> NDArray[np.int64]:
    """One ``(row, col)`` per junction, sorted: per 8-connected cluster of ``junctions``, the
    least-squares meeting point of the lines through the cluster's arms on ``skeleton`` (or
    the cluster's centroid, rounded, where the arms do not fix one), then the points of one
    knot joined (:func:`join_knots`).

    The float steps are exactly those ``docs/filter.md`` lists, on exact integer sums, so that
    the Rust core's points are the same.
    """
    count, clusters = cv2.connectedComponents(junctions.astype(np.uint8), connectivity=8)
    rows, cols = skeleton.shape
    arm_pixels = skeleton.astype(bool) & ~junctions.astype(bool)
    at = np.nonzero(junctions)
    k_at = squared_distance_to_background(mask_clean, at)
    k_map: NDArray[np.int64] | None = None
    if k_at is not None:
        k_map = np.zeros(skeleton.shape, np.int64)
        k_map[at] = k_at
    points = []
    for label in range(1, count):
        ys, xs = (a.astype(np.int64) for a in np.nonzero(clusters == label))
        oy, ox = int(ys[0]), int(xs[0])
        n = float(ys.size)
        centroid = (
            oy + math.floor(float(int(ys.sum()) - oy * ys.size) / n + 0.5),
            ox + math.floor(float(int(xs.sum()) - ox * xs.size) / n + 0.5),
        )
        if k_map is None:
            points.append((centroid, 0))
            continue
        r = math.isqrt(int(k_map[ys, xs].max()))
        inner = r + 2
        outer = inner + max(2 * r, 6)

        def nearest(y: NDArray[np.int64], x: NDArray[np.int64]) -> NDArray[np.int64]:
            return ((y[:, None] - ys) ** 2 + (x[:, None] - xs) ** 2).min(axis=1)  # noqa: B023

        y0, y1 = max(int(ys.min()) - outer, 0), min(int(ys.max()) + outer, rows - 1)
        x0, x1 = max(int(xs.min()) - outer, 0), min(int(xs.max()) + outer, cols - 1)
        wy, wx = (a.astype(np.int64) for a in np.nonzero(arm_pixels[y0 : y1 + 1, x0 : x1 + 1]))
        d2 = nearest(wy + y0, wx + x0)
        ring = np.zeros((y1 - y0 + 1, x1 - x0 + 1), np.uint8)
        keep = (inner * inner <= d2) & (d2 <= outer * outer)
        ring[wy[keep], wx[keep]] = 1
        arms, arm_labels = cv2.connectedComponents(ring, connectivity=8)
        first = [np.flatnonzero(arm_labels.ravel() == a)[0] for a in range(1, arms)]
        a11 = a12 = a22 = b1 = b2 = 0.0
        fitted = 0
        for a in np.argsort(first, kind="stable") + 1:
            ay, ax = np.nonzero(arm_labels == a)
            line = arm_line([int(v) + y0 - oy for v in ay], [int(v) + x0 - ox for v in ax])
            if line is None:
                continue
            m11, m12, m22, mx, my = line
            a11 += m11
            a12 += m12
            a22 += m22
            b1 += m11 * mx + m12 * my
            b2 += m12 * mx + m22 * my
            fitted += 1
        det = a11 * a22 - a12 * a12
        trace = a11 + a22
        point = centroid
        if fitted >= 2 and 40.0 * det >= trace * trace:
            qx = (b1 * a22 - a12 * b2) / det
            qy = (a11 * b2 - a12 * b1) / det
            y, x = oy + math.floor(qy + 0.5), ox + math.floor(qx + 0.5)
            inside = 0 <= y < rows and 0 <= x < cols
            if inside and int(nearest(np.array([y]), np.array([x]))[0]) <= outer * outer:
                point = (y, x)
        points.append((point, r))
    return np.array(sorted(join_knots(points)), np.int64).reshape(-1, 2)


def join_knots(located: list[tuple[tuple[int, int], int]]) -> list[tuple[int, int]]:
    """Points ``(row, col)`` with their clusters' radii ``r``: the groups that
    ``4 d^2 <= max(r_a, r_b)^2`` links (single linkage) become their rounded means."""
    parent = list(range(len(located)))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for i, ((yi, xi), ri) in enumerate(located):
        for j, ((yj, xj), rj) in enumerate(located[:i]):
            if 4 * ((yi - yj) ** 2 + (xi - xj) ** 2) <= max(ri, rj) ** 2:
                parent[root(i)] = root(j)
    groups: dict[int, list[tuple[int, int]]] = {}
    for i, (point, _) in enumerate(located):
        groups.setdefault(root(i), []).append(point)

    def mean(values: list[int]) -> int:
        return math.floor(float(sum(values)) / float(len(values)) + 0.5)

    return [(mean([y for y, _ in g]), mean([x for _, x in g])) for g in groups.values()]


def arm_line(y: list[int], x: list[int]) -> tuple[float, float, float, float, float] | None:
    """The principal line of one arm's pixels, as its normal projector ``m11, m12, m22`` and
    its centroid ``mx, my``; None for fewer than 3 pixels or no principal direction."""
    n = len(y)
    if n < 3:
        return None
    sy, sx = sum(y), sum(x)
    syy = sum(v * v for v in y)
    sxy = sum(u * v for u, v in zip(x, y, strict=True))
    sxx = sum(u * u for u in x)
    a, b, c = float(n * sxx - sx * sx), float(n * sxy - sx * sy), float(n * syy - sy * sy)
    d = a - c
    s = math.sqrt(d * d + 4.0 * b * b)
    if s == 0.0:
        return None
    centroid = float(sx) / float(n), float(sy) / float(n)
    return (s - d) / (2.0 * s), -b / s, (s + d) / (2.0 * s), *centroid


# --------------------------------------------------------------------------------------------
# Medial clearance (docs/clearance.md)


def prune_spurs(
    skeleton: Mask,
    junctions: Mask,
    max_length: int,
    width_percent: int = 0,
    k: NDArray[np.int64] | None = None,
) -> tuple[Mask, int]:
    """Step 1: ``S_p`` and the number of spurs pruned.

    A spur is an 8-connected component of ``S and not J`` that holds an end point (``R == 11``:
    exactly one skeleton neighbour), has a pixel 8-adjacent to ``J`` and has at most
    ``max_length + widening(K, width_percent)`` pixels, ``K`` the largest ``k`` of the junction
    pixels adjacent to it. Without spurs ``S_p = S``; otherwise the skeleton without its spurs
    is thinned once more with scikit-image's skeletonize.

    ``k`` is an ``(H, W)`` map of ``k`` that holds it at least at the junction pixels (None:
    ``+inf``); it is read only when ``width_percent > 0``.
    """
    if max_length == 0 and width_percent == 0:
        return skeleton, 0
    pieces = (skeleton & ~junctions).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(pieces, connectivity=8)
    ends = (skeleton == 1) & (junction_response(skeleton) == 11)
    beside_junction = cv2.dilate(junctions, np.ones((3, 3), np.uint8)) == 1
    has_end = np.zeros(count, np.bool_)
    has_end[labels[ends & (pieces == 1)]] = True
    touches = np.zeros(count, np.bool_)
    touches[labels[beside_junction & (pieces == 1)]] = True
    # Exact in float64: every limit is below 2^53 (or +inf).
    limit = np.full(count, float(max_length))
    if width_percent:
        # K per piece: the largest k of the junction pixels 8-adjacent to it (-1: none).
        widest = np.full(count, -1, np.int64)
        padded_j = np.pad(junctions, 1)
        padded_k = np.pad(np.zeros(skeleton.shape, np.int64) if k is None else k, 1)
        ys, xs = np.nonzero(pieces)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                at = padded_j[ys + 1 + dy, xs + 1 + dx] == 1
                np.maximum.at(
                    widest, labels[ys[at], xs[at]], padded_k[ys[at] + 1 + dy, xs[at] + 1 + dx]
                )
        for label in np.flatnonzero(widest >= 0):
            extra = widening(None if k is None else int(widest[label]), width_percent)
            limit[label] = math.inf if extra is None else max_length + extra
    spur = (stats[:, cv2.CC_STAT_AREA] <= limit) & has_end & touches
    spur[0] = False
    if not spur.any():
        return skeleton, 0
    kept = skeleton.astype(bool) & ~spur[labels]
    return _skimage_skeletonize(kept).astype(np.uint8), int(spur.sum())


def merge_junctions(
    skeleton: Mask, junctions: Mask, k: NDArray[np.int64] | None, percent: int
) -> Mask:
    """Junction merging: ``junctions`` with the bridges that join them.

    A bridge is an 8-connected component of ``skeleton and not junctions`` with pixels
    8-adjacent to two or more components of ``junctions`` (clusters) and at most
    ``widening(K, percent)`` pixels, ``K`` the largest ``k`` of the junction pixels adjacent to
    it (no limit for ``K = +inf``). The result joins every cluster to the clusters it is bridged
    to, so two junctions a branch width apart (the two forks a crossing's skeleton has) become
    one. ``percent = 0`` returns ``junctions``.

    ``k`` is an ``(H, W)`` map of ``k`` that holds it at least at the junction pixels (None:
    ``+inf``).
    """
    if percent == 0:
        return junctions
    _, clusters = cv2.connectedComponents(junctions, connectivity=8)
    count, pieces, stats, _ = cv2.connectedComponentsWithStats(
        (skeleton & ~junctions).astype(np.uint8), connectivity=8
    )
    padded_c = np.pad(clusters, 1)
    padded_k = np.pad(np.zeros(skeleton.shape, np.int64) if k is None else k, 1)
    ys, xs = np.nonzero(pieces)
    # (piece, cluster) pairs of the piece pixels 8-adjacent to a junction, and K per piece.
    pairs = []
    widest = np.full(count, -1, np.int64)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            c = padded_c[ys + 1 + dy, xs + 1 + dx]
            at = c > 0
            piece = pieces[ys[at], xs[at]].astype(np.int64)
            pairs.append(np.stack([piece, c[at]], axis=1))
            np.maximum.at(widest, piece, padded_k[ys[at] + 1 + dy, xs[at] + 1 + dx])
    distinct = np.unique(np.concatenate(pairs), axis=0)
    touched = np.bincount(distinct[:, 0], minlength=count)
    bridge = np.zeros(count, np.bool_)
    for label in np.flatnonzero(touched >= 2).tolist():
        limit = widening(None if k is None else int(widest[label]), percent)
        bridge[label] = limit is None or stats[label, cv2.CC_STAT_AREA] <= limit
    bridge[0] = False
    return (junctions | bridge[pieces]).astype(np.uint8)


def widening(k: int | None, percent: int) -> int | None:
    """``percent`` % of the width ``2 sqrt(k)``, rounded down: ``isqrt(percent^2 k // 2500)``.

    None (unbounded) for ``k = +inf`` (None), except that ``percent = 0`` is always 0.
    """
    if percent == 0:
        return 0
    return None if k is None else math.isqrt(percent * percent * k // 2500)


def widened(k: NDArray[np.int64] | None, percent: int) -> NDArray[Any] | None:
    """``K* = (100 + 2 percent)^2 k // 10000``, the squared radius grown by ``percent`` % of the
    width, elementwise (None stays None; Python integers where int64 could overflow)."""
    if k is None or percent == 0:
        return k
    factor = (100 + 2 * percent) ** 2
    big = k.size and int(k.max()) * factor >= 2**62
    return (k.astype(object) if big else k) * factor // 10000


def width_boxes(junctions: Mask, box: int, k: NDArray[np.int64] | None, percent: int) -> Mask:
    """Stage 6, width-adaptive: each junction pixel ``(y, x)`` marks rows
    ``y - (box - 1 - box // 2) - e .. y + box // 2 + e`` and the same columns, clipped, with
    ``e = widening(k(y, x), percent)``; an unbounded ``e`` marks the whole image.

    ``k`` is an ``(H, W)`` map of ``k`` that holds it at least at the junction pixels (None:
    ``+inf``).
    """
    out = np.zeros_like(junctions)
    before, after = box - 1 - box // 2, box // 2
    for y, x in zip(*np.nonzero(junctions), strict=True):
        e = widening(None if k is None else int(k[y, x]), percent)
        if e is None:
            out[:] = 1
            return out
        out[
            max(0, y - before - e) : y + after + e + 1, max(0, x - before - e) : x + after + e + 1
        ] = 1
    return out


def squared_distance_to_background(
    mask: Mask, points: tuple[NDArray[Any], ...] | None = None
) -> NDArray[np.int64] | None:
    """Step 3: ``k``, the exact squared Euclidean distance to the nearest background pixel.

    Pixels outside the image are not background. Computed in integers as the definition
    splits: ``k(y, x) = min over x' of (x - x')^2 + g(y, x')^2``, where ``g`` is the distance
    to the nearest background pixel in the same column; the minimum is taken over every column.

    Parameters
    ----------
    mask : ndarray
        0/1 image; 0 is background.
    points : (ys, xs), optional
        Only these pixels (default: every pixel, as an ``(H, W)`` array).

    Returns
    -------
    ndarray of int64 or None
        ``k`` at the points; None when the image has no background pixel (``k = +inf``).
    """
    background = mask == 0
    if not background.any():
        return None
    rows, cols = mask.shape
    ys = np.arange(rows)[:, None]
    far = 2 * (rows + cols)
    above = np.maximum.accumulate(np.where(background, ys, -far), axis=0)
    below = np.minimum.accumulate(np.where(background, ys, far)[::-1], axis=0)[::-1]
    column = np.minimum(ys - above, below - ys).astype(np.int64)
    # A column without background gets a distance beyond any real one (it never wins).
    g_squared = np.where(column > rows, np.int64(2**62), column * column)
    chosen = np.indices(mask.shape).reshape(2, -1) if points is None else points
    py, px = (np.asarray(a, np.int64).ravel() for a in chosen)
    k = np.empty(py.size, np.int64)
    step = max(1, 2**22 // cols)
    xs = np.arange(cols, dtype=np.int64)
    for lo in range(0, py.size, step):
        y, x = py[lo : lo + step], px[lo : lo + step]
        k[lo : lo + step] = ((x[:, None] - xs) ** 2 + g_squared[y]).min(axis=1)
    return k.reshape(mask.shape) if points is None else k


def clearance_conflicts(
    segments: Mask,
    k: NDArray[np.int64] | None,
    clearance: int,
    relieved: Mask | None = None,
    relief: int = 0,
) -> NDArray[np.bool_]:
    """Step 4: the segment pixels in conflict, ``(H, W)`` bool.

    ``segments`` labels each segment pixel (0: none); ``k`` is an ``(H, W)`` map of ``k`` (or
    of ``K*``, :func:`widened`) that holds it at least at the segment pixels (None: ``+inf``).
    ``p`` conflicts when a pixel ``q``
    of another segment has, with ``m = |p - q|^2 - D^2 - k(q)``, ``m <= 0`` or
    ``m^2 <= 4 D^2 k(q)``. Every pair is tested. At the non-zero pixels ``p`` of ``relieved``
    (the hysteresis hint, ``docs/temporal.md``) ``D`` is ``max(D - relief, 0)``.
    """
    ys, xs = np.nonzero(segments)
    labels = segments[ys, xs]
    relaxed = max(clearance - relief, 0)
    dd_p = np.full(ys.size, clearance * clearance, np.int64)
    if relieved is not None:
        dd_p[relieved[ys, xs] != 0] = relaxed * relaxed
    out = np.zeros(segments.shape, np.bool_)
    if k is None:
        # k = +inf: every pair of pixels of different segments conflicts.
        if np.unique(labels).size > 1:
            out[ys, xs] = True
        return out
    rows, cols = segments.shape
    # |m| is below d2 + D^2 + k and 4 D^2 k below (D^2 + k)^2; with rows^2 + cols^2 + D^2 + k
    # under 2^30, m^2 and 4 D^2 k fit in 64 bits. Beyond that, Python's integers.
    largest = int(k[ys, xs].max()) if ys.size else 0
    small = (rows**2 + cols**2 + clearance**2 + largest) < 2**30
    dtype: Any = np.int64 if small else object
    qy, qx, qk = ys.astype(dtype), xs.astype(dtype), k[ys, xs].astype(dtype)
    step = max(1, 2**22 // max(1, ys.size))
    for lo in range(0, ys.size, step):
        py, px, pl = qy[lo : lo + step, None], qx[lo : lo + step, None], labels[lo : lo + step]
        dd = dd_p[lo : lo + step, None].astype(dtype)
        d2 = (py - qy) ** 2 + (px - qx) ** 2
        m = d2 - dd - qk
        hit = ((m <= 0) | (m * m <= 4 * dd * qk)) & (labels != pl[:, None])
        out[ys[lo : lo + step], xs[lo : lo + step]] = hit.any(axis=1)
    return out


def fold_conflicts(
    segments: Mask,
    widest: NDArray[np.int64] | None,
    k: NDArray[np.int64] | None,
    clearance: int,
    fold: int,
    relieved: Mask | None = None,
    relief: int = 0,
) -> NDArray[np.bool_]:
    """Step 4's folds: the segment pixels in conflict with their own segment, ``(H, W)`` bool.

    ``p`` is folded when a pixel ``q`` of its own segment passes :func:`clearance_conflicts`'s
    pair test with the widened ``widest`` (``D`` there is ``max(D - relief, 0)`` at the pixels
    of ``relieved``) and ``100 h > fold max(c, w)``: ``h`` is the fewest 8-neighbour steps from
    ``p`` to ``q`` through the segment's pixels, ``c`` their Chebyshev distance and ``w = 2
    isqrt(k(p))`` the width at ``p``, unwidened. Without background (``k`` None) nothing folds.
    """
    out = np.zeros(segments.shape, np.bool_)
    if fold == 0 or k is None or widest is None:
        return out
    for label in np.unique(segments[segments > 0]):
        ys, xs = np.nonzero(segments == label)
        index = {(y, x): i for i, (y, x) in enumerate(zip(ys.tolist(), xs.tolist(), strict=True))}
        qk = widest[ys, xs].astype(object)
        for i, (y, x) in enumerate(zip(ys.tolist(), xs.tolist(), strict=True)):
            d, width = clearance, 2 * math.isqrt(int(k[y, x]))
            if relieved is not None and relieved[y, x]:
                d = max(clearance - relief, 0)
            steps = [-1] * ys.size
            steps[i], queue = 0, collections.deque([i])
            while queue:
                j = queue.popleft()
                for dy in (-1, 0, 1):
                    for dx in (-1, 0, 1):
                        n = index.get((int(ys[j]) + dy, int(xs[j]) + dx))
                        if n is not None and steps[n] < 0:
                            steps[n] = steps[j] + 1
                            queue.append(n)
            d2 = (ys.astype(object) - y) ** 2 + (xs.astype(object) - x) ** 2
            m = d2 - d * d - qk
            near = (m <= 0) | (m * m <= 4 * d * d * qk)
            chebyshev = np.maximum(np.abs(ys - y), np.abs(xs - x)).astype(object)
            far = 100 * np.array(steps, dtype=object) > fold * np.maximum(chebyshev, width)
            out[y, x] = bool((near & far).any())
    return out


def inscribed_disks(shape: tuple[int, int], centres: Mask, k: NDArray[np.int64] | None) -> Mask:
    """Step 6: the union of ``{q : |q - p|^2 < k(p)}`` over the pixels ``p`` of ``centres``.

    ``k`` is an ``(H, W)`` map of ``k`` that holds it at least at the centres (None: ``+inf``).
    """
    out = np.zeros(shape, np.uint8)
    ys, xs = np.nonzero(centres)
    if k is None:
        out[:] = int(ys.size > 0)
        return out
    for y, x in zip(ys.tolist(), xs.tolist(), strict=True):
        radius = int(k[y, x])
        reach = math.isqrt(radius - 1)
        y0, x0 = max(0, y - reach), max(0, x - reach)
        dy = np.arange(y0, min(shape[0], y + reach + 1))[:, None] - y
        dx = np.arange(x0, min(shape[1], x + reach + 1))[None, :] - x
        out[y0 : y0 + dy.shape[0], x0 : x0 + dx.shape[1]] |= dy**2 + dx**2 < radius
    return out


@dataclass(frozen=True)
class Clearance:
    """The layers and counts of medial clearance (``docs/clearance.md`` steps 1 to 6)."""

    #: ``S_p``, the spur-pruned skeleton.
    pruned: Mask
    #: ``J_p``, its junctions.
    junctions: Mask
    #: ``B_clear``: pruned pixels, ``J_p`` and the conflicted segment pixels.
    buffer: Mask
    #: The union of the inscribed disks of ``B_clear`` (the ``overlap_buffer`` layer).
    disks: Mask
    #: Pixel count of the conflicted segment pixels.
    conflicts: int
    #: Number of spurs pruned.
    spurs: int
    #: ``k`` at every skeleton pixel (-1 elsewhere); None for ``+inf``.
    k: NDArray[np.int64] | None


def spur_pruning(
    mask_clean: Mask,
    skeleton: Mask,
    junctions: Mask,
    *,
    junction_threshold: int,
    spur_length: int,
    spur_width: int = 0,
) -> tuple[NDArray[np.int64] | None, Mask, Mask, int]:
    """Steps 1 to 3 but the segments: ``k`` at the skeleton pixels (an ``(H, W)`` map, -1
    elsewhere; None for ``+inf``), ``S_p``, ``J_p`` and the number of spurs pruned."""
    # Every pixel that needs k (junctions, segments and B_clear) is a skeleton pixel.
    at = np.nonzero(skeleton)
    k_at = squared_distance_to_background(mask_clean, at)
    k = None
    if k_at is not None:
        k = np.full(mask_clean.shape, -1, np.int64)
        k[at] = k_at
    pruned, spurs = prune_spurs(skeleton, junctions, spur_length, spur_width, k)
    return k, pruned, junction_map(pruned, junction_threshold), spurs


def medial_clearance(
    mask_clean: Mask,
    skeleton: Mask,
    junctions: Mask,
    *,
    junction_threshold: int,
    clearance: int,
    spur_length: int,
    clearance_width: int = 0,
    spur_width: int = 0,
    fold: int = 0,
    relieved: Mask | None = None,
    relief: int = 0,
) -> Clearance:
    """Stage 5 by medial clearance, on ``M_clean``, ``S`` and ``J`` (0/1 ``uint8`` images);
    the conflict test uses ``D - relief`` at the pixels of ``relieved`` (the hysteresis hint)
    and, with ``fold`` > 0, also pairs within one segment (:func:`fold_conflicts`)."""
    k, pruned, pruned_junctions, spurs = spur_pruning(
        mask_clean,
        skeleton,
        junctions,
        junction_threshold=junction_threshold,
        spur_length=spur_length,
        spur_width=spur_width,
    )
    segment_pixels = (pruned & ~pruned_junctions).astype(np.uint8)
    _, segments = cv2.connectedComponents(segment_pixels, connectivity=8)
    widest = widened(k, clearance_width)
    conflicted = clearance_conflicts(segments, widest, clearance, relieved, relief)
    conflicted |= fold_conflicts(segments, widest, k, clearance, fold, relieved, relief)
    buffer = (skeleton & ~pruned) | pruned_junctions | conflicted.astype(np.uint8)
    return Clearance(
        pruned=pruned,
        junctions=pruned_junctions,
        buffer=buffer,
        disks=inscribed_disks(mask_clean.shape, buffer, k),
        conflicts=int(conflicted.sum()),
        spurs=spurs,
        k=k,
    )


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
        raise BranchfilterValueError(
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
        raise BranchfilterValueError(
            f"thin method must be one of ('guo-hall', 'opencv'), got {method!r}"
        )
    limit = check_max_num_iter(max_num_iter)
    mask = as_mask(image, "image") != 0
    if method == "opencv":
        if limit is not None:
            raise BranchfilterValueError(
                "cv2.ximgproc.thinning has no iteration limit: use max_num_iter=None"
            )
        return _opencv_thinning(mask, cv2.ximgproc.THINNING_GUOHALL)
    return np.asarray(_skimage_thin(mask, max_num_iter=limit), dtype=np.bool_)


def _opencv_thinning(mask: NDArray[np.bool_], kind: int) -> NDArray[np.bool_]:
    """OpenCV's thinning fed the mask as 0/255, its output read back as bool."""
    return cv2.ximgproc.thinning(mask.astype(np.uint8) * 255, thinningType=kind) != 0
