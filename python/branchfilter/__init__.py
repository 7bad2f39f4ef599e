"""branchfilter: real-time topology-guided structural filtering of tree-branch masks.

The filter of the paper's Algorithm A1 in Rust (``branchfilter._core``), bit-identical to the
plain numpy + OpenCV + scikit-image implementation in :mod:`branchfilter.reference`.
"""

from ._api import Filter, default_threads, filter_mask, skeletonize, thin
from ._contract import LAYER_NAMES, PRESETS, STAT_NAMES, TIMING_NAMES
from ._core import __version__
from ._types import FilterParams, FilterResult
from .errors import BranchfilterError, BranchfilterTypeError, BranchfilterValueError, ModelError
from .graph import BranchGraph, branch_graph
from .pipeline import Pipeline, PipelineResult

__all__ = [
    "LAYER_NAMES",
    "PRESETS",
    "STAT_NAMES",
    "TIMING_NAMES",
    "BranchGraph",
    "BranchfilterError",
    "BranchfilterTypeError",
    "BranchfilterValueError",
    "Filter",
    "FilterParams",
    "FilterResult",
    "ModelError",
    "Pipeline",
    "PipelineResult",
    "__version__",
    "branch_graph",
    "default_threads",
    "filter_mask",
    "skeletonize",
    "thin",
]
