"""``branchseg COMMAND ...``: each command lives in its own module with ``main(argv)``.

Installed, the console script ``branchseg`` runs this; ``python -m branchseg`` does the same.
"""

from __future__ import annotations

import importlib
import sys

from branchseg import __version__
from branchseg.cli import program

#: command name -> (module implementing ``main(argv) -> int``, one-line summary)
COMMANDS: dict[str, tuple[str, str]] = {
    "params": ("branchseg.params", "parameter counts of the 8 model configurations (Table 2)"),
    "export": ("branchseg.export", "export a checkpoint's deploy form to ONNX"),
    "synth": ("branchseg.data.synthetic", "write synthetic branch scenes in the folder format"),
    "train": ("branchseg.train", "train a model"),
    "eval": ("branchseg.evaluate", "evaluate a checkpoint or ONNX model on a split"),
    "calibrate": ("branchseg.calibrate", "choose a class's logit offset on a split, fold it in"),
    "average": ("branchseg.average", "average the weights of checkpoints (a model soup)"),
    "lift": ("branchseg.lift", "turn a deploy-form ONNX model into a checkpoint to fine-tune"),
    "finetune": ("branchseg.finetune", "fine-tune a model on your own images, export it to ONNX"),
    "quantize": ("branchseg.quantize", "quantize an exported model to INT8 for CPU throughput"),
}


def _usage() -> str:
    prog = program()
    lines = [f"usage: {prog} COMMAND [options]", f"       {prog} --version", "", "commands:"]
    lines += [f"  {name:<10} {summary}" for name, (_, summary) in COMMANDS.items()]
    lines.append(f"\nRun '{prog} COMMAND --help' for a command's options and their defaults.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run ``branchseg COMMAND ...``; returns the exit code."""
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] in {"-h", "--help"}:
        print(_usage())
        return 0
    if args[0] == "--version":
        print(f"branchseg {__version__}")
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"branchseg: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    try:
        module = importlib.import_module(COMMANDS[name][0])
        return int(module.main(rest) or 0)
    except KeyboardInterrupt:  # Ctrl-C outside a training loop, which handles its own
        print(f"\nbranchseg {name}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
