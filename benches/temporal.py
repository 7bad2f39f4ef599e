"""Temporal consistency and the health flag on synthetic drone video (``docs/temporal.md``).

Each video is one scene of ``benches/e2e_quality.py`` (quality.py's scene types, rendered with
e2e_quality's background, bark, leaves and camera) seen by a moving camera: the 720x1280 frame
is the scene zoomed by 1.25 about its centre, then moved along a smooth random path (drift,
slow rotation) with per-frame jitter. The trees of odd index are a near layer that moves 1.2
times as far as the rest (parallax). Every frame gets fresh sensor noise. Events, at fixed
shares of the video: a few leaves in front for three frames (e2e_quality's ``add_leaves``: a
clean frame), and the failures: a blackout, two heavily blurred frames, and one frame mostly
hidden by foliage close to the lens.

The truth of every frame comes from the moved geometry itself (the scene's branches, widths and
forks moved by their layer's motion, then e2e_quality's ``scene_truth`` and ``Truth.hide``), so
it is exact in each frame. Every frame runs once through ``Pipeline`` (network and filter, the
product's defaults); its filter result then feeds ``TemporalFilter``s (each temporal setting),
and the per-frame decision (``mask_filtered`` of the filter) is the baseline. Measured:

* **flicker**: ``|S_t ^ M(S_t-1)| / |S_t | M(S_t-1)|`` with ``M`` the true motion (each pixel
  of ``S_t-1`` moved by its layer's motion, nearest neighbour), summed over consecutive pairs
  of frames that are not failures;
* **safe retention** and **hazard leakage**, pooled over the frames that are not failures,
  with e2e_quality's matching (a safe centre-line pixel is kept with a stable pixel within 2 px,
  a hazard pixel leaks where the stable mask covers it); ``extra leaks`` counts hazard pixels
  the temporal mask covers and the frame's own decision does not;
* **time added** per frame (the weak mask or margin, ``TemporalFilter.hint``, ``steady_mask``
  or ``smooth_mask`` and ``update``, and the setting's filter pass less the plain one), and
  its ratio to the filter's;
* **floors**: the flicker of perfect segmentation, the visible true mask itself and the
  product's filter run on it frame by frame (the true mask moves by whole pixels and is drawn
  again from the moved geometry, so even it flickers);
* **how sure**: the chosen setting's flicker share and its retention and leakage differences
  from per-frame filtering get 95 % bootstrap intervals over the report videos;
* **the health flag**: a failure is caught when the flag is up on its first frame or the next;
  a false alarm is a flag on a clean frame (leaves included).

The temporal setting is chosen on the tune seeds (scene seeds from 1000): among the settings
that leak no more than per-frame filtering, pooled and in every scene type, the lowest flicker
with safe retention within 0.01 of the per-frame one, or else the highest safe retention; the
report is on the other seeds.
The tune seeds also print the range of each health signal on clean and on failed frames, from
which the flag's thresholds (``TemporalParams``' defaults) were set.

``python benches/temporal.py`` (35 videos of 24 frames, about 10 minutes on two cores) writes
``temporal.md`` and ``temporal.json`` to ``--out`` (default bench-results) and prints the
report. ``--frames 8 --kinds crossings`` is a quick check.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

import e2e_quality as eq
import quality
from branchfilter import FilterResult, Pipeline
from branchfilter.pipeline import (
    default_model_path,
    library_versions,
    read_model_info,
    scale_text,
)
from branchfilter.temporal import REQUIRED_LAYERS, TemporalFilter, TemporalParams

SHAPE = eq.SHAPE
#: The frame shows the scene zoomed by this much about its centre (a margin for the motion).
ZOOM = 1.25
#: The near layer moves this many times as far as the far one.
PARALLAX = 1.2
#: Heavy blur (Gaussian sigma, px) and blackout (gain) of the injected failures.
BLUR_SIGMA = 8.0
BLACKOUT_GAIN = 0.03
#: Share of the frame a "mostly hidden" failure covers.
HIDDEN_SHARE = 0.85
#: Events at shares of the video: (name, start, frames). Failures are the names in FAILURES.
EVENTS = (("leaves", 0.2, 3), ("blackout", 0.4, 1), ("blur", 0.55, 2), ("hidden", 0.8, 1))
FAILURES = ("blackout", "blur", "hidden")
TUNE_OFFSET = eq.TUNE_OFFSET
#: The temporal settings compared on the tune seeds: (keep_radius, confirm_radius,
#: release_frames, clearance_relief, mask_relief, mask_smoothing).
GRID: tuple[tuple[int, int | None, int, int, float, float], ...] = (
    *((3, 15, 1, relief, 0, 0) for relief in (0, 2, 4, 8)),
    *((keep, 15, 1, 4, 0, 0) for keep in (0, 1)),
    *((3, confirm, 1, 2, 0, 0) for confirm in (30, 40)),
    (3, None, 1, 0, 0, 0),
    *((keep, None, 1, 4, 0, 0) for keep in (3, 1)),
    (3, 15, 2, 4, 0, 0),
    *((3, 15, 1, 4, mask_relief, 0) for mask_relief in (1, 2, 3)),
    *((3, 15, 1, 2, 0, smoothing) for smoothing in (0.5, 0.67, 0.8)),
    (3, 15, 1, 0, 0, 0.67),
    (1, 15, 1, 2, 0, 0.67),
    (3, None, 1, 2, 0, 0.67),
)
PER_FRAME = "per-frame"
#: Retention may drop this much below the per-frame one (the goal).
RETENTION_SLACK = 0.01
#: The counts kept per video, from which the measures are resampled.
VIDEO_COUNTS = ("changed", "union", "safe", "safe_kept", "hazard", "hazard_leaked")

Affine = NDArray[np.float64]
Mask = NDArray[np.bool_]


def setting_name(params: TemporalParams) -> str:
    return (
        f"temporal keep {params.keep_radius}, "
        f"confirm {'off' if params.confirm_radius is None else params.confirm_radius}, "
        f"release {params.release_frames}, relief {params.clearance_relief}, "
        f"mask relief {params.mask_relief:g}"
        + (f", smoothing {params.mask_smoothing:g}" if params.mask_smoothing else "")
    )


@dataclass
class Frame:
    """One frame of a video: the image, its truth and how it was made."""

    index: int
    event: str
    rgb: NDArray[np.uint8]
    truth: eq.Truth
    near: Mask
    far_motion: Affine
    near_motion: Affine


def affine(theta_deg: float, tx: float, ty: float) -> Affine:
    """Scene to frame: zoom ``ZOOM`` and rotate by ``theta_deg`` about the centre, then move."""
    centre = (SHAPE[1] / 2, SHAPE[0] / 2)
    matrix = cv2.getRotationMatrix2D(centre, theta_deg, ZOOM)
    matrix[:, 2] += (tx * ZOOM, ty * ZOOM)
    return matrix


def camera_path(rng: np.random.Generator, frames: int) -> list[tuple[Affine, Affine]]:
    """Per frame, the far and near layers' scene-to-frame affines: a smooth drift of some tens
    of px and a slow rotation of some tenths of a degree, with jitter."""
    amp = rng.uniform((20, 10, 0.2), (40, 25, 0.6))
    period = rng.uniform(20, 40, 3)
    phase = rng.uniform(0, 2 * math.pi, 3)
    out = []
    for i in range(frames):
        wave = amp * np.sin(2 * math.pi * i / period + phase)
        tx, ty = wave[:2] + rng.normal(0, 1.0, 2)
        theta = float(wave[2] + rng.normal(0, 0.03))
        out.append((affine(theta, tx, ty), affine(theta, PARALLAX * tx, PARALLAX * ty)))
    return out


def apply(matrix: Affine, points: NDArray[np.float64]) -> NDArray[np.float64]:
    return points @ matrix[:, :2].T + matrix[:, 2]


def relative(later: Affine, earlier: Affine) -> Affine:
    """The affine from the earlier frame to the later one."""
    inverse = cv2.invertAffineTransform(earlier)
    full = np.vstack([later, (0, 0, 1)]) @ np.vstack([inverse, (0, 0, 1)])
    return full[:2]


def moved_scene(
    scene: quality.Scene, near_trees: set[int], far: Affine, near: Affine
) -> quality.Scene:
    """The scene as the frame sees it: each tree's branches and forks moved by its layer."""
    branches = [
        quality.Branch(
            apply(near if b.tree in near_trees else far, b.points), b.widths * ZOOM, b.tree
        )
        for b in scene.branches
    ]
    forks = []
    for fork in scene.forks:
        # A fork is the start of a child branch: it belongs to that branch's tree.
        owner = min(scene.branches, key=lambda b: math.dist(b.points[0], fork))
        forks.append(tuple(apply(near if owner.tree in near_trees else far, np.array([fork]))[0]))
    return quality.Scene(scene.kind, scene.seed, branches, forks)


