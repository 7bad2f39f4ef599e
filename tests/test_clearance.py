"""Medial clearance (``overlap_rule="clearance"``, ``docs/clearance.md``).

The Rust core equals ``branchfilter.reference`` bit for bit (scikit-image 0.26, OpenCV 5) at
1, 2 and 4 threads, with drawn parameters; the coverage of the interesting cases is counted and
must not be rare. Hand-drawn cases pin the rule's meaning, property tests its invariants, and the
new parameters get clear errors.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import branchfilter
from branchfilter import FilterParams, _core, reference
from branchfilter.cli import main

from strategies import branch_masks, clearance_params, masks
from test_parity import assert_coverage, assert_same_result, record_coverage

# Minimum share of parity examples showing each case: about half the lowest share measured over
# five random seeds of 300 examples (measured ranges in the comments).
COVERAGE = {
    "spurs pruned": 0.03,  # 0.05-0.17
    "conflicts": 0.06,  # 0.12-0.29
    "conflict-free segments": 0.035,  # 0.07-0.19
    "refined pixels survive": 0.15,  # 0.29-0.45
    "mask survives partly": 0.06,  # 0.12-0.22
    "pruned junctions differ": 0.02,  # 0.04-0.11
}


def coverage(result: branchfilter.FilterResult, params: dict[str, int | str]) -> dict[str, bool]:
    stats = result.stats
    boxed_pruned = params["junction_source"] == "pruned" and stats["pruned_spurs"] > 0
    kept = result.mask_filtered.sum()
    return {
        "spurs pruned": stats["pruned_spurs"] > 0,
        "conflicts": stats["clearance_conflicts"] > 0,
        # Some segment pixels are in conflict and some are not.
        "conflict-free segments": 0 < stats["clearance_conflicts"] and stats["refined_length"] > 0,
        "refined pixels survive": stats["refined_length"] > 0,
        "mask survives partly": 0 < kept < result.mask_clean.sum(),
        "pruned junctions differ": bool(
            boxed_pruned
            and not np.array_equal(
                result.junction_buffer,
                reference.junction_buffer(
                    result.junctions.astype(np.uint8), int(params["junction_box"])
                ).astype(bool),
            )
        ),
    }


def test_clearance_matches_reference_at_every_thread_count_with_coverage() -> None:
    seen: Counter[str] = Counter()

    @settings(max_examples=max(300, settings().max_examples))
    @given(mask=masks(), params=clearance_params(), threads=st.sampled_from([1, 2, 4]))
    def check(mask: np.ndarray, params: dict[str, int | str], threads: int) -> None:
        fast = branchfilter.filter_mask(mask, threads=threads, **params)
        assert_same_result(fast, reference.filter_mask(mask, **params))
        record_coverage(seen, coverage(fast, params))

    check()
    assert_coverage(seen, COVERAGE)


@settings(max_examples=60)
@given(mask=branch_masks(max_side=96), clearance=st.integers(0, 65535), spurs=st.integers(0, 99))
def test_clearance_options_have_no_effect_with_the_columns_rule(
    mask: np.ndarray, clearance: int, spurs: int
) -> None:
    columns = branchfilter.filter_mask(
        mask, preset="paper", clearance=clearance, clearance_spur_length=spurs
    )
    assert_same_result(columns, branchfilter.filter_mask(mask, overlap_rule="columns"))
    assert columns.stats["clearance_conflicts"] == columns.stats["pruned_spurs"] == 0


@settings(max_examples=60)
@given(mask=branch_masks(max_side=96), params=clearance_params(), more=st.integers(1, 30))
def test_more_clearance_keeps_less(
    mask: np.ndarray, params: dict[str, int | str], more: int
) -> None:
    near = branchfilter.filter_mask(mask, **params)
    farther = min(65535, int(params["clearance"]) + more)
    far = branchfilter.filter_mask(mask, **{**params, "clearance": farther})
    # A larger D can only add conflicts; the refined skeleton and the mask only shrink.
    assert far.stats["clearance_conflicts"] >= near.stats["clearance_conflicts"]
    assert not (far.skeleton_refined & ~near.skeleton_refined).any()
    assert not (far.mask_filtered & ~near.mask_filtered).any()


@settings(max_examples=60)
@given(mask=masks(), params=clearance_params())
def test_clearance_layers_nest(mask: np.ndarray, params: dict[str, int | str]) -> None:
    r = branchfilter.filter_mask(mask, **params)
    # The inscribed disks lie inside the mask; the refined skeleton outside the junction boxes.
    assert not (r.overlap_buffer & ~r.mask_clean).any()
    assert not (r.skeleton_refined & ~r.skeleton).any()
    assert not (r.skeleton_refined & r.junction_buffer).any()
    assert not (r.mask_filtered & (r.overlap_buffer | r.junction_buffer)).any()
    assert r.stats["removed_overlap_area"] == int(r.overlap_buffer.sum())
    assert r.stats["clearance_conflicts"] <= r.stats["skeleton_length"]


def bars(gap: int, thickness: int = 7, length: int = 150) -> np.ndarray:
    """Two horizontal bars ``gap`` pixels apart (background rows between them)."""
    mask = np.zeros((2 * thickness + gap + 20, length + 20), bool)
    mask[10 : 10 + thickness, 10 : 10 + length] = True
    mask[10 + thickness + gap : 10 + 2 * thickness + gap, 10 : 10 + length] = True
    return mask


@pytest.mark.parametrize("gap", [5, 20, 40, 80])
def test_parallel_bars_are_kept_exactly_when_they_are_far_enough_apart(gap: int) -> None:
    mask = bars(gap)
    clearance = 30
    r = branchfilter.filter_mask(mask, overlap_rule="clearance", clearance=clearance)
    assert_same_result(
        r, reference.filter_mask(mask, overlap_rule="clearance", clearance=clearance)
    )
    # The centre lines are gap + 7 apart, and each bar's radius is 4 (k = 16): a conflict
    # needs gap + 7 <= 30 + 4.
    if gap + 7 <= clearance + 4:
        assert r.stats["refined_length"] == 0 and not r.mask_filtered.any()
    else:
        assert r.stats["clearance_conflicts"] == 0
        assert r.stats["safe_ratio"] == 1.0
    # The paper's columns remove both bars at every gap.
    assert branchfilter.filter_mask(mask, preset="paper").stats["refined_length"] == 0


def test_a_wavy_vertical_trunk_is_kept() -> None:
    mask = np.zeros((400, 200), np.uint8)
    ys = np.arange(400)
    for y in ys:
        x = int(100 + 40 * math.sin(y / 25))
        mask[y, x - 6 : x + 7] = 1
    columns = branchfilter.filter_mask(mask, preset="paper")
    clearance = branchfilter.filter_mask(mask, overlap_rule="clearance")
    assert_same_result(clearance, reference.filter_mask(mask, overlap_rule="clearance"))
    assert columns.stats["safe_ratio"] < 0.5
    assert clearance.stats["clearance_conflicts"] == 0
    assert clearance.stats["safe_ratio"] == 1.0


def test_a_mask_without_background_is_all_conflict() -> None:
    # k = +inf everywhere: any two segments conflict and the disks cover the image.
    mask = np.ones((60, 90), np.uint8)
    for params in ({"min_area": 0}, {"min_area": 0, "junction_threshold": 12}):
        p = {"overlap_rule": "clearance", "clearance_spur_length": 0, **params}
        fast, ref = branchfilter.filter_mask(mask, **p), reference.filter_mask(mask, **p)
        assert_same_result(fast, ref)
        if fast.stats["clearance_conflicts"]:
            assert fast.overlap_buffer.all()


def test_pruned_junction_source_boxes_the_pruned_junctions() -> None:
    # A bar with a short stub: the stub is a spur, so J_p has no junction where J has one.
    mask = np.zeros((60, 200), np.uint8)
    mask[30:37, 10:190] = 1
    mask[22:30, 100:107] = 1
    base = {"overlap_rule": "clearance", "min_spur_area": 5}
    skeleton_boxes = branchfilter.filter_mask(mask, junction_source="skeleton", **base)
    pruned_boxes = branchfilter.filter_mask(mask, junction_source="pruned", **base)
    for r, source in ((skeleton_boxes, "skeleton"), (pruned_boxes, "pruned")):
        assert_same_result(r, reference.filter_mask(mask, junction_source=source, **base))
    assert skeleton_boxes.stats["junction_count"] >= 1
    assert pruned_boxes.stats["pruned_spurs"] >= 1
    assert skeleton_boxes.junction_buffer.any() and not pruned_boxes.junction_buffer.any()
    assert pruned_boxes.stats["refined_length"] > skeleton_boxes.stats["refined_length"]


def test_reference_distances_are_exact() -> None:
    rng = np.random.default_rng(4)
    mask = (rng.random((23, 31)) < 0.9).astype(np.uint8)
    k = reference.squared_distance_to_background(mask)
    assert k is not None
    background = np.argwhere(mask == 0)
    for (y, x), value in np.ndenumerate(k):
        assert value == ((background - (y, x)) ** 2).sum(axis=1).min()
    assert reference.squared_distance_to_background(np.ones((3, 4), np.uint8)) is None


def test_filter_object_and_stats_carry_the_new_parameters() -> None:
    f = branchfilter.Filter(overlap_rule="clearance", clearance=12, junction_source="pruned")
    result = f(bars(40))
    assert result.params.as_dict()["overlap_rule"] == "clearance"
    assert result.params.clearance == 12
    assert set(result.stats) == set(branchfilter.STAT_NAMES)


def test_the_core_checks_what_it_is_given() -> None:
    mask = np.zeros((8, 8), np.uint8)
    args = (mask,)
    with pytest.raises(ValueError, match="overlap_rule must be one of"):
        _core.filter_mask(*args, overlap_rule="Clearance")
    with pytest.raises(ValueError, match="junction_source must be one of"):
        _core.filter_mask(*args, overlap_rule="clearance", junction_source="")
    with pytest.raises(ValueError, match="junction_source"):
        _core.filter_mask(*args, overlap_rule="columns", junction_source="pruned")
    with pytest.raises(ValueError, match="clearance must be"):
        _core.filter_mask(*args, overlap_rule="clearance", clearance=70000)


def test_parameters_round_trip_through_the_dataclass() -> None:
    p = FilterParams(overlap_rule="clearance", junction_source="pruned", clearance=0)
    assert FilterParams(**p.as_dict()) == p


def test_cli_takes_the_rule_as_a_choice(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    import cv2

    path = tmp_path / "bars.png"
    cv2.imwrite(str(path), bars(60).astype(np.uint8) * 255)
    argv = ["filter", str(path), "-o", str(tmp_path / "out"), "--overlap-rule", "clearance"]
    assert main([*argv, "--clearance", "20", "--junction-source", "pruned"]) == 0
    assert "safe_ratio=1.000" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, "--junction-source", "J"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'J'" in capsys.readouterr().err
    # A combination the parameters refuse is one line and exit code 2.
    assert main([*argv[:4], "--overlap-rule", "columns", "--junction-source", "pruned"]) == 2
    assert "junction_source" in capsys.readouterr().err
