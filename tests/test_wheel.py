"""The published wheel installs and runs without a Rust toolchain, in a virtual environment of its
own, and computes what the development build computes."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import branchfilter
from branchfilter.io import read_image, read_mask

REPO = Path(__file__).resolve().parents[1]
#: The one wheel for every CPython from 3.10 on, every glibc from 2.17 on (pip's tags).
WHEEL_NAME = re.compile(
    r"branchfilter-[0-9.]+-cp310-abi3-manylinux2014_x86_64\.manylinux_2_17_x86_64\.whl"
)
#: Run inside the fresh environment: the filter on the sample mask, the pipeline on the sample
#: frame, and where the package was imported from.
PROBE = """
import hashlib, json, sys
from importlib.resources import files
import numpy as np
import branchfilter
from branchfilter.io import read_image, read_mask

data = files("branchfilter") / "data"
mask = read_mask(data / "sample_mask.png")
frame = read_image(data / "sample_rgb.png")
out = branchfilter.Pipeline(threads=1)(frame)
int8 = branchfilter.Pipeline(threads=1, precision="int8")(frame)
json.dump({
    "file": branchfilter.__file__,
    "filter": hashlib.sha256(branchfilter.filter_mask(mask).mask_filtered.tobytes()).hexdigest(),
    "pipeline": hashlib.sha256(out.mask_filtered.tobytes()).hexdigest(),
    "int8": hashlib.sha256(int8.mask_filtered.tobytes()).hexdigest(),
}, sys.stdout)
"""


def _sha(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()


@pytest.mark.timeout(1800)
def test_the_wheel_runs_in_a_fresh_environment_without_rust(tmp_path: Path) -> None:
    built = subprocess.run(
        ["bash", "scripts/wheel.sh", str(tmp_path / "dist")],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert built.returncode == 0, built.stderr
    wheel = Path(built.stdout.split()[-1])
    assert WHEEL_NAME.fullmatch(wheel.name), wheel.name
    # auditwheel reads the symbol versions the extension links against: the tag must be true.
    audit = subprocess.run(
        [sys.executable, "-m", "auditwheel", "show", str(wheel)], capture_output=True, text=True
    )
    assert audit.returncode == 0, audit.stderr
    assert '"manylinux_2_17_x86_64"' in " ".join(audit.stdout.split()), audit.stdout

    venv = tmp_path / "venv"
    base_python = Path(sys.base_prefix) / "bin" / "python3"
    subprocess.run([str(base_python), "-m", "venv", str(venv)], check=True)
    path = f"{venv / 'bin'}{os.pathsep}/usr/bin{os.pathsep}/bin"
    assert shutil.which("cargo", path=path) is None and shutil.which("rustc", path=path) is None
    env = {"PATH": path, "HOME": os.environ.get("HOME", str(tmp_path)), "LANG": "C.UTF-8"}
    pip = [str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet"]
    pip += ["--disable-pip-version-check", "--constraint", str(REPO / "constraints.txt")]
    installed = subprocess.run(
        [*pip, str(wheel)], env=env, cwd=tmp_path, capture_output=True, text=True
    )
    assert installed.returncode == 0, installed.stderr
    probe = subprocess.run(
        [str(venv / "bin" / "python"), "-c", PROBE],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert probe.returncode == 0, probe.stderr
    seen = json.loads(probe.stdout)
    assert Path(seen["file"]).is_relative_to(venv)

    data = Path(branchfilter.__file__).parent / "data"
    here = branchfilter.Pipeline(threads=1)(read_image(data / "sample_rgb.png"))
    assert seen["filter"] == _sha(
        branchfilter.filter_mask(read_mask(data / "sample_mask.png")).mask_filtered
    )
    assert seen["pipeline"] == _sha(here.mask_filtered)
    here8 = branchfilter.Pipeline(threads=1, precision="int8")(read_image(data / "sample_rgb.png"))
    assert seen["int8"] == _sha(here8.mask_filtered)

    cli = subprocess.run(
        [str(venv / "bin" / "branchfilter"), "--version"], env=env, capture_output=True, text=True
    )
    assert cli.returncode == 0 and branchfilter.__version__ in cli.stdout + cli.stderr
