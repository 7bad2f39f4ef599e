"""Segmentation recall on real photographs: the cherry-val set, for any ONNX model.

cherry-val holds 160 labelled crops of dormant cherry trees in an orchard (AgriVision-Cherry,
Kefalas et al., 2025). Only the front tree is labelled, so precision means nothing there; the
measures are recall of what is labelled, and how much of the frame a model marks:

* **trunk recall**: labelled trunk pixels the model marks as branch (the trunk is a filled
  outline);
* **branch / shoot centre-line recall**: pixels of the skeleton of the thick-branch and the
  shoot labels (drawn as polylines of one fixed width, so only their centre lines are true)
  with a marked pixel within ``--tolerance`` px (3);
* **marked**: the share of each frame marked as branch, averaged over the frames (and its
  largest value);
* **after the filter**: the branch and shoot centre-line recall of the default filter's
  ``mask_filtered`` (``branchfilter.filter_mask`` of the model's mask, every parameter at its
  default but ``--clearance``), and the share of the network's skeleton the filter keeps as
  refined skeleton: what a drone is told is safe, of what is labelled. Only the front tree is
  labelled, so nothing says which of it is truly safe;
* **the labels themselves**: the same filter on the labelled mask as drawn (trunk, branch and
  shoot together), in place of a model's: what perfect segmentation of the front tree would be
  told is safe. With the trees behind unlabelled, it has fewer neighbours than the photo shows,
  so it is an upper bound on what a model's mask should keep there.

Counts are pooled over all frames. The set carries no licence, so the contact sheet (photo |
each model's mask) goes to ``--out`` (default ``bench-results/real``, git-ignored), never into
the repository's docs.

Run ``python benches/real.py [--model A.onnx --model B.onnx]`` (default: the shipped model);
the set is found at ``$BRANCHFILTER_CHERRY_VAL`` or next to the repository's parent folder, and
the script skips (exit 0) when it is absent. The data is for validation only: never train or
tune a number on it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

import branchfilter as bf
from branchfilter import Pipeline
from branchfilter.cli import input_scale_arg
from branchfilter.pipeline import (
    DEFAULT_INPUT_SCALE,
    default_model_path,
    read_model_info,
    scale_text,
)

#: Label colours of the cherry-val masks (RGB).
CLASSES: dict[str, tuple[int, int, int]] = {
    "trunk": (128, 0, 0),
    "branch": (0, 128, 0),
    "shoot": (0, 0, 128),
}
REPO = Path(__file__).resolve().parents[1]


def default_data() -> Path:
    """``$BRANCHFILTER_CHERRY_VAL``, else the set in the folder beside the repository."""
    env = os.environ.get("BRANCHFILTER_CHERRY_VAL")
    if env:
        return Path(env)
    return REPO.parent.joinpath("shared", "data", "cherry-val")


#: The classes drawn as centre lines, whose recall the filter's output is also measured by.
LINES = ("branch", "shoot")


def near_marked(pred: NDArray[np.bool_], tol: float) -> NDArray[np.bool_]:
    """Pixels within ``tol`` px (Euclidean) of a marked pixel of ``pred``."""
    distance = cv2.distanceTransform((~pred).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return distance <= tol


def share(part: int, whole: int) -> float:
    """``part / whole``, 0 for an empty whole."""
    return part / whole if whole else 0.0


@dataclass
class Tally:
    """Pooled counts of one model over the set, and of the default filter on its masks."""

    hits: dict[str, int] = field(default_factory=lambda: dict.fromkeys(CLASSES, 0))
    totals: dict[str, int] = field(default_factory=lambda: dict.fromkeys(CLASSES, 0))
    marked: list[float] = field(default_factory=list)
    seconds: float = 0.0
    kept: dict[str, int] = field(default_factory=lambda: dict.fromkeys(LINES, 0))
    refined: int = 0
    skeleton: int = 0

    def add(
        self, pred: NDArray[np.bool_], targets: dict[str, NDArray[np.bool_]], tol: float
    ) -> None:
        near = near_marked(pred, tol)
        for name, target in targets.items():
            hit = pred & target if name == "trunk" else target & near
            self.hits[name] += int(hit.sum())
            self.totals[name] += int(target.sum())
        self.marked.append(float(pred.mean()))

    def add_filtered(
        self, result: bf.FilterResult, targets: dict[str, NDArray[np.bool_]], tol: float
    ) -> None:
        """The default filter's result on the mask :meth:`add` counted."""
        near = near_marked(result.mask_filtered, tol)
        for name in LINES:
            self.kept[name] += int((targets[name] & near).sum())
        self.refined += int(result.stats["refined_length"])
        self.skeleton += int(result.stats["skeleton_length"])

    def summary(self) -> dict[str, float]:
        out = {f"{name}_recall": share(self.hits[name], self.totals[name]) for name in CLASSES}
        out["mean_recall"] = sum(out.values()) / len(CLASSES)
        out["marked_mean"] = float(np.mean(self.marked)) if self.marked else 0.0
        out["marked_max"] = float(np.max(self.marked)) if self.marked else 0.0
        out["ms_per_frame"] = 1e3 * self.seconds / max(len(self.marked), 1)
        for name in LINES:
            out[f"filtered_{name}_recall"] = share(self.kept[name], self.totals[name])
        out["refined_share"] = share(self.refined, self.skeleton)
        return out


