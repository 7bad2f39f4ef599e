"""Throughput of ``branchfilter batch``: one process, the local engine, and Ray Data.

Three configurations run :func:`branchfilter.batch.run` on the same frames, in alternating
order for ``--rounds`` rounds:

* ``1 process x 1 thread``: the local engine with ``threads_per_worker=1``;
* ``local x 2 threads``: the local engine with 2 threads (the issue's "local engine");
* ``Ray 2 x 1 thread``: Ray Data with 2 workers of 1 thread, on a local Ray started once
  before the rounds (its start-up is reported on its own).

The frames are ``--frames`` PNGs of ``--size`` cut from the shipped 1280x720 sample frame at
shifted offsets, so each differs; the model is the shipped one (or ``--model``). Each round
runs each configuration twice, on all the frames and on the first ``2 x workers`` of them:
*throughput* is the frames between the two divided by the time between them, so that what a
run pays once (loading the model, starting Ray's actors) is left out, and *start-up* is what
remains of the small run. The whole-run rate (frames / seconds, everything included) is
printed too. The outputs of every configuration are compared with the first's: the masks and
filtered masks must be identical between configurations of equal threads per worker.

Run ``python benches/batch.py`` (a few minutes on 2 cores). It prints a table of medians
(with the spread) and the goals, and writes ``batch.md`` and ``batch.json`` to ``--out``
(default bench-results). ``--frames 4 --size 128x64 --rounds 1`` is a quick smoke test.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

import branchfilter as bf
from branchfilter import batch
from branchfilter.io import read_image
from table5 import busy_shares, cpu_ticks, machine_info, positive_int


@dataclass
class Config:
    """One way to run the batch, and what its rounds measured."""

    label: str
    engine: str
    workers: int
    threads: int
    throughput: list[float] = field(default_factory=list)
    whole: list[float] = field(default_factory=list)
    startup: list[float] = field(default_factory=list)
    identical: bool | None = None

    def run(self, folder: Path, out: Path, model: Path | None) -> batch.BatchSummary:
        options: dict[str, Any] = {"engine": self.engine, "threads_per_worker": self.threads}
        if self.engine == "ray":
            options["workers"] = self.workers
        summary = batch.run([folder], out, model=model, **options)
        if summary.exit_code:
            raise SystemExit(f"{self.label}: the batch failed: {summary.rows[:1]}")
        return summary


CONFIGS = (
    ("1 process x 1 thread", "local", 1, 1),
    ("local x 2 threads", "local", 1, 2),
    ("Ray 2 workers x 1 thread", "ray", 2, 1),
)


def write_frames(folder: Path, count: int, size: tuple[int, int]) -> None:
    """``count`` PNGs of ``size`` (width, height) from the sample frame, each shifted."""
    sample = read_image(Path(bf.__file__).parent / "data" / "sample_rgb.png")
    width, height = size
    scale = max(width / sample.shape[1], height / sample.shape[0]) * 1.25
    big = cv2.resize(sample, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    room_x, room_y = big.shape[1] - width, big.shape[0] - height
    for index in range(count):
        x = room_x * index // max(count - 1, 1)
        y = room_y * (index % 7) // 6
        crop = np.ascontiguousarray(big[y : y + height, x : x + width, ::-1])  # BGR
        assert cv2.imwrite(str(folder / f"frame_{index:05d}.png"), crop)


def masks(out: Path) -> dict[str, str]:
    """Hashes of the mask and filtered-mask PNGs under ``out``."""
    return {
        path.relative_to(out).as_posix(): hashlib.sha256(path.read_bytes()).hexdigest()
        for pattern in ("*_mask.png", "*_filtered.png")
        for path in out.rglob(pattern)
    }


def spread(values: list[float]) -> str:
    return f"{statistics.median(values):.2f} ({min(values):.2f}-{max(values):.2f})"


def goal(text: str, rate: float, baseline: float, factor: float) -> str:
    if rate <= 0 or baseline <= 0:  # the runs were too short for the difference to tell
        return f"goal {text}: not measured (use more --frames)"
    ratio = rate / baseline
    return f"goal {text}: {ratio:.2f}x ({'met' if ratio >= factor else 'not met'})"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=positive_int, default=96, help="frames per run (96)")
    p.add_argument("--size", default="640x384", help="frame size WxH (640x384)")
    p.add_argument("--rounds", type=positive_int, default=3, help="alternating rounds (3)")
    p.add_argument("--model", type=Path, help="ONNX model (default: the shipped one)")
    p.add_argument("--out", type=Path, default=Path("bench-results"), help="report folder")
    args = p.parse_args(argv)
    width, height = (int(v) for v in args.size.lower().split("x"))
    configs = [Config(*config) for config in CONFIGS]
    small = 2 * max(c.workers for c in configs)
    if args.frames <= small:
        p.error(f"--frames must be more than {small}")

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        everything, first = root / "frames", root / "first"
        everything.mkdir()
        first.mkdir()
        write_frames(everything, args.frames, (width, height))
        for path in sorted(everything.iterdir())[:small]:
            (first / path.name).write_bytes(path.read_bytes())

        start = time.perf_counter()
        ray = batch.start_local_ray(2)
        ray_startup = time.perf_counter() - start
        ticks = cpu_ticks()
        reference: dict[str, str] = {}
        try:
            for round_ in range(args.rounds):
                order = configs if round_ % 2 == 0 else configs[::-1]
                for config in order:
                    few = config.run(first, root / "out-small", args.model)
                    out = root / f"out-{round_}-{config.engine}-{config.threads}"
                    full = config.run(everything, out, args.model)
                    extra = full.frames - few.frames
                    rate = extra / (full.elapsed_s - few.elapsed_s)
                    config.throughput.append(rate)
                    config.whole.append(full.frames_per_second)
                    config.startup.append(max(0.0, few.elapsed_s - few.frames / rate))
                    found = masks(out)
                    if not reference:
                        reference = found
                    same = found == reference
                    config.identical = (
                        same if config.identical is None else config.identical and same
                    )
                    print(
                        f"round {round_ + 1} {config.label}: {rate:.2f} frames/s, whole run "
                        f"{full.frames_per_second:.2f} frames/s",
                        file=sys.stderr,
                    )
        finally:
            ray.shutdown()
        load = busy_shares(ticks, cpu_ticks())

    one, local, on_ray = (statistics.median(c.throughput) for c in configs)
    lines = [
        f"{args.frames} frames of {width}x{height}, {args.rounds} alternating rounds, "
        f"medians (min-max)",
        "",
        "| configuration | throughput (frames/s) | start-up (s) | whole run (frames/s) "
        "| masks as the first |",
        "| --- | --- | --- | --- | --- |",
        *(
            f"| {c.label} | {spread(c.throughput)} | {spread(c.startup)} | {spread(c.whole)} "
            f"| {'yes' if c.identical else 'NO'} |"
            for c in configs
        ),
        "",
        f"Ray start-up (ray.init, local, 2 CPUs): {ray_startup:.1f} s",
        goal("Ray 2x1 >= 1.6x one process 1 thread", on_ray, one, 1.6),
        goal("Ray 2x1 >= 0.9x local engine 2 threads", on_ray, local, 0.9),
        f"goal identical outputs (1 process x 1 thread = Ray 2 x 1 thread): "
        f"{'met' if configs[2].identical else 'NOT MET'}",
    ]
    if load:
        lines.append(f"machine busy {load['busy']:.0%}, stolen {load['steal']:.0%} of CPU time")
    report = "\n".join(lines)
    print(report)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "batch.md").write_text(report + "\n", encoding="utf-8")
    record = {
        "frames": args.frames,
        "size": [width, height],
        "rounds": args.rounds,
        "ray_startup_s": ray_startup,
        "configs": [
            {
                "label": c.label,
                "engine": c.engine,
                "workers": c.workers,
                "threads_per_worker": c.threads,
                "throughput": c.throughput,
                "whole_run": c.whole,
                "startup_s": c.startup,
                "identical_masks": c.identical,
            }
            for c in configs
        ],
        "load": load,
        "machine": machine_info(),
    }
    (args.out / "batch.json").write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return 0 if configs[2].identical else 1


if __name__ == "__main__":
    raise SystemExit(main())