def schedule(frames: int) -> list[str]:
    """The event of every frame ("clean" where none)."""
    events = ["clean"] * frames
    for name, share, length in EVENTS:
        start = min(round(share * frames), frames - 1)
        for i in range(start, min(start + length, frames)):
            events[i] = name
    return events


def occluder(rng: np.random.Generator, image: eq.Float) -> Mask:
    """Foliage close to the lens over ``HIDDEN_SHARE`` of the frame: dark, blurred, mottled."""
    width = SHAPE[1]
    blob = eq.smooth_noise(rng, SHAPE, 4)
    ramp = np.linspace(0, 1, width, dtype=np.float32)[None, :] * rng.choice([-1, 1])
    field_ = blob + 0.8 * (ramp - ramp.mean())
    cut = float(np.quantile(field_, 1 - HIDDEN_SHARE))
    hidden = field_ >= cut
    alpha = cv2.GaussianBlur(hidden.astype(np.float32), (0, 0), 6)[..., None]
    colour = eq.jitter(rng, eq.LEAVES[rng.integers(len(eq.LEAVES))], 0.15) * 0.5
    texture = (0.6 + 0.4 * eq.smooth_noise(rng, SHAPE, 40))[..., None]
    image[:] = image * (1 - alpha) + colour * texture * alpha
    return hidden


