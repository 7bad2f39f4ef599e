"""The benchmark scripts still run end to end (at their smallest settings; no timing is checked)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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
