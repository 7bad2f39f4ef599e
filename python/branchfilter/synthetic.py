"""Deterministic synthetic masks (drawn by the Rust core) for benchmarks, demos and tests.

:func:`table5_scene` draws the paper's Table 5 setting: 720x1280 tree scenes at 10, 20, 30, 50
and 80 % foreground with 10, 8, 6, 4 and 2 branches (many thin forking branches at low density,
a few thick close ones at high density).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from . import _core
from ._contract import TABLE5, TABLE5_REPORTED
from ._validation import check_int
from .errors import BranchfilterValueError

__all__ = [
    "TABLE5",
    "TABLE5_REPORTED",
    "branch_scene",
    "table5_scene",
    "text_scene",
    "vessel_scene",
]


def _shape(rows: object, cols: object) -> tuple[int, int]:
    return check_int("rows", rows, 1, 1 << 16), check_int("cols", cols, 1, 1 << 16)


def branch_scene(
    rows: int, cols: int, branches: int, foreground: float, seed: int = 0
) -> NDArray[np.bool_]:
    """A tree scene of ``branches`` forking, tapering branches at ``foreground`` density.

    Parameters
    ----------
    rows, cols : int
        Frame size.
    branches : int
        Branches rising from the bottom edge (1 or more).
    foreground : float
        Target share of foreground pixels, in (0, 1); the stroke width is fitted to it.
    seed : int
        Same seed, same mask, on every platform.
    """
    rows, cols = _shape(rows, cols)
    branches = check_int("branches", branches, 1, 1000)
    if not 0.0 < float(foreground) < 1.0:
        raise BranchfilterValueError(f"foreground must be in (0, 1), got {foreground}")
    seed = check_int("seed", seed, 0, 2**64 - 1)
    return _core.branch_scene(rows, cols, branches, float(foreground), seed).view(np.bool_)


def table5_scene(row: int, seed: int = 0, *, reported: bool = False) -> NDArray[np.bool_]:
    """The 720x1280 mask of row ``row`` (0..4) of Table 5; ``reported`` uses the paper's counts."""
    row = check_int("row", row, 0, len(TABLE5) - 1)
    density, branches = TABLE5[row]
    if reported:
        density = TABLE5_REPORTED[row]
    return branch_scene(720, 1280, branches, density, seed)


def vessel_scene(rows: int, cols: int, seed: int = 0) -> NDArray[np.bool_]:
    """A retinal-vessel-like tree of thin branching strokes, about 8 % foreground."""
    rows, cols = _shape(rows, cols)
    return _core.vessel_scene(rows, cols, check_int("seed", seed, 0, 2**64 - 1)).view(np.bool_)


def text_scene(rows: int, cols: int, seed: int = 0) -> NDArray[np.bool_]:
    """Lines of short letter-like strokes, about 15 % foreground."""
    rows, cols = _shape(rows, cols)
    return _core.text_scene(rows, cols, check_int("seed", seed, 0, 2**64 - 1)).view(np.bool_)
