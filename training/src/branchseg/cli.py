"""What every ``branchseg`` command shares: its parser, its error line, its JSON.

Nothing here imports torch, so that ``--help`` and ``--version`` answer at once.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from branchseg import __version__

__all__ = [
    "MASK_VALUES_CHOICES",
    "HelpFormatter",
    "add_image_source",
    "add_mask_values",
    "error",
    "json_safe",
    "make_parser",
    "message",
    "program",
    "to_json",
]

#: the ``--mask-values`` choices (:mod:`branchseg.data.check`)
MASK_VALUES_CHOICES: tuple[str, ...] = ("auto", "0-1", "0-255")


def program() -> str:
    """The command as invoked: ``branchseg`` (the console script) or ``python -m branchseg``."""
    return "branchseg" if Path(sys.argv[0]).stem == "branchseg" else "python -m branchseg"


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows ``(default: X)`` after an option's help unless the default is None or False.

    An option whose default is None says in its help what happens without it.
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        flag = action.nargs == 0 and not isinstance(action, argparse.BooleanOptionalAction)
        if "%(default)" in text or "(default" in text or default is None or flag:
            return text
        if default is argparse.SUPPRESS or not (action.option_strings or action.nargs == "?"):
            return text
        if isinstance(default, list | tuple):
            return f"{text} (default: {' '.join(map(str, default))})"
        return f"{text} (default: %(default)s)"


def make_parser(
    command: str, description: str, epilog: str | None = None
) -> argparse.ArgumentParser:
    """The parser of ``branchseg COMMAND``, with ``--version`` and shown defaults."""
    p = argparse.ArgumentParser(
        prog=f"{program()} {command}",
        description=description[:1].upper() + description[1:],
        epilog=epilog,
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--version", action="version", version=f"branchseg {__version__}", help="show the version"
    )
    return p


def add_image_source(parser: argparse.ArgumentParser, what: str) -> None:
    """Add ``--data``, ``--format``, ``--mask-values``, ``--split`` and ``--images``: the images
    of a split that a command measures on (``lift``, ``quantize``); ``what`` names their use."""
    parser.add_argument("--data", type=Path, required=True, help=f"data set root ({what})")
    parser.add_argument(
        "--format", choices=("folder", "voc"), default="folder", help="data set layout"
    )
    add_mask_values(parser)
    parser.add_argument("--split", default="train", help=f"split of the {what}")
    parser.add_argument("--images", type=int, default=32, help=f"{what}, spread evenly")


def add_mask_values(group: Any) -> None:
    """Add ``--mask-values`` to a parser or argument group."""
    group.add_argument(
        "--mask-values",
        choices=MASK_VALUES_CHOICES,
        default="auto",
        help="how the masks store labels: 0-1 (0 background, 1 branch, 255 ignore), 0-255 "
        "(0 background, 255 branch) or auto (0-1 if a mask holds 1, else 0-255; it says which)",
    )


def message(exc: BaseException) -> str:
    """The text of an error, without the traceback a data-loader worker wraps it in."""
    text = str(exc)
    if "Original Traceback" in text:  # torch's ExceptionWrapper: the last line is the error
        last = text.rstrip().splitlines()[-1]
        name = type(exc).__name__
        text = last.split(f"{name}: ", 1)[1] if f"{name}: " in last else last
    return text


def error(command: str, exc: BaseException) -> int:
    """Print ``branchseg COMMAND: error: ...`` to stderr (no traceback); return exit code 2."""
    print(f"branchseg {command}: error: {message(exc)}", file=sys.stderr)
    return 2


def json_safe(value: Any) -> Any:
    """``value`` with every NaN or infinity replaced by None (JSON's null), recursively."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if hasattr(value, "item") and getattr(value, "ndim", None) == 0:  # a numpy scalar
        return json_safe(value.item())
    return value


def to_json(value: Any) -> str:
    """Strictly valid JSON of ``value``: undefined numbers (NaN) become null."""
    return json.dumps(json_safe(value), indent=2, allow_nan=False) + "\n"
