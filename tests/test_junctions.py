"""Junction merging (``junction_merge_percent``, ``docs/clearance.md``, "Junction merging").

The Rust core equals ``branchfilter.reference`` bit for bit at 1, 2 and 4 threads with drawn
percentages on thick-and-thin, ragged masks, and the drawn cases must often merge; property
tests pin that merging only adds to the junction boxes and has no effect under the paper's
columns, and hand-drawn cases show what it means: a crossing's two forks become one junction.
"""

from __future__ import annotations

import math
from collections import Counter

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import branchfilter
from branchfilter import FilterParams, reference
from branchfilter.cli import main

from strategies import (
    branch_masks,
    crossing_masks,
    merge_params,
    merge_percents,
    thick_and_thin_masks,
)
from test_parity import assert_coverage, assert_same_result, record_coverage

# Minimum share of parity examples in which merging changes the junction boxes; about half the
# lowest share measured over five random seeds.
COVERAGE = {"junctions merged": 0.03}


def merge_masks() -> st.SearchStrategy[np.ndarray]:
    return st.one_of(crossing_masks(), crossing_masks(), thick_and_thin_masks(), branch_masks())


def boxed(result: branchfilter.FilterResult) -> np.ndarray:
    """The junctions stage 6 boxes, recomputed with the reference (0/1 uint8): ``J`` under the
    paper's columns, else ``J_p`` or ``J`` (``junction_source``) with merging's bridges."""
    p = result.params
    skeleton, junctions = result.skeleton.astype(np.uint8), result.junctions.astype(np.uint8)
    if p.overlap_rule == "columns":
        return junctions
    k, pruned, pruned_junctions, _ = reference.spur_pruning(
        result.mask_clean.astype(np.uint8),
        skeleton,
        junctions,
        junction_threshold=p.junction_threshold,
        spur_length=p.clearance_spur_length,
        spur_width=p.spur_width_percent,
    )
    if p.junction_source == "pruned":
        skeleton, junctions = pruned, pruned_junctions
    return reference.merge_junctions(skeleton, junctions, k, p.junction_merge_percent)


def clusters(junctions: np.ndarray) -> int:
    return cv2.connectedComponents(junctions.astype(np.uint8), connectivity=8)[0] - 1


def test_merging_matches_reference_at_every_thread_count_with_coverage() -> None:
    seen: Counter[str] = Counter()

    @settings(max_examples=max(150, settings().max_examples))
    @given(mask=merge_masks(), params=merge_params(), threads=st.sampled_from([1, 2, 4]))
    def check(mask: np.ndarray, params: dict[str, int | str], threads: int) -> None:
        fast = branchfilter.filter_mask(mask, threads=threads, **params)
        assert_same_result(fast, reference.filter_mask(mask, **params))
        plain = branchfilter.filter_mask(mask, **{**params, "junction_merge_percent": 0})
        merged = bool((fast.junction_buffer & ~plain.junction_buffer).any())
        record_coverage(seen, {"junctions merged": merged})

    check()
    assert_coverage(seen, COVERAGE)


@settings(max_examples=50)
@given(mask=merge_masks(), params=merge_params(), more=st.integers(1, 300))
def test_merging_only_adds_to_the_boxes(
    mask: np.ndarray, params: dict[str, int | str], more: int
) -> None:
    base = branchfilter.filter_mask(mask, **params)
    grown = {
        **params,
        "junction_merge_percent": min(1000, int(params["junction_merge_percent"]) + more),
    }
    wide = branchfilter.filter_mask(mask, **grown)
    # Bridges join the boxed junctions; nothing else changes, so what is kept only shrinks.
    assert not (base.junction_buffer & ~wide.junction_buffer).any()
    assert not (wide.skeleton_refined & ~base.skeleton_refined).any()
    assert not (wide.mask_filtered & ~base.mask_filtered).any()
    assert wide.stats["clearance_conflicts"] == base.stats["clearance_conflicts"]
    assert wide.stats["junction_count"] == base.stats["junction_count"]


@settings(max_examples=30)
@given(mask=merge_masks(), percent=merge_percents())
def test_merging_has_no_effect_with_the_columns_rule(mask: np.ndarray, percent: int) -> None:
    paper = branchfilter.filter_mask(mask, preset="paper")
    assert_same_result(
        branchfilter.filter_mask(mask, preset="paper", junction_merge_percent=percent), paper
    )


