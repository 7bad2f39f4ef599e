"""``branchseg average``: the uniform average of checkpoints' weights.

Checkpoints along one fine-tuning run (consecutive stages from the same start) sit in one basin
of the loss, and their average often generalizes better than any of them ("model soup",
stochastic weight averaging). Every floating-point tensor of the models is averaged, BatchNorm
running statistics included; integer tensors (BatchNorm's batch counters) are the last
checkpoint's. The result is a checkpoint with the last input's configuration and preprocessing
and no optimizer state: evaluate, calibrate or export it, or start a run from it with
``--init``. Compare it with its inputs on the validation split before shipping it.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from branchseg.cli import make_parser

__all__ = ["AverageError", "average", "build_parser", "main"]

#: What the average keeps of the last checkpoint besides its weights.
KEPT = ("config", "mean", "std", "class_names")


class AverageError(ValueError):
    """The checkpoints cannot be averaged."""


def average(checkpoints: Sequence[dict[str, Any]], names: Sequence[str]) -> dict[str, Any]:
    """The average of ``checkpoints`` (loaded dicts, called ``names`` in errors)."""
    if len(checkpoints) < 2:
        raise AverageError("give at least two checkpoints to average")
    last, last_name = checkpoints[-1], names[-1]
    for ckpt, name in zip(checkpoints, names, strict=True):
        if ckpt.get("config") != last.get("config"):
            raise AverageError(
                f"{name} is a {ckpt.get('config')} model, {last_name} a {last.get('config')} one"
            )
        keys, last_keys = set(ckpt["model"]), set(last["model"])
        if keys != last_keys:
            odd = sorted(keys ^ last_keys)
            raise AverageError(f"{name} and {last_name} differ in {len(odd)} keys: {odd[:5]}")
        for key, tensor in ckpt["model"].items():
            if tensor.shape != last["model"][key].shape:
                raise AverageError(
                    f"{key}: {tuple(tensor.shape)} in {name}, "
                    f"{tuple(last['model'][key].shape)} in {last_name}"
                )
    model = {}
    for key, tensor in last["model"].items():
        if tensor.is_floating_point():
            total = sum(ckpt["model"][key].double() for ckpt in checkpoints)
            model[key] = (total / len(checkpoints)).to(tensor.dtype)
        else:
            model[key] = tensor.clone()
    out: dict[str, Any] = {k: last[k] for k in KEPT if k in last}
    out["model"] = model
    out["averaged_from"] = list(names)
    return out


def build_parser() -> argparse.ArgumentParser:
    """The options of ``branchseg average``."""
    p = make_parser("average", __doc__.splitlines()[0].split(": ", 1)[1])
    p.add_argument("checkpoints", type=Path, nargs="+", help="branchseg checkpoints (.pt)")
    p.add_argument("-o", "--output", type=Path, required=True, help="averaged checkpoint")
    return p


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    args = build_parser().parse_args(argv)
    from branchseg.checkpoint import CheckpointError, load_checkpoint, save_checkpoint

    try:
        resolved = {path.resolve() for path in args.checkpoints}
        if args.output.resolve() in resolved:
            raise AverageError("--output must not overwrite an input")
        names = [str(path) for path in args.checkpoints]
        averaged = average([load_checkpoint(path) for path in args.checkpoints], names)
        save_checkpoint(averaged, args.output)
    except (AverageError, CheckpointError) as exc:
        print(f"branchseg average: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.output}: the average of {len(names)} checkpoints")
    return 0


if __name__ == "__main__":
    sys.exit(main())
