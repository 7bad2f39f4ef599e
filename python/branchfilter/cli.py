"""The ``branchfilter`` command: filter a mask image and write every layer, or run the demo.

``branchfilter filter MASK`` writes ``mask_clean.png``, ``skeleton.png``, ``mask_filtered.png``
(0/255), ``overlay.png`` (:func:`branchfilter.overlay.render_overlay`), ``branches.json`` (the
branch graph, :meth:`branchfilter.FilterResult.branches`) and ``stats.json``;
``branchfilter demo`` does the same on the shipped sample mask. ``branchfilter run INPUT`` runs
the whole pipeline (:class:`branchfilter.Pipeline`: the network, then the filter) on RGB images
or a video; ``branchfilter batch INPUT...`` (:mod:`branchfilter.batch`) runs it over many files,
resumably, in this process or on Ray. User errors (a missing or unreadable file, a parameter out
of range, an unwritable folder, a model that is not in the format) print one line and exit
with 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading
import time
import warnings
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, fields, replace
from itertools import count
from pathlib import Path
from typing import Any, TextIO

import cv2
import numpy as np
from numpy.typing import NDArray

from . import __version__
from ._api import filter_mask
from ._contract import LAYER_NAMES, PARAM_CHOICES, PARAM_HELP, PRESETS
from ._types import FilterParams, FilterResult
from .data import sample_mask_path
from .errors import BranchfilterValueError
from .io import (
    IMAGE_SUFFIXES,
    VIDEO_SUFFIXES,
    VideoReader,
    image_files,
    open_video_writer,
    partial_path,
    read_image,
    read_mask,
    write_bytes_atomically,
    write_png,
)
from .overlay import render_overlay
from .pipeline import (
    DEFAULT_INPUT_SCALE,
    PRECISIONS,
    PROVIDERS,
    InputScale,
    Pipeline,
    PipelineResult,
    library_versions,
    overlay_on_image,
)
from .temporal import TemporalParams

__all__ = [
    "OUTPUT_FILES",
    "RUN_FRAME_FILES",
    "build_parser",
    "input_scale_arg",
    "main",
    "run_command",
    "run_filter",
    "write_outputs",
]

PROG = "branchfilter"
#: What ``filter`` and ``demo`` write into the output folder, in this order.
OUTPUT_FILES = (
    "mask_clean.png",
    "skeleton.png",
    "mask_filtered.png",
    "overlay.png",
    "branches.json",
    "stats.json",
)
#: The filter layers ``filter`` and ``demo`` compute: every image layer and the junction points.
FILTER_LAYERS = (*LAYER_NAMES, "junction_points")
#: The statistics printed after a run (all of them are in stats.json).
SUMMARY_STATS = (
    "skeleton_length",
    "refined_length",
    "safe_ratio",
    "junction_count",
    "overlap_columns",
)


def _threads(text: str) -> int:
    """argparse type of ``--threads``: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def input_scale_arg(text: str) -> InputScale:
    """argparse type of ``--input-scale``: one factor (``1.5``) or several, comma-separated
    (``1.25,2``); :class:`~branchfilter.Pipeline` checks their range."""
    try:
        scales = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a factor or several, comma-separated, like 1.5 or 1.25,2; got {text!r}"
        ) from None
    return scales[0] if len(scales) == 1 else scales


