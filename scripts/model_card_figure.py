"""The model card's figure: the shipped model's errors on held-out synthetic frames.

Each row is one frame of the held-out test split (``branchseg synth --seed 3 --domain heldout
--size 640x480``, scene ``INDEX``): the frame, then the model's mask over it, with branch pixels
found in green, missed in red and background marked as branch in blue. Everything shown is
generated, so the figure carries no third-party image.

Run ``python scripts/model_card_figure.py [--model M.onnx] [--scenes 0,2,22] [-o FILE]`` (needs
the training package for the scene generator; a few seconds).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from branchfilter import Pipeline
from branchseg.data.synthetic import SceneConfig, generate

#: Colours (RGB) of found branch, missed branch and false branch pixels.
FOUND, MISSED, FALSE = (60, 220, 60), (240, 40, 40), (50, 120, 255)


def errors(rgb: NDArray[np.uint8], truth: NDArray[np.uint8], pred: NDArray[np.bool_]) -> NDArray:
    """``rgb`` darkened, with found, missed and false branch pixels painted over it."""
    out = (rgb * 0.45).astype(np.uint8)
    branch = truth == 1
    for where, colour in (
        (branch & pred, FOUND),
        (branch & ~pred, MISSED),
        ((truth == 0) & pred, FALSE),
    ):
        out[where] = colour
    return out


def figure(model: Path | None, scenes: list[int], width: int) -> NDArray[np.uint8]:
    """Rows of (frame, errors) for the held-out ``scenes``, each panel ``width`` pixels wide."""
    # At the network's own resolution, as `branchseg eval` measures the card's metrics.
    pipeline = Pipeline(model, input_scale=1.0)
    config = SceneConfig(width=640, height=480)
    rows = []
    for index in scenes:
        rgb, truth = generate(3, index, "heldout", config)
        pred = pipeline.segment(rgb)
        panels = [rgb, errors(rgb, truth, pred)]
        height = round(rgb.shape[0] * width / rgb.shape[1])
        small = [cv2.resize(p, (width, height), interpolation=cv2.INTER_AREA) for p in panels]
        rows.append(np.concatenate([small[0], np.full((height, 4, 3), 255, np.uint8), small[1]], 1))
    gap = np.full((4, rows[0].shape[1], 3), 255, np.uint8)
    return np.concatenate([part for row in rows for part in (row, gap)][:-1], 0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, help="ONNX model (default: the shipped one)")
    parser.add_argument("--scenes", default="0,2,22", help="held-out scene indices")
    parser.add_argument("--width", type=int, default=400, help="panel width in pixels")
    parser.add_argument("-o", "--out", type=Path, default=Path("docs/model_errors.jpg"))
    args = parser.parse_args(argv)
    image = figure(args.model, [int(s) for s in args.scenes.split(",")], args.width)
    cv2.imwrite(
        str(args.out), cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 88]
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
