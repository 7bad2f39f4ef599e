"""benches/e2e_quality.py: its truth, matching and counting on hand-made cases, and a small run.

The hand-made cases use quality.py's geometry (a ``Scene`` of straight branches) or a few
pixels placed by hand, so every count is known. The run needs the model shipped in the package
and takes four frames (about ten seconds on two cores); no timing is checked.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import math
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

import branchfilter as bf
from branchfilter.pipeline import default_model_path, read_model_info

BENCHES = Path(__file__).resolve().parents[1] / "benches"


@pytest.fixture(scope="module")
def eq() -> Iterator[Any]:
    """The benchmark as a module (it imports ``quality`` from its own folder)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.syspath_prepend(str(BENCHES))
        yield importlib.import_module("e2e_quality")
    for name in ("e2e_quality", "quality"):
        sys.modules.pop(name, None)


def bars(eq: Any, xs: list[float], width: float = 16.0) -> Any:
    """A scene of straight vertical branches through the whole frame, one per x."""
    height = eq.SHAPE[0]
    branches = [
        eq.quality.Branch(
            np.array([[x, height + 10.0], [x, -10.0]]), np.array([width, width]), tree
        )
        for tree, x in enumerate(xs)
    ]
    return eq.quality.Scene("bars", 0, branches)


def truth_of(eq: Any, scene: Any) -> Any:
    canvases = scene.canvases()
    return eq.scene_truth(scene, canvases, eq.union_of(canvases), 30)


def counts_for(eq: Any, truth: Any, network: np.ndarray, name: str) -> Any:
    """One frame's counts for the setting ``name`` (the filter run as the benchmark runs it)."""
    params = eq.SETTINGS[name]
    result = bf.filter_mask(network, layers=["mask_filtered", "junction_points"], **params)
    return eq.filter_counts(
        truth, eq.network_counts(truth, network), result.mask_filtered, result.junction_points
    )


def test_the_default_setting_is_the_products_and_the_paper_the_papers(eq: Any) -> None:
    assert eq.SETTINGS[eq.DEFAULT] == bf.FilterParams().as_dict()
    assert eq.SETTINGS[eq.PAPER] == bf.FilterParams.from_preset("paper").as_dict()


def test_the_true_mask_keeps_every_safe_pixel_of_a_scene_without_hazards(eq: Any) -> None:
    truth = truth_of(eq, bars(eq, [640.0]))
    assert truth.ys.size > 600 and not truth.hazard.any()
    for name in eq.SETTINGS:
        counts = counts_for(eq, truth, truth.mask, name)
        m = counts.metrics()
        assert counts.safe == truth.ys.size and counts.hazard == 0 and counts.hazard_leaked == 0
        assert m["safe_retention"] == 1.0, name
        assert m["network_recall"] == 1.0 and m["iou"] == 1.0
        assert math.isnan(m["hazard_leakage"])
        assert counts.junctions == {"gt": 0, "detected": 0, "false": 0, "missed": 0}


def test_leakage_tells_the_clearance_rule_from_the_columns(eq: Any) -> None:
    # Two upright bars 14 px apart edge to edge: every centre-line pixel has the other bar
    # within D = 30, but no column crosses both, so the paper's columns keep them.
    truth = truth_of(eq, bars(eq, [600.0, 630.0]))
    assert truth.hazard.all()
    tallies = {
        (name, "bars", version): counts_for(eq, truth, truth.mask, name)
        for name in eq.SETTINGS
        for version in eq.VERSIONS
    }
    leakage = {
        name: tallies[(name, "bars", "clean")].metrics()["hazard_leakage"] for name in eq.SETTINGS
    }
    assert leakage[eq.PAPER] > 0.9
    paper = tallies[(eq.PAPER, "bars", "clean")]
    assert paper.leaked["another branch within D"] == paper.hazard_leaked
    assert leakage["clearance 30, skeleton J"] < 0.05
    assert leakage["clearance 40, pruned J, spur 20"] < 0.05
    # With no safe pixel, the score is minus the leakage: the choice is a clearance setting.
    assert eq.choose(tallies, ["bars"], 1.0) != eq.PAPER
    assert eq.pooled(tallies, eq.PAPER, ["bars"]).frames == 2


