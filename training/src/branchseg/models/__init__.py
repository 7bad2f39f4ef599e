"""Model factory: :func:`build_model` from a :class:`~branchseg.config.ModelConfig`.

Every model returned here follows one contract:

- ``model.train()``: ``forward(x) -> (logits, aux_logits)``, both ``(N, C, H, W)`` at the input's
  resolution (``aux_logits`` is None for comparison models without an auxiliary head);
- ``model.eval()``: ``forward(x) -> logits``;
- ``model.stride``: input sizes that are multiples of it give exact feature-map alignment
  (any size runs: the networks interpolate, nothing is padded);
- ``model.config``: the :class:`~branchseg.config.ModelConfig` it was built from.
"""

from __future__ import annotations

import torch
from torch import nn

from ..config import ModelConfig
from .ddrnet import DualResolutionNet, ddrnet23_slim, gcnet_s
from .gcblock import GCBlock

__all__ = [
    "DualResolutionNet",
    "GCBlock",
    "build_model",
    "calibrate_batchnorm",
    "count_parameters",
    "ddrnet23_slim",
    "gcnet_s",
    "reparameterize",
]


def build_model(config: ModelConfig, *, deploy: bool = False) -> nn.Module:
    """Build the network ``config`` describes, randomly initialized.

    ``deploy=True`` builds GCBlocks directly in their re-parameterized form (for loading a
    deploy-form state dict); it changes nothing for models without GCBlocks.
    """
    model: nn.Module
    if config.arch == "ddrnet":
        pyramid = "ssppm" if config.ssppm else "dappm"
        if config.gcblock:
            model = gcnet_s(config.num_classes, pyramid=pyramid, deploy=deploy)
        else:
            model = ddrnet23_slim(config.num_classes, pyramid=pyramid)
    else:
        from .comparison import build_comparison

        model = build_comparison(config)
    model.config = config
    model.stride = config.stride
    return model


def reparameterize(model: nn.Module) -> nn.Module:
    """Fold every GCBlock of ``model`` into one 3x3 conv, in place; idempotent; returns ``model``.

    Exact in eval mode (BatchNorm with running statistics); a no-op for models without GCBlocks.
    """
    for module in list(model.modules()):
        if isinstance(module, GCBlock):
            module.reparameterize()
    return model


@torch.no_grad()
def calibrate_batchnorm(
    model: nn.Module,
    *,
    batches: int = 1,
    size: tuple[int, int] = (128, 192),
    batch_size: int = 8,
    seed: int = 0,
) -> nn.Module:
    """Set every BatchNorm's running statistics to those of random images; in place.

    A freshly built network's BatchNorms hold mean 0 and variance 1, which in eval mode lets
    activations grow from block to block; a few forward passes in training mode (cumulative
    averages) give an untrained model sane eval-mode outputs, e.g. for exporting one to test a
    pipeline. The BatchNorms after global and strip pooling see one value per image, hence the
    default of 8 images. The model's mode and the BatchNorm momenta are restored; returns ``model``.
    """
    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    momenta = [m.momentum for m in norms]
    was_training = model.training
    gen = torch.Generator().manual_seed(seed)
    device = next(model.parameters()).device
    for m in norms:
        m.reset_running_stats()
        m.momentum = None
    model.train()
    for _ in range(batches):
        # Per-image, per-channel contrast and brightness, so that pooled features (global and
        # strip means) vary between images as they do between photographs; with plain noise
        # they are nearly constant and their BatchNorms would amplify rounding errors.
        x = torch.randn(batch_size, 3, *size, generator=gen)
        scale = 0.5 + torch.rand(batch_size, 3, 1, 1, generator=gen)
        shift = 2 * torch.rand(batch_size, 3, 1, 1, generator=gen) - 1
        model((x * scale + shift).to(device))
    for m, momentum in zip(norms, momenta, strict=True):
        m.momentum = momentum
    model.train(was_training)
    return model


def count_parameters(model: nn.Module) -> int:
    """Number of parameters (every tensor ``model.parameters()`` yields, BN affine included)."""
    return sum(p.numel() for p in model.parameters())
