"""The branch graph against skan and sknw, and its cost in a pipeline frame, at 1 thread.

For every Table-5 mask (``branchfilter.synthetic.table5_scene``, 720x1280) this script filters
the mask with the default parameters at 1 thread and takes the stage-3 skeleton. It first checks
that ``branchfilter.branch_graph`` finds skan's branches (``skan.summarize(skan.Skeleton(...),
separator="_")``: end pixels, types, lengths), so that it never reports a wrong answer fast;
then it times, at 1 thread, medians over the calls:

* ``branch_graph(skeleton)`` vs skan (``Skeleton`` + ``summarize``) vs sknw (``build_sknw``),
  each warmed up first, so numba's first-call compilation is not counted, in two ways:
  **in a loop**, as a frame loop calls them (as ``table5.py`` times: passes in which each takes
  its turn with a block of calls after 30 ms of untimed ones, the order reversed every other
  pass), and **single calls** in alternating rounds (one call of each per round), where each
  call starts with the caches the other two left behind;
* the filter of a frame (default parameters, every layer, as a ``Pipeline`` frame) and then
  ``FilterResult.branches()`` of that result (the graph with widths and stable fraction, what
  the frame adds): the graph's median over the filter's median.

It prints the ratios and writes ``graph.md`` and ``graph.json`` to ``--out``. The goals: at
least 30x skan and 15x sknw (in a loop), at most 15 % of the filter's time. ``--shape`` draws the
scenes at another size (the Table-5 densities and branch counts), for quick runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import skan
import sknw

import branchfilter as bf
from branchfilter import synthetic
from table5 import (
    PASSES,
    Timing,
    alternating_ms,
    busy_shares,
    cpu_ticks,
    machine_info,
    median_ms,
    positive_int,
    share,
)

ROWS = range(5)
GOALS = {"skan": 30.0, "sknw": 15.0, "frame_share": 0.15}
WARMUP_MS = 30.0


def skan_table(skeleton: np.ndarray) -> Any:
    with warnings.catch_warnings():
        # skan 0.13.1 calls DataFrame.rename(inplace=True), which pandas 3.1 deprecates.
        warnings.filterwarnings("ignore", "The inplace keyword", category=DeprecationWarning)
        return skan.summarize(skan.Skeleton(skeleton), separator="_")


def check_against_skan(skeleton: np.ndarray) -> int:
    """The number of branches, after checking they are skan's; raises if not."""
    ours = bf.branch_graph(skeleton).table
    theirs = skan_table(skeleton)

    def rows(table: Any) -> list[tuple[Any, ...]]:
        columns = ("node_id_src", "node_id_dst", "branch_type")
        coords = ("image_coord_src_0", "image_coord_src_1", "image_coord_dst_0")
        names = (*columns, *coords, "image_coord_dst_1")
        keyed = zip(*(np.asarray(table[n]).tolist() for n in names), strict=True)
        distances = np.round(np.asarray(table["branch_distance"]), 9).tolist()
        return sorted((*key, d) for key, d in zip(keyed, distances, strict=True))

    if rows(ours) != rows(theirs):
        raise SystemExit("branch_graph differs from skan on this skeleton; not timing it")
    return len(ours["node_id_src"])


def looped_ms(fns: list[Any], repeats: int) -> list[Timing]:
    """``repeats`` timed calls of each of ``fns``, in :data:`PASSES` passes of one block each."""
    timings = [Timing([]) for _ in fns]
    for turn in range(min(PASSES, repeats)):
        order = range(len(fns)) if turn % 2 == 0 else reversed(range(len(fns)))
        calls = share(repeats, min(PASSES, repeats), turn)
        for i in order:
            timings[i].extend(median_ms(fns[i], calls, WARMUP_MS))
    return timings


def scene(row: int, shape: tuple[int, int] | None) -> np.ndarray:
    if shape is None:
        return synthetic.table5_scene(row)
    density, branches = synthetic.TABLE5[row]
    return synthetic.branch_scene(*shape, branches, density)


