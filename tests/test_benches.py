"""The benchmark scripts still run end to end (at their smallest settings; no timing is checked)."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

BENCHES = Path(__file__).resolve().parents[1] / "benches"


def _run(script: str, *args: str) -> None:
    done = subprocess.run(
        [sys.executable, str(BENCHES / script), *args],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]


def test_quality_benchmark_reports_the_goals(tmp_path: Path) -> None:
    _run("quality.py", "--seeds", "1", "--no-figures", "--out", str(tmp_path))
    report = (tmp_path / "quality.md").read_text()
    assert "## Goals of issue 7" in report and "near-parallel pairs" in report
    assert "| **pooled** | clearance, pruned junctions |" in report
    assert "## Missed hazards by cause" in report
    # Every kept hazard pixel is counted under exactly one cause.
    tallies = json.loads((tmp_path / "quality.json").read_text())["tallies"]
    for t in tallies:
        assert sum(t["missed"].values()) == t["hazard"] - t["hazard_removed"], t


def test_table5_benchmark_checks_parity_and_writes_its_tables(tmp_path: Path) -> None:
    _run(
        "table5.py", "--quick", "--rows", "0", "--threads", "1", "--no-plot", "--out", str(tmp_path)
    )
    report = (tmp_path / "table5.md").read_text()
    assert "## Table 5" in report and "| 10%" in report
    assert "Medial clearance" in report
    assert "## Width-adaptive options" in report and "merge 50 % w, 1 thr" in report


@pytest.mark.timeout(300)
def test_batch_benchmark_runs_the_three_configurations(tmp_path: Path) -> None:
    # Too few frames for the throughput to mean anything: what runs and what it reports.
    _run("batch.py", "--frames", "6", "--size", "128x64", "--rounds", "1", "--out", str(tmp_path))
    record = json.loads((tmp_path / "batch.json").read_text())
    assert [c["label"] for c in record["configs"]] == [
        "1 process x 1 thread",
        "local x 2 threads",
        "Ray 2 workers x 1 thread",
    ]
    assert record["configs"][2]["identical_masks"] and record["ray_startup_s"] > 0
    assert all(len(c["throughput"]) == len(c["startup_s"]) == 1 for c in record["configs"])
    report = (tmp_path / "batch.md").read_text()
    assert "Ray start-up (ray.init, local, 2 CPUs)" in report
    assert "goal identical outputs (1 process x 1 thread = Ray 2 x 1 thread): met" in report


def test_graph_benchmark_reports_the_ratios(tmp_path: Path) -> None:
    _run(
        "graph.py",
        "--rows",
        "1",
        "4",
        "--repeats",
        "2",
        "--shape",
        "120x160",
        "--out",
        str(tmp_path),
    )
    report = (tmp_path / "graph.md").read_text()
    assert "x skan (goal >= 30x" in report and "x sknw (goal >= 15x" in report
    rows = json.loads((tmp_path / "graph.json").read_text())["rows"]
    assert [r["row"] for r in rows] == [1, 4] and all(r["branches"] > 0 for r in rows)
    assert all(len(r["samples"]["skan"]) == 2 for r in rows)
    assert all(r["single_vs_sknw"] > 0 for r in rows) and "single calls" in report


def test_calls_are_spread_over_passes_with_the_thread_counts_in_turns(
    monkeypatch: pytest.MonkeyPatch, load_script: Callable[[Path], Any]
) -> None:
    table5 = load_script(BENCHES / "table5.py")
    monkeypatch.setattr(table5, "FAST_WARMUP_MS", 0.0)
    calls: list[int] = []
    spread = table5.Spread((1, 2), 7)
    timings = spread.add("case", lambda count: lambda: calls.append(count))
    assert spread.passes == table5.PASSES == 5
    for turn in range(spread.passes):
        spread.run_pass(turn)
    assert [len(timings[count].samples) for count in (1, 2)] == [7, 7]
    # Five passes of 2, 2, 1, 1 and 1 calls per count; the order of the counts reversed every
    # other pass, so that a pass's first block joins the pass before it.
    runs = [(count, len(list(run))) for count, run in itertools.groupby(calls)]
    assert runs == [(1, 2), (2, 2 + 2), (1, 2 + 1), (2, 1 + 1), (1, 1 + 1), (2, 1)]


def test_warm_up_lasts_its_milliseconds(load_script: Callable[[Path], Any]) -> None:
    table5 = load_script(BENCHES / "table5.py")
    calls: list[float] = []

    def call() -> None:
        calls.append(time.perf_counter())
        time.sleep(0.004)

    timing = table5.median_ms(call, 3, warmup_ms=30.0)
    assert len(timing.samples) == 3
    warm = calls[:-3]
    assert len(warm) >= 2 and (calls[-3] - warm[0]) * 1e3 >= 30.0
    calls.clear()
    table5.median_ms(call, 2)
    assert len(calls) == 2, "no warm-up unless asked"


def _real_photo_set(root: Path) -> None:
    """Two labelled 'photographs' in cherry-val's layout: a vertical trunk and a shoot."""
    import cv2
    import numpy as np

    (root / "images").mkdir(parents=True)
    (root / "masks").mkdir()
    for k in range(2):
        photo = np.full((192, 128, 3), (200, 160, 120), np.uint8)  # BGR sky
        photo[40:, 56:72] = (40, 60, 80)  # a dark trunk
        labels = np.zeros_like(photo)
        labels[40:, 56:72] = (0, 0, 128)  # BGR of RGB (128, 0, 0): trunk
        cv2.line(labels, (64, 40), (110, 5), (0, 128, 0), 3)  # a branch, RGB (0, 128, 0)
        cv2.line(labels, (64, 60), (20, 20), (128, 0, 0), 2)  # a shoot, RGB (0, 0, 128)
        cv2.imwrite(str(root / "images" / f"cherry_{k:03d}.jpg"), photo)
        cv2.imwrite(str(root / "masks" / f"cherry_{k:03d}.png"), labels)


