"""The perception pipeline of the paper's Figure 1: RGB frame -> segmentation network -> filter.

:class:`Pipeline` runs an ONNX model in ONNX Runtime (TensorRT, CUDA or the CPU), turns its
logits into a branch mask and hands that to the topology-guided structural filter
(:class:`branchfilter.Filter`). The model must follow ``docs/model-format.md`` (what
``branchseg.export`` writes): one input ``image`` (normalized RGB, NCHW ``float32``, height and
width multiples of the model's stride), one output ``logits`` at input resolution, and the
``branchfilter.*`` metadata; anything else is refused with a :class:`ModelError` that says what
is wrong.

ONNX Runtime is imported on first use, so ``import branchfilter`` stays quick for filter-only
users.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import time
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ._api import Filter, default_threads
from ._core import __version__
from ._types import FilterResult
from ._validation import check_bool, check_choice, check_float, check_int, check_threads
from .errors import BranchfilterTypeError, BranchfilterValueError, ModelError
from .graph import BranchGraph
from .overlay import BACKGROUND, render_overlay
from .temporal import REQUIRED_LAYERS, FrameHealth, TemporalFilter, TemporalParams, TemporalResult

__all__ = [
    "AVERAGED_INPUT_SCALE",
    "DEFAULT_INPUT_SCALE",
    "FORMAT_VERSION",
    "INPUT_SCALES",
    "MIN_OPSET",
    "PROVIDERS",
    "InputScale",
    "ModelError",
    "ModelInfo",
    "Pipeline",
    "PipelineResult",
    "check_input_scale",
    "default_model_path",
    "library_versions",
    "overlay_on_image",
    "provider_config",
    "read_model_info",
    "scale_factors",
    "scale_text",
]

#: The version of docs/model-format.md this module reads.
FORMAT_VERSION = 1
#: The oldest ONNX opset (default domain) the format allows.
MIN_OPSET = 17
#: ``provider=`` choices and the ONNX Runtime execution providers they stand for, fastest first.
#: "auto" tries them in this order and uses the first ones this ONNX Runtime build offers.
PROVIDERS: dict[str, str] = {
    "tensorrt": "TensorrtExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "cpu": "CPUExecutionProvider",
}
#: The default model, shipped in the package (``branchfilter/models/``).
DEFAULT_MODEL = ("models", "branchseg.onnx")
_METADATA_KEYS = ("format", "mean", "std", "stride", "classes", "config")
#: ``precision=`` choices: the model file as given, or its INT8 form beside it (``branchseg
#: quantize`` writes ``<stem>.int8.onnx``).
PRECISIONS = ("fp32", "int8")
_INPUT, _OUTPUT = "image", "logits"
#: ``input_scale=`` default: the network sees the frame at 1.5 times its size, which measured
#: best end to end on 720p frames (``docs/e2e-quality.md``, "Input scale").
DEFAULT_INPUT_SCALE = 1.5
#: The smallest and largest ``input_scale``.
INPUT_SCALES = (0.25, 4.0)
#: An ``input_scale`` value: one factor, or several whose logits are averaged.
InputScale = float | tuple[float, ...]
#: Averaged input scales that scored higher than the default end to end
#: (``docs/e2e-quality.md``, "Input scale"), at 2.4 times its time (``docs/performance.md``).
AVERAGED_INPUT_SCALE = (1.25, 2.0)


def check_input_scale(value: object) -> InputScale:
    """``value`` as an ``input_scale``: one number in :data:`INPUT_SCALES`, or a list, tuple or
    1-D array of distinct such numbers (a tuple of two or more; one item is that number).

    Raises
    ------
    TypeError
        Not a number, or a sequence holding something else.
    ValueError
        A factor out of range, an empty sequence or a factor given twice.
    """
    if isinstance(value, np.ndarray) and value.ndim == 1:
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        return check_float("input_scale", value, *INPUT_SCALES)
    scales = tuple(check_float("input_scale", item, *INPUT_SCALES) for item in value)
    if not scales:
        raise BranchfilterValueError("input_scale must hold at least one factor, got none")
    if len(set(scales)) != len(scales):
        raise BranchfilterValueError(
            f"input_scale must not repeat a factor, got {', '.join(f'{s:g}' for s in scales)}"
        )
    return scales[0] if len(scales) == 1 else scales


def scale_factors(scale: InputScale) -> tuple[float, ...]:
    """The factors of an (already checked) ``input_scale``, one or several."""
    return scale if isinstance(scale, tuple) else (scale,)


def scale_text(scale: InputScale) -> str:
    """``scale`` as the CLI writes it: ``1.5``, or ``1.25,2`` for several."""
    return ",".join(f"{s:g}" for s in scale_factors(scale))


@dataclass(frozen=True)
class ModelInfo:
    """What a model file declares about itself (its ``branchfilter.*`` metadata).

    Attributes
    ----------
    path : Path
        The model file.
    sha256 : str
        Hex digest of the file's bytes, for the record.
    opset : int
        The ONNX opset of the default domain.
    mean, std : tuple of float
        Normalization, RGB, on the 0..1 scale: the network sees ``(pixel / 255 - mean) / std``.
    stride : int
        Input height and width must be multiples of it (the pipeline pads).
    classes : tuple of str
        Class names, index 0 background.
    branch_index : int
        ``classes.index("branch")``: the mask is ``argmax(logits) == branch_index``.
    config : dict
        The exporter's description of the model (free form).
    quantization : dict or None
        How an INT8 model was made (``branchseg quantize``); None for a float model.
    """

    path: Path
    sha256: str
    opset: int
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    stride: int
    classes: tuple[str, ...]
    branch_index: int
    config: dict[str, Any] = field(default_factory=dict)
    quantization: dict[str, Any] | None = None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return {
            "path": str(self.path),
            "sha256": self.sha256,
            "opset": self.opset,
            "mean": list(self.mean),
            "std": list(self.std),
            "stride": self.stride,
            "classes": list(self.classes),
            "config": self.config,
            "quantization": self.quantization,
        }


def default_model_path() -> Path:
    """Path of the model shipped in the package, ``branchfilter/models/branchseg.onnx``.

    Raises
    ------
    FileNotFoundError
        If the installed package has no model file.
    """
    resource = files("branchfilter").joinpath(*DEFAULT_MODEL)
    if not isinstance(resource, Path) or not resource.is_file():
        raise FileNotFoundError(
            f"the default model is missing from the installed package (expected {resource}); "
            "pass the path of an exported model instead (branchseg export)"
        )
    return resource


def int8_model_path(model: str | os.PathLike[str] | None = None) -> Path:
    """The INT8 form of ``model`` (default the shipped one): ``<stem>.int8.onnx`` beside it.

    Raises
    ------
    ModelError
        If there is no such file: ``branchseg quantize`` writes one.
    """
    path = default_model_path() if model is None else Path(model)
    int8 = path.with_name(f"{path.stem}.int8.onnx")
    if not int8.is_file():
        raise ModelError(
            f"precision='int8' needs {int8.name} beside {path} and there is none; make it with "
            f"'python -m branchseg quantize {path} --data DATA' (training package)"
        )
    return int8


def read_model_info(path: str | os.PathLike[str]) -> ModelInfo:
    """Read and check the opset and ``branchfilter.*`` metadata of an ONNX model file.

    The file is parsed with a minimal protobuf reader (the ``onnx`` package is not a runtime
    dependency); the graph itself is checked when ONNX Runtime loads it (:class:`Pipeline`).

    Parameters
    ----------
    path : str or path-like
        An ONNX model written by ``branchseg.export`` (``docs/model-format.md``).

    Returns
    -------
    ModelInfo

    Raises
    ------
    FileNotFoundError, IsADirectoryError, OSError
        A missing, folder or unreadable path.
    ModelError
        A file that is not an ONNX model, an opset below 17, or missing or malformed metadata.
    """
    info, _ = _load_model(Path(path))
    return info


def _load_model(path: Path) -> tuple[ModelInfo, bytes]:
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder, not an ONNX model file")
    if not path.exists():
        raise FileNotFoundError(f"no such model file: {path}")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise OSError(f"cannot open {path}: {exc.strerror or exc}") from exc
    try:
        opsets, metadata = _scan_model_proto(data)
    except ValueError as exc:
        raise ModelError(f"{path} is not an ONNX model ({exc})") from exc
    opset = opsets.get("", opsets.get("ai.onnx"))
    if opset is None or opset < MIN_OPSET:
        raise ModelError(
            f"{path} uses ONNX opset {opset}; the model format needs opset {MIN_OPSET} or later"
        )
    fields = _check_metadata(path, metadata)
    info = ModelInfo(path=path, sha256=hashlib.sha256(data).hexdigest(), opset=opset, **fields)
    return info, data


def _varint(data: bytes, pos: int) -> tuple[int, int]:
    """Decode the protobuf varint at ``pos``; returns it and the position after it."""
    value = shift = 0
    while True:
        if pos >= len(data) or shift > 63:
            raise BranchfilterValueError("malformed protobuf varint")
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if not byte & 0x80:
            return value, pos


def _fields(data: bytes) -> Iterable[tuple[int, int | bytes]]:
    """The (field number, value) pairs of one protobuf message; LEN values as bytes."""
    pos = 0
    while pos < len(data):
        tag, pos = _varint(data, pos)
        number, wire = tag >> 3, tag & 7
        value: int | bytes
        if number == 0:
            raise BranchfilterValueError("protobuf field number 0")
        if wire == 0:
            value, pos = _varint(data, pos)
        elif wire in (1, 5):
            end = pos + (8 if wire == 1 else 4)
            value, pos = int.from_bytes(data[pos:end], "little"), end
        elif wire == 2:
            length, pos = _varint(data, pos)
            value, pos = data[pos : pos + length], pos + length
        else:
            raise BranchfilterValueError(f"unsupported protobuf wire type {wire}")
        if pos > len(data):
            raise BranchfilterValueError("truncated protobuf message")
        yield number, value


def _scan_model_proto(data: bytes) -> tuple[dict[str, int], dict[str, str]]:
    """Opsets (domain -> version) and metadata_props of a serialized ``onnx.ModelProto``.

    Field numbers from onnx.proto: 7 graph, 8 opset_import (1 domain, 2 version), 14
    metadata_props (1 key, 2 value).
    """
    opsets: dict[str, int] = {}
    metadata: dict[str, str] = {}
    has_graph = False
    for number, value in _fields(data):
        if number == 7:
            has_graph = isinstance(value, bytes)
        elif number in (8, 14):
            if not isinstance(value, bytes):
                raise BranchfilterValueError("malformed ModelProto")
            entry = {n: v for n, v in _fields(value)}
            if number == 8:
                domain, version = entry.get(1, b""), entry.get(2, 1)
                if not isinstance(domain, bytes) or not isinstance(version, int):
                    raise BranchfilterValueError("malformed opset_import")
                opsets[domain.decode("utf-8", "replace")] = version
            else:
                key, text = entry.get(1, b""), entry.get(2, b"")
                if not isinstance(key, bytes) or not isinstance(text, bytes):
                    raise BranchfilterValueError("malformed metadata_props")
                metadata[key.decode("utf-8", "replace")] = text.decode("utf-8", "replace")
    if not has_graph:
        raise BranchfilterValueError("no graph found")
    return opsets, metadata


def _check_metadata(path: Path, metadata: dict[str, str]) -> dict[str, Any]:
    """The fields of :class:`ModelInfo` from the metadata, each checked against the format."""
    missing = [f"branchfilter.{k}" for k in _METADATA_KEYS if f"branchfilter.{k}" not in metadata]
    if missing:
        raise ModelError(
            f"{path} has no {', '.join(missing)} metadata: it was not exported by branchseg "
            "(see docs/model-format.md)"
        )

    def bad(key: str, expected: str) -> ModelError:
        return ModelError(
            f"{path}: metadata branchfilter.{key} must be {expected}, "
            f"got {metadata[f'branchfilter.{key}']!r}"
        )

    def parse(key: str, expected: str) -> Any:
        try:
            return json.loads(metadata[f"branchfilter.{key}"])
        except json.JSONDecodeError:
            raise bad(key, expected) from None

    version = parse("format", f"the format version {FORMAT_VERSION}")
    if type(version) is not int or version != FORMAT_VERSION:
        raise bad("format", f"the format version {FORMAT_VERSION}")
    triples = {}
    for key, low, expected in (
        ("mean", 0.0, "a JSON list of 3 numbers in 0..1"),
        ("std", math.ulp(0.0), "a JSON list of 3 positive numbers"),
    ):
        values = parse(key, expected)
        if (
            not isinstance(values, list)
            or len(values) != 3
            or not all(type(v) in (int, float) and math.isfinite(v) and v >= low for v in values)
            or (key == "mean" and not all(v <= 1 for v in values))
        ):
            raise bad(key, expected)
        triples[key] = tuple(float(v) for v in values)
    stride = parse("stride", "a positive integer")
    if type(stride) is not int or stride < 1:
        raise bad("stride", "a positive integer")
    classes = parse("classes", 'a JSON list of class names starting with "background"')
    if (
        not isinstance(classes, list)
        or len(classes) < 2
        or not all(isinstance(c, str) for c in classes)
        or len(set(classes)) != len(classes)
        or classes[0] != "background"
    ):
        raise bad("classes", 'a JSON list of distinct class names starting with "background"')
    if "branch" not in classes:
        raise bad("classes", 'a list of class names that includes "branch"')
    config = parse("config", "a JSON object")
    if not isinstance(config, dict):
        raise bad("config", "a JSON object")
    quantization = None
    if "branchfilter.quantization" in metadata:
        quantization = parse("quantization", "a JSON object")
        if not isinstance(quantization, dict):
            raise bad("quantization", "a JSON object")
    return {
        "mean": triples["mean"],
        "std": triples["std"],
        "stride": stride,
        "classes": tuple(classes),
        "branch_index": classes.index("branch"),
        "config": config,
        "quantization": quantization,
    }


def provider_config(
    provider: str = "auto",
    *,
    available: Sequence[str] | None = None,
    device_id: int = 0,
    trt_cache_dir: str | os.PathLike[str] | None = None,
    trt_fp16: bool = True,
) -> list[tuple[str, dict[str, Any]]]:
    """The ONNX Runtime execution providers, with their options, for a ``provider=`` choice.

    Parameters
    ----------
    provider : {"auto", "tensorrt", "cuda", "cpu"}
        "auto": every provider of :data:`PROVIDERS` this ONNX Runtime offers, fastest first.
        "tensorrt" (then CUDA for the nodes TensorRT cannot take, then the CPU), "cuda" (then
        the CPU) or "cpu". A provider that is asked for but not offered is left out with a
        ``RuntimeWarning``: the CPU always remains.
    available : sequence of str, optional
        The providers to choose from; default ``onnxruntime.get_available_providers()``.
    device_id : int
        The GPU for TensorRT and CUDA.
    trt_cache_dir : str or path-like, optional
        Where TensorRT keeps its engines and timing cache, so that only the first run of a model
        at a new input size builds an engine (minutes on a Jetson); default
        ``$XDG_CACHE_HOME/branchfilter/tensorrt`` (``~/.cache/...``).
    trt_fp16 : bool
        Let TensorRT use FP16 kernels (the paper's deployment setting).

    Returns
    -------
    list of (str, dict)
        Provider names and options, in order, for ``onnxruntime.InferenceSession(providers=...)``.

    Raises
    ------
    ValueError
        For an unknown ``provider``.

    Examples
    --------
    >>> [name for name, _ in provider_config("auto", available=["CPUExecutionProvider"])]
    ['CPUExecutionProvider']
    >>> config = provider_config("cuda", available=list(PROVIDERS.values()), device_id=1)
    >>> config[0]
    ('CUDAExecutionProvider', {'device_id': 1})
    """
    choices = ("auto", *PROVIDERS)
    if provider not in choices:
        raise BranchfilterValueError(
            f"provider must be one of {', '.join(choices)}; got {provider!r}"
        )
    device_id = check_int("device_id", device_id, 0, 1024)
    if available is None:
        available = _onnxruntime().get_available_providers()
    order = list(PROVIDERS)
    wanted = order if provider == "auto" else order[order.index(provider) :]
    cache = Path(trt_cache_dir) if trt_cache_dir is not None else _default_trt_cache()
    options: dict[str, dict[str, Any]] = {
        "tensorrt": {
            "device_id": device_id,
            "trt_fp16_enable": bool(trt_fp16),
            "trt_engine_cache_enable": True,
            "trt_engine_cache_path": str(cache),
            "trt_timing_cache_enable": True,
            "trt_timing_cache_path": str(cache),
        },
        "cuda": {"device_id": device_id},
        "cpu": {},
    }
    chosen = [
        (PROVIDERS[name], options[name])
        for name in wanted
        if name == "cpu" or PROVIDERS[name] in available
    ]
    if provider != "auto" and chosen[0][0] != PROVIDERS[provider]:
        warnings.warn(
            f"ONNX Runtime here has no {PROVIDERS[provider]} (it offers {', '.join(available)}); "
            f"running on {chosen[0][0]}",
            RuntimeWarning,
            stacklevel=2,
        )
    return chosen


def _default_trt_cache() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "branchfilter" / "tensorrt"


def _make_folder(path: Path, what: str) -> None:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"cannot create {what} folder {path}: {exc.strerror or exc}") from exc


def _onnxruntime() -> Any:
    """The onnxruntime module, imported on first use (it takes ~0.15 s to import)."""
    import onnxruntime  # type: ignore[import-untyped]

    return onnxruntime


def _check_rgb(image: object) -> NDArray[np.uint8]:
    """``image`` itself, once it is checked to be an RGB uint8 frame."""
    if not isinstance(image, np.ndarray):
        raise BranchfilterTypeError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise BranchfilterTypeError(f"image must have dtype uint8 (RGB 0..255), got {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3 or 0 in image.shape:
        raise BranchfilterValueError(
            f"image must have shape (H, W, 3) with H, W >= 1 (RGB), got {image.shape}"
        )
    return image


def _resampling(factor: float) -> int:
    """OpenCV's interpolation for resizing by ``factor``: bilinear up, area average down."""
    return cv2.INTER_LINEAR if factor > 1.0 else cv2.INTER_AREA


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


@dataclass(frozen=True, eq=False)
class PipelineResult:
    """The output of :class:`Pipeline` for one frame.

    Attributes
    ----------
    mask : ndarray of bool, shape (H, W)
        The network's branch mask (``argmax == branch``), at the frame's size: the filter's
        input. With ``temporal=True`` and ``mask_relief`` or ``mask_smoothing``, steadied by
        :meth:`branchfilter.temporal.TemporalFilter.steady_mask` or
        :meth:`~branchfilter.temporal.TemporalFilter.smooth_mask` (``docs/temporal.md``,
        rule 2).
    filtered : FilterResult
        The filter's layers and statistics for ``mask``; ``filtered.timings`` has its stages.
    timings : dict
        Milliseconds: ``preprocess`` (resizing by ``input_scale``, normalization, padding),
        ``inference`` (ONNX Runtime), ``postprocess`` (crop, logits back to the frame's size,
        argmax), each summed over the input scales, ``segment`` (the three), ``filter``,
        ``temporal``
        (with ``temporal=True``: the weak mask or margin, the steadied mask, the hint and the
        update) and
        ``total``.
    temporal : TemporalResult or None
        With ``Pipeline(temporal=True)``: the stable mask of the sequence and the frame's
        health record (:mod:`branchfilter.temporal`); None otherwise.
    """

    mask: NDArray[np.bool_]
    filtered: FilterResult
    timings: dict[str, float]
    temporal: TemporalResult | None = None

    @property
    def mask_filtered(self) -> NDArray[np.bool_]:
        """The refined mask: branch regions kept as stable. With ``temporal=True`` the
        temporally consistent one; the frame's own decision is :attr:`mask_filtered_frame`."""
        if self.temporal is not None:
            return self.temporal.mask_stable
        return self.filtered.layer("mask_filtered")

    @property
    def mask_filtered_frame(self) -> NDArray[np.bool_]:
        """The per-frame refined mask: the filter's decision on this frame (with ``temporal=True``
        its clearance test had the hysteresis hint of
        :meth:`branchfilter.temporal.TemporalFilter.hint`)."""
        return self.filtered.layer("mask_filtered")

    @property
    def health(self) -> FrameHealth | None:
        """The frame's health record (``temporal=True``), else None."""
        return None if self.temporal is None else self.temporal.health

    def branches(self, *, threads: int | None = None) -> BranchGraph:
        """The branch graph of the frame: :meth:`FilterResult.branches` of ``filtered``."""
        return self.filtered.branches(threads=threads)


class Pipeline:
    """RGB frame in, branch mask and filtered mask out: the network in ONNX Runtime + the filter.

    Parameters
    ----------
    model : str or path-like, optional
        An ONNX model in the format of ``docs/model-format.md``; default the model shipped in
        the package (:func:`default_model_path`).
    provider : {"auto", "tensorrt", "cuda", "cpu"}
        Execution providers, as :func:`provider_config` chooses them. When a GPU provider is
        offered but fails to start (no device, missing CUDA libraries), the model runs on the
        CPU with a ``RuntimeWarning``. :attr:`providers` says what runs.
    threads : int, optional
        Cores to use; default :func:`branchfilter.default_threads` (the affinity mask, or
        ``$BRANCHFILTER_NUM_THREADS``). Segmentation and filter run one after the other, so
        each gets all of them: ONNX Runtime's intra-op pool (``threads`` including the calling
        thread, no inter-op pool, no spinning once an inference ends, which would take the cores
        from the filter) and then the filter's workers.
    layers : iterable of str, optional
        The filter layers to compute (:func:`branchfilter.filter_mask`); default all.
        ``"branches"`` adds those :meth:`PipelineResult.branches` reads.
    device_id : int
        GPU for TensorRT and CUDA.
    trt_cache_dir : str or path-like, optional
        TensorRT engine and timing cache (:func:`provider_config`).
    precision : {"fp32", "int8"}
        ``"int8"`` runs the INT8 form of ``model`` (:func:`int8_model_path`), for CPU
        throughput; ``"fp32"`` runs ``model`` itself.
    preset : {"default", "paper"}, optional
        The filter's parameter set (:data:`branchfilter.PRESETS`), which ``params`` override.
    temporal : bool or TemporalParams
        True (or the parameters to use): the frames are one video, in order, and
        :attr:`PipelineResult.mask_filtered` is decided from the current frame and the recent
        past (:class:`branchfilter.temporal.TemporalFilter`), with a health record per frame;
        the filter's clearance test gets hysteresis (``docs/temporal.md``). Call :meth:`reset`
        before another video. Default False: every frame on its own.
    input_scale : float or sequence of float
        The network sees the frame resized by this factor (0.25..4), and its logits are
        resized back to the frame: a larger scale finds thinner and closer branches, at a cost
        that grows with its square. The default 1.5 measured best end to end on 720p frames
        (``docs/e2e-quality.md``); 1 is the model's native resolution, as in the paper.
        Several distinct factors: the network runs at each, and the mask is the argmax of the
        mean of their logits, which keeps more safe branch end to end, at the sum of their
        costs (``(1.25, 2)``: 2.4 times the default's time).
    mirror : bool
        True: the network also runs on the frame mirrored left to right (at each input
        scale), and its logits, mirrored back, are averaged in: test-time augmentation at
        twice the network's work. Default False.
    **params
        The filter's parameters (:class:`branchfilter.FilterParams`).

    Attributes
    ----------
    model : ModelInfo
        The model's file, hash and metadata.
    providers : list of str
        The execution providers ONNX Runtime runs the model with, in order of preference.
    threads : int
        Cores used by ONNX Runtime and by the filter.
    input_scale : float or tuple of float
        The factor the network's input is resized by, or the factors whose logits are
        averaged (two or more).
    mirror : bool
        Whether the mirrored frame's logits are averaged in.
    params : FilterParams
        The filter's parameters.
    temporal : TemporalFilter or None
        The temporal state with ``temporal=True``.

    Raises
    ------
    FileNotFoundError
        A missing model file (or no shipped model when ``model`` is None).
    ModelError
        A file that is not a model of the format: not ONNX, old opset, missing or bad metadata,
        wrong input or output, a ``logits`` output whose class count differs from the metadata.
    TypeError, ValueError
        Bad filter parameters, threads or provider.

    Notes
    -----
    A pipeline keeps a padded input buffer between frames of the same size; use one per
    thread.

    Examples
    --------
    >>> import numpy as np
    >>> pipeline = Pipeline(threads=1)                         # the shipped model
    >>> out = pipeline(np.zeros((90, 160, 3), np.uint8))       # an RGB frame
    >>> out.mask.shape, out.mask_filtered.dtype
    ((90, 160), dtype('bool'))
    >>> sorted(out.timings)
    ['filter', 'inference', 'postprocess', 'preprocess', 'segment', 'total']
    """

    def __init__(
        self,
        model: str | os.PathLike[str] | None = None,
        *,
        provider: str = "auto",
        threads: int | None = None,
        layers: Iterable[str] | None = None,
        device_id: int = 0,
        trt_cache_dir: str | os.PathLike[str] | None = None,
        precision: str = "fp32",
        preset: str | None = None,
        temporal: bool | TemporalParams = False,
        input_scale: float | Sequence[float] = DEFAULT_INPUT_SCALE,
        mirror: bool = False,
        **params: Any,
    ) -> None:
        self.input_scale: InputScale = check_input_scale(input_scale)
        self.mirror = check_bool("mirror", mirror)
        checked = check_threads(threads)
        self.threads: int = default_threads() if checked is None else checked
        self.temporal: TemporalFilter | None = None
        if isinstance(temporal, TemporalParams):
            self.temporal = TemporalFilter(temporal)
        elif not isinstance(temporal, (bool, np.bool_)):
            raise BranchfilterTypeError(
                f"temporal must be a bool or a TemporalParams, got {type(temporal).__name__}"
            )
        elif temporal:
            self.temporal = TemporalFilter()
        if self.temporal is not None and layers is not None and not isinstance(layers, str):
            # The temporal step reads these layers; the others stay as asked.
            asked = list(layers)
            layers = [*asked, *(n for n in REQUIRED_LAYERS if n not in asked)]
        self._filter = Filter(preset=preset, layers=layers, threads=self.threads, **params)
        self.params = self._filter.params
        chosen = provider_config(provider, device_id=device_id, trt_cache_dir=trt_cache_dir)
        for name, options in chosen:
            if name == PROVIDERS["tensorrt"]:
                _make_folder(Path(options["trt_engine_cache_path"]), "the TensorRT cache")
        path = default_model_path() if model is None else Path(model)
        if check_choice("precision", precision, PRECISIONS) == "int8":
            path = int8_model_path(path)
        self.model, data = _load_model(path)
        self._session = self._start_session(data, chosen)
        self.providers: list[str] = list(self._session.get_providers())
        self._check_graph()
        stride = self.model.stride
        std = np.asarray(self.model.std, np.float64)
        # (pixel / 255 - mean) / std as one multiply-add per pixel, in float32.
        self._gain = (1.0 / (255.0 * std)).astype(np.float32)
        self._offset = (-np.asarray(self.model.mean, np.float64) / std).astype(np.float32)
        self._stride = stride
        self._buffer: NDArray[np.float32] = np.zeros((1, 3, 0, 0), np.float32)

    def _start_session(self, data: bytes, chosen: list[tuple[str, dict[str, Any]]]) -> Any:
        ort = _onnxruntime()
        options = ort.SessionOptions()
        options.intra_op_num_threads = self.threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # Spinning intra-op threads would keep the cores busy while the filter runs next.
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        options.log_severity_level = 3  # errors only: our own messages say what matters
        names = [name for name, _ in chosen]
        try:
            # ONNX Runtime's own fallback prints to stdout; this one warns once instead.
            return ort.InferenceSession(
                data,
                options,
                providers=names,
                provider_options=[opts for _, opts in chosen],
                enable_fallback=0,
            )
        # ONNX Runtime's exceptions share no base class below Exception.
        except Exception as exc:
            if names == [PROVIDERS["cpu"]]:
                raise ModelError(
                    f"ONNX Runtime cannot load {self.model.path}: {_first_line(exc)}"
                ) from exc
            warnings.warn(
                f"could not start {', '.join(names[:-1])} ({_first_line(exc)}); running on the CPU",
                RuntimeWarning,
                stacklevel=3,
            )
            return self._start_session(data, [(PROVIDERS["cpu"], {})])

    def _check_graph(self) -> None:
        path, classes = self.model.path, len(self.model.classes)
        inputs, outputs = self._session.get_inputs(), self._session.get_outputs()
        if [i.name for i in inputs] != [_INPUT] or [o.name for o in outputs] != [_OUTPUT]:
            raise ModelError(
                f"{path} has inputs {[i.name for i in inputs]} and outputs "
                f"{[o.name for o in outputs]}; the format needs one input {_INPUT!r} and one "
                f"output {_OUTPUT!r}"
            )
        image, logits = inputs[0], outputs[0]
        for arg, channels in ((image, 3), (logits, classes)):
            shape = arg.shape
            if arg.type != "tensor(float)" or len(shape) != 4:
                raise ModelError(
                    f"{path}: {arg.name!r} is a {arg.type} of shape {shape}; "
                    "the format needs float32 (batch, channels, height, width)"
                )
            if isinstance(shape[1], int) and shape[1] != channels:
                what = "3 (RGB)" if arg is image else f"{classes}: {self.model.classes}"
                raise ModelError(f"{path}: {arg.name!r} has {shape[1]} channels; expected {what}")

    def _input(self, image: NDArray[np.uint8]) -> tuple[NDArray[np.float32], int, int]:
        """Normalize ``image`` into the padded input buffer (reused for frames of one size)."""
        height, width = image.shape[:2]
        stride = self._stride
        padded = (1, 3, -(-height // stride) * stride, -(-width // stride) * stride)
        if self._buffer.shape != padded:
            # The bottom and right padding are zeros after normalization, and stay zero: only
            # the image area is written below.
            self._buffer = np.zeros(padded, np.float32)
        for channel in range(3):
            plane = self._buffer[0, channel, :height, :width]
            np.multiply(image[..., channel], self._gain[channel], out=plane, casting="unsafe")
            plane += self._offset[channel]
        return self._buffer, height, width

    def _scores(self, image: object) -> tuple[NDArray[np.float32], dict[str, float]]:
        """The logits of ``image`` at its own size, and the milliseconds of ``preprocess``,
        ``inference`` and ``postprocess`` (so far) they took.

        The network runs on the frame resized by each ``input_scale`` (bilinear up, area
        average down), and with ``mirror`` on its mirror image too; its logits come back to
        the frame's size the other way round (and mirrored back), and several are averaged.
        """
        last = time.perf_counter()
        frame = _check_rgb(image)
        height, width = frame.shape[:2]
        scales = scale_factors(self.input_scale)
        spent = dict.fromkeys(("preprocess", "inference", "postprocess"), 0.0)
        total: NDArray[np.float32] | None = None
        flips = (False, True) if self.mirror else (False,)
        for scale in scales:
            seen: NDArray[np.uint8] = frame
            if scale != 1.0:
                size = (max(1, round(width * scale)), max(1, round(height * scale)))
                resized = cv2.resize(frame, size, interpolation=_resampling(scale))
                seen = np.asarray(resized, np.uint8)
            for flip in flips:
                # Mirrored views, never copies: _input copies into the network's buffer, and
                # cv2.resize and np.add read strided arrays.
                batch, seen_height, seen_width = self._input(seen[:, ::-1] if flip else seen)
                normalized = time.perf_counter()
                scores = self._infer(batch)[0, :, :seen_height, :seen_width]
                if flip:
                    scores = scores[:, :, ::-1]
                inferred = time.perf_counter()
                if seen is not frame:
                    back = _resampling(1.0 / scale)
                    scores = np.stack(
                        [cv2.resize(plane, (width, height), interpolation=back) for plane in scores]
                    )
                total = scores if total is None else np.add(total, scores, out=total)
                done = time.perf_counter()
                spent["preprocess"] += (normalized - last) * 1e3
                spent["inference"] += (inferred - normalized) * 1e3
                spent["postprocess"] += (done - inferred) * 1e3
                last = done
        assert total is not None  # check_input_scale: at least one scale
        views = len(scales) * len(flips)
        if views > 1:
            total *= np.float32(1.0 / views)
            spent["postprocess"] += (time.perf_counter() - last) * 1e3
        return total, spent

    def segment_timed(self, image: NDArray[np.uint8]) -> tuple[NDArray[np.bool_], dict[str, float]]:
        """:meth:`segment`, and the time each step took.

        Returns
        -------
        mask : ndarray of bool, shape (H, W)
            As :meth:`segment`.
        timings : dict
            Milliseconds: ``preprocess``, ``inference``, ``postprocess`` and ``segment``
            (the three).
        """
        mask, _, timings = self._segment(image)
        return mask, timings

    def _segment(
        self, image: NDArray[np.uint8]
    ) -> tuple[NDArray[np.bool_], NDArray[np.float32], dict[str, float]]:
        """The branch mask, the logits at the frame's size and the timings."""
        scores, timings = self._scores(image)
        thresholded = time.perf_counter()
        mask = self._branch_mask(scores, 0.0)
        timings["postprocess"] += (time.perf_counter() - thresholded) * 1e3
        timings["segment"] = sum(timings.values())
        return mask, scores, timings

    def _steady(
        self, temporal: TemporalFilter, mask: NDArray[np.bool_], scores: NDArray[np.float32]
    ) -> tuple[NDArray[np.bool_], float]:
        """The mask the temporal mode filters (rule 2 of ``docs/temporal.md``), and the ms
        its weak mask or margin took to make."""
        params = temporal.params
        start = time.perf_counter()
        if params.mask_relief > 0:
            weak = self._branch_mask(scores, params.mask_relief)
            made = (time.perf_counter() - start) * 1e3
            return temporal.steady_mask(mask, weak), made
        if params.mask_smoothing > 0:
            margin = self._branch_margin(scores)
            made = (time.perf_counter() - start) * 1e3
            return temporal.smooth_mask(mask, margin), made
        return mask, 0.0

    def _infer(self, batch: NDArray[np.float32]) -> NDArray[np.float32]:
        """The session's logits for the padded ``batch``, shape checked."""
        try:
            (logits,) = self._session.run([_OUTPUT], {_INPUT: batch})
        except Exception as exc:  # as in _start_session: ONNX Runtime's errors
            raise RuntimeError(
                f"ONNX Runtime failed on an input of shape {batch.shape}: {_first_line(exc)}"
            ) from exc
        expected = (1, len(self.model.classes), *batch.shape[2:])
        if logits.shape != expected:
            raise ModelError(
                f"{self.model.path}: 'logits' has shape {logits.shape} for an input of shape "
                f"{batch.shape}; the format needs {expected} (one channel per class "
                f"{self.model.classes}, at input resolution)"
            )
        return logits

    def logits(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        """The network's logits for one RGB frame, at the frame's size (the network ran on the
        frame resized by ``input_scale``; its logits are resized back).

        Parameters
        ----------
        image : ndarray of uint8, shape (H, W, 3)
            As :meth:`segment`.

        Returns
        -------
        ndarray of float32, shape (classes, H, W)
            One channel per class of ``model.classes``; :meth:`branch_mask` thresholds them.

        Raises
        ------
        TypeError, ValueError, ModelError, RuntimeError
            As :meth:`segment`.
        """
        return self._scores(image)[0]

    def branch_mask(self, logits: NDArray[np.float32], *, relief: float = 0.0) -> NDArray[np.bool_]:
        """The branch mask of :meth:`logits`' output.

        Parameters
        ----------
        logits : ndarray of float32, shape (classes, H, W)
            As :meth:`logits` returns them.
        relief : float
            0: ``argmax == branch`` (:meth:`segment`'s mask). Above 0: the weak mask of the
            temporal mode, the pixels whose branch logit is within ``relief`` of every other
            class's (``docs/temporal.md``, rule 2).

        Returns
        -------
        ndarray of bool, shape (H, W)

        Raises
        ------
        TypeError
            ``logits`` is not a float32 array, or ``relief`` not a number.
        ValueError
            ``logits`` has the wrong number of classes, or ``relief`` is negative or not finite.
        """
        self._check_logits(logits)
        return self._branch_mask(logits, check_float("relief", relief, 0.0))

    def branch_margin(self, logits: NDArray[np.float32]) -> NDArray[np.float32]:
        """The branch logit less the best other class's, per pixel: above 0 where the branch
        class wins, its size how sure the network is (the temporal mode's running mean,
        ``docs/temporal.md``, rule 2).

        Parameters
        ----------
        logits : ndarray of float32, shape (classes, H, W)
            As :meth:`logits` returns them.

        Returns
        -------
        ndarray of float32, shape (H, W)

        Raises
        ------
        TypeError
            ``logits`` is not a float32 array.
        ValueError
            ``logits`` has the wrong number of classes.
        """
        self._check_logits(logits)
        return self._branch_margin(logits)

    def _check_logits(self, logits: object) -> None:
        if not isinstance(logits, np.ndarray) or logits.dtype != np.float32:
            got = getattr(logits, "dtype", type(logits).__name__)
            raise BranchfilterTypeError(f"logits must be a float32 array, got {got}")
        classes = len(self.model.classes)
        if logits.ndim != 3 or logits.shape[0] != classes:
            raise BranchfilterValueError(
                f"logits must have shape ({classes}, H, W) (one channel per class "
                f"{self.model.classes}), got {logits.shape}"
            )

    def _branch_margin(self, scores: NDArray[np.float32]) -> NDArray[np.float32]:
        branch = self.model.branch_index
        others = [scores[i] for i in range(scores.shape[0]) if i != branch]
        best = others[0]
        for other in others[1:]:
            best = cv2.max(best, other)
        return cv2.subtract(scores[branch], best)

    def _branch_mask(self, scores: NDArray[np.float32], relief: float) -> NDArray[np.bool_]:
        """``argmax(scores, axis=0) == branch`` at ``relief`` 0, without an index image; above
        0, the branch score plus ``relief`` beats every other class's.

        argmax takes the first of equal maxima, so at 0 the branch class must beat the classes
        before it strictly and the ones after it at least equally.
        """
        branch = self.model.branch_index
        lifted = scores[branch] + np.float32(relief) if relief > 0 else scores[branch]
        mask: NDArray[np.bool_] | None = None
        for other in range(scores.shape[0]):
            if other == branch:
                continue
            if other < branch or relief > 0:
                wins = lifted > scores[other]
            else:
                wins = lifted >= scores[other]
            mask = wins if mask is None else np.logical_and(mask, wins, out=mask)
        assert mask is not None  # at least two classes, checked with the metadata
        return mask

    def segment(self, image: NDArray[np.uint8]) -> NDArray[np.bool_]:
        """The network's branch mask of one RGB frame.

        Parameters
        ----------
        image : ndarray of uint8, shape (H, W, 3)
            RGB (not OpenCV's BGR: reverse the channels of ``cv2.imread`` output, or read with
            :func:`branchfilter.io.read_image`). Any memory layout; never modified.

        Returns
        -------
        ndarray of bool, shape (H, W)
            True where the branch class has the highest logit (:meth:`logits`, at the frame's
            size).

        Raises
        ------
        TypeError
            Not a numpy ``uint8`` array.
        ValueError
            Not of shape (H, W, 3).
        ModelError
            The model's output does not have the declared shape.
        RuntimeError
            ONNX Runtime failed to run the model.
        """
        return self.segment_timed(image)[0]

    def filter(
        self, mask: NDArray[Any], *, stable_hint: NDArray[Any] | None = None, hint_relief: int = 0
    ) -> FilterResult:
        """Run the pipeline's :class:`branchfilter.Filter` on a mask (as ``filter_mask``, with
        its hysteresis hint)."""
        return self._filter(mask, stable_hint=stable_hint, hint_relief=hint_relief)

    def __call__(self, image: NDArray[np.uint8]) -> PipelineResult:
        """Segment one RGB frame and filter its mask.

        Parameters
        ----------
        image : ndarray of uint8, shape (H, W, 3)
            As :meth:`segment`.

        Returns
        -------
        PipelineResult
            The mask, the filter's result and the time of each stage.
        """
        start = time.perf_counter()
        temporal = self.temporal
        mask, scores, timings = self._segment(image)
        hint, relief, made_ms = None, 0, 0.0
        if temporal is not None:
            # The previous stable mask, moved: hysteresis of the frame's clearance test.
            hint, relief = temporal.hint(image), temporal.params.clearance_relief
            mask, made_ms = self._steady(temporal, mask, scores)
        filter_start = time.perf_counter()
        filtered = self._filter(mask, stable_hint=hint, hint_relief=relief)
        end = time.perf_counter()
        timings["filter"] = (end - filter_start) * 1e3
        result = None
        if temporal is not None:
            result = temporal.update(image, filtered)
            end = time.perf_counter()
            timings["temporal"] = result.time_ms + made_ms
        timings["total"] = (end - start) * 1e3
        return PipelineResult(mask=mask, filtered=filtered, timings=timings, temporal=result)

    def reset(self) -> None:
        """Start a new video: the temporal state forgets the past (nothing without it)."""
        if self.temporal is not None:
            self.temporal.reset()

    def __repr__(self) -> str:
        return (
            f"Pipeline({str(self.model.path)!r}, providers={self.providers!r}, "
            f"threads={self.threads}, input_scale={self.input_scale!r}, mirror={self.mirror}, "
            f"params={self.params!r})"
        )


def library_versions() -> dict[str, str]:
    """Versions of what a pipeline run depends on, for the record."""
    return {
        "branchfilter": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "onnxruntime": _onnxruntime().__version__,
    }


def overlay_on_image(
    image: NDArray[np.uint8],
    result: FilterResult,
    *,
    opacity: float = 0.6,
    branches: BranchGraph | None = None,
) -> NDArray[np.uint8]:
    """The filter's picture (:func:`branchfilter.overlay.render_overlay`) over the RGB frame.

    Parameters
    ----------
    image : ndarray of uint8, shape (H, W, 3)
        The RGB frame the result was computed from.
    result : FilterResult
        Needs the layers ``mask_clean``, ``mask_filtered``, ``skeleton_refined`` and
        ``junctions``.
    opacity : float
        Weight of the overlay's colours over the frame, 0..1; elsewhere the frame is dimmed to
        60 % so that the colours stand out.
    branches : BranchGraph, optional
        Numbers its branches by row (:func:`branchfilter.overlay.render_overlay`).

    Returns
    -------
    ndarray of uint8, shape (H, W, 3)
        BGR, for OpenCV to write.
    """
    if not 0.0 <= opacity <= 1.0:
        raise BranchfilterValueError(f"opacity must be in 0..1, got {opacity}")
    drawing = render_overlay(result, branches=branches)
    if image.shape != drawing.shape:
        raise BranchfilterValueError(
            f"image has shape {image.shape}; the result is {drawing.shape[:2]}"
        )
    photo = np.ascontiguousarray(image[..., ::-1])  # BGR
    painted = (drawing != np.array(BACKGROUND, np.uint8)).any(axis=2)
    out = np.empty_like(photo)
    cv2.convertScaleAbs(photo, dst=out, alpha=0.6)
    blended = cv2.addWeighted(drawing, opacity, photo, 1.0 - opacity, 0.0)
    out[painted] = blended[painted]
    return out
