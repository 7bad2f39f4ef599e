"""Procedural branch scenes with exact masks (``branchseg synth``).

Each scene is a background (sky, foliage, ground or a mix, plus a far-away tree layer), one to a
few trees drawn as recursive tapering, curving, bifurcating tubes with bark texture and
cylindrical (Lambertian) shading, leaves and foliage clumps in front of them as occluders, a few
background distractors (cables, grass blades) and a camera model (lighting colour, vignetting,
defocus or motion blur, sensor noise). The mask is exact: 1 where a branch is the front-most
surface, 0 elsewhere.

Three *domains* choose the styles, so that a held-out split tests generalization rather than
memory of one look:

- ``train``: brown/grey/dark bark with furrows, green foliage, blue or overcast sky, grass and
  soil, daylight from above.
- ``heldout``: birch-white, mossy green and reddish lenticel bark, autumn or dusk colours, snow,
  pavement and brick backgrounds, warm low sun or dim overcast light.
- ``randomized``: domain randomization for training. Every colour (bark, foliage, sky, ground,
  light tint) is drawn afresh per scene from the whole colour space, with the ``train``
  textures plus generic ones (plain noise bark, blocky man-made surfaces), and any sun
  elevation. It uses none of ``heldout``'s textures (lenticels, moss, brick, pavement, snow), so
  a model trained on it and tested on ``heldout`` still meets those for the first time.
- ``varied``: ``randomized`` with a random tone curve on each tree's bark, so that a bark can be
  nearly all its light colour with a few dark marks, or the reverse, rather than always a
  half-and-half mix of the two. Still none of ``heldout``'s textures.
- ``camouflage``: ``varied``, but half of the trees take their bark colours from the background
  behind them (its darkest and lightest tenth), so that colour alone cannot tell branch from
  background and only shape, shading and texture can: a pale trunk against a pale sky, a
  red-brown limb against a red-brown wall.

Every image is a pure function of ``(seed, domain, index)``, so any subset can be regenerated
independently and in parallel.
"""

from __future__ import annotations

import argparse
import colorsys
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from branchseg.data.folder import write_sample

__all__ = ["DOMAINS", "SceneConfig", "build_parser", "contact_sheet", "generate", "main"]

DOMAINS: tuple[str, ...] = ("train", "heldout", "randomized", "varied", "camouflage", "photo")
# The domains that draw every colour afresh per scene, and those that tone-map their bark.
_RANDOM_COLOURS = ("randomized", "varied", "camouflage")
_TONED = ("varied", "camouflage")
_DOMAIN_ID = {name: i for i, name in enumerate(DOMAINS)}

# RGB in 0..1. Bark base colours: (dark furrow colour, light ridge colour).
_BARK = {
    "train": [
        ((0.16, 0.11, 0.07), (0.45, 0.34, 0.24)),  # brown oak-like
        ((0.20, 0.19, 0.18), (0.52, 0.50, 0.47)),  # grey beech-like
        ((0.10, 0.08, 0.06), (0.30, 0.24, 0.18)),  # dark, wet
        ((0.25, 0.18, 0.12), (0.60, 0.48, 0.36)),  # light brown
        ((0.14, 0.13, 0.10), (0.40, 0.38, 0.30)),  # olive grey
    ],
    "heldout": [
        ((0.30, 0.30, 0.28), (0.88, 0.87, 0.82)),  # birch white (dark lenticels)
        ((0.12, 0.18, 0.08), (0.38, 0.46, 0.24)),  # mossy green
        ((0.22, 0.09, 0.07), (0.55, 0.28, 0.22)),  # reddish cherry
    ],
}
# Foliage colour ranges (RGB low, RGB high).
_FOLIAGE = {
    "train": [((0.05, 0.15, 0.03), (0.35, 0.60, 0.20)), ((0.10, 0.20, 0.08), (0.40, 0.55, 0.30))],
    "heldout": [((0.35, 0.12, 0.02), (0.90, 0.55, 0.10)), ((0.30, 0.28, 0.05), (0.85, 0.75, 0.20))],
}
_SKY = {
    # (horizon colour, zenith colour)
    "train": [((0.75, 0.85, 0.95), (0.25, 0.50, 0.85)), ((0.80, 0.82, 0.85), (0.55, 0.58, 0.62))],
    "heldout": [((0.95, 0.65, 0.40), (0.35, 0.25, 0.50)), ((0.62, 0.64, 0.66), (0.40, 0.42, 0.45))],
}
_GROUND = {
    "train": ["grass", "soil"],
    "heldout": ["snow", "pavement", "brick"],
    "randomized": ["grass", "soil", "blocks"],
}
_GROUND["varied"] = _GROUND["camouflage"] = _GROUND["randomized"]
_GROUND_COLOURS = {
    "grass": ((0.10, 0.25, 0.05), (0.35, 0.55, 0.15)),
    "soil": ((0.20, 0.14, 0.08), (0.45, 0.35, 0.22)),
    "snow": ((0.80, 0.82, 0.86), (0.97, 0.97, 1.00)),
    "pavement": ((0.30, 0.30, 0.32), (0.55, 0.55, 0.56)),
    "brick": ((0.40, 0.15, 0.10), (0.65, 0.32, 0.22)),
}
# Light: (elevation range in degrees, intensity range, colour tint RGB).
_LIGHT = {
    "train": [
        ((35.0, 80.0), (0.85, 1.25), (1.00, 1.00, 1.00)),
        ((50.0, 90.0), (0.7, 1.0), (0.95, 0.97, 1.0)),
    ],
    "heldout": [
        ((5.0, 25.0), (0.9, 1.2), (1.00, 0.82, 0.62)),
        ((60.0, 90.0), (0.45, 0.65), (0.90, 0.93, 1.0)),
    ],
}


