"""Folds of medial clearance (``clearance_fold_percent``, ``docs/clearance.md``, "Folds").

The Rust core equals ``branchfilter.reference`` bit for bit at 1, 2 and 4 threads with drawn
percentages and hysteresis hints on hairpins (two close limbs joined at one end, one segment)
and other branch-like masks, and the drawn cases must often fold; property tests pin that a
larger percentage keeps at least as much and that the columns ignore it, and hand-drawn cases
show what it means.
"""

from __future__ import annotations

import itertools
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
    fold_params,
    fold_percents,
    hairpin_masks,
    stable_hints,
    thick_and_thin_masks,
)
from test_parity import assert_coverage, assert_same_result, record_coverage

# Minimum share of parity examples in which folds add conflicts (with a hint too): about half
# the lowest share measured over five random seeds (0.047 and 0.040).
COVERAGE = {"folds": 0.02, "hinted folds": 0.015}


def fold_masks() -> st.SearchStrategy[np.ndarray]:
    return st.one_of(*[hairpin_masks()] * 4, thick_and_thin_masks(), branch_masks())


def test_folds_match_reference_at_every_thread_count_with_coverage() -> None:
    seen: Counter[str] = Counter()

    @settings(max_examples=max(150, settings().max_examples), deadline=None)
    @given(data=st.data(), mask=fold_masks(), params=fold_params())
    def check(data: st.DataObject, mask: np.ndarray, params: dict[str, int | str]) -> None:
        hint = data.draw(st.one_of(st.none(), stable_hints(mask)))
        relief = 0 if hint is None else data.draw(st.integers(0, 12))
        threads = data.draw(st.sampled_from([1, 2, 4]))
        hinted = {"stable_hint": hint, "hint_relief": relief}
        fast = branchfilter.filter_mask(mask, threads=threads, **hinted, **params)
        assert_same_result(fast, reference.filter_mask(mask, **hinted, **params))
        unfolded = branchfilter.filter_mask(
            mask, **hinted, **{**params, "clearance_fold_percent": 0}
        )
        more = fast.stats["clearance_conflicts"] > unfolded.stats["clearance_conflicts"]
        record_coverage(seen, {"folds": more, "hinted folds": more and hint is not None})

    check()
    assert_coverage(seen, COVERAGE)


@settings(max_examples=60, deadline=None)
@given(mask=fold_masks(), params=fold_params(), more=st.integers(1, 500))
def test_a_larger_percentage_keeps_at_least_as_much(
    mask: np.ndarray, params: dict[str, int | str], more: int
) -> None:
    # 0 is off, beyond every percentage.
    percent = max(int(params["clearance_fold_percent"]), 1)
    base = branchfilter.filter_mask(mask, **{**params, "clearance_fold_percent": percent})
    looser = 0 if percent + more > 1000 else percent + more
    out = branchfilter.filter_mask(mask, **{**params, "clearance_fold_percent": looser})
    assert out.stats["clearance_conflicts"] <= base.stats["clearance_conflicts"]
    assert not (base.mask_filtered & ~out.mask_filtered).any()


@settings(max_examples=30)
@given(mask=fold_masks(), percent=fold_percents())
def test_folds_have_no_effect_with_the_columns_rule(mask: np.ndarray, percent: int) -> None:
    paper = branchfilter.filter_mask(mask, preset="paper")
    folded = branchfilter.filter_mask(mask, preset="paper", clearance_fold_percent=percent)
    assert_same_result(folded, paper)


def hairpin(gap: int, width: int = 9, length: int = 150) -> np.ndarray:
    """Two horizontal limbs ``gap`` px apart, joined at the right end."""
    mask = np.zeros((80, length + 40), np.uint8)
    top, bottom = 20, 20 + gap + width
    cv2.polylines(
        mask,
        [np.array([(10, top), (length, top), (length, bottom), (10, bottom)])],
        False,
        1,
        width,
    )
    return mask


def test_a_hairpin_within_reach_folds_and_an_open_one_does_not() -> None:
    # Centre lines 18 px apart, radius 4 or 5: within D = 30, one segment.
    close = hairpin(9)
    plain = branchfilter.filter_mask(close, clearance_fold_percent=0)
    assert plain.stats["clearance_conflicts"] == 0 and plain.mask_filtered.sum() > 2000
    folded = branchfilter.filter_mask(close, clearance_fold_percent=200)
    # Both limbs conflict but at the bend (fewer than 2 max(c, w) steps from a pixel within
    # reach).
    assert folded.stats["clearance_conflicts"] > 150
    assert folded.mask_filtered.sum() < plain.mask_filtered.sum() / 4
    # 60 px apart: beyond D + r, nothing folds.
    wide = branchfilter.filter_mask(hairpin(51), clearance_fold_percent=200)
    assert wide.stats["clearance_conflicts"] == 0
    # A straight limb never folds, whatever the percentage.
    bar = np.zeros((60, 200), np.uint8)
    bar[25:34, 10:190] = 1
    assert (
        branchfilter.filter_mask(bar, clearance_fold_percent=100).stats["clearance_conflicts"] == 0
    )


