"""``branchseg params``: parameter counts of the 8 configurations beside Table 2's.

Counted as the paper evidently does: every parameter of the model as built, auxiliary head
included, BatchNorm outside GCBlocks not folded into convs (DDRNet-23-slim with its auxiliary head
has 5.73 M). The training form is the model as built; the deploy form is the same model after
:func:`~branchseg.models.reparameterize` (GCBlocks folded into one 3x3 conv each). BOM is a loss
and changes no count.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from typing import Any

from .cli import make_parser
from .config import COMPARISON_ARCHS, ModelConfig, ablation_configs

#: Table 2's "Params (T/D)/M", keyed by (gcblock, ssppm); BOM adds nothing
PAPER_PARAMS_M: dict[tuple[bool, bool], tuple[float, float]] = {
    (False, False): (5.73, 5.73),
    (True, False): (20.69, 9.21),
    (False, True): (5.61, 5.61),
    (True, True): (20.57, 9.09),
}


def measure(config: ModelConfig) -> dict[str, Any]:
    """``config``, its switches and measured ``train_params`` / ``deploy_params``."""
    from .models import build_model, count_parameters, reparameterize

    model = build_model(config)
    train = count_parameters(model)
    deploy = count_parameters(reparameterize(copy.deepcopy(model).eval()))
    return {
        "config": config.name,
        "gcblock": config.gcblock,
        "ssppm": config.ssppm,
        "bom": config.bom,
        "train_params": train,
        "deploy_params": deploy,
    }


def table(rows: list[dict[str, Any]]) -> str:
    """A fixed-width table: measured counts (M), the paper's, and the relative difference."""
    head = (
        f"{'config':<20} {'a':>1} {'b':>1} {'c':>1}  {'train M':>8} {'deploy M':>8}"
        f"  {'paper T/D M':>12}  {'diff T/D %':>12}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        t, d = r["train_params"] / 1e6, r["deploy_params"] / 1e6
        paper = PAPER_PARAMS_M.get((r["gcblock"], r["ssppm"])) if r["arch"] == "ddrnet" else None
        if paper is None:
            ref, diff = "-", "-"
        else:
            ref = f"{paper[0]:.2f}/{paper[1]:.2f}"
            diff = f"{100 * (t / paper[0] - 1):+.1f}/{100 * (d / paper[1] - 1):+.1f}"
        ticks = "".join(f" {'x' if r[k] else '.'}" for k in ("gcblock", "ssppm", "bom"))
        lines.append(f"{r['config']:<20}{ticks}  {t:8.3f} {d:8.3f}  {ref:>12}  {diff:>12}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    """The options of ``branchseg params``."""
    p = make_parser(
        "params",
        "Training and deploy parameter counts of the 8 GCBlock/SSPPM/BOM "
        "configurations (Table 2's rows, then a+c), measured from the built models.",
    )
    p.add_argument("--json", action="store_true", help="print a JSON list instead of a table")
    p.add_argument(
        "--comparison", action="store_true", help="add the comparison models (Table 4 / Fig. 6)"
    )
    p.add_argument("--num-classes", type=int, default=2, help="classes of the heads")
    return p


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    args = build_parser().parse_args(argv)
    configs = ablation_configs(args.num_classes)
    if args.comparison:
        configs += [
            ModelConfig(arch=a, bom=False, num_classes=args.num_classes) for a in COMPARISON_ARCHS
        ]
    rows = [measure(c) for c in configs]
    if args.json:
        json.dump(rows, sys.stdout, indent=2)
        print()
        return 0
    for r, c in zip(rows, configs, strict=True):
        r["arch"] = c.arch
    print("a: GCBlock (GCNet-S layout), b: SSPPM, c: BOM; M = 10^6 parameters")
    print(table(rows))
    print(
        "Table 2 has no a+c row (gcblock+bom; BOM adds no parameters, so the gcblock row's\n"
        "counts apply); its sixth row, ticked c only, is b+c (ssppm+bom) by its counts."
    )
    return 0
