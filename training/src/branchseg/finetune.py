"""``python -m branchseg finetune MODEL --data DIR --out RUN``: adapt a model to your own images.

The recipe for a small labelled folder dataset (``docs/training.md``), on a CPU if need be:

1. an ONNX model (the shipped one by default) is lifted back to a training checkpoint
   (:mod:`branchseg.lift`; a ``.pt`` checkpoint is used as it is);
2. :mod:`branchseg.train` fine-tunes it with settings that keep what the model knows: AdamW at a
   low learning rate (5e-5) with the poly schedule, a short run, BatchNorm statistics frozen
   (small data gives noisy batch statistics), BOM's boundary loss at a tenth of the paper's
   weight; the start is validated first and stays ``best.pt`` unless training beats it;
3. ``best.pt`` is exported to ``RUN/model.onnx``, loaded in :class:`branchfilter.Pipeline`, and
   the validation mIoU before and after is printed.

Any ``train`` option can follow ``--`` to override the recipe (``-- --epochs 5 --lr 1e-4``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

__all__ = ["RECIPE", "main"]

#: The ``train`` options of the recipe (each can be overridden after ``--``).
RECIPE: tuple[str, ...] = (
    "--optimizer", "adamw", "--lr", "5e-5", "--weight-decay", "0.01", "--epochs", "3",
    "--batch-size", "4", "--crop", "320", "--freeze-bn", "--boundary-start", "0",
    "--boundary-warmup", "50", "--boundary-weight", "0.5", "--workers", "0",
)  # fmt: skip


def _start_checkpoint(model: Path, data: Path, out: Path, split: str, threads: int | None) -> Path:
    """``model`` itself when it is a checkpoint; else its lift, written to ``OUT/start.pt``."""
    if model.suffix != ".onnx":
        return model
    from branchseg import lift

    start = out / "start.pt"
    argv = [str(model), "-o", str(start), "--data", str(data), "--split", split]
    if threads:
        argv += ["--threads", str(threads)]
    if lift.main(argv) != 0:
        raise ValueError(f"could not lift {model} into a checkpoint")
    return start


def _mIoU(model: Path, data: Path, split: str) -> float:
    from branchseg.data.sources import open_split
    from branchseg.evaluate import load_predictor, run_eval

    result = run_eval(
        load_predictor(model, "cpu"), open_split(data, "folder", split), latency_runs=0
    )
    return float(result["mIoU"])


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    extra = args[args.index("--") + 1 :] if "--" in args else []
    args = args[: args.index("--")] if "--" in args else args
    p = argparse.ArgumentParser(
        prog="python -m branchseg finetune", description=__doc__.splitlines()[0].split(": ", 1)[1]
    )
    p.add_argument(
        "model",
        type=Path,
        nargs="?",
        default=None,
        help="ONNX model or checkpoint (default: the shipped model)",
    )
    p.add_argument(
        "--data", type=Path, required=True, help="folder dataset root (train/ and val/ splits)"
    )
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="run folder (checkpoints, model.onnx, finetune.json)",
    )
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N")
    a = p.parse_args(args)
    from branchseg import export, train
    from branchseg.checkpoint import CheckpointError
    from branchseg.data import DatasetError

    model = a.model
    if model is None:
        from branchfilter.pipeline import default_model_path

        model = default_model_path()
    try:
        if not model.is_file():
            raise ValueError(f"no model at {model}")
        a.out.mkdir(parents=True, exist_ok=True)
        start = _start_checkpoint(model, a.data, a.out, "train", a.threads)
        train_argv = [*RECIPE, "--data", str(a.data), "--out", str(a.out), "--init", str(start)]
        train_argv += ["--device", a.device] + (["--threads", str(a.threads)] if a.threads else [])
        summary = train.train(train.build_parser().parse_args(train_argv + extra))
        onnx_path = a.out / "model.onnx"
        if export.main([str(a.out / "best.pt"), "-o", str(onnx_path)]) != 0:
            raise ValueError(f"could not export {a.out / 'best.pt'}")
        from branchfilter import Pipeline

        pipeline = Pipeline(onnx_path, provider="cpu", threads=a.threads)
        pipeline(np.zeros((64, 64, 3), np.uint8))  # the exported model runs in the runtime
        before, after = summary["start_mIoU"], _mIoU(onnx_path, a.data, "val")
    except (ValueError, OSError, train.UsageError, DatasetError, CheckpointError) as exc:
        print(f"branchseg finetune: error: {exc}", file=sys.stderr)
        return 2
    record = {
        "model": str(model),
        "start": str(start),
        "onnx": str(onnx_path),
        "val_mIoU_before": before,
        "val_mIoU_after": after,
        **summary,
    }
    (a.out / "finetune.json").write_text(json.dumps(record, indent=2) + "\n")
    print(
        f"val mIoU {100 * before:.2f}% -> {100 * after:.2f}%; "
        f"wrote {onnx_path} (it loads in branchfilter.Pipeline)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
