"""``branchfilter batch``: archives of images and videos through the pipeline, resumable.

:func:`run` (and the command) takes images, folders (searched recursively), videos and globs.
Each file is one *item*; a video's frames run in order on one worker. For every item it writes
what ``branchfilter run`` writes for that file (the same writer, :class:`cli._RunOutputs`),
into ``OUT/REL/``, where ``REL`` is the file's path relative to the folder the inputs share,
its name included (so ``a.png`` and ``a.jpg`` never collide), plus ``summary.parquet`` and
``summary.csv``: one row per frame with its statistics, timings and error.

Two engines run the items:

- ``local``: this process, one :class:`~branchfilter.Pipeline` with all its threads, the items
  one after the other;
- ``ray``: Ray Data (``pip install 'branchfilter[ray]'``), a stateful callable class applied
  with ``map_batches``: one pipeline per actor, ``threads_per_worker`` threads each, on a local
  Ray started here (bound to 127.0.0.1, usage statistics off) or on a cluster (``address``).

Every file is written atomically (:func:`branchfilter.io.write_bytes_atomically`), and an
item's *done marker*, ``OUT/.batch/REL.json``, last. The marker holds a fingerprint of the
input file (path, size, modification time) and of everything that decides the results (model
hash, parameters, provider choice, version); ``resume=True`` skips exactly the items whose
marker exists, matches and lists files that all exist. Any other item is done again from
scratch, its old outputs removed first, so a kill loses at most the items in flight.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import logging
import math
import os
import shutil
import socket
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, fields
from glob import glob
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from . import __version__
from ._api import default_threads
from ._contract import STAT_NAMES
from ._types import FilterParams
from ._validation import check_bool, check_choice, check_int
from .cli import (
    PROG,
    RUN_LAYERS,
    _add_output_option,
    _filter_params,
    _frame_source,
    _Progress,
    _RunOutputs,
    _threads,
    add_filter_options,
    add_model_options,
)
from .errors import BranchfilterTypeError, BranchfilterValueError
from .io import (
    IMAGE_SUFFIXES,
    VIDEO_SUFFIXES,
    VideoReader,
    _natural_key,
    write_bytes_atomically,
)
from .pipeline import (
    DEFAULT_INPUT_SCALE,
    PRECISIONS,
    PROVIDERS,
    InputScale,
    Pipeline,
    check_input_scale,
    default_model_path,
    int8_model_path,
    read_model_info,
)

__all__ = [
    "COLUMNS",
    "ENGINES",
    "BatchSummary",
    "Item",
    "PipelineOptions",
    "add_batch_parser",
    "batch_command",
    "collect_items",
    "run",
    "start_local_ray",
]

#: ``engine=`` choices.
ENGINES = ("local", "ray")
#: The marker folder under OUT: ``.batch/REL.json`` says that item ``REL`` is complete.
MARKERS = ".batch"
#: The per-frame timings of the summary, in milliseconds (``NAME.json``'s ``timings_ms``).
TIMINGS = ("read", "preprocess", "inference", "postprocess", "segment", "filter", "write", "total")
#: The summary's columns and their types (Arrow's names), in order. ``frame`` is the index in
#: a video (empty for an image); ``status`` is ``ok`` or ``failed`` (then ``error`` says why
#: and the frame's statistics are empty); ``resumed`` rows come from an earlier run's marker.
COLUMNS: dict[str, str] = {
    "item": "string",
    "input": "string",
    "frame": "int64",
    "name": "string",
    "status": "string",
    "error": "string",
    "resumed": "bool",
    "worker": "string",
    "height": "int64",
    "width": "int64",
    "mask_pixels": "int64",
    "mask_ratio": "float64",
    **{name: "float64" if name == "safe_ratio" else "int64" for name in STAT_NAMES},
    **{f"{name}_ms": "float64" for name in TIMINGS},
}
#: What the fingerprint leaves out: options that do not change the results.
_NOT_IN_FINGERPRINT = ("trt_cache_dir",)
#: Names of :class:`PipelineOptions` fields in the parsed command line, where they differ.
_ARG_NAMES = {"trt_cache_dir": "trt_cache"}
#: Ray Data: its own progress bars and INFO logs would interleave with ours.
_RAY_ENVIRONMENT = {"RAY_DATA_LOG_LEVEL": "ERROR"}
#: Object store of a local Ray: only paths and summary rows pass through it.
_OBJECT_STORE_BYTES = 256 * 2**20


@dataclass(frozen=True)
class PipelineOptions:
    """The keyword arguments of every worker's :class:`~branchfilter.Pipeline`, but threads.

    Each field is passed to ``Pipeline`` under its own name, and the filter's parameters
    after them: a new pipeline option is one more field here. :meth:`create` sorts keyword
    arguments into fields and filter parameters.
    """

    model: Path | None = None
    provider: str = "auto"
    trt_cache_dir: Path | None = None
    precision: str = "fp32"
    input_scale: InputScale = DEFAULT_INPUT_SCALE
    mirror: bool = False
    #: videos are filtered temporally, as ``branchfilter run`` does; images never are
    temporal: bool = True
    params: FilterParams = field(default_factory=FilterParams)

    def __post_init__(self) -> None:
        # Checked here, before any worker starts: a Ray actor's error would stop the run.
        choices = ("auto", *PROVIDERS)
        if self.provider not in choices:
            raise BranchfilterValueError(
                f"provider must be one of {', '.join(choices)}; got {self.provider!r}"
            )
        check_choice("precision", self.precision, PRECISIONS)
        object.__setattr__(self, "input_scale", check_input_scale(self.input_scale))
        object.__setattr__(self, "mirror", check_bool("mirror", self.mirror))

    @classmethod
    def create(cls, *, preset: str | None = None, **keywords: Any) -> PipelineOptions:
        """Options from ``Pipeline``'s keyword arguments (the fields, ``preset`` and filter
        parameters, which :class:`~branchfilter.FilterParams` checks).

        Raises
        ------
        TypeError, ValueError
            An unknown keyword or a bad filter parameter.
        """
        names = {f.name for f in fields(cls)} - {"params"}
        own = {k: v for k, v in keywords.items() if k in names}
        for key in ("model", "trt_cache_dir"):
            if own.get(key) is not None:
                own[key] = Path(own[key])
        rest = {k: v for k, v in keywords.items() if k not in names}
        return cls(params=FilterParams.from_preset(preset, **rest), **own)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> PipelineOptions:
        """Options from the parsed options of :func:`cli.add_model_options` and
        :func:`cli.add_filter_options`."""
        names = [f.name for f in fields(cls) if f.name != "params"]
        own = {name: getattr(args, _ARG_NAMES.get(name, name)) for name in names}
        return cls(params=_filter_params(args), **own)

    def pipeline(self, threads: int) -> Pipeline:
        """A pipeline with these options and ``threads`` threads, computing what ``run``
        writes."""
        own = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "params"}
        # Any: FilterParams checked every parameter, and none is a Pipeline keyword.
        params: dict[str, Any] = self.params.as_dict()
        model = own.pop("model")
        return Pipeline(model, threads=threads, layers=RUN_LAYERS, **own, **params)

    def fingerprint(self) -> str:
        """A digest of everything that decides the outputs: the model file's hash in place of
        its path, the other fields, the parameters and the branchfilter version.

        Raises
        ------
        OSError, ModelError
            A model file that cannot be read or is not in the format.
        """
        record = asdict(self)
        model = default_model_path() if self.model is None else self.model
        if self.precision == "int8":
            model = int8_model_path(model)
        record["model"] = read_model_info(model).sha256
        for name in _NOT_IN_FINGERPRINT:
            record.pop(name)
        record["branchfilter"] = __version__
        return _digest(record)


def _digest(record: object) -> str:
    text = json.dumps(record, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class Item:
    """One input file: its absolute path, where its outputs go under OUT, and its kind.

    Attributes
    ----------
    source : Path
        The file, absolute (workers may run in other folders or on other machines).
    rel : str
        Its path relative to the inputs' common folder, with ``/``: the outputs go to
        ``OUT/rel/``, the done marker to ``OUT/.batch/rel.json``.
    kind : {"image", "video"}
        By suffix (:data:`branchfilter.io.VIDEO_SUFFIXES`); anything else is read as an image.
    fingerprint : str
        What the done marker must hold for ``resume`` to trust the outputs (set by :func:`run`).
    """

    source: Path
    rel: str
    kind: str
    fingerprint: str = ""

    def to_json(self) -> str:
        return json.dumps({**asdict(self), "source": str(self.source)})

    @classmethod
    def from_json(cls, text: str) -> Item:
        record = json.loads(text)
        return cls(**{**record, "source": Path(record["source"])})


def collect_items(inputs: Iterable[str | os.PathLike[str]], out: Path | None = None) -> list[Item]:
    """The items of ``inputs``: files, folders (recursive), and globs (``**`` included).

    A folder gives its image and video files by suffix, hidden ones and hidden folders left
    out, in natural order; a file given by name or matched by a glob is taken whatever its
    suffix. Files under ``out`` are left out (outputs are not inputs), and a file found twice
    counts once.

    Raises
    ------
    FileNotFoundError
        An input that does not exist, or a glob that matches nothing.
    BranchfilterValueError
        No file at all.
    """
    excluded = None if out is None else Path(out).resolve()
    found: dict[Path, None] = {}  # in order, without repeats
    anchors: list[Path] = []
    for text in inputs:
        given = os.fspath(text)
        if Path(given).exists():
            matches = [Path(given)]
        elif any(char in given for char in "*?["):
            matches = sorted((Path(m) for m in glob(given, recursive=True)), key=_path_order)
            if not matches:
                raise FileNotFoundError(f"no file matches {given}")
        else:
            raise FileNotFoundError(f"no such file or folder: {given}")
        for match in matches:
            path = match.resolve()
            anchors.append(path if path.is_dir() else path.parent)
            for file in _media_files(path) if path.is_dir() else [path]:
                if excluded is None or not file.is_relative_to(excluded):
                    found[file] = None
    if not found:
        suffixes = ", ".join(sorted(IMAGE_SUFFIXES | VIDEO_SUFFIXES))
        raise BranchfilterValueError(f"the inputs hold no image or video files ({suffixes})")
    base = Path(os.path.commonpath(anchors))
    return [
        Item(
            source=file,
            rel=file.relative_to(base).as_posix(),
            kind="video" if file.suffix.lower() in VIDEO_SUFFIXES else "image",
        )
        for file in found
    ]


def _media_files(folder: Path) -> list[Path]:
    """Image and video files under ``folder``, recursively, hidden entries left out."""
    suffixes = IMAGE_SUFFIXES | VIDEO_SUFFIXES
    files: list[Path] = []
    for root, folders, names in os.walk(folder):
        folders[:] = [name for name in folders if not name.startswith(".")]
        files.extend(
            Path(root, name)
            for name in names
            if not name.startswith(".") and Path(name).suffix.lower() in suffixes
        )
    return sorted(files, key=_path_order)


def _path_order(path: Path) -> list[list[tuple[int, int | str]]]:
    """Natural order, folder by folder (``frame_2`` before ``frame_10``)."""
    return [_natural_key(Path(part)) for part in path.parts]


def _marker_path(out: Path, rel: str) -> Path:
    return out / MARKERS / f"{rel}.json"


def _source_fingerprint(item: Item, options: str) -> str:
    """The fingerprint of ``item``'s file (path, size, modification time) and ``options``."""
    stat = item.source.stat()
    return _digest([str(item.source), stat.st_size, stat.st_mtime_ns, options])