class FreshNoise:
    """The generator e2e_quality's ``camera`` draws from: the video's camera settings (white
    balance, tone curve, lens blur, noise levels: ``uniform`` and ``normal``), and fresh sensor
    noise for every frame (``standard_normal``)."""

    def __init__(self, settings: np.random.Generator, noise: np.random.Generator) -> None:
        self.settings, self.noise = settings, noise

    def uniform(self, *args: Any, **kwargs: Any) -> Any:
        return self.settings.uniform(*args, **kwargs)

    def normal(self, *args: Any, **kwargs: Any) -> Any:
        return self.settings.normal(*args, **kwargs)

    def standard_normal(self, *args: Any, **kwargs: Any) -> Any:
        return self.noise.standard_normal(*args, **kwargs)


def render_video(kind: str, seed: int, frames: int, clearance: int) -> Iterator[Frame]:
    """The frames of one video, rendered one at a time."""
    key = quality.hash_seed(kind, seed)
    scene = quality.SCENE_TYPES[kind](np.random.default_rng(key), seed)
    trees = sorted({b.tree for b in scene.branches})
    near_trees = set(trees[1::2])
    layers = {
        name: quality.Scene(
            kind, seed, [b for b in scene.branches if (b.tree in near_trees) == is_near]
        )
        for name, is_near in (("far", False), ("near", True))
    }
    far_canvases = layers["far"].canvases()
    near_canvases = layers["near"].canvases()
    world = eq.background(np.random.default_rng([key, 0]))
    eq.paint_branches(np.random.default_rng([key, 1]), world, layers["far"], far_canvases)
    # The leaves of the "leaves" event hang on the far trees and move with them.
    leafy = world.copy()
    leaves = eq.add_leaves(np.random.default_rng([key, 2]), leafy, eq.union_of(far_canvases))
    near_paint = np.zeros_like(world)
    eq.paint_branches(np.random.default_rng([key, 4]), near_paint, layers["near"], near_canvases)
    near_alpha = cv2.GaussianBlur(eq.union_of(near_canvases).astype(np.float32), (0, 0), 0.6)
    path = camera_path(np.random.default_rng([key, 5]), frames)
    size = (SHAPE[1], SHAPE[0])
    for index, (event, (far, near)) in enumerate(zip(schedule(frames), path, strict=True)):
        image = cv2.warpAffine(
            leafy if event == "leaves" else world,
            far,
            size,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REFLECT,
        )
        paint = cv2.warpAffine(near_paint, near, size, flags=cv2.INTER_LINEAR)
        alpha = cv2.warpAffine(near_alpha, near, size, flags=cv2.INTER_LINEAR)[..., None]
        image = image * (1 - alpha) + paint
        seen = moved_scene(scene, near_trees, far, near)
        canvases = seen.canvases()
        union = eq.union_of(canvases)
        truth = eq.scene_truth(seen, canvases, union, clearance)
        near_mask = (
            eq.union_of(
                c for c, b in zip(canvases, seen.branches, strict=True) if b.tree in near_trees
            )
            > 0
        )
        hidden = np.zeros(SHAPE, bool)
        rng = np.random.default_rng([key, 6, index])
        if event == "leaves":
            moved = cv2.warpAffine(leaves.view(np.uint8), far, size, flags=cv2.INTER_NEAREST)
            hidden = (moved > 0) & ~near_mask
        elif event == "hidden":
            hidden = occluder(rng, image)
        elif event == "blur":
            image = cv2.GaussianBlur(image, (0, 0), BLUR_SIGMA)
        elif event == "blackout":
            image = image * BLACKOUT_GAIN
        sensor = FreshNoise(np.random.default_rng([key, 3]), rng)
        rgb = eq.camera(sensor, image.astype(np.float32))  # type: ignore[arg-type]
        yield Frame(index, event, rgb, truth.hide(hidden), near_mask, far, near)


# --------------------------------------------------------------------------------------------
# Measures