@dataclass(frozen=True)
class SceneConfig:
    """Size and density knobs of a scene (the domain chooses the styles).

    Attributes
    ----------
    width, height
        Image size in pixels.
    trees
        Inclusive range of the number of trees (root branches) per scene.
    depth
        Inclusive range of the recursion depth of each tree.
    leaves
        Inclusive range of the number of occluding leaf clumps.
    companions
        Chance per tree that its limbs get companions: limbs running beside them a few pixels
        off, as trained orchard shoots, stacked boughs and forked stems do. 0 leaves the scene
        exactly as without the knob.
    """

    width: int = 512
    height: int = 384
    trees: tuple[int, int] = (1, 4)
    depth: tuple[int, int] = (2, 5)
    leaves: tuple[int, int] = (0, 12)
    companions: float = 0.0

    def __post_init__(self) -> None:
        if self.width < 32 or self.height < 32:
            raise ValueError(f"image size must be at least 32x32, got {self.width}x{self.height}")
        for name in ("trees", "depth", "leaves"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"{name} must be a range 0 <= low <= high, got {(lo, hi)}")
        if not 0.0 <= self.companions <= 1.0:
            raise ValueError(f"companions must be a chance in 0..1, got {self.companions}")


# --------------------------------------------------------------------------- noise and textures


def _noise(rng: np.random.Generator, h: int, w: int, cells: float, octaves: int = 4) -> np.ndarray:
    """Fractal value noise in [0, 1], ``cells`` random values across the longer side at octave 0."""
    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    side = max(h, w)
    for o in range(octaves):
        n = max(2, int(cells * 2**o))
        gh, gw = max(2, math.ceil(n * h / side) + 1), max(2, math.ceil(n * w / side) + 1)
        grid = rng.random((gh, gw), dtype=np.float32)
        out += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.5
    out /= total
    lo, hi = float(out.min()), float(out.max())
    return (out - lo) / max(hi - lo, 1e-6)


def _lerp(a: np.ndarray, lo: tuple[float, ...], hi: tuple[float, ...]) -> np.ndarray:
    """Colour image from a [0, 1] map: ``lo + a * (hi - lo)`` per RGB channel."""
    lo_a, hi_a = np.asarray(lo, np.float32), np.asarray(hi, np.float32)
    return lo_a + a[..., None] * (hi_a - lo_a)


def _jitter(
    rng: np.random.Generator, colour: tuple[float, ...], amount: float
) -> tuple[float, ...]:
    """Colour scaled by a random brightness and shifted per channel (keeps styles varied)."""
    c = np.asarray(colour) * rng.uniform(1 - amount, 1 + amount)
    c = c + rng.uniform(-amount / 3, amount / 3, 3)
    return tuple(float(v) for v in np.clip(c, 0.0, 1.0))


def _random_pair(rng: np.random.Generator) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """A (dark, light) RGB pair of nearby hues, anywhere in the colour space."""
    hue, sat = rng.random(), rng.uniform(0.0, 0.9) ** 1.5
    value = rng.uniform(0.15, 1.0)
    dark = colorsys.hsv_to_rgb(hue, sat, value * rng.uniform(0.2, 0.7))
    light = colorsys.hsv_to_rgb((hue + rng.normal(0, 0.04)) % 1.0, sat * rng.uniform(0.6, 1), value)
    return tuple(dark), tuple(light)


