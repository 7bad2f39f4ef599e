"""The ``branchfilter`` command: filter a mask image and write every layer, or run the demo.

``branchfilter filter MASK`` writes ``mask_clean.png``, ``skeleton.png``, ``mask_filtered.png``
(0/255), ``overlay.png`` (:func:`branchfilter.overlay.render_overlay`) and ``stats.json``;
``branchfilter demo`` does the same on the shipped sample mask. User errors (a missing or
unreadable file, a parameter out of range, an unwritable folder) print one line and exit with 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from . import __version__
from ._api import filter_mask
from ._types import FilterParams, FilterResult
from .data import sample_mask_path
from .io import read_mask, write_png
from .overlay import render_overlay

__all__ = ["OUTPUT_FILES", "build_parser", "main", "run_filter", "write_outputs"]

PROG = "branchfilter"
#: What ``filter`` and ``demo`` write into the output folder, in this order.
OUTPUT_FILES = ("mask_clean.png", "skeleton.png", "mask_filtered.png", "overlay.png", "stats.json")
#: The statistics printed after a run (all of them are in stats.json).
SUMMARY_STATS = (
    "skeleton_length",
    "refined_length",
    "safe_ratio",
    "junction_count",
    "overlap_columns",
)

#: Help of each filter option: the meanings of FilterParams' docstring, in command-line words.
PARAM_HELP = {
    "min_area": "stage 2: after the opening, remove 8-connected components of at most N pixels",
    "junction_threshold": (
        "stage 4: a skeleton pixel is a junction when 10 + its number of skeleton neighbours "
        "reaches N, 9..18 (13: at least three neighbours)"
    ),
    "overlap_min_runs": (
        "stage 5: a column crossing at least N separate vertical runs of foreground is an "
        "overlap column"
    ),
    "overlap_radius": "stage 5: also remove N columns on each side of every overlap column",
    "junction_box": "stage 6: side in pixels of the square removed around each junction pixel",
    "min_spur_area": "stage 8: remove spurs, pieces of the safe skeleton of at most N pixels",
}


def _threads(text: str) -> int:
    """argparse type of ``--threads``: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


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
            "mask_filtered.png, overlay.png and stats.json."
        ),
    )
    filter_parser.add_argument("mask", type=Path, metavar="MASK", help="the mask image file")
    _add_output_option(filter_parser, "branchfilter-out/<MASK stem>")
    for field in fields(FilterParams):
        filter_parser.add_argument(
            "--" + field.name.replace("_", "-"),
            dest=field.name,
            type=int,
            default=field.default,
            metavar="N",
            help=f"{PARAM_HELP[field.name]} (default: %(default)s)",
        )
    filter_parser.add_argument(
        "--threads",
        type=_threads,
        metavar="N",
        help="worker threads (the result does not depend on it); default: "
        "$BRANCHFILTER_NUM_THREADS, else every available core",
    )

    demo_parser = commands.add_parser(
        "demo",
        help="filter the shipped sample mask with the default parameters",
        description="Run 'filter' with the default parameters on the sample mask shipped with "
        "branchfilter, then look at the overlay it writes.",
    )
    _add_output_option(demo_parser, "branchfilter-demo")
    # The demo runs with the default parameters: give it the attributes that filter's options set.
    demo_parser.set_defaults(threads=None, **FilterParams().as_dict())
    return parser


def run_filter(
    mask_path: Path, outdir: Path, params: FilterParams, *, threads: int | None = None
) -> tuple[FilterResult, list[Path]]:
    """Read ``mask_path``, filter it with ``params`` and write the outputs into ``outdir``.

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
    result = filter_mask(mask, layers=None, threads=threads, **params.as_dict())
    return result, write_outputs(result, mask_path, outdir)


def _as_png(layer: NDArray[np.bool_]) -> NDArray[np.uint8]:
    """A bool layer as a 0/255 grey image, so that viewers show it."""
    return layer.astype(np.uint8) * np.uint8(255)


def write_outputs(result: FilterResult, source: Path, outdir: Path) -> list[Path]:
    """Write the files of :data:`OUTPUT_FILES` for ``result`` (read from ``source``) to ``outdir``.

    Raises
    ------
    OSError
        If a file cannot be written.
    """
    images = {
        "mask_clean.png": _as_png(result.layer("mask_clean")),
        "skeleton.png": _as_png(result.layer("skeleton")),
        "mask_filtered.png": _as_png(result.layer("mask_filtered")),
        "overlay.png": render_overlay(result),
    }
    for name, image in images.items():
        write_png(outdir / name, image)
    report = {
        "input": str(source),
        "branchfilter_version": __version__,
        "params": result.params.as_dict(),
        "stats": result.stats,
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
    demo = args.command == "demo"
    try:
        params = FilterParams(
            **{field.name: getattr(args, field.name) for field in fields(FilterParams)}
        )
        mask_path = sample_mask_path() if demo else args.mask
        default_outdir = (
            Path("branchfilter-demo") if demo else Path("branchfilter-out") / mask_path.stem
        )
        outdir = args.outdir or default_outdir
        result, written = run_filter(mask_path, outdir, params, threads=args.threads)
    except (OSError, ValueError) as exc:
        # Expected failures get one line, as argparse reports usage errors; bugs keep a traceback.
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    print(_summary(result, outdir, written))
    if demo:
        print("legend: yellow kept, red removed, green refined skeleton, pink circles junctions")
        print(f"look at the overlay: {outdir / 'overlay.png'}")
    return 0
