"""End-to-end latency of the perception pipeline: segmentation in ONNX Runtime, then the filter.

The analogue of the paper's Table 4 on this machine, with the paper's Table 2 question beside it:
every network is exported to ONNX (``branchseg.export``) in a temporary folder and run by
:class:`branchfilter.Pipeline` on one RGB frame (default 720x1280, the paper's deployment size)
at input scale 1, the network's native resolution:

* the baseline (DDRNet-23-slim) and the full model (GCBlock + SSPPM + BOM), each in training
  form (GCBlocks with their parallel branches) and in deploy form (re-parameterized), which is
  the paper's claim that re-parameterization costs nothing at inference, measured;
* the comparison models of Table 4 / Figure 6: BiSeNetV2, DeepLabV3, DeepLabV3+ (ResNet-18) and
  LR-ASPP (MobileNetV3), which have no training/deploy distinction.

Segmentation time is split into pre-processing (resizing, normalization, padding), inference and
post-processing (crop, resizing, argmax); it does not depend on the weights, so the networks are
untrained (random weights, BatchNorm statistics calibrated on noise). The filter's time does
depend on the mask: it is timed once, on the mask the shipped (trained) model gives for the
shipped sample frame, scaled to the frame size (a generated tree mask where they are missing),
and the same for every row. Where the shipped model exists it gets a row of its own too (its
configuration from its metadata, trained weights), one more at the pipeline's default input
scale (1.5: the network runs on the frame resized 1.5 times) and one with the logits of input
scales 1.25 and 2 averaged. Medians of ``--repeat`` runs after ``--warmup``.

Needs the training package (torch) for the export: ``scripts/setup.sh reference,test,train``.
It prints the table and writes ``e2e.md`` and ``e2e.json`` to ``--out`` (default
bench-results). ``python benches/e2e.py --repeat 1 --size 64x96`` is a quick smoke test.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from numpy.typing import NDArray

import branchfilter as bf
from branchfilter import Filter, Pipeline, synthetic
from branchfilter.io import read_image
from branchfilter.pipeline import (
    AVERAGED_INPUT_SCALE,
    DEFAULT_INPUT_SCALE,
    PROVIDERS,
    InputScale,
    default_model_path,
    library_versions,
    read_model_info,
    scale_text,
)
from branchseg import export
from branchseg.config import ModelConfig
from branchseg.models import build_model, calibrate_batchnorm, count_parameters
from table5 import busy_shares, cpu_ticks, machine_info, positive_int

#: The networks, by ``--models`` name: (table label, configuration, has a training form).
MODELS: dict[str, tuple[str, ModelConfig, bool]] = {
    "baseline": (
        "Baseline (DDRNet-23-slim)",
        ModelConfig(gcblock=False, ssppm=False, bom=False),
        True,
    ),
    "full": ("Full (GCBlock + SSPPM + BOM)", ModelConfig(), True),
    "bisenetv2": ("BiSeNetV2", ModelConfig(arch="bisenetv2", bom=False), False),
    "deeplabv3": ("DeepLabV3 (ResNet-18)", ModelConfig(arch="deeplabv3", bom=False), False),
    "deeplabv3plus": (
        "DeepLabV3+ (ResNet-18)",
        ModelConfig(arch="deeplabv3plus", bom=False),
        False,
    ),
    "lraspp": ("LR-ASPP (MobileNetV3)", ModelConfig(arch="lraspp", bom=False), False),
}
#: The row every ratio is taken against: the paper's model as deployed.
REFERENCE = ("full", "deploy")
SEGMENT_STEPS = ("preprocess", "inference", "postprocess", "segment")


@dataclass
class Row:
    """One network in one form, with its medians in ms."""

    key: str
    form: str
    label: str
    params: int
    export_s: float
    segment: dict[str, float] = field(default_factory=dict)


def frame_and_mask(
    height: int, width: int
) -> tuple[NDArray[np.uint8], NDArray[np.bool_], str, Path | None]:
    """The RGB frame every network sees, the mask the filter is timed on, their origin and the
    shipped model (None where it is missing).

    The shipped sample frame and the shipped model's mask of it, both scaled to the size; where
    either is missing, a generated tree (``synthetic.branch_scene``, 20 % foreground, 8
    branches) painted brown on a green, noisy background.
    """
    sample = Path(bf.__file__).parent / "data" / "sample_rgb.png"
    try:
        model = default_model_path()
    except FileNotFoundError:
        model = None
    if model is not None and sample.is_file():
        frame = cv2.resize(read_image(sample), (width, height), interpolation=cv2.INTER_AREA)
        mask = Pipeline(model, provider="cpu", input_scale=1.0).segment(frame)
        return frame, mask, f"the shipped model's mask of the shipped {sample.name}", model
    mask = synthetic.branch_scene(height, width, 8, 0.20, 0)
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 60, (height, width, 3), dtype=np.uint8)
    frame[..., 1] += 80
    frame[mask] = (120, 80, 40)
    return (
        frame,
        mask,
        "a generated tree mask (no shipped model or sample frame)",
        None,
    )


def export_model(key: str, form: str, folder: Path) -> tuple[Path, int, float]:
    """Export one network; returns the file, its parameter count and the export's seconds."""
    _, config, _ = MODELS[key]
    torch.manual_seed(0)
    model = build_model(config)
    calibrate_batchnorm(model, batches=1, size=(128, 192), batch_size=4)
    model.eval()
    start = time.perf_counter()
    path = folder / f"{key}-{form}.onnx"
    deploy = form == "deploy"
    params = count_parameters(export.deploy_copy(model) if deploy else model)
    export.export_onnx(model, path, config=config, deploy=deploy)
    return path, params, time.perf_counter() - start