def _completed_rows(out: Path, item: Item) -> list[dict[str, Any]] | None:
    """The summary rows of ``item`` if its done marker vouches for its outputs, else None."""
    try:
        marker = json.loads(_marker_path(out, item.rel).read_text(encoding="utf-8"))
        if marker["fingerprint"] != item.fingerprint:
            return None
        folder = out / item.rel
        if not all((folder / name).is_file() for name in marker["files"]):
            return None
        rows: list[dict[str, Any]] = marker["rows"]
    except (OSError, ValueError, KeyError, TypeError):
        return None  # no marker, or not one this version wrote whole
    return [{**row, "resumed": True} for row in rows]


class _Worker:
    """One pipeline and what it writes: processes items one at a time (a Ray actor holds one)."""

    def __init__(self, options: PipelineOptions, out: Path, threads: int) -> None:
        self.pipeline = options.pipeline(threads)
        # The temporal state serves videos only; an image item runs without it, as in `run`.
        self._temporal = self.pipeline.temporal
        self.out = out
        self.name = f"{socket.gethostname()}:{os.getpid()}"

    def process(
        self, item: Item, on_frame: Callable[[], None] | None = None
    ) -> list[dict[str, Any]]:
        """Run ``item`` and write its outputs and, when every frame succeeded, its marker.

        Returns its summary rows: one per frame, and one per error. Errors of the input, the
        model or the output never raise.
        """
        marker = _marker_path(self.out, item.rel)
        folder = self.out / item.rel
        rows: list[dict[str, Any]] = []
        failed: list[dict[str, str]] = []

        def fail(frame: int | None, exc: BaseException) -> None:
            failed.append({"input": str(item.source), "error": str(exc)})
            rows.append(self._row(item, frame, None, None, str(exc)))

        try:
            # The marker goes first and the old outputs next: neither can vouch for new ones.
            marker.unlink(missing_ok=True)
            if folder.exists():
                shutil.rmtree(folder)
            frames, kind = _frame_source(item.source)
        except (OSError, ValueError) as exc:
            fail(None, exc)
            return rows
        self.pipeline.temporal = self._temporal if kind == "video" else None
        self.pipeline.reset()  # each video starts afresh
        outputs = _RunOutputs(self.pipeline, item.source, kind, folder)
        start = time.perf_counter()
        try:
            for name, source, index, image, read_ms in frames.items:
                if isinstance(image, Exception):
                    fail(index, image)
                    continue
                result = self.pipeline(image)
                timings = {"read": read_ms, **result.timings}
                record = outputs.write(name, source, index, image, result, timings, frames.fps)
                rows.append(self._row(item, index, name, record, ""))
                if on_frame is not None:
                    on_frame()
        except (OSError, ValueError, RuntimeError) as exc:
            fail(None, exc)  # the model or an output: the item stops, the batch goes on
        except BaseException:
            outputs.close(failed, True, time.perf_counter() - start)  # Ctrl-C, as run
            raise
        try:
            outputs.close(failed, False, time.perf_counter() - start)
        except OSError as exc:
            fail(None, exc)
        if not failed:
            files = sorted(path.name for path in folder.iterdir())
            record = {"fingerprint": item.fingerprint, "files": files, "rows": rows}
            try:
                marker.parent.mkdir(parents=True, exist_ok=True)
                write_bytes_atomically(marker, json.dumps(record).encode())
            except OSError as exc:
                fail(None, exc)
        return rows

    def _row(
        self,
        item: Item,
        frame: int | None,
        name: str | None,
        record: dict[str, Any] | None,
        error: str,
    ) -> dict[str, Any]:
        row: dict[str, Any] = dict.fromkeys(COLUMNS)
        row.update(
            item=item.rel,
            input=str(item.source),
            frame=frame,
            name=name,
            status="failed" if error else "ok",
            error=error,
            resumed=False,
            worker=self.name,
        )
        if record is not None:
            row["height"], row["width"] = record["shape"]
            row.update({k: v for k, v in record["stats"].items() if k in COLUMNS})
            timings = record["timings_ms"]
            row.update({f"{k}_ms": timings[k] for k in TIMINGS if k in timings})
        return row


