"""End-to-end quality: rendered RGB scenes, the shipped network, the filter, against the truth.

``benches/quality.py`` scores the filter on drawn masks; this benchmark scores the whole
perception pipeline on RGB frames. Every frame is rendered from one of quality.py's scenes (its
seven scene types, 720x1280, each branch on its own canvas) in a style of its own, unlike the
training generators': bark shaded from the mask's distance field with a specular highlight and
streaked, lichen-spotted texture; backgrounds from scikit-image's bundled photographs of grass,
gravel and brick, or smooth gradients, or a gradient above one of them; lobed, heart-shaped and
serrated leaves that cast soft shadows; a camera with white balance, a tone curve, lens blur,
chromatic aberration and signal-dependent noise. Each scene is rendered clean and with
occluding leaves (the same frame but for the leaves).

The network runs once per frame (``Pipeline.segment``, at ``--input-scale``, default the
pipeline's); the filter then runs on its mask once per setting (``branchfilter.filter_mask``
with every parameter passed explicitly, see ``SETTINGS``). The network also runs at each of
``--input-scales`` (1, 1.25, 1.5, 2, and 1.25 and 2 averaged) and, with the logits of the
frame's mirror image averaged in (``Pipeline(mirror=True)``), at each of ``--mirrored`` (1.5,
and 1.25 and 2), each mask refined by the product's default filter, which compares the
networks. The truth comes from the geometry:

* the centre line is the skeleton of the true mask (all branches, leaves ignored); a centre-line
  pixel is **hazard** or **safe** as quality.py's ``ground_truth`` says (covered by two branches,
  another branch within ``--clearance`` px, or in the 31 px box of a true junction: a fork or a
  crossing). Centre line hidden by a leaf is no branch: it counts neither as safe nor as hazard,
  and a true junction under a leaf is left out;
* a safe pixel is **kept** when the refined mask (``mask_filtered``) covers a pixel within 2 px
  of it; a hazard pixel **leaks** when the refined mask covers that very pixel;
* a detected junction (a point of the filter's ``junction_points``: one per junction it
  boxes, where the junction's branches meet) matches the nearest unmatched true
  junction within 15 px (quality.py's
  ``junction_detection``); true junctions within 15 px of each other are one (two children
  forking from one spot, a branch crossing another where it forks: one tangle in the image).

Measures, per scene type, per version (clean, leaves) and pooled (pixel and junction counts
summed over frames): safe retention (safe kept / safe), hazard leakage (hazard leaked /
hazard), junction precision and recall (Table 3's GT / Detected / False / Missed, and where
each false point lies: a second point at a true junction, at a contact of two branches'
silhouettes that is no fork or crossing, or elsewhere), and, for the network alone,
segmentation IoU against the visible true mask and its recall of the safe centre line (a
network pixel within 2 px), which caps safe retention.

The best setting (and input scale) is chosen on the tune seeds (``--tune-seeds``, scene seeds
from 1000 on): the highest pooled safe retention less ``--leakage-weight`` (1) times pooled
hazard leakage. The report's tables are on the report seeds (``--seeds``, from 0), but for
the tables of the tune seeds that show the choice.

How sure the report's scores are: every setting's pooled score on the report seeds, and its
difference from the default filter's, get a 95 % bootstrap interval (scenes resampled within
each scene type, the same draws for every setting, so the differences are paired); so do the
input scales against the pipeline's. ``--against JSON`` compares the run with an earlier one
over the same scenes (another model, say): every setting's difference on both seed sets, paired
the same way.

The visible true mask also goes through the paper's filter, the product's default, medial
clearance without folds and some of the options (``CAPPED``): its junction precision and
recall are the cap the matching sets.

Run ``python benches/e2e_quality.py`` (126 frames through seven networks, about half an
hour on two cores, most of it the network's; its masks are kept in ``--cache``, default
bench-results/e2e-masks, so a rerun that changes only the filter takes a few minutes,
``--no-cache`` turns that off); it prints progress to stderr, writes ``e2e-quality.md`` and
its two figures to ``--figures`` (default docs) and ``e2e_quality.json`` to ``--out``
(default bench-results). ``--seeds 1 --tune-seeds 1 --kinds crossings --input-scales 1
--mirrored`` is a quick check.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import hashlib
import json
import math
import shlex
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from skimage import data as skdata

import branchfilter as bf
import quality
from branchfilter import Pipeline
from branchfilter.cli import input_scale_arg
from branchfilter.pipeline import (
    AVERAGED_INPUT_SCALE,
    DEFAULT_INPUT_SCALE,
    InputScale,
    ModelInfo,
    default_model_path,
    library_versions,
    read_model_info,
    scale_factors,
    scale_text,
)

SHAPE = quality.SHAPE
KINDS = tuple(quality.SCENE_TYPES)
VERSIONS = ("clean", "leaves")
#: A safe centre-line pixel is kept (found, for the network) with a mask pixel this close, px.
KEEP_RADIUS = 2
#: A detected junction point matches a true junction within this distance, px.
JUNCTION_RADIUS = 15.0
#: Tune seeds start here, so that they never meet the report seeds (0, 1, ...).
TUNE_OFFSET = 1000
#: Bootstrap resamples of the scenes behind every 95 % interval.
DRAWS = 2000
#: The network's input scales compared under the default filter (``--input-scales``).
INPUT_SCALES: tuple[InputScale, ...] = (1.0, 1.25, 1.5, 2.0, AVERAGED_INPUT_SCALE)
#: The input scales also compared with the mirror image's logits averaged in (``--mirrored``).
MIRRORED: tuple[InputScale, ...] = (DEFAULT_INPUT_SCALE, AVERAGED_INPUT_SCALE)
#: The paper's values of the parameters every setting shares, passed explicitly.
PAPER_PARAMS: dict[str, int] = {
    "min_area": 150,
    "junction_threshold": 13,
    "overlap_min_runs": 2,
    "overlap_radius": 30,
    "junction_box": 30,
    "min_spur_area": 20,
}


def setting(
    rule: str, junctions: str, clearance: int, spur_length: int, **extra: int
) -> dict[str, Any]:
    """Every filter parameter of one setting (``clearance``, ``spur_length`` and the ``extra``
    width-adaptive percentages do nothing for the paper's columns, but are passed all the
    same); ``extra`` also sets ``max_hole_area``, and what it leaves out is 0."""
    widths = dict.fromkeys(
        (
            "max_hole_area",
            "clearance_width_percent",
            "junction_width_percent",
            "spur_width_percent",
            "junction_merge_percent",
            "clearance_fold_percent",
        ),
        0,
    )
    return {
        **PAPER_PARAMS,
        "overlap_rule": rule,
        "junction_source": junctions,
        "clearance": clearance,
        "clearance_spur_length": spur_length,
        **widths,
        **extra,
    }


#: Medial clearance at fixed sizes, without the options: the base the options are added to.
BASE = "clearance 30, pruned J, spur 20"
#: Hole filling with the width-relative spur limit, the pair the other options are tried with.
_SPUR_HOLES = {"spur_width_percent": 50, "max_hole_area": 200}
#: The options added to it, one at a time or together: label -> their values.
OPTIONS: dict[str, dict[str, int]] = {
    "holes 50": {"max_hole_area": 50},
    "holes 200": {"max_hole_area": 200},
    "spur +50 % w": {"spur_width_percent": 50},
    "spur +50 % w, holes 200": _SPUR_HOLES,
    "D +25 % w": {"clearance_width_percent": 25},
    "boxes +50 % w": {"junction_width_percent": 50},
    "merge 50 % w": {"junction_merge_percent": 50},
    "merge 100 % w": {"junction_merge_percent": 100},
    "merge 50 % w, spur +50 % w, holes 200": {"junction_merge_percent": 50, **_SPUR_HOLES},
    "fold 150 %": {"clearance_fold_percent": 150},
    "fold 200 %": {"clearance_fold_percent": 200},
    "fold 300 %": {"clearance_fold_percent": 300},
    "fold 200 %, spur +50 % w, holes 200": {"clearance_fold_percent": 200, **_SPUR_HOLES},
}
#: The filter settings compared: label -> every parameter of ``branchfilter.filter_mask``.
SETTINGS: dict[str, dict[str, Any]] = {
    "columns, skeleton J (paper)": setting("columns", "skeleton", 30, 20),
    "clearance 30, skeleton J": setting("clearance", "skeleton", 30, 20),
    "clearance 20, pruned J, spur 20": setting("clearance", "pruned", 20, 20),
    BASE: setting("clearance", "pruned", 30, 20),
    "clearance 40, pruned J, spur 20": setting("clearance", "pruned", 40, 20),
    "clearance 30, pruned J, spur 10": setting("clearance", "pruned", 30, 10),
    "clearance 30, pruned J, spur 40": setting("clearance", "pruned", 30, 40),
    **{
        f"{BASE}, {label}": setting("clearance", "pruned", 30, 20, **extra)
        for label, extra in OPTIONS.items()
    },
}
PAPER = "columns, skeleton J (paper)"
#: The product's default filter (its folds), also run on the true masks.
DEFAULT = f"{BASE}, fold 150 %"
#: Settings also run on the true masks.
CAPPED = (
    PAPER,
    BASE,
    DEFAULT,
    f"{BASE}, holes 50",
    f"{BASE}, spur +50 % w, holes 200",
    f"{BASE}, merge 50 % w",
    f"{BASE}, merge 100 % w",
    f"{BASE}, merge 50 % w, spur +50 % w, holes 200",
)
#: The junction-merging settings the report's junction section sets beside the default.
MERGED = (f"{BASE}, merge 50 % w", f"{BASE}, merge 100 % w")
#: Disc of radius ``KEEP_RADIUS`` (Euclidean), for "a mask pixel within 2 px".
DISC = (
    np.hypot(*np.mgrid[-KEEP_RADIUS : KEEP_RADIUS + 1, -KEEP_RADIUS : KEEP_RADIUS + 1])
    <= KEEP_RADIUS
).astype(np.uint8)

#: Why a safe centre-line pixel is lost, in the order they are checked: no network pixel
#: within 2 px; none of ``mask_clean`` (the opening or the small-component stage removed it);
#: in a junction box (``junction_buffer``); in a clearance disk (``overlap_buffer``); else its
#: piece of mask holds no refined skeleton (stage 9).
LOSSES = {
    "network": "the network missed it",
    "cleaned": "cleaned away (opening, small pieces)",
    "junction box": "in a junction box",
    "clearance": "in a clearance disk",
    "unrefined": "no refined skeleton",
}
#: The filter's layers the counts read.
COUNTED_LAYERS = [
    "mask_filtered",
    "junction_points",
    "mask_clean",
    "junction_buffer",
    "overlap_buffer",
]

#: Where a false junction point lies, in the order checked: within ``JUNCTION_RADIUS`` of a
#: true junction that another point matched; of a contact of two silhouettes that is no fork or
#: crossing (branches that touch); neither.
FALSE_JUNCTIONS = (
    "a second point at a true junction",
    "at a contact of two silhouettes",
    "elsewhere",
)
_REACH = int(JUNCTION_RADIUS)
#: Offsets within ``JUNCTION_RADIUS`` of a junction point (a disc, centre at the middle).
JUNCTION_DISC = np.hypot(*np.mgrid[-_REACH : _REACH + 1, -_REACH : _REACH + 1]) <= JUNCTION_RADIUS
#: What becomes of a true centre-line pixel: (name, RGB of the figures).
OUTCOMES = (
    ("safe, kept", (60, 200, 60)),
    ("safe, lost", (255, 170, 0)),
    ("hazard, leaked", (235, 30, 30)),
    ("hazard, removed", (50, 90, 255)),
)
#: The network's mask against the truth in the figures: (name, RGB).
AGREEMENT = (
    ("network and truth", (215, 215, 215)),
    ("network only", (225, 60, 200)),
    ("truth only", (0, 200, 235)),
    ("under a leaf", (40, 95, 40)),
)
#: The figures, by version, and the size of their tiles (width, height).
FIGURES = {"leaves": "e2e_quality_leaves.jpg", "clean": "e2e_quality_clean.jpg"}
TILE = (384, 216)

Image = NDArray[np.uint8]
Mask = NDArray[np.bool_]
Float = NDArray[np.float32]
Colour = tuple[float, float, float]

# --------------------------------------------------------------------------------------------
# Rendering (RGB in 0..1, float32)

#: Bark (dark, light) and the colour of its lichen.
BARK: tuple[tuple[Colour, Colour, Colour], ...] = (
    ((0.33, 0.32, 0.31), (0.64, 0.62, 0.58), (0.62, 0.68, 0.45)),  # ash grey, green lichen
    ((0.20, 0.11, 0.07), (0.50, 0.31, 0.20), (0.78, 0.58, 0.25)),  # chestnut, orange lichen
    ((0.07, 0.07, 0.08), (0.27, 0.26, 0.25), (0.55, 0.60, 0.50)),  # charcoal
    ((0.52, 0.53, 0.55), (0.86, 0.86, 0.86), (0.70, 0.72, 0.55)),  # silver
    ((0.28, 0.24, 0.11), (0.58, 0.52, 0.30), (0.75, 0.75, 0.60)),  # olive ochre
    ((0.19, 0.10, 0.13), (0.46, 0.30, 0.34), (0.60, 0.65, 0.55)),  # plum
)
#: Gradient backgrounds: (top colour, bottom colour).
GRADIENTS: tuple[tuple[Colour, Colour], ...] = (
    ((0.30, 0.48, 0.78), (0.66, 0.76, 0.90)),  # clear sky
    ((0.64, 0.66, 0.69), (0.87, 0.87, 0.85)),  # overcast
    ((0.52, 0.50, 0.70), (0.98, 0.79, 0.60)),  # dawn
    ((0.40, 0.56, 0.44), (0.78, 0.86, 0.74)),  # green haze of far foliage
    ((0.10, 0.11, 0.14), (0.32, 0.33, 0.37)),  # dusk
    ((0.78, 0.74, 0.66), (0.45, 0.40, 0.33)),  # studio backdrop
)
#: scikit-image's bundled texture photographs and their (dark, light) tints.
TEXTURES: dict[str, tuple[tuple[Colour, Colour], ...]] = {
    "grass": (((0.08, 0.18, 0.04), (0.52, 0.66, 0.26)), ((0.20, 0.21, 0.07), (0.72, 0.68, 0.36))),
    "gravel": (((0.24, 0.23, 0.21), (0.76, 0.73, 0.69)), ((0.29, 0.21, 0.14), (0.72, 0.59, 0.45))),
    "brick": (((0.30, 0.11, 0.08), (0.76, 0.46, 0.35)), ((0.34, 0.33, 0.30), (0.82, 0.79, 0.72))),
}
#: Leaf colours.
LEAVES: tuple[Colour, ...] = (
    (0.20, 0.45, 0.12),
    (0.35, 0.55, 0.15),
    (0.12, 0.32, 0.10),
    (0.75, 0.62, 0.12),
    (0.70, 0.28, 0.08),
    (0.45, 0.30, 0.14),
)


def jitter(rng: np.random.Generator, colour: Colour, amount: float = 0.08) -> Float:
    """``colour`` with its brightness and each channel moved a little."""
    c = np.asarray(colour, np.float32) * rng.uniform(1 - amount, 1 + amount)
    return np.clip(c + rng.uniform(-amount / 2, amount / 2, 3), 0, 1).astype(np.float32)


def lerp(t: Float, low: Float, high: Float) -> Float:
    """Colour image from a 0..1 map: ``low + t * (high - low)``."""
    return (low + t[..., None] * (high - low)).astype(np.float32)


def smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cells: int) -> Float:
    """Noise in 0..1 with about ``cells`` blobs across the longer side (bicubic upsampling)."""
    height, width = shape
    side = max(height, width)
    grid = rng.random((max(2, cells * height // side + 2), max(2, cells * width // side + 2)))
    up = cv2.resize(grid.astype(np.float32), (width, height), interpolation=cv2.INTER_CUBIC)
    return np.clip(up, 0, 1)


def gradient(rng: np.random.Generator, shape: tuple[int, int]) -> Float:
    """A smooth two-colour gradient at a random tilt, with faint large blobs."""
    top, bottom = (jitter(rng, c) for c in GRADIENTS[rng.integers(len(GRADIENTS))])
    height, width = shape
    tilt = rng.normal(0, 0.3)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    t = (yy * math.cos(tilt) + (xx - width / 2) * math.sin(tilt)) / height
    t = np.clip(t - t.min(), 0, None) / max(float(t.max() - t.min()), 1e-6)
    image = lerp(t ** rng.uniform(0.6, 1.6), top, bottom)
    return image * (1 + 0.12 * (smooth_noise(rng, shape, 5) - 0.5))[..., None]


@functools.cache
def texture_photo(name: str) -> Float:
    """One of scikit-image's bundled grey texture photographs, normalized to mean 0, std 1."""
    grey = getattr(skdata, name)().astype(np.float32)
    return (grey - grey.mean()) / grey.std()


