"""Keep or remove: the README's frame loop with and without a piece of the Rust core.

Each variant is a copy of the sources with one change, built in release mode (the extension's
cargo profile) in a temporary folder:

- ``shipped``: the sources as they are;
- ``fixed-bands``: thinning bands that keep the rows they start with (no rows move between
  bands at the exchanges, ``rust/src/thinning/packed.rs``).

The frame loop is the README's: ``Filter(layers=["mask_filtered"])`` called on the Table 5
scenes (720x1280, 10 to 80 % foreground) in turn, each measurement a fresh process running it
for ``--seconds``. The variants alternate, ``--rounds`` times (in a rotating order), so a slow
spell of the machine hits them alike. It prints frames per second per variant (median and
spread) and the shipped build's gain over each variant, per round (median, min, max); a piece
stays when its median gain is at least 5 %.

Run ``python benches/variants.py`` (the builds take a few minutes, then about
``rounds x variants x seconds``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: variant -> (file, text, replacement): the one change, which must occur exactly once.
CHANGES: dict[str, tuple[str, str, str] | None] = {
    "shipped": None,
    "fixed-bands": (
        "rust/src/thinning/packed.rs",
        "thin_balanced(packed, method, max_iter, even_times, out);",
        "thin_balanced(packed, method, max_iter, |_, _| 0, out);",
    ),
}

#: The criterion benches, which the manifest names.
BENCHES = tuple(str(p.relative_to(REPO)) for p in sorted((REPO / "benches").glob("*.rs")))

#: The frame loop, run in a fresh process with the variant's package first on the path.
LOOP = """
import json, sys, time
import branchfilter
from branchfilter.synthetic import TABLE5, table5_scene

masks = [table5_scene(i) for i in range(len(TABLE5))]
keep_safe = branchfilter.Filter(layers=["mask_filtered"], threads=int(sys.argv[2]))
for mask in masks:
    keep_safe(mask)
frames, start = 0, time.perf_counter()
while time.perf_counter() - start < float(sys.argv[1]):
    for frame_mask in masks:
        safe = keep_safe(frame_mask).mask_filtered
        del safe
        frames += 1
print(json.dumps({"fps": frames / (time.perf_counter() - start),
                  "core": branchfilter._core.__file__}))
"""


def build(variant: str, work: Path, target: Path) -> Path:
    """Build ``variant`` in ``work/variant``; returns the folder to put first on the path."""
    src = work / variant
    (src / "benches").mkdir(parents=True)
    for name in ("Cargo.toml", "Cargo.lock", "README.md", "rust", *BENCHES):
        copy = shutil.copytree if (REPO / name).is_dir() else shutil.copy2
        copy(REPO / name, src / name)
    change = CHANGES[variant]
    if change is not None:
        path, text, replacement = change
        source = (src / path).read_text(encoding="utf-8")
        if source.count(text) != 1:
            raise SystemExit(f"variant {variant}: {path} no longer holds {text!r} exactly once")
        (src / path).write_text(source.replace(text, replacement), encoding="utf-8")
    env = {**os.environ, "PYO3_PYTHON": sys.executable, "CARGO_TARGET_DIR": str(target)}
    print(f"building {variant}", file=sys.stderr, flush=True)
    subprocess.run(
        ["cargo", "build", "--release", "--quiet", "--lib", "--features", "python"],
        cwd=src,
        env=env,
        check=True,
    )
    package = work / f"{variant}-pkg" / "branchfilter"
    shutil.copytree(
        REPO / "python" / "branchfilter",
        package,
        ignore=shutil.ignore_patterns("*.so", "__pycache__", "models"),
    )
    shutil.copy2(target / "release" / "libbranchfilter.so", package / "_core.abi3.so")
    return package.parent


def measure(path: Path, seconds: float, threads: int) -> float:
    """Frames per second of the frame loop with the package at ``path``."""
    env = {**os.environ, "PYTHONPATH": str(path)}
    out = subprocess.run(
        [sys.executable, "-c", LOOP, str(seconds), str(threads)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    record = json.loads(out.stdout)
    if not Path(record["core"]).is_relative_to(path):
        raise SystemExit(f"the loop imported {record['core']}, not the build in {path}")
    return float(record["fps"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variants", nargs="+", choices=list(CHANGES)[1:], default=list(CHANGES)[1:])
    p.add_argument("--rounds", type=int, default=10, help="alternating rounds (10)")
    p.add_argument("--seconds", type=float, default=3.0, help="seconds per measurement (3)")
    p.add_argument("--threads", type=int, default=2, help="filter threads (2)")
    p.add_argument("--out", type=Path, default=Path("bench-results"), help="JSON folder")
    args = p.parse_args(argv)
    variants = ["shipped", *args.variants]
    with tempfile.TemporaryDirectory(prefix="branchfilter-variants-") as tmp:
        work = Path(tmp)
        paths = {v: build(v, work, work / "target") for v in variants}
        fps: dict[str, list[float]] = {v: [] for v in variants}
        for r in range(args.rounds):
            shift = r % len(variants)
            for v in variants[shift:] + variants[:shift]:
                fps[v].append(measure(paths[v], args.seconds, args.threads))
            print(f"round {r + 1}/{args.rounds}", file=sys.stderr, flush=True)
    gains = {
        v: [s / o - 1 for s, o in zip(fps["shipped"], fps[v], strict=True)] for v in args.variants
    }
    print(
        f"README frame loop, Table 5 scenes, threads={args.threads}: frames/s over "
        f"{args.rounds} alternating rounds of {args.seconds:g} s"
    )
    for v in variants:
        low, high = min(fps[v]), max(fps[v])
        print(f"  {v:<17} median {statistics.median(fps[v]):7.1f}  ({low:.1f}-{high:.1f})")
    for v, g in gains.items():
        verdict = "keep" if statistics.median(g) >= 0.05 else "remove"
        print(
            f"  shipped vs {v}: {statistics.median(g):+.1%} median "
            f"({min(g):+.1%} to {max(g):+.1%}) -> {verdict}"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    record = {"threads": args.threads, "seconds": args.seconds, "fps": fps, "gains": gains}
    (args.out / "variants.json").write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
