"""ONNX export of a model's deploy form, in the format of docs/model-format.md (version 1).

``python -m branchseg export CHECKPOINT -o FILE.onnx`` (or ``--model NAME`` for random weights)
and :func:`export_onnx`. The model exported is a copy, put in eval mode and re-parameterized
(GCBlocks folded); its one input ``image (batch, 3, height, width)`` and one output ``logits
(batch, num_classes, height, width)`` have named dynamic axes, and the metadata carries the
normalization, the output stride, the class names and the configuration. :func:`check_onnx`
runs the file in ONNX Runtime against PyTorch.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .cli import error, make_parser
from .config import ModelConfig
from .constants import CLASS_NAMES, MEAN, STD

if TYPE_CHECKING:
    from torch import nn

FORMAT_VERSION = 1
#: the lowest opset docs/model-format.md allows is 17; 18 is what torch's exporter targets
OPSET = 18
INPUT_NAME = "image"
OUTPUT_NAME = "logits"
AXES = {0: "batch", 2: "height", 3: "width"}
#: tolerance of :func:`check_onnx` (max absolute difference over max absolute PyTorch output)
RELATIVE_TOLERANCE = 1e-4
#: the same for FP16 weights, each rounded to 11 significant bits: trained models reach 1.4e-3
#: to 4.7e-3, models with random weights up to 2.1e-2
FP16_RELATIVE_TOLERANCE = 5e-2


class ExportError(ValueError):
    """The model or its metadata cannot be written in the branchfilter ONNX format."""


def _floats(name: str, values: Sequence[float], positive: bool = False) -> list[float]:
    out = [float(v) for v in values]
    if len(out) != 3 or not all(np.isfinite(out)) or (positive and min(out) <= 0):
        kind = "positive finite" if positive else "finite"
        raise ExportError(f"{name} must be 3 {kind} floats (RGB), got {list(values)!r}")
    return out


def eval_copy(model: nn.Module) -> nn.Module:
    """A copy of ``model`` in eval mode, on the CPU in float32."""
    return copy.deepcopy(model).float().cpu().eval()


def deploy_copy(model: nn.Module) -> nn.Module:
    """A re-parameterized copy of ``model`` in eval mode, on the CPU in float32."""
    from .models import reparameterize

    return reparameterize(eval_copy(model))


def _name_axes(proto: Any) -> None:
    """Make sure the graph input and output carry docs/model-format.md's axis names."""
    for value in (proto.graph.input[0], proto.graph.output[0]):
        dims = value.type.tensor_type.shape.dim
        for i, name in AXES.items():
            dims[i].ClearField("dim_value")
            dims[i].dim_param = name


def half_weights(proto: Any) -> None:
    """Store the float32 initializers of ``proto`` as float16, each cast back where it is used.

    Storage only: ONNX Runtime folds the casts when it loads the file, so the graph still
    computes in float32 and keeps docs/model-format.md's float32 input and output; the file is
    half the size.
    """
    from onnx import TensorProto, helper, numpy_helper

    casts, initializers = [], []
    for init in proto.graph.initializer:
        if init.data_type != TensorProto.FLOAT:
            initializers.append(init)
            continue
        half = numpy_helper.from_array(numpy_helper.to_array(init).astype(np.float16))
        half.name = f"{init.name}.fp16"
        initializers.append(half)
        casts.append(helper.make_node("Cast", [half.name], [init.name], to=TensorProto.FLOAT))
    nodes = casts + list(proto.graph.node)
    del proto.graph.initializer[:], proto.graph.node[:]
    proto.graph.initializer.extend(initializers)
    proto.graph.node.extend(nodes)