def test_kept_found_and_leaked_count_what_they_should(eq: Any) -> None:
    ys = np.array([50, 50, 50, 50, 50])
    xs = np.array([10, 30, 50, 70, 90])
    hazard = np.array([False, False, False, True, True])
    mask = np.zeros(eq.SHAPE, bool)
    mask[48:53, 5:95] = True
    truth = eq.Truth(
        ys, xs, hazard, np.where(hazard, 1, -1).astype(np.int8), mask, np.zeros((0, 2))
    )
    refined = np.zeros(eq.SHAPE, bool)
    refined[52, 10] = True  # 2 px from the first safe pixel: kept
    refined[51, 32] = True  # sqrt(5) px from the second: lost
    refined[50, 71] = True  # next to the first hazard pixel: no leak
    refined[50, 90] = True  # on the second: a leak
    network = refined.copy()
    network[50, 52] = True  # 2 px from the third safe pixel: found by the network only
    assert eq.outcomes(truth, refined).tolist() == [0, 1, 1, 3, 2]
    base = eq.network_counts(truth, network)
    counts = eq.filter_counts(truth, base, refined, np.zeros((0, 2), np.int64))
    assert (counts.safe, counts.safe_found, counts.safe_kept) == (3, 2, 1)
    assert (counts.hazard, counts.hazard_leaked) == (2, 1)
    assert counts.leaked == {cause: int(i == 1) for i, cause in enumerate(eq.quality.CAUSES)}
    assert (counts.intersection, counts.union) == (5, 5 * 90)
    assert base.safe_kept == 0, "the network's counts are left alone"


def test_lost_safe_pixels_are_counted_by_their_first_cause(eq: Any) -> None:
    # One bar, all safe. The network misses rows 300-359 but for a small piece at 320-325,
    # which the small-component stage removes.
    truth = truth_of(eq, bars(eq, [640.0]))
    network = truth.mask.copy()
    network[300:360] = False
    network[320:326] = truth.mask[320:326]
    assert 0 < network[320:326].sum() < eq.SETTINGS[eq.DEFAULT]["min_area"]
    options = argparse.Namespace(threads=1)
    base = eq.network_counts(truth, network)
    counts, _ = eq.filter_frame(truth, base, network, eq.SETTINGS[eq.DEFAULT], options)
    piece = network.copy()
    piece[:300] = piece[360:] = False
    assert counts.lost == {
        "network": counts.safe - counts.safe_found,
        "cleaned": int(eq.within(piece)[truth.ys, truth.xs].sum()),
        "junction box": 0,
        "clearance": 0,
        "unrefined": 0,
    }
    assert counts.lost["network"] > 0 and counts.lost["cleaned"] >= 6
    assert sum(counts.lost.values()) == counts.safe - counts.safe_kept


def test_junctions_match_within_15_px_and_leaves_hide_them(eq: Any) -> None:
    junctions = np.array([[100.0, 100.0], [300.0, 100.0], [500.0, 100.0]])
    ys, xs = np.full(20, 100), np.arange(490, 510)
    truth = eq.Truth(
        ys, xs, np.zeros(20, bool), np.full(20, -1, np.int8), np.zeros(eq.SHAPE, bool), junctions
    )
    hidden = np.zeros(eq.SHAPE, bool)
    hidden[95:106, 495:506] = True  # a leaf on the third junction and 11 centre-line pixels
    seen = truth.hide(hidden)
    assert seen.junctions.tolist() == [[100.0, 100.0], [300.0, 100.0]]
    assert (seen.ys.size, seen.hidden) == (9, 11)
    # Points (row, col): 10 px from the first junction (a match), 20 px from the second
    # (false), far from everything (false).
    detected = np.array([[100, 110], [120, 300], [400, 700]])
    mask = np.zeros(eq.SHAPE, bool)
    counts = eq.filter_counts(seen, eq.network_counts(seen, mask), mask, detected)
    assert counts.junctions == {"gt": 2, "detected": 3, "false": 2, "missed": 1}
    m = counts.metrics()
    assert m["junction_precision"] == pytest.approx(1 / 3)
    assert m["junction_recall"] == pytest.approx(1 / 2)


