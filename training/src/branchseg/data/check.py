"""Read a whole data set before a command uses it, and report every problem in one message.

:func:`open_checked` opens the splits a command needs and reads every image and mask once, in
threads, with a progress bar on a terminal. It checks that each listed image has its mask and
each mask its image (no orphans), that list files name each image once, that every file
decodes, that masks are single-channel 8-bit and of their image's size, and that their values
fit the mask convention (:data:`~branchseg.data.folder.MASK_VALUES`). ``auto`` chooses the
convention from the values of all the masks read: ``0-1`` when a mask holds 1, else ``0-255``
when masks hold 255, and it refuses masks that hold nothing but 255 (all ignore, or all
branch?). A split without one labelled branch pixel is an error too: its scores would mean
nothing. Any problem raises one :class:`~branchseg.data.folder.DatasetError` listing them all
(the first 20, then how many more).
"""

from __future__ import annotations

import os
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from branchseg.cli import MASK_VALUES_CHOICES
from branchseg.data.folder import (
    DatasetError,
    PairDataset,
    Sample,
    bad_values,
    check_pair,
    read_image,
    report,
    value_counts,
    values_message,
)
from branchseg.data.sources import open_split

__all__ = ["Checked", "decide", "open_checked"]


@dataclass(frozen=True)
class Checked:
    """The splits of a checked data set, their mask convention and a line saying so."""

    splits: dict[str, PairDataset]
    mask_values: str
    summary: str


def decide(counts: np.ndarray) -> tuple[str, str]:
    """The convention ``auto`` takes for masks with ``counts[v]`` pixels of value ``v``, and why.

    >>> counts = np.zeros(256, int)
    >>> counts[[0, 255]] = 5
    >>> decide(counts)
    ('0-255', 'auto: no mask holds 1, so 255 is branch')
    """
    present = set(np.flatnonzero(counts).tolist())
    if 1 in present:
        return "0-1", "auto: a mask holds 1, so 1 is branch and 255 ignore"
    if present == {255}:
        raise DatasetError(
            "every mask pixel is 255: as 0-1 masks that is nothing but ignore, as 0-255 masks "
            "nothing but branch; give --mask-values 0-1 or 0-255 if that is really meant"
        )
    if 255 in present:
        return "0-255", "auto: no mask holds 1, so 255 is branch"
    return "0-1", "auto: no mask holds 1 or 255"


def _inspect(source: PairDataset, sample: Sample) -> tuple[list[str], np.ndarray | None]:
    """The problems of one image/mask pair, and the value counts of its mask (if readable)."""
    problems: list[str] = []
    image = stored = None
    try:
        image = read_image(sample.image)
    except (DatasetError, OSError) as exc:
        problems.append(str(exc))
    try:
        stored = source.read_stored(sample.mask)
    except (DatasetError, OSError) as exc:
        problems.append(str(exc))
    if image is not None and stored is not None:
        try:
            check_pair(image, stored, sample.mask)
        except DatasetError as exc:
            problems.append(str(exc))
    return problems, None if stored is None else value_counts(stored)


def open_checked(
    root: str | Path,
    fmt: str,
    splits: list[str],
    mask_values: str = "auto",
    *,
    need_branch: bool = True,
    progress: bool | None = None,
    threads: int | None = None,
    limit: int = 20,
) -> Checked:
    """Open ``splits`` of the data set at ``root`` and read every file of them once.

    Parameters
    ----------
    root, fmt
        The data set and its format (``folder`` or ``voc``).
    splits
        The split names the command reads.
    mask_values
        ``auto``, ``0-1`` or ``0-255``; VOC masks are class colours and take ``auto`` only.
    need_branch
        Whether each split must hold a labelled branch pixel (``lift`` reads images only).
    progress
        Show a progress bar (default: when stderr is a terminal).
    threads
        Files read at once (default: the CPU count, at most 8).
    limit
        Problems listed in the error; the rest are counted.

    Raises
    ------
    DatasetError
        Listing every problem found.
    """
    from tqdm import tqdm

    if mask_values not in MASK_VALUES_CHOICES:
        raise DatasetError(f"--mask-values must be one of {', '.join(MASK_VALUES_CHOICES)}")
    if fmt == "voc" and mask_values != "auto":
        raise DatasetError("--mask-values is for the folder format; VOC masks are class colours")
    if not Path(root).is_dir():
        raise DatasetError(f"data set root {root} is not a folder")
    problems: list[str] = []
    sources: dict[str, PairDataset] = {}
    for split in dict.fromkeys(splits):
        try:
            sources[split] = open_split(root, fmt, split, strict=False)
        except DatasetError as exc:
            problems += exc.problems
            continue
        problems += sources[split].problems
    jobs = [(split, sample) for split, source in sources.items() for sample in source.samples]
    pool = ThreadPoolExecutor(threads or min(8, os.cpu_count() or 1))
    try:
        found = list(
            tqdm(
                pool.map(lambda job: _inspect(sources[job[0]], job[1]), jobs),
                total=len(jobs),
                desc="checking the data",
                unit="image",
                disable=not (sys.stderr.isatty() if progress is None else progress),
            )
        )
    finally:
        pool.shutdown(cancel_futures=True)
    counts = {split: np.zeros(256, np.int64) for split in sources}
    for (split, _), (sample_problems, c) in zip(jobs, found, strict=True):
        problems += sample_problems
        if c is not None:
            counts[split] += c
    total = sum(counts.values(), np.zeros(256, np.int64))
    if fmt == "voc" or mask_values != "auto":
        chosen, why = "0-1" if fmt == "voc" else mask_values, "as given"
    else:
        try:
            chosen, why = decide(total)
        except DatasetError as exc:
            raise DatasetError(report([*problems, str(exc)], f"data set {root}", limit)) from None
    for (_, sample), (_, c) in zip(jobs, found, strict=True):
        bad = [] if c is None else bad_values(c, chosen)
        if bad:
            problems.append(values_message(sample.mask, bad, chosen))
    branch = 255 if chosen == "0-255" else 1
    if need_branch:
        problems += [_no_branch(split, chosen, c) for split, c in counts.items() if not c[branch]]
    if problems:
        raise DatasetError(report(problems, f"data set {root}", limit), problems)
    for source in sources.values():
        source.mask_values = chosen
    labelled = int(total.sum() - (total[255] if chosen == "0-1" else 0))
    sizes = ", ".join(f"{name} {len(s)} images" for name, s in sources.items())
    share = f"branch {100 * total[branch] / max(labelled, 1):.1f} % of labelled pixels"
    summary = f"data {root}: {sizes}; masks {chosen} ({why}); {share}"
    return Checked(sources, chosen, summary)


def _no_branch(split: str, chosen: str, counts: np.ndarray) -> str:
    """The problem of a split whose masks label no pixel as branch."""
    values = np.flatnonzero(counts).tolist()
    text = f"split {split!r} has no labelled branch pixel (its masks hold the values {values})"
    if chosen == "0-1" and 255 in values:
        text += "; if 255 marks branches, use --mask-values 0-255 (or auto)"
    return text
