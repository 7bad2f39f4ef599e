"""Temporal stable masks and the frame health record (``branchfilter.temporal``), through
:class:`branchfilter.Pipeline` and ``branchfilter run``, and ``benches/temporal.py`` at its
smallest size.

The unit tests build :class:`FilterResult` layers by hand, so that each rule is seen alone, on
textured frames that phase correlation follows exactly (``np.roll``). The tests named
``test_shipped_*`` run the model shipped in the package.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

import branchfilter as bf
from branchfilter import FilterParams, FilterResult, Pipeline, reference
from branchfilter.cli import main
from branchfilter.io import VideoReader
from branchfilter.temporal import (
    REASONS,
    FrameHealth,
    TemporalFilter,
    TemporalParams,
    shift_mask,
)

from strategies import clearance_params, masks, stable_hints
from test_parity import assert_same_result

SHAPE = (96, 128)
BENCHES = Path(__file__).resolve().parents[1] / "benches"

Mask = NDArray[np.bool_]


def texture(seed: int = 0, shape: tuple[int, int] = SHAPE) -> NDArray[np.uint8]:
    """A grey RGB frame with blobs of a few px: phase correlation finds its shifts exactly."""
    noise = np.random.default_rng(seed).random(shape).astype(np.float32)
    blobs = cv2.GaussianBlur(noise, (0, 0), 2.0)
    grey = np.clip((blobs - blobs.mean()) / blobs.std() * 40 + 120, 0, 255).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def empty() -> Mask:
    return np.zeros(SHAPE, bool)


def result(
    clean: Mask,
    stable: Mask | None = None,
    junction: Mask | None = None,
    overlap: Mask | None = None,
) -> FilterResult:
    """A FilterResult with the layers the temporal step reads; the per-frame decision is the
    clean mask outside the buffers unless given."""
    junction = empty() if junction is None else junction
    overlap = empty() if overlap is None else overlap
    if stable is None:
        stable = clean & ~junction & ~overlap
    return FilterResult(
        mask_clean=clean,
        junction_buffer=junction,
        overlap_buffer=overlap,
        mask_filtered=stable,
        column_runs=np.zeros(SHAPE[1], np.int32),
        stats={},
        params=FilterParams(),
    )


def bar(x0: int, x1: int, y0: int = 8, y1: int = 88) -> Mask:
    mask = empty()
    mask[y0:y1, x0:x1] = True
    return mask


def test_the_first_frame_is_the_per_frame_decision_and_reset_starts_again() -> None:
    tracker = TemporalFilter()
    frame = texture()
    first = tracker.update(frame, result(bar(20, 30)))
    np.testing.assert_array_equal(first.mask_stable, bar(20, 30))
    assert first.health.frame == 0 and first.health.motion is None
    assert first.health.stable_changed is None and not first.health.degraded
    # A piece the per-frame rule drops stays stable (the clean mask still holds it) ...
    second = tracker.update(frame, result(bar(20, 30), stable=bar(20, 30, 8, 50)))
    np.testing.assert_array_equal(second.mask_stable, bar(20, 30))
    assert second.health.frame == 1 and second.health.motion == pytest.approx((0, 0), abs=0.1)
    # ... but not after a reset, which forgets the past.
    tracker.reset()
    third = tracker.update(frame, result(bar(20, 30), stable=bar(20, 30, 8, 50)))
    np.testing.assert_array_equal(third.mask_stable, bar(20, 30, 8, 50))
    assert third.health.frame == 0 and third.health.motion is None


def test_a_new_stable_piece_waits_one_frame_for_support() -> None:
    tracker = TemporalFilter(TemporalParams(confirm_radius=2))
    frame = texture()
    tracker.update(frame, result(bar(20, 30)))
    both = bar(20, 30) | bar(80, 90)
    # The far bar is new: it needs a frame of support.
    np.testing.assert_array_equal(tracker.update(frame, result(both)).mask_stable, bar(20, 30))
    np.testing.assert_array_equal(tracker.update(frame, result(both)).mask_stable, both)
    # Growth within confirm_radius of the stable mask is taken at once.
    grown = bar(20, 32) | bar(80, 90)
    np.testing.assert_array_equal(tracker.update(frame, result(grown)).mask_stable, grown)


def test_without_confirmation_every_per_frame_stable_pixel_is_stable() -> None:
    tracker = TemporalFilter(TemporalParams(confirm_radius=None))
    frame = texture()
    tracker.update(frame, result(bar(20, 30)))
    both = bar(20, 30) | bar(80, 90)
    np.testing.assert_array_equal(tracker.update(frame, result(both)).mask_stable, both)
    assert tracker.params.as_dict()["confirm_radius"] is None


def test_hazards_of_the_current_frame_are_never_delayed() -> None:
    tracker = TemporalFilter(TemporalParams(keep_radius=1))
    frame = texture()
    tracker.update(frame, result(bar(20, 30)))
    box = bar(15, 35, 40, 60)
    out = tracker.update(frame, result(bar(20, 30), junction=box))
    assert not (out.mask_stable & box).any()
    disk = bar(22, 28, 10, 20)
    out = tracker.update(frame, result(bar(20, 30), overlap=disk))
    assert not (out.mask_stable & disk).any()


def test_release_frames_keeps_a_vanished_buffer_out_for_a_while() -> None:
    tracker = TemporalFilter(TemporalParams(release_frames=3))
    frame = texture()
    box = bar(18, 32, 40, 60)
    tracker.update(frame, result(bar(20, 30)))
    tracker.update(frame, result(bar(20, 30), junction=box))
    for _ in range(2):
        out = tracker.update(frame, result(bar(20, 30)))
        assert not (out.mask_stable & box).any()
    np.testing.assert_array_equal(
        tracker.update(frame, result(bar(20, 30))).mask_stable, bar(20, 30)
    )


@given(
    dx=st.integers(-12, 12),
    dy=st.integers(-12, 12),
    blips=st.lists(st.tuples(st.integers(0, 110), st.integers(0, 80)), max_size=4),
)
def test_moved_decisions_follow_the_image_and_buffers_always_win(
    dx: int, dy: int, blips: list[tuple[int, int]]
) -> None:
    tracker = TemporalFilter(TemporalParams(motion_scale=1))  # exact on so small a frame
    frame = texture(3)
    clean = bar(40, 52, 20, 76) | bar(30, 90, 44, 52)
    tracker.update(frame, result(clean))
    moved_frame = np.roll(frame, (dy, dx), axis=(0, 1))
    moved_clean = shift_mask(clean, dx, dy)
    junction = empty()
    for x, y in blips:
        junction[y : y + 14, x : x + 14] = True
    out = tracker.update(moved_frame, result(moved_clean, junction=junction))
    assert out.health.motion == pytest.approx((dx, dy), abs=0.5)
    assert not (out.mask_stable & junction).any()
    # Every pixel of the moved mask outside the buffers (and their 1 px ring) is still stable.
    ring = cv2.dilate(junction.view(np.uint8), np.ones((3, 3), np.uint8)).view(bool)
    np.testing.assert_array_equal(out.mask_stable & ~ring, moved_clean & ~ring)
    assert out.health.stable_changed is not None and out.health.stable_changed < 0.5


def test_the_steady_mask_grows_into_the_weak_mask_only_where_the_past_was_branch() -> None:
    tracker = TemporalFilter(TemporalParams(motion_scale=1))  # exact on so small a frame
    frames = [texture(3), np.roll(texture(3), (4, 8), axis=(0, 1))]
    first, weak_first = bar(20, 30), bar(10, 40)
    tracker.hint(frames[0])
    # No past: the network's own mask.
    steady = tracker.steady_mask(first, weak_first)
    np.testing.assert_array_equal(steady, first)
    tracker.update(frames[0], result(steady))
    # The bar moved by (8, 4) and the network now marks only part of it; the weak mask holds it
    # all, and a weak blob far from the past.
    mask, weak = bar(28, 33, 12, 60), bar(28, 38, 12, 92) | bar(90, 100)
    tracker.hint(frames[1])
    steady = tracker.steady_mask(mask, weak)
    expected = mask | (shift_mask(first, 8, 4) & weak)
    np.testing.assert_array_equal(steady, expected)
    assert steady[80, 35] and not steady[50, 95]  # held where it was branch, nowhere else
    assert not (mask & ~steady).any()  # it only grows
    assert not steady.flags.writeable and not np.shares_memory(steady, mask)


def test_the_steady_mask_forgets_the_past_on_a_degraded_frame() -> None:
    tracker = TemporalFilter()
    frame = texture(3)
    tracker.hint(frame)
    tracker.update(frame, result(tracker.steady_mask(bar(20, 30), bar(20, 30))))
    dark = (frame // 20).astype(np.uint8)
    tracker.hint(dark)
    np.testing.assert_array_equal(tracker.steady_mask(empty(), bar(0, 60)), empty())
    tracker.update(dark, result(empty()))
    # The dark frame was no reference: the next one starts afresh.
    tracker.hint(frame)
    np.testing.assert_array_equal(tracker.steady_mask(empty(), bar(0, 60)), empty())
    # Without stabilizing, the mask is the network's.
    health_only = TemporalFilter(stabilize=False)
    for _ in range(2):
        health_only.hint(frame)
        out = health_only.steady_mask(bar(20, 30), bar(0, 60))
        np.testing.assert_array_equal(out, bar(20, 30))
        health_only.update(frame, result(out))


def test_the_steady_mask_checks_its_input() -> None:
    tracker = TemporalFilter()
    with pytest.raises(bf.BranchfilterValueError, match="hint"):
        tracker.steady_mask(bar(20, 30), bar(20, 30))
    tracker.hint(texture())
    with pytest.raises(bf.BranchfilterTypeError, match="weak must be a numpy bool"):
        tracker.steady_mask(bar(20, 30), bar(20, 30).astype(np.uint8))
    with pytest.raises(bf.BranchfilterTypeError, match="mask must be a numpy bool"):
        tracker.steady_mask([[True]], bar(20, 30))  # type: ignore[arg-type]
    with pytest.raises(bf.BranchfilterValueError, match="shape"):
        tracker.steady_mask(bar(20, 30)[:10], bar(20, 30))
    with pytest.raises(bf.BranchfilterValueError, match="mask_relief"):
        TemporalParams(mask_relief=-1)
    with pytest.raises(bf.BranchfilterTypeError, match="mask_relief"):
        TemporalParams(mask_relief="2")  # type: ignore[arg-type]


def test_shift_mask_moves_and_fills() -> None:
    mask = np.arange(12, dtype=np.uint8).reshape(3, 4)
    np.testing.assert_array_equal(shift_mask(mask, 1, 0)[:, 1:], mask[:, :-1])
    assert (shift_mask(mask, 1, 0, fill=7)[:, 0] == 7).all()
    np.testing.assert_array_equal(shift_mask(mask, 0, -1)[:-1], mask[1:])
    assert not shift_mask(mask, 4, 0).any() and not shift_mask(mask, 0, -3).any()
    # An array fill gives its own pixels to what comes in, whatever the direction.
    fill = np.full_like(mask, 200) + np.arange(12, dtype=np.uint8).reshape(3, 4)
    for dx, dy in [(0, 0), (1, 0), (-2, 1), (0, -2), (3, 2), (4, 0), (0, -3)]:
        moved = shift_mask(mask, dx, dy, fill=fill)
        came_in = shift_mask(np.zeros_like(mask), dx, dy, fill=1).view(bool)
        np.testing.assert_array_equal(moved[came_in], fill[came_in])
        np.testing.assert_array_equal(moved[~came_in], shift_mask(mask, dx, dy)[~came_in])


def test_the_smooth_mask_follows_the_running_mean_where_the_frame_is_unsure() -> None:
    params = TemporalParams(motion_scale=1, mask_smoothing=0.5)  # band 3
    tracker = TemporalFilter(params)
    frames = [texture(3), np.roll(texture(3), (4, 8), axis=(0, 1))]
    first = np.where(bar(20, 30), 2.0, -2.0).astype(np.float32)  # unsure everywhere
    tracker.hint(frames[0])
    # No past: the network's own mask.
    smooth = tracker.smooth_mask(first >= 0, first)
    np.testing.assert_array_equal(smooth, bar(20, 30))
    tracker.update(frames[0], result(smooth))
    # The content moved by (8, 4). The network now leans weakly to background everywhere,
    # but is sure of a new bar and sure that part of the old one is background.
    margin = np.full(SHAPE, -1.0, np.float32)
    margin[bar(90, 100)] = 5.0
    sure_background = bar(28, 33, 12, 60)
    margin[sure_background] = -5.0
    tracker.hint(frames[1])
    smooth = tracker.smooth_mask(margin >= 0, margin)
    # The mean of the two frames' margins, the first moved (-1 where it came in).
    mean = 0.5 * margin + 0.5 * shift_mask(first, 8, 4, fill=margin)
    np.testing.assert_array_equal(smooth, np.where(np.abs(margin) <= 3, mean > 0, margin >= 0))
    expected = (shift_mask(bar(20, 30), 8, 4) & ~sure_background) | bar(90, 100)
    np.testing.assert_array_equal(smooth, expected)
    assert not smooth.flags.writeable
    # It goes both ways: a pixel the frame marks unsurely is dropped where the past had none.
    tracker.update(frames[1], result(smooth))
    shaky = np.full(SHAPE, -5.0, np.float32)
    shaky[bar(90, 100)] = 5.0
    shaky[bar(50, 60)] = 1.0
    tracker.hint(frames[1])
    smooth = tracker.smooth_mask(shaky >= 0, shaky)
    np.testing.assert_array_equal(smooth, bar(90, 100))


def test_the_smooth_mask_forgets_the_past_on_a_degraded_frame() -> None:
    tracker = TemporalFilter(TemporalParams(mask_smoothing=0.9))
    frame, dark = texture(3), (texture(3) // 20).astype(np.uint8)
    was = np.where(bar(20, 30), 2.0, -2.0).astype(np.float32)
    now = np.full(SHAPE, -1.0, np.float32)
    tracker.hint(frame)
    tracker.update(frame, result(tracker.smooth_mask(was >= 0, was)))
    tracker.hint(dark)
    np.testing.assert_array_equal(tracker.smooth_mask(empty(), now), empty())
    tracker.update(dark, result(empty()))
    # The dark frame was no reference: the next one starts afresh.
    tracker.hint(frame)
    np.testing.assert_array_equal(tracker.smooth_mask(empty(), now), empty())
    # Without stabilizing, the mask is the network's.
    health_only = TemporalFilter(TemporalParams(mask_smoothing=0.9), stabilize=False)
    for margin in (was, now):
        health_only.hint(frame)
        out = health_only.smooth_mask(margin >= 0, margin)
        np.testing.assert_array_equal(out, margin >= 0)
        health_only.update(frame, result(out))


def test_the_smooth_mask_checks_its_input() -> None:
    tracker = TemporalFilter(TemporalParams(mask_smoothing=0.5))
    margin = np.zeros(SHAPE, np.float32)
    with pytest.raises(bf.BranchfilterValueError, match="hint"):
        tracker.smooth_mask(empty(), margin)
    tracker.hint(texture())
    with pytest.raises(bf.BranchfilterTypeError, match="margin must be a numpy float32"):
        tracker.smooth_mask(empty(), margin.astype(np.float64))
    with pytest.raises(bf.BranchfilterTypeError, match="mask must be a numpy bool"):
        tracker.smooth_mask(margin, margin)
    with pytest.raises(bf.BranchfilterValueError, match="shape"):
        tracker.smooth_mask(empty(), margin[:10])
    margin[5, 5] = np.nan
    with pytest.raises(bf.BranchfilterValueError, match="finite"):
        tracker.smooth_mask(empty(), margin)
    for bad in ({"mask_smoothing": 1.0}, {"mask_smoothing": -0.1}, {"mask_band": 0}):
        with pytest.raises(bf.BranchfilterValueError, match=next(iter(bad))):
            TemporalParams(**bad)
    with pytest.raises(bf.BranchfilterValueError, match="set one of them"):
        TemporalParams(mask_relief=2, mask_smoothing=0.5)


def health_of(tracker: TemporalFilter, frame: NDArray[np.uint8], clean: Mask) -> FrameHealth:
    return tracker.update(frame, result(clean)).health


@pytest.mark.parametrize(
    ("make", "reason"),
    [
        (lambda f: (f * 0.03).astype(np.uint8), "too_dark"),
        (lambda f: cv2.GaussianBlur(f, (0, 0), 6), "too_blurred"),
        (lambda f: texture(99), "motion_failed"),
    ],
    ids=["blackout", "blur", "unrelated"],
)
def test_a_failed_frame_is_flagged_and_the_next_good_one_is_not(make, reason) -> None:  # type: ignore[no-untyped-def]
    tracker = TemporalFilter()
    frame, clean = texture(), bar(20, 40)
    for _ in range(3):
        assert not health_of(tracker, frame, clean).degraded
    failed = health_of(tracker, make(frame), clean)
    assert failed.degraded and reason in failed.reasons
    assert set(failed.reasons) <= set(REASONS)
    # The fallback is the per-frame decision.
    assert tracker.update(frame, result(clean, stable=bar(20, 30))).health.degraded is False


def test_a_sudden_loss_of_branch_area_is_flagged() -> None:
    tracker = TemporalFilter()
    frame = texture()
    health_of(tracker, frame, bar(20, 60))
    lost = health_of(tracker, frame, bar(20, 25))
    assert lost.degraded and lost.reasons == ("branch_area_loss",)
    assert lost.branch_continuity == pytest.approx(5 / 40)
    assert not health_of(tracker, frame, bar(20, 58)).degraded
    # A frame with almost no branch to begin with is not judged.
    tracker.reset()
    health_of(tracker, frame, bar(20, 21, 8, 10))
    assert not health_of(tracker, frame, empty()).degraded


def test_a_lasting_change_is_rebased_after_rebase_after_frames() -> None:
    tracker = TemporalFilter(TemporalParams(rebase_after=2))
    frame = texture()
    health_of(tracker, frame, bar(20, 60))
    assert health_of(tracker, frame, bar(20, 25)).degraded
    assert health_of(tracker, frame, bar(20, 25)).degraded
    assert not health_of(tracker, frame, bar(20, 25)).degraded


def test_health_is_json_ready() -> None:
    tracker = TemporalFilter()
    tracker.update(texture(), result(bar(20, 30)))
    record = tracker.update(texture(), result(bar(20, 30))).health.as_dict()
    assert json.loads(json.dumps(record)) == record
    assert record["motion"] == pytest.approx([0, 0], abs=0.1) and record["reasons"] == []


def test_stabilize_false_tracks_health_only() -> None:
    tracker = TemporalFilter(stabilize=False)
    frame = texture()
    tracker.update(frame, result(bar(20, 30)))
    out = tracker.update(frame, result(bar(20, 30), stable=bar(20, 30, 8, 50)))
    np.testing.assert_array_equal(out.mask_stable, bar(20, 30, 8, 50))


def test_bad_input_gets_clear_errors() -> None:
    tracker = TemporalFilter()
    good = result(bar(20, 30))
    with pytest.raises(bf.BranchfilterTypeError, match="uint8"):
        tracker.update(texture().astype(np.float32), good)  # type: ignore[arg-type]
    with pytest.raises(bf.BranchfilterTypeError, match="numpy array"):
        tracker.update([[0]], good)  # type: ignore[arg-type]
    with pytest.raises(bf.BranchfilterValueError, match="shape"):
        tracker.update(texture()[:50], good)
    with pytest.raises(bf.BranchfilterTypeError, match="FilterResult"):
        tracker.update(texture(), bar(20, 30))  # type: ignore[arg-type]
    with pytest.raises(bf.BranchfilterValueError, match="no layer 'mask_clean'"):
        tracker.update(texture(), bf.filter_mask(bar(20, 30), layers=["mask_filtered"]))
    tracker.update(texture(), good)
    small = bf.filter_mask(np.zeros((40, 40), bool))
    with pytest.raises(bf.BranchfilterValueError, match="reset"):
        tracker.update(texture(shape=(40, 40)), small)
    tracker.reset()
    tracker.update(texture(shape=(40, 40))[..., 0], small)  # grey frames are fine
    with pytest.raises(bf.BranchfilterValueError, match="keep_radius"):
        TemporalParams(keep_radius=16)
    with pytest.raises(bf.BranchfilterValueError, match="confirm_radius"):
        TemporalParams(confirm_radius=256)
    with pytest.raises(bf.BranchfilterTypeError, match="blur_ratio"):
        TemporalParams(blur_ratio="low")  # type: ignore[arg-type]
    with pytest.raises(bf.BranchfilterValueError, match="area_loss"):
        TemporalParams(area_loss=1.5)
    with pytest.raises(bf.BranchfilterTypeError, match="TemporalParams"):
        TemporalFilter({"keep_radius": 1})  # type: ignore[arg-type]


def moving_frames(count: int, shape: tuple[int, int] = (96, 160)) -> list[NDArray[np.uint8]]:
    """A dark bar on a textured background, panning right 3 px a frame."""
    base = texture(5, (shape[0], shape[1] + 3 * count))
    base[:, 60:72] = (60, 40, 30)
    return [np.ascontiguousarray(base[:, 3 * i : 3 * i + shape[1]]) for i in range(count)]


def steady_by_hand(
    pipeline: Pipeline, tracker: TemporalFilter, logits: NDArray[np.float32]
) -> Mask:
    """The network's mask as the temporal mode steadies it (rule 2), with the public steps."""
    params, mask = tracker.params, pipeline.branch_mask(logits)
    if params.mask_relief > 0:
        return tracker.steady_mask(mask, pipeline.branch_mask(logits, relief=params.mask_relief))
    return tracker.smooth_mask(mask, pipeline.branch_margin(logits))


