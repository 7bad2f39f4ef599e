"""The Rust core equals branchfilter.reference bit for bit (scikit-image 0.26, OpenCV 5).

Every layer, ``column_runs`` and every statistic is compared separately, so a failure names the
first stage that differs. Parameters are drawn too: with the defaults, small masks often come out
of stage 2 empty or wholly inside the overlap buffer, and the later stages then agree trivially.
The coverage of the interesting cases is counted and must not be rare.
"""

from __future__ import annotations

from collections import Counter

import cv2
import numpy as np
import pytest
import skimage
from hypothesis import event, given, settings
from hypothesis import strategies as st
from skimage import data as skdata
from skimage.morphology import skeletonize as sk_skeletonize
from skimage.morphology import thin as sk_thin

import branchfilter
from branchfilter import LAYER_NAMES, PRESETS, STAT_NAMES, reference

from strategies import filter_params, masks

# What parity examples must show often enough to prove anything: name -> minimum share.
# About half the shares measured over random seeds (0.40, 0.28, 0.16, 0.31, 0.19).
COVERAGE = {
    "junctions": 0.25,
    "overlap columns": 0.15,
    "spurs removed": 0.08,
    "refined pixels survive": 0.15,
    "mask survives partly": 0.08,
}


def test_versions_that_define_bit_identity() -> None:
    assert skimage.__version__.startswith("0.26"), skimage.__version__
    assert cv2.__version__.startswith("5."), cv2.__version__


#: Every image layer and the junction points.
EVERY = [*LAYER_NAMES, "junction_points"]


def assert_same_result(fast: branchfilter.FilterResult, ref: branchfilter.FilterResult) -> None:
    for name in LAYER_NAMES:
        a, b = getattr(fast, name), getattr(ref, name)
        assert a.dtype == np.bool_ and a.flags.c_contiguous, name
        assert a.shape == b.shape, name
        assert np.array_equal(a, b), f"{name} differs in {np.count_nonzero(a != b)} pixels"
    assert fast.column_runs.dtype == np.int32
    assert np.array_equal(fast.column_runs, ref.column_runs), "column_runs differ"
    assert (fast.junction_points is None) == (ref.junction_points is None)
    if fast.junction_points is not None:
        assert fast.junction_points.dtype == np.int64 and fast.junction_points.shape[1:] == (2,)
        assert np.array_equal(fast.junction_points, ref.junction_points), "points differ"
    assert list(fast.stats) == list(STAT_NAMES)
    assert fast.stats == ref.stats
    for value in fast.stats.values():
        assert type(value) in (int, float)


def record_coverage(seen: Counter[str], flags: dict[str, bool]) -> None:
    """Counts one example and the coverage flags it sets (also as hypothesis events)."""
    seen["examples"] += 1
    for name, present in flags.items():
        if present:
            seen[name] += 1
            event(name)


def assert_coverage(seen: Counter[str], floors: dict[str, float]) -> None:
    """Every flag was set in at least its floor's share of the examples."""
    for name, share in floors.items():
        assert seen[name] >= share * seen["examples"], f"{name}: {seen[name]} of {seen['examples']}"


def coverage(result: branchfilter.FilterResult) -> dict[str, bool]:
    safe = result.skeleton & ~result.overlap_buffer & ~result.junction_buffer
    kept = result.mask_filtered.sum()
    return {
        "junctions": result.stats["junction_pixels"] > 0,
        "overlap columns": result.stats["overlap_columns"] > 0,
        "spurs removed": bool((safe & ~result.skeleton_refined).any()),
        "refined pixels survive": result.stats["refined_length"] > 0,
        "mask survives partly": 0 < kept < result.mask_clean.sum(),
    }


def test_filter_matches_reference_with_coverage() -> None:
    seen: Counter[str] = Counter()

    @settings(max_examples=max(600, settings().max_examples))
    @given(mask=masks(), params=filter_params())
    def check(mask: np.ndarray, params: dict[str, int | str]) -> None:
        fast = branchfilter.filter_mask(mask, layers=EVERY, **params)
        assert_same_result(fast, reference.filter_mask(mask, layers=EVERY, **params))
        record_coverage(seen, coverage(fast))

    check()
    assert_coverage(seen, COVERAGE)