def measure(row: int, shape: tuple[int, int] | None, repeats: int) -> dict[str, Any]:
    mask = scene(row, shape)
    frame_filter = bf.Filter(threads=1)
    result = frame_filter(mask)
    skeleton = result.layer("skeleton")
    branches = check_against_skan(skeleton)

    thunks = [
        lambda: bf.branch_graph(skeleton, threads=1),
        lambda: skan_table(skeleton),
        lambda: sknw.build_sknw(skeleton),
    ]
    ours, skan_ms, sknw_ms = looped_ms(thunks, repeats)
    single = alternating_ms(thunks, repeats, WARMUP_MS)
    # Each round filters the frame, then takes the graph of that round's result.
    frame: list[bf.FilterResult] = [result]

    def filter_frame() -> None:
        frame[0] = frame_filter(mask)

    alone, graph = alternating_ms(
        [filter_frame, lambda: frame[0].branches(threads=1)], repeats, WARMUP_MS
    )
    added = graph.ms
    return {
        "row": row,
        "shape": list(mask.shape),
        "foreground": float(mask.mean()),
        "skeleton_pixels": int(skeleton.sum()),
        "branches": branches,
        "branch_graph_ms": ours.ms,
        "skan_ms": skan_ms.ms,
        "sknw_ms": sknw_ms.ms,
        "vs_skan": skan_ms.ms / ours.ms,
        "vs_sknw": sknw_ms.ms / ours.ms,
        "single_ms": dict(
            zip(("branch_graph", "skan", "sknw"), (t.ms for t in single), strict=True)
        ),
        "single_vs_skan": single[1].ms / single[0].ms,
        "single_vs_sknw": single[2].ms / single[0].ms,
        "filter_ms": alone.ms,
        "graph_added_ms": added,
        "frame_share": added / alone.ms,
        "samples": {
            name: t.samples
            for name, t in zip(
                ("branch_graph", "skan", "sknw", "filter", "branches"),
                (ours, skan_ms, sknw_ms, alone, graph),
                strict=True,
            )
        },
    }


def report(results: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    lines = [
        "## Branch graph at 1 thread (medians, ms; in a loop unless it says single calls)",
        "",
        "| row | foreground | branches | branch_graph | skan | sknw | vs skan | vs sknw "
        "| single calls: branch_graph, vs skan, vs sknw | filter | + graph | share |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['row']} | {r['foreground']:.1%} | {r['branches']} "
            f"| {r['branch_graph_ms']:.3f} | {r['skan_ms']:.2f} | {r['sknw_ms']:.2f} "
            f"| {r['vs_skan']:.1f}x | {r['vs_sknw']:.1f}x "
            f"| {r['single_ms']['branch_graph']:.3f}, {r['single_vs_skan']:.1f}x, "
            f"{r['single_vs_sknw']:.1f}x | {r['filter_ms']:.2f} "
            f"| {r['graph_added_ms']:.3f} | {r['frame_share']:.1%} |"
        )
    worst = {
        "skan": min(r["vs_skan"] for r in results),
        "sknw": min(r["vs_sknw"] for r in results),
        "frame_share": max(r["frame_share"] for r in results),
    }
    met = {
        "skan": worst["skan"] >= GOALS["skan"],
        "sknw": worst["sknw"] >= GOALS["sknw"],
        "frame_share": worst["frame_share"] <= GOALS["frame_share"],
    }
    lines += [
        "",
        f"Worst row: {worst['skan']:.1f}x skan (goal >= {GOALS['skan']:.0f}x, "
        f"{'met' if met['skan'] else 'NOT met'}), {worst['sknw']:.1f}x sknw (goal >= "
        f"{GOALS['sknw']:.0f}x, {'met' if met['sknw'] else 'NOT met'}), the graph adds "
        f"{worst['frame_share']:.1%} to a frame's filter (goal <= {GOALS['frame_share']:.0%}, "
        f"{'met' if met['frame_share'] else 'NOT met'}).",
        "",
        f"Machine: {meta['machine']['cpu']}; busy {meta['load'].get('busy', float('nan')):.0%}"
        f", stolen {meta['load'].get('steal', float('nan')):.0%} during the run.",
    ]
    return "\n".join(lines) + "\n"


def parse_shape(text: str) -> tuple[int, int]:
    rows, _, cols = text.partition("x")
    try:
        shape = (int(rows), int(cols))
    except ValueError:
        raise argparse.ArgumentTypeError(f"shape must be ROWSxCOLS, got {text!r}") from None
    if min(shape) < 16:
        raise argparse.ArgumentTypeError(f"shape must be at least 16x16, got {text!r}")
    return shape


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, nargs="+", default=list(ROWS), choices=ROWS)
    p.add_argument("--repeats", type=positive_int, default=15, help="rounds (15)")
    p.add_argument("--shape", type=parse_shape, help="ROWSxCOLS instead of 720x1280")
    p.add_argument("--out", type=Path, default=Path("bench-results/graph"))
    args = p.parse_args(argv)
    start = cpu_ticks()
    results = [measure(row, args.shape, args.repeats) for row in args.rows]
    meta = {
        "machine": machine_info(),
        "load": busy_shares(start, cpu_ticks()),
        "versions": {"skan": skan.__version__, "sknw": metadata.version("sknw")},
        "threads": 1,
        "repeats": args.repeats,
        "goals": GOALS,
    }
    text = report(results, meta)
    print(text, end="")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "graph.md").write_text(text)
    (args.out / "graph.json").write_text(json.dumps({**meta, "rows": results}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