@pytest.mark.parametrize(
    "params",
    [TemporalParams(mask_relief=2.0), TemporalParams(mask_smoothing=0.5)],
    ids=["relief", "smoothing"],
)
def test_shipped_pipeline_temporal_keeps_the_per_frame_result_beside_it(
    params: TemporalParams,
) -> None:
    frames = moving_frames(3)
    plain = Pipeline(threads=1)
    temporal = Pipeline(threads=1, temporal=params, layers=["mask_filtered"])
    tracker = TemporalFilter(params)
    for index, frame in enumerate(frames):
        out, expected = temporal(frame), plain(frame)
        assert out.health is not None and out.health.frame == index
        assert out.temporal is not None and "temporal" in out.timings
        # The same steps by hand: the steadied mask of the network's logits, filtered with
        # the hint, then the update.
        logits = plain.logits(frame)
        hint = tracker.hint(frame)
        mask = steady_by_hand(plain, tracker, logits)
        np.testing.assert_array_equal(out.mask, mask)
        if params.mask_relief > 0:
            assert not (expected.mask & ~out.mask).any()  # it only grows
        filtered = plain.filter(mask, stable_hint=hint, hint_relief=params.clearance_relief)
        np.testing.assert_array_equal(out.mask_filtered_frame, filtered.mask_filtered)
        stable = tracker.update(frame, filtered).mask_stable
        np.testing.assert_array_equal(out.mask_filtered, stable)
        assert out.mask_filtered is out.temporal.mask_stable
        assert expected.health is None and expected.mask_filtered is expected.mask_filtered_frame
    # By default the network's mask is the filter's; without the clearance relief either, the
    # frame's own decision is the per-frame pipeline's.
    default = Pipeline(threads=1, temporal=True)
    off = Pipeline(threads=1, temporal=TemporalParams(clearance_relief=0))
    for frame in frames:
        expected = plain(frame)
        np.testing.assert_array_equal(default(frame).mask, expected.mask)
        np.testing.assert_array_equal(off(frame).mask_filtered_frame, expected.mask_filtered)
    temporal.reset()
    assert temporal(frames[0]).health.frame == 0  # type: ignore[union-attr]
    custom = Pipeline(threads=1, temporal=TemporalParams(keep_radius=0))
    assert custom.temporal is not None and custom.temporal.params.keep_radius == 0
    with pytest.raises(bf.BranchfilterTypeError, match="temporal"):
        Pipeline(threads=1, temporal="yes")  # type: ignore[arg-type]


