"""Width-adaptive buffers of medial clearance (``docs/clearance.md``, "Width-adaptive buffers")
and stage 2's hole filling (``docs/filter.md``).

The Rust core equals ``branchfilter.reference`` bit for bit at 1, 2 and 4 threads with drawn
percentages on thick-and-thin, ragged masks, and the drawn cases must often change the result;
property tests pin what growing a percentage does, hand-drawn cases what the rule means, and
the new parameters get clear errors on both sides.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import branchfilter
from branchfilter import FilterParams, _core, reference
from branchfilter.cli import main

from strategies import (
    branch_masks,
    filter_params,
    hole_areas,
    masks,
    thick_and_thin_masks,
    width_params,
)
from test_parity import assert_coverage, assert_same_result, record_coverage

WIDTHS = ("clearance_width_percent", "junction_width_percent", "spur_width_percent")
# Minimum share of parity examples in which each option changes the result (against all three
# percentages at 0); about half the lowest share measured over five random seeds.
COVERAGE = {
    "more spurs pruned": 0.04,
    "more conflicts": 0.04,
    "larger junction boxes": 0.04,
    "holes filled": 0.04,
}


def widths_masks() -> st.SearchStrategy[np.ndarray]:
    return st.one_of(thick_and_thin_masks(), thick_and_thin_masks(), branch_masks())


def test_width_rule_matches_reference_at_every_thread_count_with_coverage() -> None:
    seen: Counter[str] = Counter()

    @settings(max_examples=max(200, settings().max_examples))
    @given(mask=widths_masks(), params=width_params(), threads=st.sampled_from([1, 2, 4]))
    def check(mask: np.ndarray, params: dict[str, int | str], threads: int) -> None:
        fast = branchfilter.filter_mask(mask, threads=threads, **params)
        assert_same_result(fast, reference.filter_mask(mask, **params))
        off = dict.fromkeys((*WIDTHS, "max_hole_area"), 0)
        fixed = branchfilter.filter_mask(mask, **{**params, **off})
        record_coverage(
            seen,
            {
                "more spurs pruned": fast.stats["pruned_spurs"] > fixed.stats["pruned_spurs"],
                "more conflicts": fast.stats["clearance_conflicts"]
                > fixed.stats["clearance_conflicts"],
                "larger junction boxes": bool(
                    (fast.junction_buffer & ~fixed.junction_buffer).any()
                ),
                "holes filled": bool((fast.mask_clean & ~fixed.mask_clean).any()),
            },
        )

    check()
    assert_coverage(seen, COVERAGE)


@settings(max_examples=60)
@given(mask=widths_masks(), params=width_params(), more=st.integers(1, 200))
def test_wider_clearance_and_boxes_keep_less(
    mask: np.ndarray, params: dict[str, int | str], more: int
) -> None:
    base = branchfilter.filter_mask(mask, **params)
    for name in ("clearance_width_percent", "junction_width_percent"):
        grown = {**params, name: min(1000, int(params[name]) + more)}
        wide = branchfilter.filter_mask(mask, **grown)
        # A larger radius or box only adds conflicts and box pixels: everything kept shrinks.
        assert wide.stats["clearance_conflicts"] >= base.stats["clearance_conflicts"]
        assert not (base.junction_buffer & ~wide.junction_buffer).any()
        assert not (wide.skeleton_refined & ~base.skeleton_refined).any()
        assert not (wide.mask_filtered & ~base.mask_filtered).any()


@settings(max_examples=40)
@given(mask=widths_masks(), percents=st.tuples(*[st.integers(0, 1000)] * 3))
def test_the_percentages_have_no_effect_with_the_columns_rule(
    mask: np.ndarray, percents: tuple[int, int, int]
) -> None:
    paper = branchfilter.filter_mask(mask, preset="paper")
    assert_same_result(
        branchfilter.filter_mask(mask, preset="paper", **dict(zip(WIDTHS, percents, strict=True))),
        paper,
    )


@settings(max_examples=80)
@given(mask=masks(), params=filter_params(), holes=hole_areas(), threads=st.sampled_from([1, 2]))
def test_holes_are_filled_the_same_under_the_paper_rule(
    mask: np.ndarray, params: dict[str, int | str], holes: int, threads: int
) -> None:
    fast = branchfilter.filter_mask(mask, threads=threads, max_hole_area=holes, **params)
    assert_same_result(fast, reference.filter_mask(mask, max_hole_area=holes, **params))
    # Filling only adds pixels, never any on the image's edge that the opening removed.
    plain = branchfilter.filter_mask(mask, **params)
    assert not (plain.mask_clean & ~fast.mask_clean).any()
    edge = np.ones(mask.shape, bool)
    edge[1:-1, 1:-1] = False
    assert np.array_equal(plain.mask_clean & edge, fast.mask_clean & edge)


def test_a_hole_is_filled_and_its_loop_junctions_are_gone() -> None:
    # A 15 px bar with a 3 x 3 hole: the skeleton loops round the hole, with two junctions.
    mask = np.zeros((40, 200), np.uint8)
    mask[12:27, 10:190] = 1
    mask[18:21, 99:102] = 0
    base = {"overlap_rule": "clearance", "junction_source": "pruned", "clearance_spur_length": 0}
    holed = branchfilter.filter_mask(mask, **base)
    filled = branchfilter.filter_mask(mask, max_hole_area=9, **base)
    for r, holes in ((holed, 0), (filled, 9)):
        assert_same_result(r, reference.filter_mask(mask, max_hole_area=holes, **base))
    assert holed.stats["junction_count"] >= 2 and filled.stats["junction_count"] == 0
    assert branchfilter.filter_mask(mask, max_hole_area=8, **base).stats["junction_count"] >= 2
    assert filled.stats["safe_ratio"] == 1.0 and holed.stats["safe_ratio"] < 0.8


def thick_bar_with_bump(bump: int) -> np.ndarray:
    """A 41 px thick horizontal bar with a square bump of ``bump`` px on its top edge."""
    mask = np.zeros((120, 260), np.uint8)
    mask[40:81, 10:250] = 1
    mask[40 - bump : 40, 125 : 125 + bump] = 1
    return mask


def test_a_bump_on_a_thick_branch_is_a_spur_at_its_width() -> None:
    # The bump's skeleton (22 px) reaches from the bar's centre line, 20 px inside, to the bump:
    # longer than the fixed 20 px limit, so it forks the bar, and the conflict between the two
    # halves removes half of the bar. With 50 % of the width (41 px) added to the limit it is a
    # spur and the bar is kept whole.
    mask = thick_bar_with_bump(8)
    base = {"overlap_rule": "clearance", "junction_source": "pruned"}
    fixed = branchfilter.filter_mask(mask, **base)
    wide = branchfilter.filter_mask(mask, spur_width_percent=50, **base)
    for r, percent in ((fixed, 0), (wide, 50)):
        assert_same_result(r, reference.filter_mask(mask, spur_width_percent=percent, **base))
    assert fixed.stats["pruned_spurs"] == 0 and fixed.stats["clearance_conflicts"] > 0
    assert wide.stats["pruned_spurs"] >= 1 and wide.stats["clearance_conflicts"] == 0
    assert not wide.junction_buffer.any()
    assert wide.stats["refined_length"] > 1.9 * fixed.stats["refined_length"]


def test_junction_boxes_grow_with_the_width_at_the_junction() -> None:
    # A thick bar forked by a thick arm: the box around each junction pixel grows by 100 % of
    # the width there (2 sqrt(k)) on every side.
    mask = np.zeros((120, 200), np.uint8)
    mask[70:91, 10:190] = 1
    mask[10:80, 90:111] = 1
    params = {"overlap_rule": "clearance", "junction_source": "skeleton", "junction_box": 1}
    r = branchfilter.filter_mask(mask, junction_width_percent=100, **params)
    assert_same_result(r, reference.filter_mask(mask, junction_width_percent=100, **params))
    ys, xs = np.nonzero(r.junctions)
    k = reference.squared_distance_to_background(r.mask_clean.astype(np.uint8), (ys, xs))
    assert k is not None
    expected = np.zeros_like(r.junction_buffer)
    for y, x, kk in zip(ys, xs, k, strict=True):
        e = int(np.floor(2 * np.sqrt(kk)))
        expected[max(0, y - e) : y + e + 1, max(0, x - e) : x + e + 1] = True
    assert np.array_equal(r.junction_buffer, expected)


def test_widening_rounds_down_exactly() -> None:
    assert reference.widening(9, 100) == 6 and reference.widening(9, 16) == 0
    assert reference.widening(9, 17) == 1  # 0.17 * 6 = 1.02
    assert reference.widening(None, 0) == 0 and reference.widening(None, 5) is None
    k = np.array([0, 1, 9, 10**9], np.int64)
    assert list(reference.widened(k, 50)) == [0, 4, 36, 4 * 10**9]
    assert list(reference.widened(k, 0)) == list(k)
    huge = reference.widened(np.array([2**61], np.int64), 1000)
    assert huge is not None and int(huge[0]) == 441 * 2**61


@pytest.mark.parametrize("name", (*WIDTHS, "max_hole_area", "junction_merge_percent"))
def test_the_percentages_are_checked_on_both_sides(name: str) -> None:
    too_big = 2**31 if name == "max_hole_area" else 1001
    with pytest.raises(ValueError, match=name):
        FilterParams(**{name: too_big})
    with pytest.raises(ValueError, match=name):
        FilterParams(**{name: -1})
    with pytest.raises(TypeError, match=name):
        FilterParams(**{name: True})
    with pytest.raises(TypeError, match=name):
        FilterParams(**{name: 1.5})
    args = (np.zeros((8, 8), np.uint8),)
    with pytest.raises((ValueError, OverflowError)):
        _core.filter_mask(*args, **{name: too_big})
    if name != "max_hole_area":
        with pytest.raises(ValueError, match=name):
            _core.filter_mask(*args, **{name: 1001})
    assert FilterParams(**{name: 1000}).as_dict()[name] == 1000
    assert branchfilter.PRESETS["paper"][name] == 0


def test_cli_takes_the_percentages(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    import cv2

    path = tmp_path / "bar.png"
    cv2.imwrite(str(path), thick_bar_with_bump(8) * 255)
    argv = ["filter", str(path), "-o", str(tmp_path / "out")]
    assert main([*argv]) == 0
    assert "refined_length=101 " in capsys.readouterr().out
    assert main([*argv, "--spur-width-percent", "50", "--junction-width-percent", "20"]) == 0
    assert "refined_length=200 " in capsys.readouterr().out
    assert main([*argv, "--clearance-width-percent", "1001"]) == 2
    assert "clearance_width_percent" in capsys.readouterr().err
