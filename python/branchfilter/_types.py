"""The filter's parameters and result, shared by the Rust-backed API and the reference."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._validation import INT31_MAX, check_choice, check_int
from .errors import BranchfilterTypeError, BranchfilterValueError
from .graph import BranchGraph, graph_of_layers

#: Allowed ``(low, high)`` of every integer parameter (``docs/filter.md`` and
#: ``docs/clearance.md``).
PARAM_RANGES: dict[str, tuple[int, int]] = {
    "min_area": (0, INT31_MAX),
    "max_hole_area": (0, INT31_MAX),
    "junction_threshold": (9, 18),
    "overlap_min_runs": (1, INT31_MAX),
    "overlap_radius": (0, INT31_MAX),
    "junction_box": (1, INT31_MAX),
    "min_spur_area": (0, INT31_MAX),
    "clearance": (0, 65535),
    "clearance_spur_length": (0, INT31_MAX),
    "clearance_width_percent": (0, 1000),
    "junction_width_percent": (0, 1000),
    "spur_width_percent": (0, 1000),
}

#: Accepted values of every string parameter, the default first.
PARAM_CHOICES: dict[str, tuple[str, ...]] = {
    "overlap_rule": ("clearance", "columns"),
    "junction_source": ("auto", "pruned", "skeleton"),
}

#: Named parameter sets: ``"default"`` is the product's (medial clearance, pruned junctions);
#: ``"paper"`` is every value of the paper's Algorithm A1, bit for bit.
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
    },
}

#: Names of the entries of :attr:`FilterResult.stats`.
STAT_NAMES = (
    "skeleton_length",
    "refined_length",
    "safe_ratio",
    "junction_pixels",
    "junction_count",
    "overlap_columns",
    "removed_overlap_area",
    "removed_area",
    "clearance_conflicts",
    "pruned_spurs",
)

#: The image layers of a :class:`FilterResult`, in pipeline order.
LAYER_NAMES = (
    "mask_clean",
    "skeleton",
    "junctions",
    "overlap_buffer",
    "junction_buffer",
    "skeleton_refined",
    "mask_filtered",
)

#: The layers :meth:`FilterResult.branches` reads; ``layers=["branches", ...]`` asks for them.
BRANCH_LAYERS = ("skeleton", "mask_clean", "skeleton_refined")


@dataclass(frozen=True, kw_only=True)
class FilterParams:
    """Parameters of the topology-guided structural filter.

    The defaults are the paper's values except in stage 5, which uses medial clearance, and in
    stage 6, which boxes the junctions of the spur-pruned skeleton: on network masks the
    paper's overlap columns remove nearly every branch of a frame with more than one.
    ``FilterParams.from_preset("paper")`` (or ``preset="paper"`` wherever parameters are taken)
    gives the paper's filter exactly.

    Parameters
    ----------
    min_area : int, default 150
        Stage 2: 8-connected components with at most this many pixels are removed.
    max_hole_area : int, default 0
        Stage 2: holes (8-connected components of the background that do not reach the image's
        edge) of at most this many pixels are filled (0: none). A hole becomes a loop of the
        skeleton, and so two false junctions.
    junction_threshold : int, default 13
        Stage 4: response of ``[[1,1,1],[1,10,1],[1,1,1]]`` that marks a junction, 9..18
        (13: a skeleton pixel with at least three skeleton neighbours).
    overlap_min_runs : int, default 2
        Stage 5: a column with at least this many vertical foreground runs is an overlap column.
    overlap_radius : int, default 30
        Stage 5: overlap columns are widened by this many columns on each side.
    junction_box : int, default 30
        Stage 6: side of the square (OpenCV anchor ``k // 2``) stamped around each junction pixel.
    min_spur_area : int, default 20
        Stage 8: 8-connected skeleton pieces with at most this many pixels are removed.
    overlap_rule : {"clearance", "columns"}, default "clearance"
        Stage 5: medial clearance (``docs/clearance.md``): a skeleton pixel is unsafe when
        another branch's body comes within ``clearance`` pixels of it, in any direction; or the
        paper's overlap columns.
    clearance : int, default 30
        Medial clearance: ``D``, the free distance in pixels, 0..65535. No effect with
        ``overlap_rule="columns"``.
    clearance_spur_length : int, default 20
        Medial clearance: terminal skeleton pieces of at most this many pixels at a junction are
        pruned before segmenting (0: no pruning). No effect with ``overlap_rule="columns"``.
    junction_source : {"auto", "pruned", "skeleton"}, default "auto"
        Stage 6: box the junctions of the spur-pruned skeleton or of the skeleton (the paper);
        ``"pruned"`` needs ``overlap_rule="clearance"``. ``"auto"`` is ``"pruned"`` with medial
        clearance and ``"skeleton"`` with the columns, and is resolved on construction.
    clearance_width_percent : int, default 0
        Medial clearance, width-adaptive: in the conflict test the other branch's radius grows
        by this percentage of its local width (``docs/clearance.md``), 0..1000 (0: fixed ``D``).
    junction_width_percent : int, default 0
        Medial clearance, width-adaptive: each junction box grows on every side by this
        percentage of the branch width at its junction pixel, 0..1000 (0: fixed box).
    spur_width_percent : int, default 0
        Medial clearance, width-adaptive: terminal pieces up to ``clearance_spur_length`` plus
        this percentage of the branch width at their junction are spurs, 0..1000 (0: fixed).

    Raises
    ------
    TypeError
        For a value of the wrong type (bool is not an integer here; the choices are strings) or
        an unknown parameter name.
    ValueError
        For an integer outside its range, a string that is not one of the choices, or
        ``junction_source="pruned"`` with ``overlap_rule="columns"``.
    """

    min_area: int = 150
    max_hole_area: int = 0
    junction_threshold: int = 13
    overlap_min_runs: int = 2
    overlap_radius: int = 30
    junction_box: int = 30
    min_spur_area: int = 20
    overlap_rule: str = "clearance"
    clearance: int = 30
    clearance_spur_length: int = 20
    junction_source: str = "auto"
    clearance_width_percent: int = 0
    junction_width_percent: int = 0
    spur_width_percent: int = 0

    def __post_init__(self) -> None:
        for name, (low, high) in PARAM_RANGES.items():
            object.__setattr__(self, name, check_int(name, getattr(self, name), low, high))
        for name, choices in PARAM_CHOICES.items():
            object.__setattr__(self, name, check_choice(name, getattr(self, name), choices))
        if self.junction_source == "auto":
            source = "pruned" if self.overlap_rule == "clearance" else "skeleton"
            object.__setattr__(self, "junction_source", source)
        if self.overlap_rule == "columns" and self.junction_source != "skeleton":
            raise BranchfilterValueError(
                f"junction_source={self.junction_source!r} needs overlap_rule='clearance' "
                "(the pruned skeleton exists only there); got overlap_rule='columns'"
            )

    @classmethod
    def from_preset(cls, preset: str | None = None, **params: int | str) -> FilterParams:
        """The parameters of ``preset`` (a name from :data:`PRESETS`), then ``params`` over them.

        >>> FilterParams.from_preset("paper").overlap_rule
        'columns'
        >>> FilterParams.from_preset("paper", junction_box=31).junction_box
        31
        """
        name = "default" if preset is None else check_choice("preset", preset, tuple(PRESETS))
        unknown = sorted(set(params) - {f.name for f in fields(cls)})
        if unknown:
            known = ", ".join(f.name for f in fields(cls))
            raise BranchfilterTypeError(
                f"unknown filter parameter(s) {', '.join(unknown)}; the parameters are {known}"
            )
        return cls(**{**PRESETS[name], **params})  # type: ignore[arg-type]

    def as_dict(self) -> dict[str, int | str]:
        """The parameters as a plain, JSON-ready dict."""
        return asdict(self)


@dataclass(frozen=True, eq=False, kw_only=True)
class FilterResult:
    """The layers of the filter for one mask (``(H, W)`` C-contiguous ``bool``).

    A layer not asked for (``layers=`` of :func:`branchfilter.filter_mask`) is None; the
    statistics are always complete.

    Attributes
    ----------
    mask_clean : ndarray of bool
        The input after the opening and small-component removal (stages 1 and 2).
    skeleton : ndarray of bool
        Zhang–Suen skeleton of ``mask_clean`` (stage 3, scikit-image's variant).
    junctions : ndarray of bool
        Skeleton pixels whose junction response reaches the threshold (stage 4).
    overlap_buffer : ndarray of bool
        Every pixel of the columns within ``overlap_radius`` of an overlap column (stage 5);
        with ``overlap_rule="clearance"``, the inscribed disks of the unsafe skeleton pixels.
    junction_buffer : ndarray of bool
        ``junctions`` dilated by a ``junction_box`` square (stage 6); with
        ``junction_source="pruned"``, the junctions of the spur-pruned skeleton instead.
    skeleton_refined : ndarray of bool
        The safe skeleton without spurs (stages 7 and 8).
    mask_filtered : ndarray of bool
        Components of the safe mask that hold refined skeleton (stage 9).
    column_runs : ndarray of int32
        ``N(x)``, the number of vertical foreground runs of ``mask_clean`` in each column.
    stats : dict
        ``skeleton_length``, ``refined_length``, ``safe_ratio``, ``junction_pixels``,
        ``junction_count``, ``overlap_columns``, ``removed_overlap_area``, ``removed_area``,
        ``clearance_conflicts`` and ``pruned_spurs`` (both 0 with ``overlap_rule="columns"``).
    params : FilterParams
        The parameters that produced this result.
    timings : dict
        Milliseconds per step, as the columns of the paper's Table 5: ``preprocess``
        (stages 1-2), ``skeletonize`` (3), ``junction`` (4), ``overlap`` (5), ``removal``
        (6-9) and ``output`` (statistics and output arrays).
    """

    mask_clean: NDArray[np.bool_] | None = None
    skeleton: NDArray[np.bool_] | None = None
    junctions: NDArray[np.bool_] | None = None
    overlap_buffer: NDArray[np.bool_] | None = None
    junction_buffer: NDArray[np.bool_] | None = None
    skeleton_refined: NDArray[np.bool_] | None = None
    mask_filtered: NDArray[np.bool_] | None = None
    column_runs: NDArray[np.int32]
    stats: dict[str, Any]
    params: FilterParams
    timings: dict[str, float] = field(default_factory=dict)
    #: Under medial clearance: the squared distance from each ``skeleton`` pixel (raster order)
    #: to the background of ``mask_clean``, which :meth:`branches` takes its widths from.
    _skeleton_squared: NDArray[np.uint32] | None = field(default=None, repr=False)

    def layer(self, name: str) -> NDArray[np.bool_]:
        """The layer ``name``; a ValueError if the call that made this result left it out."""
        array: NDArray[np.bool_] | None = getattr(self, name) if name in LAYER_NAMES else None
        if array is None:
            raise BranchfilterValueError(
                f"this result has no layer {name!r}: ask for it with layers=[...]"
            )
        return array

    def layers(self) -> dict[str, NDArray[np.bool_]]:
        """The image layers present, by name, in pipeline order."""
        return {n: getattr(self, n) for n in LAYER_NAMES if getattr(self, n) is not None}

    def branches(self, *, threads: int | None = None) -> BranchGraph:
        """The branch graph (:func:`branchfilter.branch_graph`) of the stage-3 ``skeleton``.

        Widths come from ``mask_clean`` (under medial clearance from the distances the filter
        already computed for it, which are the same), ``stable_fraction`` from
        ``skeleton_refined``; a ValueError if the call that made this result left one of these
        layers out (ask for ``layers=["branches", ...]``). It reads the layers as the filter
        made them: do not modify them in place first.
        """
        missing = [name for name in BRANCH_LAYERS if getattr(self, name) is None]
        if missing:
            raise BranchfilterValueError(
                f"this result has no layer {missing[0]!r}, which the branch graph reads: ask "
                'for layers=["branches", ...]'
            )
        return graph_of_layers(
            self.layer("skeleton"),
            self.layer("mask_clean"),
            self.layer("skeleton_refined"),
            threads,
            self._skeleton_squared,
        )
