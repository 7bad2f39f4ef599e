"""``branchseg average``: the element-wise mean of checkpoints, with clear errors."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from branchseg import average
from branchseg.checkpoint import load_checkpoint, save_checkpoint


def _ckpt(scale: float, config: dict[str, object] | None = None) -> dict[str, object]:
    return {
        "model": {
            "conv.weight": torch.full((2, 3), scale),
            "bn.running_var": torch.tensor([scale, 2 * scale]),
            "bn.num_batches_tracked": torch.tensor(int(10 * scale)),
        },
        "config": config or {"arch": "ddrnet"},
        "mean": [0.5] * 3,
        "std": [0.25] * 3,
        "class_names": ["background", "branch"],
        "optimizer": {"state": "not averaged"},
    }


def test_average_is_the_mean_of_float_tensors_and_keeps_the_last_counters(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    paths = []
    for i, scale in enumerate((1.0, 2.0, 6.0)):
        paths.append(save_checkpoint(_ckpt(scale), tmp_path / f"{i}.pt"))
    out = tmp_path / "soup.pt"
    assert average.main([*map(str, paths), "-o", str(out)]) == 0
    assert "the average of 3 checkpoints" in capsys.readouterr().out
    soup = load_checkpoint(out)
    assert torch.equal(soup["model"]["conv.weight"], torch.full((2, 3), 3.0))
    assert torch.equal(soup["model"]["bn.running_var"], torch.tensor([3.0, 6.0]))
    assert soup["model"]["bn.num_batches_tracked"].item() == 60
    assert soup["config"] == {"arch": "ddrnet"} and soup["class_names"] == ["background", "branch"]
    assert "optimizer" not in soup and soup["averaged_from"] == list(map(str, paths))


def test_checkpoints_that_do_not_fit_together_are_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = save_checkpoint(_ckpt(1.0), tmp_path / "a.pt")
    other = save_checkpoint(_ckpt(1.0, {"arch": "deeplabv3"}), tmp_path / "other.pt")
    extra = _ckpt(1.0)
    extra["model"]["head.bias"] = torch.zeros(2)  # type: ignore[index]
    extra_path = save_checkpoint(extra, tmp_path / "extra.pt")
    wide = _ckpt(1.0)
    wide["model"]["conv.weight"] = torch.zeros(2, 4)  # type: ignore[index]
    wide_path = save_checkpoint(wide, tmp_path / "wide.pt")
    out = str(tmp_path / "out.pt")
    for argv, message in (
        ([str(a)], "at least two"),
        ([str(a), str(other)], "deeplabv3"),
        ([str(a), str(extra_path)], "differ in 1 keys: ['head.bias']"),
        ([str(a), str(wide_path)], "conv.weight: (2, 3)"),
        ([str(a), str(tmp_path / "none.pt")], "no checkpoint"),
    ):
        assert average.main([*argv, "-o", out]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
    assert average.main([str(a), str(a), "-o", str(a)]) == 2
    assert "must not overwrite" in capsys.readouterr().err
