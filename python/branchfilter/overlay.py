"""A colour picture of one filter result, in the style of the paper's Figure 9."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from ._types import FilterResult
from .graph import BranchGraph

__all__ = ["render_overlay"]

# BGR, as OpenCV writes them.
BACKGROUND = (30, 30, 30)
KEPT = (0, 215, 255)  # yellow
REMOVED = (20, 20, 220)  # red
SKELETON = (60, 230, 60)  # green
JUNCTION = (203, 102, 255)  # pink
LABEL = (255, 255, 255)  # white branch numbers
#: Weight of red over yellow in removed areas: they stay recognisably mask, but read as dropped.
REMOVED_ALPHA = 0.8


def render_overlay(
    result: FilterResult, *, branches: BranchGraph | None = None
) -> NDArray[np.uint8]:
    """Draw what the filter kept and removed on a dark background.

    Parameters
    ----------
    result : FilterResult
        The output of :func:`branchfilter.filter_mask`.

    Returns
    -------
    ndarray of uint8, shape (H, W, 3)
        A BGR image (write it with OpenCV): ``mask_clean`` in yellow, the part of it that is not
        in ``mask_filtered`` shaded red, ``skeleton_refined`` in green (thickened to about 3 px),
        and one pink circle of radius ``max(4, junction_box // 2)`` around each junction: each
        of ``junction_points`` where the result has them, else each 8-connected cluster of
        ``junctions``. With ``branches``, each branch's row number in
        ``branches.table`` is written in white at the middle pixel of its path.

    Examples
    --------
    >>> import numpy as np, branchfilter
    >>> from branchfilter.overlay import render_overlay
    >>> bar = np.zeros((60, 40), bool)
    >>> bar[5:55, 18:23] = True
    >>> render_overlay(branchfilter.filter_mask(bar)).shape
    (60, 40, 3)
    """
    kept_colour = np.array(KEPT, np.float64)
    removed_colour = np.array(REMOVED, np.float64)
    shaded = (REMOVED_ALPHA * removed_colour + (1 - REMOVED_ALPHA) * kept_colour).round()

    mask_clean, mask_filtered = result.layer("mask_clean"), result.layer("mask_filtered")
    image = np.empty((*mask_clean.shape, 3), np.uint8)
    image[...] = BACKGROUND
    image[mask_clean] = KEPT
    image[mask_clean & ~mask_filtered] = shaded.astype(np.uint8)

    # A 1-px skeleton vanishes once the image is scaled down for viewing; the cross widens it
    # without rounding its corners into blobs.
    cross = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    skeleton = cv2.dilate(result.layer("skeleton_refined").view(np.uint8), cross)
    image[skeleton != 0] = SKELETON

    if result.junction_points is not None:
        centres = result.junction_points[:, ::-1].astype(np.float64)
    else:  # one circle per cluster: a fork often marks several adjacent junction pixels
        count, _, _, centroids = cv2.connectedComponentsWithStats(
            result.layer("junctions").view(np.uint8), connectivity=8
        )
        centres = centroids[1:count].astype(np.float64)
    radius = max(4, result.params.junction_box // 2)
    subpixel = 4  # cv2.circle's ``shift``: centres at 1/16 px keep the circles on the centroids
    scale = 1 << subpixel
    for cx, cy in centres:
        centre = (round(cx * scale), round(cy * scale))
        cv2.circle(image, centre, radius * scale, JUNCTION, 2, cv2.LINE_AA, subpixel)
    if branches is not None:
        font, size = cv2.FONT_HERSHEY_SIMPLEX, 0.4
        for number, path in enumerate(branches.paths):
            row, col = path[len(path) // 2]
            cv2.putText(image, str(number), (int(col), int(row)), font, size, LABEL, 1, cv2.LINE_AA)
    return image
