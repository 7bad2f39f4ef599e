"""The public functions, backed by the Rust core: validate in Python, compute in Rust."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _core
from ._contract import BRANCH_LAYERS, LAYER_NAMES
from ._types import FilterParams, FilterResult
from ._validation import as_mask, check_hint, check_max_num_iter, check_threads
from .errors import BranchfilterTypeError, BranchfilterValueError

SKELETONIZE_METHODS = (None, "zhang", "opencv")
THIN_METHODS = ("guo-hall", "opencv")


def filter_mask(
    mask: ArrayLike,
    *,
    preset: str | None = None,
    layers: Iterable[str] | None = None,
    threads: int | None = None,
    stable_hint: ArrayLike | None = None,
    hint_relief: int = 0,
    **params: int | str,
) -> FilterResult:
    """Run the topology-guided structural filter (the paper's Algorithm A1) on a binary mask.

    Parameters
    ----------
    mask : array_like, shape (H, W)
        Binary mask; any non-zero value is foreground. bool, any integer type, float16/32/64
        (finite), any memory layout. Never modified.
    preset : {"default", "paper"}, optional
        A named parameter set (:data:`branchfilter.PRESETS`) that ``params`` then override;
        ``"paper"`` is the paper's filter exactly. Default: the product's defaults.
    layers : iterable of str, optional
        The image layers to return (names from ``LAYER_NAMES``); the others are None in the
        result. Default: all seven. A frame loop that uses only ``mask_filtered`` saves six
        full-size arrays per frame. ``"branches"`` stands for the layers that
        :meth:`FilterResult.branches` reads; ``"junction_points"`` asks for
        :attr:`FilterResult.junction_points`, one point per junction (never in the default).
    threads : int, optional
        Worker threads; default ``default_threads()`` (the ``BRANCHFILTER_NUM_THREADS``
        environment variable, else the available cores). The result does not depend on it.
    **params : int or str
        Any of :class:`FilterParams`' fields, by name.
    stable_hint : array_like, shape (H, W), optional
        Hysteresis across video frames (``docs/temporal.md``): under medial clearance, the
        skeleton pixels where it is non-zero (the previous frame's stable mask, moved) pass the
        clearance test at ``clearance - hint_relief`` instead of ``clearance``. Ignored under
        the paper's columns.
    hint_relief : int, default 0
        ``delta`` of the hint, px (0..65535; 0: the hint changes nothing).

    Returns
    -------
    FilterResult
        Every layer of the filter and its statistics.

    Raises
    ------
    TypeError
        Wrong mask type or dtype, a parameter of the wrong type, an unknown parameter.
    ValueError
        Mask not 2-D, an empty axis, NaN/inf, a parameter outside its range or choices, or
        ``junction_source="pruned"`` without ``overlap_rule="clearance"``.

    References
    ----------
    .. [1] Algorithm A1 and section 2.3 of the branch-perception paper; every convention is
       pinned by ``docs/filter.md``, medial clearance by ``docs/clearance.md``.

    Examples
    --------
    >>> import numpy as np
    >>> bar = np.zeros((60, 40), bool)
    >>> bar[5:55, 18:23] = True
    >>> result = filter_mask(bar)
    >>> result.stats["junction_count"], result.stats["safe_ratio"]
    (0, 1.0)

    Medial clearance (the default) keeps two parallel bars that the paper's columns remove, as
    long as they are more than ``clearance`` pixels apart:

    >>> bars = np.zeros((80, 120), bool)
    >>> bars[20:26, 10:110] = bars[60:66, 10:110] = True
    >>> filter_mask(bars, preset="paper").stats["safe_ratio"]
    0.0
    >>> far = filter_mask(bars, clearance=20)
    >>> far.stats["safe_ratio"], far.stats["clearance_conflicts"]
    (1.0, 0)
    >>> filter_mask(bars, clearance=40).stats["safe_ratio"]
    0.0
    """
    return Filter(preset=preset, layers=layers, threads=threads, **params)(
        mask, stable_hint=stable_hint, hint_relief=hint_relief
    )


class Filter:
    """The filter with its parameters, layers and threads checked once, for frame loops.

    ``Filter(**options)(mask)`` equals ``filter_mask(mask, **options)``. The core keeps its
    working images between calls, and each layer it returns is one of them, handed over without
    a copy and taken back when numpy frees it; so after the first frame a loop that lets go of
    each result allocates nothing. Ask only for the layers you use: the others are not made
    into arrays at all.

    Examples
    --------
    >>> import numpy as np
    >>> from branchfilter import Filter
    >>> keep_safe = Filter(layers=["mask_filtered"], junction_box=31)
    >>> frame = np.zeros((60, 40), bool)
    >>> frame[5:55, 18:23] = True
    >>> result = keep_safe(frame)
    >>> int(result.mask_filtered.sum()), result.skeleton is None  # the opening rounds 4 corners
    (246, True)
    """

    def __init__(
        self,
        *,
        preset: str | None = None,
        layers: Iterable[str] | None = None,
        threads: int | None = None,
        **params: int | str,
    ) -> None:
        self.params = FilterParams.from_preset(preset, **params)
        self.layers = None if layers is None else _check_layers(layers)
        self.threads = check_threads(threads)

    def __call__(
        self, mask: ArrayLike, *, stable_hint: ArrayLike | None = None, hint_relief: int = 0
    ) -> FilterResult:
        """Filter ``mask``; ``stable_hint`` and ``hint_relief`` as for :func:`filter_mask`."""
        p = self.params
        image = as_mask(mask)
        hint, relief = check_hint(image.shape, stable_hint, hint_relief)
        layers, stats, timings = _core.filter_mask(
            image,
            layers=self.layers,
            threads=self.threads,
            stable_hint=hint,
            hint_relief=relief,
            **p.as_dict(),
        )
        squared = layers.pop("skeleton_squared", None)
        return FilterResult(
            **layers, stats=stats, params=p, timings=timings, _skeleton_squared=squared
        )

    def __repr__(self) -> str:
        return f"Filter(layers={self.layers!r}, threads={self.threads!r}, params={self.params!r})"


def _check_layers(layers: object) -> list[str]:
    if isinstance(layers, str) or not isinstance(layers, Iterable):
        raise BranchfilterTypeError(f"layers must be a list of layer names, got {layers!r}")
    names = list(layers)
    unknown = [n for n in names if n not in (*LAYER_NAMES, "branches", "junction_points")]
    if unknown:
        raise BranchfilterValueError(
            f"unknown layers {unknown}; layers are {list(LAYER_NAMES)}, 'branches' and "
            "'junction_points'"
        )
    if "branches" in names:  # the layers FilterResult.branches() reads
        names = [n for n in names if n != "branches"]
        names += [n for n in BRANCH_LAYERS if n not in names]
    return names


def skeletonize(
    image: ArrayLike, *, method: str | None = None, threads: int | None = None
) -> NDArray[np.bool_]:
    """Skeleton of a 2-D binary image, a drop-in for ``skimage.morphology.skeletonize``.

    Parameters
    ----------
    image : array_like, shape (H, W)
        Non-zero is foreground; input rules as :func:`filter_mask` (NaN is an error).
    method : {None, "zhang", "opencv"}
        None or "zhang": Zhang–Suen thinning as scikit-image 0.26 implements it (bit for bit).
        "opencv": the 1984 rule exactly as ``cv2.ximgproc.thinning(m * 255,
        thinningType=cv2.ximgproc.THINNING_ZHANGSUEN) // 255`` computes it, which never changes
        the 1-pixel image border.
    threads : int, optional
        Worker threads, as for :func:`filter_mask`.

    Returns
    -------
    ndarray of bool, shape (H, W)

    References
    ----------
    .. [1] T. Y. Zhang and C. Y. Suen, "A fast parallel algorithm for thinning digital
       patterns", Comm. ACM 27(3), 1984. :DOI:`10.1145/357994.358023`
    """
    if method not in SKELETONIZE_METHODS:
        raise BranchfilterValueError(
            f"skeletonize method must be one of {SKELETONIZE_METHODS}, got {method!r}"
        )
    return _core.skeletonize(
        as_mask(image, "image"), method or "zhang", threads=check_threads(threads)
    )


def thin(
    image: ArrayLike,
    max_num_iter: int | None = None,
    *,
    method: str = "guo-hall",
    threads: int | None = None,
) -> NDArray[np.bool_]:
    """Guo–Hall thinning of a 2-D binary image, a drop-in for ``skimage.morphology.thin``.

    Parameters
    ----------
    image : array_like, shape (H, W)
        Non-zero is foreground; input rules as :func:`filter_mask`.
    max_num_iter : int, optional
        At most this many iterations (>= 1); None thins until nothing changes. Unlike
        scikit-image, 0 is an error rather than "unlimited".
    method : {"guo-hall", "opencv"}
        "guo-hall": Guo and Hall's algorithm A1 as scikit-image 0.26 implements it (bit for bit).
        "opencv": as ``cv2.ximgproc.thinning(m * 255, thinningType=THINNING_GUOHALL) // 255``
        (the same conditions, sub-iterations in the other order, the image border untouched).
    threads : int, optional
        Worker threads, as for :func:`filter_mask`.

    Returns
    -------
    ndarray of bool, shape (H, W)

    References
    ----------
    .. [1] Z. Guo and R. W. Hall, "Parallel thinning with two-subiteration algorithms",
       Comm. ACM 32(3), 1989. :DOI:`10.1145/62065.62074`
    """
    if method not in THIN_METHODS:
        raise BranchfilterValueError(f"thin method must be one of {THIN_METHODS}, got {method!r}")
    return _core.thin(
        as_mask(image, "image"),
        check_max_num_iter(max_num_iter),
        method,
        threads=check_threads(threads),
    )


def default_threads() -> int:
    """Threads used when ``threads=None``: ``$BRANCHFILTER_NUM_THREADS`` or the available cores."""
    return _core.default_threads()