@settings(max_examples=60, deadline=None)
@given(
    data=st.data(),
    mask=fold_masks(),
    params=fold_params(),
    more=st.integers(1, 30),
    wider=st.integers(1, 200),
)
def test_more_clearance_or_width_or_less_relief_with_folds_keeps_less(
    data: st.DataObject, mask: np.ndarray, params: dict[str, int | str], more: int, wider: int
) -> None:
    # The fold's step limit depends on neither D, the relief nor the widened radius: a larger
    # reach only adds folds, as it only adds conflicts between segments.
    relief = data.draw(st.integers(0, 12))
    hint = {"stable_hint": data.draw(stable_hints(mask)), "hint_relief": relief}
    base = branchfilter.filter_mask(mask, **hint, **params)
    grown = {
        "clearance": min(65535, int(params["clearance"]) + more),
        "clearance_width_percent": min(1000, int(params["clearance_width_percent"]) + wider),
        "hint_relief": max(0, relief - more),
    }
    for name, value in grown.items():
        out = branchfilter.filter_mask(mask, **{**hint, **params, name: value})
        assert out.stats["clearance_conflicts"] >= base.stats["clearance_conflicts"]
        assert not (out.skeleton_refined & ~base.skeleton_refined).any()
        assert not (out.mask_filtered & ~base.mask_filtered).any()


def test_a_hook_folds_at_every_larger_clearance() -> None:
    # A hooked stroke whose hook folds at D = 3: a larger D keeps no more (core and reference).
    rows = ["111111110", "111111111", "000011111", "001111110", "011111000", "111110000"]
    rows += ["111000000", "110000000"]
    mask = np.zeros((24, 24), np.uint8)
    mask[: len(rows), :9] = [[int(c) for c in row] for row in rows]
    params = {
        "min_area": 0,
        "junction_threshold": 14,
        "overlap_radius": 0,
        "junction_box": 1,
        "min_spur_area": 0,
        "clearance_spur_length": 0,
        "junction_source": "skeleton",
        "clearance_fold_percent": 150,
    }
    kept = []
    for d in range(3, 9):
        result = branchfilter.filter_mask(mask, clearance=d, **params)
        assert_same_result(result, reference.filter_mask(mask, clearance=d, **params))
        kept.append(result.mask_filtered)
    assert kept[0].sum() > 0
    for near, far in itertools.pairwise(kept):
        assert not (far & ~near).any()


def test_folds_are_on_by_default_and_off_in_the_paper() -> None:
    assert branchfilter.PRESETS["paper"]["clearance_fold_percent"] == 0
    assert FilterParams().clearance_fold_percent == 150
    assert reference.DEFAULTS["clearance_fold_percent"] == 150
    # The default folds the close hairpin as 150 % does, in the core and the reference.
    default = branchfilter.filter_mask(hairpin(9))
    explicit = branchfilter.filter_mask(hairpin(9), clearance_fold_percent=150)
    assert default.stats == explicit.stats and default.stats["clearance_conflicts"] > 0
    assert_same_result(default, reference.filter_mask(hairpin(9)))


@pytest.mark.parametrize("bad", [-1, 1001, 2.5, "100"])
def test_a_bad_percentage_is_refused_on_both_sides(bad: object) -> None:
    mask = hairpin(9)
    for run in (branchfilter.filter_mask, reference.filter_mask):
        with pytest.raises((ValueError, TypeError), match="clearance_fold_percent"):
            run(mask, clearance_fold_percent=bad)


def test_cli_takes_the_percentage(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "hairpin.png"
    cv2.imwrite(str(path), hairpin(9) * 255)
    argv = ["filter", str(path), "-o", str(tmp_path / "out")]
    assert main([*argv, "--clearance-fold-percent", "0"]) == 0
    assert "refined_length=294 " in capsys.readouterr().out
    assert main([*argv]) == 0
    assert "refined_length=294 " not in capsys.readouterr().out
    assert main([*argv, "--clearance-fold-percent", "1001"]) == 2
    assert "clearance_fold_percent" in capsys.readouterr().err