class _RayWorker:
    """The callable class of Ray Data's ``map_batches``: one :class:`_Worker` per actor.

    A batch holds items as JSON (column ``item``); the answer holds their summary rows as
    JSON (column ``row``), any number per item.
    """

    def __init__(self, options: PipelineOptions, out: str, threads: int) -> None:
        cv2.setNumThreads(threads)  # the overlay's and decoders' threads, as ONNX Runtime's
        self.worker = _Worker(options, Path(out), threads)

    def __call__(self, batch: dict[str, NDArray[Any]]) -> dict[str, NDArray[Any]]:
        rows = [row for text in batch["item"] for row in self.worker.process(Item.from_json(text))]
        return {"row": np.array([json.dumps(row) for row in rows], dtype=object)}


@dataclass
class BatchSummary:
    """What :func:`run` did.

    Attributes
    ----------
    rows : list of dict
        The summary table (:data:`COLUMNS`), one row per frame and per error, in the order of
        the items: what ``summary.parquet`` and ``summary.csv`` hold.
    items : int
        Items found in the inputs.
    resumed : int
        Items skipped because their outputs were complete (``resume``).
    failed : int
        Items with at least one error (their outputs, if any, are not marked done).
    frames : int
        Frames processed by this call (resumed ones not included).
    elapsed_s : float
        Seconds spent processing, loading the models included, Ray's start-up not.
    startup_s : float
        Seconds spent starting a local Ray or connecting to a cluster (0 otherwise).
    engine : str
        ``local`` or ``ray``.
    workers, threads_per_worker : int
        Pipelines that ran and the threads of each.
    interrupted : bool
        Ctrl-C stopped the batch; the rows are those of the items finished before.
    stopped : str
        Why the engine stopped before the end (a Ray worker died, say), else empty; the rows
        are those of the items finished before.
    files : list of Path
        The summary files written.
    """

    rows: list[dict[str, Any]]
    items: int
    resumed: int
    failed: int
    frames: int
    elapsed_s: float
    startup_s: float
    engine: str
    workers: int
    threads_per_worker: int
    interrupted: bool = False
    stopped: str = ""
    files: list[Path] = field(default_factory=list)

    @property
    def frames_per_second(self) -> float:
        """Frames processed per second of :attr:`elapsed_s` (0 when none was)."""
        return self.frames / self.elapsed_s if self.frames and self.elapsed_s > 0 else 0.0

    @property
    def exit_code(self) -> int:
        """The command's exit code: 130 when interrupted, 2 when an item failed or the engine
        stopped, else 0."""
        return 130 if self.interrupted else 2 if self.failed or self.stopped else 0


