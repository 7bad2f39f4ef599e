"""Junction points (``FilterResult.junction_points``, ``docs/filter.md``, "Junction points").

The parity suites compare the points with ``branchfilter.reference`` bit for bit on every
drawn example (``test_parity.assert_same_result``); here the drawn cases must often move a
point off its cluster's centroid, property tests pin at most one point per cluster inside the
image, and hand-drawn forks and crossings show what the points mean.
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
from branchfilter import reference
from test_junctions import boxed

from strategies import branch_masks, crossing_masks, merge_params, thick_and_thin_masks
from test_parity import EVERY, assert_coverage, assert_same_result, record_coverage

# Minimum share of examples in which some point is fitted away from its cluster's centroid, and
# in which two clusters' points join; about half the lowest share over five random seeds.
COVERAGE = {"point moved off the centroid": 0.13, "points joined": 0.015}


def centroids(junctions: np.ndarray) -> np.ndarray:
    """The rounded centroids ``(row, col)`` of the 8-connected clusters, sorted."""
    count, labels = cv2.connectedComponents(junctions.astype(np.uint8), connectivity=8)
    points = [
        tuple(math.floor(v.mean() + 0.5) for v in np.nonzero(labels == label))
        for label in range(1, count)
    ]
    return np.array(sorted(points), np.int64).reshape(-1, 2)


def point_masks() -> st.SearchStrategy[np.ndarray]:
    return st.one_of(crossing_masks(), thick_and_thin_masks(), branch_masks())


def test_points_match_reference_at_every_thread_count_with_coverage() -> None:
    seen: Counter[str] = Counter()

    @settings(max_examples=max(150, settings().max_examples))
    @given(mask=point_masks(), params=merge_params(), threads=st.sampled_from([1, 2, 4]))
    def check(mask: np.ndarray, params: dict[str, int | str], threads: int) -> None:
        fast = branchfilter.filter_mask(mask, threads=threads, layers=EVERY, **params)
        assert_same_result(fast, reference.filter_mask(mask, layers=EVERY, **params))
        clusters = centroids(boxed(fast))
        moved = not np.array_equal(fast.junction_points, clusters)
        joined = len(fast.junction_points) < len(clusters)
        record_coverage(seen, {"point moved off the centroid": moved, "points joined": joined})

    check()
    assert_coverage(seen, COVERAGE)


@settings(max_examples=60)
@given(mask=point_masks(), params=merge_params())
def test_at_most_one_point_per_boxed_cluster_inside_the_image(
    mask: np.ndarray, params: dict[str, int | str]
) -> None:
    result = branchfilter.filter_mask(mask, layers=EVERY, **params)
    points = result.junction_points
    clusters = len(centroids(boxed(result)))
    assert min(clusters, 1) <= len(points) <= clusters
    assert ((points >= 0) & (points < mask.shape)).all()
    assert [tuple(p) for p in points] == sorted(tuple(p) for p in points)


def bar(canvas: np.ndarray, a: tuple[float, float], b: tuple[float, float], width: int) -> None:
    """A bar of ``width`` px from ``a`` to ``b`` ((row, col)), drawn into ``canvas``."""
    cv2.line(canvas, (round(a[1]), round(a[0])), (round(b[1]), round(b[0])), 1, width)


def test_a_shallow_crossing_is_one_point_at_the_crossing() -> None:
    mask = np.zeros((200, 160), np.uint8)
    bar(mask, (10, 80), (190, 80), 13)
    dy, dx = 90 * math.cos(math.radians(30)), 90 * math.sin(math.radians(30))
    bar(mask, (100 - dy, 80 - dx), (100 + dy, 80 + dx), 13)
    result = branchfilter.filter_mask(mask, layers=EVERY, clearance=5)
    forks = centroids(boxed(result))
    assert len(forks) == 2
    assert all(math.dist(f, (100, 80)) > 6 for f in forks), "the skeleton forks off the crossing"
    (point,) = result.junction_points  # both forks are placed there, and join
    assert math.dist(point, (100, 80)) <= 3


def test_a_shallow_fork_is_placed_at_the_fork() -> None:
    mask = np.zeros((200, 160), np.uint8)
    bar(mask, (190, 80), (10, 80), 15)
    angle = math.radians(25)
    bar(mask, (110, 80), (110 - 90 * math.cos(angle), 80 + 90 * math.sin(angle)), 11)
    result = branchfilter.filter_mask(mask, layers=EVERY, clearance=5)
    (fork,) = centroids(boxed(result))
    assert math.dist(fork, (110, 80)) > 8, "the skeleton's junction is where the bodies part"
    (point,) = result.junction_points
    assert math.dist(point, (110, 80)) <= 4


def test_points_are_asked_for_like_a_layer() -> None:
    mask = np.zeros((120, 120), np.uint8)
    bar(mask, (10, 10), (110, 110), 9)
    bar(mask, (10, 110), (110, 10), 9)
    assert branchfilter.filter_mask(mask, layers=["mask_filtered"]).junction_points is None
    only = branchfilter.filter_mask(mask, layers=["junction_points"])
    assert only.mask_filtered is None and only.junction_points.tolist() == [[60, 60]]
    assert branchfilter.filter_mask(mask).junction_points is None, "never in the default"
    paper = branchfilter.filter_mask(mask, preset="paper", layers=["junction_points"])
    assert paper.junction_points.tolist() == [[60, 60]]
    with pytest.raises(ValueError, match="junction_points"):
        branchfilter.filter_mask(mask, layers=["junction_point"])


def test_no_junction_no_point() -> None:
    mask = np.zeros((60, 40), np.uint8)
    mask[5:55, 17:24] = 1
    points = branchfilter.filter_mask(mask, layers=["junction_points"]).junction_points
    assert points.shape == (0, 2) and points.dtype == np.int64
    assert reference.filter_mask(mask, layers=EVERY).junction_points.shape == (0, 2)
