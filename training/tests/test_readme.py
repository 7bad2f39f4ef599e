"""Every command of training/README.md, in order, on a tiny data set with tiny overrides.

The commands run in this process (``branchseg.__main__.main``), with the real network: the
README's fine-tune, training from scratch, resume, evaluation, export and the pipeline.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from branchfilter.cli import main as branchfilter_main
from branchseg.__main__ import main as branchseg_main
from branchseg.data.synthetic import SceneConfig, generate

README = Path(__file__).parents[1] / "README.md"

#: what makes each command quick; appended, so these win over the README's values
OVERRIDES = {
    "finetune": ["--epochs", "1", "--crop", "64", "--batch-size", "2"],  # train options
    "train": ["--epochs", "1", "--crop", "64", "--batch-size", "2", "--workers", "0", "--quiet"],
    "eval": ["--latency-runs", "0"],
}


def _blocks(language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```", README.read_text(), re.M | re.S)


def _write(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), array)


def _data(root: Path) -> None:
    """The README's layout: JPEG images and 0/255 masks, 64x64."""
    cfg = SceneConfig(width=64, height=64)
    for split, names, seed in (
        ("train", ["IMG_0001", "IMG_0002", "IMG_0003", "IMG_0004"], 41),
        ("val", ["IMG_0107", "IMG_0108"], 43),
    ):
        for i, name in enumerate(names):
            image, mask = generate(seed, i, "varied", cfg)
            _write(root / split / "images" / f"{name}.jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            _write(root / split / "masks" / f"{name}.png", mask * 255)


def _argv(line: str) -> list[str]:
    argv = shlex.split(line)
    assert argv[:3] in (["python", "-m", "branchseg"], ["python", "-m", "branchfilter"]), line
    if argv[2] == "branchfilter":
        return argv
    rest = argv[3:]
    extra = OVERRIDES.get(rest[0], [])
    if rest[0] == "finetune" and "--" not in rest:
        extra = ["--", *extra]
    return [*argv[:3], *rest, *extra]


def test_the_readme_commands_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    torch.set_num_threads(1)
    root = Path("data/mytrees")
    _data(root)
    commands = [
        _argv(line) for block in _blocks("bash") for line in block.splitlines() if line.strip()
    ]
    assert [a[3] if a[2] == "branchseg" else "run" for a in commands] == [
        "finetune", "finetune", "train", "train", "eval", "export", "run",
    ]  # fmt: skip

    # The example of a data set with problems, word for word.
    (example,) = [b for b in _blocks("text") if b.startswith("branchseg train: error:")]
    good = {p: p.read_bytes() for p in root.rglob("*.png")}
    _write(root / "train" / "masks" / "IMG_0002.png", np.zeros((64, 64, 3), np.uint8))
    _write(root / "train" / "masks" / "IMG_0031.png", np.zeros((64, 64), np.uint8))
    odd = cv2.imread(str(root / "val" / "masks" / "IMG_0107.png"), cv2.IMREAD_UNCHANGED)
    odd[0, 0] = 3
    _write(root / "val" / "masks" / "IMG_0107.png", odd)
    capsys.readouterr()
    assert branchseg_main(commands[2][3:]) == 2
    assert capsys.readouterr().err == example
    (root / "train" / "masks" / "IMG_0031.png").unlink()
    for path, data in good.items():
        path.write_bytes(data)

    for argv in commands:
        main = branchseg_main if argv[2] == "branchseg" else branchfilter_main
        assert main(argv[3:]) == 0, shlex.join(argv)
    assert Path("runs/mytrees/model.onnx").is_file() and Path("runs/scratch/model.onnx").is_file()

    (snippet,) = _blocks("python")
    exec(compile(snippet, str(README), "exec"), {})
    assert "branch pixels: " in capsys.readouterr().out