def write_video(path: Path, frames: list[NDArray[np.uint8]]) -> list[NDArray[np.uint8]]:
    """A Motion-JPEG AVI of ``frames``; returns them as decoded back (RGB)."""
    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (width, height))
    for frame in frames:
        writer.write(np.ascontiguousarray(frame[..., ::-1]))
    writer.release()
    return [frame for frame in VideoReader(path)]


def test_shipped_run_on_a_video_is_temporal_unless_told_not(tmp_path: Path) -> None:
    source = tmp_path / "clip.avi"
    decoded = write_video(source, moving_frames(3))
    options = ["--model", str(bf.pipeline.default_model_path()), "--threads", "1"]
    assert main(["run", str(source), "-o", str(tmp_path / "on"), *options]) == 0
    assert main(["run", str(source), "-o", str(tmp_path / "off"), "--no-temporal", *options]) == 0
    pipeline = Pipeline(threads=1, temporal=True)
    for index, frame in enumerate(decoded):
        name = f"frame_{index:06d}"
        out = pipeline(frame)
        on = json.loads((tmp_path / "on" / f"{name}.json").read_text())
        off = json.loads((tmp_path / "off" / f"{name}.json").read_text())
        assert out.health is not None
        assert on["health"]["frame"] == index and "health" not in off
        assert on["health"]["degraded"] == out.health.degraded
        written = cv2.imread(str(tmp_path / "on" / f"{name}_filtered.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(written != 0, out.mask_filtered)
    summary = json.loads((tmp_path / "on" / "run.json").read_text())
    assert summary["temporal"] == TemporalParams().as_dict()
    assert summary["degraded_frames"] == 0
    assert json.loads((tmp_path / "off" / "run.json").read_text())["temporal"] is None


@pytest.mark.parametrize(
    ("name", "value", "bad", "error"),
    [
        ("mask_relief", 2.0, "-1", "mask_relief must be in 0..1000"),
        ("mask_smoothing", 0.5, "1", "mask_smoothing must be in 0..0.95"),
    ],
    ids=["relief", "smoothing"],
)
def test_shipped_run_takes_the_mask_steadying(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    name: str,
    value: float,
    bad: str,
    error: str,
) -> None:
    source = tmp_path / "clip.avi"
    decoded = write_video(source, moving_frames(3))
    options = ["--model", str(bf.pipeline.default_model_path()), "--threads", "1"]
    flag = "--" + name.replace("_", "-")
    out = tmp_path / "steady"
    assert main(["run", str(source), "-o", str(out), flag, str(value), *options]) == 0
    assert json.loads((out / "run.json").read_text())["temporal"][name] == value
    pipeline = Pipeline(threads=1, temporal=TemporalParams(**{name: value}))
    for index, frame in enumerate(decoded):
        expected = pipeline(frame)
        written = cv2.imread(str(out / f"frame_{index:06d}_mask.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(written != 0, expected.mask)
    # A bad value is refused for any input, before anything runs.
    image = tmp_path / "frame.png"
    cv2.imwrite(str(image), decoded[0])
    assert main(["run", str(image), "-o", str(tmp_path / "bad"), flag, bad]) == 2
    assert error in capsys.readouterr().err
    both = ["--mask-relief", "2", "--mask-smoothing", "0.5"]
    assert main(["run", str(image), "-o", str(tmp_path / "bad"), *both]) == 2
    assert "set one of them" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_the_bench_chooses_no_setting_that_leaks_more_in_any_scene_type(
    load_script: Callable[[Path], Any],
) -> None:
    bench = load_script(BENCHES / "temporal.py")

    def tally(flicker: int, kept: int, kinds: dict[str, list[int]]) -> Any:
        hazard = sum(total for total, _ in kinds.values())
        leaked = sum(leak for _, leak in kinds.values())
        return bench.Tally(
            safe=1000, safe_kept=kept, hazard=hazard, hazard_leaked=leaked,
            changed=flicker, union=1000, kinds=kinds,
        )  # fmt: skip

    run = bench.Run(
        {
            bench.PER_FRAME: tally(200, 800, {"a": [100, 10], "b": [100, 10]}),
            # Less leakage pooled, and the lowest flicker, but more in scene type b.
            "pooled only": tally(50, 800, {"a": [100, 2], "b": [100, 12]}),
            "safe": tally(80, 795, {"a": [100, 9], "b": [100, 10]}),
            "safe, slower to keep": tally(60, 780, {"a": [100, 9], "b": [100, 9]}),
        }
    )
    assert bench.leaks_more(run, "pooled only") == ["b"]
    assert bench.leaks_more(run, "safe") == []
    assert bench.choose(run) == "safe"  # the lowest flicker within the retention slack
    del run.tallies["safe"]
    assert bench.choose(run) == "safe, slower to keep"  # else the highest retention


def test_the_bench_resamples_whole_videos_against_per_frame_filtering(
    load_script: Callable[[Path], Any],
) -> None:
    bench = load_script(BENCHES / "temporal.py")

    def tally(videos: list[list[int]]) -> Any:
        t = bench.Tally(videos=videos)
        for name, total in zip(bench.VIDEO_COUNTS, np.sum(videos, axis=0), strict=True):
            setattr(t, name, int(total))
        return t

    # (changed, union, safe, safe_kept, hazard, hazard_leaked) per video.
    base = [[20, 100, 1000, 800, 100, 10], [60, 100, 500, 300, 50, 5], [10, 200, 800, 700, 0, 0]]
    halved = [[c // 2, u, s, k, h, leak] for c, u, s, k, h, leak in base]
    varied = [[10, 100, 1000, 790, 100, 8], [50, 100, 500, 280, 50, 5], [10, 200, 800, 690, 0, 0]]
    run = bench.Run(
        {bench.PER_FRAME: tally(base), "halved": tally(halved), "varied": tally(varied)}
    )
    same = bench.against_per_frame(run, bench.PER_FRAME)
    assert same["flicker_share"] == same["flicker_share_low"] == same["flicker_share_high"] == 1
    assert same["retention_difference_low"] == same["retention_difference_high"] == 0
    # Half the changed pixels in every video: every draw says 0.5, retention unchanged.
    half = bench.against_per_frame(run, "halved")
    assert half["flicker_share_low"] == pytest.approx(0.5) == half["flicker_share_high"]
    assert half["retention_difference"] == 0 == half["retention_difference_high"]
    vary = bench.against_per_frame(run, "varied")
    assert vary["flicker_share"] == pytest.approx(70 / 90)
    assert vary["flicker_share_low"] < vary["flicker_share"] < vary["flicker_share_high"]
    assert vary["retention_difference_high"] < 0, "it keeps less in every video"
    assert vary["leakage_difference_low"] < 0 <= vary["leakage_difference_high"]


@pytest.mark.timeout(600)
def test_the_temporal_benchmark_runs_and_reports_the_goals(tmp_path: Path) -> None:
    done = subprocess.run(
        [
            sys.executable,
            str(BENCHES / "temporal.py"),
            "--frames",
            "8",
            "--kinds",
            "crossings",
            "--tune-seeds",
            "1",
            "--threads",
            "2",
            "--out",
            str(tmp_path),
            "--sources",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    report = (tmp_path / "temporal.md").read_text()
    assert "## Goals (report seeds" in report and "| per-frame |" in report
    payload = json.loads((tmp_path / "temporal.json").read_text())
    assert payload["chosen"] in payload["settings"]
    assert len(payload["health"]) == 8
    assert set(payload["flags"]["caught"]) == {"blackout", "blur", "hidden"}
    assert {"flicker", "safe_retention", "hazard_leakage", "extra_leaks", "time_ms"} <= set(
        payload["report"][payload["chosen"]]
    )
    sure = payload["intervals"]
    assert sure["flicker_share_low"] <= sure["flicker_share_high"]
    assert "95 % interval" in report
    videos = payload["report"][payload["chosen"]]["videos"]
    assert len(videos) == 1 and videos[0][0] == payload["report"][payload["chosen"]]["changed"]
    sources = payload["flicker_sources"]
    assert "Flicker by source" in report
    assert set(sources) == {"per-frame", next(iter(payload["settings"]))}
    assert all("clearance conflicts" in counts for counts in sources.values())
    assert sum(sources["per-frame"].values()) > 0
    # The floors: the true masks flicker too (resampling), the filter on them more.
    assert "Flicker with perfect segmentation" in report
    floors = payload["floors"]["report"]
    (mask_changed, mask_union), (filter_changed, filter_union) = floors.values()
    assert 0 < mask_changed < mask_union and 0 < filter_changed < filter_union


# --------------------------------------------------------------------------------------------
# The hysteresis hint: the filter's clearance test at D - delta where the sequence was stable.


def test_the_hinted_filter_matches_the_reference_at_every_thread_count() -> None:
    changed = 0

    @settings(max_examples=max(150, settings().max_examples))
    @given(data=st.data(), params=clearance_params(), threads=st.sampled_from([1, 2, 4]))
    def check(data: st.DataObject, params: dict[str, int | str], threads: int) -> None:
        nonlocal changed
        mask = data.draw(masks())
        hint = data.draw(stable_hints(mask))
        relief = data.draw(st.one_of(st.integers(0, 8), st.integers(0, 40), st.just(65535)))
        fast = bf.filter_mask(mask, threads=threads, stable_hint=hint, hint_relief=relief, **params)
        assert_same_result(
            fast, reference.filter_mask(mask, stable_hint=hint, hint_relief=relief, **params)
        )
        plain = bf.filter_mask(mask, threads=threads, **params)
        changed += int(fast.stats["clearance_conflicts"] != plain.stats["clearance_conflicts"])
        # Relief only takes conflicts away.
        assert fast.stats["clearance_conflicts"] <= plain.stats["clearance_conflicts"]

    check()
    assert changed >= 5  # the hint is seen to matter (measured: 15-30 of 150)


def two_bars(gap: int, shape: tuple[int, int] = SHAPE) -> Mask:
    """Two horizontal bars 7 px thick, ``gap`` background rows apart: their centre lines are
    ``gap + 7`` apart and their radius is 4 (k = 16), so at clearance ``D`` they conflict when
    ``gap + 7 <= D + 4``."""
    mask = np.zeros(shape, bool)
    mask[20:27, 10:118] = True
    mask[27 + gap : 34 + gap, 10:118] = True
    return mask


def clean(mask: Mask) -> Mask:
    """The filter's clean mask (the opening rounds the bars' corners)."""
    return bf.filter_mask(mask).mask_clean


def test_a_hint_relieves_only_its_own_pixels() -> None:
    # 25 + 7 = 32: a conflict at D = 30 (<= 34), none at D - 4 = 26 (> 30).
    mask = two_bars(25)
    assert bf.filter_mask(mask).stats["refined_length"] == 0
    top = np.zeros(SHAPE, bool)
    top[:35] = True
    out = bf.filter_mask(mask, stable_hint=top, hint_relief=4)
    np.testing.assert_array_equal(out.mask_filtered[:35], clean(mask)[:35])
    assert not out.mask_filtered[35:].any()
    assert_same_result(out, reference.filter_mask(mask, stable_hint=top, hint_relief=4))
    assert not bf.filter_mask(mask, stable_hint=top).mask_filtered.any()
    with pytest.raises(bf.BranchfilterValueError, match="stable_hint must have the mask's shape"):
        bf.filter_mask(mask, stable_hint=top[:10], hint_relief=4)
    with pytest.raises(bf.BranchfilterValueError, match="hint_relief"):
        bf.filter_mask(mask, stable_hint=top, hint_relief=-1)
    with pytest.raises(bf.BranchfilterTypeError, match="stable_hint"):
        bf.filter_mask(mask, stable_hint="top", hint_relief=1)


def hinted_step(tracker: TemporalFilter, frame: NDArray[np.uint8], mask: Mask) -> Mask:
    """One frame as ``Pipeline(temporal=True)`` runs it: hint, filter, update."""
    hint = tracker.hint(frame)
    assert hint is None or not hint.flags.writeable  # update() reuses it
    filtered = bf.filter_mask(mask, stable_hint=hint, hint_relief=tracker.params.clearance_relief)
    stable = tracker.update(frame, filtered).mask_stable
    assert not (stable & (filtered.junction_buffer | filtered.overlap_buffer)).any()
    return stable


def test_hysteresis_keeps_a_stable_pair_until_the_relaxed_clearance_is_crossed() -> None:
    tracker = TemporalFilter(TemporalParams(clearance_relief=4, keep_radius=0))
    frame = texture()
    assert tracker.hint(frame) is None  # nothing stable yet
    # The bars close in by a few px a frame, so that each frame's centre lines lie inside the
    # previous frame's stable bars (the hint).
    far, near = two_bars(28), two_bars(25)
    np.testing.assert_array_equal(hinted_step(tracker, frame, far), clean(far))  # 35 > 34
    # 25 + 7 = 32 <= 34: a hazard at D, but not at D - 4 where the pair was stable (> 30) ...
    assert bf.filter_mask(near).stats["refined_length"] == 0
    np.testing.assert_array_equal(hinted_step(tracker, frame, near), clean(near))
    np.testing.assert_array_equal(hinted_step(tracker, frame, two_bars(24)), clean(two_bars(24)))
    # ... until 22 + 7 = 29 <= 30: that hazard is seen at once.
    assert not hinted_step(tracker, frame, two_bars(22)).any()
    # Once unstable, the pair needs the full D again.
    assert not hinted_step(tracker, frame, near).any()
    # A reset forgets a stable pair: the strict threshold decides.
    hinted_step(tracker, frame, far)
    tracker.reset()
    assert tracker.hint(frame) is None
    assert not hinted_step(tracker, frame, near).any()


def test_a_new_piece_near_a_stable_one_needs_the_full_clearance() -> None:
    # The top bar was stable alone; a bottom bar appears 25 px below it (32 <= 34: a hazard).
    tracker = TemporalFilter(TemporalParams(clearance_relief=4, keep_radius=0))
    frame = texture()
    pair = two_bars(25)
    top = pair.copy()
    top[35:] = False
    np.testing.assert_array_equal(hinted_step(tracker, frame, top), clean(top))
    # The stable bar stays (32 > 30); the new one is a hazard at the strict threshold.
    np.testing.assert_array_equal(hinted_step(tracker, frame, pair), clean(top))
    no_relief = TemporalFilter(TemporalParams(clearance_relief=0))
    hinted_step(no_relief, frame, top)
    assert no_relief.hint(frame) is None
    assert not hinted_step(no_relief, frame, pair).any()