@dataclass
class Tally:
    """Counts of one setting, summed over frames."""

    frames: int = 0
    safe: int = 0
    safe_kept: int = 0
    hazard: int = 0
    hazard_leaked: int = 0
    extra_leaks: int = 0
    pairs: int = 0
    changed: int = 0
    #: Changed pixels stable before and inside the current frame's buffers: the safety rule's.
    forced: int = 0
    union: int = 0
    #: The temporal step, and the filter pass with the setting's hint less the plain one.
    time_ms: float = 0.0
    timed: int = 0

    #: Per scene type: (hazard pixels, leaked ones).
    kinds: dict[str, list[int]] = field(default_factory=dict)
    #: Per video, in order: its ``VIDEO_COUNTS``, for the bootstrap intervals.
    videos: list[list[int]] = field(default_factory=list)

    def counters(self) -> list[int]:
        """The running ``VIDEO_COUNTS``."""
        return [getattr(self, name) for name in VIDEO_COUNTS]

    def kind_leakage(self) -> dict[str, float]:
        return {kind: eq.ratio(leaked, total) for kind, (total, leaked) in self.kinds.items()}

    def metrics(self) -> dict[str, float]:
        return {
            "flicker": eq.ratio(self.changed, self.union),
            "forced_share": eq.ratio(self.forced, self.changed),
            "safe_retention": eq.ratio(self.safe_kept, self.safe),
            "hazard_leakage": eq.ratio(self.hazard_leaked, self.hazard),
            "time_ms": self.time_ms / self.timed if self.timed else math.nan,
        }


def true_move(stable: Mask, previous: Frame, current: Frame) -> Mask:
    """``stable`` of the previous frame moved by the true motion, each layer by its own."""
    size = (SHAPE[1], SHAPE[0])
    near = cv2.dilate(previous.near.view(np.uint8), np.ones((5, 5), np.uint8)) > 0
    out = np.zeros(SHAPE, bool)
    for part, later, earlier in (
        (stable & ~near, current.far_motion, previous.far_motion),
        (stable & near, current.near_motion, previous.near_motion),
    ):
        warped = cv2.warpAffine(
            part.view(np.uint8), relative(later, earlier), size, flags=cv2.INTER_NEAREST
        )
        out |= warped > 0
    return out


def motion_error(estimate: tuple[float, float], previous: Frame, current: Frame) -> float:
    """px between ``estimate`` and where the far layer's true motion takes the frame's centre."""
    centre = np.array([SHAPE[1] / 2, SHAPE[0] / 2])
    true = apply(relative(current.far_motion, previous.far_motion), centre[None])[0] - centre
    return float(np.hypot(*(np.asarray(estimate) - true)))


def motion_line(errors: Sequence[float]) -> str:
    if not errors:
        return "No motion estimate to compare."
    above = float(np.mean(np.greater(errors, 1.0)))
    return (
        "Motion estimate against the far layer's true motion at the frame's centre: median "
        f"error {np.median(errors):.2f} px, {above:.0%} of {len(errors)} estimates above 1 px."
    )


@dataclass
class Run:
    """Every setting's tallies, and per frame the health records of the first temporal one."""

    tallies: dict[str, Tally]
    health: list[dict[str, Any]] = field(default_factory=list)
    filter_ms: list[float] = field(default_factory=list)
    #: px between the estimated motion and the far layer's true motion at the frame's centre.
    motion_errors: list[float] = field(default_factory=list)
    #: Flicker by its source (``--sources``): changed pixels, by SOURCES, of the per-frame
    #: decision and of the first temporal setting.
    sources: dict[str, dict[str, int]] = field(default_factory=dict)
    #: The measure's floors, by FLOORS: [changed, union] of the true masks, and of the
    #: product's filter run on them, frame by frame.
    floors: dict[str, list[int]] = field(default_factory=dict)

    def floor_line(self) -> str:
        base = self.tallies[PER_FRAME].metrics()["flicker"]
        parts = []
        for name, (changed, union) in self.floors.items():
            flicker = eq.ratio(changed, union)
            share = eq.fmt(flicker / base) if base else "–"
            parts.append(f"{name} {eq.fmt(flicker)} ({share} of per-frame)")
        return (
            "Flicker with perfect segmentation (the measure's floor on these videos): "
            + "; ".join(parts)
            + "."
        )


#: What the floors of the flicker measure are measured on: perfect segmentation.
FLOORS = ("the true mask itself", "the filter on the true mask, per frame")
#: The sources of per-frame flicker, in the order a changed pixel is assigned to the first that
#: holds it in the current frame or the previous one (moved): a junction box, a disk of a
#: clearance conflict that D = 0 would not have, the other disks (pruned spurs, the pruned
#: skeleton's junctions), the clean mask's 1 px edge band, the clean mask itself (a part the
#: network sees in one frame only); the rest is the refinement (a piece kept or dropped by
#: whether it touches refined skeleton).
SOURCES = (
    "junction boxes",
    "clearance conflicts",
    "spurs and junction disks",
    "mask edge",
    "network mask",
)