def _add_output_option(parser: argparse.ArgumentParser, default: str) -> None:
    parser.add_argument(
        "-o",
        "--outdir",
        type=Path,
        metavar="OUTDIR",
        help=f"folder for the output files, created if needed (default: {default})",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``branchfilter`` command and its subcommands."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Topology-guided structural filtering of tree-branch segmentation masks.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    filter_parser = commands.add_parser(
        "filter",
        help="filter a mask image and write its layers, an overlay and stats.json",
        description=(
            "Filter a binary mask image (any non-zero colour is foreground; for images with "
            "alpha, transparent pixels are background) and write mask_clean.png, skeleton.png, "
            "mask_filtered.png, overlay.png, branches.json (the branch graph) and stats.json "
            "(statistics, parameters and the junction points, [row, col])."
        ),
    )
    filter_parser.add_argument("mask", type=Path, metavar="MASK", help="the mask image file")
    _add_output_option(filter_parser, "branchfilter-out/<MASK stem>")
    run_parser = _add_run_parser(commands)
    for command_parser in (filter_parser, run_parser):
        add_filter_options(command_parser)
        command_parser.add_argument(
            "--number-branches",
            action="store_true",
            help="write each branch's row number in the branch graph onto the overlay",
        )
    filter_parser.add_argument(
        "--threads",
        type=_threads,
        metavar="N",
        help="worker threads (the result does not depend on it); default: "
        "$BRANCHFILTER_NUM_THREADS, else every available core",
    )
    run_parser.add_argument(
        "--threads",
        type=_threads,
        metavar="N",
        help="cores for the network and then the filter (they run one after the other); "
        "default: $BRANCHFILTER_NUM_THREADS, else every available core",
    )

    demo_parser = commands.add_parser(
        "demo",
        help="filter the shipped sample mask with the default parameters",
        description="Run 'filter' with the default parameters on the sample mask shipped with "
        "branchfilter, then look at the overlay it writes.",
    )
    _add_output_option(demo_parser, "branchfilter-demo")
    # The demo runs with the default parameters: give it the attributes that filter's options set.
    demo_parser.set_defaults(
        threads=None, preset=None, number_branches=False, **dict.fromkeys(PARAM_HELP)
    )
    from .batch import add_batch_parser  # batch builds on this module

    add_batch_parser(commands)
    return parser


