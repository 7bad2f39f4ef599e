"""``branchseg calibrate``: a constant offset on one class's logit, chosen on a split.

Training ends wherever cross-entropy, BOM's boundary loss and the auxiliary head leave the
logits, and the plain argmax need not be the mIoU-best decision: the stage 13 model misses 2.3
branch pixels for every background pixel it marks. This command runs a checkpoint once over a
split (whole frames, exactly as ``eval``), works out for every offset of a grid the confusion
matrix that adding the offset to the class's logit before the argmax gives, picks the offset of
the best mIoU (the smallest in size among ties), and writes a copy of the checkpoint with the
offset added to the bias of the segmentation head's last convolution. The exported ONNX model
then carries it, and nothing downstream changes.

The logits are interpolated after that convolution, and bilinear weights sum to one, so the
folded offset shifts the interpolated logit by the same amount up to float rounding: the folded
model's predictions can differ from the search's on pixels within a rounding error of a tie.
Evaluate the written checkpoint (or its export) for the numbers to report.

Choose the offset on the validation split, never on the split whose metrics you report.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from branchseg.cli import add_mask_values, error, make_parser, to_json
from branchseg.data.folder import DatasetError
from branchseg.data.frames import PairSource
from branchseg.devices import DEVICE_HELP
from branchseg.evaluate import Predictor, frame_logits, torch_predictor
from branchseg.metrics import scores

__all__ = [
    "CalibrationError",
    "build_parser",
    "calibrate",
    "choose",
    "classifier_bias_key",
    "fold",
    "main",
    "offset_confusions",
    "sweep",
]

#: The default grid of offsets: -2 to 2 in steps of 1/16 (exact in binary floating point).
DEFAULT_OFFSETS = "-2:2:0.0625"


class CalibrationError(ValueError):
    """The model or the options cannot be calibrated."""


def offset_confusions(
    logits: np.ndarray,
    mask: np.ndarray,
    cls: int,
    offsets: Sequence[float],
    ignore_index: int = 255,
) -> np.ndarray:
    """``(len(offsets), C, C)`` confusion matrices of ``argmax(logits + offset * e_cls)``.

    ``logits`` is ``(C, H, W)``, ``mask`` ``(H, W)``; rows are the true class. The argmax's
    ties go to the lowest class index, as ``numpy.argmax``'s do.
    """
    c = logits.shape[0]
    keep = mask != ignore_index
    target = mask[keep].astype(np.int64)
    own = logits[cls][keep]
    others = [k for k in range(c) if k != cls]
    rest = logits[others][:, keep]
    best_other = rest.max(axis=0)
    # The other class an unshifted argmax would pick among the others (the first of ties).
    other_class = np.asarray(others)[rest.argmax(axis=0)]
    out = np.empty((len(offsets), c, c), np.int64)
    for i, offset in enumerate(offsets):
        shifted = own + np.float32(offset)
        wins = (shifted > best_other) | ((shifted == best_other) & (cls < other_class))
        pred = np.where(wins, cls, other_class)
        out[i] = np.bincount(target * c + pred, minlength=c * c).reshape(c, c)
    return out


def sweep(
    pred: Predictor, source: PairSource, cls: int, offsets: Sequence[float], progress: bool = False
) -> np.ndarray:
    """:func:`offset_confusions` of ``pred``'s logits, summed over every frame of ``source``."""
    total: np.ndarray | None = None
    indices = range(len(source))
    frames = frame_logits(
        pred.forward, source, pred.mean, pred.std, pred.stride, indices, progress, "calibrate"
    )
    for logits, mask in frames:
        cms = offset_confusions(logits, mask, cls, offsets)
        total = cms if total is None else total + cms
    if total is None:
        raise DatasetError("the split has no frames")
    return total


def choose(offsets: Sequence[float], miou: Sequence[float]) -> int:
    """Index of the best mIoU; among ties, of the offset smallest in size."""
    return max(range(len(offsets)), key=lambda i: (miou[i], -abs(offsets[i])))