def crossing(width: int = 17) -> np.ndarray:
    """Two straight bars of ``width`` px crossing at 60 degrees at (100, 100)."""
    mask = np.zeros((200, 200), np.uint8)
    dx, dy = round(90 * math.sin(math.pi / 6)), round(90 * math.cos(math.pi / 6))
    for side in (1, -1):
        cv2.line(mask, (100 - side * dx, 100 + dy), (100 + side * dx, 100 - dy), 1, width)
    return mask


PRUNED = {"overlap_rule": "clearance", "junction_source": "pruned"}


@pytest.mark.parametrize("width", [11, 17, 25])
def test_a_crossing_is_one_junction(width: int) -> None:
    # The skeleton of an X has two forks a short bridge apart; merged at 100 % of the width
    # they are one cluster, centred on the crossing (the skeleton is symmetric about it).
    mask = crossing(width)
    plain = branchfilter.filter_mask(mask, **PRUNED)
    merged = branchfilter.filter_mask(mask, junction_merge_percent=100, **PRUNED)
    for r, percent in ((plain, 0), (merged, 100)):
        assert_same_result(r, reference.filter_mask(mask, junction_merge_percent=percent, **PRUNED))
    before, after = boxed(plain), boxed(merged)
    assert clusters(before) == 2 and clusters(after) == 1
    ys, xs = np.nonzero(after)
    assert abs(ys.mean() - 100) <= 1.5 and abs(xs.mean() - 100) <= 1.5
    assert not (plain.junction_buffer & ~merged.junction_buffer).any()


def test_the_bridge_limit_is_the_width_at_the_junctions() -> None:
    # The bridge of a 25 px crossing is a few pixels long: a percentage too small for it
    # leaves the two forks apart.
    mask = crossing(25)
    r = branchfilter.filter_mask(mask, **PRUNED)
    skeleton, junctions = r.skeleton.astype(np.uint8), r.junctions.astype(np.uint8)
    k = np.full(mask.shape, -1, np.int64)
    ys, xs = np.nonzero(skeleton)
    k_at = reference.squared_distance_to_background(r.mask_clean.astype(np.uint8), (ys, xs))
    assert k_at is not None
    k[ys, xs] = k_at
    bridge = int((reference.merge_junctions(skeleton, junctions, k, 1000) & ~junctions).sum())
    assert bridge >= 1
    width = 2 * np.sqrt(k[junctions == 1].max())
    enough = int(np.ceil(100 * bridge / width))
    assert clusters(reference.merge_junctions(skeleton, junctions, k, enough)) == 1
    assert clusters(reference.merge_junctions(skeleton, junctions, k, enough - 1)) == 2
    assert clusters(reference.merge_junctions(skeleton, junctions, None, 1)) == 1  # k = +inf
    assert np.array_equal(reference.merge_junctions(skeleton, junctions, k, 0), junctions)


def test_far_forks_stay_apart() -> None:
    # Two forks 60 px apart on a 13 px bar: the piece between them is far longer than a width.
    mask = np.zeros((120, 240), np.uint8)
    mask[54:67, 5:235] = 1
    mask[5:60, 84:97] = 1
    mask[60:115, 144:157] = 1
    plain = branchfilter.filter_mask(mask, **PRUNED)
    merged = branchfilter.filter_mask(mask, junction_merge_percent=200, **PRUNED)
    assert_same_result(merged, reference.filter_mask(mask, junction_merge_percent=200, **PRUNED))
    assert clusters(boxed(plain)) == clusters(boxed(merged)) == 2
    assert np.array_equal(plain.junction_buffer, merged.junction_buffer)


def test_the_percentage_is_off_by_default_and_in_the_paper() -> None:
    # Its range is checked with the other percentages in test_width.py.
    assert branchfilter.PRESETS["paper"]["junction_merge_percent"] == 0
    assert FilterParams().junction_merge_percent == 0


def test_cli_takes_the_percentage(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "x.png"
    cv2.imwrite(str(path), crossing(17) * 255)
    argv = ["filter", str(path), "-o", str(tmp_path / "out")]
    assert main([*argv, "--junction-merge-percent", "100"]) == 0
    assert "junction_merge_percent" not in capsys.readouterr().err
    assert main([*argv, "--junction-merge-percent", "1001"]) == 2
    assert "junction_merge_percent" in capsys.readouterr().err
