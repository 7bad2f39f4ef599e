"""``branchseg finetune`` end to end: the shipped model, a tiny folder dataset, the CPU."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from branchfilter import Pipeline
from branchseg.__main__ import main as cli
from branchseg.data.folder import write_sample
from branchseg.data.synthetic import SceneConfig, generate


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("finetune_data")
    cfg = SceneConfig(width=128, height=128)
    for split, count in (("train", 6), ("val", 2)):
        for i in range(count):
            img, mask = generate(41 if split == "train" else 43, i, "varied", cfg)
            write_sample(root, split, f"{split}{i}", img, mask)
    return root


def test_finetune_improves_or_keeps_the_start_and_exports(tiny_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    argv = ["finetune", "--data", str(tiny_data), "--out", str(out), "--threads", "2"]
    overrides = ["--", "--epochs", "3", "--crop", "128", "--batch-size", "2", "--lr", "1e-4"]
    assert cli([*argv, *overrides]) == 0
    record = json.loads((out / "finetune.json").read_text())
    # best.pt is the start unless training beat it on validation, so the export is never worse.
    assert record["val_mIoU_after"] >= record["val_mIoU_before"] - 1e-4
    with (out / "metrics.csv").open() as fh:
        losses = [float(row["loss"]) for row in csv.DictReader(fh)]
    assert len(losses) == 3 and losses[-1] < losses[0]
    assert Pipeline(out / "model.onnx", threads=1).model.path == out / "model.onnx"


def test_finetune_reports_a_missing_model_in_one_line(
    tiny_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["finetune", str(tmp_path / "nope.onnx"), "--data", str(tiny_data)]
    assert cli([*argv, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("branchseg finetune: error: no model at") and err.count("\n") == 1
