"""Training and evaluation end to end on a tiny synthetic set.

The network's architecture is not what these tests are about, so a tiny stand-in with the same
contract (train: ``(logits, aux)``, eval: ``logits``, ``.config``, ``.stride``) replaces
``branchseg.models.build_model``; the real networks are tested in the model tests.
"""

from __future__ import annotations

import csv
import json
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from functools import partial
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

import branchseg.checkpoint
import branchseg.models
from branchseg import evaluate, train
from branchseg.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_state_dict_strict,
    save_checkpoint,
)
from branchseg.config import ModelConfig
from branchseg.data.folder import write_sample
from branchseg.data.synthetic import SceneConfig, generate
from branchseg.data.torch_data import normalize, pad_to_stride


class TinyNet(nn.Module):
    """Two convolutions and two 1x1 heads at half resolution, upsampled to the input."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config, self.stride = config, 4
        self.body = nn.Sequential(
            nn.Conv2d(3, 8, 3, padding=1),
            nn.BatchNorm2d(8),
            nn.ReLU(),
            nn.Conv2d(8, 8, 3, stride=2, padding=1),
            nn.BatchNorm2d(8),
            nn.ReLU(),
        )
        self.head = nn.Conv2d(8, config.num_classes, 1)
        self.aux = nn.Conv2d(8, config.num_classes, 1)

    def forward(self, x: torch.Tensor) -> Any:
        f = self.body(x)

        def up(t: torch.Tensor) -> torch.Tensor:
            return F.interpolate(t, size=x.shape[-2:], mode="bilinear", align_corners=False)

        return (up(self.head(f)), up(self.aux(f))) if self.training else up(self.head(f))


def _tiny_build(config: ModelConfig, *, deploy: bool = False) -> nn.Module:
    return TinyNet(config)


@pytest.fixture(autouse=True)
def tiny_model(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(branchseg.models, "build_model", _tiny_build)
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synth")
    cfg = SceneConfig(width=48, height=40, trees=(2, 3))
    for split, n, seed in (("train", 8, 1), ("val", 2, 2)):
        for i in range(n):
            write_sample(root, split, f"{i:02d}", *generate(seed, i, "train", cfg))
    return root


def _args(data: Path, out: Path, *extra: str) -> list[str]:
    return [
        "--data", str(data), "--out", str(out), "--epochs", "2", "--batch-size", "2",
        "--crop", "32", "--workers", "0", "--threads", "1", "--lr", "0.05", "--quiet",
        "--log-every", "0", "--seed", "3", *extra,
    ]  # fmt: skip


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return [{k: v for k, v in r.items() if k != "epoch_seconds"} for r in csv.DictReader(fh)]


def test_two_epochs_write_everything_and_improve_loss(data: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert train.main(_args(data, out)) == 0
    for name in (
        "last.pt",
        "best.pt",
        "metrics.csv",
        "training_curves.png",
        "summary.json",
        "args.json",
    ):
        assert (out / name).is_file(), name
    assert list((out / "tb").glob("events.out.tfevents.*"))
    rows = _rows(out / "metrics.csv")
    assert [r["epoch"] for r in rows] == ["1", "2"] and rows[-1]["step"] == "8"
    assert float(rows[1]["loss"]) < float(rows[0]["loss"])
    assert 0 <= float(rows[1]["val_mIoU"]) <= 1
    ckpt = load_checkpoint(out / "last.pt")
    assert ckpt["train_state"]["epoch"] == 2 and ckpt["config"] == ModelConfig().to_dict()
    assert {"model", "optimizer", "scheduler", "scaler", "rng"} <= set(ckpt)
    # The poly schedule has run out at the last step.
    assert ckpt["scheduler"]["last_epoch"] == 8 and float(rows[-1]["lr"]) == 0.0
    # best.pt holds the weights and what reading them needs, not the optimizer.
    best = load_checkpoint(out / "best.pt")
    assert set(best) == {"model", "config", "mean", "std", "class_names", "best"}
    assert (out / "best.pt").stat().st_size < (out / "last.pt").stat().st_size / 1.5


def test_init_fine_tunes_from_weights_with_a_fresh_schedule(data: Path, tmp_path: Path) -> None:
    first, tuned = tmp_path / "first", tmp_path / "tuned"
    assert train.main(_args(data, first, "--epochs", "1")) == 0
    start = load_checkpoint(first / "best.pt")["model"]  # weights only
    assert train.main(_args(data, tuned, "--epochs", "1", "--init", str(first / "best.pt"))) == 0
    ckpt = load_checkpoint(tuned / "last.pt")
    # A new run (its own step count and schedule) that began where the first one ended.
    assert ckpt["train_state"]["step"] == 4 and ckpt["scheduler"]["last_epoch"] == 4
    fresh = tmp_path / "fresh"
    assert train.main(_args(data, fresh, "--epochs", "1")) == 0
    scratch = load_checkpoint(fresh / "last.pt")["model"]
    assert any(not torch.equal(ckpt["model"][k], start[k]) for k in start), "it trained"
    assert any(not torch.equal(ckpt["model"][k], scratch[k]) for k in start), "from --init"


class _Killed(BaseException):
    """Stands for SIGKILL: nothing after it runs, not even an except clause."""


def test_boundary_weight_scales_bom(data: Path, tmp_path: Path) -> None:
    def losses(name: str, *extra: str) -> list[tuple[str, str]]:
        assert train.main(_args(data, tmp_path / name, "--epochs", "1", *extra)) == 0
        return [(r["loss"], r["loss_seg"]) for r in _rows(tmp_path / name / "metrics.csv")]

    # Weight 0 trains exactly as without BOM; the paper's 5.0 does not.
    without = losses("plain", "--model", "gcblock+ssppm")
    assert losses("zero", "--boundary-weight", "0") == without
    assert losses("paper", "--boundary-weight", "5") != without


def test_channels_last_is_only_a_layout(data: Path, tmp_path: Path) -> None:
    def run(name: str, *extra: str) -> tuple[list[float], dict[str, torch.Tensor]]:
        assert train.main(_args(data, tmp_path / name, "--epochs", "1", *extra)) == 0
        rows = _rows(tmp_path / name / "metrics.csv")
        return [float(r["loss"]) for r in rows], load_checkpoint(tmp_path / name / "last.pt")[
            "model"
        ]

    # At a vanishing learning rate both runs see the same weights at every step (a chaotic tiny
    # run would magnify rounding into two different models).
    nhwc_loss, nhwc = run("nhwc", "--lr", "1e-9")
    nchw_loss, nchw = run("nchw", "--lr", "1e-9", "--no-channels-last")
    conv = "body.0.weight"
    assert nhwc[conv].is_contiguous(memory_format=torch.channels_last)
    assert not nchw[conv].is_contiguous(memory_format=torch.channels_last)
    # The same arithmetic in another order: equal to float32 rounding, BatchNorm's running
    # statistics included.
    assert nhwc_loss == pytest.approx(nchw_loss, rel=1e-5)
    for k in nchw:
        torch.testing.assert_close(nhwc[k], nchw[k])


def test_killed_run_resumes_bit_for_bit(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert train.main(_args(data, full, "--checkpoint-minutes", "0")) == 0

    real_save = branchseg.checkpoint.save_checkpoint

    def dying_save(state: dict[str, Any], path: Path) -> Path:
        # Die in the middle of epoch 2 (step 6 of 8), before step 6's checkpoint: the
        # optimizer has moved past what is on disk, as in a real kill.
        if state.get("train_state", {}).get("step") == 6:
            raise _Killed
        return real_save(state, path)

    monkeypatch.setattr(branchseg.checkpoint, "save_checkpoint", dying_save)
    with pytest.raises(_Killed):
        train.main(_args(data, cut, "--checkpoint-minutes", "0"))
    monkeypatch.setattr(branchseg.checkpoint, "save_checkpoint", real_save)
    on_disk = load_checkpoint(cut / "last.pt")["train_state"]
    assert (on_disk["epoch"], on_disk["batch"], on_disk["step"]) == (1, 1, 5)

    assert train.main(_args(data, cut, "--checkpoint-minutes", "0", "--resume")) == 0
    a, b = load_checkpoint(full / "last.pt"), load_checkpoint(cut / "last.pt")
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    for k, state in a["optimizer"]["state"].items():
        assert torch.equal(state["momentum_buffer"], b["optimizer"]["state"][k]["momentum_buffer"])
    assert _rows(full / "metrics.csv") == _rows(cut / "metrics.csv")  # no duplicated rows
    assert a["train_state"]["best_mIoU"] == b["train_state"]["best_mIoU"]
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(cut / "tb"))
    events.Reload()
    assert [e.step for e in events.Scalars("train/loss_step")] == list(range(1, 9))
    assert [e.step for e in events.Scalars("epoch/loss")] == [4, 8]


_CHILD = """
import sys, time, torch, branchseg.models, test_train
from branchseg import train
torch.set_num_threads(1)
class Slow(test_train.TinyNet):
    def forward(self, x):
        time.sleep(0.15)  # slow enough to be killed mid-run; does not change any number
        return super().forward(x)
