"""Throughput of one and of two Python threads calling ``filter_mask`` at once.

Each caller filters the Table 5 scene at 30 % foreground (720x1280) in a loop. A call that
finds its thread count's pool held by another caller runs serially instead of waiting, so two
callers at ``threads=2`` should reach at least the throughput of one, and two at ``threads=1``
nearly twice it on two cores.

Run ``python benches/concurrency.py`` (about a minute). It prints, for ``threads`` 1 and 2,
the calls per second of one caller and of two, and their ratio: medians over ``--rounds``
alternating rounds, with the spread.
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time

import branchfilter as bf
from branchfilter.synthetic import table5_scene


def calls_per_second(callers: int, threads: int, seconds: float) -> float:
    """Calls completed per second by ``callers`` threads looping for ``seconds``."""
    mask = table5_scene(2)
    counts = [0] * callers
    start = threading.Barrier(callers + 1)
    stop = time.perf_counter() + seconds + 0.05

    def loop(k: int) -> None:
        start.wait()
        while time.perf_counter() < stop:
            bf.filter_mask(mask, threads=threads, layers=["mask_filtered"])
            counts[k] += 1

    workers = [threading.Thread(target=loop, args=(k,)) for k in range(callers)]
    for w in workers:
        w.start()
    start.wait()
    began = time.perf_counter()
    for w in workers:
        w.join()
    return sum(counts) / (time.perf_counter() - began)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=5, help="alternating rounds (5)")
    p.add_argument("--seconds", type=float, default=2.0, help="seconds per measurement (2)")
    args = p.parse_args(argv)
    calls_per_second(1, 2, 0.5)  # start the pools
    print("| threads | 1 caller (calls/s) | 2 callers (calls/s) | ratio (median, min-max) |")
    print("| --- | --- | --- | --- |")
    for threads in (1, 2):
        one, two, ratios = [], [], []
        for _ in range(args.rounds):
            a = calls_per_second(1, threads, args.seconds)
            b = calls_per_second(2, threads, args.seconds)
            one.append(a)
            two.append(b)
            ratios.append(b / a)
        print(
            f"| {threads} | {statistics.median(one):.1f} | {statistics.median(two):.1f} "
            f"| {statistics.median(ratios):.2f}x ({min(ratios):.2f}-{max(ratios):.2f}) |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
