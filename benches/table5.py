"""The paper's Table 5 for branchfilter, beside the idiomatic scikit-image + OpenCV build.

Every row of Table 5 is a generated 720x1280 tree mask (``branchfilter.synthetic.table5_scene``:
10/20/30/50/80 % foreground with 10/8/6/4/2 branches). For each mask this script first checks
that branchfilter's outputs equal the baselines' bit for bit (the filter's layers and statistics
against ``branchfilter.reference.filter_mask``, ``skeletonize`` and ``thin`` against
scikit-image, the ``"opencv"`` methods against ``cv2.ximgproc.thinning``), so that it never
reports a wrong answer fast; then it times both sides in the same run (median of repeats):

* ``filter_mask`` in total and per stage (the columns of Table 5) vs the reference filter;
* ``filter_mask`` with medial clearance (``overlap_rule="clearance"``, ``junction_source=
  "pruned"``) vs the reference's; then, for the table "Medial clearance" (what the option adds),
  the default and clearance timed again in alternating calls, so that both see the same machine;
* ``skeletonize`` vs ``skimage.morphology.skeletonize``, ``thin`` vs ``skimage.morphology.thin``;
* ``skeletonize(method="opencv")`` and ``thin(method="opencv")`` vs ``cv2.ximgproc.thinning``
  (Zhang–Suen and Guo–Hall).

It prints the tables and writes ``table5.md``, ``table5.json`` and ``table5.png`` to ``--out``;
``--scaling`` adds ``scaling.md``, ``scaling.json`` and ``scaling.png`` (cost against frame size).
Run ``python benches/table5.py --help`` for the options; ``--quick`` is for development.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from importlib import metadata
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from skimage.morphology import skeletonize as skimage_skeletonize
from skimage.morphology import thin as skimage_thin

import branchfilter as bf
from branchfilter import LAYER_NAMES, STAT_NAMES, TIMING_NAMES, FilterResult, reference, synthetic

Mask = NDArray[np.bool_]
#: A prepared call: all input conversion done, only the work left to time.
Thunk = Callable[[], Any]

#: The per-stage columns of Table 5, as both filters report them in ``result.timings``.
STAGES = TIMING_NAMES
#: Frame sizes of the scaling study, and the tree drawn on each.
SCALING_SIZES = ((256, 256), (512, 512), (720, 1280), (1080, 1920), (2160, 3840))
SCALING_FOREGROUND = 0.30
SCALING_BRANCHES = 6
#: Kernels timed by the scaling study.
SCALING_KERNELS = ("filter_mask", "skeletonize")

DEFAULT_REPEATS = 15
DEFAULT_SLOW_REPEATS = 3
QUICK_REPEATS = 3
QUICK_SLOW_REPEATS = 1
#: Untimed calls before each block of branchfilter timings, for at least this many
#: milliseconds: its worker pools are per thread count, and after a pool's second worker has
#: idled, its vCPU can stay slow for a while (on the 2-core VM, 8 two-thread calls of 2.6 ms
#: instead of 0.6 at 10 %, 21 ms in all, after 20 ms of one-thread calls).
FAST_WARMUP_MS = 30.0
#: branchfilter's timed calls of a run are spread over it in this many passes over all its
#: masks (between the baselines' calls, which take most of the run). This VM has slow spells of
#: seconds in which every two-thread call waits for a vCPU that the host has taken away; a case
#: timed all at once (a tenth of a second) can fall inside one entirely, as every two-thread
#: `skeletonize` call on one mask once did. In each pass the thread counts take
#: turns in a block of calls each, the order reversed every other pass, so that a drift of the
#: machine's speed reaches every count alike (single calls alternating between counts would not
#: do: the first calls after a switch are the slow ones above).
PASSES = 5


# --------------------------------------------------------------------------------------------
# Timing


@dataclass
class Timing:
    """Wall-clock milliseconds of repeated calls, with the per-stage times they reported."""

    samples: list[float]
    stages: dict[str, list[float]] = field(default_factory=dict)

    @property
    def ms(self) -> float:
        """Median of the samples."""
        return statistics.median(self.samples)

    def stage_ms(self, stage: str) -> float:
        """Median of one stage's reported times (each stage's median taken on its own)."""
        return statistics.median(self.stages[stage])

    def extend(self, other: Timing) -> None:
        """Pool ``other``'s samples into this timing."""
        self.samples.extend(other.samples)
        for name, values in other.stages.items():
            self.stages.setdefault(name, []).extend(values)

    def as_json(self) -> dict[str, Any]:
        """Medians and every raw sample, JSON-ready."""
        return {
            "median_ms": self.ms,
            "samples_ms": self.samples,
            "stage_median_ms": {name: self.stage_ms(name) for name in self.stages},
            "stage_samples_ms": self.stages,
        }


def median_ms(fn: Thunk, repeats: int, warmup_ms: float = 0.0) -> Timing:
    """Call ``fn`` untimed for ``warmup_ms`` (at least once if positive), then ``repeats``
    times timed (milliseconds each).

    The garbage collector is paused while timing (as ``timeit`` does). When ``fn`` returns an
    object with a ``timings`` dict (a ``FilterResult``), its per-stage times are collected too.
    Callers also run ``fn`` once beforehand (the correctness check), so no timed call is cold.
    """
    return alternating_ms([fn], repeats, warmup_ms)[0]


def paired_ms(
    first: Thunk, second: Thunk, repeats: int, warmup_ms: float = 0.0
) -> tuple[Timing, Timing]:
    """Time ``first`` and ``second`` in alternation (first, second, first, ...), ``repeats`` each.

    On a shared machine whose speed drifts over seconds, two medians taken one after the other
    can differ by more than what is being measured; alternating calls see the same machine, and
    the median of the pairwise differences (:func:`added_ms`) is the cost of ``second`` over
    ``first``.
    """
    a, b = alternating_ms([first, second], repeats, warmup_ms)
    return a, b


def alternating_ms(fns: Sequence[Thunk], repeats: int, warmup_ms: float) -> list[Timing]:
    """``repeats`` rounds calling each of ``fns`` once, in order; see :func:`median_ms`."""
    samples: list[list[float]] = [[] for _ in fns]
    stages: list[dict[str, list[float]]] = [{} for _ in fns]
    # Collect before the warm-up calls, not between them and the timed ones: the collection
    # takes milliseconds, long enough for an idle worker's vCPU to be put to sleep again, and
    # the first call after that pays ~10 ms to wake it.
    gc.collect()
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        if warmup_ms > 0:
            start = time.perf_counter()
            while True:
                for fn in fns:
                    fn()
                if (time.perf_counter() - start) * 1e3 >= warmup_ms:
                    break
        for _ in range(repeats):
            for fn, times, steps in zip(fns, samples, stages, strict=True):
                start = time.perf_counter()
                result = fn()
                times.append((time.perf_counter() - start) * 1e3)
                for name, ms in getattr(result, "timings", {}).items():
                    steps.setdefault(name, []).append(float(ms))
                del result
    finally:
        if was_enabled:
            gc.enable()
    return [Timing(times, steps) for times, steps in zip(samples, stages, strict=True)]