def test_false_junction_points_are_told_apart_by_where_they_lie(eq: Any) -> None:
    # Two upright bars 16 px wide whose edges touch at x = 608: a contact, no true junction.
    scene = bars(eq, [600.0, 616.0])
    truth = dataclasses.replace(truth_of(eq, scene), contacts=eq.contacts_of(scene.canvases()))
    assert truth.contacts is not None and truth.contacts[:, 607:610].any(axis=1).all()
    assert not truth.contacts[:, :590].any() and len(truth.junctions) == 0
    truth = dataclasses.replace(truth, junctions=np.array([[300.0, 200.0]]))  # x, y
    detected = np.array([[200, 300], [206, 300], [300, 609], [400, 100]])  # row, col
    counts = eq.filter_counts(truth, eq.network_counts(truth, truth.mask), truth.mask, detected)
    assert counts.junctions == {"gt": 1, "detected": 4, "false": 3, "missed": 0}
    assert counts.false_junctions == dict.fromkeys(eq.FALSE_JUNCTIONS, 1)
    # A leaf over the contact hides it.
    hidden = np.zeros(eq.SHAPE, bool)
    hidden[280:320, 590:630] = True
    leafy = truth.hide(hidden)
    assert not leafy.contacts[280:320].any() and leafy.contacts[:280].any()


def test_true_junctions_within_15_px_of_each_other_are_one(eq: Any) -> None:
    # A chain of three, each 10 px from the next (one tangle, at their mean), and a lone one
    # 16 px from the chain's end.
    junctions = np.array([[100.0, 100.0], [110.0, 100.0], [120.0, 100.0], [136.0, 100.0]])
    distinct = eq.quality.distinct_junctions(junctions, eq.JUNCTION_RADIUS)
    assert distinct.tolist() == [[110.0, 100.0], [136.0, 100.0]]
    assert eq.quality.distinct_junctions(np.zeros((0, 2)), 15.0).shape == (0, 2)
    detected = np.array([[100, 100]])  # row, col: 10 px from the tangle's mean
    counts = eq.quality.junction_detection(detected, junctions, eq.JUNCTION_RADIUS)
    assert counts == {"gt": 2, "detected": 1, "false": 0, "missed": 1}


def test_the_two_versions_differ_only_around_the_leaves(eq: Any) -> None:
    kind = "crossings"
    scene = eq.quality.SCENE_TYPES[kind](np.random.default_rng(eq.quality.hash_seed(kind, 0)), 0)
    canvases = scene.canvases()
    union = eq.union_of(canvases)
    frames = eq.render(scene, canvases, union)
    (clean, none), (leafy, hidden) = frames["clean"], frames["leaves"]
    assert clean.shape == (*eq.SHAPE, 3) and clean.dtype == np.uint8
    assert not none.any() and hidden.any()
    assert (hidden & (union > 0)).any(), "some leaves hide branches"
    far = cv2.dilate(hidden.astype(np.uint8), np.ones((101, 101), np.uint8)) == 0
    assert np.array_equal(clean[far], leafy[far])
    assert not np.array_equal(clean[hidden], leafy[hidden])
    again = eq.render(scene, canvases, union)
    assert np.array_equal(again["leaves"][0], leafy), "a scene renders the same every time"


def tallies_of(eq: Any, frames: dict[str, list[tuple[int, int, int, int]]]) -> Any:
    """Tallies of one scene type whose clean and leafy frames both have the given per-seed
    (safe, kept, hazard, leaked) counts, per setting name."""
    tallies = {}
    for name, per_seed in frames.items():
        for version in eq.VERSIONS:
            counts = eq.Counts()
            for safe, kept, hazard, leaked in per_seed:
                counts.add(
                    eq.Counts(
                        frames=1,
                        safe=safe,
                        safe_kept=kept,
                        hazard=hazard,
                        hazard_leaked=leaked,
                        frame_counts=[(safe, kept, hazard, leaked)],
                    )
                )
            tallies[(name, "bars", version)] = counts
    return tallies


def test_bootstrap_intervals_are_paired_and_stay_within_the_scenes(eq: Any) -> None:
    seeds = [(100, 90, 10, 1), (100, 50, 10, 5), (200, 180, 0, 0)]
    tallies = tallies_of(
        eq,
        {
            "a": seeds,
            "same as a": seeds,
            "a, one kept less": [
                (safe, kept - 1, hazard, leaked) for safe, kept, hazard, leaked in seeds
            ],
        },
    )
    sure = eq.intervals(tallies, ["a", "same as a", "a, one kept less"], ["bars"], 1.0)
    a = sure["a"]
    assert a["score"] == pytest.approx(eq.score(eq.pooled(tallies, "a", ["bars"]), 1.0))
    assert a["score"] == pytest.approx(640 / 800 - 12 / 40)
    # A pooled ratio of resampled seeds lies between the seeds' own ratios: retention between
    # 0.5 and 0.9, leakage between 0 and 0.5.
    assert 0.0 <= a["low"] < a["score"] < a["high"] <= 0.9
    # The same counts under another name: every draw agrees, so the difference is exactly 0.
    same = sure["same as a"]
    assert (same["difference"], same["difference_low"], same["difference_high"]) == (0, 0, 0)
    # One safe pixel fewer kept per frame: the difference never changes sign.
    less = sure["a, one kept less"]
    assert less["difference"] < 0 and less["difference_high"] < 0
    assert eq.intervals(tallies, ["a"], ["bars"], 1.0) == {"a": a}, "the draws are fixed"


