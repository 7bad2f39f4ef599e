"""Lift a deploy-form ONNX model back to a training-form checkpoint, to fine-tune a shipped model.

The package ships its network only as ONNX in deploy form, and the ONNX exporter folds further:
wherever a BatchNorm directly follows a convolution, the file holds one conv with a bias (named
``<conv>.weight_bias``) and no BatchNorm. The lift rebuilds every missing piece so that the
training-form model computes exactly what the file does in eval mode:

- a BatchNorm the file still holds is copied;
- a BatchNorm folded into the conv before it gets running statistics measured on real images at
  its input, and the affine that maps them back (weight ``sqrt(var + eps)``, bias
  ``folded bias + mean``). Eval mode is unchanged, and training mode, which normalizes by batch
  statistics, starts from nearly the same function instead of an arbitrary one;
- each GCBlock's 3x3 kernel becomes its first 3x3 path (its 1x1 conv the identity, both
  BatchNorms set up as above); the other paths start with zero BatchNorm scales, so they add
  nothing until training moves them;
- the auxiliary head, which inference drops, is new, with a zero classifier: it passes no
  gradient into the backbone before it has learned something.

The original multi-path weights are not recoverable (the fold is many-to-one); this gives a
starting point equal to the shipped model. ``python -m branchseg lift`` checks it against ONNX
Runtime before writing the checkpoint.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from branchseg.cli import add_image_source, error, make_parser
from branchseg.config import ModelConfig
from branchseg.constants import CLASS_NAMES, MEAN, STD
from branchseg.data.frames import normalize, pad_to_stride, spread

if TYPE_CHECKING:
    import torch
    from torch import nn

    from branchseg.models import GCBlock

__all__ = ["LiftError", "build_parser", "deviation", "lift_onnx", "main"]

#: The largest deviation from ONNX Runtime, relative to the largest logit, that ``main`` accepts.
TOLERANCE = 1e-4


class LiftError(ValueError):
    """The ONNX file is not a deploy-form branchseg model this lift understands."""


def _read(path: Path) -> tuple[ModelConfig, dict[str, np.ndarray], list[Any]]:
    import onnx
    from onnx import numpy_helper

    if not path.is_file():
        raise LiftError(f"no ONNX file at {path}")
    try:
        proto = onnx.load(str(path))
    except Exception as exc:  # protobuf's DecodeError and friends: not an ONNX file
        raise LiftError(f"cannot read {path} as ONNX: {exc}") from exc
    meta = {p.key: p.value for p in proto.metadata_props}
    try:
        record = json.loads(meta["branchfilter.config"])
        mean, std = json.loads(meta["branchfilter.mean"]), json.loads(meta["branchfilter.std"])
        classes = json.loads(meta["branchfilter.classes"])
    except (KeyError, ValueError) as exc:
        raise LiftError(f"{path} lacks the metadata of docs/model-format.md: {exc}") from exc
    if record.get("form") != "deploy":
        raise LiftError(f"{path} is not in deploy form (form={record.get('form')!r})")
    if not (np.allclose(mean, MEAN) and np.allclose(std, STD) and classes == list(CLASS_NAMES)):
        raise LiftError(
            f"{path} normalizes with mean {mean}, std {std} and classes {classes}; training "
            f"uses {list(MEAN)}, {list(STD)} and {list(CLASS_NAMES)}"
        )
    fields = set(ModelConfig.__dataclass_fields__) | {"name", "stride"}
    config = ModelConfig.from_dict({k: v for k, v in record.items() if k in fields})
    arrays = {t.name: numpy_helper.to_array(t) for t in proto.graph.initializer}
    # FP16 weights (``export --fp16``) reach their layers through a Cast each.
    for node in proto.graph.node:
        if node.op_type == "Cast" and node.input[0] in arrays:
            arrays[node.output[0]] = arrays[node.input[0]].astype(np.float32)
    return config, arrays, list(proto.graph.node)


def _execution_order(model: nn.Module, stride: int) -> list[tuple[str, nn.Module]]:
    """The convs and BatchNorms in the order an eval forward pass calls them."""
    import torch
    from torch import nn

    order: list[tuple[str, nn.Module]] = []
    hooks = [
        m.register_forward_hook(lambda m, *_, n=name: order.append((n, m)))
        for name, m in model.named_modules()
        if isinstance(m, nn.Conv1d | nn.Conv2d | nn.BatchNorm1d | nn.BatchNorm2d)
    ]
    with torch.no_grad():
        model(torch.zeros(1, 3, stride, stride))
    for h in hooks:
        h.remove()
    return order


def _load_in_order(
    path: Path, model: nn.Module, arrays: dict[str, np.ndarray], nodes: list[Any], stride: int
) -> dict[str, torch.Tensor]:
    """Load the file's Conv and BatchNormalization tensors into the deploy-form ``model``.

    The graph lists them in the order the forward pass called the modules, which is how they
    are matched: names cannot be trusted, since the exporter shares one initializer among
    equal tensors. A conv that has a bias in the file but none in the model had the BatchNorm
    after it folded in. Returns the folded BatchNorms' names with the folded biases.
    """
    import torch
    from torch import nn

    ops = [n for n in nodes if n.op_type in ("Conv", "BatchNormalization")]
    order = _execution_order(model, stride)
    folded: dict[str, torch.Tensor] = {}

    def tensor(name: str, like: torch.Tensor, what: str) -> torch.Tensor:
        value = torch.from_numpy(np.array(arrays[name])) if name else torch.zeros_like(like)
        if tuple(value.shape) != tuple(like.shape):
            raise LiftError(
                f"{path}: {what} is {tuple(value.shape)} in the file, {tuple(like.shape)} in a "
                f"{model.config.name} model: not this network"
            )
        return value

    i = 0
    for node in ops:
        if i == len(order):
            raise LiftError(f"{path} has more layers than a {model.config.name} model")
        name, module = order[i]
        i += 1
        if node.op_type == "BatchNormalization":
            if not isinstance(module, nn.BatchNorm1d | nn.BatchNorm2d):
                raise LiftError(f"{path}: a BatchNormalization where {name} is a conv")
            keys = ("weight", "bias", "running_mean", "running_var")
            for key, src in zip(keys, node.input[1:5], strict=True):
                getattr(module, key).copy_(tensor(src, getattr(module, key), f"{name}.{key}"))
            continue
        if not isinstance(module, nn.Conv1d | nn.Conv2d):
            raise LiftError(f"{path}: a Conv where {name} is a BatchNorm")
        module.weight.copy_(tensor(node.input[1], module.weight, f"{name}.weight"))
        bias = node.input[2] if len(node.input) > 2 else ""
        if module.bias is not None:
            module.bias.copy_(tensor(bias, module.bias, f"{name}.bias"))
            continue
        if not bias:
            continue
        if i == len(order) or not isinstance(order[i][1], nn.BatchNorm2d):
            raise LiftError(f"{path}: {name} has a bias in the file and no BatchNorm to hold it")
        folded[order[i][0]] = tensor(bias, order[i][1].bias, f"{order[i][0]} (folded)").float()
        i += 1
    if i != len(order):
        raise LiftError(f"{path} lacks layers of a {model.config.name} model from {order[i][0]} on")
    return folded


class _Moments:
    """Per-channel mean and (population) variance of a module's output over many calls."""

    def __init__(self) -> None:
        self.n, self.s1, self.s2 = 0, 0.0, 0.0

    def __call__(self, _module: nn.Module, _inputs: Any, out: torch.Tensor) -> None:
        x = out.detach().double().transpose(0, 1).reshape(out.shape[1], -1)
        self.n += x.shape[1]
        self.s1 = self.s1 + x.sum(1)
        self.s2 = self.s2 + (x * x).sum(1)

    def result(self) -> tuple[torch.Tensor, torch.Tensor]:
        mean = self.s1 / self.n
        return mean, (self.s2 / self.n - mean * mean).clamp_min(0.0)