def add_filter_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--preset`` and one option per filter parameter (``filter``, ``run``, ``batch``)."""
    parser.add_argument(
        "--preset",
        choices=tuple(PRESETS),
        default=None,
        help="named parameter set that the options below override; 'paper' is the paper's "
        "filter exactly (default: default, medial clearance)",
    )
    for field in fields(FilterParams):
        # String parameters (overlap_rule, junction_source) are choices; the rest integers.
        # None: not given, so the preset's value (or the default) holds.
        choices = PARAM_CHOICES.get(field.name)
        parser.add_argument(
            "--" + field.name.replace("_", "-"),
            dest=field.name,
            type=str if choices else int,
            choices=choices,
            default=None,
            metavar="{" + ",".join(choices) + "}" if choices else "N",
            # argparse formats help with %: the contract's help is plain text.
            help=f"{PARAM_HELP[field.name].replace('%', '%%')} (default: {field.default})",
        )


def run_filter(
    mask_path: Path,
    outdir: Path,
    params: FilterParams,
    *,
    threads: int | None = None,
    number_branches: bool = False,
) -> tuple[FilterResult, list[Path]]:
    """Read ``mask_path``, filter it with ``params`` and write the outputs into ``outdir``.

    ``number_branches`` writes each branch's row number onto the overlay.

    Returns
    -------
    result : FilterResult
        The filter's layers and statistics.
    written : list of Path
        The files written, in the order of :data:`OUTPUT_FILES`.

    Raises
    ------
    OSError
        A missing or unreadable input, or an output folder that cannot be created or written.
    ValueError
        An input that is not an image.
    """
    mask = read_mask(mask_path)
    try:
        outdir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"cannot create the output folder {outdir}: {exc.strerror or exc}") from exc
    options: dict[str, Any] = params.as_dict()  # Any: checked already, and no preset among them
    result = filter_mask(mask, layers=FILTER_LAYERS, threads=threads, **options)
    return result, write_outputs(result, mask_path, outdir, number_branches=number_branches)


def _junctions(result: FilterResult) -> list[list[int]]:
    """The junction points ``[row, col]`` for the JSON records (the layer must be asked for)."""
    points = result.junction_points
    if points is None:
        raise BranchfilterValueError("the result has no junction_points: ask for that layer")
    rows: list[list[int]] = points.tolist()
    return rows


def _as_png(layer: NDArray[np.bool_]) -> NDArray[np.uint8]:
    """A bool layer as a 0/255 grey image, so that viewers show it."""
    return layer.astype(np.uint8) * np.uint8(255)


def write_outputs(
    result: FilterResult, source: Path, outdir: Path, *, number_branches: bool = False
) -> list[Path]:
    """Write the files of :data:`OUTPUT_FILES` for ``result`` (read from ``source``) to ``outdir``.

    Raises
    ------
    OSError
        If a file cannot be written.
    """
    branches = result.branches()
    images = {
        "mask_clean.png": _as_png(result.layer("mask_clean")),
        "skeleton.png": _as_png(result.layer("skeleton")),
        "mask_filtered.png": _as_png(result.layer("mask_filtered")),
        "overlay.png": render_overlay(result, branches=branches if number_branches else None),
    }
    for name, image in images.items():
        write_png(outdir / name, image)
    _write_json(outdir / "branches.json", branches.to_json())
    report = {
        "input": str(source),
        "branchfilter_version": __version__,
        "params": result.params.as_dict(),
        "stats": result.stats,
        "junctions": _junctions(result),
        "shape": list(result.layer("mask_clean").shape),
    }
    stats_path = outdir / "stats.json"
    try:
        stats_path.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise OSError(f"cannot write {stats_path}: {exc.strerror or exc}") from exc
    return [outdir / name for name in OUTPUT_FILES]


def _summary(result: FilterResult, outdir: Path, written: list[Path]) -> str:
    names = ", ".join(path.name for path in written)
    stats = " ".join(
        f"{name}={result.stats[name]:.3f}"
        if name == "safe_ratio"
        else f"{name}={result.stats[name]}"
        for name in SUMMARY_STATS
    )
    return f"wrote {len(written)} files to {outdir}: {names}\n{stats}"


def main(argv: list[str] | None = None) -> int:
    """Run the ``branchfilter`` command line.

    Parameters
    ----------
    argv : list of str, optional
        The arguments after the program name; default ``sys.argv[1:]``.

    Returns
    -------
    int
        0 on success, 2 for a usage error, a bad parameter or a file that cannot be read or
        written (reported as one ``branchfilter: error: ...`` line on stderr).

    Raises
    ------
    SystemExit
        As argparse does: code 0 after ``--help`` or ``--version``, 2 for a usage error.
    """
    args = build_parser().parse_args(argv)
    if args.command == "run":
        return run_command(args)
    if args.command == "batch":
        from .batch import batch_command

        return batch_command(args)
    demo = args.command == "demo"
    try:
        params = _filter_params(args)
        mask_path = sample_mask_path() if demo else args.mask
        default_outdir = (
            Path("branchfilter-demo") if demo else Path("branchfilter-out") / mask_path.stem
        )
        outdir = args.outdir or default_outdir
        result, written = run_filter(
            mask_path, outdir, params, threads=args.threads, number_branches=args.number_branches
        )
    except (OSError, ValueError) as exc:
        # Expected failures get one line, as argparse reports usage errors; bugs keep a traceback.
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    print(_summary(result, outdir, written))
    if demo:
        print("legend: yellow kept, red removed, green refined skeleton, pink circles junctions")
        print(f"look at the overlay: {outdir / 'overlay.png'}")
    return 0


def _filter_params(args: argparse.Namespace) -> FilterParams:
    """The filter parameters of the parsed options (``filter`` and ``run``): the preset's, then
    the options given."""
    given = {f.name: getattr(args, f.name) for f in fields(FilterParams)}
    return FilterParams.from_preset(
        args.preset, **{k: v for k, v in given.items() if v is not None}
    )


# --- branchfilter run: RGB frames through the network and the filter --------------------------

#: The filter layers ``run`` writes or draws (the overlay needs all but the branch graph's,
#: which adds the skeleton).
RUN_LAYERS = ("mask_clean", "skeleton_refined", "junction_points", "mask_filtered", "branches")
#: What ``run`` writes per frame, after the frame's name.
RUN_FRAME_FILES = ("_mask.png", "_filtered.png", "_overlay.png", "_branches.json", ".json")
#: Frame rate of the annotated video when the source declares none.
FALLBACK_FPS = 30.0
#: Exit code after Ctrl-C, as shells report SIGINT.
EXIT_INTERRUPTED = 130


def _add_run_parser(commands: Any) -> argparse.ArgumentParser:
    """The ``run`` subcommand's parser, without the filter and thread options added later."""
    run_parser: argparse.ArgumentParser = commands.add_parser(
        "run",
        help="segment RGB images or a video with the model, filter the masks, write overlays",
        description=(
            "Run the segmentation network (ONNX Runtime) and the filter on an image, a folder "
            "of images or a video file. Per frame it writes NAME_mask.png (the network's branch "
            "mask), NAME_filtered.png (the filtered mask), NAME_overlay.png, NAME_branches.json "
            "(the branch graph) and NAME.json (statistics, the junction points as [row, col], "
            "parameters, model hash, versions, "
            "timings; for a video the frame's health record); for a video also "
            "STEM_overlay.mp4 at the source frame rate; run.json sums the run up. A file that "
            "cannot be read is reported and skipped, and the exit code is then 2; Ctrl-C stops "
            "after the current frame and keeps what was written (exit code 130)."
        ),
    )
    run_parser.add_argument(
        "input",
        type=Path,
        metavar="INPUT",
        help="an image file (8/16-bit, grey, RGB or RGBA), a folder of images or a video file "
        f"({', '.join(sorted(VIDEO_SUFFIXES))})",
    )
    _add_output_option(run_parser, "branchfilter-run/<INPUT stem>")
    add_model_options(run_parser)
    return run_parser