def measure(
    row: Row,
    path: Path,
    frame: NDArray[np.uint8],
    args: argparse.Namespace,
    input_scale: InputScale = 1.0,
) -> list[str]:
    """Time the segmentation of ``frame`` by the model at ``path`` into ``row``; returns the
    providers that ran it. Input scale 1 is the network's native resolution, as the paper
    times it."""
    pipeline = Pipeline(path, provider=args.provider, threads=args.threads, input_scale=input_scale)
    row.segment = median_timings(lambda: pipeline.segment_timed(frame)[1], args.warmup, args.repeat)
    print(
        f"{row.label}, {row.form}: segment {row.segment['segment']:.1f} ms "
        f"(inference {row.segment['inference']:.1f}); exported in {row.export_s:.0f} s",
        flush=True,
    )
    return list(pipeline.providers)


def median_timings(
    run: Callable[[], dict[str, float]], warmup: int, repeat: int
) -> dict[str, float]:
    for _ in range(warmup):
        run()
    samples = [run() for _ in range(repeat)]
    return {key: statistics.median(s[key] for s in samples) for key in samples[0]}


def time_filter(mask: NDArray[np.bool_], threads: int, warmup: int, repeat: int) -> float:
    """Median ms of the paper's filter as a pipeline runs it (only ``mask_filtered`` asked
    for), beside the paper's networks."""
    keep_safe = Filter(preset="paper", layers=["mask_filtered"], threads=threads)

    def run() -> dict[str, float]:
        start = time.perf_counter()
        keep_safe(mask)
        return {"filter": (time.perf_counter() - start) * 1e3}

    return median_timings(run, warmup, repeat)["filter"]