def _set_bn(bn: nn.BatchNorm2d, mean: torch.Tensor, var: torch.Tensor, bias: torch.Tensor) -> None:
    """Make ``bn`` compute ``x + bias`` in eval mode for inputs of this mean and variance."""
    assert bn.running_mean is not None and bn.running_var is not None
    bn.running_mean.copy_(mean)
    bn.running_var.copy_(var)
    bn.weight.copy_((var + bn.eps).sqrt())
    bn.bias.copy_(bias + mean)


def _zero_bn(bn: nn.BatchNorm2d) -> None:
    bn.weight.zero_()
    bn.bias.zero_()


def lift_onnx(path: str | Path, images: Iterable[np.ndarray]) -> tuple[nn.Module, ModelConfig, int]:
    """The training-form model equal in eval mode to the deploy-form ONNX file at ``path``.

    Parameters
    ----------
    path
        An ONNX file written by ``python -m branchseg export`` (deploy form).
    images
        ``(H, W, 3)`` ``uint8`` RGB images like the training data; the statistics of the folded
        BatchNorms are measured on them (a few dozen suffice).

    Returns
    -------
    model : torch.nn.Module
        The training-form model, in eval mode, on the CPU.
    config : ModelConfig
        Its configuration, read from the file's metadata.
    count : int
        How many images the statistics were measured on.
    """
    import torch

    with torch.no_grad():
        return _lift(Path(path), images)


