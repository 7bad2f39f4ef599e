"""The ``photo`` domain: trees shaped like real ones, over real photographs, through a real camera.

Built from what the shipped model got wrong on real orchard photographs: pale trunks against
dry ground were broken into pieces, dense thin shoots against the sky were missed, and metal
posts and patches of ground were marked. So a ``photo`` scene has

- a background made of real tree-free photographs (:mod:`branchseg.data.backgrounds`): a sky
  photograph above a ground photograph or procedural soil, or one photograph whole;
- rows of trees behind the front one, smaller, hazier and softer, **labelled** (a tree behind a
  tree is still a branch);
- one or two front trees rooted at the ground line: a tapering trunk, scaffold limbs, and dense
  thin shoots 1-4 px wide that mostly grow upwards; some scenes keep the close-range tree that
  enters from a border (:func:`branchseg.data.synthetic.generate`'s layout);
- hard negatives in the mask's background: posts and poles, fences, sagging wires, the soft
  shadows of branches on the ground, grass tufts;
- a camera: exposure and white balance, defocus or motion blur, resolution loss, sun glare and
  haze, vignetting, sensor noise and JPEG compression.

Bark colours are drawn from the whole colour space with a random tone curve (the ``varied``
domain's rule) and no texture of the ``heldout`` domain, so the synthetic held-out split still
measures styles never seen in training.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from branchseg.data import synthetic as syn
from branchseg.data.backgrounds import load_backgrounds

__all__ = ["generate_photo"]


def _crop(
    rng: np.random.Generator, photo: np.ndarray, h: int, w: int, rows: float = 1.0
) -> np.ndarray:
    """A random ``(h, w)`` crop of ``photo`` at a random scale, maybe mirrored, colour-jittered.

    ``rows`` < 1 takes the crop from the upper part of the photograph only (its sky).
    """
    ph, pw = photo.shape[:2]
    usable = max(2, int(ph * rows))
    scale = max(h / usable, w / pw) * rng.uniform(1.0, 2.5)
    ch, cw = min(usable, math.ceil(h / scale)), min(pw, math.ceil(w / scale))
    y0, x0 = int(rng.integers(0, usable - ch + 1)), int(rng.integers(0, pw - cw + 1))
    out = cv2.resize(photo[y0 : y0 + ch, x0 : x0 + cw], (w, h), interpolation=cv2.INTER_AREA)
    if rng.random() < 0.5:
        out = out[:, ::-1]
    gain = rng.uniform(0.7, 1.2) * rng.uniform(0.9, 1.1, 3).astype(np.float32)
    return np.clip(out * gain, 0, 1).astype(np.float32)


def _background(rng: np.random.Generator, h: int, w: int) -> tuple[np.ndarray, int]:
    """The background and the row of its ground line (``h`` when there is no ground)."""
    photos = load_backgrounds()
    layout = rng.random()
    if layout < 0.2:
        whole = photos["any"] + photos["ground"]
        return _crop(rng, whole[int(rng.integers(len(whole)))], h, w), h
    if layout < 0.75:
        sky = _crop(rng, photos["sky"][int(rng.integers(len(photos["sky"])))], h, w, rows=0.5)
    else:
        sky = syn._sky(rng, h, w, "randomized")
    if rng.random() < 0.5:
        ground = _crop(rng, photos["ground"][int(rng.integers(len(photos["ground"])))], h, w)
    else:
        ground = syn._ground(rng, h, w, "randomized")
    horizon = int(h * rng.uniform(0.3, 0.8))
    wave = (syn._noise(rng, 1, w, rng.uniform(2, 8), 3)[0] - 0.5) * rng.uniform(0, 0.08) * h
    ys = np.arange(h, dtype=np.float32)[:, None]
    alpha = np.clip((ys - (horizon + wave[None, :])) / rng.uniform(1, 5), 0, 1)[..., None]
    return (sky * (1 - alpha) + ground * alpha).astype(np.float32), horizon


def _shoots(
    rng: np.random.Generator, parent: syn._Branch, scale: float, density: float
) -> list[syn._Branch]:
    """Thin shoots (0.5-2 px radius) along ``parent``, mostly growing upwards."""
    out: list[syn._Branch] = []
    pts = parent.points
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    for _ in range(int(rng.poisson(density * length / 10))):
        at = int(rng.integers(len(pts) // 4, len(pts)))
        seg = pts[min(at, len(pts) - 1)] - pts[max(at - 1, 0)]
        along = math.atan2(float(seg[1]), float(seg[0]))
        # Between the parent's direction and straight up, pushed to either side.
        up = -math.pi / 2 + rng.normal(0, 0.35)
        mix = rng.uniform(0.2, 0.9)
        angle = (1 - mix) * along + mix * up + rng.normal(0, 0.3)
        radius = rng.uniform(0.5, 2.0)
        syn._grow(
            rng,
            pts[at].copy(),
            angle,
            radius,
            scale * rng.uniform(0.04, 0.2),
            0,
            out,
            rng.uniform(0.05, 0.3),
        )
    return out


def _orchard_tree(
    rng: np.random.Generator, h: int, w: int, root_y: float, size: float, shoots: float
) -> list[syn._Branch]:
    """A tree rooted at ``(x, root_y)``: trunk, scaffold limbs, shoots; ``size`` scales it."""
    x = rng.uniform(0.1, 0.9) * w
    height = size * rng.uniform(0.55, 1.0)
    trunk_r = max(1.0, size * rng.uniform(0.012, 0.035))
    branches: list[syn._Branch] = []
    syn._grow(
        rng,
        np.array([x, root_y], np.float32),
        -math.pi / 2 + rng.normal(0, 0.12),
        trunk_r,
        height,
        0,
        branches,
        0.08,
    )
    trunk = branches[0]
    n = len(trunk.points)
    for _ in range(int(rng.integers(2, 9))):
        at = int(rng.integers(n // 4, n))
        side = rng.choice([-1.0, 1.0])
        angle = -math.pi / 2 + side * rng.uniform(0.3, 1.3)
        r = max(0.8, float(trunk.radii[at]) * rng.uniform(0.3, 0.65))
        syn._grow(
            rng,
            trunk.points[at].copy(),
            angle,
            r,
            height * rng.uniform(0.2, 0.55),
            int(rng.integers(0, 3)),
            branches,
            rng.uniform(0.05, 0.3),
        )
    for br in list(branches):
        if br.radii[0] >= 1.0:
            branches += _shoots(rng, br, size, shoots)
    return branches


def _bark(
    rng: np.random.Generator,
) -> tuple[np.ndarray, tuple[tuple[float, ...], tuple[float, ...]]]:
    """A ``varied``-style bark tile and colour pair; a third of the trees are pale."""
    tex = syn._bark_tile(rng, "varied", int(rng.integers(4)))
    dark, light = syn._random_pair(rng)
    if rng.random() < 0.35:  # pale, whitewashed or grey bark with dark marks
        grey = rng.uniform(0.6, 0.95)
        light = syn._jitter(rng, (grey, grey, grey * rng.uniform(0.9, 1.0)), 0.08)
        dark = syn._jitter(rng, (0.2, 0.18, 0.16), 0.3)
    return tex, (syn._jitter(rng, dark, 0.1), syn._jitter(rng, light, 0.1))


def _draw_tree(
    img: np.ndarray,
    mask: np.ndarray,
    branches: list[syn._Branch],
    rng: np.random.Generator,
    light: tuple[np.ndarray, float, np.ndarray],
    ambient: float,
) -> None:
    """Render a tree (thin parts first); shoots take a darker colour than the wood."""
    tex, colours = _bark(rng)
    shoot_colours = (
        syn._jitter(rng, tuple(np.asarray(colours[0]) * 0.7), 0.1),
        syn._jitter(rng, tuple(np.asarray(colours[1]) * rng.uniform(0.4, 1.0)), 0.1),
    )
    for br in sorted(branches, key=lambda b: float(b.radii[0])):
        thin = float(br.radii[0]) < 2.2
        syn._render_branch(img, mask, br, tex, shoot_colours if thin else colours, light, ambient)


def _post(rng: np.random.Generator, img: np.ndarray, mask: np.ndarray, ground: int) -> None:
    """A straight post or pole with cylindrical shading, in front of everything (mask 0)."""
    h, w = mask.shape
    x = rng.uniform(0, w)
    half = rng.uniform(1.5, 9.0)
    top = rng.uniform(-0.2, 0.5) * h
    bottom = min(h + 5.0, ground + rng.uniform(0, 0.25) * h)
    lean = rng.normal(0, 0.03) * (bottom - top)
    grey = rng.uniform(0.35, 0.95)
    base = np.asarray(syn._jitter(rng, (grey, grey, grey), 0.1), np.float32)
    layer = np.zeros((h, w), np.uint8)
    quad = np.array(
        [[x - half, top], [x + half, top], [x + half + lean, bottom], [x - half + lean, bottom]]
    )
    cv2.fillConvexPoly(layer, np.round(quad * 16).astype(np.int32), 1, cv2.LINE_8, 4)
    sel = layer > 0
    if not sel.any():
        return
    ys, xs = np.nonzero(sel)
    centre = x + lean * (ys - top) / max(bottom - top, 1)
    u = np.clip((xs - centre) / half, -1, 1)
    shade = 0.55 + 0.45 * np.sqrt(1 - u * u) * (1 - 0.3 * u * rng.choice([-1, 1]))
    img[ys, xs] = np.clip(base * shade[:, None], 0, 1)
    mask[sel] = 0


def _negatives(rng: np.random.Generator, img: np.ndarray, mask: np.ndarray, ground: int) -> None:
    """Posts, fences and wires (in front, mask 0), cables and grass (background)."""
    h, w = mask.shape
    for _ in range(int(rng.integers(0, 3))):
        _post(rng, img, mask, ground)
    if rng.random() < 0.25 and ground < h:  # a fence: short posts and rails near the ground
        y_rail = ground + rng.uniform(0.02, 0.2) * (h - ground)
        col = syn._jitter(rng, (0.5, 0.45, 0.4), 0.3)
        for _ in range(int(rng.integers(1, 3))):
            y = int(y_rail + rng.uniform(-0.1, 0.1) * h)
            cv2.line(
                img,
                (0, y),
                (w, y + int(rng.normal(0, 8))),
                col,
                int(rng.integers(1, 4)),
                cv2.LINE_AA,
            )
        for x in np.arange(rng.uniform(0, 80), w, rng.uniform(40, 160)):
            cv2.line(
                img,
                (int(x), int(y_rail - 0.15 * h)),
                (int(x), h),
                col,
                int(rng.integers(2, 6)),
                cv2.LINE_AA,
            )
    if rng.random() < 0.4:  # trellis wires: long, nearly straight, thin
        for _ in range(int(rng.integers(1, 4))):
            y0, y1 = rng.uniform(0, h, 2)
            col = syn._jitter(rng, (0.3, 0.3, 0.3), 0.5)
            cv2.line(img, (-5, int(y0)), (w + 5, int(y1)), col, 1, cv2.LINE_AA)
    syn._distractors(rng, img, "randomized")


def _shadows(rng: np.random.Generator, img: np.ndarray, ground: int) -> None:
    """Soft shadows of unseen branches on the ground (background in the mask)."""
    h, w = img.shape[:2]
    if ground >= h - 8 or rng.random() < 0.5:
        return
    shade = np.zeros((h, w), np.float32)
    for _ in range(int(rng.integers(1, 4))):
        branches: list[syn._Branch] = []
        start = np.array([rng.uniform(0, w), rng.uniform(ground, h)], np.float32)
        syn._grow(
            rng, start, rng.uniform(-math.pi, math.pi), rng.uniform(1, 6), 0.4 * w, 2, branches, 0.3
        )
        for br in branches:
            pts = np.round(br.points).astype(np.int32)
            cv2.polylines(shade, [pts], False, 1.0, max(1, int(2 * br.radii[0])), cv2.LINE_AA)
    shade = cv2.GaussianBlur(shade, (0, 0), rng.uniform(1, 4))
    shade[:ground] = 0
    img *= (1 - rng.uniform(0.25, 0.6) * np.clip(shade, 0, 1))[..., None]


def _camera(rng: np.random.Generator, img: np.ndarray) -> np.ndarray:
    """Exposure, white balance, blur, resolution loss, glare, haze, vignetting, noise."""
    h, w = img.shape[:2]
    img = img * rng.uniform(0.55, 1.5) * rng.uniform(0.85, 1.15, 3).astype(np.float32)
    if rng.random() < 0.2:  # haze or low contrast
        a = rng.uniform(0.15, 0.5)
        img = img * (1 - a) + a * img.mean(axis=(0, 1), keepdims=True)
    if rng.random() < 0.15:  # sun glare: a bright blob and a veil
        cx, cy = rng.uniform(0, w), rng.uniform(0, h * 0.5)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r = np.hypot(xx - cx, yy - cy) / max(h, w)
        img = (
            img
            + (
                rng.uniform(0.3, 1.0) * np.exp(-((r / rng.uniform(0.05, 0.3)) ** 2))
                + rng.uniform(0, 0.15)
            )[..., None]
        )
    blur = rng.random()
    if blur < 0.25:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 2.0))
    elif blur < 0.35:
        img = syn.motion_blur(rng, img, 11)
    if rng.random() < 0.3:  # a lower-resolution sensor, scaled up
        f = rng.uniform(0.45, 0.85)
        small = cv2.resize(
            img, (max(8, int(w * f)), max(8, int(h * f))), interpolation=cv2.INTER_AREA
        )
        img = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
    img = img * (1 - rng.uniform(0, 0.4) * r2 / 2)[..., None]
    sigma = rng.uniform(0.0, 0.04)
    img = img + rng.normal(0, sigma, img.shape).astype(np.float32)
    img = img + rng.normal(0, sigma / 2, (h, w, 1)).astype(np.float32)  # luminance grain
    out = (np.clip(img, 0, 1) ** rng.uniform(0.8, 1.25) * 255 + 0.5).astype(np.uint8)
    if rng.random() < 0.7:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(30, 96))])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    return out


def generate_photo(rng: np.random.Generator, cfg: syn.SceneConfig) -> tuple[np.ndarray, np.ndarray]:
    """One ``photo`` scene: ``(H, W, 3)`` uint8 RGB and its ``(H, W)`` uint8 0/1 mask."""
    h, w = cfg.height, cfg.width
    img, ground = _background(rng, h, w)
    mask = np.zeros((h, w), np.uint8)
    _shadows(rng, img, ground)
    elev = math.radians(rng.uniform(10, 80))
    azim = rng.uniform(0, 2 * math.pi)
    light_dir = np.array(
        [math.cos(elev) * math.cos(azim), math.cos(elev) * math.sin(azim), math.sin(elev)]
    )
    tint = rng.uniform(0.75, 1.0, 3)
    light = (light_dir, float(rng.uniform(0.5, 1.3)), (tint / tint.max()).astype(np.float32))
    ambient = float(rng.uniform(0.15, 0.45))
    base = min(ground, h)
    # Rows of trees behind: smaller, hazier, softer, and labelled.
    for _ in range(int(rng.integers(0, 7))):
        layer = img.copy()
        root = base + rng.uniform(0, 0.12) * h
        branches = _orchard_tree(rng, h, w, root, h * rng.uniform(0.25, 0.6), rng.uniform(0.5, 2.0))
        _draw_tree(layer, mask, branches, rng, light, ambient)
        vis = rng.uniform(0.55, 1.0)
        soft = cv2.GaussianBlur(layer, (0, 0), rng.uniform(0.3, 1.2))
        img = img * (1 - vis) + soft * vis
    if rng.random() < 0.75:
        for _ in range(int(rng.integers(1, 3))):
            root = max(base + rng.uniform(0.05, 0.3) * h, h * rng.uniform(0.7, 1.05))
            branches = _orchard_tree(
                rng, h, w, root, h * rng.uniform(0.7, 1.3), rng.uniform(1.0, 3.0)
            )
            branches = syn.with_companions(rng, branches, cfg.companions)
            _draw_tree(img, mask, branches, rng, light, ambient)
    else:
        for _ in range(int(rng.integers(1, 3))):
            depth = int(rng.integers(cfg.depth[0], cfg.depth[1] + 1))
            branches = syn.with_companions(rng, syn._tree(rng, h, w, depth), cfg.companions)
            branches += [
                s for b in list(branches) if b.radii[0] >= 1.5 for s in _shoots(rng, b, h, 0.6)
            ]
            _draw_tree(img, mask, branches, rng, light, ambient)
    _negatives(rng, img, mask, ground)
    if rng.random() < 0.3:
        for _ in range(int(rng.integers(1, 5))):
            syn._leaf_clump(rng, img, mask, "randomized", occlude=True)
    return _camera(rng, img), mask