def evaluate(
    pipeline: Pipeline,
    kinds: Sequence[str],
    seeds: Sequence[int],
    settings: dict[str, TemporalParams],
    options: argparse.Namespace,
    label: str,
) -> Run:
    """Run every video through the pipeline once and every temporal setting, and tally."""
    run = Run({name: Tally() for name in (PER_FRAME, *settings)})
    everywhere = np.ones(SHAPE, bool)
    before: dict[str, Mask] = {}
    videos, done, started = len(kinds) * len(seeds), 0, time.perf_counter()
    for kind in kinds:
        for seed in seeds:
            trackers = {name: TemporalFilter(params) for name, params in settings.items()}
            before_video = {name: tally.counters() for name, tally in run.tallies.items()}
            previous: dict[str, Mask] = {}
            last: Frame | None = None
            for frame in render_video(kind, seed, options.frames, options.clearance):
                logits = pipeline.logits(frame.rgb)
                network = pipeline.branch_mask(logits)
                start = time.perf_counter()
                plain = pipeline.filter(network)
                run.filter_ms.append((time.perf_counter() - start) * 1e3)
                per_frame = plain.layer("mask_filtered")
                masks = {PER_FRAME: per_frame}
                buffers = {PER_FRAME: hazards(plain)}
                for number, (name, tracker) in enumerate(trackers.items()):
                    params = tracker.params
                    hint = tracker.hint(frame.rgb)
                    # Rule 2 as Pipeline(temporal=...) makes it, on this frame's logits.
                    mask, extra_ms = pipeline._steady(tracker, network, logits)
                    filtered = plain
                    if hint is not None or mask is not network:
                        # The setting's own filter pass: its steady mask and its hint.
                        filtered = pipeline.filter(
                            mask, stable_hint=hint, hint_relief=params.clearance_relief
                        )
                        extra_ms += sum(filtered.timings.values()) - sum(plain.timings.values())
                    result = tracker.update(frame.rgb, filtered)
                    masks[name] = result.mask_stable
                    buffers[name] = hazards(filtered)
                    run.tallies[name].time_ms += result.time_ms + extra_ms
                    run.tallies[name].timed += 1
                    if number == 0 and result.health.motion is not None and last is not None:
                        run.motion_errors.append(motion_error(result.health.motion, last, frame))
                    if number == 0:
                        run.health.append(
                            {
                                "video": f"{kind} {seed}",
                                "event": frame.event,
                                **result.health.as_dict(),
                            }
                        )
                failed = frame.event in FAILURES
                pair = last is not None and last.event not in FAILURES and not failed
                perfect = (
                    frame.truth.mask,
                    pipeline.filter(frame.truth.mask).layer("mask_filtered"),
                )
                for name, stable in zip(FLOORS, perfect, strict=True):
                    counts = run.floors.setdefault(name, [0, 0])
                    if pair:
                        assert last is not None
                        moved = true_move(previous[name], last, frame)
                        counts[0] += int(np.count_nonzero(stable ^ moved))
                        counts[1] += int(np.count_nonzero(stable | moved))
                    previous[name] = stable
                leaked_now = per_frame[frame.truth.ys, frame.truth.xs] & frame.truth.hazard
                if options.sources:
                    # D = 0 everywhere: the disks that are not there come from D's conflicts.
                    zero = pipeline.filter(network, stable_hint=everywhere, hint_relief=65535)
                    now = source_layers(plain, zero)
                    if pair and last is not None:
                        # The clean mask changed where it is in one frame only.
                        either = {
                            source: layer ^ moved if source == SOURCES[-1] else layer | moved
                            for source, layer in now.items()
                            for moved in [true_move(before[source], last, frame)]
                        }
                        for name in list(masks)[:2]:
                            changed = masks[name] ^ true_move(previous[name], last, frame)
                            counts = run.sources.setdefault(name, {})
                            for source, layer in either.items():
                                part = changed & layer
                                counts[source] = counts.get(source, 0) + int(part.sum())
                                changed &= ~part
                            counts["refinement"] = counts.get("refinement", 0) + int(changed.sum())
                    before = now
                for name, stable in masks.items():
                    tally = run.tallies[name]
                    if pair:
                        assert last is not None
                        moved = true_move(previous[name], last, frame)
                        tally.pairs += 1
                        tally.changed += int(np.count_nonzero(stable ^ moved))
                        tally.forced += int(np.count_nonzero(moved & buffers[name]))
                        tally.union += int(np.count_nonzero(stable | moved))
                    previous[name] = stable
                    if failed:
                        continue
                    codes = eq.outcomes(frame.truth, stable)
                    leaked = codes == 2
                    tally.frames += 1
                    tally.safe += int((~frame.truth.hazard).sum())
                    tally.safe_kept += int((codes == 0).sum())
                    tally.hazard += int(frame.truth.hazard.sum())
                    tally.hazard_leaked += int(leaked.sum())
                    per_kind = tally.kinds.setdefault(kind, [0, 0])
                    per_kind[0] += int(frame.truth.hazard.sum())
                    per_kind[1] += int(leaked.sum())
                    tally.extra_leaks += int((leaked & ~leaked_now).sum())
                last = frame
            for name, tally in run.tallies.items():
                tally.videos.append(
                    [
                        now - then
                        for now, then in zip(tally.counters(), before_video[name], strict=True)
                    ]
                )
            done += 1
            rate = done / (time.perf_counter() - started)
            eq.log(
                f"{label}: {done}/{videos} videos ({kind}, seed {seed}), {rate * 60:.1f} videos/min"
            )
    return run


