"""``branchseg eval``: aAcc, mAcc, mIoU and per-class IoU (eqs. 8 and 9), params, speed.

The model sees whole frames at their own resolution (the deployed setting, not training
crops), normalized and zero-padded at the bottom and right to a multiple of the model's stride
exactly as ``branchfilter.Pipeline`` does (docs/model-format.md); the logits are cropped back
and the argmax is compared with the mask. One confusion matrix is accumulated over the whole
split (:mod:`branchseg.metrics`). A checkpoint (``.pt``) is evaluated in its deploy
(re-parameterized) form; an ONNX model (``.onnx``) through ONNX Runtime's CPU provider, reading
mean, std and stride from its metadata. Latency is the median of timed forward passes at one
frame size on the current device (batch 1, after warm-up); FPS is its inverse. Beside the
paper's metrics, the branch class's recall is split by the local width of the true branch
(:class:`branchseg.metrics.WidthRecall`): whether thin twigs or thick limbs are missed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from branchseg.cli import add_mask_values, error, make_parser, to_json
from branchseg.data.folder import DatasetError
from branchseg.data.frames import PairSource, normalize, pad_to_stride
from branchseg.devices import DEVICE_HELP
from branchseg.metrics import ConfusionMatrix, WidthRecall, scores

__all__ = [
    "Predictor",
    "build_parser",
    "evaluate_torch",
    "frame_logits",
    "load_predictor",
    "main",
    "markdown_table",
    "run_eval",
    "torch_predictor",
]

#: a function from a normalized, padded ``(1, 3, H, W)`` float32 array to ``(1, C, H, W)`` logits
Forward = Callable[[np.ndarray], np.ndarray]


def evaluate_torch(
    model: Any,
    source: PairSource,
    mean: tuple[float, ...],
    std: tuple[float, ...],
    stride: int,
    device: Any,
    rank: int = 0,
    world: int = 1,
) -> np.ndarray:
    """Confusion matrix of an eval-mode torch model over ``source`` (this rank's share)."""
    import torch

    num_classes = int(model.config.num_classes)

    def forward(x: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return model(torch.from_numpy(x).to(device)).float().cpu().numpy()

    return _confusion(
        forward, source, mean, std, stride, num_classes, range(rank, len(source), world)
    )


def frame_logits(
    forward: Forward,
    source: PairSource,
    mean: tuple[float, ...],
    std: tuple[float, ...],
    stride: int,
    indices: Any,
    progress: bool = False,
    desc: str = "eval",
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """``(logits, mask)`` of each frame of ``source`` at ``indices``: the whole frame,
    normalized and padded as the runtime does, its ``(C, H, W)`` logits cropped back."""
    from tqdm import tqdm

    for i in tqdm(indices, disable=not progress, desc=desc):
        image, mask = source.load(i)
        h, w = mask.shape
        x = pad_to_stride(normalize(image, mean, std), stride)[None]
        yield forward(x)[0, :, :h, :w], mask


def _confusion(
    forward: Forward,
    source: PairSource,
    mean: tuple[float, ...],
    std: tuple[float, ...],
    stride: int,
    num_classes: int,
    indices: Any,
    progress: bool = False,
    widths: WidthRecall | None = None,
) -> np.ndarray:
    cm = ConfusionMatrix(num_classes)
    for logits, mask in frame_logits(forward, source, mean, std, stride, indices, progress):
        pred = logits.argmax(axis=0)
        cm.update(pred, mask)
        if widths is not None:
            widths.update(pred, mask)
    return cm.matrix


class Predictor:
    """A model to evaluate: its forward function, preprocessing constants, facts for the table."""

    def __init__(
        self,
        forward: Forward,
        *,
        mean: tuple[float, ...],
        std: tuple[float, ...],
        stride: int,
        class_names: list[str],
        config: dict[str, Any],
        params_train: int | None,
        params_deploy: int,
        device: str,
    ) -> None:
        self.forward, self.mean, self.std, self.stride = forward, mean, std, stride
        self.class_names, self.config = class_names, config
        self.params_train, self.params_deploy, self.device = params_train, params_deploy, device


def _onnx_predictor(path: Path, threads: int | None) -> Predictor:
    import onnx
    import onnxruntime as ort

    proto = onnx.load(str(path), load_external_data=False)
    meta = {p.key: p.value for p in proto.metadata_props}
    try:
        mean = tuple(json.loads(meta["branchfilter.mean"]))
        std = tuple(json.loads(meta["branchfilter.std"]))
        stride = int(meta["branchfilter.stride"])
        names = list(json.loads(meta["branchfilter.classes"]))
        config = json.loads(meta.get("branchfilter.config", "{}"))
    except (KeyError, ValueError) as exc:
        raise DatasetError(
            f"{path} lacks the branchfilter metadata of docs/model-format.md: {exc}"
        ) from exc
    params = sum(int(np.prod(t.dims)) for t in proto.graph.initializer)
    opts = ort.SessionOptions()
    if threads:
        opts.intra_op_num_threads = threads
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    in_name, out_name = sess.get_inputs()[0].name, sess.get_outputs()[0].name

    def forward(x: np.ndarray) -> np.ndarray:
        return np.asarray(sess.run([out_name], {in_name: x})[0], dtype=np.float32)

    return Predictor(
        forward,
        mean=mean,
        std=std,
        stride=stride,
        class_names=names,
        config=config,
        params_train=config.get("params_train"),
        params_deploy=params,
        device="cpu (onnxruntime)",
    )


def torch_predictor(ckpt: dict[str, Any], device_arg: str, threads: int | None) -> Predictor:
    """A :class:`Predictor` for a loaded checkpoint dict, in deploy form."""
    import torch

    from branchseg.checkpoint import load_state_dict_strict
    from branchseg.config import ModelConfig
    from branchseg.devices import device_for
    from branchseg.models import build_model, count_parameters, reparameterize

    if threads:
        torch.set_num_threads(threads)
    config = ModelConfig.from_dict(ckpt["config"])
    model = build_model(config)
    load_state_dict_strict(model, ckpt["model"])
    params_train = count_parameters(model)
    model.eval()
    reparameterize(model)
    device = device_for(device_arg)
    model.to(device)

    def forward(x: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            out = model(torch.from_numpy(x).to(device))
            if device.type == "cuda":
                torch.cuda.synchronize()
            return out.float().cpu().numpy()

    return Predictor(
        forward,
        mean=tuple(ckpt.get("mean", ())),
        std=tuple(ckpt.get("std", ())),
        stride=int(model.stride),
        class_names=list(ckpt.get("class_names", ())),
        config=config.to_dict(),
        params_train=params_train,
        params_deploy=count_parameters(model),
        device=str(device),
    )


def load_predictor(path: str | Path, device: str = "auto", threads: int | None = None) -> Predictor:
    """A :class:`Predictor` for a ``.onnx`` model or a ``.pt`` checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"no model file at {path}")
    if path.suffix.lower() == ".onnx":
        return _onnx_predictor(path, threads)
    from branchseg.checkpoint import load_checkpoint

    return torch_predictor(load_checkpoint(path), device, threads)


def _latency(pred: Predictor, size: tuple[int, int], runs: int, warmup: int = 2) -> float:
    """Median milliseconds of one forward pass on a ``(1, 3, H, W)`` input, ``size = (W, H)``."""
    w, h = size
    x = np.zeros((1, 3, h + (-h % pred.stride), w + (-w % pred.stride)), np.float32)
    for _ in range(warmup):
        pred.forward(x)
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        pred.forward(x)
        times.append((time.perf_counter() - t) * 1000)
    return statistics.median(times)


def run_eval(
    pred: Predictor,
    source: PairSource,
    latency_size: tuple[int, int] | None = None,
    latency_runs: int = 10,
    progress: bool = False,
) -> dict[str, Any]:
    """Metrics over the whole split, parameter counts and (``latency_runs > 0``) speed."""
    names = pred.class_names
    # (Split only a class named "branch": any other guess could name the wrong one.)
    widths = WidthRecall(names.index("branch")) if "branch" in names else None
    cm = _confusion(
        pred.forward,
        source,
        pred.mean,
        pred.std,
        pred.stride,
        len(pred.class_names),
        range(len(source)),
        progress,
        widths,
    )
    result = scores(cm, pred.class_names)
    result["confusion_matrix"] = cm.tolist()
    if widths is not None:
        result["recall_by_width"] = widths.scores()
    result["images"] = len(source)
    result["params_train"] = pred.params_train
    result["params_deploy"] = pred.params_deploy
    result["config"] = pred.config
    result["device"] = pred.device
    if latency_runs > 0:
        if latency_size is None:
            h, w = source.load(0)[1].shape
            latency_size = (w, h)
        ms = _latency(pred, latency_size, latency_runs)
        result.update(
            latency_ms=ms, fps=1000.0 / ms, latency_size=f"{latency_size[0]}x{latency_size[1]}"
        )
    return result


def markdown_table(result: dict[str, Any]) -> str:
    """One row with Table 2's columns (a: GCBlock, b: SSPPM, c: BOM), percentages to 2 decimals."""
    cfg = result.get("config", {})
    mark = lambda k: "✓" if cfg.get(k) else " "  # noqa: E731
    t = result.get("params_train")
    params = (
        f"{t / 1e6:.2f}/{result['params_deploy'] / 1e6:.2f}"
        if t
        else f"–/{result['params_deploy'] / 1e6:.2f}"
    )
    fps = f"{result['fps']:.1f}" if "fps" in result else "–"
    lat = f"{result['latency_ms']:.2f}" if "latency_ms" in result else "–"
    ious = " | ".join(f"{100 * v:.2f}" for v in result["IoU"].values())
    iou_head = " | ".join(f"IoU {n}" for n in result["IoU"])
    head = f"| a | b | c | Params(T/D)/M | FPS | latency/ms | mIoU | mAcc | aAcc | {iou_head} |"
    sep = "|" + "---|" * (9 + len(result["IoU"]))
    row = (
        f"| {mark('gcblock')} | {mark('ssppm')} | {mark('bom')} | {params} | {fps} | {lat} | "
        f"{100 * result['mIoU']:.2f} | {100 * result['mAcc']:.2f} | "
        f"{100 * result['aAcc']:.2f} | {ious} |"
    )
    split = f" of {result['split']}" if "split" in result else ""
    note = (
        f"\n\n{result['images']} images{split}, {result['pixels']} labelled pixels; "
        f"speed on {result['device']}"
        + (f" at {result['latency_size']}, batch 1." if "latency_size" in result else ".")
    )
    by_width = result.get("recall_by_width")
    if by_width:
        classes = list(by_width)
        note += (
            "\n\n| branch width (px) | "
            + " | ".join(classes)
            + " |\n|---|"
            + "---|" * len(classes)
            + "\n| recall | "
            + " | ".join(f"{100 * v['recall']:.2f}" for v in by_width.values())
            + " |\n| share of branch pixels | "
            + " | ".join(f"{100 * v['share']:.1f}" for v in by_width.values())
            + " |"
        )
    return "\n".join([head, sep, row]) + note


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 1024x1024, got {text!r}") from None
    return w, h


def build_parser() -> argparse.ArgumentParser:
    """The options of ``branchseg eval``."""
    p = make_parser("eval", __doc__.splitlines()[0].split(": ", 1)[1])
    p.add_argument("model", type=Path, help="checkpoint (.pt) or ONNX model (.onnx)")
    p.add_argument("--data", type=Path, required=True, help="data set root")
    p.add_argument("--format", choices=("folder", "voc"), default="folder", help="data set layout")
    add_mask_values(p)
    p.add_argument(
        "--split", default=None, help="split to evaluate (default: test, or val without a test)"
    )
    p.add_argument("--device", default="auto", help=f"checkpoints: {DEVICE_HELP}")
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="CPU threads of torch or onnxruntime (default: their choice)",
    )
    p.add_argument(
        "--latency-size",
        type=_parse_size,
        default=None,
        help="frame size WxH of the speed measurement (default: the first frame's)",
    )
    p.add_argument("--latency-runs", type=int, default=10, help="timed runs; 0 skips timing")
    p.add_argument(
        "--json", type=Path, default=None, help="write every result here (default: none)"
    )
    p.add_argument(
        "--markdown", type=Path, default=None, help="write the table here (default: none)"
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    args = build_parser().parse_args(argv)
    from branchseg.checkpoint import CheckpointError
    from branchseg.data.check import open_checked
    from branchseg.data.sources import has_split
    from branchseg.devices import DeviceError

    try:
        if args.latency_runs < 0:
            raise DatasetError("--latency-runs must be >= 0")
        if not args.model.is_file():
            raise DatasetError(f"no model file at {args.model}")
        split = args.split
        if split is None:
            split = "test" if has_split(args.data, args.format, "test") else "val"
        checked = open_checked(
            args.data, args.format, [split], args.mask_values, progress=sys.stderr.isatty()
        )
        default = " (the default)" if args.split is None else ""
        print(f"evaluating split {split!r}{default}; {checked.summary}", file=sys.stderr)
        pred = load_predictor(args.model, args.device, args.threads)
        result = run_eval(
            pred,
            checked.splits[split],
            args.latency_size,
            args.latency_runs,
            progress=sys.stderr.isatty(),
        )
    except (DatasetError, CheckpointError, DeviceError) as exc:
        return error("eval", exc)
    result["model"] = str(args.model)
    result["split"] = f"{args.data}:{split}"
    table = markdown_table(result)
    print(table)
    if args.json:
        args.json.write_text(to_json(result))
    if args.markdown:
        args.markdown.write_text(table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
