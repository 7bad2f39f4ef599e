"""Fixtures of the model tests (one CPU thread, seeding, BatchNorm statistics, error measures)
and of the ``photo`` domain's (stand-in background photographs).

Modules opt in with ``pytestmark = pytest.mark.usefixtures("single_thread", "seeded")``, which
leaves the data and training tests of this folder alone. The helpers (``randomize_bn``,
``perturb_bn``, ``errors``) are fixtures because the repository's other test folder has a
``conftest`` module too, so neither can be imported by name.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch import nn

from branchseg.data.backgrounds import load_backgrounds


def randomize_batchnorm(model: nn.Module, seed: int = 0) -> nn.Module:
    """Give every BatchNorm non-trivial running statistics and affine parameters, in place.

    Means ~ N(0, 0.1), variances in [0.5, 1.5], weights in [0.5, 1.5], biases ~ N(0, 0.1): far
    enough from the identity that a wrong fold shows, near enough that activations stay O(1).
    """
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):
                c = m.num_features
                assert m.running_mean is not None and m.running_var is not None
                m.running_mean.copy_(0.1 * torch.randn(c, generator=gen))
                m.running_var.copy_(0.5 + torch.rand(c, generator=gen))
                m.weight.copy_(0.5 + torch.rand(c, generator=gen))
                m.bias.copy_(0.1 * torch.randn(c, generator=gen))
    return model


def perturb_affine(model: nn.Module, seed: int = 0) -> nn.Module:
    """Scale BatchNorm weights by U[0.8, 1.2] and add N(0, 0.05) to the biases, in place."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):
                c = m.num_features
                m.weight.mul_(0.8 + 0.4 * torch.rand(c, generator=gen))
                m.bias.add_(0.05 * torch.randn(c, generator=gen))
    return model


def errors(got: torch.Tensor, ref: torch.Tensor) -> tuple[float, float]:
    """(max absolute difference, that over the max absolute reference value)."""
    abs_err = (got - ref).abs().max().item()
    return abs_err, abs_err / max(ref.abs().max().item(), 1e-30)


@pytest.fixture(scope="module")
def single_thread() -> Iterator[None]:
    """Run a module's tests on one thread, then restore the thread count.

    At these input sizes a second thread gains little, and when other processes share the cores,
    waiting worker threads made single forward passes 10x slower than running serially.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def seeded() -> None:
    """Seed torch's global generator before each test (random inputs and initializations)."""
    torch.manual_seed(0)


@pytest.fixture(scope="session")
def randomize_bn() -> Callable[..., nn.Module]:
    return randomize_batchnorm


@pytest.fixture(scope="session")
def perturb_bn() -> Callable[..., nn.Module]:
    return perturb_affine


@pytest.fixture(name="errors", scope="session")
def errors_fixture() -> Callable[[torch.Tensor, torch.Tensor], tuple[float, float]]:
    return errors


@pytest.fixture()
def photo_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """Two small tree-free 'photographs' (a gradient sky, a noisy field) as the backgrounds."""
    rng = np.random.default_rng(0)
    sky = np.zeros((120, 160, 3), np.uint8)
    sky[..., 0] = np.linspace(230, 120, 120)[:, None]  # BGR: blue rises towards the zenith
    sky[..., 1] = 180
    field = rng.integers(40, 140, (120, 160, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "sky.png"), sky)
    cv2.imwrite(str(tmp_path / "field.jpg"), field)
    monkeypatch.setenv("BRANCHSEG_BACKGROUNDS", str(tmp_path))
    load_backgrounds.cache_clear()
    yield tmp_path
    load_backgrounds.cache_clear()
