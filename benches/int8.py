"""INT8 against FP32 on this CPU: segmentation time of the shipped model in alternating rounds.

``Pipeline(precision="fp32")`` and ``Pipeline(precision="int8")`` segment the shipped 1280x720
sample frame in turn, ``--rounds`` times, each round a median of ``--repeat`` calls after a
warm-up, so that a slow spell of the machine hits both alike. It prints the median time of
each, the speed-up per round (median, min, max) and the share of pixels on which both masks
agree, and writes ``int8.json`` to ``--out``. Quality is measured elsewhere: ``python -m
branchseg eval MODEL --data ROOT --split test`` (held-out mIoU) and ``benches/real.py --model
MODEL`` (real photographs), run on both files.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Sequence
from importlib.resources import files
from pathlib import Path

import numpy as np

from branchfilter import Pipeline
from branchfilter.cli import input_scale_arg
from branchfilter.io import read_image
from table5 import machine_info, positive_int

PRECISIONS = ("fp32", "int8")


def segment_ms(pipeline: Pipeline, frame: np.ndarray, repeat: int) -> float:
    """Median milliseconds of ``repeat`` calls of :meth:`Pipeline.segment`."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        pipeline.segment(frame)
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", type=Path, help="FP32 model (default: the shipped one)")
    p.add_argument("--threads", type=positive_int, default=2, help="ONNX Runtime threads")
    p.add_argument("--rounds", type=positive_int, default=10, help="alternating rounds")
    p.add_argument("--repeat", type=positive_int, default=5, help="calls per round")
    p.add_argument("--size", default="1280x720", help="frame size WxH (the sample, resized)")
    p.add_argument(
        "--input-scale",
        type=input_scale_arg,
        default=1.0,
        help="the network's input scale (default 1, its native resolution; the pipeline's "
        "default is 1.5)",
    )
    p.add_argument("--out", type=Path, default=Path("bench-results"), help="JSON folder")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import cv2

    width, height = (int(v) for v in args.size.lower().split("x"))
    frame = read_image(Path(str(files("branchfilter") / "data" / "sample_rgb.png")))
    frame = cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA)
    pipelines = {
        p: Pipeline(args.model, threads=args.threads, precision=p, input_scale=args.input_scale)
        for p in PRECISIONS
    }
    masks = {p: pipe.segment(frame) for p, pipe in pipelines.items()}
    rounds: dict[str, list[float]] = {p: [] for p in PRECISIONS}
    for i in range(args.rounds):
        order = PRECISIONS if i % 2 == 0 else PRECISIONS[::-1]
        for p in order:
            pipelines[p].segment(frame)  # warm-up: caches, thread wake-up
            rounds[p].append(segment_ms(pipelines[p], frame, args.repeat))
        print(f"round {i + 1}/{args.rounds}", file=sys.stderr, flush=True)
    ratios = [a / b for a, b in zip(rounds["fp32"], rounds["int8"], strict=True)]
    result = {
        "models": {p: pipe.model.as_dict() for p, pipe in pipelines.items()},
        "frame": [height, width],
        "input_scale": args.input_scale,
        "threads": args.threads,
        "ms": {p: statistics.median(v) for p, v in rounds.items()},
        "rounds_ms": rounds,
        "speedup": {
            "median": statistics.median(ratios),
            "min": min(ratios),
            "max": max(ratios),
        },
        "agreement": float(np.mean(masks["fp32"] == masks["int8"])),
        "machine": machine_info(),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "int8.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    fp32, int8 = (pipelines[p].model.sha256[:12] for p in PRECISIONS)
    s = result["speedup"]
    print(
        f"segmentation of a {width}x{height} frame at {args.threads} threads, "
        f"{args.rounds} alternating rounds of {args.repeat} calls\n"
        f"  fp32 ({fp32}): {result['ms']['fp32']:.1f} ms\n"
        f"  int8 ({int8}): {result['ms']['int8']:.1f} ms\n"
        f"  speed-up {s['median']:.2f}x (rounds {s['min']:.2f}x to {s['max']:.2f}x); "
        f"the masks agree on {result['agreement']:.2%} of the pixels"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
