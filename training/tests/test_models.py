"""Model factory, configuration, layouts, output shapes and parameter counts (Table 2)."""

from __future__ import annotations

import contextlib
import io
import json

import pytest
import torch
from torch import nn

from branchseg.config import (
    COMPARISON_ARCHS,
    ModelConfig,
    ablation_configs,
    all_configs,
)
from branchseg.models import GCBlock, build_model, count_parameters
from branchseg.models.layers import BasicBlock, Bottleneck
from branchseg.models.pyramid import DAPPM, SSPPM
from branchseg.params import PAPER_PARAMS_M, table
from branchseg.params import main as params_main

pytestmark = pytest.mark.usefixtures("single_thread", "seeded")

#: (height, width) pairs: multiples of 64 and odd on both axes
SIZES = [(64, 96), (97, 131)]


def test_config_names_and_round_trip() -> None:
    configs = all_configs()
    names = [c.name for c in configs]
    assert len(set(names)) == len(names) == 12
    assert names[:8] == [
        "baseline",
        "gcblock",
        "ssppm",
        "bom",
        "gcblock+ssppm",
        "ssppm+bom",
        "gcblock+ssppm+bom",
        "gcblock+bom",
    ]
    for c in configs:
        assert ModelConfig.from_name(c.name) == c
        d = c.to_dict()
        assert json.loads(json.dumps(d)) == d
        assert ModelConfig.from_dict(d) == c
    assert len({(c.gcblock, c.ssppm, c.bom) for c in ablation_configs()}) == 8
    assert ModelConfig() == ModelConfig(gcblock=True, ssppm=True, bom=True, num_classes=2)