def test_one_seed_per_scene_type_gives_no_spread(eq: Any) -> None:
    tallies = tallies_of(eq, {"a": [(100, 80, 10, 2)]})
    (a,) = eq.intervals(tallies, ["a"], ["bars"], 1.0).values()
    assert a["low"] == pytest.approx(a["score"]) and a["high"] == pytest.approx(a["score"])


def test_resampling_stays_within_each_scene_type(eq: Any) -> None:
    strata = ["x", "x", "y", "y", "y", "z"]
    picks = eq.resample(strata, draws=500)
    assert picks.shape == (500, 6)
    assert set(picks[:, :2].ravel()) == {0, 1}
    assert set(picks[:, 2:5].ravel()) == {2, 3, 4}
    assert set(picks[:, 5]) == {5}
    # No finite draw at all (a measure with nothing to divide by): no interval.
    assert all(math.isnan(v) for v in eq.interval(np.array([])))


def small_run(out: Path, cache: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [
            sys.executable,
            str(BENCHES / "e2e_quality.py"),
            *("--seeds", "1", "--tune-seeds", "1", "--kinds", "crossings"),
            *("--input-scales", "1", "0.5,1", "--mirrored", "1"),
            *("--out", str(out), "--figures", str(out), "--cache", str(cache)),
            *extra,
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_a_small_run_writes_its_report_json_and_figures(tmp_path: Path, eq: Any) -> None:
    done = small_run(tmp_path, tmp_path / "cache")
    assert done.returncode == 0, done.stderr[-2000:]
    assert "report: 2/2 frames" in done.stderr
    # One mask per frame, in the folder of the shipped model, the provider, the input scale
    # and the mirroring; a second run reads them and counts the same.
    info = read_model_info(default_model_path())
    for scale in ("1.5", "1", "0.5,1", "1-mirrored"):
        stored = sorted((tmp_path / "cache" / f"{info.sha256[:12]}-cpu-x{scale}").glob("*.npy"))
        assert len(stored) == 4 and all(np.load(f).dtype == np.bool_ for f in stored)
    first_json = tmp_path / "e2e_quality.json"
    again = small_run(tmp_path / "again", tmp_path / "cache", "--against", str(first_json))
    assert again.returncode == 0, again.stderr[-2000:]
    first, second = (
        json.loads((d / "e2e_quality.json").read_text()) for d in (tmp_path, tmp_path / "again")
    )
    assert first["tallies"] == second["tallies"]
    assert first["input_scales"] == second["input_scales"]
    # Against a run of the same model: every setting of both seed sets differs by exactly 0.
    versus = second["against"]
    assert versus["model"]["sha256"] == info.sha256
    for seeds in ("tune", "report"):
        assert list(versus[seeds]) == list(eq.SETTINGS)
        for e in versus[seeds].values():
            assert e["other"] == e["score"]
            assert (e["difference"], e["difference_low"], e["difference_high"]) == (0, 0, 0)
    assert "## Against another run" in (tmp_path / "again" / "e2e-quality.md").read_text()
    report = (tmp_path / "e2e-quality.md").read_text()
    assert read_model_info(default_model_path()).sha256 in report
    assert "## Pooled over every scene type" in report and "### crossings" in report
    assert "## Input scale" in report and "(best single scale on tune)" in report
    assert "| 0.5,1 | 1.25x |" in report or "| **0.5,1** (best on tune) | 1.25x |" in report
    assert (
        "| 1 mirrored | 2.00x |" in report or "| **1 mirrored** (best on tune) | 2.00x |" in report
    )
    assert "## Where the default loses safe centre line and leaks hazard" in report
    assert all(f"| {name}" in report or f"| **{name}**" in report for name in eq.SETTINGS)
    assert "## How sure: bootstrap intervals" in report
    assert "Where the default's false junction points lie" in report
    payload = json.loads((tmp_path / "e2e_quality.json").read_text())
    assert payload["chosen"] in eq.SETTINGS
    # One report seed per scene type: nothing to resample, every interval is the score itself.
    sure = payload["intervals"]
    assert list(sure["settings"]) == [eq.DEFAULT, *(n for n in eq.SETTINGS if n != eq.DEFAULT)]
    assert list(sure["input_scales"]) == [
        "input scale 1.5",
        "input scale 1",
        "input scale 0.5,1",
        "input scale 1 mirrored",
    ]
    for entries in sure.values():
        for e in entries.values():
            assert e["low"] == pytest.approx(e["score"]) == pytest.approx(e["high"])
            assert e["difference_low"] == pytest.approx(e["difference"])
    tallies = payload["tallies"]
    assert len(tallies) == 2 * len(eq.SETTINGS) * len(eq.VERSIONS)
    for t in tallies:
        assert t["frames"] == 1
        assert t["safe_kept"] <= t["safe_found"] <= t["safe"], t
        assert t["hazard_leaked"] <= t["hazard"] and t["intersection"] <= t["union"], t
        assert sum(t["lost"].values()) == t["safe"] - t["safe_kept"], t
        # Hole filling can keep a pixel the network missed.
        assert t["lost"]["network"] <= t["safe"] - t["safe_found"], t
        assert sum(t["leaked"].values()) == t["hazard_leaked"], t
        assert sum(t["false_junctions"].values()) == t["junctions"]["false"], t
        assert t["frame_counts"] == [[t["safe"], t["safe_kept"], t["hazard"], t["hazard_leaked"]]]
    # The network runs once per frame: what it alone decides is the same under every setting.
    for key in ("safe_found", "iou", "hidden"):
        for seeds in ("tune", "report"):
            for version in eq.VERSIONS:
                values = {
                    t[key] for t in tallies if t["seeds"] == seeds and t["version"] == version
                }
                assert len(values) == 1, (key, seeds, version)
    # The input scales: the pipeline's own under the default filter is the main tables' run.
    scaled = payload["input_scales"]
    names = {"input scale 1.5", "input scale 1", "input scale 0.5,1", "input scale 1 mirrored"}
    assert {t["network"] for t in scaled} == names
    assert len(scaled) == 2 * len(names) * len(eq.VERSIONS)
    for t in (t for t in scaled if t["network"] == "input scale 1.5"):
        (same,) = (
            u
            for u in tallies
            if (u["seeds"], u["setting"], u["version"]) == (t["seeds"], eq.DEFAULT, t["version"])
        )
        assert {k: same[k] for k in ("safe_kept", "hazard_leaked", "junctions")} == {
            k: t[k] for k in ("safe_kept", "hazard_leaked", "junctions")
        }
    for name in eq.FIGURES.values():
        image = cv2.imread(str(tmp_path / name))
        assert image is not None and image.shape[1] == 4 * eq.TILE[0]


def test_a_run_is_compared_only_with_a_run_over_the_same_scenes(tmp_path: Path, eq: Any) -> None:
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"options": {"seeds": 6}, "tallies": []}))
    done = small_run(tmp_path, tmp_path / "cache", "--against", str(other))
    assert done.returncode == 2
    assert "that run had seeds=6, this one 1; compare runs over the same scenes" in done.stderr
    other.write_text("{")
    done = small_run(tmp_path, tmp_path / "cache", "--against", str(other))
    assert done.returncode == 2 and "not a JSON of this benchmark" in done.stderr
    assert not (tmp_path / "e2e_quality.json").exists()


def test_a_model_that_keeps_more_is_ahead_of_the_other_run(eq: Any) -> None:
    seeds = [(100, 90, 10, 1), (100, 50, 10, 5), (200, 180, 0, 0)]
    better = [(safe, kept + 5, hazard, leaked) for safe, kept, hazard, leaked in seeds]
    names = {name: seeds for name in eq.SETTINGS}
    theirs = {"tune": tallies_of(eq, names), "report": tallies_of(eq, names)}
    mine = {"tune": tallies_of(eq, names), "report": tallies_of(eq, dict.fromkeys(names, better))}
    # A setting the other run lacks is left out.
    for key in [k for k in theirs["tune"] if k[0] == eq.PAPER]:
        del theirs["tune"][key]
    compared = eq.against(mine, theirs, ["bars"], 1.0)
    assert eq.PAPER not in compared["tune"] and list(compared["report"]) == list(eq.SETTINGS)
    assert all(e["difference"] == 0 for e in compared["tune"].values())
    for e in compared["report"].values():
        assert e["other"] == pytest.approx(640 / 800 - 12 / 40)
        assert e["difference"] == pytest.approx(30 / 800)
        assert 0 < e["difference_low"] <= e["difference"] <= e["difference_high"]