def share(repeats: int, parts: int, part: int) -> int:
    """Part ``part`` of ``repeats`` calls split into ``parts`` near-equal parts."""
    return repeats // parts + (part < repeats % parts)


def thread_counts_ms(
    fast: Callable[[int], Thunk], threads: Sequence[int], calls: int, turn: int
) -> dict[int, Timing]:
    """A block of untimed calls (:data:`FAST_WARMUP_MS`) and ``calls`` timed ones of
    ``fast(count)`` per thread count, in the order given if ``turn`` is even, else reversed
    (see :data:`PASSES`)."""
    order = list(threads) if turn % 2 == 0 else list(reversed(threads))
    return {count: median_ms(fast(count), calls, FAST_WARMUP_MS) for count in order}


@dataclass
class Spread:
    """Cases timed in :data:`PASSES` passes; see :func:`Spread.run_pass`."""

    threads: tuple[int, ...]
    repeats: int
    #: Per case: its prepared call per thread count, and its pooled timings.
    cases: dict[Any, tuple[Callable[[int], Thunk], dict[int, Timing]]] = field(default_factory=dict)
    #: Per case timed in alternation: the two prepared calls per thread count, their timings.
    pairs: dict[
        Any, tuple[Callable[[int], tuple[Thunk, Thunk]], dict[int, tuple[Timing, Timing]]]
    ] = field(default_factory=dict)

    @property
    def passes(self) -> int:
        """Passes of the run (fewer than :data:`PASSES` when there are fewer repeats)."""
        return min(PASSES, self.repeats)

    def add(self, key: Any, fast: Callable[[int], Thunk]) -> dict[int, Timing]:
        """Time ``fast(count)`` at every thread count; the passes fill the timings returned."""
        timings = {count: Timing([]) for count in self.threads}
        self.cases[key] = (fast, timings)
        return timings

    def add_pair(
        self, key: Any, fast: Callable[[int], tuple[Thunk, Thunk]]
    ) -> dict[int, tuple[Timing, Timing]]:
        """Time the two calls of ``fast(count)`` in alternation (:func:`paired_ms`) likewise."""
        timings = {count: (Timing([]), Timing([])) for count in self.threads}
        self.pairs[key] = (fast, timings)
        return timings

    def run_pass(self, turn: int) -> None:
        """Pass ``turn``: its share of the calls of every case, in the order they were added."""
        calls = share(self.repeats, self.passes, turn)
        started = time.perf_counter()
        for fast, timings in self.cases.values():
            for count, part in thread_counts_ms(fast, self.threads, calls, turn).items():
                timings[count].extend(part)
        for both, pair_timings in self.pairs.values():
            for count in self.threads:
                first, second = both(count)
                parts = paired_ms(first, second, calls, FAST_WARMUP_MS)
                for timing, part in zip(pair_timings[count], parts, strict=True):
                    timing.extend(part)
        log(f"  branchfilter pass {turn + 1}/{self.passes}: {time.perf_counter() - started:.1f} s")


def added_ms(pair: tuple[Timing, Timing]) -> float:
    """Median over the alternating pairs of (second - first), in milliseconds."""
    first, second = pair
    return statistics.median(y - x for x, y in zip(first.samples, second.samples, strict=True))


# --------------------------------------------------------------------------------------------
# What is compared


def compare_images(fast: Any, baseline: Any) -> list[str]:
    """Differences between a branchfilter image (bool) and a baseline image (bool or 0/255)."""
    expected = np.asarray(baseline) != 0
    if fast.dtype != np.bool_ or fast.shape != expected.shape:
        return [f"got {fast.dtype} {fast.shape}, expected bool {expected.shape}"]
    differ = int(np.count_nonzero(fast != expected))
    return [f"{differ} pixels differ"] if differ else []


def compare_filters(fast: FilterResult, baseline: FilterResult) -> list[str]:
    """Layers, column runs and statistics on which two filter results disagree."""
    problems = [
        f"layer {name}: {', '.join(diff)}"
        for name in LAYER_NAMES
        if (diff := compare_images(getattr(fast, name), getattr(baseline, name)))
    ]
    if not np.array_equal(fast.column_runs, baseline.column_runs):
        problems.append("column_runs")
    problems += [
        f"stats[{name}]: {fast.stats[name]!r} != {baseline.stats[name]!r}"
        for name in STAT_NAMES
        if fast.stats[name] != baseline.stats[name]
    ]
    return problems


def opencv_thinning(kind: int) -> Callable[[Mask], Thunk]:
    """``cv2.ximgproc.thinning`` of a mask given as 0/255 ``uint8`` (converted before timing)."""

    def prepare(mask: Mask) -> Thunk:
        return partial(cv2.ximgproc.thinning, mask.astype(np.uint8) * 255, thinningType=kind)

    return prepare


@dataclass(frozen=True)
class Kernel:
    """One benchmarked operation: a baseline, its branchfilter counterpart, how they compare."""

    key: str
    baseline_label: str
    fast_label: str
    #: Mask -> prepared baseline call.
    baseline: Callable[[Mask], Thunk]
    #: (mask, threads) -> prepared branchfilter call.
    fast: Callable[[Mask, int], Thunk]
    #: (branchfilter output, baseline output) -> list of differences (empty when equal).
    compare: Callable[[Any, Any], list[str]]
    #: With ``--quick``, masks with a larger foreground share skip this kernel.
    quick_max_share: float = 1.0


#: Medial clearance (``docs/clearance.md``) with the junctions of the pruned skeleton, fixed
#: sizes and no folds: the rule the options are measured against.
CLEARANCE = {"overlap_rule": "clearance", "junction_source": "pruned", "clearance_fold_percent": 0}
#: The width-adaptive options of medial clearance and its folds (the product's default adds
#: folds at 150 %), each timed in alternation with :data:`CLEARANCE`: label -> their values.
_MERGE = {"junction_merge_percent": 50}
_WIDTHS = {
    "spur_width_percent": 50,
    "clearance_width_percent": 25,
    "junction_width_percent": 50,
    "max_hole_area": 200,
}
WIDTH_OPTIONS: dict[str, dict[str, int]] = {
    "merge 50 % w": _MERGE,
    "widths": _WIDTHS,
    "widths, merge 50 % w": {**_WIDTHS, **_MERGE},
    "fold 150 % (default)": {"clearance_fold_percent": 150},
}

