"""Small building blocks shared by the networks: conv+BN units and DDRNet's residual blocks.

``BasicBlock`` and ``Bottleneck`` are DDRNet's (Hong et al., "Deep Dual-resolution Networks for
Real-time and Accurate Semantic Segmentation of Road Scenes", 2021): ResNet blocks whose final ReLU
can be left out (``act=False``), which DDRNet does on the last block of every stage so that the
bilateral fusion adds pre-activation features.
"""

from __future__ import annotations

import torch
from torch import nn


def conv_bn(
    in_channels: int,
    out_channels: int,
    kernel_size: int,
    stride: int = 1,
    *,
    act: bool = False,
) -> nn.Sequential:
    """Conv (no bias, "same" padding) + BatchNorm, then ReLU if ``act``."""
    layers: list[nn.Module] = [
        nn.Conv2d(
            in_channels,
            out_channels,
            kernel_size,
            stride=stride,
            padding=kernel_size // 2,
            bias=False,
        ),
        nn.BatchNorm2d(out_channels),
    ]
    if act:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def bn_relu_conv(
    in_channels: int,
    out_channels: int,
    kernel_size: int | tuple[int, int],
) -> nn.Sequential:
    """Pre-activation unit BatchNorm + ReLU + conv (no bias), as DDRNet's DAPPM and heads use."""
    ks = (kernel_size, kernel_size) if isinstance(kernel_size, int) else kernel_size
    return nn.Sequential(
        nn.BatchNorm2d(in_channels),
        nn.ReLU(inplace=True),
        nn.Conv2d(in_channels, out_channels, ks, padding=(ks[0] // 2, ks[1] // 2), bias=False),
    )


def _shortcut(in_channels: int, out_channels: int, stride: int) -> nn.Module:
    """A residual block's shortcut: identity, or a 1x1 conv+BN projection when the shape changes."""
    if stride != 1 or in_channels != out_channels:
        return conv_bn(in_channels, out_channels, 1, stride)
    return nn.Identity()


class BasicBlock(nn.Module):
    """ResNet basic block: two 3x3 conv+BN, a projection shortcut when the shape changes."""

    expansion = 1

    def __init__(self, in_channels: int, planes: int, stride: int = 1, *, act: bool = True):
        super().__init__()
        out_channels = planes * self.expansion
        self.conv1 = conv_bn(in_channels, planes, 3, stride, act=True)
        self.conv2 = conv_bn(planes, out_channels, 3)
        self.shortcut = _shortcut(in_channels, out_channels, stride)
        self.act: nn.Module = nn.ReLU(inplace=True) if act else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.conv2(self.conv1(x)) + self.shortcut(x))


class Bottleneck(nn.Module):
    """DDRNet's bottleneck (expansion 2): 1x1 reduce, 3x3 (strided), 1x1 expand, shortcut."""

    expansion = 2

    def __init__(self, in_channels: int, planes: int, stride: int = 1, *, act: bool = True):
        super().__init__()
        out_channels = planes * self.expansion
        self.conv1 = conv_bn(in_channels, planes, 1, act=True)
        self.conv2 = conv_bn(planes, planes, 3, stride, act=True)
        self.conv3 = conv_bn(planes, out_channels, 1)
        self.shortcut = _shortcut(in_channels, out_channels, stride)
        self.act: nn.Module = nn.ReLU(inplace=True) if act else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.conv3(self.conv2(self.conv1(x))) + self.shortcut(x))


def init_weights(module: nn.Module) -> None:
    """DDRNet's and GCNet's initialization: Kaiming-normal (fan out) convs, BN at identity."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d | nn.Conv1d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.BatchNorm2d | nn.BatchNorm1d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
