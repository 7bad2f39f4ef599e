"""Filter quality against ground truth: the analogue of the paper's Table 3, on synthetic masks.

The paper's Table 3 scores the filter on ten hand-annotated images. Here every 720x1280 mask is
drawn branch by branch, each branch on its own canvas, so the truth about every skeleton pixel
comes from the geometry, never from a method's output:

* a skeleton pixel is **hazardous** when two branches cover it, when it lies within a 31 px box
  (offsets -15..+15) of a true junction (a fork, or a crossing of two centre lines), or when
  another branch's pixel is within ``D`` of it (Euclidean); **safe** otherwise. Its own branch is
  the one covering it (the nearest one where a ragged boundary leaves it uncovered);
* with ``--granularity tree`` (reported too) whole trees are the instances: a child near its
  own parent is then only a hazard inside the junction box.

Scene types: sparse trees, cluttered trees, crossings, near-parallel pairs 5-40 px apart, wavy
vertical trunks, stacked horizontal boughs, thick close branches; each clean and with a ragged
boundary (thinning a real mask grows spurs). The filter runs on every mask with the paper's rule
(``overlap_rule="columns"``, defaults) and with medial clearance (``D`` = ``--clearance``, with
``junction_source`` "skeleton" and "pruned"). Metrics, per scene type and pooled (pixel counts
summed over the masks):

* hazard recall: hazardous skeleton pixels removed / hazardous skeleton pixels;
* safe retention: safe skeleton pixels kept / safe skeleton pixels;
* kept safe: safe pixels / kept pixels of the refined skeleton;
* safe ratio: the paper's ``refined_length / skeleton_length``, pooled;
* empty: masks whose refined skeleton is empty;
* junctions as Table 3 reports them: GT / Detected / False / Missed, where a detection is a
  point of the filter's ``junction_points`` (one per junction it boxes, ``J`` or ``J_p`` for
  "pruned", where the junction's branches meet) and it matches the nearest
  unmatched true junction within ``--match-radius`` px of it
  (true junctions that close to each other count as one);
* the hazard pixels each rule keeps, by cause (covered by two branches; another branch within
  ``D``; in a junction box only), pooled.

Run ``python benches/quality.py`` (about a minute); it prints the tables, writes
``quality.md`` and ``quality.json`` to ``--out`` (default bench-results) and the four-colour
figures (kept safe / kept hazard / removed hazard / removed safe) to ``--figures`` (default
docs). ``--seeds 6`` is quicker.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

import branchfilter as bf

SHAPE = (720, 1280)
#: Half-side of the true-junction box: offsets -15..+15, a 31 px box.
JUNCTION_HALF_BOX = 15
#: Angle between a child and its parent's direction at the fork, radians (26 to 57 degrees).
FORK_ANGLE = (0.45, 1.0)
#: Default amplitude of the boundary noise of the ragged masks (units of the blurred mask's
#: 0..1; 0.2 moves the boundary by up to about 2 px and grows a spur every few tens of pixels).
RAGGEDNESS = 0.2
#: Filter configurations compared: label -> parameters (``clearance`` filled in from --clearance).
RULES: dict[str, dict[str, Any]] = {
    "columns (paper)": {"preset": "paper"},
    "clearance": {"overlap_rule": "clearance", "junction_source": "skeleton"},
    "clearance, pruned junctions": {"overlap_rule": "clearance", "junction_source": "pruned"},
}
#: The four classes of the figures: (name, BGR colour).
CLASSES = (
    ("kept safe", (60, 200, 60)),
    ("kept hazard", (40, 40, 230)),
    ("removed hazard", (230, 140, 30)),
    ("removed safe", (0, 200, 255)),
)

Image = NDArray[np.uint8]


# --------------------------------------------------------------------------------------------
# Scenes: every branch drawn on its own canvas


@dataclass
class Branch:
    """A centre line (``(n, 2)`` x, y points a few px apart), its widths, its tree."""

    points: NDArray[np.float64]
    widths: NDArray[np.float64]
    tree: int


@dataclass
class Scene:
    """One mask's branches and true junctions (x, y)."""

    kind: str
    seed: int
    branches: list[Branch]
    forks: list[tuple[float, float]] = field(default_factory=list)

    def canvases(self) -> list[Image]:
        """Each branch drawn alone, as a 0/1 image: discs of its width along its centre line."""
        out = []
        for branch in self.branches:
            canvas = np.zeros(SHAPE, np.uint8)
            dense, widths = densify(branch.points, branch.widths)
            for (x, y), w in zip(dense, widths, strict=True):
                centre = (round(x * 16), round(y * 16))
                cv2.circle(canvas, centre, max(16, round(w * 8)), 1, -1, cv2.LINE_8, 4)
            out.append(canvas)
        return out

    def junctions(self) -> NDArray[np.float64]:
        """The forks and every crossing of two centre lines, ``(n, 2)`` x, y."""
        points = list(self.forks)
        for i, a in enumerate(self.branches):
            for b in self.branches[i + 1 :]:
                for point in crossings(a.points, b.points):
                    # A child's start lies on its parent: that fork is already counted.
                    if all(math.dist(point, f) > 4 for f in self.forks):
                        points.append(point)
        return np.array(points, np.float64).reshape(-1, 2)


