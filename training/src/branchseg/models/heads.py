"""Segmentation heads of DDRNet and GCNet: BN, ReLU, 3x3 conv, BN, ReLU, 1x1 classifier."""

from __future__ import annotations

import torch
from torch import nn

from .layers import bn_relu_conv


class SegmentHead(nn.Module):
    """DDRNet's ``segmenthead`` (GCNet's ``GCNetHead`` has the same layout)."""

    def __init__(self, in_channels: int, mid_channels: int, num_classes: int):
        super().__init__()
        self.conv = bn_relu_conv(in_channels, mid_channels, 3)
        self.classifier = nn.Sequential(
            nn.BatchNorm2d(mid_channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(mid_channels, num_classes, 1, bias=True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.classifier(self.conv(x))
