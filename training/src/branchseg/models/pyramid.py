"""Pyramid pooling context modules on the 1/64 semantic features: DAPPM and SSPPM.

- :class:`DAPPM`, DDRNet's deep aggregation pyramid pooling module: average pools of kernel
  5/9/17 (strides 2/4/8) and a global pool, each upsampled and fused hierarchically.
- :class:`SSPPM`, the paper's Strip-Swift pyramid pooling module (section 2.2.2, Figure 3): a 1x1
  channel reduction, a serial pipeline of four 5x5 max-pools (stride 1, padding 2) each followed by
  a 3x3 conv, a strip-pooling branch, concatenation and a 1x1 fusing conv.

Both use DDRNet's pre-activation units (BatchNorm, ReLU, conv), since their input is the
un-activated output of the last semantic stage, and both end like DAPPM: fusing conv plus a 1x1
shortcut of the input.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .layers import bn_relu_conv


def _upsample(x: torch.Tensor, size: tuple[int, int] | torch.Size) -> torch.Tensor:
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


class DAPPM(nn.Module):
    """Deep Aggregation Pyramid Pooling Module (DDRNet, Hong et al. 2021, section III-B)."""

    def __init__(self, in_channels: int, branch_channels: int, out_channels: int):
        super().__init__()
        self.scale0 = bn_relu_conv(in_channels, branch_channels, 1)
        pools: list[nn.Module] = [
            nn.AvgPool2d(kernel_size=k, stride=k // 2, padding=k // 2) for k in (5, 9, 17)
        ]
        pools.append(nn.AdaptiveAvgPool2d(1))
        self.scales = nn.ModuleList(
            nn.Sequential(pool, bn_relu_conv(in_channels, branch_channels, 1)) for pool in pools
        )
        self.process = nn.ModuleList(
            bn_relu_conv(branch_channels, branch_channels, 3) for _ in pools
        )
        self.compression = bn_relu_conv(branch_channels * (len(pools) + 1), out_channels, 1)
        self.shortcut = bn_relu_conv(in_channels, out_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        outs = [self.scale0(x)]
        for scale, process in zip(self.scales, self.process, strict=True):
            outs.append(process(_upsample(scale(x), size) + outs[-1]))
        return self.compression(torch.cat(outs, dim=1)) + self.shortcut(x)


class StripPooling(nn.Module):
    """Means over whole columns and rows, a 1-D conv (kernel 3) along each, broadcast back.

    Returns ``(N, 2C, H, W)``: the vertical strip (mean over H, conv along W) then the horizontal
    strip (mean over W, conv along H). The means are written as reductions (``ReduceMean`` in
    ONNX), not as pools with a size taken from the input, so the exported graph keeps dynamic
    height and width.
    """

    def __init__(self, channels: int, out_channels: int | None = None):
        super().__init__()
        out = channels if out_channels is None else out_channels
        self.along_width = bn_relu_conv(channels, out, (1, 3))
        self.along_height = bn_relu_conv(channels, out, (3, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        columns = self.along_width(x.mean(dim=2, keepdim=True))  # (N, C, 1, W)
        rows = self.along_height(x.mean(dim=3, keepdim=True))  # (N, C, H, 1)
        return torch.cat([columns.expand(-1, -1, h, -1), rows.expand(-1, -1, -1, w)], dim=1)


class SSPPM(nn.Module):
    """Strip-Swift Pyramid Pooling Module (the paper's section 2.2.2).

    ``y0 = reduce(x)`` (1x1), then ``y_k = conv3x3_k(maxpool5x5(y_{k-1}))`` for k = 1..4: max-pools
    of stride 1 in series, so the pooled receptive field grows 5, 9, 13, 17, and each pool is
    followed by a 3x3 conv. The strip branch pools ``y0``. ``out = fuse(cat[y0, y1..y4, strips])
    + shortcut(x)``.

    Choices where the paper is silent: the pipeline feeds each conv's output to the next pool (a
    pooling-convolution pipeline rather than pooled copies of ``y0``); the two strips enter the
    concatenation as two branches (the paper concatenates "the horizontal/vertical strip pooling
    layers"); DAPPM's 1x1 shortcut and pre-activation units are kept, since SSPPM "reformulates
    the DAPPM" and with them the parameter count lands closest to Table 2.
    """

    def __init__(
        self,
        in_channels: int,
        branch_channels: int,
        out_channels: int,
        *,
        num_pools: int = 4,
        pool_size: int = 5,
    ):
        super().__init__()
        self.reduce = bn_relu_conv(in_channels, branch_channels, 1)
        self.pool = nn.MaxPool2d(pool_size, stride=1, padding=pool_size // 2)
        self.convs = nn.ModuleList(
            bn_relu_conv(branch_channels, branch_channels, 3) for _ in range(num_pools)
        )
        self.strips = StripPooling(branch_channels)
        self.fuse = bn_relu_conv(branch_channels * (num_pools + 3), out_channels, 1)
        self.shortcut = bn_relu_conv(in_channels, out_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.reduce(x)
        outs = [y]
        for conv in self.convs:
            outs.append(conv(self.pool(outs[-1])))
        outs.append(self.strips(y))
        return self.fuse(torch.cat(outs, dim=1)) + self.shortcut(x)
