"""The command line of every ``branchseg`` command: help, defaults, version, speed, devices."""

from __future__ import annotations

import argparse
import importlib
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import branchseg
from branchseg.__main__ import COMMANDS
from branchseg.__main__ import main as cli
from branchseg.cli import json_safe, to_json
from branchseg.devices import DeviceError, resolve_device

PYPROJECT = Path(__file__).parents[1] / "pyproject.toml"


def _parser(command: str) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = importlib.import_module(COMMANDS[command][0]).build_parser()
    return parser


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_option_has_help_and_shows_its_default(command: str) -> None:
    parser = _parser(command)
    assert parser.prog == f"python -m branchseg {command}"
    text = parser.format_help()
    for action in parser._actions:
        assert action.help, (command, action.dest)
        default = action.default
        shows = not (default is None or default is False or default == argparse.SUPPRESS)
        if action.option_strings and shows:
            if isinstance(default, list | tuple):
                default = " ".join(map(str, default))
            shown = f"(default: {default})"
            assert shown in " ".join(text.split()), (command, action.dest, shown)


def test_version_matches_the_package(capsys: pytest.CaptureFixture[str]) -> None:
    match = re.search(r'^version = "(.+)"$', PYPROJECT.read_text(), re.MULTILINE)
    assert match is not None
    version = match[1]
    assert branchseg.__version__ == version
    assert cli(["--version"]) == 0
    assert capsys.readouterr().out == f"branchseg {version}\n"
    with pytest.raises(SystemExit) as done:
        cli(["eval", "--version"])
    assert done.value.code == 0 and capsys.readouterr().out == f"branchseg {version}\n"


def test_console_script_is_declared() -> None:
    scripts = PYPROJECT.read_text().split("[project.scripts]\n", 1)[1].split("\n\n", 1)[0]
    assert scripts.strip() == 'branchseg = "branchseg.__main__:main"'


@pytest.mark.parametrize("command", ["train", "eval", "finetune"])
def test_help_is_fast_it_imports_no_torch(command: str) -> None:
    run = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "branchseg", command, "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    imported = {line.rsplit("|", 1)[-1].strip() for line in run.stderr.splitlines()}
    assert "torch" not in imported and "branchseg" in imported
    assert run.stdout.startswith(f"usage: python -m branchseg {command} ")


def test_usage_names_the_command_as_invoked() -> None:
    script = Path(sys.executable).with_name("branchseg")
    if not script.is_file():
        pytest.skip("the console script is not installed beside this Python")
    run = subprocess.run(
        [str(script), "train", "--help"], capture_output=True, text=True, timeout=60, check=True
    )
    assert run.stdout.startswith("usage: branchseg train ")
    top = subprocess.run([str(script)], capture_output=True, text=True, timeout=60, check=True)
    assert top.stdout.startswith("usage: branchseg COMMAND")


def test_json_is_strict_undefined_numbers_are_null() -> None:
    value = {"IoU": {"a": math.nan, "b": 0.5}, "n": np.float64(np.inf), "l": [np.int64(2)]}
    assert json_safe(value) == {"IoU": {"a": None, "b": 0.5}, "n": None, "l": [2]}
    assert json.loads(to_json(value))["IoU"]["a"] is None


def test_synth_says_which_split_it_wrote(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["synth", "-n", "1", "-o", str(tmp_path), "--split", "val", "--size", "32x32"]
    assert cli(argv) == 0
    out = capsys.readouterr().out
    assert out == f"wrote 1 scenes of the train domain to split 'val' ({tmp_path / 'val'})\n"


@pytest.mark.parametrize(
    ("text", "available", "count", "rank", "world", "expected"),
    [
        ("auto", False, 0, 0, 1, "cpu"),
        ("auto", True, 2, 0, 1, "cuda:0"),
        ("cpu", True, 2, 0, 1, "cpu"),
        ("cuda", True, 1, 0, 1, "cuda:0"),  # with an index, as torch.cuda.set_device needs
        ("CUDA:1", True, 2, 0, 1, "cuda:1"),
        ("cuda", True, 4, 3, 4, "cuda:3"),  # torchrun: each process its LOCAL_RANK
        ("auto", True, 4, 2, 4, "cuda:2"),
    ],
)
def test_device_strings(
    text: str, available: bool, count: int, rank: int, world: int, expected: str
) -> None:
    assert resolve_device(text, available, count, rank, world) == torch.device(expected)


@pytest.mark.parametrize(
    ("text", "available", "count", "world", "message"),
    [
        ("cuda", False, 0, 1, "no CUDA GPU is available here; use --device cpu"),
        ("cuda:0", False, 0, 1, "no CUDA GPU is available"),
        ("cuda:2", True, 2, 1, "there is no cuda:2; this machine has 2 GPU(s), cuda:0 to cuda:1"),
        ("cuda:1", True, 2, 2, "under torchrun each process takes cuda:LOCAL_RANK"),
        ("gpu", True, 1, 1, "--device must be auto"),
        ("cuda:x", True, 1, 1, "--device must be auto"),
    ],
)
def test_bad_device_strings(
    text: str, available: bool, count: int, world: int, message: str
) -> None:
    with pytest.raises(DeviceError, match=message.replace("(", r"\(").replace(")", r"\)")):
        resolve_device(text, available, count, 0, world)