def densify(
    points: NDArray[np.float64], widths: NDArray[np.float64], step: float = 1.0
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The polyline resampled every ``step`` px, with its widths interpolated."""
    lengths = np.r_[0, np.cumsum(np.hypot(*np.diff(points, axis=0).T))]
    at = np.arange(0, lengths[-1] + step, step)
    xy = np.stack([np.interp(at, lengths, points[:, i]) for i in (0, 1)], axis=1)
    return xy, np.interp(at, lengths, widths)


def crossings(a: NDArray[np.float64], b: NDArray[np.float64]) -> list[tuple[float, float]]:
    """Intersection points of two polylines (segment against segment, vectorized)."""
    p, r = a[:-1, None, :], (a[1:] - a[:-1])[:, None, :]
    q, s = b[None, :-1, :], (b[1:] - b[:-1])[None, :, :]
    cross = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((q - p)[..., 0] * s[..., 1] - (q - p)[..., 1] * s[..., 0]) / cross
        u = ((q - p)[..., 0] * r[..., 1] - (q - p)[..., 1] * r[..., 0]) / cross
    hit = (cross != 0) & (t >= 0) & (t < 1) & (u >= 0) & (u < 1)
    i, j = np.nonzero(hit)
    return [tuple(p[k, 0] + t[k, m] * r[k, 0]) for k, m in zip(i, j, strict=True)]


def walk(
    rng: np.random.Generator,
    start: tuple[float, float],
    heading: float,
    length: float,
    wiggle: float = 0.04,
    step: float = 4.0,
) -> NDArray[np.float64]:
    """A gently curving centre line: heading (radians) drifts by a smoothed random walk."""
    n = max(2, int(length / step))
    turn = np.convolve(rng.normal(0, wiggle, n + 8), np.ones(9) / 9, "valid")[:n]
    angles = heading + np.cumsum(turn)
    steps = np.stack([np.cos(angles), np.sin(angles)], axis=1) * step
    return np.vstack([start, start + np.cumsum(steps, axis=0)])


def taper(n: int, start: float, end: float) -> NDArray[np.float64]:
    """Widths falling linearly from ``start`` to ``end`` over ``n`` points."""
    return np.linspace(start, end, n)


def add_tree(
    scene: Scene,
    rng: np.random.Generator,
    x: float,
    tree: int,
    *,
    height: tuple[float, float],
    width: tuple[float, float],
    children: tuple[int, int],
    spread: float = 0.25,
) -> None:
    """A trunk rising from the bottom edge at ``x`` with forking children."""
    heading = -math.pi / 2 + rng.uniform(-spread, spread)
    trunk = walk(rng, (x, SHAPE[0] + 10), heading, rng.uniform(*height))
    w0 = rng.uniform(*width)
    widths = taper(len(trunk), w0, w0 * 0.55)
    scene.branches.append(Branch(trunk, widths, tree))
    for _ in range(rng.integers(children[0], children[1] + 1)):
        at = int(rng.uniform(0.3, 0.85) * len(trunk))
        side = rng.choice([-1, 1])
        # Relative to the trunk's direction at the fork (it curves on the way up).
        dx, dy = trunk[min(at + 2, len(trunk) - 1)] - trunk[max(at - 2, 0)]
        angle = math.atan2(dy, dx) + side * rng.uniform(FORK_ANGLE[0], FORK_ANGLE[1])
        child = walk(rng, tuple(trunk[at]), angle, rng.uniform(120, 360))
        cw = max(7.0, widths[at] * rng.uniform(0.5, 0.7))
        scene.branches.append(Branch(child, taper(len(child), cw, max(6.0, cw * 0.6)), tree))
        scene.forks.append(tuple(trunk[at]))


def sparse_trees(rng: np.random.Generator, seed: int) -> Scene:
    scene = Scene("sparse trees", seed, [])
    count = int(rng.integers(2, 4))
    for tree, x in enumerate(np.linspace(180, 1100, count) + rng.uniform(-40, 40, count)):
        add_tree(scene, rng, x, tree, height=(380, 620), width=(16, 28), children=(1, 3))
    return scene


def cluttered_trees(rng: np.random.Generator, seed: int) -> Scene:
    scene = Scene("cluttered trees", seed, [])
    for tree in range(int(rng.integers(6, 10))):
        x = rng.uniform(80, 1200)
        add_tree(
            scene, rng, x, tree, height=(300, 650), width=(12, 24), children=(2, 4), spread=0.5
        )
    return scene


def crossing_branches(rng: np.random.Generator, seed: int) -> Scene:
    scene = Scene("crossings", seed, [])
    for tree in range(int(rng.integers(3, 5))):
        start = (rng.uniform(0, 1280), SHAPE[0] + 10)
        heading = -math.pi / 2 + rng.uniform(-0.9, 0.9)
        line = walk(rng, start, heading, 900, wiggle=0.02)
        w = rng.uniform(10, 24)
        scene.branches.append(Branch(line, taper(len(line), w, w * 0.7), tree))
    return scene


def parallel_pairs(rng: np.random.Generator, seed: int) -> Scene:
    scene = Scene("near-parallel pairs", seed, [])
    for pair, cx in enumerate((320.0, 960.0)):
        heading = -math.pi / 2 + rng.uniform(-0.6, 0.6)
        start = (cx - 250 * math.cos(heading), 360 - 250 * math.sin(heading))
        base = walk(rng, start, heading, 560, wiggle=0.01)
        w1, w2 = rng.uniform(10, 22, 2)
        gap = rng.uniform(5, 40)
        normal = np.array([-math.sin(heading), math.cos(heading)])
        other = base + normal * (gap + (w1 + w2) / 2)
        scene.branches.append(Branch(base, np.full(len(base), w1), 2 * pair))
        scene.branches.append(Branch(other, np.full(len(other), w2), 2 * pair + 1))
    return scene


def wavy_trunks(rng: np.random.Generator, seed: int) -> Scene:
    scene = Scene("wavy trunks", seed, [])
    ys = np.arange(-10, SHAPE[0] + 12, 4.0)
    for tree, x0 in enumerate((320.0, 960.0)):
        amplitude, wavelength = rng.uniform(30, 90), rng.uniform(150, 320)
        xs = x0 + amplitude * np.sin(2 * math.pi * ys / wavelength + rng.uniform(0, 6.3))
        w = rng.uniform(16, 32)
        points = np.stack([xs, ys[::-1]], axis=1)
        scene.branches.append(Branch(points, taper(len(points), w, w * 0.7), tree))
    return scene


def stacked_boughs(rng: np.random.Generator, seed: int) -> Scene:
    """Horizontal boughs one above the other, 20 to 130 px apart edge to edge (never crossing:
    crossings are a scene type of their own)."""
    scene = Scene("stacked boughs", seed, [])
    y, previous = rng.uniform(70, 120), 0.0
    tree = 0
    while y < SHAPE[0] - 50:
        left = rng.random() < 0.5
        start = (-10.0, y) if left else (1290.0, y)
        heading = (0.0 if left else math.pi) + rng.uniform(-0.015, 0.015)
        line = walk(rng, start, heading, rng.uniform(600, 1150), wiggle=0.002)
        w = rng.uniform(10, 22)
        scene.branches.append(Branch(line, taper(len(line), w, w * 0.6), tree))
        tree += 1
        previous = w
        y += previous + rng.uniform(20, 130)
    return scene


def thick_close(rng: np.random.Generator, seed: int) -> Scene:
    """Thick near-vertical branches side by side, 3 to 40 px apart edge to edge."""
    scene = Scene("thick close branches", seed, [])
    x, previous = rng.uniform(200, 350), 0.0
    heading = -math.pi / 2 + rng.uniform(-0.1, 0.1)
    for tree in range(int(rng.integers(2, 4))):
        w = rng.uniform(36, 64)
        if tree:
            x += previous / 2 + rng.uniform(3, 40) + w / 2
        line = walk(rng, (x, SHAPE[0] + 10), heading, 760, wiggle=0.002)
        scene.branches.append(Branch(line, np.full(len(line), w), tree))
        previous = w
    return scene


SCENE_TYPES: dict[str, Callable[[np.random.Generator, int], Scene]] = {
    "sparse trees": sparse_trees,
    "cluttered trees": cluttered_trees,
    "crossings": crossing_branches,
    "near-parallel pairs": parallel_pairs,
    "wavy trunks": wavy_trunks,
    "stacked boughs": stacked_boughs,
    "thick close branches": thick_close,
}


def ragged(mask: Image, seed: int, amplitude: float = RAGGEDNESS) -> Image:
    """The mask with a rough boundary: smoothed noise added to a blurred copy and thresholded
    again, only within 4 px of the boundary (a segmentation network's edges, not holes)."""
    rng = np.random.default_rng(10_000 + seed)
    noise = cv2.GaussianBlur(rng.normal(0, 1, SHAPE).astype(np.float32), (0, 0), 2.0)
    noise /= noise.std()
    soft = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), 1.5)
    rough = (soft + amplitude * noise > 0.5).astype(np.uint8)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9))
    band = cv2.dilate(mask, disc) & (1 - cv2.erode(mask, disc))
    return np.where(band > 0, rough, mask).astype(np.uint8)