def source_layers(filtered: FilterResult, zero: FilterResult) -> dict[str, Mask]:
    """The layers of :data:`SOURCES` of one frame; ``zero`` is its filter at D = 0."""
    clean = filtered.layer("mask_clean")
    edge = clean ^ cv2.erode(clean.view(np.uint8), np.ones((3, 3), np.uint8)).view(np.bool_)
    overlap, fixed = filtered.layer("overlap_buffer"), zero.layer("overlap_buffer")
    layers = (filtered.layer("junction_buffer"), overlap & ~fixed, fixed, edge, clean)
    return dict(zip(SOURCES, layers, strict=True))


def sources_table(sources: dict[str, dict[str, int]]) -> str:
    """Changed pixels by source (rows), for each setting measured (columns)."""
    names = list(sources)
    rows = []
    for source in (*SOURCES, "refinement"):
        row = [source]
        for name in names:
            counts = sources[name]
            count = counts.get(source, 0)
            row.append(f"{count} ({eq.fmt(eq.ratio(count, sum(counts.values())))})")
        rows.append(row)
    return eq.markdown_table(["source", *names], rows)


def hazards(filtered: FilterResult) -> Mask:
    """The union of a filter result's junction and overlap buffers."""
    return filtered.layer("junction_buffer") | filtered.layer("overlap_buffer")


def flag_scores(health: list[dict[str, Any]]) -> dict[str, Any]:
    """Failures caught within one frame (by kind) and false alarms on clean frames."""
    caught: dict[str, list[int]] = {name: [0, 0] for name in FAILURES}
    alarms, clean = 0, 0
    for i, record in enumerate(health):
        event = record["event"]
        first = (
            i == 0 or health[i - 1]["event"] != event or health[i - 1]["video"] != record["video"]
        )
        if event in FAILURES and first:
            nxt = (
                health[i + 1]
                if i + 1 < len(health) and health[i + 1]["video"] == record["video"]
                else None
            )
            caught[event][1] += 1
            caught[event][0] += int(record["degraded"] or bool(nxt and nxt["degraded"]))
        elif event not in FAILURES:
            clean += 1
            alarms += int(record["degraded"])
    return {"caught": caught, "false_alarms": alarms, "clean_frames": clean}


SIGNALS = (
    ("brightness", "min", "dark_level"),
    ("sharpness_ratio", "min", "blur_ratio"),
    ("branch_continuity", "min", "area_loss"),
    ("motion_confidence", "min", "min_confidence"),
)


def signal_ranges(health: list[dict[str, Any]]) -> list[list[str]]:
    """Per health signal: its range on clean frames and on each failure (tune seeds)."""
    rows = []
    for signal, _, param in SIGNALS:
        row = [signal, f"{getattr(TemporalParams(), param):g}"]
        for group in ("clean", *FAILURES):
            values = [
                r[signal]
                for r in health
                if r[signal] is not None
                and (r["event"] == group or (group == "clean" and r["event"] not in FAILURES))
            ]
            row.append(f"{min(values):.3g}..{max(values):.3g}" if values else "–")
        rows.append(row)
    return rows


def leaks_more(run: Run, name: str) -> list[str]:
    """The scene types in which setting ``name`` leaks more than per-frame filtering, and
    "pooled" when it does over all of them."""
    base, tally = run.tallies[PER_FRAME], run.tallies[name]
    limits = base.kind_leakage()
    worse = [kind for kind, leakage in tally.kind_leakage().items() if leakage > limits[kind]]
    if tally.metrics()["hazard_leakage"] > base.metrics()["hazard_leakage"]:
        worse.append("pooled")
    return worse


def choose(run: Run) -> str:
    """The tune seeds' choice: the goals on safety come first. Among the settings that leak no
    more than per-frame filtering, pooled and in every scene type, the lowest flicker of those
    whose safe retention is within ``RETENTION_SLACK`` of per-frame filtering's; when none is,
    the highest safe retention."""
    base = run.tallies[PER_FRAME].metrics()
    names = [n for n in run.tallies if n != PER_FRAME]
    safe = [n for n in names if not leaks_more(run, n)]
    pool = safe or names
    close = [
        n
        for n in pool
        if run.tallies[n].metrics()["safe_retention"] >= base["safe_retention"] - RETENTION_SLACK
    ]
    if close:
        return min(close, key=lambda n: run.tallies[n].metrics()["flicker"])
    return max(pool, key=lambda n: run.tallies[n].metrics()["safe_retention"])


