"""Invariants of the thinning kernels and the filter, on branch-like masks."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

import branchfilter

from strategies import branch_masks, filter_params, masks
from test_parity import assert_same_result

KERNELS = {"skeletonize": branchfilter.skeletonize, "thin": branchfilter.thin}
kernels = st.sampled_from(sorted(KERNELS))


def components(mask: np.ndarray) -> int:
    return int(cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)[0]) - 1


@given(mask=masks(), kernel=kernels)
def test_thinning_stays_inside_the_mask(mask: np.ndarray, kernel: str) -> None:
    thinned = KERNELS[kernel](mask)
    assert not (thinned & (mask == 0)).any()


@given(mask=masks(), kernel=kernels)
def test_thinning_is_idempotent(mask: np.ndarray, kernel: str) -> None:
    once = KERNELS[kernel](mask)
    assert np.array_equal(KERNELS[kernel](once), once)


@given(mask=masks(), kernel=kernels)
def test_thinning_keeps_the_number_of_components(mask: np.ndarray, kernel: str) -> None:
    assert components(KERNELS[kernel](mask)) == components(mask)


@given(mask=masks(), params=filter_params())
def test_layers_nest_as_the_stages_say(mask: np.ndarray, params: dict[str, int]) -> None:
    r = branchfilter.filter_mask(mask, **params)
    assert not (r.skeleton & ~r.mask_clean).any()
    assert not (r.junctions & ~r.skeleton).any()
    assert not (r.skeleton_refined & ~r.skeleton).any()
    assert not (r.skeleton_refined & (r.overlap_buffer | r.junction_buffer)).any()
    assert not (r.mask_filtered & ~r.mask_clean).any()
    assert not (r.junctions & ~r.junction_buffer).any()
    # The overlap buffer is whole columns.
    assert (r.overlap_buffer == r.overlap_buffer[:1]).all()
    assert 0.0 <= r.stats["safe_ratio"] <= 1.0


@st.composite
def layouts(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    """A mask and the same mask in another dtype, byte order or memory layout."""
    mask = draw(branch_masks(max_side=96)).astype(bool)
    form = draw(
        st.sampled_from(
            [
                "fortran",
                "reversed",
                "strided",
                "uint8-255",
                ">i4",
                "<u2",
                "int64",
                "float16",
                ">f8",
                "float32-negative",
                "bool-bytes",
            ]
        )
    )
    if form == "fortran":
        return mask, np.asfortranarray(mask)
    if form == "reversed":
        # A view with negative strides of a flipped copy reads back as the original mask.
        return mask, np.ascontiguousarray(mask[::-1, ::-1])[::-1, ::-1]
    if form == "strided":
        big = np.zeros((mask.shape[0] * 2, mask.shape[1] * 3), bool)
        big[::2, ::3] = mask
        return mask, big[::2, ::3]
    if form == "uint8-255":
        return mask, mask.astype(np.uint8) * 255
    if form == "float32-negative":
        return mask, mask.astype(np.float32) * -0.5
    if form == "bool-bytes":
        # bool storage holding bytes other than 0 and 1 still counts as foreground.
        return mask, (mask.astype(np.uint8) * 7).view(bool)
    return mask, mask.astype(np.dtype(form.replace("float16", "<f2")))


@given(pair=layouts(), params=filter_params())
def test_result_does_not_depend_on_layout_byte_order_or_dtype(
    pair: tuple[np.ndarray, np.ndarray], params: dict[str, int]
) -> None:
    mask, other = pair
    before = other.copy()
    assert_same_result(
        branchfilter.filter_mask(other, **params), branchfilter.filter_mask(mask, **params)
    )
    assert np.array_equal(branchfilter.skeletonize(other), branchfilter.skeletonize(mask))
    assert np.array_equal(branchfilter.thin(other), branchfilter.thin(mask))
    assert np.array_equal(other, before) and other.dtype == before.dtype


def test_python_threads_calling_at_once_agree_with_one_thread() -> None:
    rng = np.random.default_rng(7)
    frames = []
    for _ in range(8):
        frame = np.zeros((240, 320), np.uint8)
        for _ in range(6):
            pts = rng.integers(-20, 340, size=(3, 2)).astype(np.int32)
            cv2.polylines(frame, [pts], False, 1, int(rng.integers(3, 12)))
        frames.append(frame)
    expected = [branchfilter.filter_mask(f, threads=1) for f in frames]
    with ThreadPoolExecutor(max_workers=4) as pool:
        results = list(pool.map(lambda f: branchfilter.filter_mask(f), frames * 4))
    for i, result in enumerate(results):
        assert_same_result(result, expected[i % len(frames)])


def test_edge_cases_of_shape() -> None:
    for shape in [(1, 1), (1, 50), (50, 1), (2, 2), (3, 300)]:
        for fill in (0, 1):
            mask = np.full(shape, fill, np.uint8)
            r = branchfilter.filter_mask(mask, min_area=0)
            assert r.mask_clean.shape == shape and r.column_runs.shape == (shape[1],)
            assert branchfilter.skeletonize(mask).shape == shape
    # A lone pixel survives thinning but not the opening.
    dot = np.zeros((5, 5), bool)
    dot[2, 2] = True
    assert np.array_equal(branchfilter.skeletonize(dot), dot)
    assert np.array_equal(branchfilter.thin(dot), dot)
    assert not branchfilter.filter_mask(dot, min_area=0).mask_clean.any()