def read_pair(
    image: Path, mask: Path
) -> tuple[NDArray[np.uint8], dict[str, NDArray[np.bool_]], NDArray[np.bool_]]:
    """The RGB photo; per class, what recall counts (the trunk's pixels, the centre lines of
    the branch and shoot labels); and every labelled pixel as drawn."""
    bgr = cv2.imread(str(image), cv2.IMREAD_COLOR)
    lab = cv2.imread(str(mask), cv2.IMREAD_COLOR)
    if bgr is None or lab is None:
        raise ValueError(f"cannot read {image} or {mask}")
    if bgr.shape != lab.shape:
        raise ValueError(f"{image.name}: photo {bgr.shape} and mask {lab.shape} differ in size")
    rgb_lab = lab[..., ::-1].astype(np.int16)
    labels = {
        # Nearest label colour: tolerant of a stray anti-aliased pixel.
        name: np.abs(rgb_lab - np.array(colour)).sum(axis=2) < 64
        for name, colour in CLASSES.items()
    }
    # Branches and shoots are polylines of one width: only their centre lines are true.
    targets = {name: m if name == "trunk" else bf.skeletonize(m) for name, m in labels.items()}
    drawn = np.logical_or.reduce(list(labels.values()))
    return np.ascontiguousarray(bgr[..., ::-1]), targets, drawn


def tile(rgb: NDArray[np.uint8], pred: NDArray[np.bool_] | None, height: int) -> NDArray[np.uint8]:
    """The photo, or the photo darkened with the marked pixels in yellow, ``height`` px high."""
    out = rgb.copy()
    if pred is not None:
        out = (out * 0.4).astype(np.uint8)
        out[pred] = (0.4 * rgb[pred] + np.array([153, 153, 0])).astype(np.uint8)
    scale = height / rgb.shape[0]
    return cv2.resize(out, (max(1, round(rgb.shape[1] * scale)), height), cv2.INTER_AREA)


def contact_sheet(rows: list[list[NDArray[np.uint8]]], per_line: int) -> NDArray[np.uint8]:
    """Groups of tiles (photo | model 1 | model 2 ...) laid out ``per_line`` groups a line."""
    groups = [np.concatenate(r, axis=1) for r in rows]
    width = max(g.shape[1] for g in groups)
    groups = [
        np.pad(g, ((0, 6), (0, width - g.shape[1] + 6), (0, 0)), constant_values=255)
        for g in groups
    ]
    lines = [
        np.concatenate(
            groups[i : i + per_line]
            + [np.full_like(groups[0], 255)] * (per_line - len(groups[i : i + per_line])),
            axis=1,
        )
        for i in range(0, len(groups), per_line)
    ]
    return np.concatenate(lines, axis=0)


def write_jpeg(path: Path, rgb: NDArray[np.uint8]) -> None:
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])


