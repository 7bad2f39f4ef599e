"""The compiled module matches its hand-written stub (mypy.stubtest); the package is typed."""

from __future__ import annotations

import subprocess
import sys
from importlib.resources import files


def test_core_stub_matches_the_compiled_module() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "branchfilter._core"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_package_is_marked_typed() -> None:
    assert files("branchfilter").joinpath("py.typed").is_file()
