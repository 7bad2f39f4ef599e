"""Lifting a deploy-form ONNX file back to a training-form checkpoint (``branchseg lift``)."""

from __future__ import annotations

import copy
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from torch import nn

from branchseg.checkpoint import load_checkpoint, load_state_dict_strict
from branchseg.config import ModelConfig
from branchseg.constants import MEAN, STD
from branchseg.data.folder import write_sample
from branchseg.data.synthetic import SceneConfig, generate
from branchseg.data.torch_data import normalize
from branchseg.export import export_onnx
from branchseg.lift import LiftError, deviation, lift_onnx
from branchseg.lift import main as lift_main
from branchseg.models import GCBlock, build_model, calibrate_batchnorm, reparameterize

pytestmark = pytest.mark.usefixtures("single_thread", "seeded")

SIZE = SceneConfig(width=192, height=128)


def _images(n: int, seed: int = 5) -> list[np.ndarray]:
    return [generate(seed, i, "varied", SIZE)[0] for i in range(n)]


@pytest.fixture(scope="module", params=["gcblock+ssppm+bom", "baseline"])
def original(
    request: pytest.FixtureRequest,
    tmp_path_factory: pytest.TempPathFactory,
    perturb_bn: Callable[[nn.Module], nn.Module],
) -> tuple[nn.Module, Path]:
    """A model with realistic and distinct BatchNorms, and its deploy-form ONNX file.

    Distinct, because the exporter merges BatchNorms with equal parameters on the same input.
    """
    config = ModelConfig.from_name(request.param)
    torch.manual_seed(0)
    model = perturb_bn(calibrate_batchnorm(build_model(config))).eval()
    path = tmp_path_factory.mktemp("lift") / f"{request.param}.onnx"
    export_onnx(model, path, config=config)
    return model, path


def _logits(model: nn.Module, image: np.ndarray) -> torch.Tensor:
    with torch.no_grad():
        return model.eval()(torch.from_numpy(normalize(image, MEAN, STD))[None])


def test_the_lifted_model_computes_what_the_file_does(original: tuple[nn.Module, Path]) -> None:
    model, path = original
    lifted, config, count = lift_onnx(path, _images(4))
    assert count == 4 and config == model.config
    assert not any(isinstance(m, GCBlock) and m.deploy for m in lifted.modules())
    for image in _images(2, seed=6):  # images the statistics were not measured on
        ref = _logits(model, image)
        got = _logits(lifted, image)
        assert (got - ref).abs().max().item() <= 1e-4 * ref.abs().max().item()
        assert deviation(lifted, path, image, config.stride) <= 1e-4
    # Folding the lifted model again gives the shipped kernels back.
    again = dict(reparameterize(lifted).named_modules())
    for name, block in reparameterize(copy.deepcopy(model)).named_modules():
        if isinstance(block, GCBlock):
            torch.testing.assert_close(again[name].conv.weight, block.conv.weight)


