"""The filter's runtime contract, generated from the Rust core (``rust/src/contract.rs``).

Do not edit: rebuild the extension and run ``.venv/bin/python scripts/gen_contract.py``.
``tests/test_contract.py`` fails while this file differs from what ``branchfilter._core``
exports.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Allowed ``(low, high)`` of every integer parameter (``docs/filter.md``).
PARAM_RANGES: dict[str, tuple[int, int]] = {
    "min_area": (0, 2147483647),
    "max_hole_area": (0, 2147483647),
    "junction_threshold": (9, 18),
    "overlap_min_runs": (1, 2147483647),
    "overlap_radius": (0, 2147483647),
    "junction_box": (1, 2147483647),
    "min_spur_area": (0, 2147483647),
    "clearance": (0, 65535),
    "clearance_spur_length": (0, 2147483647),
    "clearance_width_percent": (0, 1000),
    "junction_width_percent": (0, 1000),
    "spur_width_percent": (0, 1000),
    "junction_merge_percent": (0, 1000),
    "clearance_fold_percent": (0, 1000),
}

#: Accepted values of every string parameter, the default first.
PARAM_CHOICES: dict[str, tuple[str, ...]] = {
    "overlap_rule": ("clearance", "columns"),
    "junction_source": ("auto", "pruned", "skeleton"),
}

#: Named parameter sets, as the values they set over the defaults: ``"default"`` is the
#: product's (medial clearance, pruned junctions); ``"paper"`` is every value of the paper's
#: Algorithm A1, bit for bit.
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
        "junction_merge_percent": 0,
        "clearance_fold_percent": 0,
    },
}

#: The command line's help of each parameter's option (``N`` is its value).
PARAM_HELP: dict[str, str] = {
    "min_area": "stage 2: after the opening, remove 8-connected components of at most N pixels",
    "max_hole_area": "stage 2: then fill holes in the mask of at most N pixels (0: none)",
    "junction_threshold": (
        "stage 4: a skeleton pixel is a junction when 10 + its number of skeleton neighbours "
        "reaches N, 9..18 (13: at least three neighbours)"
    ),
    "overlap_min_runs": (
        "stage 5: a column crossing at least N separate vertical runs of foreground is an overlap "
        "column"
    ),
    "overlap_radius": "stage 5: also remove N columns on each side of every overlap column",
    "junction_box": "stage 6: side in pixels of the square removed around each junction pixel",
    "min_spur_area": "stage 8: remove spurs, pieces of the safe skeleton of at most N pixels",
    "overlap_rule": (
        "stage 5: 'columns' (the paper: columns crossing several runs) or 'clearance' (medial "
        "clearance: skeleton pixels with another branch within --clearance pixels)"
    ),
    "clearance": "medial clearance: free distance in pixels required around the skeleton",
    "clearance_spur_length": (
        "medial clearance: prune skeleton end pieces of at most N pixels at a junction first"
    ),
    "junction_source": (
        "stage 6: box the junctions of the spur-'pruned' skeleton or of the 'skeleton' ('pruned' "
        "needs --overlap-rule clearance; 'auto': pruned with clearance, else skeleton)"
    ),
    "clearance_width_percent": (
        "medial clearance: grow the other branch's radius by N % of its local width (0: fixed)"
    ),
    "junction_width_percent": (
        "medial clearance: grow each junction box on every side by N % of the branch width at its "
        "junction (0: fixed)"
    ),
    "spur_width_percent": (
        "medial clearance: the spur limit is --clearance-spur-length plus N % of the branch width "
        "at the spur's junction (0: fixed)"
    ),
    "junction_merge_percent": (
        "medial clearance: junctions joined by a skeleton piece of at most N % of the branch width "
        "at its junctions are one junction (0: no merging)"
    ),
    "clearance_fold_percent": (
        "medial clearance: a segment that turns back within reach conflicts with itself where the "
        "way between two pixels along it is more than N % of the way straight across and of the "
        "branch width (0: never)"
    ),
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
BRANCH_LAYERS = (
    "mask_clean",
    "skeleton",
    "skeleton_refined",
)

#: The entries of :attr:`FilterResult.timings`, the columns of the paper's Table 5.
TIMING_NAMES = (
    "preprocess",
    "skeletonize",
    "junction",
    "overlap",
    "removal",
    "output",
)

#: ``(foreground share, branches)`` of the rows of the paper's Table 5.
TABLE5 = (
    (0.1, 10),
    (0.2, 8),
    (0.3, 6),
    (0.5, 4),
    (0.8, 2),
)

#: The foreground shares the paper's Table 5 reports for those rows (pixel counts / 720x1280).
TABLE5_REPORTED = (0.104, 0.204, 0.302, 0.221, 0.1)

#: The "Parameters" section of :class:`FilterParams`'s docstring.
PARAMETERS_DOC = """\
Parameters
----------
min_area : int, default 150
    Stage 2: 8-connected components with at most this many pixels are removed.
max_hole_area : int, default 0
    Stage 2: holes (8-connected components of the background that do not reach the image's edge)
    of at most this many pixels are filled (0: none). A hole becomes a loop of the skeleton, and
    so two false junctions.
junction_threshold : int, default 13
    Stage 4: response of ``[[1,1,1],[1,10,1],[1,1,1]]`` that marks a junction, 9..18 (13: a
    skeleton pixel with at least three skeleton neighbours).
overlap_min_runs : int, default 2
    Stage 5: a column with at least this many vertical foreground runs is an overlap column.
overlap_radius : int, default 30
    Stage 5: overlap columns are widened by this many columns on each side.
junction_box : int, default 30
    Stage 6: side of the square (OpenCV anchor ``k // 2``) stamped around each junction pixel.
min_spur_area : int, default 20
    Stage 8: 8-connected skeleton pieces with at most this many pixels are removed.
overlap_rule : {"clearance", "columns"}, default "clearance"
    Stage 5: medial clearance (``docs/clearance.md``): a skeleton pixel is unsafe when another
    branch's body comes within ``clearance`` pixels of it, in any direction; or the paper's
    overlap columns.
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
    Medial clearance, width-adaptive: in the conflict test the other branch's radius grows by
    this percentage of its local width (``docs/clearance.md``), 0..1000 (0: fixed ``D``).
junction_width_percent : int, default 0
    Medial clearance, width-adaptive: each junction box grows on every side by this percentage
    of the branch width at its junction pixel, 0..1000 (0: fixed box).
spur_width_percent : int, default 0
    Medial clearance, width-adaptive: terminal pieces up to ``clearance_spur_length`` plus this
    percentage of the branch width at their junction are spurs, 0..1000 (0: fixed).
junction_merge_percent : int, default 0
    Medial clearance: junctions joined by a skeleton piece of at most this percentage of the
    branch width at its junctions are one junction, the piece boxed with them (a crossing's two
    forks become one), 0..1000 (0: no merging).
clearance_fold_percent : int, default 150
    Medial clearance: a segment pixel also conflicts with a pixel of its own segment that is
    within reach when the steps between them along the segment are more than this percentage of
    their Chebyshev distance and of the branch width, where a segment turns back on itself (two
    close branches joined at one end), 0..1000 (0: never).
"""


@dataclass(frozen=True, kw_only=True)
class ParamFields:
    """The fields of :class:`branchfilter.FilterParams`, with their defaults."""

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
    junction_merge_percent: int = 0
    clearance_fold_percent: int = 150