branchseg.models.build_model = lambda config, deploy=False: Slow(config)
sys.exit(train.main(sys.argv[1:]))
"""


def _child(argv: list[str], **popen: Any) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), *sys.path])}
    return subprocess.Popen(
        [sys.executable, "-c", _CHILD, *argv],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **popen,
    )


def test_sigkilled_process_resumes_bit_for_bit(data: Path, tmp_path: Path) -> None:
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert train.main(_args(data, full)) == 0  # uninterrupted, in this process
    proc = _child(_args(data, cut, "--checkpoint-minutes", "0"))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:  # wait for a checkpoint in epoch 2, then kill -9
        if (cut / "last.pt").is_file() and load_checkpoint(cut / "last.pt")["train_state"][
            "step"
        ] >= 5:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    killed_at = load_checkpoint(cut / "last.pt")["train_state"]["step"]
    assert 5 <= killed_at < 8
    proc = _child(_args(data, cut, "--checkpoint-minutes", "0", "--resume"))
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    a, b = load_checkpoint(full / "last.pt"), load_checkpoint(cut / "last.pt")
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    assert _rows(full / "metrics.csv") == _rows(cut / "metrics.csv")


@pytest.fixture(scope="module")
def full_run(data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted run, to compare interrupted and resumed ones with."""
    out = tmp_path_factory.mktemp("full") / "run"
    torch.set_num_threads(1)
    import branchseg.models as models

    real, models.build_model = models.build_model, _tiny_build
    try:
        assert train.main(_args(data, out)) == 0
    finally:
        models.build_model = real
    return out


