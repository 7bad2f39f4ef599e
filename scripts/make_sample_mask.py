"""Draw the sample branch mask shipped as ``branchfilter/data/sample_mask.png``.

The mask is a small synthetic tree, drawn so that every stage of the filter has work to do
with the default parameters: forks (junction removal), a branch of another tree crossing a
limb (overlap columns), a short twig whose tip sticks out of its junction box (spur removal)
and a few specks of segmentation noise (small-component removal). Everything else lies in
columns crossed by a single vertical run of foreground, so a good part of the tree survives.

Run with ``python scripts/make_sample_mask.py [OUT.png]``; the output is deterministic.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

HEIGHT, WIDTH = 360, 640
SEED = 20240617
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "python/branchfilter/data/sample_mask.png"

Point = tuple[float, float]


def draw_branch(
    image: NDArray[np.uint8],
    start: Point,
    control: Point,
    end: Point,
    radius_start: float,
    radius_end: float,
) -> None:
    """Stamp a tube that tapers from ``radius_start`` to ``radius_end`` along a Bezier curve.

    A union of discs gives smooth, round-ended outlines; stepped thick lines would leave
    notches that grow extra skeleton spurs.
    """
    (x0, y0), (x1, y1), (x2, y2) = start, control, end
    length = np.hypot(x1 - x0, y1 - y0) + np.hypot(x2 - x1, y2 - y1)
    t = np.linspace(0.0, 1.0, max(2, int(length * 2)))
    xs = (1 - t) ** 2 * x0 + 2 * (1 - t) * t * x1 + t**2 * x2
    ys = (1 - t) ** 2 * y0 + 2 * (1 - t) * t * y1 + t**2 * y2
    radii = radius_start + (radius_end - radius_start) * t
    for x, y, r in zip(xs, ys, radii, strict=True):
        cv2.circle(image, (round(x), round(y)), round(r), 255, -1, cv2.LINE_8)


def make_sample_mask(seed: int = SEED) -> NDArray[np.uint8]:
    """Return the sample mask, ``(HEIGHT, WIDTH)`` ``uint8`` with values 0 and 255."""
    rng = np.random.default_rng(seed)
    mask = np.zeros((HEIGHT, WIDTH), np.uint8)

    # Trunk rising from the bottom edge and forking into two limbs. The trunk keeps its width:
    # were it wider below the fork, its flank columns would meet the limbs as a second run.
    draw_branch(mask, (320, 365), (320, 300), (320, 232), 13, 13)
    draw_branch(mask, (320, 232), (250, 200), (70, 178), 12, 5)  # left limb
    draw_branch(mask, (320, 232), (400, 195), (610, 165), 12, 5)  # right limb
    # Upright sub-branches rise straight from the limbs and narrow upwards, so the columns of
    # their tops are among those of their bases: each column still meets one run.
    draw_branch(mask, (190, 195), (190, 120), (190, 40), 8, 4)
    draw_branch(mask, (430, 200), (430, 120), (430, 30), 8, 4)
    # A short twig hanging from the left limb: its tip ends just outside the junction box.
    draw_branch(mask, (262, 205), (262, 225), (262, 245), 4, 3)
    # A branch of a tree behind crossing the right limb: the one overlap region.
    draw_branch(mask, (505, 360), (530, 250), (575, 110), 7, 4)

    # Segmentation noise: specks that survive the opening but not the area threshold.
    for _ in range(6):
        x, y = int(rng.integers(20, WIDTH - 20)), int(rng.integers(15, HEIGHT - 15))
        cv2.circle(mask, (x, y), int(rng.integers(2, 5)), 255, -1, cv2.LINE_8)
    return mask


def main(argv: list[str] | None = None) -> int:
    """Write the sample mask to ``argv[0]`` (default: the packaged data file)."""
    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0]) if args else DEFAULT_OUT
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), make_sample_mask(), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise OSError(f"could not write {out}")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
