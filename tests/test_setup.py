"""scripts/setup.sh: one line per step, and nothing redone when nothing changed.

The test command runs the set-up just before pytest, so here every step must be up to date.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_a_second_setup_redoes_nothing_and_prints_a_line_per_step() -> None:
    done = subprocess.run(
        ["bash", "scripts/setup.sh", "reference,test,train"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert len(lines) == 3 and all(line.startswith("==> ") for line in lines), done.stdout
    assert all(line.endswith(": up to date") for line in lines), done.stdout
    assert done.stderr == ""