def against_per_frame(run: Run, name: str) -> dict[str, float]:
    """Setting ``name`` against per-frame filtering, over the run's videos: flicker as a share of
    per-frame filtering's, and the differences of safe retention and hazard leakage, each with
    its 95 % bootstrap interval (videos drawn with replacement, ``eq.DRAWS`` times; both
    settings see the same draws)."""
    picks = eq.resample(["video"] * len(run.tallies[name].videos))

    def measures(tally: Tally) -> dict[str, NDArray[np.float64]]:
        changed, union, safe, kept, hazard, leaked = (
            np.asarray(tally.videos, np.int64)[picks].sum(axis=1).T
        )
        with np.errstate(divide="ignore", invalid="ignore"):
            return {
                "flicker": changed / union,
                "retention": kept / safe,
                "leakage": leaked / hazard,
            }

    mine, base = measures(run.tallies[name]), measures(run.tallies[PER_FRAME])
    m, b = run.tallies[name].metrics(), run.tallies[PER_FRAME].metrics()
    draws = {
        "flicker_share": (mine["flicker"] / base["flicker"], m["flicker"] / b["flicker"]),
        "retention_difference": (
            mine["retention"] - base["retention"],
            m["safe_retention"] - b["safe_retention"],
        ),
        "leakage_difference": (
            mine["leakage"] - base["leakage"],
            m["hazard_leakage"] - b["hazard_leakage"],
        ),
    }
    out = {}
    for key, (values, point) in draws.items():
        out[key] = point
        out[f"{key}_low"], out[f"{key}_high"] = eq.interval(values[np.isfinite(values)])
    return out


def results_table(run: Run) -> str:
    base = run.tallies[PER_FRAME].metrics()
    rows = []
    for name, tally in run.tallies.items():
        m = tally.metrics()
        rows.append(
            [
                name,
                eq.fmt(m["flicker"]),
                eq.fmt(m["flicker"] / base["flicker"]) if base["flicker"] else "–",
                eq.fmt(m["forced_share"]),
                eq.fmt(m["safe_retention"]),
                eq.fmt(m["hazard_leakage"]),
                str(tally.extra_leaks),
                "–" if name == PER_FRAME else ", ".join(leaks_more(run, name)) or "none",
                "–" if name == PER_FRAME else f"{m['time_ms']:.2f}",
            ]
        )
    headers = [
        "setting",
        "flicker",
        "of per-frame",
        "forced share",
        "safe retention",
        "hazard leakage",
        "extra leaks",
        "leaks more in",
        "ms added",
    ]
    return eq.markdown_table(headers, rows)


