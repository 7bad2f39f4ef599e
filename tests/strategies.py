"""Hypothesis strategies for branch-like masks and filter parameters.

Noise alone rarely exercises a skeleton filter: its components are tiny and its skeletons are
all junctions. These strategies draw what segmentation networks produce for trees: thick and
thin polylines that fork, cross and leave the frame, rings (cycles), holes punched into thick
branches, plus some noise; and 1xN, Nx1, empty and full images.
"""

from __future__ import annotations

import cv2
import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

MAX_SIDE = 160


@st.composite
def sides(draw: st.DrawFn, max_side: int = MAX_SIDE) -> tuple[int, int]:
    # Mostly frames of real size; sometimes a 1xN, Nx1 or other sliver.
    if draw(st.integers(0, 9)) == 0:
        sliver, other = draw(st.integers(1, 4)), draw(st.integers(1, max_side))
        return (sliver, other) if draw(st.booleans()) else (other, sliver)
    return draw(st.integers(24, max_side)), draw(st.integers(24, max_side))


@st.composite
def branch_masks(draw: st.DrawFn, max_side: int = MAX_SIDE) -> np.ndarray:
    """A uint8 0/1 mask of tree-like strokes."""
    h, w = draw(sides(max_side))
    kind = draw(st.sampled_from(["branches"] * 16 + ["empty", "full", "noise"]))
    if kind == "empty":
        return np.zeros((h, w), np.uint8)
    if kind == "full":
        return np.ones((h, w), np.uint8)
    if kind == "noise":
        density = draw(st.floats(0.05, 0.95))
        seed = draw(st.integers(0, 2**32 - 1))
        return (np.random.default_rng(seed).random((h, w)) < density).astype(np.uint8)

    canvas = np.zeros((h, w), np.uint8)
    # Points may lie a little outside the frame so that strokes cross its edges.
    px = st.integers(-w // 4 - 2, w + w // 4 + 2)
    py = st.integers(-h // 4 - 2, h + h // 4 + 2)
    tips: list[tuple[int, int]] = []
    for _ in range(draw(st.integers(1, 6))):
        fork = tips and draw(st.booleans())
        start = draw(st.sampled_from(tips)) if fork else (draw(px), draw(py))
        points = [start] + [(draw(px), draw(py)) for _ in range(draw(st.integers(1, 3)))]
        # Strokes under 3 px vanish in the opening: draw them, but mostly thicker ones.
        thickness = draw(st.sampled_from([1, 2, 3, 3, 4, 4, 5, 6, 7, 9, 12]))
        cv2.polylines(canvas, [np.array(points, np.int32)], False, 1, thickness)
        tips.extend(points)
    if draw(st.booleans()):  # a cycle
        centre = (draw(px), draw(py))
        radius = draw(st.integers(3, max(3, max(h, w) // 2)))
        cv2.circle(canvas, centre, radius, 1, draw(st.integers(1, 6)))
    for _ in range(draw(st.integers(0, 2))):  # holes in thick parts
        cv2.circle(canvas, (draw(px), draw(py)), draw(st.integers(1, 4)), 0, -1)
    if draw(st.booleans()):  # segmentation speckle
        seed = draw(st.integers(0, 2**32 - 1))
        speckle = np.random.default_rng(seed).random((h, w)) < draw(st.floats(0.0, 0.02))
        canvas ^= speckle.astype(np.uint8)
    return canvas


def noise_masks(max_side: int = 64) -> st.SearchStrategy[np.ndarray]:
    """Unstructured 0/1 arrays of any small shape."""
    return hnp.arrays(
        np.uint8,
        hnp.array_shapes(min_dims=2, max_dims=2, max_side=max_side),
        elements=st.integers(0, 1),
    )


def masks() -> st.SearchStrategy[np.ndarray]:
    return st.one_of(*[branch_masks()] * 6, noise_masks())


@st.composite
def filter_params(draw: st.DrawFn) -> dict[str, int | str]:
    """The paper's rule with parameters scaled to masks of a few hundred pixels a side, so that
    no stage is trivial."""
    return {
        "overlap_rule": "columns",
        "min_area": draw(st.one_of(st.integers(0, 20), st.integers(0, 20), st.integers(20, 200))),
        "junction_threshold": draw(st.one_of(st.just(13), st.integers(9, 18))),
        "overlap_min_runs": draw(st.one_of(st.integers(2, 4), st.integers(3, 8))),
        "overlap_radius": draw(st.one_of(st.integers(0, 6), st.integers(0, 40))),
        "junction_box": draw(st.one_of(st.integers(1, 12), st.integers(1, 40))),
        "min_spur_area": draw(st.one_of(st.integers(0, 10), st.integers(5, 40))),
    }


@st.composite
def clearance_params(draw: st.DrawFn) -> dict[str, int | str]:
    """:func:`filter_params` with medial clearance: ``D`` from touching to beyond the frame.

    ``clearance = 65535`` (rare) takes the reference's exact Python-integer path.
    """
    params: dict[str, int | str] = dict(draw(filter_params()))
    params["overlap_rule"] = "clearance"
    huge = draw(st.integers(0, 29)) == 0
    params["clearance"] = 65535 if huge else draw(st.one_of(st.integers(0, 6), st.integers(0, 30)))
    params["clearance_spur_length"] = draw(
        st.one_of(st.just(0), st.integers(1, 8), st.integers(5, 40), st.integers(5, 40))
    )
    params["junction_source"] = draw(st.sampled_from(["skeleton", "pruned"]))
    return params


@st.composite
def thick_and_thin_masks(draw: st.DrawFn, max_side: int = MAX_SIDE) -> np.ndarray:
    """A uint8 0/1 mask of thick limbs (12 to 36 px) with thin twigs (3 to 6 px) forking off
    them and small holes in them, the boundary often made ragged the way a network's is:
    smoothed noise added to a blurred copy and thresholded again near the edge, which grows
    spurs on the skeleton."""
    h, w = draw(st.integers(40, max_side)), draw(st.integers(40, max_side))
    canvas = np.zeros((h, w), np.uint8)
    px, py = st.integers(-w // 6, w + w // 6), st.integers(-h // 6, h + h // 6)
    tips: list[tuple[int, int]] = []
    for _ in range(draw(st.integers(1, 3))):
        points = [(draw(px), draw(py)) for _ in range(draw(st.integers(2, 3)))]
        cv2.polylines(canvas, [np.array(points, np.int32)], False, 1, draw(st.integers(12, 36)))
        tips.extend(points)
    for _ in range(draw(st.integers(0, 4))):
        start = draw(st.sampled_from(tips))
        twig = [start, (draw(px), draw(py))]
        cv2.polylines(canvas, [np.array(twig, np.int32)], False, 1, draw(st.integers(3, 6)))
    ys, xs = np.nonzero(canvas)
    for _ in range(draw(st.integers(0, 3)) if ys.size else 0):  # holes, as networks leave
        at = draw(st.integers(0, ys.size - 1))
        cv2.circle(canvas, (int(xs[at]), int(ys[at])), draw(st.integers(1, 4)), 0, -1)
    return roughened(draw, canvas)


def roughened(draw: st.DrawFn, canvas: np.ndarray) -> np.ndarray:
    """``canvas``, three times in four with its boundary made ragged the way a network's is:
    smoothed noise added to a blurred copy and thresholded again near the edge."""
    if draw(st.integers(0, 3)):
        h, w = canvas.shape
        rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
        noise = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 1.5)
        noise /= max(float(noise.std()), 1e-6)
        soft = cv2.GaussianBlur(canvas.astype(np.float32), (0, 0), 1.5)
        amplitude = draw(st.sampled_from([0.1, 0.2, 0.3]))
        rough = (soft + amplitude * noise > 0.5).astype(np.uint8)
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))
        band = cv2.dilate(canvas, disc) & (1 - cv2.erode(canvas, disc))
        canvas = np.where(band > 0, rough, canvas).astype(np.uint8)
    return canvas


@st.composite
def crossing_masks(draw: st.DrawFn, max_side: int = MAX_SIDE) -> np.ndarray:
    """A uint8 0/1 mask of 2 to 4 straight limbs (5 to 30 px) through points near the centre,
    at any angles: crossings, whose skeletons have two forks a short bridge apart, and forks
    where a limb ends on another; often ragged."""
    h, w = draw(st.integers(48, max_side)), draw(st.integers(48, max_side))
    canvas = np.zeros((h, w), np.uint8)
    for _ in range(draw(st.integers(2, 4))):
        cx = w // 2 + draw(st.integers(-w // 8, w // 8))
        cy = h // 2 + draw(st.integers(-h // 8, h // 8))
        angle = draw(st.floats(0, np.pi))
        reach = max(h, w)
        back = reach if draw(st.integers(0, 2)) else 0  # a limb that ends here: a fork
        dx, dy = np.cos(angle), np.sin(angle)
        ends = [
            (round(cx - back * dx), round(cy - back * dy)),
            (round(cx + reach * dx), round(cy + reach * dy)),
        ]
        cv2.line(canvas, ends[0], ends[1], 1, draw(st.integers(5, 30)))
    return roughened(draw, canvas)


def hole_areas() -> st.SearchStrategy[int]:
    """``max_hole_area``: often 0, mostly small, sometimes more than any hole."""
    return st.one_of(st.just(0), st.integers(1, 40), st.integers(0, 400), st.just(10**6))


@st.composite
def width_params(draw: st.DrawFn) -> dict[str, int | str]:
    """:func:`clearance_params` with the width-adaptive percentages and hole filling, each often
    0."""
    params: dict[str, int | str] = dict(draw(clearance_params()))
    params["max_hole_area"] = draw(hole_areas())
    for name in ("clearance_width_percent", "junction_width_percent", "spur_width_percent"):
        params[name] = draw(
            st.one_of(st.just(0), st.integers(1, 60), st.integers(0, 300), st.just(1000))
        )
    return params


def merge_percents() -> st.SearchStrategy[int]:
    """``junction_merge_percent``: often 0, mostly a branch width or so, sometimes unbounded."""
    return st.one_of(st.just(0), st.integers(1, 300), st.integers(50, 200), st.just(1000))


@st.composite
def merge_params(draw: st.DrawFn) -> dict[str, int | str]:
    """:func:`width_params` with ``junction_merge_percent``."""
    params: dict[str, int | str] = dict(draw(width_params()))
    params["junction_merge_percent"] = draw(merge_percents())
    return params


@st.composite
def stable_hints(draw: st.DrawFn, mask: np.ndarray) -> np.ndarray:
    """A hysteresis hint for ``mask`` (``docs/temporal.md``): a bool image of its shape, mostly
    the mask moved by a few px and cut by a half-plane, as a moved stable mask is."""
    h, w = mask.shape
    kind = draw(st.sampled_from(["moved"] * 6 + ["all", "none", "noise"]))
    if kind == "all":
        return np.ones((h, w), bool)
    if kind == "none":
        return np.zeros((h, w), bool)
    if kind == "noise":
        seed = draw(st.integers(0, 2**32 - 1))
        return np.random.default_rng(seed).random((h, w)) < draw(st.floats(0.0, 1.0))
    dy, dx = draw(st.integers(-3, 3)), draw(st.integers(-3, 3))
    moved = np.roll(mask != 0, (dy, dx), axis=(0, 1))
    ys, xs = np.mgrid[0:h, 0:w]
    a, b = draw(st.integers(-3, 3)), draw(st.integers(-3, 3))
    return moved & (a * ys + b * xs >= draw(st.integers(-3 * (h + w), 3 * (h + w))))


@st.composite
def hairpin_masks(draw: st.DrawFn, max_side: int = MAX_SIDE) -> np.ndarray:
    """A uint8 0/1 mask of 1 to 3 hairpins: a limb (3 to 14 px) that goes out and comes back
    beside itself 2 to 30 px apart, as two close branches look once a network joins them at
    one end; sometimes with a twig, often ragged."""
    h, w = draw(st.integers(40, max_side)), draw(st.integers(40, max_side))
    canvas = np.zeros((h, w), np.uint8)
    for _ in range(draw(st.integers(1, 3))):
        x0, y0 = draw(st.integers(0, w - 1)), draw(st.integers(0, h - 1))
        angle = draw(st.floats(0, 2 * np.pi))
        length = draw(st.integers(10, max(h, w)))
        gap, width = draw(st.integers(2, 30)), draw(st.integers(3, 14))
        dx, dy = np.cos(angle), np.sin(angle)
        side = gap + width
        turn = [
            (x0 + length * dx, y0 + length * dy),
            (x0 + length * dx - side * dy, y0 + length * dy + side * dx),
        ]
        back = draw(st.floats(0.3, 1.2)) * length
        end = (turn[1][0] - back * dx, turn[1][1] - back * dy)
        points = np.round([(x0, y0), *turn, end]).astype(np.int32)
        cv2.polylines(canvas, [points], False, 1, width)
        if draw(st.booleans()):
            twig = [points[1], (draw(st.integers(0, w - 1)), draw(st.integers(0, h - 1)))]
            cv2.polylines(canvas, [np.array(twig, np.int32)], False, 1, draw(st.integers(2, 5)))
    return roughened(draw, canvas)


def fold_percents() -> st.SearchStrategy[int]:
    """``clearance_fold_percent``: mostly 100 to 300, sometimes 0 (off), below or far beyond."""
    return st.one_of(
        st.integers(100, 300), st.integers(100, 300), st.integers(0, 1000), st.just(1000)
    )


@st.composite
def fold_params(draw: st.DrawFn) -> dict[str, int | str]:
    """:func:`merge_params` with ``clearance_fold_percent``, ``D`` mostly wide enough for a
    hairpin's arms to be within reach of each other."""
    params: dict[str, int | str] = dict(draw(merge_params()))
    if draw(st.integers(0, 3)):
        params["clearance"] = draw(st.integers(8, 40))
    params["clearance_fold_percent"] = draw(fold_percents())
    return params