def export_onnx(
    model: nn.Module,
    path: str | Path,
    *,
    config: ModelConfig,
    mean: Sequence[float] = MEAN,
    std: Sequence[float] = STD,
    class_names: Sequence[str] = CLASS_NAMES,
    stride: int | None = None,
    opset: int = OPSET,
    extra_config: Mapping[str, Any] | None = None,
    deploy: bool = True,
    fp16: bool = False,
) -> Path:
    """Write ``model``'s deploy form to ``path`` and return the path.

    ``model`` itself is not changed: a copy is converted to eval and deploy form
    (``deploy=False`` keeps the training form's GCBlocks, to measure what folding saves; the
    record's ``form`` says which). ``fp16`` stores the weights as float16 (:func:`half_weights`;
    the record's ``weights`` says so). ``stride``
    defaults to ``model.stride`` (or ``config.stride``). ``branchfilter.config`` holds
    ``config.to_dict()``, the training- and deploy-form parameter counts (``params_train``,
    ``params_deploy``) and ``extra_config``.
    """
    import onnx
    import torch
    from torch.export import Dim

    from .models import count_parameters

    if opset < 17:
        raise ExportError(f"docs/model-format.md needs opset 17 or later, got {opset}")
    names = [str(n) for n in class_names]
    if len(names) != config.num_classes:
        raise ExportError(f"{len(names)} class names for {config.num_classes} classes: {names}")
    if "branch" not in names or len(set(names)) != len(names):
        raise ExportError(f"class names must be distinct and include 'branch', got {names}")
    stride = int(stride if stride is not None else getattr(model, "stride", config.stride))
    if stride <= 0:
        raise ExportError(f"stride must be positive, got {stride}")
    mean_values, std_values = _floats("mean", mean), _floats("std", std, positive=True)
    record = {
        **config.to_dict(),
        "params_train": count_parameters(model),
        "params_deploy": count_parameters(deploy_copy(model)),
        "form": "deploy" if deploy else "training",
        "weights": "float16" if fp16 else "float32",
        **(dict(extra_config) if extra_config else {}),
    }
    deployed = deploy_copy(model) if deploy else eval_copy(model)
    metadata = {
        "branchfilter.format": str(FORMAT_VERSION),
        "branchfilter.mean": json.dumps(mean_values),
        "branchfilter.std": json.dumps(std_values),
        "branchfilter.stride": str(stride),
        "branchfilter.classes": json.dumps(names),
        "branchfilter.config": json.dumps(record, sort_keys=True),
    }
    # Distinct example height and width (and batch 2) so that no axis gets specialized.
    example = torch.zeros(2, 3, 2 * stride, 3 * stride)
    dims = {i: Dim(name) for i, name in AXES.items()}
    with torch.no_grad():
        program = torch.onnx.export(
            deployed,
            (example,),
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            opset_version=opset,
            dynamic_shapes=(dims,),
            dynamo=True,
            verbose=False,
        )
    if program is None:  # only the legacy exporter returns None
        raise ExportError("torch.onnx.export returned no program")
    proto = program.model_proto
    _name_axes(proto)
    if fp16:
        half_weights(proto)
    del proto.metadata_props[:]
    for key, value in metadata.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(proto)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save_model(proto, str(path))
    return path


def read_metadata(path: str | Path) -> dict[str, str]:
    """The ``metadata_props`` of an ONNX file as a dict."""
    import onnx

    proto = onnx.load(str(path), load_external_data=False)
    return {p.key: p.value for p in proto.metadata_props}