KERNELS = (
    Kernel(
        "filter_mask",
        'branchfilter.reference.filter_mask(preset="paper")',
        'branchfilter.filter_mask(preset="paper")',
        lambda mask: partial(reference.filter_mask, mask, preset="paper"),
        lambda mask, threads: partial(bf.filter_mask, mask, threads=threads, preset="paper"),
        compare_filters,
    ),
    Kernel(
        "filter_mask_clearance",
        'branchfilter.reference.filter_mask(overlap_rule="clearance", junction_source="pruned", '
        "clearance_fold_percent=0)",
        'branchfilter.filter_mask(overlap_rule="clearance", junction_source="pruned", '
        "clearance_fold_percent=0)",
        lambda mask: partial(reference.filter_mask, mask, **CLEARANCE),
        lambda mask, threads: partial(bf.filter_mask, mask, threads=threads, **CLEARANCE),
        compare_filters,
    ),
    Kernel(
        "skeletonize",
        "skimage.morphology.skeletonize",
        "branchfilter.skeletonize",
        lambda mask: partial(skimage_skeletonize, mask),
        lambda mask, threads: partial(bf.skeletonize, mask, threads=threads),
        compare_images,
    ),
    Kernel(
        "thin",
        "skimage.morphology.thin",
        "branchfilter.thin",
        lambda mask: partial(skimage_thin, mask),
        lambda mask, threads: partial(bf.thin, mask, threads=threads),
        compare_images,
        quick_max_share=0.6,
    ),
    Kernel(
        "skeletonize_opencv",
        "cv2.ximgproc.thinning(m255, thinningType=THINNING_ZHANGSUEN)",
        'branchfilter.skeletonize(method="opencv")',
        opencv_thinning(cv2.ximgproc.THINNING_ZHANGSUEN),
        lambda mask, threads: partial(bf.skeletonize, mask, method="opencv", threads=threads),
        compare_images,
    ),
    Kernel(
        "thin_opencv",
        "cv2.ximgproc.thinning(m255, thinningType=THINNING_GUOHALL)",
        'branchfilter.thin(method="opencv")',
        opencv_thinning(cv2.ximgproc.THINNING_GUOHALL),
        lambda mask, threads: partial(bf.thin, mask, method="opencv", threads=threads),
        compare_images,
    ),
)
KERNEL_BY_KEY = {kernel.key: kernel for kernel in KERNELS}


def check_kernel(kernel: Kernel, mask: Mask, threads: Sequence[int]) -> None:
    """Raise ``AssertionError`` unless branchfilter equals the baseline at every thread count."""
    expected = kernel.baseline(mask)()
    for count in threads:
        problems = kernel.compare(kernel.fast(mask, count)(), expected)
        if problems:
            raise AssertionError(
                f"{kernel.fast_label} (threads={count}) differs from {kernel.baseline_label} on"
                f" a {mask.shape[0]}x{mask.shape[1]} mask: {'; '.join(problems)}"
            )


# --------------------------------------------------------------------------------------------
# Table 5


@dataclass(frozen=True, eq=False)
class Scene:
    """One benchmark mask and how it was drawn."""

    label: str
    mask: Mask
    branches: int
    target_share: float
    row: int | None = None
    reported: bool = False

    @property
    def pixels(self) -> int:
        """Foreground pixel count."""
        return int(np.count_nonzero(self.mask))

    @property
    def share(self) -> float:
        """Foreground share of the frame."""
        return self.pixels / self.mask.size

    def as_json(self) -> dict[str, Any]:
        """How the mask was drawn and what it holds, JSON-ready."""
        return {
            "label": self.label,
            "table5_row": self.row,
            "paper_count": self.reported,
            "shape": list(self.mask.shape),
            "branches": self.branches,
            "target_share": self.target_share,
            "foreground_pixels": self.pixels,
            "foreground_share": self.share,
        }


@dataclass
class CaseResult:
    """Timings of one kernel on one mask: the baseline and branchfilter per thread count."""

    baseline: Timing | None
    fast: dict[int, Timing]
    skipped: str | None = None

    def ratio(self, threads: int) -> float | None:
        """Baseline time / branchfilter time at ``threads``."""
        if self.baseline is None or threads not in self.fast:
            return None
        return self.baseline.ms / self.fast[threads].ms

    def speedup(self, low: int, high: int) -> float | None:
        """branchfilter's time at ``low`` threads / its time at ``high`` threads."""
        if low == high or low not in self.fast or high not in self.fast:
            return None
        return self.fast[low].ms / self.fast[high].ms

    def as_json(self) -> dict[str, Any]:
        """Every timing, JSON-ready."""
        return {
            "skipped": self.skipped,
            "baseline": self.baseline.as_json() if self.baseline else None,
            "branchfilter": {str(count): timing.as_json() for count, timing in self.fast.items()},
        }


@dataclass
class SceneResult:
    """Statistics and timings of every kernel on one mask."""

    scene: Scene
    stats: dict[str, Any]
    cases: dict[str, CaseResult]
    #: Per thread count: the default filter and medial clearance, timed in alternation.
    clearance_pairs: dict[int, tuple[Timing, Timing]]
    #: Per label of :data:`WIDTH_OPTIONS` and thread count: medial clearance with fixed sizes
    #: and with the options, timed in alternation.
    option_pairs: dict[str, dict[int, tuple[Timing, Timing]]]


@dataclass(frozen=True)
class Options:
    """The resolved command-line options."""

    repeats: int
    slow_repeats: int
    threads: tuple[int, ...]
    opencv_threads: int
    rows: tuple[int, ...]
    reported: bool
    seed: int
    quick: bool
    out: Path
    plot: bool
    table5: bool
    scaling: bool

    def as_json(self) -> dict[str, Any]:
        """The options, JSON-ready."""
        return {
            "repeats": self.repeats,
            "slow_repeats": self.slow_repeats,
            "threads": list(self.threads),
            "opencv_threads": self.opencv_threads,
            "rows": list(self.rows),
            "reported": self.reported,
            "seed": self.seed,
            "quick": self.quick,
        }


def table5_scenes(options: Options) -> list[Scene]:
    """The Table 5 masks asked for, then (``--reported``) their paper-count variants."""
    variants = (False, True) if options.reported else (False,)
    scenes = []
    for reported in variants:
        for row in options.rows:
            target, branches = synthetic.TABLE5[row]
            if reported:
                target = synthetic.TABLE5_REPORTED[row]
            label = f"{target:.1%} (paper count)" if reported else f"{target:.0%}"
            mask = synthetic.table5_scene(row, options.seed, reported=reported)
            scenes.append(Scene(label, mask, branches, target, row, reported))
    return scenes