def texture(rng: np.random.Generator, shape: tuple[int, int]) -> Float:
    """A tinted, scaled, mirror-tiled crop of a bundled texture photograph, maybe defocused."""
    name = list(TEXTURES)[rng.integers(len(TEXTURES))]
    low, high = (jitter(rng, c) for c in TEXTURES[name][rng.integers(len(TEXTURES[name]))])
    photo = texture_photo(name)
    size = round(photo.shape[0] * rng.uniform(0.8, 2.2))
    tile = cv2.resize(photo, (size, size), interpolation=cv2.INTER_LINEAR)
    mirrored = np.block([[tile, tile[:, ::-1]], [tile[::-1], tile[::-1, ::-1]]])
    height, width = shape
    reps = (math.ceil(height / mirrored.shape[0]) + 1, math.ceil(width / mirrored.shape[1]) + 1)
    big = np.tile(mirrored, reps)
    y, x = (int(rng.integers(0, big.shape[i] - shape[i] + 1)) for i in (0, 1))
    crop = big[y : y + height, x : x + width]
    sigma = rng.uniform(0, 2.5)
    if sigma > 0.3:
        crop = cv2.GaussianBlur(crop, (0, 0), sigma)
    t = np.clip(0.5 + rng.uniform(0.12, 0.22) * crop, 0, 1)
    return lerp(t, low, high)


def background(rng: np.random.Generator) -> Float:
    """A gradient, a texture, or a gradient above a texture (a horizon, softened)."""
    style = rng.integers(3)
    if style == 0:
        return gradient(rng, SHAPE)
    if style == 1:
        return texture(rng, SHAPE)
    horizon = int(rng.uniform(0.35, 0.7) * SHAPE[0])
    sky, ground = gradient(rng, SHAPE), texture(rng, SHAPE)
    rows = np.arange(SHAPE[0], dtype=np.float32)
    ramp = np.clip((rows - horizon) / rng.uniform(3, 25) + 0.5, 0, 1)[:, None, None]
    return sky * (1 - ramp) + ground * ramp


def line_kernel(length: int, angle: float) -> Float:
    """A normalized line of ``length`` px at ``angle`` (radians), for streaks along a branch."""
    kernel = np.zeros((length, length), np.float32)
    centre = (length - 1) / 2
    dx, dy = math.cos(angle) * centre, math.sin(angle) * centre
    start, end = (round(centre - dx), round(centre - dy)), (round(centre + dx), round(centre + dy))
    cv2.line(kernel, start, end, 1.0, 1)
    return kernel / kernel.sum()