@pytest.mark.parametrize(("sig", "workers"), [(signal.SIGINT, "1"), (signal.SIGTERM, "0")])
def test_a_signal_saves_says_how_to_resume_and_the_resume_continues(
    data: Path, tmp_path: Path, full_run: Path, sig: int, workers: str
) -> None:
    out = tmp_path / "run"
    proc = _child(
        _args(data, out, "--log-every", "1", "--workers", workers), start_new_session=True
    )
    assert proc.stdout is not None
    for line in proc.stdout:  # let two steps run
        if " step 2/" in line:
            break
    os.killpg(proc.pid, sig)  # as Ctrl-C does: the whole group, loader workers too
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig, err
    assert "Traceback" not in err
    name = signal.Signals(sig).name
    assert f"{name}: interrupted in epoch 1 (step " in err and f"saved {out / 'last.pt'}" in err
    on_disk = load_checkpoint(out / "last.pt")["train_state"]
    assert on_disk["epoch"] == 0 and 2 <= on_disk["step"] <= 3  # saved then, mid-epoch
    command = shlex.split(err.split("Continue with:\n")[1].strip())
    assert command[:4] == ["python", "-m", "branchseg", "train"] and command[-1] == "--resume"
    proc = _child(command[4:])
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    a, b = load_checkpoint(full_run / "last.pt"), load_checkpoint(out / "last.pt")
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    assert _rows(full_run / "metrics.csv") == _rows(out / "metrics.csv")


