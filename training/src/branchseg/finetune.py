"""``branchseg finetune MODEL --data DIR --out RUN``: adapt a model to your own images.

The recipe for a small labelled folder dataset (``docs/training.md``), on a CPU if need be:

1. every image and mask of the ``train`` and ``val`` splits is read and checked
   (:mod:`branchseg.data.check`);
2. an ONNX model (the shipped one by default) is lifted back to a training checkpoint,
   ``RUN/start.pt`` (:mod:`branchseg.lift`; a ``.pt`` checkpoint is used as it is);
3. :mod:`branchseg.train` fine-tunes it with settings that keep what the model knows: AdamW at a
   low learning rate (5e-5) with the poly schedule, a short run, BatchNorm statistics frozen
   (small data gives noisy batch statistics), BOM's boundary loss at a tenth of the paper's
   weight; the start is validated first and stays ``best.pt`` unless training beats it;
4. ``best.pt`` is exported to ``RUN/model.onnx``, loaded in :class:`branchfilter.Pipeline`, and
   the validation mIoU before and after is printed.

Any ``train`` option can follow ``--`` to override the recipe (``-- --epochs 5 --lr 1e-4``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from branchseg.cli import add_mask_values, error, make_parser, to_json
from branchseg.devices import DEVICE_HELP

__all__ = ["RECIPE", "build_parser", "main"]

#: The ``train`` options of the recipe (each can be overridden after ``--``).
RECIPE: tuple[str, ...] = (
    "--optimizer", "adamw", "--lr", "5e-5", "--weight-decay", "0.01", "--epochs", "3",
    "--batch-size", "4", "--crop", "320", "--freeze-bn", "--boundary-start", "0",
    "--boundary-warmup", "50", "--boundary-weight", "0.5", "--workers", "0",
)  # fmt: skip


def _start_checkpoint(model: Path, split: Any, out: Path) -> Path:
    """``model`` itself when it is a checkpoint; else its lift (on ``split``), ``OUT/start.pt``."""
    if model.suffix != ".onnx":
        return model
    from branchseg import lift
    from branchseg.checkpoint import save_checkpoint, weights_record

    lifted, config, worst = lift.lift_split(model, split, 32)
    if worst > lift.TOLERANCE:
        raise ValueError(f"the model lifted from {model} deviates from it by {worst:.2e}")
    start = out / "start.pt"
    save_checkpoint(weights_record(lifted, config, lifted_from=str(model)), start)
    print(f"lifted {model} ({config.name}) to {start}", flush=True)
    return start


def _mIoU(model: Path, split: Any) -> float:
    from branchseg.evaluate import load_predictor, run_eval

    return float(run_eval(load_predictor(model, "cpu"), split, latency_runs=0)["mIoU"])


def build_parser() -> argparse.ArgumentParser:
    """The options of ``branchseg finetune`` (``train`` options follow ``--``)."""
    p = make_parser(
        "finetune",
        __doc__.splitlines()[0].split(": ", 1)[1],
        epilog="Any train option can follow -- to override the recipe: -- --epochs 5 --lr 1e-4",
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
    add_mask_values(p)
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="run folder (checkpoints, model.onnx, finetune.json)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace the run already in OUT")
    p.add_argument(
        "--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)"
    )
    p.add_argument("--device", default="auto", help=DEVICE_HELP)
    return p


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    extra = args[args.index("--") + 1 :] if "--" in args else []
    args = args[: args.index("--")] if "--" in args else args
    a = build_parser().parse_args(args)
    from branchseg import export, train
    from branchseg.checkpoint import CheckpointError
    from branchseg.data import DatasetError
    from branchseg.data.check import open_checked
    from branchseg.devices import device_for

    model = a.model
    if model is None:
        from branchfilter.pipeline import default_model_path

        model = default_model_path()
    train_argv = [*RECIPE, "--data", str(a.data), "--mask-values", a.mask_values]
    train_argv += ["--out", str(a.out)]
    train_argv += ["--init", str(a.out / "start.pt" if model.suffix == ".onnx" else model)]
    train_argv += ["--device", a.device] + (["--threads", str(a.threads)] if a.threads else [])
    train_argv += ["--overwrite"] if a.overwrite else []
    try:
        if not model.is_file():
            raise ValueError(f"no model at {model}")
        train_args = train.build_parser().parse_args([*train_argv, *extra])
        train._check_args(train_args)  # a bad option or a taken OUT: before the slow steps
        device_for(a.device)  # a GPU that is not there, too
        if a.threads:
            import torch

            torch.set_num_threads(a.threads)
        checked = open_checked(a.data, "folder", ["train", "val"], a.mask_values)
        print(checked.summary, flush=True)
        a.out.mkdir(parents=True, exist_ok=True)
        _start_checkpoint(model, checked.splits["train"], a.out)
        data = (checked.splits["train"], checked.splits["val"])
        summary = train.train(train_args, [*train_argv, *extra], data)
        onnx_path = a.out / "model.onnx"
        if export.main([str(a.out / "best.pt"), "-o", str(onnx_path)]) != 0:
            raise ValueError(f"could not export {a.out / 'best.pt'}")
        from branchfilter import Pipeline

        pipeline = Pipeline(onnx_path, provider="cpu", threads=a.threads)
        pipeline(np.zeros((64, 64, 3), np.uint8))  # the exported model runs in the runtime
        before, after = summary["start_mIoU"], _mIoU(onnx_path, checked.splits["val"])
    except (ValueError, OSError, train.UsageError, DatasetError, CheckpointError) as exc:
        return error("finetune", exc)
    except train.Interrupted as exc:
        print(f"branchseg finetune: {exc}", file=sys.stderr)
        return 128 + exc.signum
    record = {
        "model": str(model),
        "start": train_argv[train_argv.index("--init") + 1],
        "onnx": str(onnx_path),
        "val_mIoU_before": before,
        "val_mIoU_after": after,
        **summary,
    }
    (a.out / "finetune.json").write_text(to_json(record))
    print(
        f"val mIoU {100 * before:.2f}% -> {100 * after:.2f}%; "
        f"wrote {onnx_path} (it loads in branchfilter.Pipeline)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
