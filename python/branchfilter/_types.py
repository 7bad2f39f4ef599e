"""The filter's parameters and result, shared by the Rust-backed API and the reference."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import _core
from ._contract import (
    BRANCH_LAYERS,
    LAYER_NAMES,
    PARAM_CHOICES,
    PARAM_RANGES,
    PARAMETERS_DOC,
    PRESETS,
    ParamFields,
)
from ._validation import check_choice, check_int
from .errors import BranchfilterTypeError, BranchfilterValueError
from .graph import BranchGraph, graph_of_layers

_DOC_HEAD = """Parameters of the topology-guided structural filter.

The defaults are the paper's values except in stage 5, which uses medial clearance, and in
stage 6, which boxes the junctions of the spur-pruned skeleton: on network masks the
paper's overlap columns remove nearly every branch of a frame with more than one.
``FilterParams.from_preset("paper")`` (or ``preset="paper"`` wherever parameters are taken)
gives the paper's filter exactly.

"""

_DOC_RAISES = """
Raises
------
TypeError
    For a value of the wrong type (bool is not an integer here; the choices are strings) or
    an unknown parameter name.
ValueError
    For an integer outside its range, a string that is not one of the choices, or
    ``junction_source="pruned"`` with ``overlap_rule="columns"``.
"""


@dataclass(frozen=True, kw_only=True)
class FilterParams(ParamFields):
    # The fields, their defaults and the docstring's "Parameters" section are generated from
    # the Rust core's table (``_contract.py``, ``rust/src/contract.rs``).
    __doc__ = _DOC_HEAD + PARAMETERS_DOC + _DOC_RAISES

    def __post_init__(self) -> None:
        for name, (low, high) in PARAM_RANGES.items():
            object.__setattr__(self, name, check_int(name, getattr(self, name), low, high))
        for name, choices in PARAM_CHOICES.items():
            object.__setattr__(self, name, check_choice(name, getattr(self, name), choices))
        # The core checks the rules between parameters and resolves junction_source="auto".
        resolved = _core.resolve_params(**self.as_dict())
        object.__setattr__(self, "junction_source", resolved["junction_source"])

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
        # Every value is an int or a str: no need for asdict's deep copy (a frame loop calls this).
        return {f.name: getattr(self, f.name) for f in fields(self)}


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
    junction_points : ndarray of int64, shape (n, 2)
        One ``(row, col)`` per junction of those stage 6 boxes, where its branches meet
        (``docs/filter.md``, "Junction points"), sorted; None unless asked for with
        ``layers=[..., "junction_points"]``.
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
    junction_points: NDArray[np.int64] | None = None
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