def quick_skips(scene: Scene, options: Options) -> dict[str, str]:
    """The kernels that ``--quick`` skips on ``scene``, with the reason."""
    return {
        kernel.key: f"skipped (--quick, foreground > {kernel.quick_max_share:.0%})"
        for kernel in KERNELS
        if options.quick and scene.share > kernel.quick_max_share
    }


def default_and_clearance(mask: Mask, threads: int) -> tuple[Thunk, Thunk]:
    """The default filter and medial clearance on ``mask``, to be timed in alternation."""
    return (
        KERNEL_BY_KEY["filter_mask"].fast(mask, threads),
        KERNEL_BY_KEY["filter_mask_clearance"].fast(mask, threads),
    )


def clearance_and_option(mask: Mask, extra: dict[str, int], threads: int) -> tuple[Thunk, Thunk]:
    """Medial clearance with fixed sizes, and with the options ``extra``, timed in alternation."""
    return (
        KERNEL_BY_KEY["filter_mask_clearance"].fast(mask, threads),
        partial(bf.filter_mask, mask, threads=threads, **{**CLEARANCE, **extra}),
    )


def run_table5(options: Options) -> list[SceneResult]:
    """Every Table 5 mask checked, then timed: the baselines mask by mask, and branchfilter in
    :data:`PASSES` passes over all masks spread between them."""
    scenes = table5_scenes(options)
    skips = [quick_skips(scene, options) for scene in scenes]
    spread = Spread(options.threads, options.repeats)
    fast: list[dict[str, dict[int, Timing]]] = []
    pairs = []
    option_pairs: list[dict[str, dict[int, tuple[Timing, Timing]]]] = []
    for index, (scene, skip) in enumerate(zip(scenes, skips, strict=True), 1):
        log(f"[{index}/{len(scenes)}] {scene.label} foreground, {scene.branches} branches")
        started = time.perf_counter()
        for kernel in KERNELS:
            if kernel.key not in skip:
                check_kernel(kernel, scene.mask, options.threads)
        log(f"  outputs equal the baselines ({time.perf_counter() - started:.1f} s)")
        fast.append(
            {
                kernel.key: spread.add((index, kernel.key), partial(kernel.fast, scene.mask))
                for kernel in KERNELS
                if kernel.key not in skip
            }
        )
        pairs.append(spread.add_pair(index, partial(default_and_clearance, scene.mask)))
        option_pairs.append(
            {
                label: spread.add_pair(
                    (index, label), partial(clearance_and_option, scene.mask, extra)
                )
                for label, extra in WIDTH_OPTIONS.items()
            }
        )
    baselines: list[dict[str, Timing]] = []
    done = 0
    for index, (scene, skip) in enumerate(zip(scenes, skips, strict=True)):
        # Pass p runs before the baselines of mask p * len(scenes) // passes.
        while done < spread.passes and done * len(scenes) // spread.passes <= index:
            spread.run_pass(done)
            done += 1
        log(f"  baselines on {scene.label}")
        baselines.append(
            {
                kernel.key: median_ms(kernel.baseline(scene.mask), options.slow_repeats)
                for kernel in KERNELS
                if kernel.key not in skip
            }
        )
    results = []
    for scene, skip, by_kernel, slow, pair, options_timed in zip(
        scenes, skips, fast, baselines, pairs, option_pairs, strict=True
    ):
        log(f"{scene.label}:")
        cases = {}
        for kernel in KERNELS:
            if kernel.key in skip:
                cases[kernel.key] = CaseResult(None, {}, skip[kernel.key])
                log(f"  {kernel.key:<19} {skip[kernel.key]}")
                continue
            baseline, timed = slow[kernel.key], by_kernel[kernel.key]
            cases[kernel.key] = CaseResult(baseline, timed)
            timings = ", ".join(f"{fmt_ms(t.ms)} ms @{count}" for count, t in timed.items())
            log(f"  {kernel.key:<19} branchfilter {timings}; baseline {fmt_ms(baseline.ms)} ms")
        costs = ", ".join(f"{added_ms(p):+.2f} ms @{count}" for count, p in pair.items())
        log(f"  clearance, alternating with the default: {costs}")
        for label, timed_pair in options_timed.items():
            ratios = ", ".join(
                f"{both[1].ms / both[0].ms:.2f}x @{count}" for count, both in timed_pair.items()
            )
            log(f"  clearance + {label}, alternating with clearance: {ratios}")
        stats = bf.filter_mask(scene.mask, threads=options.threads[0], preset="paper").stats
        results.append(SceneResult(scene, stats, cases, pair, options_timed))
    return results


# --------------------------------------------------------------------------------------------
# Scaling


@dataclass
class ScalingPoint:
    """branchfilter's timings on one frame size."""

    scene: Scene
    timings: dict[str, dict[int, Timing]]


def run_scaling(options: Options) -> list[ScalingPoint]:
    """``filter_mask`` and ``skeletonize`` on growing frames of the same kind of tree."""
    points = []
    spread = Spread(options.threads, options.repeats)
    for index, (rows, cols) in enumerate(SCALING_SIZES, 1):
        mask = synthetic.branch_scene(
            rows, cols, SCALING_BRANCHES, SCALING_FOREGROUND, options.seed
        )
        scene = Scene(f"{rows}x{cols}", mask, SCALING_BRANCHES, SCALING_FOREGROUND)
        log(f"[scaling {index}/{len(SCALING_SIZES)}] {scene.label}, {scene.share:.1%} foreground")
        timings = {}
        for key in SCALING_KERNELS:
            kernel = KERNEL_BY_KEY[key]
            check_kernel(kernel, mask, options.threads)
            timings[key] = spread.add((scene.label, key), partial(kernel.fast, mask))
        points.append(ScalingPoint(scene, timings))
    for turn in range(spread.passes):
        spread.run_pass(turn)
    return points


def growth_exponent(pixels: Sequence[float], ms: Sequence[float]) -> float:
    """Least-squares slope of log(time) against log(pixels): 1 is linear growth."""
    slope, _ = np.polyfit(np.log(pixels), np.log(ms), 1)
    return float(slope)


# --------------------------------------------------------------------------------------------
# Formatting


def fmt_ms(ms: float | None) -> str:
    """Milliseconds with three significant digits or so; a dash when there is no value."""
    if ms is None:
        return "–"
    if ms >= 100:
        return f"{ms:.0f}"
    return f"{ms:.1f}" if ms >= 10 else f"{ms:.2f}"


