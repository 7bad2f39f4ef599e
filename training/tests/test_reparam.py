"""Re-parameterization of GCBlocks (the paper's section 2.2.1): exact in eval mode.

Each check runs the training form and the deploy form in eval mode on the same input, with
BatchNorm statistics and affine parameters far from the identity, and states the maximum absolute
error and that relative to the largest output value. Bounds: relative 1e-4 in float32 (measured
around 1e-6 for one block and 1e-5 for the whole model, whose random weights amplify float32
rounding), 1e-10 in float64 (measured around 1e-15).
"""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from branchseg.config import ModelConfig
from branchseg.models import (
    GCBlock,
    build_model,
    calibrate_batchnorm,
    count_parameters,
    reparameterize,
)
from branchseg.models.gcblock import ConvPath

pytestmark = pytest.mark.usefixtures("single_thread", "seeded")

REL_TOL = {torch.float32: 1e-4, torch.float64: 1e-10}
SIZE = (97, 131)  # odd on both axes: strided convs round up, padding reaches every border


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["float32", "float64"])
@pytest.mark.parametrize(
    ("cin", "cout", "stride", "act"),
    [
        (32, 32, 1, True),  # with the BN identity path
        (32, 32, 1, False),  # last block of a stage: no ReLU
        (32, 64, 2, True),  # semantic path: stride 2, widening, no identity
        (64, 128, 1, False),  # detail path of stage 6: stride 1, widening, no identity
    ],
)
def test_block_equivalence(cin, cout, stride, act, dtype, randomize_bn, errors) -> None:
    block = randomize_bn(GCBlock(cin, cout, stride, act=act), seed=cin + cout + stride).to(dtype)
    block.eval()
    x = torch.randn(2, cin, *SIZE, dtype=dtype)
    with torch.no_grad():
        ref = block(x)
        block.reparameterize()
        got = block(x)
    assert block.deploy and isinstance(block.conv, nn.Conv2d)
    assert block.conv.kernel_size == (3, 3) and block.conv.bias is not None
    assert block.conv.weight.dtype == dtype
    assert not any(isinstance(m, ConvPath | nn.BatchNorm2d) for m in block.modules())
    abs_err, rel_err = errors(got, ref)
    print(f"GCBlock {cin}->{cout} s{stride} {dtype}: abs {abs_err:.2e}, rel {rel_err:.2e}")
    assert rel_err <= REL_TOL[dtype], (abs_err, rel_err)


def test_identity_path_only_when_shape_allows() -> None:
    assert GCBlock(32, 32, 1).path_identity is not None
    assert GCBlock(32, 32, 2).path_identity is None
    assert GCBlock(32, 64, 1).path_identity is None
    with pytest.raises(ValueError, match="stride"):
        GCBlock(8, 8, 3)


def test_block_reparameterize_is_idempotent(randomize_bn) -> None:
    block = randomize_bn(GCBlock(16, 16)).eval()
    block.reparameterize()
    weight = block.conv.weight.clone()
    block.reparameterize()
    assert torch.equal(block.conv.weight, weight)
    # A block built in deploy form is already deployed, with the same parameter layout.
    fresh = GCBlock(16, 16, deploy=True)
    assert fresh.state_dict().keys() == block.state_dict().keys()


@pytest.fixture(scope="module")
def full_model(perturb_bn) -> nn.Module:
    """The paper's full model (GCBlock + SSPPM + BOM), BN statistics from data, affine perturbed."""
    torch.manual_seed(0)
    return perturb_bn(calibrate_batchnorm(build_model(ModelConfig())), seed=1).eval()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["float32", "float64"])
def test_full_model_equivalence(full_model, dtype, errors) -> None:
    model = copy.deepcopy(full_model).to(dtype)
    x = torch.randn(1, 3, *SIZE, dtype=dtype)
    with torch.no_grad():
        ref = model(x)
        got = reparameterize(model)(x)
    assert got.shape == (1, 2, *SIZE)
    abs_err, rel_err = errors(got, ref)
    scale = ref.abs().max().item()
    print(f"full model {dtype}: abs {abs_err:.2e}, rel {rel_err:.2e}, max |logit| {scale:.3g}")
    assert rel_err <= REL_TOL[dtype], (abs_err, rel_err)


def test_full_model_deploy_form(full_model) -> None:
    model = reparameterize(copy.deepcopy(full_model))
    blocks = [m for m in model.modules() if isinstance(m, GCBlock)]
    assert len(blocks) == 4 + 4 + (5 + 4) + (5 + 4) + (2 + 2)
    assert all(b.deploy for b in blocks)
    assert not any(isinstance(m, ConvPath) for m in model.modules())
    assert count_parameters(model) < 0.5 * count_parameters(full_model)
    # Idempotent: a second call changes nothing.
    state = copy.deepcopy(model.state_dict())
    reparameterize(model)
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in state.items())
    # The deploy state dict loads strictly into a model built in deploy form.
    deployed = build_model(ModelConfig(), deploy=True).eval()
    deployed.load_state_dict(model.state_dict(), strict=True)
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        assert torch.equal(deployed(x), model(x))


def test_reparameterize_is_a_no_op_without_gcblocks() -> None:
    model = build_model(ModelConfig(gcblock=False)).eval()
    state = copy.deepcopy(model.state_dict())
    assert reparameterize(model) is model
    assert model.state_dict().keys() == state.keys()
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in state.items())