def check_onnx(
    path: str | Path,
    model: nn.Module,
    sizes: Iterable[tuple[int, int]],
    *,
    batch: int = 1,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Run ``path`` in ONNX Runtime and ``model``'s deploy form in PyTorch on random inputs.

    Returns one record per ``(height, width)``: ``size``, ``max_abs`` (max absolute difference),
    ``scale`` (max absolute PyTorch output) and ``rel`` (their ratio).
    """
    import onnxruntime as ort
    import torch

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    deployed = deploy_copy(model)
    gen = torch.Generator().manual_seed(seed)
    out = []
    for h, w in sizes:
        x = torch.randn(batch, 3, h, w, generator=gen)
        with torch.no_grad():
            ref = deployed(x).numpy()
        got = session.run([OUTPUT_NAME], {INPUT_NAME: x.numpy()})[0]
        if got.shape != ref.shape:
            raise ExportError(f"ONNX output {got.shape} != PyTorch output {ref.shape}")
        max_abs = float(np.abs(got - ref).max())
        scale = float(np.abs(ref).max())
        out.append(
            {"size": (h, w), "max_abs": max_abs, "scale": scale, "rel": max_abs / max(scale, 1e-12)}
        )
    return out


def load_for_export(checkpoint: str | Path) -> tuple[nn.Module, ModelConfig, dict[str, Any]]:
    """Model, configuration and checkpoint dict of a ``branchseg train`` checkpoint.

    The state dict may be in training form or already re-parameterized (deploy form).
    """
    from .checkpoint import CheckpointError, load_checkpoint, load_state_dict_strict
    from .models import build_model

    ckpt = load_checkpoint(checkpoint)
    if "config" not in ckpt:
        raise CheckpointError(f"{checkpoint} has no 'config' entry")
    config = ModelConfig.from_dict(ckpt["config"])
    model = build_model(config)
    try:
        load_state_dict_strict(model, ckpt["model"])
    except CheckpointError as training_form_error:
        if not config.gcblock:
            raise
        model = build_model(config, deploy=True)
        try:
            load_state_dict_strict(model, ckpt["model"])
        except CheckpointError:
            raise training_form_error from None
    return model, config, ckpt


def build_parser() -> argparse.ArgumentParser:
    """The options of ``branchseg export``."""
    p = make_parser(
        "export",
        "Export a checkpoint's deploy form to ONNX (docs/model-format.md) and check "
        "it in ONNX Runtime against PyTorch.",
    )
    p.add_argument(
        "checkpoint",
        nargs="?",
        type=Path,
        help="a branchseg checkpoint (.pt: best.pt, last.pt, calibrate's or average's output)",
    )
    p.add_argument("-o", "--output", type=Path, required=True, help="ONNX file to write")
    p.add_argument(
        "--model",
        help="export a randomly initialized model of this name instead (e.g. gcblock+ssppm+bom), "
        "its BatchNorm statistics set from random inputs",
    )
    p.add_argument("--opset", type=int, default=OPSET, help="ONNX opset (at least 17)")
    p.add_argument(
        "--fp16",
        action="store_true",
        help="store the weights as float16 (half the file; the graph still computes in float32)",
    )
    p.add_argument("--no-check", action="store_true", help="skip the ONNX Runtime comparison")
    return p


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    p = build_parser()
    args = p.parse_args(argv)
    if (args.checkpoint is None) == (args.model is None):
        p.error("give either CHECKPOINT or --model NAME")
    from .checkpoint import CheckpointError

    try:
        if args.checkpoint is not None:
            model, config, ckpt = load_for_export(args.checkpoint)
            mean = ckpt.get("mean", MEAN)
            std = ckpt.get("std", STD)
            class_names = ckpt.get("class_names", CLASS_NAMES)
        else:
            from .models import build_model, calibrate_batchnorm

            config = ModelConfig.from_name(args.model)
            model = calibrate_batchnorm(build_model(config))
            mean, std, class_names = MEAN, STD, CLASS_NAMES
        path = export_onnx(
            model,
            args.output,
            config=config,
            mean=mean,
            std=std,
            class_names=class_names,
            opset=args.opset,
            fp16=args.fp16,
        )
    except (CheckpointError, ExportError, ValueError) as exc:
        return error("export", exc)
    meta = read_metadata(path)
    print(f"wrote {path} ({config.name}, stride {meta['branchfilter.stride']})")
    if not args.no_check:
        s = int(meta["branchfilter.stride"])
        results = check_onnx(path, model, [(2 * s, 3 * s), (3 * s, 2 * s)])
        worst = max(r["rel"] for r in results)
        tolerance = FP16_RELATIVE_TOLERANCE if args.fp16 else RELATIVE_TOLERANCE
        for r in results:
            h, w = r["size"]
            print(
                f"onnxruntime vs PyTorch at {h}x{w}: max |diff| {r['max_abs']:.3g} "
                f"(output max {r['scale']:.3g}, relative {r['rel']:.3g})"
            )
        if worst > tolerance:
            print(
                f"branchseg export: error: relative difference {worst:.3g} > {tolerance}",
                file=sys.stderr,
            )
            return 1
    return 0
