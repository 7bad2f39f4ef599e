"""Frame loops: layer selection, the reusable Filter, buffer reuse, threads and fork safety."""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import branchfilter
from branchfilter import LAYER_NAMES, Filter
from branchfilter.synthetic import branch_scene, table5_scene

from strategies import filter_params, masks
from test_parity import assert_same_result


@settings(max_examples=100)
@given(mask=masks(), params=filter_params(), wanted=st.sets(st.sampled_from(LAYER_NAMES)))
def test_layers_asked_for_equal_the_full_result(
    mask: np.ndarray, params: dict[str, int], wanted: set[str]
) -> None:
    full = branchfilter.filter_mask(mask, **params)
    some = Filter(layers=sorted(wanted), **params)(mask)
    for name in LAYER_NAMES:
        if name in wanted:
            assert np.array_equal(getattr(some, name), getattr(full, name)), name
        else:
            assert getattr(some, name) is None
    assert some.stats == full.stats
    assert np.array_equal(some.column_runs, full.column_runs)


def test_missing_layers_explain_themselves() -> None:
    result = branchfilter.filter_mask(np.ones((40, 40), bool), layers=["skeleton"])
    assert result.layer("skeleton").shape == (40, 40)
    with pytest.raises(ValueError, match="mask_filtered"):
        result.layer("mask_filtered")
    with pytest.raises(ValueError, match="unknown layers"):
        Filter(layers=["mask_filtered", "nope"])
    with pytest.raises(TypeError, match="list of layer names"):
        Filter(layers="mask_filtered")
    with pytest.raises(ValueError, match="junction_threshold"):
        Filter(junction_threshold=30)


def test_a_frame_loop_of_changing_sizes_reuses_buffers_without_leaks() -> None:
    # Buffers are kept between calls; frames of other sizes, and frames after a fuller one,
    # must not see anything of the frames before them.
    frames = [table5_scene(4), branch_scene(200, 300, 3, 0.3, seed=1), table5_scene(0)]
    frames += [np.zeros((720, 1280), bool), branch_scene(200, 300, 3, 0.5, seed=2)]
    expected = [branchfilter.reference.filter_mask(f) for f in frames]
    loop = Filter(threads=2)
    for _ in range(2):
        for frame, reference in zip(frames, expected, strict=True):
            assert_same_result(loop(frame), reference)


def test_layers_kept_by_the_caller_are_never_reused_while_alive() -> None:
    # A layer's buffer goes back to the filter's cache only when numpy frees the array.
    frames = [table5_scene(i) for i in range(5)]
    expected = [branchfilter.reference.filter_mask(f) for f in frames]
    loop = Filter(threads=2)
    kept = [loop(f) for f in frames]
    kept[0].mask_filtered[:] = True  # the caller owns its arrays and may write into them
    for _ in range(3):
        for frame in frames:
            loop(frame)
    for result, reference in zip(kept[1:], expected[1:], strict=True):
        assert_same_result(result, reference)
    assert kept[0].mask_filtered.all()
    skeleton = kept[0].skeleton
    del kept, result
    for frame, reference in zip(frames, expected, strict=True):
        assert_same_result(loop(frame), reference)
    assert np.array_equal(skeleton, expected[0].skeleton)


def _filter_in_child(queue: multiprocessing.Queue) -> None:  # type: ignore[type-arg]
    result = branchfilter.filter_mask(table5_scene(1), threads=2)
    queue.put(result.stats)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_forked_child_computes_serially_instead_of_hanging() -> None:
    parent = branchfilter.filter_mask(table5_scene(1), threads=2).stats  # starts the pool
    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    child = context.Process(target=_filter_in_child, args=(queue,))
    child.start()
    child.join(timeout=60)
    assert child.exitcode == 0, "the forked child hung or crashed"
    assert queue.get(timeout=5) == parent


@pytest.mark.parametrize("value, expected", [("1", 1), ("3", 3), ("0", None), ("many", None)])
def test_thread_count_comes_from_the_environment(value: str, expected: int | None) -> None:
    code = "import branchfilter, os; print(branchfilter.default_threads(), os.cpu_count())"
    env = {**os.environ, "BRANCHFILTER_NUM_THREADS": value}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    threads, cores = (int(v) for v in out.stdout.split())
    # Unusable values fall back to the cores available to the process.
    assert threads == (expected if expected is not None else len(os.sched_getaffinity(0)))
    assert cores >= 1


def test_concurrent_callers_get_the_serial_answer_without_waiting() -> None:
    # Two threads share the 2-thread pool: whoever finds it busy works serially.
    frames = [table5_scene(row) for row in (0, 2, 4)]
    expected = [branchfilter.filter_mask(f, threads=1).stats for f in frames]
    results: dict[int, list[dict[str, object]]] = {}

    def caller(k: int) -> None:
        results[k] = [branchfilter.filter_mask(f, threads=2).stats for f in frames * 3]

    threads = [threading.Thread(target=caller, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not any(t.is_alive() for t in threads), "a caller is still waiting"
    assert results[0] == results[1] == expected * 3
