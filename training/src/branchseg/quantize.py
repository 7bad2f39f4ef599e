"""INT8 static quantization of an exported model, for CPU throughput.

``python -m branchseg quantize MODEL.onnx --data ROOT -o MODEL.int8.onnx`` runs ONNX Runtime's
static quantization in the QDQ format: weights signed 8-bit per output channel, activations
unsigned 8-bit per tensor, with ranges from the minimum and maximum that the FP32 model reaches
on calibration frames (training-style images of a split, spread evenly over it). The first
convolution and the segmentation head stay in float (:func:`float_nodes`). The result keeps
the model-format metadata, so ``Pipeline(path)`` loads it like any model, and adds
``branchfilter.quantization``, which records how it was made. ``Pipeline(precision="int8")``
looks for it beside the FP32 file, as ``<stem>.int8.onnx``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from branchseg.cli import add_image_source, error, make_parser
from branchseg.data.frames import normalize, pad_to_stride, spread

__all__ = ["QuantizeError", "agreement", "build_parser", "float_nodes", "main", "quantize_model"]

#: written into the model's metadata: how the INT8 model was made
METADATA_KEY = "branchfilter.quantization"


class QuantizeError(ValueError):
    """The model cannot be quantized as asked."""


def _metadata(path: Path) -> dict[str, Any]:
    import onnx

    if not path.is_file():
        raise QuantizeError(f"no ONNX file at {path}")
    try:
        proto = onnx.load(str(path), load_external_data=False)
    except Exception as exc:  # protobuf's DecodeError and friends: not an ONNX file
        raise QuantizeError(f"cannot read {path} as ONNX: {exc}") from exc
    meta = {p.key: p.value for p in proto.metadata_props}
    if METADATA_KEY in meta:
        raise QuantizeError(f"{path} is quantized already")
    try:
        return {
            "mean": tuple(json.loads(meta["branchfilter.mean"])),
            "std": tuple(json.loads(meta["branchfilter.std"])),
            "stride": int(meta["branchfilter.stride"]),
        }
    except (KeyError, ValueError) as exc:
        raise QuantizeError(f"{path} lacks the metadata of docs/model-format.md: {exc}") from exc


def float_nodes(proto: Any) -> list[str]:
    """The nodes that stay in float: the first convolution, which sees the raw frame, and the
    segmentation head (the last two convolutions and the resize to the output).

    The decision is ``argmax`` of two logits a calibrated offset apart, so the head's rounding
    moves it directly; in float it costs little time (one eighth of the input resolution).
    """
    convs = [n.name for n in proto.graph.node if n.op_type == "Conv"]
    resizes = [n.name for n in proto.graph.node if n.op_type == "Resize" and "logits" in n.output]
    return [*convs[:1], *convs[-2:], *resizes]


def _inputs(images: Sequence[np.ndarray], meta: dict[str, Any]) -> Iterator[np.ndarray]:
    for image in images:
        x = normalize(image, meta["mean"], meta["std"])
        yield pad_to_stride(x, meta["stride"])[None]


def quantize_model(
    model: str | Path, images: Sequence[np.ndarray], out: str | Path, *, source: str = ""
) -> None:
    """Write the INT8 (QDQ) form of the FP32 ``model``, calibrated on ``images``.

    Parameters
    ----------
    model
        An FP32 model in the branchfilter format (``branchseg export``).
    images
        Calibration frames, ``(H, W, 3)`` ``uint8`` RGB, as the model sees them in use.
    out
        The file to write.
    source
        Where the frames came from, recorded in the metadata.
    """
    from onnxruntime.quantization import CalibrationDataReader

    model = Path(model)
    meta = _metadata(model)
    if not images:
        raise QuantizeError("no calibration frames")

    class Frames(CalibrationDataReader):  # type: ignore[misc]
        def __init__(self) -> None:
            self.frames = _inputs(images, meta)

        def get_next(self) -> dict[str, np.ndarray] | None:
            x = next(self.frames, None)
            return None if x is None else {"image": x}

    # The quantizer logs on the root logger, a warning for each BatchNorm left after folding
    # (per-tensor scales there) and one that asks for the pre-processing done below.
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)
    try:
        _quantize(model, Frames(), out, source, len(images))
    finally:
        root.setLevel(level)


def _quantize(model: Path, frames: Any, out: str | Path, source: str, count: int) -> None:
    import onnx
    from onnxruntime.quantization import QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    with tempfile.TemporaryDirectory() as tmp:
        prepared = Path(tmp) / "prepared.onnx"
        # ONNX shape inference suffices (the symbolic one gives up on the dynamic axes), then
        # BatchNorm and constant folding, so that each convolution quantizes as one node.
        quant_pre_process(str(model), str(prepared), skip_symbolic_shape=True)
        keep_float = float_nodes(onnx.load(str(prepared), load_external_data=False))
        quantized = Path(tmp) / "int8.onnx"
        quantize_static(
            str(prepared),
            str(quantized),
            frames,
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            nodes_to_exclude=keep_float,
        )
        proto = onnx.load(str(quantized))
    record = {
        "format": "QDQ",
        "weights": "int8, per output channel",
        "activations": "uint8, per tensor, min-max",
        "float": "the first convolution and the head",
        "frames": count,
        "source": source,
        "from": model.name,
    }
    kept = [p for p in proto.metadata_props if not p.key.startswith("onnx.")]
    del proto.metadata_props[:]
    proto.metadata_props.extend(kept)
    proto.metadata_props.add(key=METADATA_KEY, value=json.dumps(record))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(proto, str(out))


def agreement(fp32: str | Path, int8: str | Path, images: Sequence[np.ndarray]) -> float:
    """The share of pixels whose branch/background decision is the same in both models."""
    import onnxruntime as ort

    meta = _metadata(Path(fp32))
    sessions = [
        ort.InferenceSession(str(p), providers=["CPUExecutionProvider"]) for p in (fp32, int8)
    ]
    same = total = 0
    for image, x in zip(images, _inputs(images, meta), strict=True):
        h, w = image.shape[:2]
        a, b = (s.run(None, {"image": x})[0][0, :, :h, :w].argmax(0) for s in sessions)
        same += int((a == b).sum())
        total += a.size
    return same / total


def build_parser() -> argparse.ArgumentParser:
    """The options of ``branchseg quantize``."""
    p = make_parser(
        "quantize",
        "Quantize an exported model to INT8 (ONNX Runtime static quantization, QDQ) for CPU "
        "throughput, calibrated on training-style frames.",
    )
    p.add_argument("model", type=Path, help="FP32 ONNX model (branchseg export)")
    p.add_argument(
        "-o", "--out", type=Path, help="file to write (default: MODEL's folder, <stem>.int8.onnx)"
    )
    add_image_source(p, "calibration images")
    p.add_argument(
        "--check", type=int, default=4, help="images of the split to compare the two models on"
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    parser = build_parser()
    a = parser.parse_args(argv)
    if a.images < 1:
        parser.error(f"--images must be at least 1, got {a.images}")
    from branchseg.data.check import open_checked

    out = a.out or a.model.with_name(f"{a.model.stem}.int8.onnx")
    try:
        _metadata(a.model)
        split = open_checked(a.data, a.format, [a.split], a.mask_values, need_branch=False)
        samples = split.splits[a.split]
        images = [samples.load(i)[0] for i in spread(len(samples), a.images)]
        print(f"calibrating on {len(images)} images of {a.data} ({a.split})", file=sys.stderr)
        quantize_model(a.model, images, out, source=f"{a.data.name}/{a.split}")
        checks = images[: max(0, a.check)]
        share = agreement(a.model, out, checks) if checks else None
    except (QuantizeError, ValueError, OSError) as exc:
        return error("quantize", exc)
    line = f"wrote {out} ({out.stat().st_size / 2**20:.1f} MiB)"
    if share is not None:
        line += f"; it agrees with {a.model.name} on {share:.2%} of the pixels of {len(checks)}"
        line += " calibration images"
    print(line)
    return 0