def fmt_ratio(ratio: float | None) -> str:
    """A ratio such as ``12.3x``; a dash when there is no value."""
    if ratio is None:
        return "–"
    if ratio >= 100:
        return f"{ratio:.0f}x"
    return f"{ratio:.1f}x" if ratio >= 10 else f"{ratio:.2f}x"


def render_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A markdown table with padded columns (readable as plain text); all but the first right."""
    widths = [max(len(str(cell)) for cell in column) for column in zip(headers, *rows, strict=True)]

    def line(cells: Sequence[str]) -> str:
        padded = [
            cell.ljust(width) if i == 0 else cell.rjust(width)
            for i, (cell, width) in enumerate(zip(cells, widths, strict=True))
        ]
        return "| " + " | ".join(padded) + " |"

    rule = "| " + " | ".join(
        "-" * w if i == 0 else "-" * (w - 1) + ":" for i, w in enumerate(widths)
    )
    return "\n".join([line(headers), rule + " |", *(line(row) for row in rows)])


def pixels_cell(scene: Scene) -> str:
    """Foreground count and share, e.g. ``92,160 (10.0 %)``."""
    return f"{scene.pixels:,} ({scene.share:.1%})"


def table5_section(results: Sequence[SceneResult], threads: int) -> str:
    """Table 5 itself: branchfilter per stage at ``threads``, its total, the reference's."""
    headers = ["density", "branches", "pixels", "safe ratio", *STAGES]
    headers += ["total", "reference", "ratio"]
    rows = []
    for result in results:
        case = result.cases["filter_mask"]
        fast = case.fast[threads]
        rows.append(
            [
                result.scene.label,
                str(result.scene.branches),
                pixels_cell(result.scene),
                f"{result.stats['safe_ratio']:.3f}",
                *(fmt_ms(fast.stage_ms(stage)) for stage in STAGES),
                fmt_ms(fast.ms),
                fmt_ms(case.baseline.ms if case.baseline else None),
                fmt_ratio(case.ratio(threads)),
            ]
        )
    return render_table(headers, rows)


def reference_section(results: Sequence[SceneResult]) -> str:
    """The reference filter (scikit-image + OpenCV) per stage."""
    headers = ["density", *STAGES, "total"]
    rows = []
    for result in results:
        baseline = result.cases["filter_mask"].baseline
        if baseline is None:
            continue
        stages = [fmt_ms(baseline.stage_ms(stage)) for stage in STAGES]
        rows.append([result.scene.label, *stages, fmt_ms(baseline.ms)])
    return render_table(headers, rows)


def kernel_section(results: Sequence[SceneResult], kernel: Kernel, threads: Sequence[int]) -> str:
    """One kernel on every mask: baseline ms, branchfilter ms and ratio per thread count."""
    low, high = min(threads), max(threads)
    headers = ["density", "baseline ms"]
    headers += [f"bf {count} thr ms" for count in threads]
    headers += [f"ratio {count} thr" for count in threads]
    if low != high:
        headers.append(f"speed-up {low}→{high} thr")
    rows = []
    for result in results:
        case = result.cases[kernel.key]
        if case.skipped:
            rows.append([result.scene.label, case.skipped, *[""] * (len(headers) - 2)])
            continue
        row = [result.scene.label, fmt_ms(case.baseline.ms if case.baseline else None)]
        row += [fmt_ms(case.fast[count].ms) for count in threads]
        row += [fmt_ratio(case.ratio(count)) for count in threads]
        if low != high:
            row.append(fmt_ratio(case.speedup(low, high)))
        rows.append(row)
    return render_table(headers, rows)


def clearance_section(results: Sequence[SceneResult], threads: Sequence[int]) -> str:
    """What medial clearance adds to ``filter_mask``, from calls alternating with the default."""
    headers = ["density"]
    for count in threads:
        headers += [f"default {count} thr ms", f"clearance {count} thr ms", "added ms", "ratio"]
    rows = []
    for result in results:
        row = [result.scene.label]
        for count in threads:
            pair = result.clearance_pairs[count]
            default, clearance = pair
            row += [
                fmt_ms(default.ms),
                fmt_ms(clearance.ms),
                f"{added_ms(pair):+.2f}",
                fmt_ratio(clearance.ms / default.ms),
            ]
        rows.append(row)
    return render_table(headers, rows)


def options_section(results: Sequence[SceneResult], threads: Sequence[int]) -> str:
    """Each width-adaptive option's time over medial clearance's with fixed sizes."""
    headers = ["density", "clearance (fixed sizes) ms"]
    headers += [f"{label}, {count} thr" for label in WIDTH_OPTIONS for count in threads]
    rows = []
    high = max(threads)
    for result in results:
        first = next(iter(result.option_pairs.values()))
        row = [result.scene.label, fmt_ms(first[high][0].ms)]
        for label in WIDTH_OPTIONS:
            for count in threads:
                base, option = result.option_pairs[label][count]
                row.append(fmt_ratio(option.ms / base.ms))
        rows.append(row)
    return render_table(headers, rows)


def kernel_sections(results: Sequence[SceneResult], threads: Sequence[int]) -> list[str]:
    """A titled table per kernel."""
    return [
        f"### {kernel.key}: `{kernel.fast_label}` vs `{kernel.baseline_label}`\n\n"
        + kernel_section(results, kernel, threads)
        for kernel in KERNELS
    ]


def scaling_section(points: Sequence[ScalingPoint], key: str, threads: Sequence[int]) -> str:
    """One kernel across frame sizes: ms, ns per pixel and per foreground pixel, growth."""
    headers = ["size", "threads", "pixels", "foreground", "ms", "ns/pixel", "ns/fg pixel"]
    headers.append("exponent vs previous")
    rows = []
    for count in threads:
        previous: ScalingPoint | None = None
        for point in points:
            ms = point.timings[key][count].ms
            exponent = "–"
            if previous is not None:
                grown = math.log(ms / previous.timings[key][count].ms)
                exponent = (
                    f"{grown / math.log(point.scene.mask.size / previous.scene.mask.size):.2f}"
                )
            rows.append(
                [
                    point.scene.label,
                    str(count),
                    f"{point.scene.mask.size:,}",
                    pixels_cell(point.scene),
                    fmt_ms(ms),
                    f"{ms * 1e6 / point.scene.mask.size:.2f}",
                    f"{ms * 1e6 / max(point.scene.pixels, 1):.2f}",
                    exponent,
                ]
            )
            previous = point
    return render_table(headers, rows)