def build_table(rows: list[Row], filter_ms: float) -> list[str]:
    """Markdown lines of the end-to-end table."""
    by_key = {(r.key, r.form): r for r in rows}
    reference = by_key.get(REFERENCE)
    lines = [
        "| model | form | params (M) | segment ms (pre + inference + post) | filter ms "
        "| end-to-end ms | FPS | filter share | end-to-end / full deploy |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for row in rows:
        seg = row.segment
        total = seg["segment"] + filter_ms
        ratio = f"{total / (reference.segment['segment'] + filter_ms):.2f}x" if reference else "–"
        lines.append(
            f"| {row.label} | {row.form} | {row.params / 1e6:.2f} | {seg['segment']:.1f} "
            f"({seg['preprocess']:.1f} + {seg['inference']:.1f} + {seg['postprocess']:.1f}) "
            f"| {filter_ms:.1f} | {total:.1f} | {1e3 / total:.2f} | {filter_ms / total:.1%} "
            f"| {ratio} |"
        )
    return lines


def reparameterization_lines(rows: list[Row]) -> list[str]:
    """One line per network measured in both forms: inference training / deploy."""
    by_key = {(r.key, r.form): r for r in rows}
    lines = []
    for key, (label, _, has_training_form) in MODELS.items():
        train, deploy = by_key.get((key, "training")), by_key.get((key, "deploy"))
        if has_training_form and train and deploy:
            ratio = train.segment["inference"] / deploy.segment["inference"]
            lines.append(
                f"- {label}: inference {train.segment['inference']:.1f} ms in training form, "
                f"{deploy.segment['inference']:.1f} ms in deploy form ({ratio:.2f}x); parameters "
                f"{train.params / 1e6:.2f} M -> {deploy.params / 1e6:.2f} M"
            )
    return lines


def parse_size(text: str) -> tuple[int, int]:
    """argparse type: ``HxW``, both >= 1."""
    try:
        height, width = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected HEIGHTxWIDTH like 720x1280, got {text!r}"
        ) from None
    if height < 1 or width < 1:
        raise argparse.ArgumentTypeError(f"height and width must be positive, got {text!r}")
    return height, width


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description="End-to-end latency (segmentation in ONNX Runtime + filter) of the "
        "baseline, the full model and the comparison models.",
    )
    parser.add_argument(
        "--size",
        type=parse_size,
        default=(720, 1280),
        metavar="HxW",
        help="frame size (default 720x1280, the paper's 1280x720)",
    )
    parser.add_argument(
        "--repeat",
        type=positive_int,
        default=20,
        metavar="N",
        help="timed runs per network (default 20)",
    )
    parser.add_argument(
        "--warmup", type=int, default=3, metavar="N", help="untimed runs first (default 3)"
    )
    parser.add_argument(
        "--threads",
        type=positive_int,
        default=bf.default_threads(),
        metavar="N",
        help="cores for ONNX Runtime and the filter (default: the available ones)",
    )
    parser.add_argument(
        "--provider",
        choices=("auto", *PROVIDERS),
        default="cpu",
        help="ONNX Runtime provider (default cpu)",
    )
    parser.add_argument(
        "--models",
        nargs="+",
        choices=list(MODELS),
        default=list(MODELS),
        metavar="NAME",
        help=f"networks to measure (default all: {', '.join(MODELS)})",
    )
    parser.add_argument(
        "--keep-onnx",
        type=Path,
        metavar="DIR",
        help="export into DIR and keep the files (default: a temporary folder)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("bench-results"),
        metavar="DIR",
        help="folder for e2e.md and e2e.json (default bench-results)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    height, width = args.size
    machine = machine_info()
    frame, mask, mask_origin, shipped = frame_and_mask(height, width)
    filter_ms = time_filter(mask, args.threads, args.warmup, args.repeat)
    print(f"filter: {filter_ms:.1f} ms on {mask_origin}, {mask.mean():.1%} foreground", flush=True)

    rows: list[Row] = []
    providers: list[str] = []
    with tempfile.TemporaryDirectory(prefix="branchfilter-e2e-") as temporary:
        folder = args.keep_onnx or Path(temporary)
        folder.mkdir(parents=True, exist_ok=True)
        for key in args.models:
            label, _, has_training_form = MODELS[key]
            for form in ("training", "deploy") if has_training_form else ("deploy",):
                path, params, export_s = export_model(key, form, folder)
                row = Row(key, form if has_training_form else "–", label, params, export_s)
                providers = measure(row, path, frame, args)
                rows.append(row)
        if shipped is not None:
            config = read_model_info(shipped).config
            label = f"Shipped model ({config.get('name', 'unnamed')}, trained)"
            row = Row("shipped", "deploy", label, config.get("params_deploy", 0), 0.0)
            providers = measure(row, shipped, frame, args)
            rows.append(row)
            # As the pipeline runs it by default, on the frame resized by its input scale, and
            # with the logits of two scales averaged.
            for scale in (DEFAULT_INPUT_SCALE, AVERAGED_INPUT_SCALE):
                params = config.get("params_deploy", 0)
                scaled = Row("shipped", f"input scale {scale_text(scale)}", label, params, 0.0)
                providers = measure(scaled, shipped, frame, args, scale)
                rows.append(scaled)
    machine["cpu_shares_during_run"] = busy_shares(machine.pop("cpu_ticks_start"), cpu_ticks())

    table = build_table(rows, filter_ms)
    reparam = reparameterization_lines(rows)
    shares = machine["cpu_shares_during_run"]
    busy = f", all CPUs {shares['busy']:.0%} busy during the run" if shares else ""
    text = "\n".join(
        [
            f"# End-to-end latency, {width}x{height} frames (width x height)",
            "",
            f"Command: `python benches/e2e.py {' '.join(sys.argv[1:] if argv is None else argv)}`",
            f"Machine: {machine['cpu']}, {machine['usable_cpus']} usable CPUs, load average "
            f"{' / '.join(f'{v:.1f}' for v in machine['load_average_start'])} at the start{busy}.",
            f"ONNX Runtime {library_versions()['onnxruntime']} with {', '.join(providers)}, "
            f"{args.threads} threads (intra-op, no spinning; the filter the same); medians of "
            f"{args.repeat} runs after {args.warmup}.",
            f"Filter: `Filter(preset='paper', layers=['mask_filtered'])` on {mask_origin} "
            f"({mask.mean():.1%} foreground), the same for every row. Networks: random "
            "weights (the time does not depend on them)"
            + (", except the shipped model, trained." if shipped else "."),
            "",
            *table,
            "",
            "Re-parameterization (training form / deploy form, inference only):",
            "",
            *(reparam or ["- (no network measured in both forms)"]),
            "",
        ]
    )
    print()
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "e2e.md").write_text(text, encoding="utf-8")
    record = {
        "size": [height, width],
        "threads": args.threads,
        "providers": providers,
        "repeat": args.repeat,
        "warmup": args.warmup,
        "filter_ms": filter_ms,
        "filter_mask": mask_origin,
        "rows": [row.__dict__ for row in rows],
        "machine": machine,
    }
    (args.out / "e2e.json").write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {args.out / 'e2e.md'} and {args.out / 'e2e.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