def table_row(name: str, scale: str, s: dict[str, float]) -> str:
    """One Markdown row of the report: recalls, the share marked, and the filter's."""
    recalls = " | ".join(f"{s[k]:.3f}" for k in ("trunk_recall", "branch_recall", "shoot_recall"))
    return (
        f"| {name} | {scale} | {recalls} | {s['mean_recall']:.3f} "
        f"| {s['marked_mean']:.3f} / {s['marked_max']:.3f} "
        f"| {s['filtered_branch_recall']:.3f} | {s['filtered_shoot_recall']:.3f} "
        f"| {s['refined_share']:.3f} |"
    )


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--model",
        type=Path,
        action="append",
        help="ONNX model (repeatable; default the shipped one)",
    )
    p.add_argument(
        "--input-scale",
        type=input_scale_arg,
        action="append",
        metavar="FACTOR[,FACTOR...]",
        help="the network's input scale, or several comma-separated whose logits are averaged "
        f"(repeatable: every model at each; default the pipeline's, {DEFAULT_INPUT_SCALE:g})",
    )
    p.add_argument("--data", type=Path, default=None, help="cherry-val folder (images/, masks/)")
    p.add_argument(
        "--out",
        type=Path,
        default=REPO / "bench-results" / "real",
        help="where the JSON and the contact sheet go",
    )
    p.add_argument("--tolerance", type=float, default=3.0, help="centre-line tolerance in px (3)")
    p.add_argument(
        "--clearance",
        type=int,
        default=None,
        metavar="D",
        help="the filter's clearance in px (default the filter's own); set it to the free "
        "space the drone needs at these photos' scale",
    )
    p.add_argument("--threads", type=int, default=None, help="ONNX Runtime threads")
    p.add_argument("--limit", type=int, default=None, help="only the first N photos (a quick look)")
    p.add_argument(
        "--sheet", type=int, default=24, help="photos on the contact sheet (24; 0: none)"
    )
    p.add_argument(
        "--look",
        type=Path,
        nargs="+",
        default=[],
        metavar="PHOTO",
        help="also write look_sheet.jpg: these unlabelled photographs (e.g. forests) with each "
        "model's mask, to check by eye that trunks are found and paths and rocks are not",
    )
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    data = args.data or default_data()
    images = sorted((data / "images").glob("*.jpg")) if (data / "images").is_dir() else []
    if not images:
        print(
            f"real.py: no cherry-val photographs at {data}; skipping (set BRANCHFILTER_CHERRY_VAL)"
        )
        return 0
    images = images[: args.limit] if args.limit else images
    runs = [
        (model, scale)
        for model in args.model or [default_model_path()]
        for scale in args.input_scale or [DEFAULT_INPUT_SCALE]
    ]
    pipelines = [Pipeline(m, provider="cpu", threads=args.threads, input_scale=s) for m, s in runs]
    infos = [read_model_info(m) for m, _ in runs]
    tallies = [Tally() for _ in runs]
    labelled = Tally()
    try:
        keep = bf.Filter(
            layers=["mask_filtered"],
            **({} if args.clearance is None else {"clearance": args.clearance}),
        )
    except ValueError as err:
        raise SystemExit(f"real.py: {err}") from None
    step = max(1, len(images) // args.sheet) if args.sheet else 0
    sheet_rows: list[list[NDArray[np.uint8]]] = []
    for k, image in enumerate(images):
        rgb, targets, drawn = read_pair(image, data / "masks" / (image.stem + ".png"))
        labelled.add(drawn, targets, args.tolerance)
        labelled.add_filtered(keep(drawn), targets, args.tolerance)
        preds = []
        for pipe, tally in zip(pipelines, tallies, strict=True):
            start = time.perf_counter()
            pred = pipe.segment(rgb)
            tally.seconds += time.perf_counter() - start
            tally.add(pred, targets, args.tolerance)
            tally.add_filtered(keep(pred), targets, args.tolerance)
            preds.append(pred)
        if step and k % step == 0 and len(sheet_rows) < args.sheet:
            sheet_rows.append([tile(rgb, None, 240)] + [tile(rgb, p, 240) for p in preds])
        print(f"\r{k + 1}/{len(images)} photos", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    clearance = keep.params.clearance
    print(
        f"cherry-val: {len(images)} photos, centre-line tolerance {args.tolerance:g} px, "
        f"filter clearance {clearance} px"
    )
    print(
        "| model (sha256) | input scale | trunk | branch | shoot | mean | marked (mean / max) "
        "| filtered: branch | shoot | refined share of the skeleton |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    results = []
    for info, pipe, tally in zip(infos, pipelines, tallies, strict=True):
        s = tally.summary()
        results.append(
            {"model": str(info.path), "sha256": info.sha256, "input_scale": pipe.input_scale, **s}
        )
        print(table_row(f"{info.path.name} ({info.sha256[:12]})", scale_text(pipe.input_scale), s))
    labels = labelled.summary()
    del labels["ms_per_frame"]
    print(table_row("the labels as drawn", "–", labels))
    args.out.mkdir(parents=True, exist_ok=True)
    report = {
        "photos": len(images),
        "tolerance": args.tolerance,
        "clearance": clearance,
        "models": results,
        "labels": labels,
    }
    (args.out / "real.json").write_text(json.dumps(report, indent=2) + "\n")
    if sheet_rows:
        write_jpeg(
            args.out / "contact_sheet.jpg", contact_sheet(sheet_rows, 2 if len(runs) > 1 else 3)
        )
    if args.look:
        rows = []
        for path in args.look:
            bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if bgr is None:
                raise SystemExit(f"real.py: cannot read {path}")
            scale = 640 / bgr.shape[1]
            rgb = np.ascontiguousarray(cv2.resize(bgr, None, fx=scale, fy=scale)[..., ::-1])
            rows.append(
                [tile(rgb, None, 240)] + [tile(rgb, p.segment(rgb), 240) for p in pipelines]
            )
        write_jpeg(args.out / "look_sheet.jpg", contact_sheet(rows, per_line=1))
        print(f"wrote {args.out / 'look_sheet.jpg'}")
    print(
        f"wrote {args.out / 'real.json'}"
        + (f" and {args.out / 'contact_sheet.jpg'}" if sheet_rows else "")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