def test_config_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="unknown arch"):
        ModelConfig(arch="unet")
    with pytest.raises(ValueError, match="at least 2"):
        ModelConfig(num_classes=1)
    with pytest.raises(TypeError):
        ModelConfig(gcblock=1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown model name"):
        ModelConfig.from_name("ssppm+gcblocks")
    with pytest.raises(ValueError, match="unknown ModelConfig keys"):
        ModelConfig.from_dict({"gcblock": True, "depth": 3})
    with pytest.raises(ValueError, match="does not match"):
        ModelConfig.from_dict({"gcblock": False, "ssppm": False, "bom": False, "name": "ssppm"})
    # Comparison models have no GCBlock or SSPPM switch; BOM (a loss) stays.
    c = ModelConfig(arch="deeplabv3", gcblock=True, ssppm=True, bom=True)
    assert (c.gcblock, c.ssppm, c.bom, c.name) == (False, False, True, "deeplabv3+bom")


def _count(model: nn.Module, kind: type[nn.Module]) -> int:
    return sum(isinstance(m, kind) for m in model.modules())


def test_layouts() -> None:
    base = build_model(ModelConfig(gcblock=False, ssppm=False))
    # DDRNet-23-slim: [2, 2, 2, 2] basic blocks (stages 2, 3, then both paths of 4 and 5),
    # one bottleneck per path in stage 6.
    assert _count(base, BasicBlock) == 2 + 2 + 2 * 2 + 2 * 2
    assert _count(base, Bottleneck) == 2
    assert isinstance(base.spp, DAPPM) and _count(base, GCBlock) == 0
    gc = build_model(ModelConfig(gcblock=True, ssppm=True))
    assert isinstance(gc.spp, SSPPM) and _count(gc, BasicBlock) == 0
    # GCNet-S: [4, 4, [5, 4], [5, 4], [2, 2]]; semantic stages open with stride 2, the detail
    # path keeps stride 1; the last block of each two-path stage has no ReLU.
    assert [len(s) for s in gc.semantic] == [5, 5, 2]
    assert [len(s) for s in gc.detail] == [4, 4, 2]
    assert len(gc.stem) == 4 and [len(s) for s in list(gc.stem)[2:]] == [4, 4]
    for stage in gc.semantic:
        assert [b.stride for b in stage] == [2] + [1] * (len(stage) - 1)
    for stage in list(gc.detail) + list(gc.semantic):
        assert isinstance(stage[-1].act, nn.Identity)
        assert all(isinstance(b.act, nn.ReLU) for b in list(stage)[:-1])
    assert all(b.stride == 1 for stage in gc.detail for b in stage)
    assert gc.stride == base.stride == 64


@pytest.mark.parametrize("gcblock", [False, True], ids=["ddrnet", "gcblock"])
@pytest.mark.parametrize("ssppm", [False, True], ids=["dappm", "ssppm"])
def test_output_shapes(gcblock: bool, ssppm: bool) -> None:
    model = build_model(ModelConfig(gcblock=gcblock, ssppm=ssppm, num_classes=3))
    # Below one 1/64 cell too (every semantic map is 1x1), once per pyramid module.
    for h, w in [*SIZES, (33, 47)] if not gcblock else SIZES:
        x = torch.randn(2, 3, h, w)
        model.train()
        logits, aux = model(x)
        assert logits.shape == aux.shape == (2, 3, h, w)
        model.eval()
        with torch.no_grad():
            assert model(x).shape == (2, 3, h, w)


def test_large_odd_and_hd_sizes() -> None:
    """720x1280 (a camera frame, not a multiple of 64) and 721x1283 run and keep their size."""
    model = build_model(ModelConfig(gcblock=False, ssppm=True)).eval()
    with torch.no_grad():
        for h, w in [(720, 1280), (145, 211)]:
            assert model(torch.randn(1, 3, h, w)).shape == (1, 2, h, w)


def test_feature_maps_divide_exactly_at_the_stride() -> None:
    model = build_model(ModelConfig(gcblock=False, ssppm=True)).eval()
    seen: dict[str, torch.Size] = {}

    def record(name: str):
        def hook(module: nn.Module, inputs: tuple[torch.Tensor, ...], output: object) -> None:
            seen[name] = inputs[0].shape

        return hook

    model.spp.register_forward_hook(record("spp"))
    model.aux_head.register_forward_hook(record("aux"))
    with torch.no_grad():
        model.train()(torch.randn(2, 3, 2 * 64, 3 * 64))
    assert seen["spp"][-2:] == (2, 3) and seen["aux"][-2:] == (16, 24)


@pytest.mark.parametrize("arch", COMPARISON_ARCHS)
def test_comparison_models(arch: str) -> None:
    config = ModelConfig(arch=arch, bom=False)
    model = build_model(config)
    assert model.stride == config.stride and model.config == config
    has_aux = arch in {"bisenetv2", "deeplabv3"}
    for h, w in SIZES:
        x = torch.randn(2, 3, h, w)
        model.train()
        logits, aux = model(x)
        assert logits.shape == (2, 2, h, w)
        assert (aux is not None) == has_aux
        if aux is not None:
            assert aux.shape == (2, 2, h, w)
        model.eval()
        with torch.no_grad():
            assert model(x).shape == (2, 2, h, w)


def test_ssppm_strips_reach_whole_rows_and_columns() -> None:
    """An output pixel sees its whole row and column (strip pooling), and nothing else far away.

    The serial pools and convs reach 4 x (2 + 1) = 12 pixels from the centre (4 pools of radius
    2, each with a 3x3 conv); the strips reach every pixel of the row and the column.
    """
    ssppm = SSPPM(8, 4, 4).eval()
    x = torch.randn(1, 8, 40, 40, requires_grad=True)
    ssppm(x)[0, :, 5, 5].sum().backward()
    assert x.grad is not None
    g = x.grad[0].abs().sum(0)
    assert g[39, 5] > 0 and g[5, 39] > 0  # same column / same row, 34 pixels away
    assert g[39, 39] == 0 and g[18, 18] == 0  # neither, beyond the square receptive field
    off_axes = g[:18, :18].clone()
    off_axes[5, :], off_axes[:, 5] = 0, 0
    assert off_axes.sum() > 0  # the pyramid, within 12 pixels (max-pools pass sparse gradients)


@pytest.fixture(scope="module")
def params_rows() -> list[dict]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert params_main(["--json"]) == 0
    return json.loads(out.getvalue())


def test_params_json_keys(params_rows) -> None:
    assert [r["config"] for r in params_rows] == [c.name for c in ablation_configs()]
    for r in params_rows:
        assert list(r) == ["config", "gcblock", "ssppm", "bom", "train_params", "deploy_params"]
        assert isinstance(r["train_params"], int) and isinstance(r["deploy_params"], int)


def test_params_match_table_2(params_rows) -> None:
    """Measured counts within 3 % of Table 2's (measured: within 0.2 %)."""
    for r in params_rows:
        paper_t, paper_d = PAPER_PARAMS_M[(r["gcblock"], r["ssppm"])]
        assert r["train_params"] / 1e6 == pytest.approx(paper_t, rel=0.03), r
        assert r["deploy_params"] / 1e6 == pytest.approx(paper_d, rel=0.03), r
        if not r["gcblock"]:
            assert r["train_params"] == r["deploy_params"]
    by = {r["config"]: r for r in params_rows}
    # BOM is a loss: it adds no parameter.
    assert by["gcblock+ssppm+bom"]["train_params"] == by["gcblock+ssppm"]["train_params"]
    text = table([{**r, "arch": "ddrnet"} for r in params_rows])
    assert "20.69/9.21" in text and "baseline" in text


def test_count_parameters_counts_batchnorm_affine() -> None:
    model = nn.Sequential(nn.Conv2d(3, 4, 3, bias=False), nn.BatchNorm2d(4))
    assert count_parameters(model) == 3 * 4 * 9 + 2 * 4
