"""The benchmark scripts still run end to end (at their smallest settings; no timing is checked)."""

from __future__ import annotations

import importlib.util
import itertools
import json
import subprocess
import sys
import time
from pathlib import Path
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


def _table5(monkeypatch: pytest.MonkeyPatch) -> Any:
    spec = importlib.util.spec_from_file_location("table5", BENCHES / "table5.py")
    assert spec is not None and spec.loader is not None
    table5 = importlib.util.module_from_spec(spec)
    # (Its dataclasses look their module up while it loads.)
    monkeypatch.setitem(sys.modules, "table5", table5)
    spec.loader.exec_module(table5)
    return table5


def test_calls_are_spread_over_passes_with_the_thread_counts_in_turns(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    table5 = _table5(monkeypatch)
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


def test_warm_up_lasts_its_milliseconds(monkeypatch: pytest.MonkeyPatch) -> None:
    table5 = _table5(monkeypatch)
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