def bark_texture(
    rng: np.random.Generator, shape: tuple[int, int], heading: float
) -> tuple[Float, Float]:
    """Streaks along ``heading`` over coarse blotches (0..1), and the lichen cover (0..1)."""
    streaks = cv2.filter2D(
        rng.random(shape, dtype=np.float32), -1, line_kernel(int(rng.integers(9, 27)), heading)
    )
    streaks = (streaks - streaks.mean()) / max(float(streaks.std()), 1e-6)
    blotches = smooth_noise(rng, shape, max(2, max(shape) // 14))
    tone = np.clip(0.5 + 0.2 * streaks + 0.5 * (blotches - 0.5), 0, 1)
    spots = smooth_noise(rng, shape, max(2, max(shape) // 8))
    lichen = np.clip((spots - rng.uniform(0.7, 0.95)) * 8, 0, 1)
    return tone, lichen


def paint_branches(
    rng: np.random.Generator, image: Float, scene: quality.Scene, canvases: Sequence[Image]
) -> None:
    """Draw every branch into ``image``, in scene order (later ones in front).

    The shading treats the branch as a tube whose height is read from the distance transform
    of its own canvas: ``u = 1 - distance / local radius`` (0 on the axis, 1 at the rim), the
    surface normal leaning outwards by ``u``; diffuse light from a random direction, plus a
    specular highlight.
    """
    dark, light, lichen_colour = BARK[rng.integers(len(BARK))]
    elevation, azimuth = rng.uniform(0.3, 1.1), rng.uniform(0, 2 * math.pi)
    sun = np.array(
        [
            math.sin(elevation) * math.cos(azimuth),
            math.sin(elevation) * math.sin(azimuth),
            math.cos(elevation),
        ]
    )
    halfway = sun + np.array([0.0, 0.0, 1.0])
    halfway /= np.linalg.norm(halfway)
    ambient, gloss, shininess = rng.uniform(0.25, 0.45), rng.uniform(0, 0.3), rng.uniform(6, 30)
    tones = {
        tree: (jitter(rng, dark), jitter(rng, light))
        for tree in sorted({b.tree for b in scene.branches})
    }
    for branch, canvas in zip(scene.branches, canvases, strict=True):
        left, top, width, height = cv2.boundingRect(canvas)
        if width == 0:
            continue
        y0, y1 = max(top - 3, 0), min(top + height + 3, SHAPE[0])
        x0, x1 = max(left - 3, 0), min(left + width + 3, SHAPE[1])
        part = canvas[y0:y1, x0:x1]
        distance = cv2.distanceTransform(part, cv2.DIST_L2, 5)
        reach = 2 * math.ceil(float(branch.widths.max()) / 2) + 3
        radius = cv2.dilate(distance, np.ones((reach, reach), np.uint8))
        u = np.clip(1 - distance / np.maximum(radius, 1), 0, 1)
        gx = cv2.Sobel(distance, cv2.CV_32F, 1, 0)
        gy = cv2.Sobel(distance, cv2.CV_32F, 0, 1)
        norm = np.hypot(gx, gy) + 1e-6
        normal = np.stack([-gx / norm * u, -gy / norm * u, np.sqrt(1 - u * u)], axis=-1)
        diffuse = np.clip(normal @ sun.astype(np.float32), 0, 1)
        specular = np.clip(normal @ halfway.astype(np.float32), 0, 1) ** shininess
        dx, dy = branch.points[-1] - branch.points[0]
        tone, lichen = bark_texture(rng, part.shape, math.atan2(dy, dx))
        low, high = tones[branch.tree]
        colour = lerp(tone, low, high)
        colour += (np.asarray(lichen_colour, np.float32) - colour) * lichen[..., None]
        colour = colour * (ambient + (1 - ambient) * diffuse)[..., None]
        colour += (gloss * specular)[..., None]
        alpha = cv2.GaussianBlur(part.astype(np.float32), (0, 0), 0.6)[..., None]
        region = image[y0:y1, x0:x1]
        region[:] = region * (1 - alpha) + np.clip(colour, 0, 1) * alpha


def leaf_outline(
    rng: np.random.Generator, centre: NDArray[np.float64], size: float
) -> NDArray[np.float64]:
    """A leaf's outline (``(n, 2)`` x, y): lobed like a maple, heart-shaped, or a serrated
    lance, ``size`` px from its centre to its tip, at a random angle."""
    t = np.linspace(0, 2 * math.pi, 90, endpoint=False)
    shape = rng.integers(3)
    if shape == 0:
        lobes = int(rng.choice([3, 5, 7]))
        r = 0.5 + 0.5 * np.abs(np.cos(lobes * t / 2)) ** 1.5
        x, y = r * np.cos(t), r * np.sin(t)
    elif shape == 1:
        x = np.sin(t) ** 3
        y = -(13 * np.cos(t) - 5 * np.cos(2 * t) - 2 * np.cos(3 * t) - np.cos(4 * t)) / 16
    else:
        x = np.cos(t)
        y = rng.uniform(0.25, 0.45) * np.sin(t) * (1 + 0.15 * np.sign(np.sin(22 * t)))
    angle = rng.uniform(0, 2 * math.pi)
    c, s = math.cos(angle), math.sin(angle)
    return centre + size * np.stack([c * x - s * y, s * x + c * y], axis=1)


def add_leaves(rng: np.random.Generator, image: Float, union: Image) -> Mask:
    """Clusters of leaves in front of everything (most of them on a branch), each casting a
    soft shadow; returns the pixels they hide (those at least half covered)."""
    ys, xs = np.nonzero(union)
    outlines = []
    for _ in range(int(rng.integers(6, 13))):
        if ys.size and rng.random() < 0.75:
            pick = rng.integers(ys.size)
            centre = np.array([xs[pick], ys[pick]], np.float64)
        else:
            centre = rng.uniform((0, 0), (SHAPE[1], SHAPE[0]))
        size = rng.uniform(14, 42)
        for _ in range(int(rng.integers(2, 7))):
            spot = centre + rng.normal(0, 1.2 * size, 2)
            outlines.append(leaf_outline(rng, spot, size * rng.uniform(0.7, 1.3)))
    offset = rng.normal(0, 5, 2)
    shadow = np.zeros(SHAPE, np.uint8)
    for outline in outlines:
        cv2.fillPoly(
            shadow, [np.round((outline + offset) * 16).astype(np.int32)], 255, cv2.LINE_AA, 4
        )
    blur = cv2.GaussianBlur(shadow.astype(np.float32) / 255, (0, 0), rng.uniform(2, 6))
    image *= (1 - rng.uniform(0.25, 0.5) * blur)[..., None]
    hidden = np.zeros(SHAPE, bool)
    for outline in outlines:
        x0, y0 = np.floor(outline.min(axis=0)).astype(int) - 2
        x1, y1 = np.ceil(outline.max(axis=0)).astype(int) + 3
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, SHAPE[1]), min(y1, SHAPE[0])
        if x1 <= x0 or y1 <= y0:
            continue
        local = outline - (x0, y0)
        cover = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillPoly(cover, [np.round(local * 16).astype(np.int32)], 255, cv2.LINE_AA, 4)
        alpha = (cover.astype(np.float32) / 255)[..., None]
        # Lighter towards one side, and a midrib from the base to the tip (the farthest point).
        yy, xx = np.mgrid[0 : y1 - y0, 0 : x1 - x0].astype(np.float32)
        centre = local.mean(axis=0)
        lean = rng.normal(0, 1, 2) / 30
        shade = 1 + 0.25 * np.tanh((xx - centre[0]) * lean[0] + (yy - centre[1]) * lean[1])
        tip = local[int(np.argmax(np.hypot(*(local - centre).T)))]
        vein = np.zeros(cover.shape, np.float32)
        start = np.round(centre - 0.8 * (tip - centre)).astype(int)
        cv2.line(vein, tuple(start), tuple(np.round(tip).astype(int)), 1.0, 1, cv2.LINE_AA)
        colour = jitter(rng, LEAVES[rng.integers(len(LEAVES))], 0.15)
        leaf = np.clip(colour * (shade * (1 + 0.35 * vein))[..., None], 0, 1)
        region = image[y0:y1, x0:x1]
        region[:] = region * (1 - alpha) + leaf * alpha
        hidden[y0:y1, x0:x1] |= cover >= 128
    return hidden


def camera(rng: np.random.Generator, image: Float) -> Image:
    """White balance and exposure, an S-shaped tone curve, lens blur, lateral chromatic
    aberration and signal-dependent (shot plus read) noise; RGB uint8 out."""
    out = np.clip(image * rng.uniform(0.8, 1.2) * (1 + rng.normal(0, 0.05, 3)), 0, 1)
    contrast = rng.uniform(0, 0.6)
    out = (1 - contrast) * out + contrast * out * out * (3 - 2 * out)
    out = cv2.GaussianBlur(out.astype(np.float32), (0, 0), rng.uniform(0.3, 1.1))
    spread = rng.uniform(0, 0.0025)
    centre = (SHAPE[1] / 2, SHAPE[0] / 2)
    for channel, scale in ((0, 1 + spread), (2, 1 - spread)):
        warp = cv2.getRotationMatrix2D(centre, 0, scale)
        out[..., channel] = cv2.warpAffine(
            np.ascontiguousarray(out[..., channel]),
            warp,
            (SHAPE[1], SHAPE[0]),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REFLECT,
        )
    variance = rng.uniform(0.0005, 0.004) * out + rng.uniform(1e-5, 3e-4)
    out = out + rng.standard_normal(out.shape, dtype=np.float32) * np.sqrt(variance)
    return (np.clip(out, 0, 1) * 255 + 0.5).astype(np.uint8)


def render(
    scene: quality.Scene, canvases: Sequence[Image], union: Image
) -> dict[str, tuple[Image, Mask]]:
    """Both versions of one scene, the same background, bark and camera, one with leaves.

    Parameters
    ----------
    scene : quality.Scene
        The geometry; its kind and seed seed the rendering.
    canvases : sequence of ndarray of uint8
        ``scene.canvases()``: each branch alone, 0/1.
    union : ndarray of uint8
        Every canvas together (most leaves are placed on it).

    Returns
    -------
    dict
        ``{"clean": (rgb, hidden), "leaves": (rgb, hidden)}``: the RGB frame (uint8) and the
        pixels leaves hide (none for "clean").
    """
    key = quality.hash_seed(scene.kind, scene.seed)
    base = background(np.random.default_rng([key, 0]))
    paint_branches(np.random.default_rng([key, 1]), base, scene, canvases)
    leafy = base.copy()
    hidden = add_leaves(np.random.default_rng([key, 2]), leafy, union)
    return {
        "clean": (camera(np.random.default_rng([key, 3]), base), np.zeros(SHAPE, bool)),
        "leaves": (camera(np.random.default_rng([key, 3]), leafy), hidden),
    }


# --------------------------------------------------------------------------------------------
# Ground truth and matching


@dataclass
class Truth:
    """What one frame is scored against.

    Attributes
    ----------
    ys, xs : ndarray of intp
        The visible centre-line pixels: the true mask's skeleton less what leaves hide.
    hazard : ndarray of bool
        Per centre-line pixel: a hazard (True) or safe.
    cause : ndarray of int8
        Per centre-line pixel: why it is a hazard, the index into ``quality.CAUSES`` (-1: safe).
    mask : ndarray of bool
        The visible true mask, what the network should mark.
    junctions : ndarray of float64, shape (n, 2)
        The visible true junctions, x, y (forks and crossings of two centre lines).
    hidden : int
        Centre-line pixels left out because a leaf hides them.
    contacts : ndarray of bool, optional
        Where two branches' silhouettes overlap or touch (8-neighbours), not under a leaf:
        what a junction that is no fork or crossing may mark (:func:`contacts_of`; None: not
        known, as in the temporal bench).
    """

    ys: NDArray[np.intp]
    xs: NDArray[np.intp]
    hazard: NDArray[np.bool_]
    cause: NDArray[np.int8]
    mask: Mask
    junctions: NDArray[np.float64]
    hidden: int = 0
    contacts: Mask | None = None

    def hide(self, hidden: Mask) -> Truth:
        """This truth without what ``hidden`` covers (the centre line, mask and junctions)."""
        seen = ~hidden[self.ys, self.xs]
        x, y = np.round(self.junctions).astype(np.intp).T
        inside = (x >= 0) & (x < SHAPE[1]) & (y >= 0) & (y < SHAPE[0])
        covered = np.zeros(len(self.junctions), bool)
        covered[inside] = hidden[y[inside], x[inside]]
        return Truth(
            self.ys[seen],
            self.xs[seen],
            self.hazard[seen],
            self.cause[seen],
            self.mask & ~hidden,
            self.junctions[~covered],
            self.hidden + int((~seen).sum()),
            None if self.contacts is None else self.contacts & ~hidden,
        )


def union_of(canvases: Iterable[Image]) -> Image:
    """The true mask: every branch canvas together (0/1)."""
    union = np.zeros(SHAPE, np.uint8)
    for canvas in canvases:
        union |= canvas
    return union


def scene_truth(
    scene: quality.Scene, canvases: Sequence[Image], union: Image, clearance: int
) -> Truth:
    """The truth of a scene with nothing hidden.

    Parameters
    ----------
    scene : quality.Scene
        The geometry.
    canvases : sequence of ndarray of uint8
        Each branch alone (0/1): the instances.
    union : ndarray of uint8
        The true mask, every canvas together.
    clearance : int
        D: a centre-line pixel with another branch this close (px) is a hazard.

    Returns
    -------
    Truth
        The skeleton of the true mask, each pixel's hazard from quality.py's ``ground_truth``
        (every branch an instance) and the true junctions.
    """
    junctions = scene.junctions()
    skeleton = bf.skeletonize(union)
    truth = quality.ground_truth(skeleton, list(canvases), junctions, clearance)
    return Truth(truth.ys, truth.xs, truth.hazard, truth.cause, union > 0, junctions)


def contacts_of(canvases: Iterable[Image]) -> Mask:
    """Where two branch canvases overlap or touch (8-neighbours): ``Truth.contacts``."""
    around = np.ones((3, 3), np.uint8)
    reach = np.zeros(SHAPE, np.uint8)
    for canvas in canvases:
        reach += cv2.dilate(canvas, around) > 0
    return reach >= 2


def within(mask: Mask) -> Mask:
    """Pixels with a pixel of ``mask`` within ``KEEP_RADIUS`` px (Euclidean)."""
    return cv2.dilate(mask.astype(np.uint8), DISC) > 0


@dataclass
class Counts:
    """Pixel and junction counts, summed over frames."""

    frames: int = 0
    safe: int = 0
    #: Safe centre-line pixels with a network pixel within 2 px.
    safe_found: int = 0
    #: Safe centre-line pixels with a refined-mask pixel within 2 px.
    safe_kept: int = 0
    hazard: int = 0
    #: Hazard centre-line pixels the refined mask covers.
    hazard_leaked: int = 0
    hidden: int = 0
    #: Network mask and visible true mask: pixels in both, in either.
    intersection: int = 0
    union: int = 0
    junctions: dict[str, int] = field(
        default_factory=lambda: {"gt": 0, "detected": 0, "false": 0, "missed": 0}
    )
    #: Safe centre-line pixels lost, by the first cause of ``LOSSES`` that holds.
    lost: dict[str, int] = field(default_factory=lambda: dict.fromkeys(LOSSES, 0))
    #: Hazard centre-line pixels leaked, by their cause in the truth (``quality.CAUSES``).
    leaked: dict[str, int] = field(default_factory=lambda: dict.fromkeys(quality.CAUSES, 0))
    #: False junction points, by where they lie (``FALSE_JUNCTIONS``).
    false_junctions: dict[str, int] = field(
        default_factory=lambda: dict.fromkeys(FALSE_JUNCTIONS, 0)
    )
    #: Per frame, in the order they were added: (safe, safe_kept, hazard, hazard_leaked), for
    #: the bootstrap intervals (:func:`resampled_scores`).
    frame_counts: list[tuple[int, int, int, int]] = field(default_factory=list)

    def add(self, other: Counts) -> None:
        """Add ``other``'s counts to these (and append its frames' counts)."""
        for name in (f.name for f in dataclasses.fields(self)):
            mine = getattr(self, name)
            if isinstance(mine, dict):
                for key in mine:
                    mine[key] += getattr(other, name)[key]
            else:
                setattr(self, name, mine + getattr(other, name))

    def metrics(self) -> dict[str, float]:
        """The measures (NaN where a count they divide by is 0)."""
        j = self.junctions
        return {
            "safe_retention": ratio(self.safe_kept, self.safe),
            "hazard_leakage": ratio(self.hazard_leaked, self.hazard),
            "iou": ratio(self.intersection, self.union),
            "network_recall": ratio(self.safe_found, self.safe),
            "junction_precision": ratio(j["detected"] - j["false"], j["detected"]),
            "junction_recall": ratio(j["gt"] - j["missed"], j["gt"]),
        }

    def as_json(self) -> dict[str, Any]:
        """Counts and measures, NaN as None."""
        measures = {k: None if math.isnan(v) else v for k, v in self.metrics().items()}
        return {**dataclasses.asdict(self), **measures}


def ratio(part: int, whole: int) -> float:
    """``part / whole``, NaN for an empty ``whole``."""
    return part / whole if whole else math.nan


def total(counts: Iterable[Counts]) -> Counts:
    """The sum of ``counts``."""
    out = Counts()
    for c in counts:
        out.add(c)
    return out


def network_counts(truth: Truth, network: Mask) -> Counts:
    """One frame's counts that depend on the network alone (the filter's are zero)."""
    found = within(network)[truth.ys, truth.xs]
    safe = ~truth.hazard
    return Counts(
        frames=1,
        safe=int(safe.sum()),
        safe_found=int((safe & found).sum()),
        hazard=int(truth.hazard.sum()),
        hidden=truth.hidden,
        intersection=int((network & truth.mask).sum()),
        union=int((network | truth.mask).sum()),
    )


def outcomes(truth: Truth, refined: Mask) -> NDArray[np.intp]:
    """Per visible centre-line pixel, the index into ``OUTCOMES``: a safe pixel is kept with a
    refined-mask pixel within ``KEEP_RADIUS`` px, a hazard pixel leaks where the refined mask
    covers it."""
    kept = within(refined)[truth.ys, truth.xs]
    leaked = refined[truth.ys, truth.xs]
    return np.where(truth.hazard, np.where(leaked, 2, 3), np.where(kept, 0, 1))


def filter_counts(
    truth: Truth, network: Counts, refined: Mask, detected: NDArray[np.int64]
) -> Counts:
    """``network``'s counts with the filter's: safe pixels kept, hazard pixels leaked by the
    refined mask, and the detected junction points (row, col) matched against the true
    junctions."""
    codes = outcomes(truth, refined)
    tally = np.bincount(codes, minlength=len(OUTCOMES))
    causes = np.bincount(truth.cause[codes == 2], minlength=len(quality.CAUSES))
    match = quality.match_junctions(detected, truth.junctions, JUNCTION_RADIUS)
    return dataclasses.replace(
        network,
        safe_kept=int(tally[0]),
        hazard_leaked=int(tally[2]),
        junctions=quality.junction_counts(*match),
        false_junctions=false_junctions(truth, *match),
        leaked={cause: int(n) for cause, n in zip(quality.CAUSES, causes, strict=True)},
        frame_counts=[(network.safe, int(tally[0]), network.hazard, int(tally[2]))],
    )


def false_junctions(
    truth: Truth, points: NDArray[np.float64], inside: NDArray[np.float64], matched: set[int]
) -> dict[str, int]:
    """The detected junction points that match no true junction (``quality.match_junctions``:
    ``points`` and the true junctions ``inside`` as x, y, the ``matched`` indices), by where
    they lie (``FALSE_JUNCTIONS``, each within ``JUNCTION_RADIUS``)."""
    out = dict.fromkeys(FALSE_JUNCTIONS, 0)
    for i, (x, y) in enumerate(points):
        if i in matched:
            continue
        if any(math.dist((x, y), t) <= JUNCTION_RADIUS for t in inside):
            where = FALSE_JUNCTIONS[0]
        elif truth.contacts is not None and near(truth.contacts, int(y), int(x)):
            where = FALSE_JUNCTIONS[1]
        else:
            where = FALSE_JUNCTIONS[2]
        out[where] += 1
    return out


def near(mask: Mask, y: int, x: int) -> bool:
    """Whether ``mask`` has a pixel within ``JUNCTION_RADIUS`` of ``(y, x)``."""
    r = _REACH
    y0, x0 = max(y - r, 0), max(x - r, 0)
    window = mask[y0 : y + r + 1, x0 : x + r + 1]
    disc = JUNCTION_DISC[y0 - (y - r) :, x0 - (x - r) :][: window.shape[0], : window.shape[1]]
    return bool((window & disc).any())


def losses(truth: Truth, network: Mask, result: bf.FilterResult) -> dict[str, int]:
    """The safe centre-line pixels ``result`` loses, by the first cause of ``LOSSES`` that
    holds for each."""
    ys, xs = truth.ys[~truth.hazard], truth.xs[~truth.hazard]
    lost = ~within(result.mask_filtered)[ys, xs]
    checks = (
        ~within(network)[ys, xs],
        ~within(result.layer("mask_clean"))[ys, xs],
        result.layer("junction_buffer")[ys, xs],
        result.layer("overlap_buffer")[ys, xs],
        np.ones(ys.size, bool),
    )
    out = {}
    for cause, holds in zip(LOSSES, checks, strict=True):
        out[cause] = int((lost & holds).sum())
        lost &= ~holds
    return out


# --------------------------------------------------------------------------------------------
# Running


#: Counts by (setting, scene type, version).
Tallies = dict[tuple[str, str, str], Counts]


@dataclass
class Example:
    """One frame kept for the figures, with the refined masks of some settings."""

    kind: str
    version: str
    rgb: Image
    hidden: Mask
    truth: Truth
    network: Mask
    refined: dict[str, Mask]


@dataclass(frozen=True)
class Network:
    """The network at one input scale, mirrored or not (``Pipeline.segment``; its filter is not
    used), and the folder of its cached masks (None: no cache)."""

    pipeline: Pipeline
    cache: Path | None

    @property
    def text(self) -> str:
        """The input scale, and "mirrored" with the mirror image averaged in."""
        scale = scale_text(self.pipeline.input_scale)
        return f"{scale} mirrored" if self.pipeline.mirror else scale

    @property
    def name(self) -> str:
        return f"input scale {self.text}"

    @property
    def call(self) -> str:
        """The ``Pipeline`` arguments that make this network."""
        mirror = ", mirror=True" if self.pipeline.mirror else ""
        return f"input_scale={self.pipeline.input_scale!r}{mirror}"

    @property
    def cost(self) -> float:
        """The pixels the network sees, as a multiple of the frame's."""
        return scale_cost(self.pipeline.input_scale) * (2 if self.pipeline.mirror else 1)


def scale_cost(scale: InputScale) -> float:
    """The pixels the network sees, as a multiple of the frame's."""
    return sum(s * s for s in scale_factors(scale))


def evaluate(
    networks: Sequence[Network],
    kinds: Sequence[str],
    seeds: Sequence[int],
    options: argparse.Namespace,
    label: str,
    keep: Sequence[str] = (),
) -> tuple[Tallies, Tallies, Tallies, list[Example]]:
    """Every scene of ``kinds`` and ``seeds``, in both versions, through the first network and
    every setting's filter, through the other networks and the default filter; and the visible
    true mask through the filters of ``CAPPED``.

    Parameters
    ----------
    networks : sequence of Network
        The first is the one every setting refines; the others (other input scales) are
        compared under the default filter.
    kinds : sequence of str
        Scene types (keys of quality.py's ``SCENE_TYPES``).
    seeds : sequence of int
        Scene seeds of every type.
    options : argparse.Namespace
        ``clearance`` (D of the truth) and ``threads`` (the filter's).
    label : str
        Names the seeds in the progress lines.
    keep : sequence of str
        Settings whose refined masks the examples keep.

    Returns
    -------
    tallies : dict
        Counts by (setting, scene type, version).
    caps : dict
        The same for the settings ``CAPPED`` run on the visible true mask: what the matching
        allows a perfect network.
    scaled : dict
        The default filter's counts by (network name, scene type, version), every network.
    examples : list of Example
        Both frames of the first seed of every scene type, with the refined masks of the
        settings ``keep``.
    """
    tallies: Tallies = {}
    caps: Tallies = {}
    scaled: Tallies = {}
    examples = []
    frames, done, started = len(kinds) * len(seeds) * len(VERSIONS), 0, time.perf_counter()
    for kind in kinds:
        for seed in seeds:
            scene = quality.SCENE_TYPES[kind](
                np.random.default_rng(quality.hash_seed(kind, seed)), seed
            )
            canvases = scene.canvases()
            union = union_of(canvases)
            truth = dataclasses.replace(
                scene_truth(scene, canvases, union, options.clearance),
                contacts=contacts_of(canvases),
            )
            for version, (rgb, hidden) in render(scene, canvases, union).items():
                seen = truth.hide(hidden)
                network = segment(networks[0], rgb)
                base = network_counts(seen, network)
                refined = {}
                for name, params in SETTINGS.items():
                    counts, refined[name] = filter_frame(seen, base, network, params, options)
                    tallies.setdefault((name, kind, version), Counts()).add(counts)
                    if name == DEFAULT:
                        scaled.setdefault((networks[0].name, kind, version), Counts()).add(counts)
                for other in networks[1:]:
                    mask = segment(other, rgb)
                    counts, _ = filter_frame(
                        seen, network_counts(seen, mask), mask, SETTINGS[DEFAULT], options
                    )
                    scaled.setdefault((other.name, kind, version), Counts()).add(counts)
                perfect = network_counts(seen, seen.mask)
                for name in CAPPED:
                    counts, _ = filter_frame(seen, perfect, seen.mask, SETTINGS[name], options)
                    caps.setdefault((name, kind, version), Counts()).add(counts)
                if seed == seeds[0]:
                    kept = {name: refined[name] for name in keep}
                    examples.append(Example(kind, version, rgb, hidden, seen, network, kept))
                done += 1
            rate = done / (time.perf_counter() - started)
            log(f"{label}: {done}/{frames} frames ({kind}, seed {seed}), {rate:.2f} frames/s")
    return tallies, caps, scaled, examples


def segment(network: Network, rgb: Image) -> Mask:
    """The network's mask of ``rgb``, read from its cache when that holds it (else computed
    and stored there): one ``.npy`` per frame, named by the SHA-256 of the frame's pixels, in a
    folder per model, provider and input scale (:func:`cache_folder`), so a changed rendering
    is never served a stale mask."""
    pipeline, cache = network.pipeline, network.cache
    if cache is None:
        return pipeline.segment(rgb)
    path = cache / f"{hashlib.sha256(np.ascontiguousarray(rgb).tobytes()).hexdigest()[:32]}.npy"
    if path.exists():
        return np.load(path)
    network = pipeline.segment(rgb)
    cache.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".part.npy")
    np.save(partial, network)
    partial.replace(path)
    return network


def cache_folder(
    root: Path | None, info: ModelInfo, provider: str, scale: InputScale, mirror: bool = False
) -> Path | None:
    """``root``'s folder for one model (by its sha256), ONNX Runtime provider, input scale and
    mirroring."""
    if root is None:
        return None
    return (
        root / f"{info.sha256[:12]}-{provider}-x{scale_text(scale)}{'-mirrored' if mirror else ''}"
    )


def filter_frame(
    seen: Truth, base: Counts, mask: Mask, params: dict[str, Any], options: argparse.Namespace
) -> tuple[Counts, Mask]:
    """One frame's counts (``base``'s with the filter's) and refined mask for one setting."""
    result = bf.filter_mask(mask, layers=COUNTED_LAYERS, threads=options.threads, **params)
    counts = filter_counts(seen, base, result.mask_filtered, result.junction_points)
    counts.lost = losses(seen, mask, result)
    return counts, result.mask_filtered


def pooled(
    tallies: Tallies, name: str, kinds: Iterable[str], versions: Iterable[str] = VERSIONS
) -> Counts:
    """One setting's counts summed over scene types and versions."""
    versions = tuple(versions)
    return total(tallies[(name, kind, version)] for kind in kinds for version in versions)


def score(counts: Counts, leakage_weight: float) -> float:
    """Safe retention less ``leakage_weight`` times hazard leakage (Youden's J at weight 1)."""
    c = counts
    return float(scores(c.safe, c.safe_kept, c.hazard, c.hazard_leaked, leakage_weight))


def scores(
    safe: ArrayLike, kept: ArrayLike, hazard: ArrayLike, leaked: ArrayLike, leakage_weight: float
) -> NDArray[np.float64]:
    """``score`` elementwise, from the counts: no safe pixel keeps nothing, no hazard pixel
    leaks nothing."""
    safe, hazard = np.asarray(safe), np.asarray(hazard)
    retention = np.divide(kept, safe, out=np.zeros(safe.shape), where=safe > 0)
    leakage = np.divide(leaked, hazard, out=np.zeros(hazard.shape), where=hazard > 0)
    return retention - leakage_weight * leakage


def choose(tallies: Tallies, kinds: Sequence[str], leakage_weight: float) -> str:
    """The setting of the highest ``score``.

    Parameters
    ----------
    tallies : dict
        Counts by (setting, scene type, version).
    kinds : sequence of str
        The scene types pooled (both versions).
    leakage_weight : float
        Weight of hazard leakage against safe retention.

    Returns
    -------
    str
        A key of ``SETTINGS``, the first of equals.
    """
    return max(SETTINGS, key=lambda name: score(pooled(tallies, name, kinds), leakage_weight))


def resample(strata: Sequence[str], draws: int = DRAWS, seed: int = 0) -> NDArray[np.intp]:
    """Bootstrap draws of unit indices, ``(draws, len(strata))``: every draw takes, within each
    stratum, as many of its units as it has, with replacement (a fixed generator seed, so the
    intervals are the same on every run)."""
    rng = np.random.default_rng(seed)
    labels = np.asarray(strata)
    picks = np.empty((draws, labels.size), np.intp)
    for stratum in dict.fromkeys(strata):
        units = np.flatnonzero(labels == stratum)
        picks[:, units] = units[rng.integers(0, units.size, (draws, units.size))]
    return picks


def resampled_scores(
    tallies: Tallies,
    names: Sequence[str],
    kinds: Sequence[str],
    leakage_weight: float,
    draws: int = DRAWS,
) -> dict[str, NDArray[np.float64]]:
    """Per name, the pooled ``score`` of ``draws`` bootstrap resamples of the scenes.

    A scene is one seed of one scene type with both its versions (they share the geometry).
    Within every scene type the seeds are drawn with replacement (:func:`resample`), and every
    name sees the same draws, so the difference of two names' scores is paired.
    """
    seeds = len(tallies[(names[0], kinds[0], VERSIONS[0])].frame_counts)
    picks = resample([kind for kind in kinds for _ in range(seeds)], draws)
    out = {}
    for name in names:
        scenes = np.concatenate(
            [
                sum(np.asarray(tallies[(name, kind, v)].frame_counts, np.int64) for v in VERSIONS)
                for kind in kinds
            ]
        )
        out[name] = scores(*scenes[picks].sum(axis=1).T, leakage_weight)
    return out


def interval(values: NDArray[np.float64]) -> tuple[float, float]:
    """The central 95 % of bootstrap ``values`` (NaN for none)."""
    if not values.size:
        return math.nan, math.nan
    low, high = np.percentile(values, [2.5, 97.5])
    return float(low), float(high)


def intervals(
    tallies: Tallies, names: Sequence[str], kinds: Sequence[str], leakage_weight: float
) -> dict[str, dict[str, float]]:
    """Per name: its pooled score, the 95 % bootstrap interval of it, and its difference from
    the first name's score with that difference's interval (paired draws)."""
    draws = resampled_scores(tallies, names, kinds, leakage_weight)
    base = score(pooled(tallies, names[0], kinds), leakage_weight)
    out = {}
    for name in names:
        low, high = interval(draws[name])
        diff_low, diff_high = interval(draws[name] - draws[names[0]])
        point = score(pooled(tallies, name, kinds), leakage_weight)
        out[name] = {
            "score": point,
            "low": low,
            "high": high,
            "difference": point - base,
            "difference_low": diff_low,
            "difference_high": diff_high,
        }
    return out


def counts_from_json(entry: dict[str, Any]) -> Counts:
    """The :class:`Counts` of one tally of this benchmark's JSON (measures dropped)."""
    names = {f.name for f in dataclasses.fields(Counts)}
    values = {key: value for key, value in entry.items() if key in names}
    values["frame_counts"] = [tuple(frame) for frame in values["frame_counts"]]
    return Counts(**values)


def read_run(path: Path, options: argparse.Namespace) -> tuple[dict[str, Any], dict[str, Tallies]]:
    """An earlier run's options and model, and its tallies per seed set (``tune``,
    ``report``); refused unless it scored the same scenes against the same truth."""
    try:
        payload = json.loads(path.read_text())
        theirs, entries = payload["options"], payload["tallies"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"--against {path}: not a JSON of this benchmark ({exc})") from None
    for key in ("seeds", "tune_seeds", "kinds", "clearance"):
        if theirs.get(key) != getattr(options, key):
            raise ValueError(
                f"--against {path}: that run had {key}={theirs.get(key)!r}, this one"
                f" {getattr(options, key)!r}; compare runs over the same scenes and truth"
            )
    tallies: dict[str, Tallies] = {"tune": {}, "report": {}}
    for entry in entries:
        key = (entry["setting"], entry["scene_type"], entry["version"])
        tallies[entry["seeds"]][key] = counts_from_json(entry)
    return payload, tallies


def against(
    mine: dict[str, Tallies], theirs: dict[str, Tallies], kinds: Sequence[str], weight: float
) -> dict[str, dict[str, dict[str, float]]]:
    """Per seed set and per setting that both runs scored: the other run's pooled score, this
    run's, and the difference with its 95 % interval. Both runs saw the same scenes, so the
    draws are paired as between two settings of one run."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for seeds in ("tune", "report"):
        out[seeds] = {}
        for name in SETTINGS:
            keys = [(name, kind, version) for kind in kinds for version in VERSIONS]
            if not all(key in theirs[seeds] for key in keys):
                continue
            both = {("other", *key[1:]): theirs[seeds][key] for key in keys}
            both.update({("this", *key[1:]): mine[seeds][key] for key in keys})
            sure = intervals(both, ["other", "this"], kinds, weight)
            out[seeds][name] = {"other": sure["other"]["score"], **sure["this"]}
    return out


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# Report


def fmt(value: float) -> str:
    return "–" if math.isnan(value) else f"{value:.3f}"


def signed(value: float) -> str:
    """``value`` with its sign, to 3 places (no "-0.000")."""
    return f"{round(value, 3) + 0.0:+.3f}"


def markdown_table(headers: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def junction_cell(counts: Counts) -> str:
    j = counts.junctions
    return f"{j['gt']}/{j['detected']}/{j['false']}/{j['missed']}"


def settings_table(
    tallies: Tallies,
    kinds: Sequence[str],
    chosen: str,
    weight: float,
    names: Iterable[str] = SETTINGS,
) -> str:
    """A row per setting of ``names``, pooled over ``kinds``: every measure, all frames and by
    version, and the score the choice maximizes."""
    headers = [
        "setting",
        "safe retention",
        "clean / leaves",
        "hazard leakage",
        "clean / leaves",
        f"retention − {weight:g} × leakage",
        "junction precision",
        "junction recall",
        "junctions GT/Det/False/Missed",
    ]
    rows = []
    for name in names:
        counts = pooled(tallies, name, kinds)
        m = counts.metrics()
        by = [pooled(tallies, name, kinds, [v]).metrics() for v in VERSIONS]
        rows.append(
            [
                f"**{name}** (chosen)" if name == chosen else name,
                fmt(m["safe_retention"]),
                " / ".join(fmt(b["safe_retention"]) for b in by),
                fmt(m["hazard_leakage"]),
                " / ".join(fmt(b["hazard_leakage"]) for b in by),
                fmt(score(counts, weight)),
                fmt(m["junction_precision"]),
                fmt(m["junction_recall"]),
                junction_cell(counts),
            ]
        )
    return markdown_table(headers, rows)


def network_table(tallies: Tallies, kinds: Sequence[str]) -> str:
    """A row per scene type (and pooled): the network's IoU and recall of the safe centre
    line, clean and with leaves, and the centre line counted."""
    headers = [
        "scene type",
        "IoU clean / leaves",
        "safe centre-line recall clean / leaves",
        "centre line px: safe / hazard / hidden",
        "frames",
    ]
    rows = []
    for kind in [*kinds, "pooled"]:
        group = list(kinds) if kind == "pooled" else [kind]
        by = [pooled(tallies, PAPER, group, [v]) for v in VERSIONS]
        both = pooled(tallies, PAPER, group)
        rows.append(
            [
                f"**{kind}**" if kind == "pooled" else kind,
                " / ".join(fmt(b.metrics()["iou"]) for b in by),
                " / ".join(fmt(b.metrics()["network_recall"]) for b in by),
                f"{both.safe} / {both.hazard} / {both.hidden}",
                str(both.frames),
            ]
        )
    return markdown_table(headers, rows)


def scale_section(
    tune: Tallies,
    report: Tallies,
    kinds: Sequence[str],
    weight: float,
    networks: Sequence[Network],
) -> str:
    """The default filter on every network of ``networks`` (one input scale or several whose
    logits are averaged, mirrored or not), tune and report seeds, and the single scale and the
    network of the highest score on the tune seeds; the first network is the tables' own."""
    ordered = sorted(networks, key=lambda n: (n.cost, n.text))

    def tuned(network: Network) -> float:
        return score(pooled(tune, network.name, kinds), weight)

    singles = [
        n
        for n in ordered
        if not n.pipeline.mirror and not isinstance(n.pipeline.input_scale, tuple)
    ]
    best = max(singles or ordered, key=tuned)
    top = max(ordered, key=tuned)
    headers = [
        "input scale",
        "pixels the network sees, of the frame's",
        "seeds",
        "safe retention",
        "hazard leakage",
        f"retention − {weight:g} × leakage",
        "network IoU",
        "network's safe centre-line recall",
        "junction precision",
        "junction recall",
    ]
    rows = []
    for network in ordered:
        for label, tallies in (("tune", tune), ("report", report)):
            counts = pooled(tallies, network.name, kinds)
            m = counts.metrics()
            name = network.text
            if label == "tune" and network is best:
                name = f"**{name}** (best single scale on tune)"
            elif label == "tune" and network is top:
                name = f"**{name}** (best on tune)"
            rows.append(
                [
                    name,
                    f"{network.cost:.2f}x",
                    label,
                    fmt(m["safe_retention"]),
                    fmt(m["hazard_leakage"]),
                    fmt(score(counts, weight)),
                    fmt(m["iou"]),
                    fmt(m["network_recall"]),
                    fmt(m["junction_precision"]),
                    fmt(m["junction_recall"]),
                ]
            )
    averaged = ""
    if top is not best:
        averaged = (
            f" Input scale {top.text} (`Pipeline({top.call})`) scores higher there,"
            f" {fmt(tuned(top))} against {fmt(tuned(best))}, with the network seeing"
            f" {top.cost:.2f}x the frame's pixels against {best.cost:.2f}x."
        )
    used = networks[0].pipeline.input_scale
    return (
        "## Input scale\n\n"
        "The network sees the frame resized by `input_scale` (`Pipeline(input_scale=...)`) and"
        " its logits come back to the frame's size; the cost grows with its square. With"
        " several scales (`1.25,2` below) the network runs at each and their logits are"
        ' averaged; "mirrored" (`Pipeline(mirror=True)`) also runs it on the frame\'s mirror'
        " image at each and averages those logits, mirrored back, in. Under the product's"
        f" default filter ({DEFAULT}), the single input scale with the highest score on the"
        f" tune seeds is **{best.text}**.{averaged} Every other table here is at"
        f" {scale_text(used)}"
        + (", the pipeline's default" if used == DEFAULT_INPUT_SCALE else "")
        + ".\n\n"
        + markdown_table(headers, rows)
    )


def sureness_section(sure: dict[str, dict[str, dict[str, float]]], weight: float) -> str:
    """The 95 % bootstrap intervals of the report seeds' scores (:func:`intervals`): every
    setting against the default filter, every input scale against the pipeline's."""

    def rows(entries: dict[str, dict[str, float]]) -> list[list[str]]:
        return [
            [
                name.removeprefix("input scale "),
                fmt(e["score"]),
                f"{fmt(e['low'])} to {fmt(e['high'])}",
                "–" if i == 0 else signed(e["difference"]),
                "–"
                if i == 0
                else f"{signed(e['difference_low'])} to {signed(e['difference_high'])}",
            ]
            for i, (name, e) in enumerate(entries.items())
        ]

    def headers(first: str, base: str) -> list[str]:
        return [
            first,
            f"retention − {weight:g} × leakage",
            "95 % interval",
            f"− {base}",
            "95 % interval",
        ]

    settings, scales = sure["settings"], sure["input_scales"]
    return (
        "## How sure: bootstrap intervals\n\n"
        f"The report seeds' scores, resampled {DRAWS} times: within every scene type the scenes"
        " (a seed with both its versions) are drawn with replacement, and every row sees the"
        " same draws, so each difference is paired. A difference whose interval holds 0 could"
        " change sign on another draw of scenes of the same types. Few scenes per type understate"
        " the spread, and the best of many settings chosen on them is favoured by its luck:"
        " compare the chosen setting's difference on the tune and the report seeds in"
        ' "Result".\n\n'
        + markdown_table(headers("setting", "the default"), rows(settings))
        + "\n\nThe input scales under the default filter, against the one the tables use:\n\n"
        + markdown_table(
            headers("input scale", next(iter(scales)).removeprefix("input scale ")), rows(scales)
        )
    )


def against_section(
    compared: dict[str, Any],
    input_scale: object,
    report: Tallies,
    theirs: Tallies,
    kinds: Sequence[str],
) -> str:
    """This run against an earlier one (``--against``, :func:`against` with the other run's
    ``"run"`` and ``"model"``): every shared setting's score on both seed sets, the
    difference and its interval, and the network's own measures."""
    model = compared["model"]
    mine, old = pooled(report, PAPER, kinds).metrics(), pooled(theirs, PAPER, kinds).metrics()
    rows = []
    for name in compared["report"]:
        cells = [name]
        for seeds in ("tune", "report"):
            e = compared[seeds].get(name)
            cells += (
                ["–"] * 4
                if e is None
                else [
                    fmt(e["other"]),
                    fmt(e["score"]),
                    signed(e["difference"]),
                    f"{signed(e['difference_low'])} to {signed(e['difference_high'])}",
                ]
            )
        rows.append(cells)
    headers = ["setting"] + [
        f"{seeds}: {column}"
        for seeds in ("tune", "report")
        for column in ("other run", "this run", "difference", "95 % interval")
    ]
    return (
        "## Against another run\n\n"
        f"This run against `{compared['run']}` (model `{Path(model['path']).name}`,"
        f" {model['sha256'][:12]}; input scale {input_scale}), which"
        " scored the same scenes: each setting's retention − leakage on both runs and the"
        " difference, this run's less the other's, with a 95 % interval (the scenes resampled"
        ' as in "How sure", the same draws for both runs). On the report seeds the network'
        f" alone reaches IoU {fmt(mine['iou'])} against {fmt(old['iou'])} and finds"
        f" {fmt(mine['network_recall'])} of the safe centre line against"
        f" {fmt(old['network_recall'])}.\n\n" + markdown_table(headers, rows)
    )


def junction_section(report: Tallies, caps: Tallies, kinds: Sequence[str]) -> str:
    """Where the default's junction errors are, and junction merging against it, on the
    network's and the true masks (report seeds)."""

    def counts(name: str, group: Sequence[str] = kinds) -> dict[str, int]:
        return pooled(report, name, group).junctions

    default = counts(DEFAULT)
    empty = [k for k in kinds if counts(DEFAULT, [k])["gt"] == 0]
    false_empty = sum(counts(DEFAULT, [k])["false"] for k in empty)
    worst = max(kinds, key=lambda k: counts(DEFAULT, [k])["missed"])
    rows = []
    for name in (DEFAULT, *MERGED):
        by = [pooled(t, name, kinds).metrics() for t in (report, caps)]
        rows.append(
            [name]
            + [fmt(m[f"junction_{w}"]) for m in by for w in ("precision", "recall")]
            + [junction_cell(pooled(report, name, kinds))]
        )
    headers = [
        "setting",
        "network: precision",
        "recall",
        "true masks: precision",
        "recall",
        "network: GT/Det/False/Missed",
    ]
    return (
        "## Junctions\n\n"
        f"Of the default's {default['false']} false junctions on the network's masks,"
        f" {false_empty} are in the scene types without a true junction"
        f" ({', '.join(empty) or 'none'}): there the network joins neighbouring branches and"
        " leaves ragged edges and holes, whose skeletons fork. Of its"
        f" {default['missed']} missed junctions, {counts(DEFAULT, [worst])['missed']} are in"
        f" {worst}, where true junctions crowd within a branch width of each other and a"
        " shallow fork's skeleton junction lies at the crotch, often beyond"
        f" {JUNCTION_RADIUS:g} px of the fork point. Junction merging"
        " (`junction_merge_percent`, `docs/clearance.md`) makes a crossing's two skeleton"
        " forks one junction: precision rises, and recall falls where it joins true junctions"
        " that are distinct.\n\n"
        + markdown_table(headers, rows)
        + "\n\n"
        + false_junction_table(report, caps, kinds)
    )


def false_junction_table(report: Tallies, caps: Tallies, kinds: Sequence[str]) -> str:
    """The default's false junction points by where they lie, on the network's and the true
    masks, and the true masks' precision were contacts junctions and second points none."""
    rows = []
    for label, tallies in (("network", report), ("true masks", caps)):
        counts = pooled(tallies, DEFAULT, kinds)
        j, where = counts.junctions, counts.false_junctions
        rows.append(
            [label, str(j["detected"]), str(j["false"])]
            + [f"{where[k]} ({ratio(where[k], j['false']):.2f})" for k in FALSE_JUNCTIONS]
        )
    # The loop ends on the true masks.
    second, contact = (where[k] for k in FALSE_JUNCTIONS[:2])
    lenient = ratio(j["detected"] - j["false"] + contact, j["detected"] - second)
    return (
        "Where the default's false junction points lie (within"
        f" {JUNCTION_RADIUS:g} px; a contact is where two branches' silhouettes overlap or"
        " touch, which a junction that is no fork or crossing marks):\n\n"
        + markdown_table(["masks", "detected", "false", *FALSE_JUNCTIONS], rows)
        + "\n\nOn the true masks, counting the points at contacts as found and dropping the"
        f" second points, precision would be {fmt(lenient)} instead of"
        f" {fmt(counts.metrics()['junction_precision'])}."
    )


def losses_section(report: Tallies, caps: Tallies, kinds: Sequence[str]) -> str:
    """Where the default filter loses safe centre line and what hazard it leaks, on the
    network's and the true masks (report seeds), by cause."""
    groups: list[tuple[str, Tallies, Sequence[str], Sequence[str]]] = [
        ("network, all", report, kinds, VERSIONS),
        *((f"network, {v}", report, kinds, (v,)) for v in VERSIONS),
        *((f"network, {k}", report, (k,), VERSIONS) for k in kinds),
        ("true masks, all", caps, kinds, VERSIONS),
        *((f"true masks, {v}", caps, kinds, (v,)) for v in VERSIONS),
    ]
    lost_rows, leak_rows = [], []
    for label, tallies, group, versions in groups:
        c = pooled(tallies, DEFAULT, group, versions)
        lost_rows.append(
            [label, str(c.safe), fmt(ratio(c.safe - c.safe_kept, c.safe))]
            + [fmt(ratio(c.lost[cause], c.safe)) for cause in LOSSES]
        )
        leak_rows.append(
            [label, str(c.hazard), fmt(ratio(c.hazard_leaked, c.hazard))]
            + [fmt(ratio(c.leaked[cause], c.hazard)) for cause in quality.CAUSES]
        )
    net, true = (pooled(t, DEFAULT, kinds) for t in (report, caps))
    first = max(LOSSES, key=lambda cause: net.lost[cause])
    lost_headers = ["masks", "safe px", "lost", *LOSSES.values()]
    leak_headers = ["masks", "hazard px", "leaked", *(f"leaked: {c}" for c in quality.CAUSES)]
    return (
        "## Where the default loses safe centre line and leaks hazard\n\n"
        f"Shares of the safe (first table) and hazard (second) centre line of the report"
        f" seeds under the default ({DEFAULT}). A lost safe pixel is counted under the first"
        " cause that holds: no network pixel within 2 px; no pixel of `mask_clean` within"
        " 2 px; inside `junction_buffer`; inside `overlap_buffer` (the clearance rule's disks);"
        " else its piece of mask holds no refined skeleton. A leaked hazard pixel is counted"
        " under its cause in the truth. On the network's masks the largest cause of loss is"
        f' "{LOSSES[first]}",'
        f" {fmt(ratio(net.lost[first], net.safe))} of the safe centre line; on the true masks"
        f" the filter loses {fmt(ratio(true.safe - true.safe_kept, true.safe))} and leaks"
        f" {fmt(ratio(true.hazard_leaked, true.hazard))}.\n\n"
        + markdown_table(lost_headers, lost_rows)
        + "\n\n"
        + markdown_table(leak_headers, leak_rows)
    )


def write_report(
    tune: Tallies,
    report: Tallies,
    caps: Tallies,
    scaled: tuple[Tallies, Tallies],
    chosen: str,
    sure: dict[str, dict[str, dict[str, float]]],
    options: argparse.Namespace,
    info: ModelInfo,
    command: str,
    seconds: float,
    networks: Sequence[Network],
    versus: str = "",
) -> str:
    """The markdown report, with links to the figures beside it.

    Parameters
    ----------
    tune, report : dict
        Counts by (setting, scene type, version) on the tune and the report seeds.
    caps : dict
        The same for the settings ``CAPPED`` on the report seeds' true masks.
    scaled : tuple of dict
        The default filter's counts by (network, scene type, version) on the tune and the
        report seeds, for every input scale.
    chosen : str
        The setting chosen on the tune seeds.
    sure : dict
        :func:`intervals`: ``"settings"`` against the default filter on the report seeds,
        ``"tune"`` the same on the tune seeds, ``"input_scales"`` against the pipeline's input
        scale on the report seeds.
    options : argparse.Namespace
        The command line's options.
    info : ModelInfo
        The network's file and hash.
    command : str
        The command line, for the record.
    seconds : float
        The run's wall time.
    networks : sequence of Network
        The networks compared under the default filter, the tables' own first.
    versus : str
        :func:`against_section` when the run was compared with another (``--against``).

    Returns
    -------
    str
        Markdown.
    """
    kinds = options.kinds
    best = pooled(report, chosen, kinds).metrics()
    scores = {name: score(pooled(report, name, kinds), options.leakage_weight) for name in SETTINGS}
    vs_default, tuned = sure["settings"][chosen], sure["tune"][chosen]
    top = max(scores, key=lambda name: scores[name])
    # The network's measures are the same under every setting.
    paper = pooled(report, PAPER, kinds).metrics()
    default = pooled(report, DEFAULT, kinds).metrics()
    cap = pooled(caps, DEFAULT, kinds).metrics()
    frames = {
        name: pooled(t, PAPER, kinds).frames for name, t in (("tune", tune), ("report", report))
    }
    settings_rows = [
        [name, ", ".join(f"`{k}={v!r}`" for k, v in params.items() if k not in PAPER_PARAMS)]
        for name, params in SETTINGS.items()
    ]
    weight = options.leakage_weight
    sections = [
        "# End-to-end quality: rendered scenes, the shipped network, the filter",
        f"Every frame is a 720x1280 RGB rendering of one of `benches/quality.py`'s scenes"
        f" ({len(kinds)} scene types, each clean and with occluding leaves), segmented once by"
        f" the network (`Pipeline.segment`, input scale {scale_text(options.input_scale)}),"
        " whose mask"
        " every filter setting then refines"
        f" (`branchfilter.filter_mask`). The tables are on report seeds 0-{options.seeds - 1}"
        f" ({frames['report']} frames) but for the last, which is on tune seeds"
        f" {TUNE_OFFSET}-{TUNE_OFFSET + options.tune_seeds - 1} ({frames['tune']} frames),"
        f" where the setting was chosen.",
        f"- command: `{command}` ({seconds:.0f} s for {frames['tune'] + frames['report']}"
        f" frames, ONNX Runtime provider {options.provider!r}; the time depends on the machine"
        " and on the mask cache, `--cache`, the counts on neither)\n"
        f"- model: `{info.path.name}` ({info.sha256[:12]}), sha256 `{info.sha256}`\n"
        f"- truth: a centre-line pixel is a hazard when another branch is within"
        f" D = {options.clearance} px, when it is in a true junction's 31 px box or when two"
        f" branches cover it (`quality.ground_truth`); centre line and junctions under leaves"
        f" are left out\n"
        f"- matching: a safe pixel is kept with a refined-mask pixel within {KEEP_RADIUS} px;"
        f" a hazard pixel leaks when the refined mask covers it; a junction point"
        f" (`junction_points`) matches a true junction within {JUNCTION_RADIUS:g} px (true"
        f" junctions within {JUNCTION_RADIUS:g} px of each other count as one,"
        " `quality.distinct_junctions`)",
        "## Result",
        f"Chosen on the tune seeds (the highest pooled safe retention − {weight:g} × hazard"
        f" leakage): **{chosen}**. On the report seeds it keeps {fmt(best['safe_retention'])}"
        f" of the true safe centre line and leaks {fmt(best['hazard_leakage'])} of the hazard"
        f" centre line (the paper's columns: {fmt(paper['safe_retention'])} and"
        f" {fmt(paper['hazard_leakage'])}); junction precision"
        f" {fmt(best['junction_precision'])}, recall {fmt(best['junction_recall'])}. The"
        f" network alone finds {fmt(paper['network_recall'])} of the safe centre line (the cap"
        f" on safe retention) at IoU {fmt(paper['iou'])}. Its score on the report seeds is"
        f" {fmt(scores[chosen])}; the highest there is {fmt(scores[top])} ({top}). Against"
        f" the default filter its score differs by {signed(vs_default['difference'])}"
        f" (95 % interval {signed(vs_default['difference_low'])} to"
        f' {signed(vs_default["difference_high"])}, "How sure" below); on the tune seeds,'
        f" {signed(tuned['difference'])} ({signed(tuned['difference_low'])} to"
        f" {signed(tuned['difference_high'])}).",
        f"The product's default filter ({DEFAULT}) keeps {fmt(default['safe_retention'])} and"
        f" leaks {fmt(default['hazard_leakage'])} on the report seeds (score"
        f" {fmt(scores[DEFAULT])}); junction precision {fmt(default['junction_precision'])},"
        f" recall {fmt(default['junction_recall'])}. On the true masks themselves it reaches"
        f" junction precision {fmt(cap['junction_precision'])} and recall"
        f" {fmt(cap['junction_recall'])}: the cap the junction matching sets on any network.",
        scale_section(*scaled, kinds, weight, networks),
        "## Pooled over every scene type\n\n" + settings_table(report, kinds, chosen, weight),
        sureness_section(sure, weight),
        *([versus] if versus else []),
        junction_section(report, caps, kinds),
        losses_section(report, caps, kinds),
        "## The options, before and after\n\nMedial clearance at fixed sizes without"
        f" options ({BASE}) and the same with stage 2's hole filling (`max_hole_area`), medial"
        " clearance's width-adaptive buffers (`spur_width_percent`, `clearance_width_percent`,"
        " `junction_width_percent`), junction merging (`junction_merge_percent`) and folds"
        f" (`clearance_fold_percent`; `docs/clearance.md`), on the report seeds; {DEFAULT} is"
        " the product's default.\n\n"
        + settings_table(report, kinds, chosen, weight, [BASE, *(f"{BASE}, {o}" for o in OPTIONS)]),
        "## The network alone\n\nThe same under every setting.\n\n" + network_table(report, kinds),
        "## The filter on the true masks\n\nThe visible true mask in place of the network's, on"
        " the report seeds: the junction matching's own cap (a shallow fork's skeleton junction"
        " lies where the branches' medial axes meet, often more than"
        f" {JUNCTION_RADIUS:g} px from the fork point; a crossing's skeleton has two junctions"
        " unless they are merged).\n\n" + settings_table(caps, kinds, "", weight, CAPPED),
        "## Figures\n\nThe first report seed of every scene type: the RGB frame; the network's"
        " mask against the truth; the refined mask (light grey; the rest of the network's mask"
        " dark grey) of the paper's columns and of the chosen setting, with the true centre"
        " line coloured by outcome.\n\n"
        f"![Frames with leaves]({FIGURES['leaves']})\n\n![Clean frames]({FIGURES['clean']})",
        "## Per scene type",
        *(f"### {kind}\n\n" + settings_table(report, [kind], chosen, weight) for kind in kinds),
        "## Tune seeds (the choice)\n\n" + settings_table(tune, kinds, chosen, weight),
        "## Settings\n\nEvery setting also passes the paper's "
        + ", ".join(f"`{k}={v}`" for k, v in PAPER_PARAMS.items())
        + ".\n\n"
        + markdown_table(["setting", "parameters"], settings_rows),
    ]
    return "\n\n".join(sections) + "\n"


def spots(truth: Truth, pick: NDArray[np.bool_]) -> Mask:
    """The centre-line pixels ``pick`` selects, thickened to survive the figures' downscaling."""
    out = np.zeros(SHAPE, np.uint8)
    out[truth.ys[pick], truth.xs[pick]] = 1
    return cv2.dilate(out, np.ones((5, 5), np.uint8)) > 0


def agreement_image(example: Example) -> Image:
    """The network's mask against the visible true mask, leaves shown apart."""
    image = np.full((*SHAPE, 3), 25, np.uint8)
    network, truth = example.network, example.truth.mask
    for (_, colour), where in zip(
        AGREEMENT,
        (network & truth, network & ~truth, ~network & truth, example.hidden & ~network),
        strict=True,
    ):
        image[where] = colour
    return image


def outcome_image(example: Example, name: str) -> Image:
    """The network's mask (dark grey), the refined mask of setting ``name`` (light grey) and the
    true centre line coloured by outcome."""
    refined = example.refined[name]
    image = np.full((*SHAPE, 3), 25, np.uint8)
    image[example.network] = (90, 90, 90)
    image[refined] = (175, 175, 175)
    classes = outcomes(example.truth, refined)
    for index, (_, colour) in enumerate(OUTCOMES):
        image[spots(example.truth, classes == index)] = colour
    return image


def label(image: Image, words: str) -> None:
    """White words on a black box in the top left corner."""
    (width, height), _ = cv2.getTextSize(words, cv2.FONT_HERSHEY_SIMPLEX, 0.55, 1)
    cv2.rectangle(image, (0, 0), (width + 12, height + 12), (0, 0, 0), -1)
    cv2.putText(image, words, (6, height + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1)


def legend(width: int) -> Image:
    """A strip with the colours of the network and outcome tiles."""
    strip = np.full((64, width, 3), 255, np.uint8)
    for row, entries in enumerate((AGREEMENT, OUTCOMES)):
        for i, (name, colour) in enumerate(entries):
            x, y = 12 + 300 * i, 22 + 30 * row
            cv2.rectangle(strip, (x, y - 12), (x + 24, y + 4), colour, -1)
            cv2.rectangle(strip, (x, y - 12), (x + 24, y + 4), (0, 0, 0), 1)
            cv2.putText(strip, name, (x + 32, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    return strip


def figure(examples: Sequence[Example], version: str, chosen: str, path: Path) -> None:
    """One row per scene type (its first report seed, ``version``): RGB, network against
    truth, the paper's refined mask, the chosen setting's; column titles and a legend."""
    titles = (f"RGB ({version})", "network mask vs truth", PAPER, chosen)
    header = np.full((30, TILE[0] * len(titles), 3), 255, np.uint8)
    for i, title in enumerate(titles):
        cv2.putText(
            header, title, (8 + TILE[0] * i, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1
        )
    rows = [header]
    for example in (e for e in examples if e.version == version):
        images = (
            example.rgb,
            agreement_image(example),
            outcome_image(example, PAPER),
            outcome_image(example, chosen),
        )
        tiles = [cv2.resize(image, TILE, interpolation=cv2.INTER_AREA) for image in images]
        label(tiles[0], example.kind)
        rows.append(np.hstack(tiles))
    rows.append(legend(header.shape[1]))
    path.parent.mkdir(parents=True, exist_ok=True)
    rgb = np.vstack(rows)
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seeds", type=int, default=6, help="report seeds per scene type: 0..N-1 (default 6)"
    )
    parser.add_argument(
        "--tune-seeds",
        type=int,
        default=3,
        help=f"tune seeds per scene type, {TUNE_OFFSET}..{TUNE_OFFSET}+N-1 (default 3)",
    )
    parser.add_argument(
        "--kinds",
        nargs="+",
        choices=KINDS,
        default=list(KINDS),
        metavar="KIND",
        help="scene types (default all): " + ", ".join(KINDS),
    )
    parser.add_argument(
        "--clearance", type=int, default=30, help="D of the ground truth, px (default 30)"
    )
    parser.add_argument(
        "--leakage-weight",
        type=float,
        default=1.0,
        help="the chosen setting has the highest safe retention less this times hazard leakage "
        "on the tune seeds (default 1: Youden's J)",
    )
    parser.add_argument("--model", type=Path, default=None, help="default: the shipped model")
    parser.add_argument(
        "--input-scale",
        type=input_scale_arg,
        default=DEFAULT_INPUT_SCALE,
        metavar="FACTOR[,FACTOR...]",
        help="the network's input scale under every setting (default: the pipeline's, "
        f"{DEFAULT_INPUT_SCALE:g})",
    )
    for flag, scales, text, none in (
        (
            "--input-scales",
            INPUT_SCALES,
            "input scales compared under the default filter, each one factor or several whose "
            "logits are averaged",
            "only --input-scale",
        ),
        (
            "--mirrored",
            MIRRORED,
            "input scales also compared with the logits of the frame's mirror image averaged in",
            "no mirroring",
        ),
    ):
        parser.add_argument(
            flag,
            type=input_scale_arg,
            nargs="*",
            default=list(scales),
            metavar="FACTOR[,FACTOR...]",
            help=f"{text} (default: {' '.join(scale_text(s) for s in scales)}; none: {none})",
        )
    parser.add_argument("--provider", default="cpu", help="ONNX Runtime provider (default cpu)")
    parser.add_argument("--threads", type=int, default=None, help="network and filter threads")
    parser.add_argument("--out", type=Path, default=Path("bench-results"), help="JSON folder")
    parser.add_argument(
        "--figures", type=Path, default=Path("docs"), help="report and figures folder"
    )
    parser.add_argument(
        "--cache",
        type=Path,
        default=Path("bench-results/e2e-masks"),
        help="folder of the network's masks, reused by later runs (default "
        "bench-results/e2e-masks)",
    )
    parser.add_argument(
        "--no-cache", action="store_true", help="run the network on every frame, store nothing"
    )
    parser.add_argument(
        "--against",
        type=Path,
        default=None,
        metavar="JSON",
        help="an earlier run's e2e_quality.json over the same scenes (e.g. another model): "
        "report every setting's difference from it with a paired interval",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    options = parser.parse_args(argv)
    if options.seeds < 1 or options.tune_seeds < 1:
        parser.error("--seeds and --tune-seeds must be at least 1")
    if options.seeds > TUNE_OFFSET:
        parser.error(f"--seeds must be at most {TUNE_OFFSET}, below the tune seeds")
    options.kinds = [kind for kind in KINDS if kind in options.kinds]
    options.model = options.model or default_model_path()
    command = shlex.join(
        ["python", "benches/e2e_quality.py", *(sys.argv[1:] if argv is None else argv)]
    )
    started = time.perf_counter()
    try:
        other = None if options.against is None else read_run(options.against, options)
    except ValueError as exc:
        parser.error(str(exc))
    info = read_model_info(options.model)
    root = None if options.no_cache else options.cache
    # Each network once, the tables' own first.
    scales = dict.fromkeys([options.input_scale, *options.input_scales])
    variants = [(s, False) for s in scales] + [(s, True) for s in dict.fromkeys(options.mirrored)]
    networks = [
        Network(
            Pipeline(
                options.model,
                provider=options.provider,
                threads=options.threads,
                input_scale=s,
                mirror=mirror,
            ),
            cache_folder(root, info, options.provider, s, mirror),
        )
        for s, mirror in variants
    ]
    tune_seeds = range(TUNE_OFFSET, TUNE_OFFSET + options.tune_seeds)
    tune, _, tune_scaled, _ = evaluate(networks, options.kinds, tune_seeds, options, "tune")
    chosen = choose(tune, options.kinds, options.leakage_weight)
    log(f"chosen on the tune seeds: {chosen}")
    report, caps, report_scaled, examples = evaluate(
        networks, options.kinds, range(options.seeds), options, "report", keep=(PAPER, chosen)
    )
    weight = options.leakage_weight
    compared = [DEFAULT, *(n for n in SETTINGS if n != DEFAULT)]
    sure = {
        "settings": intervals(report, compared, options.kinds, weight),
        "tune": intervals(tune, compared, options.kinds, weight),
        "input_scales": intervals(
            report_scaled, [network.name for network in networks], options.kinds, weight
        ),
    }
    versus: dict[str, Any] = {}
    versus_section = ""
    if other is not None:
        theirs, their_tallies = other
        versus = {
            "run": str(options.against),
            "model": theirs["model"],
            **against({"tune": tune, "report": report}, their_tallies, options.kinds, weight),
        }
        versus_section = against_section(
            versus,
            theirs["options"].get("input_scale"),
            report,
            their_tallies["report"],
            options.kinds,
        )
    seconds = time.perf_counter() - started
    markdown = write_report(
        tune,
        report,
        caps,
        (tune_scaled, report_scaled),
        chosen,
        sure,
        options,
        info,
        command,
        seconds,
        networks,
        versus_section,
    )
    options.figures.mkdir(parents=True, exist_ok=True)
    (options.figures / "e2e-quality.md").write_text(markdown)
    for version, name in FIGURES.items():
        figure(examples, version, chosen, options.figures / name)
    payload = {
        "command": command,
        "seconds": seconds,
        "options": {k: str(v) if isinstance(v, Path) else v for k, v in vars(options).items()},
        "model": info.as_dict(),
        "providers": networks[0].pipeline.providers,
        "versions": library_versions(),
        "settings": SETTINGS,
        "chosen": chosen,
        "intervals": sure,
        **({"against": versus} if versus else {}),
        "tallies": [
            {"seeds": label, "setting": name, "scene_type": kind, "version": version, **c.as_json()}
            for label, tallies in (("tune", tune), ("report", report))
            for (name, kind, version), c in tallies.items()
        ],
        "true_masks": [
            {"setting": name, "scene_type": kind, "version": version, **c.as_json()}
            for (name, kind, version), c in caps.items()
        ],
        "input_scales": [
            {"seeds": label, "network": name, "scene_type": kind, "version": version, **c.as_json()}
            for label, tallies in (("tune", tune_scaled), ("report", report_scaled))
            for (name, kind, version), c in tallies.items()
        ],
    }
    options.out.mkdir(parents=True, exist_ok=True)
    (options.out / "e2e_quality.json").write_text(json.dumps(payload, indent=2) + "\n")
    print(markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
