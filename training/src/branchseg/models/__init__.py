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

from torch import nn

from ..config import ModelConfig
from .ddrnet import DualResolutionNet, ddrnet23_slim, gcnet_s
from .gcblock import GCBlock

__all__ = [
    "DualResolutionNet",
    "GCBlock",
    "build_model",
    "count_parameters",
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


def count_parameters(model: nn.Module) -> int:
    """Number of parameters (every tensor ``model.parameters()`` yields, BN affine included)."""
    return sum(p.numel() for p in model.parameters())