def _lift(path: Path, images: Iterable[np.ndarray]) -> tuple[nn.Module, ModelConfig, int]:
    import torch
    from torch import nn

    from branchseg.models import GCBlock, build_model

    config, arrays, nodes = _read(path)
    if config.arch != "ddrnet":
        raise LiftError(f"only DDRNet models can be lifted, not {config.arch!r}")
    deploy = build_model(config, deploy=True).eval()
    modules = dict(deploy.named_modules())
    folded = _load_in_order(path, deploy, arrays, nodes, config.stride)
    for b, bias in folded.items():  # the identity plus the folded bias, until measured
        bn = modules[b]
        assert isinstance(bn, nn.BatchNorm2d)
        _set_bn(bn, torch.zeros_like(bias), torch.full_like(bias, 1 - bn.eps), bias)

    # Measure what the folded BatchNorms and the GCBlocks see; eval mode: the file's function.
    blocks = {n: m for n, m in modules.items() if isinstance(m, GCBlock)}
    moments = {n: _Moments() for n in [*folded, *blocks]}
    hooks = [modules[n].register_forward_hook(moments[n]) for n in folded]
    hooks += [blocks[n].conv.register_forward_hook(moments[n]) for n in blocks]
    count = 0
    for image in images:
        x = pad_to_stride(normalize(image, MEAN, STD), config.stride)
        deploy(torch.from_numpy(x)[None])
        count += 1
    for h in hooks:
        h.remove()
    if count == 0:
        raise LiftError("no images to measure the folded BatchNorms on")
    for b, bias in folded.items():  # its output is its input plus the bias: the input's moments
        bn = modules[b]
        assert isinstance(bn, nn.BatchNorm2d)
        mean, var = moments[b].result()
        _set_bn(bn, (mean - bias.double()).float(), var.float(), bias)

    model = build_model(config).eval()
    target = model.state_dict()
    own = {k: v for k, v in deploy.state_dict().items() if k in target}
    model.load_state_dict({**target, **own})
    train_modules = dict(model.named_modules())
    for name, block in blocks.items():
        _lift_block(train_modules[name], block, *moments[name].result())
    head = getattr(model, "aux_head", None)
    if head is not None:
        last = head.classifier[-1]
        last.weight.zero_()
        last.bias.zero_()
    return model, config, count


