"""GCBlock, the Golden Cudgel block of GCNet (Yang et al., "Golden Cudgel Network for Real-Time
Semantic Segmentation", CVPR 2025; the paper's ref. [36], its section 2.2.1).

Training form, summed and then (unless ``act=False``) passed through a ReLU::

    3x3 conv+BN -> 1x1 conv+BN     (path_3x3_1)
    3x3 conv+BN -> 1x1 conv+BN     (path_3x3_2)
    1x1 conv+BN -> 1x1 conv+BN     (path_1x1)
    BN                              (path_identity, only when stride is 1 and channels agree)

Every path is linear in its input once BatchNorm uses its running statistics, so in eval mode the
block equals one 3x3 convolution with bias: BN folds into the conv before it, a 1x1 conv after a
3x3 conv is a matrix product over channels (exact at the borders too, because the second conv has
no padding), the 1x1 and identity paths are 3x3 kernels that are zero off centre, and parallel
paths add. :meth:`GCBlock.reparameterize` does this once and in place; the fold is computed in
float64 and stored in the parameters' dtype.
"""

from __future__ import annotations

import torch
from torch import nn


def _fold_bn(weight: torch.Tensor, bn: nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    """Kernel and bias of ``bn(conv(x))`` for a conv without bias, in float64."""
    assert bn.running_mean is not None and bn.running_var is not None
    scale = bn.weight.double() / torch.sqrt(bn.running_var.double() + bn.eps)
    kernel = weight.double() * scale.reshape(-1, 1, 1, 1)
    bias = bn.bias.double() - bn.running_mean.double() * scale
    return kernel, bias


class ConvBN(nn.Module):
    """Convolution without bias followed by BatchNorm; :meth:`fold` gives the fused pair."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int = 1):
        super().__init__()
        self.conv = nn.Conv2d(
            in_channels, out_channels, kernel_size, stride, kernel_size // 2, bias=False
        )
        self.bn = nn.BatchNorm2d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.bn(self.conv(x))

    def fold(self) -> tuple[torch.Tensor, torch.Tensor]:
        return _fold_bn(self.conv.weight, self.bn)


class ConvPath(nn.Module):
    """``first`` (kxk conv+BN, strided) then ``second`` (1x1 conv+BN)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int):
        super().__init__()
        self.first = ConvBN(in_channels, out_channels, kernel_size, stride)
        self.second = ConvBN(out_channels, out_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.second(self.first(x))

    def fold(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The path as one 3x3 kernel ``(out, in, 3, 3)`` and bias, float64."""
        k1, b1 = self.first.fold()
        k2, b2 = self.second.fold()
        k2 = k2[:, :, 0, 0]
        kernel = torch.einsum("om,mikl->oikl", k2, k1)
        if kernel.shape[-1] == 1:
            kernel = nn.functional.pad(kernel, [1, 1, 1, 1])
        return kernel, k2 @ b1 + b2


class GCBlock(nn.Module):
    """Golden Cudgel block: 3x3 conv, stride 1 or 2, ``in_channels`` -> ``out_channels``.

    ``deploy=True`` builds the deploy form directly (one ``nn.Conv2d`` named ``conv``), e.g. to
    load a re-parameterized checkpoint; otherwise call :meth:`reparameterize` after training.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        stride: int = 1,
        *,
        act: bool = True,
        deploy: bool = False,
    ):
        super().__init__()
        if stride not in (1, 2):
            raise ValueError(f"GCBlock stride must be 1 or 2, got {stride}")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.stride = stride
        self.deploy = deploy
        self.act: nn.Module = nn.ReLU(inplace=True) if act else nn.Identity()
        if deploy:
            self.conv = self._deploy_conv()
            return
        self.path_3x3_1 = ConvPath(in_channels, out_channels, 3, stride)
        self.path_3x3_2 = ConvPath(in_channels, out_channels, 3, stride)
        self.path_1x1 = ConvPath(in_channels, out_channels, 1, stride)
        self.path_identity = (
            nn.BatchNorm2d(in_channels) if in_channels == out_channels and stride == 1 else None
        )

    def _deploy_conv(self) -> nn.Conv2d:
        return nn.Conv2d(self.in_channels, self.out_channels, 3, self.stride, 1, bias=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.deploy:
            return self.act(self.conv(x))
        out = self.path_3x3_1(x) + self.path_3x3_2(x) + self.path_1x1(x)
        if self.path_identity is not None:
            out = out + self.path_identity(x)
        return self.act(out)

    @torch.no_grad()
    def equivalent_conv(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The 3x3 kernel and bias equal to the training form in eval mode (float64)."""
        if self.deploy:
            return self.conv.weight.double(), self.conv.bias.double()
        kernel, bias = self.path_3x3_1.fold()
        for path in (self.path_3x3_2, self.path_1x1):
            k, b = path.fold()
            kernel, bias = kernel + k, bias + b
        if self.path_identity is not None:
            eye = torch.zeros_like(kernel)
            idx = torch.arange(self.in_channels, device=kernel.device)
            eye[idx, idx, 1, 1] = 1.0
            k, b = _fold_bn(eye, self.path_identity)
            kernel, bias = kernel + k, bias + b
        return kernel, bias

    @torch.no_grad()
    def reparameterize(self) -> None:
        """Replace the paths by their equivalent 3x3 conv, in place; a no-op when deployed."""
        if self.deploy:
            return
        kernel, bias = self.equivalent_conv()
        ref = self.path_3x3_1.first.conv.weight
        conv = self._deploy_conv().to(device=ref.device, dtype=ref.dtype)
        conv.weight.copy_(kernel)
        assert conv.bias is not None
        conv.bias.copy_(bias)
        conv.train(self.training)
        for name in ("path_3x3_1", "path_3x3_2", "path_1x1", "path_identity"):
            delattr(self, name)
        self.conv = conv
        self.deploy = True