def run(
    inputs: Iterable[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    *,
    engine: str = "local",
    workers: int | None = None,
    address: str | None = None,
    threads_per_worker: int | None = None,
    batch_size: int | None = None,
    resume: bool = False,
    progress: bool = False,
    **pipeline: Any,
) -> BatchSummary:
    """Run the pipeline over ``inputs`` and write every item's outputs and the summary to ``out``.

    Parameters
    ----------
    inputs : iterable of str or path-like
        Image and video files, folders (searched recursively) and globs (:func:`collect_items`).
    out : str or path-like
        The output folder, created if needed: ``OUT/REL/`` per item, ``summary.parquet`` (when
        pyarrow is installed, as Ray brings it) and ``summary.csv``.
    engine : {"local", "ray"}
        ``local``: this process, one pipeline, the items in sequence. ``ray``: Ray Data, one
        pipeline per actor (needs ``pip install 'branchfilter[ray]'``).
    workers : int, optional
        Ray actors; default the CPUs of the Ray cluster divided by ``threads_per_worker``.
        Only for ``engine="ray"``.
    address : str, optional
        An existing Ray cluster (``"auto"``, ``"ray://HOST:10001"``). Default: the Ray this
        process already joined, else a new local one with ``workers * threads_per_worker``
        CPUs, bound to 127.0.0.1 and shut down at the end. Only for ``engine="ray"``.
    threads_per_worker : int, optional
        Threads of each pipeline (ONNX Runtime, then the filter). Default: ``local``, every
        available core (:func:`branchfilter.default_threads`); ``ray``, the cores divided by
        ``workers``, else 1. A local Ray needs ``workers * threads_per_worker`` cores at most.
    batch_size : int, optional
        Items per ``map_batches`` call (Ray); default enough for about four batches per worker,
        at most 16. Items are never split: a video's frames stay on one worker, in order.
    resume : bool
        Skip the items whose outputs an earlier run completed with the same options (their
        rows are read back and marked ``resumed``); redo the others from scratch.
    progress : bool
        Show the progress, and each error, on stderr.
    **pipeline
        Keyword arguments of :class:`~branchfilter.Pipeline` (``model``, ``provider``,
        ``trt_cache_dir``, ``preset`` and the filter's parameters), or ``options``, a
        :class:`PipelineOptions`.

    Returns
    -------
    BatchSummary
        The rows of the summary and the counts; its ``exit_code`` is the command's.

    Raises
    ------
    FileNotFoundError
        A missing input, or a glob that matches nothing.
    OSError
        An output folder that cannot be created or written.
    TypeError, ValueError
        A bad option, a model file not in the format, more threads than cores for a local Ray.
    ImportError
        ``engine="ray"`` without Ray installed (the message names the extra).

    Examples
    --------
    ::

        summary = run(["flights/"], "out", engine="ray", workers=2, clearance=20)
        summary.failed, summary.frames_per_second
    """
    if engine not in ENGINES:
        raise BranchfilterValueError(f"engine must be one of {', '.join(ENGINES)}; got {engine!r}")
    if engine == "local" and (workers is not None or address is not None):
        raise BranchfilterValueError("workers and address are for engine='ray' only")
    workers = None if workers is None else check_int("workers", workers, 1, 4096)
    threads = (
        None
        if threads_per_worker is None
        else check_int("threads_per_worker", threads_per_worker, 1, 1024)
    )
    batch_size = None if batch_size is None else check_int("batch_size", batch_size, 1, 2**20)
    options = pipeline.pop("options", None)
    if options is None:
        options = PipelineOptions.create(**pipeline)
    elif pipeline:
        raise BranchfilterTypeError("give options or Pipeline keywords, not both")
    out = Path(out).resolve()
    items = collect_items(inputs, out)
    digest = options.fingerprint()
    items = [
        Item(item.source, item.rel, item.kind, _source_fingerprint(item, digest)) for item in items
    ]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"cannot create the output folder {out}: {exc.strerror or exc}") from exc
    done: dict[str, list[dict[str, Any]]] = {}
    if resume:
        for item in items:
            rows = _completed_rows(out, item)
            if rows is not None:
                done[item.rel] = rows
    todo = [item for item in items if item.rel not in done]
    if engine == "local":
        threads = default_threads() if threads is None else threads
        workers, startup = 1, 0.0
        tracker = _Tracker(todo, progress)
        start = time.perf_counter()
        try:
            _run_local(todo, options, out, threads, tracker)
        except KeyboardInterrupt:
            tracker.interrupted = True
    else:
        ray, startup, started, workers, threads = _ray_session(address, workers, threads)
        tracker = _Tracker(todo, progress)
        start = time.perf_counter()
        try:
            workers = _run_ray(ray, todo, options, out, workers, threads, batch_size, tracker)
        except KeyboardInterrupt:
            tracker.interrupted = True
        finally:
            if started:
                ray.shutdown()
    elapsed = time.perf_counter() - start
    tracker.close()
    done.update(tracker.rows)
    rows = [row for item in items for row in done.get(item.rel, [])]
    summary = BatchSummary(
        rows=rows,
        items=len(items),
        resumed=len(items) - len(todo),
        failed=sum(1 for item in items if any(r["status"] != "ok" for r in done.get(item.rel, []))),
        frames=tracker.frames,
        elapsed_s=elapsed,
        startup_s=startup,
        engine=engine,
        workers=workers,
        threads_per_worker=threads,
        interrupted=tracker.interrupted,
        stopped=tracker.stopped,
    )
    summary.files = _write_summary(out, rows)
    return summary