def _pick(
    rng: np.random.Generator, table: dict[str, list], domain: str
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """A colour pair from ``table[domain]``; the random-colour domains draw a fresh one."""
    if domain in _RANDOM_COLOURS:
        return _random_pair(rng)
    options = table[domain]
    return options[int(rng.integers(len(options)))]


def _bark_tile(rng: np.random.Generator, domain: str, style: int) -> np.ndarray:
    """A (256, 64) bark texture in [0, 1], rows along the branch, columns across it."""
    h, w = 256, 64
    if domain in _RANDOM_COLOURS and style >= 2:
        # Smooth or blotchy bark: isotropic noise at a random scale, no furrows.
        tex = _noise(rng, h, w, rng.uniform(3, 30), int(rng.integers(2, 5)))
    elif domain != "heldout":
        # Longitudinal furrows: noise stretched along the branch, plus fine grain.
        ridges = cv2.resize(
            rng.random((16, 24), dtype=np.float32), (w, h), interpolation=cv2.INTER_CUBIC
        )
        grain = _noise(rng, h, w, 24, 2)
        tex = 0.7 * ridges + 0.3 * grain
        if style % 2:  # plated bark: break the furrows into cells
            tex = tex * (0.6 + 0.4 * _noise(rng, h, w, 8, 2))
    else:
        # Smooth bark with short dark lenticels across the branch.
        tex = 0.75 + 0.25 * _noise(rng, h, w, 6, 3)
        for _ in range(int(rng.integers(25, 60))):
            y, x = int(rng.integers(0, h)), int(rng.integers(0, w))
            ln, th = int(rng.integers(4, 20)), int(rng.integers(1, 3))
            cv2.line(tex, (x - ln // 2, y), (x + ln // 2, y), float(rng.uniform(0.0, 0.3)), th)
        if style == 1:  # moss patches
            tex = np.minimum(tex, 0.5 + 0.5 * _noise(rng, h, w, 5, 3))
    lo, hi = float(tex.min()), float(tex.max())
    tex = (tex - lo) / max(hi - lo, 1e-6)
    if domain in _TONED:
        # A gamma from 1/4 to 4: bark mostly light, mostly dark, or anything between.
        tex = tex ** math.exp(rng.uniform(-math.log(4), math.log(4)))
    return tex.astype(np.float32)


# --------------------------------------------------------------------------- backgrounds


def _sky(rng: np.random.Generator, h: int, w: int, domain: str) -> np.ndarray:
    horizon, zenith = _pick(rng, _SKY, domain)
    horizon, zenith = _jitter(rng, horizon, 0.1), _jitter(rng, zenith, 0.1)
    t = np.linspace(1.0, 0.0, h, dtype=np.float32)[:, None] * np.ones((1, w), np.float32)
    img = _lerp(t ** rng.uniform(0.6, 1.5), horizon, zenith)
    clouds = _noise(rng, h, w, rng.uniform(2, 5), 5)
    cover = rng.uniform(0.0, 0.8)
    alpha = np.clip((clouds - (1 - cover)) * 3, 0, 1)[..., None] * rng.uniform(0.5, 1.0)
    cloud_col = np.asarray(_jitter(rng, (0.92, 0.92, 0.94), 0.1), np.float32)
    return img * (1 - alpha) + cloud_col * alpha


def _foliage(rng: np.random.Generator, h: int, w: int, domain: str) -> np.ndarray:
    lo, hi = _pick(rng, _FOLIAGE, domain)
    base = _noise(rng, h, w, rng.uniform(4, 16), 5)
    img = _lerp(base, _jitter(rng, lo, 0.2), _jitter(rng, hi, 0.2))
    # Blurred leaf speckle: the out-of-focus canopy behind the subject.
    speck = (rng.random((h // 4 + 1, w // 4 + 1), dtype=np.float32) > 0.6).astype(np.float32)
    speck = cv2.resize(speck, (w, h), interpolation=cv2.INTER_LINEAR)[:h, :w]
    speck = cv2.GaussianBlur(speck, (0, 0), rng.uniform(1.0, 4.0))
    return np.clip(img * (0.7 + 0.5 * speck[..., None]), 0, 1)


def _ground(rng: np.random.Generator, h: int, w: int, domain: str) -> np.ndarray:
    kind = _GROUND[domain][int(rng.integers(len(_GROUND[domain])))]
    lo, hi = _random_pair(rng) if domain in _RANDOM_COLOURS else _GROUND_COLOURS[kind]
    lo, hi = _jitter(rng, lo, 0.15), _jitter(rng, hi, 0.15)
    if kind == "blocks":
        # Man-made surfaces: overlapping flat rectangles (walls, windows, signs, vehicles).
        tex = 0.8 * _noise(rng, h, w, rng.uniform(2, 20), 2)
        for _ in range(int(rng.integers(5, 40))):
            x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
            bw, bh = (int(rng.integers(4, max(5, s // 3))) for s in (w, h))
            tex[y0 : y0 + bh, x0 : x0 + bw] = rng.random()
        return _lerp(tex.astype(np.float32), lo, hi)
    if kind == "brick":
        bh = int(rng.integers(10, 30))
        bw = bh * int(rng.integers(2, 4))
        tex = 0.6 + 0.4 * _noise(rng, h, w, 30, 2)
        mortar = np.zeros((h, w), np.float32)
        for y in range(0, h, bh):
            mortar[y : y + 2] = 1
            off = (y // bh % 2) * bw // 2
            for x in range(off, w, bw):
                mortar[y : y + bh, x : x + 2] = 1
        tex = np.where(mortar > 0, 0.95, tex * 0.8)
        return _lerp(tex.astype(np.float32), lo, hi)
    if kind == "pavement":
        tex = 0.5 * _noise(rng, h, w, 40, 2) + 0.5 * _noise(rng, h, w, 4, 3)
        return _lerp(tex, lo, hi)
    cells = {"grass": 60, "soil": 20, "snow": 10}[kind]
    tex = _noise(rng, h, w, cells, 3)
    if kind == "grass":
        tex = cv2.resize(cv2.resize(tex, (w, max(2, h // 3))), (w, h))  # blades: vertical streaks
    return _lerp(tex, lo, hi)


def _background(rng: np.random.Generator, h: int, w: int, domain: str) -> np.ndarray:
    layout = rng.choice(["sky", "foliage", "ground", "sky_foliage", "sky_ground", "foliage_ground"])
    layers = {"sky": _sky, "foliage": _foliage, "ground": _ground}
    parts = str(layout).split("_")
    img = layers[parts[0]](rng, h, w, domain)
    if len(parts) == 2:
        lower = layers[parts[1]](rng, h, w, domain)
        # An irregular horizon between the upper and lower layer.
        y0 = rng.uniform(0.3, 0.8) * h
        wave = (_noise(rng, 1, w, rng.uniform(2, 8), 3)[0] - 0.5) * rng.uniform(0, 0.3) * h
        ys = np.arange(h, dtype=np.float32)[:, None]
        alpha = np.clip((ys - (y0 + wave[None, :])) / rng.uniform(1, 6), 0, 1)[..., None]
        img = img * (1 - alpha) + lower * alpha
    if domain != "train" and rng.random() < 0.25:  # a building facade in the distance
        x0, x1 = sorted(rng.integers(0, w, 2))
        y0 = int(rng.integers(0, h // 2))
        wall = _ground(rng, h, w, domain)
        img[y0:, x0:x1] = wall[y0:, x0:x1]
    return img.astype(np.float32)


# --------------------------------------------------------------------------- trees


@dataclass
class _Branch:
    points: np.ndarray  # (n, 2) float32, x/y
    radii: np.ndarray  # (n,) float32, half widths in pixels
    depth: int


def _grow(
    rng: np.random.Generator,
    start: np.ndarray,
    angle: float,
    radius: float,
    length: float,
    depth: int,
    out: list[_Branch],
    curl: float,
) -> None:
    """Append one branch and, recursively, its children to ``out``."""
    step = max(2.0, radius * 0.8)
    n = max(3, int(length / step))
    pts = np.empty((n, 2), np.float32)
    pts[0] = start
    # Thick limbs bend gently, twigs wander: the turning noise falls with the radius.
    curl = curl * min(1.0, 4.0 / max(radius, 1.0))
    turn = rng.normal(0, curl)
    a = angle
    for i in range(1, n):
        turn = 0.8 * turn + rng.normal(0, curl)
        a += turn * step / 40.0
        pts[i] = pts[i - 1] + step * np.array([math.cos(a), math.sin(a)], np.float32)
    taper = rng.uniform(0.45, 0.8)
    radii = np.linspace(radius, radius * taper, n, dtype=np.float32)
    out.append(_Branch(pts, radii, depth))
    if depth <= 0 or radius * taper < 0.8:
        return
    # Children leave from the upper part of this branch; the last one continues the tip.
    count = int(rng.integers(1, 4))
    for c in range(count):
        at = n - 1 if c == 0 else int(rng.integers(n // 3, n))
        r_here = float(radii[at])
        ratio = rng.uniform(0.55, 0.85) if c == 0 else rng.uniform(0.35, 0.7)
        seg = pts[min(at, n - 1)] - pts[max(at - 1, 0)]
        base = math.atan2(float(seg[1]), float(seg[0]))
        spread = rng.uniform(0.2, 0.6) if c == 0 else rng.uniform(0.4, 1.1)
        child_angle = base + spread * rng.choice([-1.0, 1.0])
        _grow(
            rng,
            pts[at].copy(),
            child_angle,
            r_here * ratio,
            length * rng.uniform(0.5, 0.9),
            depth - 1,
            out,
            curl,
        )


def _tree(rng: np.random.Generator, h: int, w: int, depth: int) -> list[_Branch]:
    """A tree entering the frame from a border (close range: the trunk is often out of view)."""
    side = rng.choice(["bottom", "left", "right", "top"], p=[0.45, 0.2, 0.2, 0.15])
    inward = {"bottom": -math.pi / 2, "top": math.pi / 2, "left": 0.0, "right": math.pi}[str(side)]
    if side in ("bottom", "top"):
        start = np.array([rng.uniform(0, w), h + 5 if side == "bottom" else -5], np.float32)
    else:
        start = np.array([-5 if side == "left" else w + 5, rng.uniform(0, h)], np.float32)
    scale = min(h, w)
    radius = scale * rng.uniform(0.012, 0.07)
    length = scale * rng.uniform(0.35, 0.8)
    branches: list[_Branch] = []
    _grow(
        rng,
        start,
        inward + rng.normal(0, 0.35),
        radius,
        length,
        depth,
        branches,
        rng.uniform(0.05, 0.5),
    )
    return branches


def _companion(rng: np.random.Generator, br: _Branch) -> _Branch | None:
    """A limb beside part of ``br``, its edge 0 to about two widths from ``br``'s and the gap
    narrowing or widening along it: the narrow background a network tends to fill. Half of
    them fork from ``br``, the rest run free (their ends hidden or out of frame)."""
    n = len(br.points)
    if n < 6:
        return None
    i0 = int(rng.integers(0, n // 2))
    i1 = int(rng.integers(i0 + max(4, (n - i0) // 2), n + 1))
    pts, radii = br.points[i0:i1].astype(np.float64), br.radii[i0:i1].astype(np.float64)
    tangent = np.gradient(pts, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-6)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1) * rng.choice([-1.0, 1.0])
    own = radii * rng.uniform(0.5, 1.2)
    # Log-uniform gaps from under a pixel (touching) to twice the pair's width.
    widest = max(2.0, 2.0 * float(radii[0] + own[0]))
    gap0 = math.exp(rng.uniform(math.log(0.5), math.log(widest)))
    gap = np.linspace(gap0, gap0 * rng.uniform(0.3, 3.0), len(pts))
    offset = radii + own + gap
    if rng.random() < 0.5:  # a fork: it leaves br's centre line and then runs beside it
        ramp = np.clip(np.linspace(0.0, 4.0, len(pts)), 0.0, 1.0)
        offset *= ramp * ramp * (3 - 2 * ramp)
    shifted = pts + normal * offset[:, None]
    return _Branch(shifted.astype(np.float32), own.astype(np.float32), br.depth)


def with_companions(
    rng: np.random.Generator, branches: list[_Branch], chance: float
) -> list[_Branch]:
    """``branches`` and, with ``chance``, companions of one to three of its thicker limbs.

    With ``chance`` 0 nothing is drawn, so scenes stay what they were without the knob. The
    draws come from a child of ``rng``: in the procedural domains the rest of the scene is the
    same with or without them (``photo`` places its negatives around the branches)."""
    if chance <= 0.0:
        return branches
    sub = rng.spawn(1)[0]
    if sub.random() >= chance:
        return branches
    thick = [b for b in branches if float(b.radii[0]) >= 1.5]
    if not thick:
        return branches
    weights = np.array([float(b.radii[0]) for b in thick])
    picks = sub.choice(
        len(thick),
        size=min(len(thick), int(sub.integers(1, 4))),
        replace=False,
        p=weights / weights.sum(),
    )
    extra = [c for i in picks if (c := _companion(sub, thick[int(i)])) is not None]
    return branches + extra


def _colours_behind(
    rng: np.random.Generator, img: np.ndarray, branches: list[_Branch]
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """A (dark, light) pair: the mean colours of the darkest and lightest tenth of the image
    inside the trees' bounding box, jittered a little."""
    h, w = img.shape[:2]
    pts = np.concatenate([b.points for b in branches])
    x0, y0 = np.clip(np.floor(pts.min(axis=0)).astype(int), 0, [w - 1, h - 1])
    x1, y1 = np.clip(np.ceil(pts.max(axis=0)).astype(int) + 1, [x0 + 1, y0 + 1], [w, h])
    behind = img[y0:y1, x0:x1].reshape(-1, 3)
    order = np.argsort(behind @ np.array([0.299, 0.587, 0.114], np.float32))
    tenth = max(1, order.size // 10)
    dark, light = behind[order[:tenth]].mean(axis=0), behind[order[-tenth:]].mean(axis=0)
    return _jitter(rng, tuple(dark), 0.1), _jitter(rng, tuple(light), 0.1)


def _render_branch(
    img: np.ndarray,
    mask: np.ndarray,
    br: _Branch,
    bark: np.ndarray,
    colours: tuple[tuple[float, ...], tuple[float, ...]],
    light: tuple[np.ndarray, float, np.ndarray],
    ambient: float,
) -> None:
    """Draw one tapered tube with bark and cylindrical shading into ``img`` and ``mask``."""
    h, w = mask.shape
    pts, radii = br.points, br.radii
    tangent = np.gradient(pts, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-6)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    left, right = pts + normal * radii[:, None], pts - normal * radii[:, None]
    pad = float(radii.max()) + 3
    x0 = max(int(np.floor(min(left[:, 0].min(), right[:, 0].min()) - pad)), 0)
    y0 = max(int(np.floor(min(left[:, 1].min(), right[:, 1].min()) - pad)), 0)
    x1 = min(int(np.ceil(max(left[:, 0].max(), right[:, 0].max()) + pad)), w)
    y1 = min(int(np.ceil(max(left[:, 1].max(), right[:, 1].max()) + pad)), h)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return
    off = np.array([x0, y0], np.float32)
    bw, bh = x1 - x0, y1 - y0
    shape = np.zeros((bh, bw), np.uint8)
    # Quads per segment rather than one polygon: a curling branch must not self-cancel.
    for i in range(len(pts) - 1):
        quad = np.stack([left[i], left[i + 1], right[i + 1], right[i]]) - off
        cv2.fillConvexPoly(shape, np.round(quad * 16).astype(np.int32), 1, cv2.LINE_8, 4)
    for i in range(len(pts)):
        c = np.round((pts[i] - off) * 16).astype(np.int32)
        cv2.circle(shape, (int(c[0]), int(c[1])), round(float(radii[i]) * 16), 1, -1, cv2.LINE_8, 4)
    half = np.zeros((bh, bw), np.uint8)  # the left half: gives the sign of the cross coordinate
    for i in range(len(pts) - 1):
        quad = np.stack([left[i], left[i + 1], pts[i + 1], pts[i]]) - off
        cv2.fillConvexPoly(half, np.round(quad * 16).astype(np.int32), 1, cv2.LINE_8, 4)
    # Distance to the centreline, with the nearest centreline sample's radius and arc length.
    centre = np.full((bh, bw), 255, np.uint8)
    rad_img = np.zeros((bh, bw), np.float32)
    arc_img = np.zeros((bh, bw), np.float32)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    for i in range(len(pts) - 1):
        p, q = (
            tuple(np.round(pts[i] - off).astype(int)),
            tuple(np.round(pts[i + 1] - off).astype(int)),
        )
        cv2.line(centre, p, q, 0, 1)
        cv2.line(rad_img, p, q, float(radii[i]), 1)
        cv2.line(arc_img, p, q, float(arc[i]), 1)
    dist, labels = cv2.distanceTransformWithLabels(
        centre, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    zeros = np.flatnonzero(centre.ravel() == 0)
    if zeros.size == 0:
        return
    # Labels number the zero pixels in scan order, starting at 1.
    nearest = zeros[np.clip(labels.ravel() - 1, 0, zeros.size - 1)]
    rad = rad_img.ravel()[nearest].reshape(bh, bw)
    s = arc_img.ravel()[nearest].reshape(bh, bw)
    u = np.clip(dist / np.maximum(rad, 0.5), 0.0, 1.0) * np.where(half > 0, 1.0, -1.0)
    # Lambertian shading of a cylinder: normal (u, sqrt(1 - u^2)) in the cross-section plane.
    light_dir, intensity, tint = light
    mean_t = tangent.mean(axis=0)
    mean_n = np.array([-mean_t[1], mean_t[0]])
    lateral = float(mean_n @ light_dir[:2])  # how much the light comes from the left side
    nz = np.sqrt(np.clip(1 - u * u, 0, 1))
    lambert = np.clip(u * lateral + nz * light_dir[2], 0, 1)
    shade = ambient + intensity * lambert
    tex = cv2.remap(
        bark,
        ((u + 1) * 0.5 * (bark.shape[1] - 1)).astype(np.float32),
        (s * (bark.shape[0] / max(8.0, 6 * float(radii[0])))).astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_WRAP,
    )
    colour = _lerp(tex, *colours) * shade[..., None] * tint
    sel = shape > 0
    # Soft 1-px edge on the image only; the mask stays binary (pixel centres inside the tube).
    alpha = cv2.GaussianBlur(shape.astype(np.float32), (3, 3), 0.5)[..., None]
    region = img[y0:y1, x0:x1]
    region[:] = region * (1 - alpha) + np.clip(colour, 0, 1) * alpha
    mask[y0:y1, x0:x1][sel] = 1


def _leaf_clump(
    rng: np.random.Generator, img: np.ndarray, mask: np.ndarray, domain: str, occlude: bool
) -> None:
    """Leaves (ellipses with a midrib) near a point; they hide branches behind them."""
    h, w = mask.shape
    lo, hi = _pick(rng, _FOLIAGE, domain)
    cx, cy = rng.uniform(0, w), rng.uniform(0, h)
    size = min(h, w) * rng.uniform(0.02, 0.07)
    spread = size * rng.uniform(1, 4)
    for _ in range(int(rng.integers(3, 20))):
        x, y = cx + rng.normal(0, spread), cy + rng.normal(0, spread)
        ax = (int(size * rng.uniform(0.6, 1.4)), int(size * rng.uniform(0.25, 0.55)))
        ang = rng.uniform(0, 180)
        col = np.asarray(
            _jitter(
                rng, tuple(np.asarray(lo) + rng.random() * (np.asarray(hi) - np.asarray(lo))), 0.2
            )
        )
        leaf = np.zeros((h, w), np.uint8)
        cv2.ellipse(leaf, (int(x), int(y)), ax, ang, 0, 360, 1, -1, cv2.LINE_AA)
        sel = leaf > 0
        if not sel.any():
            continue
        gloss = 0.8 + 0.4 * rng.random()
        img[sel] = np.clip(col * gloss, 0, 1)
        rib = (
            int(x - ax[0] * math.cos(math.radians(ang))),
            int(y - ax[0] * math.sin(math.radians(ang))),
        )
        rib2 = (
            int(x + ax[0] * math.cos(math.radians(ang))),
            int(y + ax[0] * math.sin(math.radians(ang))),
        )
        cv2.line(img, rib, rib2, tuple(float(v) for v in np.clip(col * 1.3, 0, 1)), 1, cv2.LINE_AA)
        if occlude:
            mask[sel] = 0


def _distractors(rng: np.random.Generator, img: np.ndarray, domain: str) -> None:
    """Thin non-branch structures: cables and grass blades (background in the mask)."""
    h, w = img.shape[:2]
    for _ in range(int(rng.integers(0, 3))):
        if rng.random() < 0.5:  # a sagging cable across the frame
            xs = np.linspace(-10, w + 10, 40)
            y0, sag = rng.uniform(0, h), rng.uniform(0, h * 0.2)
            ys = y0 + sag * (1 - ((xs - w / 2) / (w / 2)) ** 2) * rng.choice([-1, 1])
            pts = np.stack([xs, ys], 1).astype(np.int32)
            col = (0.05, 0.05, 0.05) if rng.random() < 0.7 else (0.8, 0.8, 0.8)
            cv2.polylines(img, [pts], False, col, int(rng.integers(1, 3)), cv2.LINE_AA)
        else:  # a tuft of grass blades from the bottom edge
            lo, hi = _GROUND_COLOURS["grass"]
            x = rng.uniform(0, w)
            for _ in range(int(rng.integers(5, 20))):
                x1 = x + rng.normal(0, 20)
                top = (int(x1 + rng.normal(0, 30)), int(h - rng.uniform(0.05, 0.3) * h))
                col = tuple(float(v) for v in _jitter(rng, hi if rng.random() < 0.5 else lo, 0.2))
                cv2.line(img, (int(x1), h), top, col, int(rng.integers(1, 3)), cv2.LINE_AA)


def motion_blur(rng: np.random.Generator, img: np.ndarray, longest: int) -> np.ndarray:
    """``img`` smeared along a random direction over 3 to ``longest - 1`` pixels."""
    k = int(rng.integers(3, longest))
    kernel = np.zeros((k, k), np.float32)
    kernel[k // 2, :] = 1.0 / k
    rot = cv2.getRotationMatrix2D(((k - 1) / 2, (k - 1) / 2), rng.uniform(0, 180), 1.0)
    kernel = cv2.warpAffine(kernel, rot, (k, k))
    return cv2.filter2D(img, -1, kernel / max(kernel.sum(), 1e-6))


def _camera(rng: np.random.Generator, img: np.ndarray, domain: str) -> np.ndarray:
    """Global light colour, vignetting, blur and noise."""
    h, w = img.shape[:2]
    gain = rng.uniform(0.75, 1.25) if domain == "train" else rng.uniform(0.6, 1.3)
    img = img * gain
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
    img = img * (1 - rng.uniform(0, 0.35) * r2 / 2)[..., None]
    blur = rng.random()
    if blur < 0.3:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 1.5))
    elif blur < 0.45:
        img = motion_blur(rng, img, 9)
    img = img + rng.normal(0, rng.uniform(0.0, 0.035), img.shape).astype(np.float32)
    gamma = rng.uniform(0.8, 1.25)
    return np.clip(img, 0, 1) ** gamma


def generate(
    seed: int, index: int, domain: str = "train", config: SceneConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Generate one scene.

    Parameters
    ----------
    seed
        Base seed of the data set.
    index
        Index of the scene; with ``seed`` and ``domain`` it fixes the scene completely.
    domain
        One of :data:`DOMAINS` (see the module docstring).
    config
        Size and density knobs; defaults to :class:`SceneConfig()`.

    Returns
    -------
    image : numpy.ndarray
        ``(height, width, 3)`` ``uint8`` RGB.
    mask : numpy.ndarray
        ``(height, width)`` ``uint8``: 1 branch, 0 background.

    Examples
    --------
    >>> img, mask = generate(0, 0, config=SceneConfig(width=64, height=48))
    >>> img.shape, mask.shape, bool(mask.max() <= 1)
    ((48, 64, 3), (48, 64), True)
    """
    if domain not in _DOMAIN_ID:
        raise ValueError(f"unknown domain {domain!r}; expected one of {', '.join(DOMAINS)}")
    if seed < 0 or index < 0:
        raise ValueError(f"seed and index must be non-negative, got seed={seed}, index={index}")
    cfg = config or SceneConfig()
    rng = np.random.default_rng([seed, _DOMAIN_ID[domain], index])
    if domain == "photo":
        from branchseg.data.photo import generate_photo  # it builds on this module's parts

        return generate_photo(rng, cfg)
    h, w = cfg.height, cfg.width
    img = _background(rng, h, w, domain)
    # Far trees: blurred, low-contrast silhouettes that belong to the background.
    far = np.zeros((h, w, 3), np.float32)
    far_mask = np.zeros((h, w), np.uint8)
    for _ in range(int(rng.integers(0, 3))):
        for br in _tree(rng, h, w, 3):
            br.radii *= 0.4
            _render_branch(
                far,
                far_mask,
                br,
                np.ones((8, 8), np.float32),
                ((0.2, 0.2, 0.2), (0.3, 0.3, 0.3)),
                (np.array([0, 0, 1.0]), 0.5, np.ones(3)),
                0.3,
            )
    if far_mask.any():
        alpha = cv2.GaussianBlur(far_mask.astype(np.float32), (0, 0), 3) * rng.uniform(0.2, 0.5)
        img = img * (1 - alpha[..., None]) + far * alpha[..., None]
    _distractors(rng, img, domain)
    mask = np.zeros((h, w), np.uint8)
    if domain in _RANDOM_COLOURS:
        tint = rng.uniform(0.7, 1.0, 3)
        elev_rng, int_rng, tint = (5.0, 90.0), (0.45, 1.3), tuple(tint / tint.max())
    else:
        elev_rng, int_rng, tint = _LIGHT[domain][int(rng.integers(len(_LIGHT[domain])))]
    elev = math.radians(rng.uniform(*elev_rng))
    azim = rng.uniform(0, 2 * math.pi)
    light_dir = np.array(
        [math.cos(elev) * math.cos(azim), math.cos(elev) * math.sin(azim), math.sin(elev)]
    )
    light = (light_dir, float(rng.uniform(*int_rng)), np.asarray(tint, np.float32))
    ambient = float(rng.uniform(0.15, 0.4))
    random_colours = domain in _RANDOM_COLOURS
    for _ in range(int(rng.integers(cfg.trees[0], cfg.trees[1] + 1))):
        style = int(rng.integers(4 if random_colours else len(_BARK[domain])))
        bark = _bark_tile(rng, domain, style)
        dark, bright = _random_pair(rng) if random_colours else _BARK[domain][style]
        colours = (_jitter(rng, dark, 0.15), _jitter(rng, bright, 0.15))
        depth = int(rng.integers(cfg.depth[0], cfg.depth[1] + 1))
        # Thinner branches first so the trunk-side ones lie in front of them.
        tree = with_companions(rng, _tree(rng, h, w, depth), cfg.companions)
        branches = sorted(tree, key=lambda b: b.depth)
        if domain == "camouflage" and rng.random() < 0.5:
            colours = _colours_behind(rng, img, branches)
        for br in branches:
            _render_branch(img, mask, br, bark, colours, light, ambient)
    for _ in range(int(rng.integers(cfg.leaves[0], cfg.leaves[1] + 1))):
        _leaf_clump(rng, img, mask, domain, occlude=True)
    img = _camera(rng, img, domain)
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8), mask


def contact_sheet(
    samples: list[tuple[np.ndarray, np.ndarray]], columns: int = 4, scale: float = 0.5
) -> np.ndarray:
    """A grid of RGB images with their mask outlined in yellow (``uint8`` RGB).

    Each tile is the image beside its mask outline drawn on a darkened copy, so both the scene
    and what counts as branch are visible.
    """
    if not samples:
        raise ValueError("contact_sheet needs at least one sample")
    tiles = []
    for img, mask in samples:
        outlined = (img.astype(np.float32) * 0.45).astype(np.uint8)
        outlined[mask == 1] = (img[mask == 1] * 0.5 + np.array([127, 127, 0])).astype(np.uint8)
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(outlined, contours, -1, (255, 255, 0), 1)
        tile = np.concatenate([img, outlined], axis=1)
        tiles.append(cv2.resize(tile, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA))
    h, w = tiles[0].shape[:2]
    tiles = [cv2.resize(t, (w, h), interpolation=cv2.INTER_AREA) for t in tiles]
    rows = -(-len(tiles) // columns)
    sheet = np.full((rows * (h + 4), columns * (w + 4), 3), 255, np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, columns)
        sheet[r * (h + 4) : r * (h + 4) + h, c * (w + 4) : c * (w + 4) + w] = t
    return sheet


# --------------------------------------------------------------------------- CLI


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 512x384, got {text!r}") from None
    return w, h


def _write_one(job: tuple[Path, str, int, str, SceneConfig, int]) -> None:
    out, split, seed, domain, cfg, index = job
    img, mask = generate(seed, index, domain, cfg)
    write_sample(out, split, f"{domain}_{seed}_{index:05d}", img, mask)


def build_parser() -> argparse.ArgumentParser:
    """The options of ``branchseg synth``."""
    from branchseg.cli import make_parser

    p = make_parser("synth", "Write procedural branch scenes with exact masks (folder format).")
    p.add_argument("-n", "--count", type=int, required=True, help="number of images")
    p.add_argument("-o", "--out", type=Path, required=True, help="data set root (folder format)")
    p.add_argument("--seed", type=int, default=0, help="base seed")
    p.add_argument("--split", default="train", help="split folder to write")
    p.add_argument("--domain", choices=DOMAINS, default="train", help="style set")
    p.add_argument("--size", type=_parse_size, default="512x384", help="image size WxH")
    p.add_argument("--start", type=int, default=0, help="first scene index")
    p.add_argument("--workers", type=int, default=1, help="processes")
    p.add_argument(
        "--companions",
        type=float,
        default=0.0,
        metavar="P",
        help="chance per tree of limbs running close beside its limbs",
    )
    p.add_argument(
        "--contact-sheet",
        type=Path,
        default=None,
        help="also write a PNG grid of the first 16 (default: none)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """``branchseg synth``: write N scenes in the folder format."""
    p = build_parser()
    args = p.parse_args(argv)
    try:
        if args.count < 1:
            raise ValueError(f"--count must be positive, got {args.count}")
        if args.seed < 0 or args.start < 0 or args.workers < 1:
            raise ValueError("--seed and --start must be >= 0 and --workers >= 1")
        cfg = SceneConfig(width=args.size[0], height=args.size[1], companions=args.companions)
    except ValueError as exc:
        print(f"branchseg synth: error: {exc}", file=sys.stderr)
        return 2
    jobs = [
        (args.out, args.split, args.seed, args.domain, cfg, i)
        for i in range(args.start, args.start + args.count)
    ]
    if args.workers == 1:
        for job in jobs:
            _write_one(job)
    else:
        with ProcessPoolExecutor(args.workers) as pool:
            list(pool.map(_write_one, jobs, chunksize=8))
    print(
        f"wrote {args.count} scenes of the {args.domain} domain to split {args.split!r} "
        f"({args.out / args.split})"
    )
    if args.contact_sheet is not None:
        first = [generate(args.seed, j[-1], args.domain, cfg) for j in jobs[:16]]
        sheet = contact_sheet(first, columns=2)
        args.contact_sheet.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(args.contact_sheet), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
        print(f"wrote {args.contact_sheet}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