@given(mask=masks())
def test_filter_matches_reference_with_defaults(mask: np.ndarray) -> None:
    assert_same_result(branchfilter.filter_mask(mask), reference.filter_mask(mask))


@given(mask=masks())
def test_paper_preset_is_the_paper_filter(mask: np.ndarray) -> None:
    paper = branchfilter.filter_mask(mask, preset="paper", layers=EVERY)
    assert paper.params.overlap_rule == "columns" and paper.params.junction_source == "skeleton"
    assert_same_result(paper, reference.filter_mask(mask, preset="paper", layers=EVERY))
    assert_same_result(paper, branchfilter.filter_mask(mask, layers=EVERY, **PRESETS["paper"]))
    assert_same_result(paper, branchfilter.filter_mask(mask, layers=EVERY, overlap_rule="columns"))


@given(mask=masks())
def test_skeletonize_matches_scikit_image(mask: np.ndarray) -> None:
    expected = sk_skeletonize(mask.astype(bool))
    assert np.array_equal(branchfilter.skeletonize(mask), expected)
    assert np.array_equal(branchfilter.skeletonize(mask, method="zhang"), expected)


@given(mask=masks(), max_num_iter=st.one_of(st.none(), st.integers(1, 6)))
def test_thin_matches_scikit_image(mask: np.ndarray, max_num_iter: int | None) -> None:
    expected = sk_thin(mask.astype(bool), max_num_iter=max_num_iter)
    assert np.array_equal(branchfilter.thin(mask, max_num_iter), expected)


@given(mask=masks(), threads=st.sampled_from([1, 2, 4]))
def test_opencv_methods_match_cv2_ximgproc(mask: np.ndarray, threads: int) -> None:
    as_255 = (mask != 0).astype(np.uint8) * 255
    for kind, kernel in [
        (cv2.ximgproc.THINNING_ZHANGSUEN, branchfilter.skeletonize),
        (cv2.ximgproc.THINNING_GUOHALL, branchfilter.thin),
    ]:
        expected = cv2.ximgproc.thinning(as_255, thinningType=kind) != 0
        assert np.array_equal(kernel(mask, method="opencv", threads=threads), expected)
    assert np.array_equal(
        branchfilter.skeletonize(mask, method="opencv"),
        reference.skeletonize(mask, method="opencv"),
    )


@settings(max_examples=100)
@given(mask=masks(), params=filter_params(), threads=st.sampled_from([2, 3, 4]))
def test_result_does_not_depend_on_thread_count(
    mask: np.ndarray, params: dict[str, int], threads: int
) -> None:
    serial = branchfilter.filter_mask(mask, threads=1, layers=EVERY, **params)
    fast = branchfilter.filter_mask(mask, threads=threads, layers=EVERY, **params)
    assert_same_result(fast, serial)
    for kernel in (branchfilter.skeletonize, branchfilter.thin):
        for method in ("opencv", None):
            options = {"method": method} if method else {}
            expected = kernel(mask, threads=1, **options)
            assert np.array_equal(kernel(mask, threads=threads, **options), expected)


def _real_masks() -> dict[str, np.ndarray]:
    """Images that ship with scikit-image, thresholded into masks of very different kinds."""
    return {
        "horse": ~skdata.horse(),
        "camera_dark": skdata.camera() < 80,
        "coins": skdata.coins() > 110,
        "text": skdata.text() < 100,
        "page": skdata.page() < 120,
        "blobs": skdata.binary_blobs(256, blob_size_fraction=0.05, volume_fraction=0.3, rng=1),
        "retina_vessels": skdata.retina()[..., 1] < 60,
    }


@pytest.mark.parametrize("name", sorted(_real_masks()))
def test_real_images_match_reference(name: str) -> None:
    mask = _real_masks()[name]
    assert np.array_equal(branchfilter.skeletonize(mask), sk_skeletonize(mask))
    assert np.array_equal(branchfilter.thin(mask), sk_thin(mask))
    for params in ({}, {"min_area": 20, "overlap_min_runs": 4, "junction_box": 15}):
        assert_same_result(
            branchfilter.filter_mask(mask, **params), reference.filter_mask(mask, **params)
        )