def _lift_block(block: nn.Module, deployed: GCBlock, mean: torch.Tensor, var: torch.Tensor) -> None:
    """Put a deployed GCBlock's conv into ``block``'s first path; silence the others."""
    import torch

    from branchseg.models import GCBlock

    assert isinstance(block, GCBlock) and not block.deploy
    conv = deployed.conv
    assert conv.bias is not None
    bias = conv.bias.double()
    kernel_mean = (mean - bias).float()  # the moments were of the output, bias included
    first, second = block.path_3x3_1.first, block.path_3x3_1.second
    first.conv.weight.copy_(conv.weight)
    _set_bn(first.bn, kernel_mean, var.float(), conv.bias)
    eye = torch.eye(block.out_channels).reshape(block.out_channels, block.out_channels, 1, 1)
    second.conv.weight.copy_(eye)
    _set_bn(second.bn, mean.float(), var.float(), torch.zeros_like(conv.bias))
    for path in (block.path_3x3_2, block.path_1x1):
        _zero_bn(path.second.bn)
    if block.path_identity is not None:
        _zero_bn(block.path_identity)


def _onnx_logits(path: Path, x: np.ndarray) -> np.ndarray:
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return np.asarray(sess.run(None, {sess.get_inputs()[0].name: x})[0])


def deviation(model: nn.Module, path: Path, image: np.ndarray, stride: int) -> float:
    """Largest |lifted - ONNX Runtime| logit on ``image``, relative to the largest logit."""
    import torch

    x = pad_to_stride(normalize(image, MEAN, STD), stride)[None]
    with torch.no_grad():
        got = model.eval()(torch.from_numpy(x)).numpy()
    ref = _onnx_logits(path, x)
    return float(np.abs(got - ref).max() / max(np.abs(ref).max(), 1e-30))


def build_parser() -> argparse.ArgumentParser:
    """The options of ``branchseg lift``."""
    p = make_parser(
        "lift",
        "Turn a deploy-form ONNX model (e.g. the shipped one) into a training-form checkpoint "
        "for `train --init`.",
    )
    p.add_argument("model", type=Path, help="deploy-form ONNX file")
    p.add_argument("-o", "--out", type=Path, required=True, help="checkpoint to write")
    add_image_source(p, "images to measure on")
    p.add_argument(
        "--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)"
    )
    return p


def lift_split(model: Path, split: Any, count: int) -> tuple[nn.Module, ModelConfig, float]:
    """Lift ``model`` on ``count`` images of ``split``: the model, its config, its deviation."""
    picks = spread(len(split), count)
    lifted, config, _ = lift_onnx(model, (split.load(i)[0] for i in picks))
    return lifted, config, deviation(lifted, model, split.load(picks[0])[0], config.stride)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    parser = build_parser()
    a = parser.parse_args(argv)
    if a.images < 1:
        parser.error(f"--images must be at least 1, got {a.images}")
    import torch

    from branchseg.checkpoint import save_checkpoint, weights_record
    from branchseg.data.check import open_checked

    if a.threads:
        torch.set_num_threads(a.threads)
    try:
        checked = open_checked(a.data, a.format, [a.split], a.mask_values, need_branch=False)
        model, config, worst = lift_split(a.model, checked.splits[a.split], a.images)
    except (LiftError, ValueError, OSError) as exc:
        return error("lift", exc)
    if worst > TOLERANCE:
        msg = f"the lifted model deviates from ONNX Runtime by {worst:.2e}"
        print(f"branchseg lift: error: {msg}", file=sys.stderr)
        return 1
    save_checkpoint(weights_record(model, config, lifted_from=str(a.model)), a.out)
    count = min(a.images, len(checked.splits[a.split]))
    print(
        f"lifted {a.model} ({config.name}), folded BatchNorms measured on {count} images; "
        f"largest deviation from ONNX Runtime {worst:.1e} of the largest logit; wrote {a.out}"
    )
    return 0