# --------------------------------------------------------------------------------------------
# Ground truth


@dataclass
class Truth:
    """Hazard per skeleton pixel for one mask and one instance granularity, and why: the
    index into ``CAUSES`` (-1 for a safe pixel), the first of them that holds."""

    ys: NDArray[np.intp]
    xs: NDArray[np.intp]
    hazard: NDArray[np.bool_]
    cause: NDArray[np.int8]


#: Why a skeleton pixel is a hazard, in the order they are checked.
CAUSES = ("covered by two branches", "another branch within D", "in a junction box only")


def instances(scene: Scene, canvases: list[Image], granularity: str) -> list[Image]:
    """The instance images: each branch, or each tree (the union of its branches)."""
    if granularity == "branch":
        return canvases
    trees: dict[int, Image] = {}
    for branch, canvas in zip(scene.branches, canvases, strict=True):
        trees[branch.tree] = trees.get(branch.tree, np.zeros(SHAPE, np.uint8)) | canvas
    return list(trees.values())


def ground_truth(
    skeleton: NDArray[np.bool_], parts: list[Image], junctions: NDArray[np.float64], clearance: int
) -> Truth:
    """Hazard of every skeleton pixel from the instances and the true junctions."""
    ys, xs = np.nonzero(skeleton)
    # Euclidean distance from each skeleton pixel to each instance (0 inside it).
    distance = np.stack(
        [
            cv2.distanceTransform(1 - part, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[ys, xs]
            for part in parts
        ]
    )
    covered = (distance == 0).sum(axis=0)
    own = distance.argmin(axis=0)
    distance[own, np.arange(ys.size)] = np.inf
    near_other = distance.min(axis=0) <= clearance if len(parts) > 1 else np.zeros(ys.size, bool)
    in_box = np.zeros(ys.size, bool)
    for jx, jy in junctions:
        in_box |= (np.abs(xs - jx) <= JUNCTION_HALF_BOX + 0.5) & (
            np.abs(ys - jy) <= JUNCTION_HALF_BOX + 0.5
        )
    twice = covered >= 2
    cause = np.select([twice, near_other, in_box], [0, 1, 2], -1).astype(np.int8)
    return Truth(ys, xs, twice | near_other | in_box, cause)


def distinct_junctions(points: NDArray[np.float64], radius: float) -> NDArray[np.float64]:
    """``points`` (``(n, 2)``) with every group of them linked by steps of at most ``radius``
    px (single linkage) replaced by its mean, in the order of the groups' first points.

    Two true junctions that close together (two children forking from one spot of a trunk,
    a branch crossing another where it forks, two wiggly branches crossing twice) are one
    tangle in the image: a detection within ``radius`` of one is within about ``radius`` of the
    other, and the matching cannot tell which it found.
    """
    parent = list(range(len(points)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(len(points)):
        for j in range(i + 1, len(points)):
            if math.dist(points[i], points[j]) <= radius:
                parent[root(j)] = root(i)
    groups: dict[int, list[int]] = {}
    for i in range(len(points)):
        groups.setdefault(root(i), []).append(i)
    return np.array([points[g].mean(axis=0) for g in groups.values()], np.float64).reshape(-1, 2)


def match_junctions(
    detected: NDArray[np.int64], truth: NDArray[np.float64], radius: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], set[int]]:
    """The filter's ``junction_points`` (``(n, 2)`` row, col) matched greedily to the nearest
    true junction (``(m, 2)`` x, y), nearest pairs first.

    Returns the detected points and the :func:`distinct_junctions` inside the image at
    ``radius``, both as x, y, and the indices of the detected points that found a true one."""
    inside = distinct_junctions(
        truth[
            (truth[:, 0] >= 0)
            & (truth[:, 0] < SHAPE[1])
            & (truth[:, 1] >= 0)
            & (truth[:, 1] < SHAPE[0])
        ],
        radius,
    )
    points = detected[:, ::-1].astype(np.float64)
    pairs = sorted(
        (math.dist(c, t), i, j) for i, c in enumerate(points) for j, t in enumerate(inside)
    )
    used_c, used_t = set(), set()
    for d, i, j in pairs:
        if d <= radius and i not in used_c and j not in used_t:
            used_c.add(i)
            used_t.add(j)
    return points, inside, used_c


def junction_detection(
    detected: NDArray[np.int64], truth: NDArray[np.float64], radius: float
) -> dict[str, int]:
    """GT / Detected / False / Missed of :func:`match_junctions`."""
    return junction_counts(*match_junctions(detected, truth, radius))


def junction_counts(
    points: NDArray[np.float64], inside: NDArray[np.float64], matched: set[int]
) -> dict[str, int]:
    """GT / Detected / False / Missed of a :func:`match_junctions` result."""
    return {
        "gt": len(inside),
        "detected": len(points),
        "false": len(points) - len(matched),
        "missed": len(inside) - len(matched),
    }


# --------------------------------------------------------------------------------------------
# Running and scoring


@dataclass
class Tally:
    """Pixel counts and mask counts summed over masks."""

    hazard: int = 0
    hazard_removed: int = 0
    safe: int = 0
    safe_kept: int = 0
    skeleton: int = 0
    refined: int = 0
    masks: int = 0
    empty: int = 0
    junctions: dict[str, int] = field(
        default_factory=lambda: {"gt": 0, "detected": 0, "false": 0, "missed": 0}
    )
    #: Hazard pixels kept, by cause (``CAUSES``).
    missed: dict[str, int] = field(default_factory=lambda: dict.fromkeys(CAUSES, 0))

    def add(self, other: Tally) -> None:
        for name in ("hazard", "hazard_removed", "safe", "safe_kept", "skeleton", "refined"):
            setattr(self, name, getattr(self, name) + getattr(other, name))
        self.masks += other.masks
        self.empty += other.empty
        for key in self.junctions:
            self.junctions[key] += other.junctions[key]
        for key in self.missed:
            self.missed[key] += other.missed[key]

    def metrics(self) -> dict[str, float]:
        kept = self.safe_kept + (self.hazard - self.hazard_removed)
        return {
            "hazard_recall": self.hazard_removed / self.hazard if self.hazard else math.nan,
            "safe_retention": self.safe_kept / self.safe if self.safe else math.nan,
            "kept_safe": self.safe_kept / kept if kept else math.nan,
            "safe_ratio": self.refined / self.skeleton if self.skeleton else 0.0,
        }

    def as_json(self) -> dict[str, Any]:
        return {**self.__dict__, **self.metrics()}


def score(result: bf.FilterResult, truth: Truth) -> tuple[Tally, NDArray[np.uint8]]:
    """The tally of one mask and the class (index into CLASSES) of each skeleton pixel."""
    kept = result.skeleton_refined[truth.ys, truth.xs]
    hazard = truth.hazard
    tally = Tally(
        hazard=int(hazard.sum()),
        hazard_removed=int((hazard & ~kept).sum()),
        safe=int((~hazard).sum()),
        safe_kept=int((~hazard & kept).sum()),
        skeleton=int(result.stats["skeleton_length"]),
        refined=int(result.stats["refined_length"]),
        masks=1,
        empty=int(result.stats["refined_length"] == 0),
        missed={c: int((hazard & kept & (truth.cause == i)).sum()) for i, c in enumerate(CAUSES)},
    )
    classes = np.where(kept, np.where(hazard, 1, 0), np.where(hazard, 2, 3)).astype(np.uint8)
    return tally, classes


@dataclass
class Case:
    """One scene in one version (clean or ragged), filtered by every rule."""

    scene: Scene
    version: str
    mask: Image
    results: dict[str, bf.FilterResult]
    classes: dict[tuple[str, str], NDArray[np.uint8]]
    truth: dict[str, Truth]


def run(options: argparse.Namespace) -> tuple[dict[tuple[str, str, str, str], Tally], list[Case]]:
    """Every scene, version and rule: tallies by (granularity, version, rule, scene type)."""
    tallies: dict[tuple[str, str, str, str], Tally] = {}
    cases = []
    rules = {
        name: {
            **params,
            "clearance": options.filter_clearance,
            "clearance_spur_length": options.spur_length,
        }
        if params
        else {}
        for name, params in RULES.items()
    }
    for kind, make in SCENE_TYPES.items():
        for seed in range(options.seeds):
            scene = make(np.random.default_rng(hash_seed(kind, seed)), seed)
            canvases = scene.canvases()
            clean = np.zeros(SHAPE, np.uint8)
            for canvas in canvases:
                clean |= canvas
            junctions = scene.junctions()
            rough = ragged(clean, seed, options.raggedness)
            for version, mask in (("clean", clean), ("ragged", rough)):
                results = {
                    name: bf.filter_mask(
                        mask,
                        layers=[*bf.LAYER_NAMES, "junction_points"],
                        threads=options.threads,
                        **params,
                    )
                    for name, params in rules.items()
                }
                skeleton = next(iter(results.values())).skeleton
                truth = {
                    g: ground_truth(
                        skeleton, instances(scene, canvases, g), junctions, options.clearance
                    )
                    for g in ("branch", "tree")
                }
                classes = {}
                for name, result in results.items():
                    detection = junction_detection(
                        result.junction_points, junctions, options.match_radius
                    )
                    for g, t in truth.items():
                        tally, classes[(g, name)] = score(result, t)
                        tally.junctions = dict(detection)
                        for key in ((g, version, name, kind), (g, version, name, "pooled")):
                            tallies.setdefault(key, Tally()).add(tally)
                cases.append(Case(scene, version, mask, results, classes, truth))
        log(f"  {kind}: {options.seeds} scenes")
    return tallies, cases


def hash_seed(kind: str, seed: int) -> int:
    """A seed per scene type and index that does not depend on Python's hash randomization."""
    return sum(ord(c) * 31**i for i, c in enumerate(kind)) % 2**31 * 1000 + seed


# --------------------------------------------------------------------------------------------
# Reports


def fmt(value: float) -> str:
    return "–" if math.isnan(value) else f"{value:.3f}"


def table(tallies: dict[tuple[str, str, str, str], Tally], granularity: str, version: str) -> str:
    """One markdown table: a row per scene type (and pooled) and rule."""
    headers = [
        "scene type",
        "rule",
        "hazard recall",
        "safe retention",
        "kept safe",
        "safe ratio",
        "empty",
        "junctions GT/Det/False/Missed",
    ]
    rows = []
    for kind in [*SCENE_TYPES, "pooled"]:
        for rule in RULES:
            tally = tallies[(granularity, version, rule, kind)]
            m = tally.metrics()
            j = tally.junctions
            rows.append(
                [
                    f"**{kind}**" if kind == "pooled" else kind,
                    rule,
                    fmt(m["hazard_recall"]),
                    fmt(m["safe_retention"]),
                    fmt(m["kept_safe"]),
                    fmt(m["safe_ratio"]),
                    f"{tally.empty}/{tally.masks}",
                    f"{j['gt']}/{j['detected']}/{j['false']}/{j['missed']}",
                ]
            )
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def missed_table(tallies: dict[tuple[str, str, str, str], Tally]) -> str:
    """The hazard pixels each rule keeps (misses), pooled, by cause, for branch instances."""
    headers = ["masks", "rule", "hazards missed", *CAUSES]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for version in ("clean", "ragged"):
        for rule in RULES:
            tally = tallies[("branch", version, rule, "pooled")]
            total = tally.hazard - tally.hazard_removed
            shares = [f"{n} ({n / total:.0%})" if total else "0" for n in tally.missed.values()]
            lines.append("| " + " | ".join([version, rule, str(total), *shares]) + " |")
    return "\n".join(lines)


def goals(tallies: dict[tuple[str, str, str, str], Tally]) -> list[str]:
    """Issue 7's goals (D = 30, branch instances), each with its measured value."""
    clean = "clearance, pruned junctions"
    out = []

    def check(label: str, value: float, target: float) -> None:
        out.append(
            f"- {label}: {fmt(value)} (goal >= {target}) {'met' if value >= target else 'MISSED'}"
        )

    def m(version: str, kind: str, rule: str = clean) -> dict[str, float]:
        return tallies[("branch", version, rule, kind)].metrics()

    for rule in ("clearance", clean):
        out.append(f"\n`{rule}`, clean masks:")
        check("hazard recall, pooled", m("clean", "pooled", rule)["hazard_recall"], 0.98)
        check("safe retention, pooled", m("clean", "pooled", rule)["safe_retention"], 0.95)
        worst = min(SCENE_TYPES, key=lambda k: m("clean", k, rule)["safe_retention"])
        check(
            f"safe retention, worst scene type ({worst})",
            m("clean", worst, rule)["safe_retention"],
            0.90,
        )
        check(
            "safe retention, wavy trunks", m("clean", "wavy trunks", rule)["safe_retention"], 0.99
        )
        check("kept skeleton safe, pooled", m("clean", "pooled", rule)["kept_safe"], 0.98)
    out.append(f"\n`{clean}`, ragged masks:")
    check("hazard recall, pooled", m("ragged", "pooled")["hazard_recall"], 0.97)
    check("safe retention, pooled", m("ragged", "pooled")["safe_retention"], 0.75)
    return out


def write_report(
    tallies: dict[tuple[str, str, str, str], Tally], options: argparse.Namespace, seconds: float
) -> str:
    sections = [
        "# Filter quality against ground truth (Table 3 analogue)",
        f"{options.seeds} masks per scene type, 7 scene types, 720x1280, clean and ragged;"
        f" D = {options.clearance} px for the ground truth, {options.filter_clearance} px for"
        f" medial clearance (spur length {options.spur_length}); junctions matched within"
        f" {options.match_radius} px; ragged boundary noise {options.raggedness}. Command:"
        f" `python benches/quality.py --seeds {options.seeds} --clearance {options.clearance}"
        f" --filter-clearance {options.filter_clearance} --spur-length {options.spur_length}"
        f" --raggedness {options.raggedness}`"
        f" ({seconds:.0f} s).",
        "## Goals of issue 7\n" + "\n".join(goals(tallies)),
        "## Missed hazards by cause (branch instances, pooled)\n\nA hazard pixel counts under"
        " the first cause that holds, in the order of the columns.\n\n" + missed_table(tallies),
    ]
    for granularity, note in (
        ("branch", "every branch is an instance"),
        ("tree", "whole trees are the instances: a child near its parent is safe outside the box"),
    ):
        for version in ("clean", "ragged"):
            sections.append(
                f"## {version.capitalize()} masks, {granularity} instances ({note})\n\n"
                + table(tallies, granularity, version)
            )
    markdown = "\n\n".join(sections) + "\n"
    options.out.mkdir(parents=True, exist_ok=True)
    (options.out / "quality.md").write_text(markdown)
    payload = {
        "options": {k: str(v) if isinstance(v, Path) else v for k, v in vars(options).items()},
        "tallies": [
            {"granularity": g, "version": v, "rule": r, "scene_type": k, **t.as_json()}
            for (g, v, r, k), t in tallies.items()
        ],
    }
    (options.out / "quality.json").write_text(json.dumps(payload, indent=2) + "\n")
    return markdown


def paint(case: Case, rule: str, granularity: str = "branch") -> Image:
    """The mask in grey, the removed mask area darker, skeleton pixels in the four colours."""
    result = case.results[rule]
    image = np.full((*SHAPE, 3), 255, np.uint8)
    image[case.mask > 0] = (205, 205, 205)
    image[(case.mask > 0) & ~result.mask_filtered] = (150, 150, 150)
    truth, classes = case.truth[granularity], case.classes[(granularity, rule)]
    layer = np.zeros((*SHAPE, 3), np.uint8)
    drawn = np.zeros(SHAPE, np.uint8)
    for index, (_, colour) in enumerate(CLASSES):
        pick = classes == index
        spot = np.zeros(SHAPE, np.uint8)
        spot[truth.ys[pick], truth.xs[pick]] = 1
        spot = cv2.dilate(spot, np.ones((3, 3), np.uint8))
        layer[spot > 0] = colour
        drawn |= spot
    image[drawn > 0] = layer[drawn > 0]
    return image


def figure(cases: Sequence[Case], rule: str, path: Path, version: str = "clean") -> None:
    """One picture per rule: the first mask of every scene type, 4 x 2 tiles with a legend."""
    tiles = []
    for kind in SCENE_TYPES:
        case = next(c for c in cases if c.scene.kind == kind and c.version == version)
        tile = cv2.resize(paint(case, rule), (640, 360), interpolation=cv2.INTER_AREA)
        cv2.putText(tile, kind, (10, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 2)
        tiles.append(tile)
    legend = np.full((360, 640, 3), 255, np.uint8)
    cv2.putText(legend, rule, (20, 50), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (0, 0, 0), 2)
    for i, (name, colour) in enumerate(CLASSES):
        y = 100 + 55 * i
        cv2.rectangle(legend, (20, y - 25), (60, y + 5), colour, -1)
        cv2.putText(legend, name, (75, y), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (0, 0, 0), 2)
    cv2.putText(
        legend,
        "grey: mask; dark grey: removed",
        (20, 330),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.7,
        (80, 80, 80),
        2,
    )
    tiles.append(legend)
    rows = [np.hstack(tiles[i : i + 2]) for i in range(0, len(tiles), 2)]
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.vstack(rows))


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seeds",
        type=int,
        default=20,
        help="masks per scene type (default 20: with 6, one pair of near-parallel branches "
        "drawn about D apart swings that scene type's retention by 0.1)",
    )
    parser.add_argument("--clearance", type=int, default=30, help="D in px (default 30)")
    parser.add_argument(
        "--filter-clearance",
        type=int,
        default=None,
        help="medial clearance's `clearance` parameter, to trade recall for retention against "
        "the same ground truth (default: --clearance)",
    )
    parser.add_argument(
        "--spur-length",
        type=int,
        default=bf.FilterParams().clearance_spur_length,
        help="medial clearance's `clearance_spur_length` (default: the filter's, %(default)s)",
    )
    parser.add_argument("--match-radius", type=float, default=20.0, help="junction match radius")
    parser.add_argument(
        "--raggedness",
        type=float,
        default=RAGGEDNESS,
        help=f"boundary noise (default {RAGGEDNESS})",
    )
    parser.add_argument("--threads", type=int, default=None, help="filter threads")
    parser.add_argument("--out", type=Path, default=Path("bench-results"))
    parser.add_argument("--figures", type=Path, default=Path("docs"))
    parser.add_argument("--no-figures", action="store_true")
    options = parser.parse_args(argv)
    if options.filter_clearance is None:
        options.filter_clearance = options.clearance
    if options.seeds < 1:
        parser.error("--seeds must be at least 1")
    if options.spur_length < 0:
        parser.error("--spur-length must be at least 0")
    started = time.perf_counter()
    tallies, cases = run(options)
    print(write_report(tallies, options, time.perf_counter() - started))
    if not options.no_figures:
        for rule, name in (
            ("columns (paper)", "columns"),
            ("clearance, pruned junctions", "clearance"),
        ):
            for version in ("clean", "ragged"):
                figure(cases, rule, options.figures / f"quality_{name}_{version}.png", version)
    return 0


if __name__ == "__main__":
    sys.exit(main())