class _Tracker:
    """Collects the rows of finished items and shows progress (frames) and errors."""

    def __init__(self, todo: Sequence[Item], show: bool) -> None:
        self.rows: dict[str, list[dict[str, Any]]] = {}
        self.frames = 0
        self.interrupted = False
        self.stopped = ""
        self._progress = _Progress(_frame_total(todo), sys.stderr) if show else None

    def frame(self) -> None:
        """One more frame written (the local engine reports each)."""
        self.frames += 1
        if self._progress is not None:
            self._progress.update(self.frames)

    def finished(self, item: str, rows: list[dict[str, Any]], count_frames: bool) -> None:
        """``item`` is done with these rows; ``count_frames``: its frames were not reported."""
        self.rows.setdefault(item, []).extend(rows)
        for row in rows:
            if row["status"] == "ok" and count_frames:
                self.frame()
            elif row["status"] != "ok" and self._progress is not None:
                self._progress.message(f"{PROG}: error: {row['error']}")

    def close(self) -> None:
        if self._progress is not None:
            self._progress.close()


def _frame_total(items: Sequence[Item]) -> int | None:
    """Frames of the items: one per image, the declared count of each video (None: unknown)."""
    total = 0
    for item in items:
        if item.kind == "image":
            total += 1
            continue
        try:
            with VideoReader(item.source) as video:
                count = video.frame_count
        except (OSError, ValueError):
            count = 1  # it fails at once
        if count is None:
            return None
        total += count
    return total