def add_model_options(parser: argparse.ArgumentParser) -> None:
    """Add the options that choose the model and how it runs (``run``, ``batch``)."""
    parser.add_argument(
        "--model",
        type=Path,
        metavar="PATH",
        help="ONNX model in the format of docs/model-format.md (branchseg export); default: "
        "the model shipped with branchfilter",
    )
    parser.add_argument(
        "--provider",
        choices=("auto", *PROVIDERS),
        default="auto",
        help="ONNX Runtime execution provider: auto takes TensorRT (FP16), then CUDA, then "
        "the CPU, as far as this ONNX Runtime offers them (default: %(default)s)",
    )
    parser.add_argument(
        "--trt-cache",
        type=Path,
        metavar="DIR",
        help="folder for TensorRT engines, built on the first run at each input size "
        "(default: $XDG_CACHE_HOME/branchfilter/tensorrt)",
    )
    parser.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="fp32",
        help="int8 runs the model's INT8 form beside it (<stem>.int8.onnx, from branchseg "
        "quantize), for CPU throughput (default: %(default)s)",
    )
    parser.add_argument(
        "--input-scale",
        type=input_scale_arg,
        default=DEFAULT_INPUT_SCALE,
        metavar="FACTOR[,FACTOR...]",
        help="the network sees each frame resized by this factor, 0.25..4: larger finds "
        "thinner and closer branches, at a cost that grows with its square; 1 is the model's "
        "native resolution. Several factors average the network's logits at each: more "
        "safe branch kept, at the sum of their costs (default: %(default)g, "
        "docs/e2e-quality.md)",
    )
    parser.add_argument(
        "--mirror",
        action="store_true",
        help="also run the network on each frame mirrored left to right and average its "
        "logits in (test-time augmentation, twice the network's work)",
    )
    parser.add_argument(
        "--no-temporal",
        dest="temporal",
        action="store_false",
        help="filter every frame of a video on its own; by default a video's stable mask is "
        "decided from the current frame and the recent past, with a health record per frame "
        "(docs/temporal.md). Images are always filtered one by one",
    )
    defaults = TemporalParams()
    for name, metavar, text in (
        (
            "mask_relief",
            "LOGITS",
            "a video's network mask gets hysteresis: a pixel that was branch in the previous "
            "frame stays branch while its branch logit is within this of the best other "
            "class's (default: %(default)g, off: it flickers less, but can join branches that "
            "run close together, which then leak; docs/temporal.md)",
        ),
        (
            "mask_smoothing",
            "WEIGHT",
            "a video's network mask follows a running mean of the branch margin where the "
            "frame is unsure, with this weight on the past (0..0.95; default: %(default)g, "
            "off, for the same reason; not with --mask-relief; docs/temporal.md)",
        ),
    ):
        parser.add_argument(
            "--" + name.replace("_", "-"),
            type=float,
            default=getattr(defaults, name),
            metavar=metavar,
            help=text,
        )