def _parse_offsets(text: str) -> list[float]:
    try:
        start, stop, step = (float(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"offsets must look like START:STOP:STEP, got {text!r}"
        ) from None
    if not (np.isfinite([start, stop, step]).all() and step > 0 and stop >= start):
        raise argparse.ArgumentTypeError(f"need finite START <= STOP and STEP > 0, got {text!r}")
    count = int(np.floor((stop - start) / step + 1e-9)) + 1
    if count > 4096:
        raise argparse.ArgumentTypeError(f"{count} offsets is too many (at most 4096)")
    # (Rounded, so that a grid through zero holds 0.0 itself, not a rounding error near it.)
    offsets = [round(start + i * step, 12) for i in range(count)]
    return offsets if 0.0 in offsets else sorted([*offsets, 0.0])


def classifier_bias_key(ckpt: dict[str, Any]) -> str:
    """State-dict key, in ``ckpt``'s model, of the bias of the segmentation head's last
    convolution (the layer whose output is interpolated into the logits)."""
    from torch import nn

    from branchseg.config import ModelConfig
    from branchseg.models import build_model

    config = ModelConfig.from_dict(ckpt["config"])
    model = build_model(config)
    head = getattr(model, "head", None)
    convs = [m for m in head.modules() if isinstance(m, nn.Conv2d)] if head is not None else []
    last = convs[-1] if convs else None
    if last is None or last.bias is None or last.out_channels != config.num_classes:
        raise CalibrationError(
            f"{type(model).__name__} has no segmentation head ending in a convolution with a"
            f" bias per class (the DDRNet-family models do)"
        )
    key = next(f"{name}.bias" for name, m in model.named_modules() if m is last)
    return key if key in ckpt["model"] else f"module.{key}"


def fold(ckpt: dict[str, Any], key: str, cls: int, offset: float) -> None:
    """Add ``offset`` to entry ``cls`` of bias ``key`` of ``ckpt``'s model, in place."""
    import torch

    bias = ckpt["model"][key].clone()
    bias[cls] += torch.tensor(offset, dtype=bias.dtype)
    ckpt["model"][key] = bias


def calibrate(
    checkpoint: Path,
    source: PairSource,
    class_name: str,
    offsets: Sequence[float],
    output: Path,
    split: str,
    device: str = "auto",
    threads: int | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Sweep ``offsets`` on ``source`` (named ``split`` in the record), write the calibrated
    checkpoint to ``output``; return the record it holds."""
    from branchseg.checkpoint import load_checkpoint, save_checkpoint

    if checkpoint.suffix.lower() == ".onnx":
        raise CalibrationError(
            "calibrate needs a checkpoint (.pt), not an ONNX model (`branchseg lift` makes one)"
        )
    ckpt = load_checkpoint(checkpoint)
    pred = torch_predictor(ckpt, device, threads)
    names = pred.class_names
    if len(names) < 2:
        raise CalibrationError(f"the model has one class ({names}): nothing to decide")
    if class_name not in names:
        raise CalibrationError(f"no class {class_name!r}; the model has {names}")
    cls = names.index(class_name)
    key = classifier_bias_key(ckpt)
    cms = sweep(pred, source, cls, offsets, progress=progress)
    curve = [scores(cm, names) for cm in cms]
    best = choose(offsets, [s["mIoU"] for s in curve])
    plain = list(offsets).index(0.0)
    offset = float(offsets[best])
    fold(ckpt, key, cls, offset)
    record = {
        "class": class_name,
        "offset": offset,
        "parameter": key,
        "checkpoint": str(checkpoint),
        "split": split,
        "mIoU_plain": curve[plain]["mIoU"],
        "mIoU": curve[best]["mIoU"],
        "confusion_matrix": cms[best].tolist(),
        "curve": [
            {"offset": float(o), "mIoU": s["mIoU"], "IoU": s["IoU"]}
            for o, s in zip(offsets, curve, strict=True)
        ],
    }
    ckpt["calibration"] = [*ckpt.get("calibration", []), record]
    save_checkpoint(ckpt, output)
    return record


def build_parser() -> argparse.ArgumentParser:
    """The options of ``branchseg calibrate``."""
    p = make_parser("calibrate", __doc__.splitlines()[0].split(": ", 1)[1])
    p.add_argument("checkpoint", type=Path, help="a branchseg train checkpoint (.pt)")
    p.add_argument("-o", "--output", type=Path, required=True, help="calibrated checkpoint")
    p.add_argument("--data", type=Path, required=True, help="data set root")
    p.add_argument("--format", choices=("folder", "voc"), default="folder", help="data set layout")
    add_mask_values(p)
    p.add_argument("--split", default="val", help="split to choose the offset on")
    p.add_argument("--class", dest="class_name", default="branch", help="class to shift")
    p.add_argument(
        "--offsets",
        type=_parse_offsets,
        default=DEFAULT_OFFSETS,
        help="grid START:STOP:STEP, 0 always included",
    )
    p.add_argument("--device", default="auto", help=DEVICE_HELP)
    p.add_argument(
        "--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)"
    )
    p.add_argument(
        "--json", type=Path, default=None, help="write the record and curve here (default: none)"
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    args = build_parser().parse_args(argv)
    from branchseg.checkpoint import CheckpointError
    from branchseg.data.check import open_checked
    from branchseg.devices import DeviceError

    try:
        if args.output.resolve() == args.checkpoint.resolve():
            raise CalibrationError("--output must not overwrite the checkpoint")
        checked = open_checked(
            args.data, args.format, [args.split], args.mask_values, progress=sys.stderr.isatty()
        )
        print(checked.summary, file=sys.stderr)
        record = calibrate(
            args.checkpoint,
            checked.splits[args.split],
            args.class_name,
            args.offsets,
            args.output,
            f"{args.data}:{args.split}",
            args.device,
            args.threads,
            progress=sys.stderr.isatty(),
        )
    except (CalibrationError, DatasetError, CheckpointError, DeviceError) as exc:
        return error("calibrate", exc)
    print(f"| {args.class_name} logit offset | mIoU on {args.split} |")
    print("| ---: | ---: |")
    for point in record["curve"]:
        mark = " (chosen)" if point["offset"] == record["offset"] else ""
        print(f"| {point['offset']:+.4f}{mark} | {100 * point['mIoU']:.2f} % |")
    print(
        f"\nchose {record['offset']:+.4f}: mIoU {100 * record['mIoU_plain']:.2f} ->"
        f" {100 * record['mIoU']:.2f} % on {args.split}; wrote {args.output}"
    )
    if args.json:
        args.json.write_text(to_json(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