def test_real_photo_bench_reports_recalls_and_skips_without_data(tmp_path: Path) -> None:
    data = tmp_path / "cherry"
    _real_photo_set(data)
    out = tmp_path / "out"
    _run(
        "real.py",
        *("--data", str(data), "--out", str(out), "--threads", "1", "--sheet", "2"),
        *("--input-scale", "1", "--input-scale", "1,1.5"),
    )
    report = json.loads((out / "real.json").read_text())
    scales = [m["input_scale"] for m in report["models"]]
    assert report["photos"] == 2 and scales == [1.0, [1.0, 1.5]]
    for model in report["models"]:
        for key in ("trunk_recall", "branch_recall", "shoot_recall", "marked_mean", "marked_max"):
            assert 0.0 <= model[key] <= 1.0, key
        assert model["mean_recall"] == pytest.approx(
            (model["trunk_recall"] + model["branch_recall"] + model["shoot_recall"]) / 3
        )
        # The filter's mask lies inside the model's (no hole filling by default).
        for name in ("branch", "shoot"):
            assert 0.0 <= model[f"filtered_{name}_recall"] <= model[f"{name}_recall"], name
        assert 0.0 <= model["refined_share"] <= 1.0
    # The labels through the filter: every label found by itself, the filter's share of it.
    labels = report["labels"]
    assert report["clearance"] == 30  # the filter's default
    assert labels["trunk_recall"] == labels["branch_recall"] == labels["shoot_recall"] == 1.0
    assert 0.0 < labels["marked_mean"] < 0.5 and 0.0 <= labels["filtered_branch_recall"] <= 1.0
    assert (out / "contact_sheet.jpg").is_file()
    done = subprocess.run(
        [sys.executable, str(BENCHES / "real.py"), "--data", str(tmp_path / "none")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0 and "skipping" in done.stdout
    assert not (tmp_path / "none").exists()


def test_real_photo_bench_filters_at_the_clearance_given(tmp_path: Path) -> None:
    data = tmp_path / "cherry"
    _real_photo_set(data)
    kept = {}
    for clearance in (0, 200):
        out = tmp_path / f"out{clearance}"
        _run(
            "real.py",
            *("--data", str(data), "--out", str(out), "--threads", "1", "--sheet", "0"),
            *("--input-scale", "1", "--clearance", str(clearance)),
        )
        report = json.loads((out / "real.json").read_text())
        assert report["clearance"] == clearance
        kept[clearance] = report["labels"]["filtered_branch_recall"]
    # The branch leaves the trunk: at 200 px all of it is near the trunk, at 0 px most is not.
    assert kept[200] < 0.5 < kept[0]
    done = subprocess.run(
        [sys.executable, str(BENCHES / "real.py"), "--data", str(data), "--clearance", "-1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 1 and "clearance must be an integer" in done.stderr


def test_real_photo_tally_counts_recall_with_the_tolerance(
    load_script: Callable[[Path], Any],
) -> None:
    import numpy as np

    real = load_script(BENCHES / "real.py")
    label = np.zeros((40, 40), bool)
    label[20, 5:35] = True  # a branch's centre line, 30 px
    trunk = np.zeros((40, 40), bool)
    trunk[:, :4] = True
    pred = np.zeros((40, 40), bool)
    pred[23, 5:20] = True  # 3 px off for the first half: found; nothing near the rest
    pred[:, :2] = True  # half the trunk
    tally = real.Tally()
    tally.add(pred, {"trunk": trunk, "branch": label, "shoot": np.zeros_like(label)}, 3.0)
    s = tally.summary()
    assert s["trunk_recall"] == 0.5
    assert 0.4 < s["branch_recall"] < 0.6 and s["shoot_recall"] == 0.0
    assert s["marked_mean"] == pred.mean()
    # The filter's output counts the same way: the branch part of the prediction, kept.
    kept = np.zeros((40, 40), bool)
    kept[23, 5:20] = True
    result = SimpleNamespace(
        mask_filtered=kept, stats={"refined_length": 15, "skeleton_length": 60}
    )
    tally.add_filtered(result, {"trunk": trunk, "branch": label, "shoot": label & False}, 3.0)
    s = tally.summary()
    assert s["filtered_branch_recall"] == s["branch_recall"] and s["refined_share"] == 0.25


def test_int8_bench_compares_both_precisions(tmp_path: Path) -> None:
    fp32 = tmp_path / "net.onnx"
    model = Path(__file__).resolve().parents[1] / "python/branchfilter/models/branchseg.onnx"
    fp32.symlink_to(model)
    (tmp_path / "net.int8.onnx").symlink_to(model)  # the bench times whatever file is there
    out = tmp_path / "out"
    _run(
        "int8.py",
        "--model",
        str(fp32),
        "--rounds",
        "2",
        "--repeat",
        "1",
        "--size",
        "128x64",
        "--out",
        str(out),
    )
    record = json.loads((out / "int8.json").read_text())
    assert len(record["rounds_ms"]["fp32"]) == len(record["rounds_ms"]["int8"]) == 2
    assert record["agreement"] == 1.0 and record["speedup"]["min"] > 0