def scaling_fits(points: Sequence[ScalingPoint], threads: Sequence[int]) -> list[str]:
    """One line per kernel and thread count: the log-log slope over all and the largest sizes."""
    lines = []
    pixels = [point.scene.mask.size for point in points]
    for key in SCALING_KERNELS:
        for count in threads:
            ms = [point.timings[key][count].ms for point in points]
            tail = f"{growth_exponent(pixels[-3:], ms[-3:]):.2f}" if len(points) >= 3 else "–"
            lines.append(
                f"- `{key}`, {count} thread(s): time grows as pixels^"
                f"{growth_exponent(pixels, ms):.2f} over all sizes, ^{tail} over the three largest"
            )
    return lines


# --------------------------------------------------------------------------------------------
# Machine, reports, plots


def cpu_ticks() -> list[int]:
    """The machine-wide CPU tick counters of ``/proc/stat`` (user, nice, system, idle, iowait,
    irq, softirq, steal, ...); empty where there is no ``/proc/stat``."""
    try:
        with open("/proc/stat") as stat:
            return [int(field) for field in stat.readline().split()[1:]]
    except (OSError, ValueError):
        return []


def busy_shares(start: Sequence[int], end: Sequence[int]) -> dict[str, float]:
    """Shares of CPU time between two :func:`cpu_ticks` readings: busy (any process) and stolen
    by the hypervisor; empty when the counters are missing."""
    delta = [b - a for a, b in zip(start, end, strict=False)]
    total = sum(delta)
    if len(delta) < 8 or total <= 0:
        return {}
    return {"busy": 1 - (delta[3] + delta[4]) / total, "steal": delta[7] / total}


def machine_info() -> dict[str, Any]:
    """CPU, cores, OS and library versions, for the reports."""
    cpu, physical = "unknown", None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            name, _, value = line.partition(":")
            if name.strip() == "model name" and cpu == "unknown":
                cpu = value.strip()
            elif name.strip() == "cpu cores" and physical is None:
                physical = int(value)
    except (OSError, ValueError):
        pass
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    try:
        plotting: str | None = metadata.version("matplotlib")
    except metadata.PackageNotFoundError:
        plotting = None
    return {
        "cpu": cpu,
        "logical_cpus": os.cpu_count(),
        "usable_cpus": usable,
        "cores_per_socket": physical,
        "os": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "opencv_threads": cv2.getNumThreads(),
        "scikit_image": metadata.version("scikit-image"),
        "branchfilter": bf.__version__,
        "branchfilter_default_threads": bf.default_threads(),
        "matplotlib": plotting,
        "load_average_start": list(os.getloadavg()),
        "cpu_ticks_start": cpu_ticks(),
    }


def machine_section(machine: dict[str, Any]) -> str:
    """The machine as a markdown list."""
    load = ", ".join(f"{x:.2f}" for x in machine["load_average_start"])
    end = ", ".join(f"{x:.2f}" for x in machine.get("load_average_end", []))
    lines = [
        f"- CPU: {machine['cpu']}; {machine['logical_cpus']} logical CPUs"
        f" ({machine['usable_cpus']} usable), {machine['cores_per_socket']} cores per socket",
        f"- OS: {machine['os']}",
        f"- Python {machine['python']}, numpy {machine['numpy']}, OpenCV {machine['opencv']}"
        f" ({machine['opencv_threads']} threads), scikit-image {machine['scikit_image']},"
        f" branchfilter {machine['branchfilter']}",
        f"- load average (1, 5, 15 min) at start: {load}; at end: {end}",
    ]
    if shares := machine.get("cpu_shares_during_run"):
        lines.append(
            f"- during the run all CPUs were {shares['busy']:.0%} busy (this benchmark included),"
            f" {shares['steal']:.1%} of their time stolen by the hypervisor"
        )
    return "\n".join(lines)