def run_command(args: argparse.Namespace) -> int:
    """Carry out ``branchfilter run`` for the parsed ``args``; returns the exit code."""
    # FFmpeg would print its own decoder errors for a damaged video; ours is one line.
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET
    try:
        # Any: the parameters are checked by FilterParams, and none is a Pipeline keyword.
        filter_options: dict[str, Any] = _filter_params(args).as_dict()
        # Checked for any input.
        temporal = TemporalParams(mask_relief=args.mask_relief, mask_smoothing=args.mask_smoothing)
        frames, kind = _frame_source(args.input)
        # Provider fallbacks come as warnings: one line each, as the errors.
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            pipeline = Pipeline(
                args.model,
                provider=args.provider,
                threads=args.threads,
                layers=RUN_LAYERS,
                trt_cache_dir=args.trt_cache,
                precision=args.precision,
                input_scale=args.input_scale,
                mirror=args.mirror,
                temporal=temporal if kind == "video" and args.temporal else False,
                **filter_options,
            )
        for warning in caught:
            print(f"{PROG}: warning: {warning.message}", file=sys.stderr)
    except (OSError, ValueError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    outdir = args.outdir or Path("branchfilter-run") / args.input.stem
    outputs = _RunOutputs(pipeline, args.input, kind, outdir, args.number_branches)
    return _run_frames(pipeline, frames, outputs, _Progress(frames.total, sys.stderr))


#: One frame of an input: name, source file, index in a video, the image or the error reading
#: it, and the milliseconds reading took.
_Frame = tuple[str, Path, int | None, NDArray[np.uint8] | Exception, float]


@dataclass
class _Frames:
    """The frames of an input, their number (None: unknown) and frame rate (videos)."""

    items: Iterator[_Frame]
    total: int | None
    fps: float | None = None


def _frame_source(path: Path) -> tuple[_Frames, str]:
    """The frames of ``path`` and its kind ("image", "folder" or "video").

    Raises
    ------
    OSError, ValueError
        A missing input, an empty folder, a video OpenCV cannot open.
    """
    if path.is_dir():
        images = image_files(path)
        if not images:
            suffixes = ", ".join(sorted(IMAGE_SUFFIXES))
            raise BranchfilterValueError(f"{path} holds no image files ({suffixes})")
        return _Frames(_read_images(images), len(images)), "folder"
    if not path.exists():
        raise FileNotFoundError(f"no such file or folder: {path}")
    if path.suffix.lower() in VIDEO_SUFFIXES:
        video = VideoReader(path)
        return _Frames(_read_video(video), video.frame_count, video.fps), "video"
    # A single image is read now, so that a bad one is an error before anything is written.
    start = time.perf_counter()
    image = read_image(path)
    read_ms = (time.perf_counter() - start) * 1e3
    return _Frames(iter([(path.stem, path, None, image, read_ms)]), 1), "image"


def _read_images(paths: list[Path]) -> Iterator[_Frame]:
    stems = Counter(p.stem for p in paths)
    for path in paths:
        # a.png and a.jpg would write the same files: such names keep their suffix.
        name = path.stem if stems[path.stem] == 1 else path.name.replace(".", "_")
        start = time.perf_counter()
        try:
            image: NDArray[np.uint8] | Exception = read_image(path)
        except (OSError, ValueError) as exc:
            image = exc
        yield name, path, None, image, (time.perf_counter() - start) * 1e3


def _read_video(video: VideoReader) -> Iterator[_Frame]:
    with video:
        frames = iter(video)
        for index in count():
            start = time.perf_counter()
            try:
                image: NDArray[np.uint8] | Exception = next(frames)
            except StopIteration:
                return
            except ValueError as exc:  # truncated: every decodable frame came before
                image = exc
            read_ms = (time.perf_counter() - start) * 1e3
            yield f"frame_{index:06d}", video.path, index, image, read_ms
            if isinstance(image, Exception):
                return


class _RunOutputs:
    """Writes the files of one ``run``: per frame, the annotated video, run.json."""

    def __init__(
        self,
        pipeline: Pipeline,
        source: Path,
        kind: str,
        outdir: Path,
        number_branches: bool = False,
    ) -> None:
        self.pipeline, self.source, self.kind, self.outdir = pipeline, source, kind, outdir
        self.number_branches = number_branches
        self.frames = 0
        self.last_overlay: Path | None = None
        self.video_path: Path | None = None
        self.video_fps: float | None = None
        self._video: cv2.VideoWriter | None = None
        self._totals: Counter[str] = Counter()
        self._common = {
            "params": pipeline.params.as_dict(),
            "model": pipeline.model.as_dict(),
            "providers": pipeline.providers,
            "threads": pipeline.threads,
            "input_scale": pipeline.input_scale,
            "mirror": pipeline.mirror,
            "temporal": None if pipeline.temporal is None else pipeline.temporal.params.as_dict(),
            "versions": library_versions(),
        }
        self.degraded = 0

    def _start(self) -> None:
        try:
            self.outdir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OSError(
                f"cannot create the output folder {self.outdir}: {exc.strerror or exc}"
            ) from exc

    def write(
        self,
        name: str,
        source: Path,
        index: int | None,
        image: NDArray[np.uint8],
        out: PipelineResult,
        timings: dict[str, float],
        fps: float | None,
    ) -> dict[str, Any]:
        """Write the frame's files (and append it to the video); ``timings`` gets ``write``.

        Returns the frame's record, what ``NAME.json`` holds."""
        if self.frames == 0:
            self._start()
        start = time.perf_counter()
        shown = out.filtered
        if out.temporal is not None:
            shown = replace(shown, mask_filtered=out.mask_filtered)
        branches = out.branches()
        overlay = overlay_on_image(
            image, shown, branches=branches if self.number_branches else None
        )
        files = [self.outdir / (name + suffix) for suffix in RUN_FRAME_FILES]
        write_png(files[0], _as_png(out.mask))
        write_png(files[1], _as_png(out.mask_filtered))
        write_png(files[2], overlay)
        _write_json(files[3], branches.to_json())
        if self.kind == "video":
            self._append_video(overlay, fps)
        timings["write"] = (time.perf_counter() - start) * 1e3
        mask_pixels = int(np.count_nonzero(out.mask))
        record = {
            "input": str(source),
            **({} if index is None else {"frame": index}),
            "shape": list(out.mask.shape),
            "stats": {
                "mask_pixels": mask_pixels,
                "mask_ratio": mask_pixels / out.mask.size,
                **out.filtered.stats,
            },
            "junctions": _junctions(out.filtered),
            "timings_ms": {**timings, "filter_stages": out.filtered.timings},
            **({} if out.health is None else {"health": out.health.as_dict()}),
            **self._common,
        }
        _write_json(files[4], record)
        self.degraded += int(out.health is not None and out.health.degraded)
        self.frames += 1
        self.last_overlay = files[2]
        self._totals.update(timings)
        return record

    def _append_video(self, overlay: NDArray[np.uint8], fps: float | None) -> None:
        # MPEG-4 frames have even sides: pad odd ones by a black row or column, losing nothing.
        height, width = overlay.shape[:2]
        if height % 2 or width % 2:
            overlay = np.pad(overlay, ((0, height % 2), (0, width % 2), (0, 0)))
        if self._video is None:
            self.video_fps = fps or FALLBACK_FPS
            self.video_path = self.outdir / f"{self.source.stem}_overlay.mp4"
            size = (overlay.shape[1], overlay.shape[0])
            # Written beside its name and renamed when finished, as every output.
            self._video = open_video_writer(partial_path(self.video_path), self.video_fps, size)
        self._video.write(overlay)

    def close(self, failed: list[dict[str, str]], interrupted: bool, elapsed: float) -> None:
        """Finish the video and write run.json (when a frame was written)."""
        if self._video is not None and self.video_path is not None:
            self._video.release()
            self._video = None
            os.replace(partial_path(self.video_path), self.video_path)
        if self.frames == 0:
            return
        summary = {
            "input": str(self.source),
            "kind": self.kind,
            "frames": self.frames,
            "failed": failed,
            "interrupted": interrupted,
            "video": None if self.video_path is None else str(self.video_path),
            "video_fps": self.video_fps,
            "elapsed_s": elapsed,
            "frames_per_second": self.frames / elapsed if elapsed > 0 else None,
            "degraded_frames": self.degraded if self.pipeline.temporal is not None else None,
            "mean_timings_ms": {k: v / self.frames for k, v in self._totals.items()},
            **self._common,
        }
        _write_json(self.outdir / "run.json", summary)

    def mean(self, key: str) -> float:
        return self._totals[key] / max(self.frames, 1)


def _write_json(path: Path, record: dict[str, Any]) -> None:
    write_bytes_atomically(path, (json.dumps(record, indent=2) + "\n").encode())


def _run_frames(
    pipeline: Pipeline, frames: _Frames, outputs: _RunOutputs, progress: _Progress
) -> int:
    """The frame loop of ``run``: bad inputs are reported and skipped, Ctrl-C stops cleanly."""
    failed: list[dict[str, str]] = []
    interrupted = False
    start = time.perf_counter()
    try:
        with _StopOnCtrlC() as ctrl_c:
            for name, source, index, image, read_ms in frames.items:
                if isinstance(image, Exception):
                    failed.append({"input": str(source), "error": str(image)})
                    skipped = " (skipped)" if index is None else ""
                    progress.message(f"{PROG}: error: {image}{skipped}")
                    continue
                out = pipeline(image)
                timings = {"read": read_ms, **out.timings}
                outputs.write(name, source, index, image, out, timings, frames.fps)
                progress.update(outputs.frames + len(failed))
                if ctrl_c.pressed:
                    raise KeyboardInterrupt
    except KeyboardInterrupt:
        interrupted = True
    except (OSError, ValueError, RuntimeError) as exc:
        # A model that misbehaves, ONNX Runtime failing, an output that cannot be written:
        # nothing later would go better. Keep what was written and stop.
        failed.append({"input": str(outputs.source), "error": str(exc)})
        progress.message(f"{PROG}: error: {exc}")
    finally:
        progress.close()
        outputs.close(failed, interrupted, time.perf_counter() - start)
    print(_run_summary(outputs, failed, time.perf_counter() - start))
    if interrupted:
        print(f"{PROG}: interrupted; kept what was written in {outputs.outdir}", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 2 if failed else 0


class _StopOnCtrlC:
    """Ctrl-C finishes the frame at hand: the first press only sets :attr:`pressed`.

    A second press interrupts at once. Off the main thread, where Python delivers no signals,
    it does nothing.
    """

    def __init__(self) -> None:
        self.pressed = False
        self._previous: Any = None

    def _handle(self, signum: int, frame: object) -> None:
        if self.pressed:
            raise KeyboardInterrupt
        self.pressed = True

    def __enter__(self) -> _StopOnCtrlC:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc_info: object) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


def _run_summary(outputs: _RunOutputs, failed: list[dict[str, str]], elapsed: float) -> str:
    if outputs.frames == 0:
        return f"no frame written ({len(failed)} failed)"
    rate = outputs.frames / elapsed if elapsed > 0 else float("nan")
    files = [f"NAME{suffix}" for suffix in RUN_FRAME_FILES]
    if outputs.video_path is not None:
        files.append(outputs.video_path.name)
    lines = [
        f"wrote {outputs.frames} frame{'s' * (outputs.frames != 1)} to {outputs.outdir}"
        + (f" ({len(failed)} failed)" if failed else "")
        + f": {', '.join(files)} and run.json (NAME: the frame's name)",
        f"per frame: segment {outputs.mean('segment'):.1f} ms, filter "
        f"{outputs.mean('filter'):.1f} ms, {rate:.2f} frames/s with reading and writing "
        f"({', '.join(outputs.pipeline.providers)}, {outputs.pipeline.threads} threads)",
        "legend: yellow kept, red removed, green refined skeleton, pink circles junctions",
    ]
    if outputs.pipeline.temporal is not None:
        lines.insert(
            2,
            f"temporal: {outputs.mean('temporal'):.1f} ms per frame; {outputs.degraded} "
            f'degraded frame{"s" * (outputs.degraded != 1)} ("health" in NAME.json)',
        )
    if outputs.video_path is not None:
        lines.append(f"look at the video: {outputs.video_path}")
    elif outputs.last_overlay is not None:
        lines.append(f"look at the overlay: {outputs.last_overlay}")
    return "\n".join(lines)


class _Progress:
    """Progress with frames per second and ETA on stderr: a line redrawn in place on a
    terminal, else (a log, a pipe) a plain line every ``log_interval`` seconds."""

    def __init__(
        self,
        total: int | None,
        stream: TextIO,
        *,
        interval: float = 0.2,
        log_interval: float = 5.0,
    ) -> None:
        self.total, self.stream = total, stream
        self.tty = stream.isatty()
        self.interval = interval if self.tty else log_interval
        self._start = self._shown = time.perf_counter()
        self._drawn = False
        self._done = 0

    def update(self, done: int) -> None:
        """``done`` frames are finished; redraw at most every ``interval`` seconds."""
        self._done = done
        now = time.perf_counter()
        if now - self._shown >= self.interval or (self.tty and done == self.total):
            self._shown = now
            self._draw(now)

    def _draw(self, now: float) -> None:
        elapsed = now - self._start
        rate = self._done / elapsed if elapsed > 0 else 0.0
        if self.total:
            width = 24
            filled = min(width, width * self._done // self.total)
            left = (self.total - self._done) / rate if rate > 0 else float("nan")
            eta = f"{int(left) // 60}:{int(left) % 60:02d}" if math.isfinite(left) else "?"
            text = (
                f"[{'#' * filled}{'.' * (width - filled)}] {self._done}/{self.total} frames "
                f"{rate:.2f} fps ETA {eta}"
            )
        else:
            text = f"{self._done} frames {rate:.2f} fps"
        self.stream.write(f"\r\x1b[K{text}" if self.tty else f"{PROG}: {text}\n")
        self.stream.flush()
        self._drawn = self.tty

    def message(self, line: str) -> None:
        """Print ``line`` on its own line (above the progress line, which is redrawn)."""
        if self._drawn:
            self.stream.write("\r\x1b[K")
        print(line, file=self.stream, flush=True)
        if self._drawn:
            self._draw(time.perf_counter())

    def close(self) -> None:
        """End the progress line."""
        if self._drawn:
            self._draw(time.perf_counter())
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False