def _run_local(
    todo: Sequence[Item], options: PipelineOptions, out: Path, threads: int, tracker: _Tracker
) -> None:
    if not todo:
        return
    # Provider fallbacks come as warnings: one line each, as the errors.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        worker = _Worker(options, out, threads)
    for warning in caught:
        print(f"{PROG}: warning: {warning.message}", file=sys.stderr)
    for item in todo:
        tracker.finished(item.rel, worker.process(item, tracker.frame), count_frames=False)


def _import_ray() -> Any:
    """The ``ray`` module, with Ray Data, quiet; an ImportError naming the extra without it."""
    for key, value in _RAY_ENVIRONMENT.items():
        os.environ.setdefault(key, value)
    try:
        import ray
        import ray.data
    except ImportError as exc:
        raise ImportError(
            f"engine 'ray' needs Ray Data, which is not installed ({exc}): "
            "pip install 'branchfilter[ray]'"
        ) from exc
    return ray


def start_local_ray(cpus: int) -> Any:
    """Start a local Ray for this process with ``cpus`` CPUs; returns the ``ray`` module.

    It listens on 127.0.0.1 only, sends no usage statistics (``RAY_USAGE_STATS_ENABLED=0``),
    has no dashboard and logs errors only.

    Raises
    ------
    ImportError
        Ray is not installed.
    """
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    ray = _import_ray()
    ray.init(
        address="local",
        num_cpus=cpus,
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        object_store_memory=_OBJECT_STORE_BYTES,
        logging_level=logging.ERROR,
    )
    return ray