def write_json(path: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` as indented JSON."""
    path.write_text(json.dumps(payload, indent=2) + "\n")


def write_table5_report(
    results: Sequence[SceneResult], machine: dict[str, Any], options: Options
) -> str:
    """Write ``table5.md`` and ``table5.json``; return the markdown, for the terminal too."""
    high = max(options.threads)
    tables = "\n\n".join(
        [
            f"## Table 5: branchfilter per stage ({high} threads) vs the reference, ms\n\n"
            + table5_section(results, high),
            "## The reference filter (scikit-image + OpenCV) per stage, ms\n\n"
            + reference_section(results),
            "## Kernels, ms (ratio = baseline time / branchfilter time)\n\n"
            + "\n\n".join(kernel_sections(results, options.threads)),
            "## Medial clearance: cost beside the default filter, ms\n\n"
            + clearance_section(results, options.threads)
            + f"\n\nEach thread count: {options.repeats} calls of each, alternating (default,"
            " clearance, default, ...); the medians of each, and the median of the pairwise"
            " differences as the added cost.",
            "## Width-adaptive options: time over medial clearance with fixed sizes\n\n"
            + options_section(results, options.threads)
            + f"\n\nEach option set, each thread count: {options.repeats} calls alternating with"
            " medial clearance with fixed sizes (pruned junctions); the ratio of the medians."
            " The column after the density is that clearance filter's median at"
            f" {high} threads. "
            + "; ".join(
                f"{label}: " + ", ".join(f"`{k}={v}`" for k, v in extra.items())
                for label, extra in WIDTH_OPTIONS.items()
            )
            + ".",
        ]
    )
    skipped = any(case.skipped for result in results for case in result.cases.values())
    note = [
        "## Note",
        "",
        f"Masks: `branchfilter.synthetic.table5_scene(row, seed={options.seed})`, 720x1280,"
        ' deterministic; "paper count" rows are drawn at the foreground shares the paper\'s'
        " Table 5 reports. Before timing, every branchfilter output was checked equal, bit for"
        " bit, to its baseline at every thread count (the filter's seven layers, column runs and"
        " statistics against `branchfilter.reference.filter_mask`; the kernels against"
        " scikit-image and `cv2.ximgproc.thinning`); that call also warmed both sides up.",
        "",
        f"Times are medians of {options.repeats} calls for branchfilter and of"
        f" {options.slow_repeats} for the baselines, wall clock around the Python call, garbage"
        f" collector paused. branchfilter's calls were spread over the run in {PASSES} passes"
        " over all masks, between the baselines' calls, so that a slow spell of the machine of"
        " a few seconds reaches a fifth of a case's calls, not all of them. In each pass the"
        " thread counts took turns in a block of calls each (the order reversed every other"
        f" pass), every block after {FAST_WARMUP_MS:.0f} ms of untimed calls (its worker pools"
        " are per thread count, and an idled worker's vCPU can stay slow for a while), so that"
        " the speed-ups compare the same machine. Stage"
        " columns are each the median of the stage times the filter reports, so they need not"
        " add up to the total, which also holds input validation."
        f" OpenCV ran with {machine['opencv_threads']} threads (`cv2.setNumThreads`), in"
        " `cv2.ximgproc.thinning` and in the reference filter's OpenCV stages; scikit-image's"
        " thinning is single-threaded.",
        "",
        "This is a shared machine; the load averages above say how busy it was, so treat small"
        " differences as noise.",
    ]
    if skipped:
        note += [
            "",
            "`--quick` skipped `thin` on the 80 % mask (both sides, check included):"
            " scikit-image takes seconds a call there.",
        ]
    markdown = "\n\n".join(
        [
            "# Table 5: branchfilter vs scikit-image + OpenCV",
            "## Machine\n\n" + machine_section(machine),
            tables,
            "\n".join(note),
        ]
    )
    (options.out / "table5.md").write_text(markdown + "\n")
    write_json(
        options.out / "table5.json",
        {
            "machine": machine,
            "options": options.as_json(),
            "stages": list(STAGES),
            "kernels": {k.key: [k.fast_label, k.baseline_label] for k in KERNELS},
            "masks": [
                {
                    **result.scene.as_json(),
                    "stats": result.stats,
                    "cases": {key: case.as_json() for key, case in result.cases.items()},
                    "clearance_alternating": {
                        str(count): {
                            "default": pair[0].as_json(),
                            "clearance": pair[1].as_json(),
                            "added_median_ms": added_ms(pair),
                        }
                        for count, pair in result.clearance_pairs.items()
                    },
                    "options_alternating": {
                        label: {
                            str(count): {
                                "clearance": pair[0].as_json(),
                                "with_options": pair[1].as_json(),
                            }
                            for count, pair in timed.items()
                        }
                        for label, timed in result.option_pairs.items()
                    },
                }
                for result in results
            ],
        },
    )
    return markdown


def write_scaling_report(
    points: Sequence[ScalingPoint], machine: dict[str, Any], options: Options
) -> str:
    """Write ``scaling.md`` and ``scaling.json``; return the markdown, for the terminal too."""
    tables = "\n\n".join(
        f"## `branchfilter.{key}` against frame size\n\n"
        + scaling_section(points, key, options.threads)
        for key in SCALING_KERNELS
    )
    fits = "\n".join(scaling_fits(points, options.threads))
    note = (
        f"Masks: `branchfilter.synthetic.branch_scene(rows, cols, {SCALING_BRANCHES},"
        f" {SCALING_FOREGROUND}, seed={options.seed})`; outputs checked equal to the reference"
        f" filter and scikit-image at every size first; medians of {options.repeats} calls, in"
        f" {PASSES} passes over all sizes, the thread counts taking turns in a block each per"
        " pass."
        " An exponent of 1 is linear growth in the pixel count, above 1 worse than linear; below"
        " 1 on small frames is fixed per-call overhead."
    )
    body = f"{tables}\n\n## Growth\n\n{fits}\n\n{note}"
    markdown = (
        f"# branchfilter: cost against frame size\n\n## Machine\n\n{machine_section(machine)}"
    )
    (options.out / "scaling.md").write_text(f"{markdown}\n\n{body}\n")
    write_json(
        options.out / "scaling.json",
        {
            "machine": machine,
            "options": options.as_json(),
            "points": [
                {
                    **point.scene.as_json(),
                    "timings": {
                        key: {str(count): t.as_json() for count, t in by_threads.items()}
                        for key, by_threads in point.timings.items()
                    },
                }
                for point in points
            ],
        },
    )
    return f"{markdown}\n\n{body}"


def load_pyplot() -> Any | None:
    """matplotlib's pyplot on the Agg backend, or None (with a message) when it is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log(
            "matplotlib is not installed: skipping the plots"
            " (install it with `pip install matplotlib`)"
        )
        return None
    return plt


def plot_table5(results: Sequence[SceneResult], options: Options, cpu: str) -> Path | None:
    """``table5.png``: time against foreground share, log y; paper-count masks as crosses."""
    plt = load_pyplot()
    if plt is None:
        return None
    high = max(options.threads)
    # (label, kernel, side, colour, line style); side None = the baseline.
    lines = [
        (f"branchfilter filter_mask ({high} thr)", "filter_mask", high, "C0", "-"),
        ("reference filter (scikit-image + OpenCV)", "filter_mask", None, "C0", "--"),
        (f"branchfilter skeletonize ({high} thr)", "skeletonize", high, "C1", "-"),
        ("skimage skeletonize", "skeletonize", None, "C1", "--"),
        (f"branchfilter skeletonize opencv ({high} thr)", "skeletonize_opencv", high, "C2", "-"),
        ("cv2.ximgproc.thinning (Zhang–Suen)", "skeletonize_opencv", None, "C2", "--"),
    ]
    figure, axes = plt.subplots(figsize=(8.5, 5.5))
    for reported in (False, True):
        chosen = [r for r in results if r.scene.reported == reported]
        if not chosen:
            continue
        x = [100 * r.scene.share for r in chosen]
        for label, key, side, colour, style in lines:
            cases = [r.cases[key] for r in chosen]
            y = [
                (case.baseline.ms if case.baseline else math.nan)
                if side is None
                else case.fast[side].ms
                for case in cases
            ]
            if reported:
                axes.plot(x, y, "x", color=colour, markersize=8)
            else:
                axes.plot(x, y, style, marker="o", color=colour, label=label)
    if any(r.scene.reported for r in results):
        axes.plot([], [], "x", color="grey", label="paper-count masks")
    axes.set_yscale("log")
    axes.set_xlabel("foreground share of the 720x1280 mask (%)")
    axes.set_ylabel("median time per call (ms, log scale)")
    axes.set_title(f"Table 5 masks: time against density\n{cpu}", fontsize=10)
    axes.grid(True, which="both", alpha=0.3)
    axes.legend(fontsize=8, loc="best")
    figure.tight_layout()
    path = options.out / "table5.png"
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def plot_scaling(points: Sequence[ScalingPoint], options: Options, cpu: str) -> Path | None:
    """``scaling.png``: time against pixel count, log-log, with a linear-growth guide."""
    plt = load_pyplot()
    if plt is None:
        return None
    figure, axes = plt.subplots(figsize=(8, 5.5))
    pixels = np.array([point.scene.mask.size for point in points], dtype=float)
    for colour, key in zip(("C0", "C1"), SCALING_KERNELS, strict=True):
        for style, count in zip(("-", "--", ":", "-."), options.threads, strict=False):
            ms = [point.timings[key][count].ms for point in points]
            label = f"branchfilter {key} ({count} thr)"
            axes.plot(pixels, ms, style, marker="o", color=colour, label=label)
    # The guide passes through filter_mask at the middle size (720x1280 by default).
    middle = len(points) // 2
    anchor = points[middle].timings["filter_mask"][max(options.threads)].ms
    guide = anchor * pixels / pixels[middle]
    axes.plot(pixels, guide, color="grey", lw=1, label="linear growth (through 720x1280)")
    axes.set_xscale("log")
    axes.set_yscale("log")
    axes.set_xticks(pixels, [point.scene.label for point in points], fontsize=8)
    axes.minorticks_off()
    axes.set_xlabel("frame size (pixels, log scale)")
    axes.set_ylabel("median time per call (ms, log scale)")
    axes.set_title(
        f"{SCALING_FOREGROUND:.0%} foreground, {SCALING_BRANCHES} branches\n{cpu}", fontsize=10
    )
    axes.grid(True, which="both", alpha=0.3)
    axes.legend(fontsize=8)
    figure.tight_layout()
    path = options.out / "scaling.png"
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


# --------------------------------------------------------------------------------------------
# Command line


def log(message: str) -> None:
    """Progress on stderr, so that stdout holds only the tables."""
    print(message, file=sys.stderr, flush=True)


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def int_list(low: int, high: int | None = None) -> Callable[[str], tuple[int, ...]]:
    """argparse type: comma-separated distinct integers in [low, high], kept in order."""

    def parse(text: str) -> tuple[int, ...]:
        try:
            values = tuple(dict.fromkeys(int(part) for part in text.split(",")))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected integers like 1,2; got {text!r}") from None
        if not values or any(v < low or (high is not None and v > high) for v in values):
            bounds = f"{low}..{high}" if high is not None else f">= {low}"
            raise argparse.ArgumentTypeError(f"each value must be {bounds}, got {text!r}")
        return values

    return parse


def parse_args(argv: Sequence[str] | None = None) -> Options:
    """Parse the command line into :class:`Options`."""
    parser = argparse.ArgumentParser(
        description=(
            "Reproduce the paper's Table 5 for branchfilter beside the idiomatic scikit-image +"
            " OpenCV build of the same filter, measured in the same run. Every output is checked"
            " equal to its baseline before it is timed. Tables go to stdout, progress to stderr,"
            " reports to --out."
        ),
    )
    parser.add_argument(
        "--repeats",
        type=positive_int,
        metavar="N",
        default=None,
        help=f"calls per branchfilter timing, median reported (default {DEFAULT_REPEATS};"
        f" {QUICK_REPEATS} with --quick)",
    )
    parser.add_argument(
        "--slow-repeats",
        type=positive_int,
        metavar="N",
        default=None,
        help="calls per baseline timing (reference filter, scikit-image, cv2.ximgproc), median"
        f" reported (default {DEFAULT_SLOW_REPEATS}; {QUICK_SLOW_REPEATS} with --quick)",
    )
    parser.add_argument(
        "--threads",
        type=int_list(1),
        default=(1, 2),
        metavar="N,N,...",
        help="branchfilter thread counts to time (default 1,2); the Table 5 table uses the"
        " highest, the speed-up columns compare the lowest with the highest",
    )
    parser.add_argument(
        "--opencv-threads",
        type=positive_int,
        metavar="N",
        default=2,
        help="cv2.setNumThreads for cv2.ximgproc.thinning and the reference filter (default 2)",
    )
    parser.add_argument(
        "--rows",
        type=int_list(0, len(synthetic.TABLE5) - 1),
        default=tuple(range(len(synthetic.TABLE5))),
        metavar="R,R,...",
        help="Table 5 rows to run (default all: 0..4 = 10/20/30/50/80 %% foreground)",
    )
    parser.add_argument(
        "--reported",
        action="store_true",
        help="also run masks drawn at the foreground shares the paper reports"
        " (10.4/20.4/30.2/22.1/10.0 %%)",
    )
    parser.add_argument(
        "--scaling",
        action="store_true",
        help="also time filter_mask and skeletonize on 256x256 to 2160x3840 frames"
        " (30 %% foreground, 6 branches): scaling.md, scaling.json, scaling.png",
    )
    parser.add_argument(
        "--no-table5", action="store_true", help="skip the Table 5 run (use with --scaling)"
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the generated masks (default 0)"
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"for development: {QUICK_REPEATS} repeats, {QUICK_SLOW_REPEATS} slow repeat,"
        " and thin (both sides, check included) skipped on the 80 %% mask (explicit --repeats and"
        " --slow-repeats still win)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("bench-results"),
        metavar="DIR",
        help="folder for table5.md/.json/.png and scaling.* (default bench-results)",
    )
    parser.add_argument("--no-plot", action="store_true", help="write no PNG plots")
    args = parser.parse_args(argv)
    if args.no_table5 and not args.scaling:
        parser.error("--no-table5 leaves nothing to do without --scaling")
    quick = bool(args.quick)
    return Options(
        repeats=args.repeats or (QUICK_REPEATS if quick else DEFAULT_REPEATS),
        slow_repeats=args.slow_repeats or (QUICK_SLOW_REPEATS if quick else DEFAULT_SLOW_REPEATS),
        threads=args.threads,
        opencv_threads=args.opencv_threads,
        rows=args.rows,
        reported=args.reported,
        seed=args.seed,
        quick=quick,
        out=args.out,
        plot=not args.no_plot,
        table5=not args.no_table5,
        scaling=args.scaling,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; 0 on success (a mismatch raises ``AssertionError``)."""
    options = parse_args(argv)
    cv2.setNumThreads(options.opencv_threads)
    options.out.mkdir(parents=True, exist_ok=True)
    machine = machine_info()
    if max(options.threads) > (machine["usable_cpus"] or 1):
        log(f"note: more branchfilter threads than the {machine['usable_cpus']} usable CPUs")
    results = run_table5(options) if options.table5 else []
    points = run_scaling(options) if options.scaling else []
    machine["load_average_end"] = list(os.getloadavg())
    machine["cpu_shares_during_run"] = busy_shares(machine.pop("cpu_ticks_start"), cpu_ticks())
    written = []
    if results:
        print(write_table5_report(results, machine, options) + "\n", flush=True)
        written += [options.out / "table5.md", options.out / "table5.json"]
        if options.plot and (path := plot_table5(results, options, machine["cpu"])):
            written.append(path)
    if points:
        print(write_scaling_report(points, machine, options) + "\n", flush=True)
        written += [options.out / "scaling.md", options.out / "scaling.json"]
        if options.plot and (path := plot_scaling(points, options, machine["cpu"])):
            written.append(path)
    print("wrote " + ", ".join(str(path) for path in written))
    return 0


if __name__ == "__main__":
    sys.exit(main())