def goals(report: Run, chosen: str) -> list[str]:
    base = report.tallies[PER_FRAME].metrics()
    m = report.tallies[chosen].metrics()
    sure = against_per_frame(report, chosen)

    def spread(key: str) -> str:
        return f"95 % interval {eq.signed(sure[key + '_low'])} to {eq.signed(sure[key + '_high'])}"

    flags = flag_scores(report.health)
    filter_ms = float(np.mean(report.filter_ms))
    missed = sum(total - hit for hit, total in flags["caught"].values())
    lines = [
        (
            "flicker <= 40 % of per-frame",
            m["flicker"] <= 0.4 * base["flicker"],
            f"{m['flicker'] / base['flicker']:.2f} x, 95 % interval "
            f"{sure['flicker_share_low']:.2f} to {sure['flicker_share_high']:.2f} x",
        ),
        (
            "safe retention within 0.01 of per-frame",
            m["safe_retention"] >= base["safe_retention"] - RETENTION_SLACK,
            f"{m['safe_retention']:.3f} vs {base['safe_retention']:.3f}, "
            f"{eq.signed(sure['retention_difference'])}, {spread('retention_difference')}",
        ),
        (
            "hazard leakage no higher",
            m["hazard_leakage"] <= base["hazard_leakage"]
            and report.tallies[chosen].extra_leaks == 0,
            f"{m['hazard_leakage']:.4f} vs {base['hazard_leakage']:.4f}, "
            f"{spread('leakage_difference')}, "
            f"{report.tallies[chosen].extra_leaks} extra leaks",
        ),
        (
            "time added <= 3 ms per 720p frame",
            m["time_ms"] <= 3.0,
            f"{m['time_ms']:.2f} ms, {m['time_ms'] / filter_ms:.2f} x the filter's "
            f"{filter_ms:.2f} ms",
        ),
        (
            "flag on every failure within one frame",
            missed == 0,
            f"{missed} missed of {sum(t for _, t in flags['caught'].values())}",
        ),
        (
            "no flag on clean frames",
            flags["false_alarms"] == 0,
            f"{flags['false_alarms']} of {flags['clean_frames']}",
        ),
    ]
    return [f"- {'met' if ok else 'NOT met'}: {text} ({value})" for text, ok, value in lines]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--seeds", type=int, default=1, help="report videos per scene type (seeds 0..)"
    )
    parser.add_argument(
        "--tune-seeds",
        type=int,
        default=4,
        help=f"tune videos per scene type (seeds {TUNE_OFFSET}..; default 4, enough for the "
        "choice's leakage per scene type)",
    )
    parser.add_argument("--frames", type=int, default=24, help="frames per video (>= 8)")
    parser.add_argument(
        "--kinds", nargs="+", default=list(eq.KINDS), choices=eq.KINDS, metavar="KIND"
    )
    parser.add_argument("--clearance", type=int, default=30, help="D of the truth, px")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--model", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=Path("bench-results"))
    parser.add_argument(
        "--sources",
        action="store_true",
        help="also split the per-frame flicker by its source (one more filter pass per frame)",
    )
    options = parser.parse_args(argv)
    if options.frames < 8:
        parser.error("--frames must be at least 8 (the events need room)")
    if options.seeds < 1 or options.tune_seeds < 1:
        parser.error("--seeds and --tune-seeds must be at least 1")
    command = shlex.join(
        ["python", "benches/temporal.py", *(sys.argv[1:] if argv is None else argv)]
    )
    model = options.model or default_model_path()
    started = time.perf_counter()
    pipeline = Pipeline(model, threads=options.threads, layers=REQUIRED_LAYERS)
    defaults = TemporalParams()
    grid = {setting_name(defaults): defaults}
    for keep, confirm, release, relief, mask_relief, smoothing in GRID:
        params = TemporalParams(
            keep_radius=keep,
            confirm_radius=confirm,
            release_frames=release,
            clearance_relief=relief,
            mask_relief=mask_relief,
            mask_smoothing=smoothing,
        )
        grid.setdefault(setting_name(params), params)
    tune = evaluate(
        pipeline,
        options.kinds,
        range(TUNE_OFFSET, TUNE_OFFSET + options.tune_seeds),
        grid,
        options,
        "tune",
    )
    chosen = choose(tune)
    eq.log(f"chosen on the tune seeds: {chosen}")
    report = evaluate(
        pipeline, options.kinds, range(options.seeds), {chosen: grid[chosen]}, options, "report"
    )
    seconds = time.perf_counter() - started
    flags = flag_scores(report.health)
    ranges = eq.markdown_table(
        ["signal", "threshold", "clean frames", *FAILURES], signal_ranges(tune.health)
    )
    caught = ", ".join(f"{name} {hit}/{total}" for name, (hit, total) in flags["caught"].items())
    markdown = "\n".join(
        [
            "# Temporal consistency on synthetic video",
            "",
            f"`{command}`: {len(options.kinds)} scene types x {options.seeds} report and "
            f"{options.tune_seeds} tune videos of {options.frames} frames, network at input "
            f"scale {scale_text(pipeline.input_scale)}, {seconds:.0f} s.",
            "",
            f"## Goals (report seeds, `{chosen}`)",
            "",
            "The intervals resample the report videos (drawn with replacement, "
            f"{eq.DRAWS} times, the same draws for both settings).",
            "",
            *goals(report, chosen),
            "",
            "## Report seeds",
            "",
            results_table(report),
            "",
            f"Health flag: failures caught within one frame: {caught}; "
            f"false alarms: {flags['false_alarms']} of {flags['clean_frames']} clean frames.",
            "",
            motion_line(report.motion_errors),
            "",
            report.floor_line(),
            "",
            "## Tune seeds",
            "",
            results_table(tune),
            "",
            tune.floor_line(),
            "",
            f"Chosen: `{chosen}` (among the settings that leak no more than per-frame "
            "filtering, pooled and in every scene type, the lowest flicker with safe retention "
            f"within {RETENTION_SLACK} of per-frame filtering's, or else the highest safe "
            "retention).",
            "",
            "Health signals (the first setting's records), clean frames against each failure:",
            "",
            ranges,
            "",
            *(
                [
                    "Flicker by source: changed pixels (and their share) of the frame's own "
                    "decision and of the first temporal setting, each assigned to the first "
                    "source of the frame's own filter that holds it now or in the previous "
                    "frame:",
                    "",
                    sources_table(tune.sources),
                    "",
                ]
                if options.sources
                else []
            ),
        ]
    )
    options.out.mkdir(parents=True, exist_ok=True)
    (options.out / "temporal.md").write_text(markdown)
    payload = {
        "command": command,
        "seconds": seconds,
        "model": read_model_info(model).as_dict(),
        "input_scale": pipeline.input_scale,
        "versions": library_versions(),
        "chosen": chosen,
        "intervals": against_per_frame(report, chosen),
        "settings": {name: p.as_dict() for name, p in grid.items()},
        "report": {name: {**vars(t), **t.metrics()} for name, t in report.tallies.items()},
        "tune": {name: {**vars(t), **t.metrics()} for name, t in tune.tallies.items()},
        "flags": flags,
        "health": report.health,
        "filter_ms": float(np.mean(report.filter_ms)),
        "motion_errors": report.motion_errors,
        "flicker_sources": tune.sources,
        "floors": {"report": report.floors, "tune": tune.floors},
    }
    (options.out / "temporal.json").write_text(json.dumps(payload, indent=1, default=float) + "\n")
    print(markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