def test_an_existing_run_is_kept_and_leftover_temporaries_go(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert train.main(_args(data, out, "--epochs", "1")) == 0
    first = (out / "last.pt").read_bytes()
    assert train.main(_args(data, out, "--epochs", "1", "--seed", "4")) == 2
    err = capsys.readouterr().err
    assert f"{out} already holds a run (last.pt, best.pt)" in err and "--overwrite" in err
    assert (out / "last.pt").read_bytes() == first
    # What a save killed halfway leaves is removed when the run resumes, or starts afresh.
    (out / ".last.pt.k1ll3d.tmp").write_bytes(b"half a checkpoint")
    assert train.main(_args(data, out, "--epochs", "2", "--resume")) == 0
    assert not (out / ".last.pt.k1ll3d.tmp").exists()
    assert "removed 1 temporary file(s)" in capsys.readouterr().out
    (out / ".best.pt.x.tmp").write_bytes(b"")
    assert train.main(_args(data, out, "--epochs", "1", "--overwrite")) == 0
    assert not list(out.glob(".*.tmp")) and len(_rows(out / "metrics.csv")) == 1
    assert len(list((out / "tb").glob("events.out.tfevents.*"))) == 1  # the old logs are gone


def test_bad_data_is_reported_at_once_before_the_first_step(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "data"
    shutil.copytree(data, root)
    write_sample(root, "val", "01", np.zeros((40, 48, 3), np.uint8), np.full((40, 48), 3, np.uint8))
    rgb = np.zeros((40, 48, 3), np.uint8)
    cv2.imencode(".png", rgb)[1].tofile(str(root / "train" / "masks" / "00.png"))
    (root / "train" / "images" / "03.png").unlink()
    out = tmp_path / "run"
    assert train.main(_args(root, out)) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"branchseg train: error: data set {root}: 3 problems\n")
    assert "01.png has values [3]" in err and "00.png is RGB 8-bit" in err
    assert "orphan mask" in err and "Traceback" not in err
    assert not out.exists()  # nothing ran, nothing written


def test_masks_saved_as_0_255_train_like_0_1(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "data"
    shutil.copytree(data, root)
    for path in root.glob("*/masks/*.png"):
        mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(path), mask * 255)
    assert train.main(_args(data, tmp_path / "ref", "--epochs", "1")) == 0
    assert train.main(_args(root, tmp_path / "run", "--epochs", "1")) == 0
    assert "masks 0-255 (auto: no mask holds 1, so 255 is branch)" in capsys.readouterr().out
    assert _rows(tmp_path / "ref" / "metrics.csv") == _rows(tmp_path / "run" / "metrics.csv")
    args = _args(root, tmp_path / "as01", "--mask-values", "0-1")
    assert train.main(args) == 2
    err = capsys.readouterr().err
    assert "split 'train' has no labelled branch pixel" in err and "--mask-values 0-255" in err


def test_an_error_in_a_loader_worker_is_one_line(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import branchseg.data.check

    root = tmp_path / "data"
    shutil.copytree(data, root)
    real = branchseg.data.check.open_checked

    def check_then_break(*args: Any, **kwargs: Any) -> Any:
        checked = real(*args, **kwargs)
        (root / "train" / "masks" / "05.png").write_bytes(b"changed since")  # after the check
        return checked

    monkeypatch.setattr(branchseg.data.check, "open_checked", check_then_break)
    assert train.main(_args(root, tmp_path / "run", "--workers", "1")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith("branchseg train: error: cannot decode mask ") and "05.png" in err


def test_start_and_closing_lines(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert train.main(_args(data, out, "--epochs", "1")) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"data {data}: train 8 images, val 2 images; masks 0-1")
    assert lines[1].startswith("training gcblock+ssppm+bom (0.00 M parameters) on cpu, 1 thread:")
    assert "8 training and 2 validation images, 4 steps per epoch" in lines[1]
    assert lines[-1].startswith("done (1 epochs): best val mIoU")
    for name in ("best.pt", "last.pt", "training_curves.png", "metrics.csv", "tb"):
        assert str(out / name) in lines[-1]


def test_device_cuda_without_a_gpu_is_one_line(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    for device in ("cuda", "cuda:0"):
        assert train.main(_args(data, tmp_path / "run", "--device", device)) == 2
        err = capsys.readouterr().err
        expected = f"--device {device}: no CUDA GPU is available here; use --device cpu"
        assert err == f"branchseg train: error: {expected}\n"
    from branchseg import finetune

    config = ModelConfig()
    weights = {"model": TinyNet(config).state_dict(), "config": config.to_dict()}
    weights["class_names"] = ["background", "branch"]
    model = str(save_checkpoint(weights, tmp_path / "m.pt"))
    common = ["--data", str(data), "--device", "cuda"]
    assert evaluate.main([model, *common, "--latency-runs", "0"]) == 2
    assert finetune.main([model, *common, "--out", str(tmp_path / "ft")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("evaluating split 'val'")  # (the data check's line)
    assert err[1:] == [
        "branchseg eval: error: --device cuda: no CUDA GPU is available here; use --device cpu",
        "branchseg finetune: error: --device cuda: no CUDA GPU is available here; use --device cpu",
    ]


def test_early_stopping(data: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    # An improvement of 1.0 in mIoU never happens: epoch 1 sets the best, 2 and 3 do not beat it.
    # Also the data-loader worker path, started afresh each epoch.
    args = _args(data, out, "--patience", "2", "--min-delta", "1.0")
    args[args.index("--workers") + 1] = "1"
    args[args.index("--epochs") + 1] = "20"
    assert train.main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_early"] and summary["epochs_run"] == 3 and summary["best_epoch"] == 1
    assert len(_rows(out / "metrics.csv")) == 3


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _ddp_worker(rank: int, port: int, argv: list[str]) -> None:
    # What torchrun sets for each process.
    os.environ.update(
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
        RANK=str(rank),
        LOCAL_RANK=str(rank),
        WORLD_SIZE="2",
    )
    branchseg.models.build_model = _tiny_build  # spawned: the fixture's patch is not inherited
    torch.set_num_threads(1)
    if train.main(argv) != 0:
        raise SystemExit(1)


def test_distributed_two_processes_gloo(data: Path, tmp_path: Path) -> None:
    out = tmp_path / "ddp"
    torch.multiprocessing.spawn(
        _ddp_worker, args=(_free_port(), _args(data, out)), nprocs=2, join=True
    )
    rows = _rows(out / "metrics.csv")
    # 8 samples, 2 per batch on each of 2 processes: 2 steps per epoch.
    assert [r["step"] for r in rows] == ["2", "4"]
    assert load_checkpoint(out / "last.pt")["train_state"]["epoch"] == 2


def test_eval_checkpoint_and_onnx_agree(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert train.main(_args(data, out)) == 0
    res_json = tmp_path / "eval.json"
    common = ["--data", str(data), "--split", "val", "--json", str(res_json)]
    assert evaluate.main([str(out / "best.pt"), *common, "--latency-runs", "2"]) == 0
    table = capsys.readouterr().out
    assert "| a | b | c | Params(T/D)/M | FPS | latency/ms | mIoU | mAcc | aAcc |" in table
    res = json.loads(res_json.read_text())
    cm = np.array(res["confusion_matrix"])
    assert cm.sum() == res["pixels"] == 2 * 48 * 40  # whole frames, not crops
    iou = np.diag(cm) / (cm.sum(0) + cm.sum(1) - np.diag(cm))
    assert res["mIoU"] == pytest.approx(iou.mean()) and res["fps"] > 0
    # The width classes split the true branch pixels: their counts add up to the matrix's row.
    assert sum(v["pixels"] for v in res["recall_by_width"].values()) == cm[1].sum()
    assert "| branch width (px) |" in table

    from branchseg import average, export

    onnx_path = tmp_path / "tiny.onnx"
    assert export.main([str(out / "best.pt"), "-o", str(onnx_path)]) == 0
    assert evaluate.main([str(onnx_path), *common, "--latency-runs", "0"]) == 0
    assert json.loads(res_json.read_text())["confusion_matrix"] == cm.tolist()
    soup = tmp_path / "soup.pt"
    assert average.main([str(out / "best.pt"), str(out / "last.pt"), "-o", str(soup)]) == 0


def test_eval_takes_val_without_a_test_split_and_writes_strict_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mask = np.zeros((64, 64), np.uint8)
    mask[20:30, :] = 1  # a branch 10 pixels wide: the other width classes are empty (NaN)
    write_sample(tmp_path, "val", "a", np.full((64, 64, 3), 90, np.uint8), mask)
    config = ModelConfig()
    model = save_checkpoint(
        {
            "model": TinyNet(config).state_dict(),
            "config": config.to_dict(),
            "mean": [0.5] * 3,
            "std": [0.25] * 3,
            "class_names": ["background", "branch"],
        },
        tmp_path / "m.pt",
    )
    out = tmp_path / "r.json"
    argv = [str(model), "--data", str(tmp_path), "--latency-runs", "0", "--json", str(out)]
    assert evaluate.main(argv) == 0
    assert capsys.readouterr().err.startswith("evaluating split 'val' (the default); data ")
    text = out.read_text()
    result = json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in the JSON"))
    assert result["split"] == f"{tmp_path}:val"
    assert result["recall_by_width"]["<3"]["recall"] is None
    write_sample(tmp_path, "test", "a", np.full((64, 64, 3), 90, np.uint8), mask)
    assert evaluate.main(argv) == 0
    assert capsys.readouterr().err.startswith("evaluating split 'test' (the default)")


def test_calibration_folds_the_chosen_offset_into_the_head(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from branchseg import calibrate
    from branchseg.data.sources import open_split

    out = tmp_path / "run"
    assert train.main(_args(data, out)) == 0
    source = open_split(data, "folder", "val")
    ckpt = load_checkpoint(out / "best.pt")
    key = calibrate.classifier_bias_key(ckpt)
    assert key == "head.bias"

    def matrix(state: dict[str, Any]) -> np.ndarray:
        model = TinyNet(ModelConfig())
        load_state_dict_strict(model, state)
        return evaluate.evaluate_torch(model.eval(), source, ckpt["mean"], ckpt["std"], 4, "cpu")

    # Folding an offset into the bias predicts what adding it to the logits does; the offsets
    # are quartiles of the margin l0 - l1, so that each one moves pixels.
    forward = partial(_tiny_forward, ckpt["model"])
    pred = evaluate.Predictor(
        forward, mean=ckpt["mean"], std=ckpt["std"], stride=4, class_names=["background", "branch"],
        config={}, params_train=None, params_deploy=0, device="cpu",
    )  # fmt: skip
    margins = []
    for i in range(len(source)):
        x = pad_to_stride(normalize(source.load(i)[0], ckpt["mean"], ckpt["std"]), 4)[None]
        logits = forward(x)[0]
        margins.append((logits[0] - logits[1]).ravel())
    offsets = [0.0, *np.quantile(np.concatenate(margins), [0.25, 0.5, 0.75]).tolist()]
    predicted = calibrate.sweep(pred, source, 1, offsets)
    for offset, cm in zip(offsets, predicted, strict=True):
        folded = {k: v.clone() for k, v in ckpt["model"].items()}
        calibrate.fold({"model": folded}, key, 1, offset)
        assert np.abs(matrix(folded) - cm).sum() <= 2, offset  # (float ties at most)
    assert len({tuple(cm.ravel()) for cm in predicted}) == 4, "each offset must move pixels"

    # The command picks the best offset of its grid and writes the folded checkpoint.
    record_path = tmp_path / "cal.json"
    argv = [str(out / "best.pt"), "-o", str(tmp_path / "cal.pt"), "--data", str(data)]
    low, high = offsets[1], offsets[3]
    argv += [f"--offsets={low}:{high}:{(high - low) / 8}", "--threads", "1"]
    argv += ["--json", str(record_path)]
    assert calibrate.main(argv) == 0
    assert "(chosen)" in capsys.readouterr().out
    record = json.loads(record_path.read_text())
    best = max(point["mIoU"] for point in record["curve"])
    assert record["mIoU"] == best >= record["mIoU_plain"]
    written = load_checkpoint(tmp_path / "cal.pt")
    assert written["calibration"][-1]["offset"] == record["offset"]
    for name, value in ckpt["model"].items():
        expected = value.clone()
        if name == key:
            expected[1] += record["offset"]
        assert torch.equal(written["model"][name], expected), name
    assert np.abs(matrix(written["model"]) - np.array(record["confusion_matrix"])).sum() <= 2

    for bad, message in (
        (["--class", "trunk"], "no class 'trunk'"),
        (["-o", str(out / "best.pt")], "must not overwrite"),
    ):
        assert calibrate.main([*argv, *bad]) == 2
        assert message in capsys.readouterr().err


def _tiny_forward(state: dict[str, torch.Tensor], x: np.ndarray) -> np.ndarray:
    model = TinyNet(ModelConfig())
    load_state_dict_strict(model, state)
    with torch.inference_mode():
        return model.eval()(torch.from_numpy(x)).numpy()


def test_bad_input_is_one_line_exit_2(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert train.main(_args(data, tmp_path / "r", "--resume")) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert train.main(_args(tmp_path / "absent", tmp_path / "r")) == 2
    assert "not a folder" in capsys.readouterr().err
    assert train.main(_args(data, tmp_path / "r", "--scale", "2", "1")) == 2
    assert "--scale" in capsys.readouterr().err
    for flag in ("--boundary-warmup", "--boundary-weight"):
        assert train.main(_args(data, tmp_path / "r", flag, "-1")) == 2
        assert "--boundary-weight must be >= 0" in capsys.readouterr().err
    assert train.main(_args(data, tmp_path / "r", "--boundary-weight", "nan")) == 2
    assert "--boundary-weight must be >= 0" in capsys.readouterr().err
    assert train.main(_args(data, tmp_path / "r", "--init", str(tmp_path / "x.pt"))) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert train.main(_args(data, tmp_path / "r", "--resume", "--init", "x.pt")) == 2
    assert "not both" in capsys.readouterr().err
    assert train.main(_args(data, tmp_path / "r", "--model", "resnet")) == 2
    assert "unknown model name 'resnet'" in capsys.readouterr().err
    assert train.main(_args(data, tmp_path / "r", "--batch-size", "9")) == 2
    assert "cannot fill one batch" in capsys.readouterr().err
    assert evaluate.main([str(tmp_path / "none.pt"), "--data", str(data), "--split", "val"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no model file" in err


def test_checkpoints_atomic_and_strict(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "c.pt"
    save_checkpoint({"model": {"w": torch.ones(2)}}, path)

    def broken(obj: Any, fh: Any) -> None:
        fh.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint({"model": {"w": torch.zeros(2)}}, path)
    monkeypatch.undo()
    assert torch.equal(load_checkpoint(path)["model"]["w"], torch.ones(2))
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]  # no temporary left behind

    model = TinyNet(ModelConfig())
    state = model.state_dict()
    state["extra.weight"] = torch.zeros(1)
    state["head.weight"] = torch.zeros(3, 8, 1, 1)
    del state["aux.bias"]
    with pytest.raises(CheckpointError) as err:
        load_state_dict_strict(model, state)
    msg = str(err.value)
    assert "missing keys (1): aux.bias" in msg and "unexpected keys (1): extra.weight" in msg
    assert "head.weight: checkpoint (3, 8, 1, 1) vs model (2, 8, 1, 1)" in msg
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path / "absent.pt")