def _ray_session(
    address: str | None, workers: int | None, threads: int | None
) -> tuple[Any, float, bool, int, int]:
    """Ray, the seconds it took to start, whether it was started here, workers and threads."""
    start = time.perf_counter()
    started = False
    ray = _import_ray()
    if not ray.is_initialized():
        if address is None:
            cores = default_threads()
            if threads is None:
                threads = max(1, cores // workers) if workers is not None else 1
            if workers is None:
                workers = max(1, cores // threads)
            if workers * threads > cores:
                raise BranchfilterValueError(
                    f"{workers} workers x {threads} threads need {workers * threads} cores; "
                    f"this machine has {cores} (lower workers or threads_per_worker)"
                )
            start_local_ray(workers * threads)
        else:
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
            ray.init(address=address, logging_level=logging.ERROR)
        started = True
    cpus = int(ray.cluster_resources().get("CPU", 1))
    threads = threads or 1
    workers = workers or max(1, cpus // threads)
    return ray, time.perf_counter() - start, started, workers, threads


def _run_ray(
    ray: Any,
    todo: Sequence[Item],
    options: PipelineOptions,
    out: Path,
    workers: int,
    threads: int,
    batch_size: int | None,
    tracker: _Tracker,
) -> int:
    """Run ``todo`` on Ray Data; returns the number of workers (no more than batches)."""
    if not todo:
        return workers
    if batch_size is None:
        batch_size = max(1, min(16, len(todo) // (4 * workers)))
    blocks = math.ceil(len(todo) / batch_size)
    workers = min(workers, blocks)  # each loads a model: none idle
    context = ray.data.DataContext.get_current()
    context.enable_progress_bars = False
    # One block per batch: Ray Data hands blocks to actors, so this is the unit of balance.
    dataset = ray.data.from_items(
        [{"item": item.to_json()} for item in todo], override_num_blocks=blocks
    )
    with warnings.catch_warnings():
        # Ray 2.60 deprecates passing actor options such as max_restarts, and has no other way
        # yet. An actor that dies is not restarted: its batch fails and the run stops (--resume
        # goes on), where Ray's default would retry a batch that kills its actor forever.
        warnings.filterwarnings("ignore", "`ray_remote_args` is deprecated", DeprecationWarning)
        dataset = dataset.map_batches(
            _RayWorker,
            fn_constructor_kwargs={"options": options, "out": str(out), "threads": threads},
            batch_size=batch_size,
            batch_format="numpy",
            compute=ray.data.ActorPoolStrategy(size=workers),
            num_cpus=threads,
            max_restarts=0,
        )
    try:
        for batch in dataset.iter_batches(batch_size=None, batch_format="numpy"):
            for text in batch["row"]:
                row = json.loads(text)
                tracker.finished(row["item"], [row], count_frames=True)
    except ray.exceptions.RayError as exc:
        # Items fail one by one inside the workers; this is Ray itself (a worker died).
        tracker.stopped = f"Ray stopped: {str(exc).strip().splitlines()[0]}"
    return workers


def _write_summary(out: Path, rows: list[dict[str, Any]]) -> list[Path]:
    """Write ``summary.csv`` and, with pyarrow, ``summary.parquet``, atomically."""
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(COLUMNS), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    written = [out / "summary.csv"]
    write_bytes_atomically(written[0], text.getvalue().encode())
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return written
    schema = pa.schema([(name, pa.type_for_alias(kind)) for name, kind in COLUMNS.items()])
    table = pa.Table.from_pylist(rows, schema=schema)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    written.append(out / "summary.parquet")
    write_bytes_atomically(written[1], sink.getvalue().to_pybytes())
    return written


# --- the command line ---------------------------------------------------------------------


def add_batch_parser(commands: Any) -> argparse.ArgumentParser:
    """Add the ``batch`` subcommand to ``commands`` (``branchfilter``'s subparsers)."""
    parser: argparse.ArgumentParser = commands.add_parser(
        "batch",
        help="run the pipeline over many images and videos, on this machine or on Ray",
        description=(
            "Run the network and the filter over images, folders (recursively), videos and "
            "globs. Each file is an item: OUT/REL/ gets what 'branchfilter run FILE' writes, "
            "REL being the file's path relative to the inputs' common folder; "
            "OUT/summary.parquet (with pyarrow) and OUT/summary.csv hold one row per frame. "
            "A file that cannot be read becomes a row with its error and the batch goes on "
            "(exit code 2 at the end). Every file is written atomically, an item's done "
            "marker (OUT/.batch/REL.json) last; --resume skips the items it marks complete."
        ),
    )
    parser.add_argument(
        "inputs",
        nargs="+",
        metavar="INPUT",
        help="image or video files, folders (searched recursively) or globs ('**' for any "
        "depth; quote them)",
    )
    _add_output_option(parser, "branchfilter-batch")
    parser.add_argument(
        "--engine",
        choices=ENGINES,
        default="local",
        help="local: this process, one pipeline, the items in turn; ray: Ray Data, one "
        "pipeline per worker (pip install 'branchfilter[ray]') (default: %(default)s)",
    )
    parser.add_argument(
        "--workers",
        type=_threads,
        metavar="N",
        help="Ray workers (default: the cluster's CPUs / --threads-per-worker)",
    )
    parser.add_argument(
        "--address",
        metavar="ADDR",
        help="an existing Ray cluster: auto, or ray://HOST:10001 (default: start a local Ray "
        "with WORKERS x THREADS CPUs on 127.0.0.1)",
    )
    parser.add_argument(
        "--threads-per-worker",
        type=_threads,
        metavar="T",
        help="threads of each pipeline, for ONNX Runtime and then the filter (default: local, "
        "every core; ray, cores / workers, else 1)",
    )
    parser.add_argument(
        "--batch-size",
        type=_threads,
        metavar="N",
        help="items per Ray Data batch (default: about four batches per worker, at most 16)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="skip the items whose outputs a run with the same options completed",
    )
    add_model_options(parser)
    add_filter_options(parser)
    return parser


def batch_command(args: argparse.Namespace) -> int:
    """Carry out ``branchfilter batch`` for the parsed ``args``; returns the exit code."""
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET, as run
    out = args.outdir or Path("branchfilter-batch")
    try:
        summary = run(
            args.inputs,
            out,
            engine=args.engine,
            workers=args.workers,
            address=args.address,
            threads_per_worker=args.threads_per_worker,
            batch_size=args.batch_size,
            resume=args.resume,
            progress=True,
            options=PipelineOptions.from_args(args),
        )
    except (OSError, ValueError, ImportError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    print(_report(summary))
    if summary.interrupted or summary.stopped:
        why = "interrupted" if summary.interrupted else f"error: {summary.stopped}"
        print(f"{PROG}: {why}; run again with --resume to go on", file=sys.stderr)
    return summary.exit_code


def _report(summary: BatchSummary) -> str:
    frames = f"{summary.frames} frame{'s' * (summary.frames != 1)}"
    lines = [
        f"{summary.items} items: {summary.items - summary.resumed} run ({frames}), "
        f"{summary.resumed} resumed, {summary.failed} failed",
        f"{summary.frames_per_second:.2f} frames/s with {summary.workers} x "
        f"{summary.threads_per_worker} threads ({summary.engine} engine, models loading "
        "included" + (f"; Ray started in {summary.startup_s:.1f} s)" if summary.startup_s else ")"),
        f"summary: {', '.join(str(p) for p in summary.files)}; each item's outputs in "
        f"{summary.files[0].parent}/<its path>/",
    ]
    return "\n".join(lines)