def test_folded_batchnorms_hold_the_statistics_of_their_input(
    original: tuple[nn.Module, Path],
) -> None:
    """So that training mode, which normalizes by batch statistics, starts where eval mode is."""
    _, path = original
    images = _images(4)
    lifted, _, _ = lift_onnx(path, images)
    modules = dict(lifted.named_modules())
    # stem.0.1 and head.classifier.0 follow a conv directly, so the exporter folds them.
    names = ["stem.0.1", "head.classifier.0"]
    names += [
        f"{n}.path_3x3_1.{p}.bn"
        for n, m in modules.items()
        if isinstance(m, GCBlock)
        for p in ("first", "second")
    ]
    seen: dict[str, list[torch.Tensor]] = {n: [] for n in names}
    hooks = [
        modules[n].register_forward_hook(lambda _m, inp, _o, n=n: seen[n].append(inp[0]))
        for n in names
    ]
    for image in images:
        _logits(lifted, image)
    for h in hooks:
        h.remove()
    for n in names:
        x = torch.cat([t.transpose(0, 1).flatten(1) for t in seen[n]], dim=1).double()
        bn = modules[n]
        torch.testing.assert_close(bn.running_mean.double(), x.mean(1), rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(
            bn.running_var.double(), x.var(1, unbiased=False), rtol=1e-3, atol=1e-4
        )


def test_a_lifted_model_trains(original: tuple[nn.Module, Path]) -> None:
    _, path = original
    images = _images(4)
    lifted, _, _ = lift_onnx(path, images)
    x = torch.from_numpy(np.stack([normalize(i, MEAN, STD) for i in images]))
    target = torch.zeros(x.shape[0], *x.shape[2:], dtype=torch.long)
    out, aux = lifted.train()(x)
    assert aux.abs().max().item() == 0.0  # the new auxiliary head starts silent
    loss = nn.functional.cross_entropy(out, target) + 0.4 * nn.functional.cross_entropy(aux, target)
    loss.backward()
    torch.optim.SGD(lifted.parameters(), lr=1e-3).step()
    assert torch.isfinite(loss)
    assert lifted.aux_head.classifier[-1].weight.abs().sum().item() > 0


def test_a_file_with_fp16_weights_lifts(original: tuple[nn.Module, Path], tmp_path: Path) -> None:
    model, _ = original
    path = export_onnx(model, tmp_path / "half.onnx", config=model.config, fp16=True)
    lifted, _, _ = lift_onnx(path, _images(4))
    for image in _images(2, seed=6):
        assert deviation(lifted, path, image, model.config.stride) <= 1e-4


def _folder(root: Path, n: int) -> Path:
    for i, image in enumerate(_images(n)):
        write_sample(root, "train", f"s{i}", image, np.zeros(image.shape[:2], np.uint8))
    return root


def test_cli_writes_a_checkpoint_train_can_start_from(
    original: tuple[nn.Module, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model, path = original
    _folder(tmp_path / "data", 3)
    out = tmp_path / "lifted.pt"
    assert lift_main([str(path), "--data", str(tmp_path / "data"), "-o", str(out)]) == 0
    assert "measured on 3 images" in capsys.readouterr().out
    ckpt = load_checkpoint(out)
    assert ModelConfig.from_dict(ckpt["config"]) == model.config
    fresh = build_model(model.config)
    load_state_dict_strict(fresh, ckpt["model"])  # what `train --init` does
    image = _images(1, seed=7)[0]
    ref = _logits(model, image)
    assert (_logits(fresh, image) - ref).abs().max().item() <= 1e-4 * ref.abs().max().item()


def test_files_it_cannot_lift_are_refused(
    original: tuple[nn.Module, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, path = original
    proto = onnx.load(str(path))
    meta = {p.key: p for p in proto.metadata_props}
    record = json.loads(meta["branchfilter.config"].value)
    meta["branchfilter.config"].value = json.dumps({**record, "form": "training"})
    bad = tmp_path / "training.onnx"
    onnx.save_model(proto, str(bad))
    with pytest.raises(LiftError, match="not in deploy form"):
        lift_onnx(bad, _images(1))
    with pytest.raises(LiftError, match="no ONNX file"):
        lift_onnx(tmp_path / "missing.onnx", _images(1))
    (tmp_path / "checkpoint.pt").write_bytes(b"not a protobuf \x00\xff")
    with pytest.raises(LiftError, match="cannot read"):
        lift_onnx(tmp_path / "checkpoint.pt", _images(1))
    with pytest.raises(LiftError, match="no images"):
        lift_onnx(path, [])
    data = str(_folder(tmp_path / "data", 1))
    assert lift_main([str(bad), "--data", data, "-o", str(tmp_path / "x.pt")]) == 2
    assert "not in deploy form" in capsys.readouterr().err
    assert not (tmp_path / "x.pt").exists()
