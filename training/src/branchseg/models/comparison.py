"""Comparison models of the paper's Table 4 / Figure 6, for the same 2-class task and loop.

All are randomly initialized (no weights are downloaded) and follow the contract of
:mod:`branchseg.models`: ``(logits, aux_logits)`` in training, ``logits`` in eval, at the input's
resolution (bilinear interpolation; nothing is padded).

- ``deeplabv3``: DeepLabV3 (Chen et al. 2017) on a ResNet-18 encoder at output stride 8 (layers 3
  and 4 dilated 2 and 4), torchvision's ASPP head (rates 12, 24, 36, 256 channels) and its FCN
  auxiliary head on layer 3, as torchvision's ``deeplabv3_resnet50`` is built.
- ``deeplabv3plus``: DeepLabV3+ (Chen et al. 2018) on ResNet-18 at output stride 16 (layer 4
  dilated 2), ASPP (rates 6, 12, 18), a decoder that joins layer 1 (48-channel projection) and
  refines with two 3x3 convs of 256 channels; no auxiliary head. The encoder-decoder layout of
  segmentation-models-pytorch, with plain rather than separable convs.
- ``lraspp``: torchvision's LR-ASPP on MobileNetV3-Large (dilated last stage, output stride 16);
  no auxiliary head.
- ``bisenetv2``: BiSeNetV2 (Yu et al. 2021), written here: detail branch (64, 64, 128),
  semantic branch (lambda = 1/4: stem 16, gather-and-expand layers 32, 64, 128, context
  embedding), bilateral guided aggregation, head of 1024 channels. Of the paper's four booster
  heads one is kept, on the 1/16 semantic stage, as ``aux_logits``.

torchvision's ResNet-18 basic blocks refuse ``replace_stride_with_dilation``, so the dilation is
applied to the built layers (strides set to 1, 3x3 convs dilated), as segmentation-models-pytorch
does for its ResNet encoders.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.models import mobilenet_v3_large, resnet18
from torchvision.models._utils import IntermediateLayerGetter
from torchvision.models.segmentation.deeplabv3 import ASPP, DeepLabHead
from torchvision.models.segmentation.fcn import FCNHead
from torchvision.models.segmentation.lraspp import LRASPPHead

from ..config import ModelConfig
from .layers import conv_bn, init_weights


def _resize(x: torch.Tensor, size: torch.Size | tuple[int, int]) -> torch.Tensor:
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


def _dilate(layer: nn.Module, dilation: int) -> None:
    """Turn a strided ResNet stage into a dilated one (same weights' shapes, stride 1)."""
    for m in layer.modules():
        if isinstance(m, nn.Conv2d):
            m.stride = (1, 1)
            if m.kernel_size == (3, 3):
                m.dilation = (dilation, dilation)
                m.padding = (dilation, dilation)


def _resnet18_encoder(output_stride: int) -> nn.Module:
    """ResNet-18 returning ``low`` (layer 1, 1/4), ``aux`` (layer 3) and ``out`` (layer 4)."""
    net = resnet18(weights=None)
    if output_stride == 8:
        _dilate(net.layer3, 2)
        _dilate(net.layer4, 4)
    elif output_stride == 16:
        _dilate(net.layer4, 2)
    elif output_stride != 32:
        raise ValueError(f"output_stride must be 8, 16 or 32, got {output_stride}")
    return IntermediateLayerGetter(net, {"layer1": "low", "layer3": "aux", "layer4": "out"})


class DeepLabV3(nn.Module):
    """DeepLabV3 with a ResNet-18 encoder (output stride 8) and an FCN auxiliary head."""

    def __init__(self, num_classes: int):
        super().__init__()
        self.encoder = _resnet18_encoder(8)
        self.head = DeepLabHead(512, num_classes)
        self.aux_head = FCNHead(256, num_classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        size = x.shape[-2:]
        feats = self.encoder(x)
        logits = _resize(self.head(feats["out"]), size)
        if not self.training:
            return logits
        return logits, _resize(self.aux_head(feats["aux"]), size)


class DeepLabV3Plus(nn.Module):
    """DeepLabV3+ with a ResNet-18 encoder (output stride 16); no auxiliary head."""

    def __init__(self, num_classes: int):
        super().__init__()
        self.encoder = _resnet18_encoder(16)
        self.aspp = ASPP(512, [6, 12, 18], 256)
        self.low_proj = conv_bn(64, 48, 1, act=True)
        self.decoder = nn.Sequential(
            conv_bn(256 + 48, 256, 3, act=True),
            conv_bn(256, 256, 3, act=True),
            nn.Conv2d(256, num_classes, 1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, None]:
        size = x.shape[-2:]
        feats = self.encoder(x)
        low = feats["low"]
        context = _resize(self.aspp(feats["out"]), low.shape[-2:])
        logits = _resize(self.decoder(torch.cat([context, self.low_proj(low)], dim=1)), size)
        return (logits, None) if self.training else logits


class LRASPP(nn.Module):
    """torchvision's LR-ASPP on MobileNetV3-Large (dilated, output stride 16)."""

    def __init__(self, num_classes: int):
        super().__init__()
        backbone = mobilenet_v3_large(weights=None, dilated=True).features
        # The stage ends where torchvision's lraspp_mobilenet_v3_large taps them: the last block
        # at 1/8 ("low") and the last layer ("high").
        stages = [0] + [i for i, b in enumerate(backbone) if getattr(b, "_is_cn", False)]
        stages.append(len(backbone) - 1)
        low, high = stages[-4], stages[-1]
        self.encoder = IntermediateLayerGetter(backbone, {str(low): "low", str(high): "high"})
        low_ch = backbone[low].out_channels
        high_ch = backbone[high].out_channels
        self.head = LRASPPHead(low_ch, high_ch, num_classes, 128)

    def forward(self, x: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, None]:
        size = x.shape[-2:]
        logits = _resize(self.head(self.encoder(x)), size)
        return (logits, None) if self.training else logits


def _dw_bn(channels: int, stride: int = 1) -> nn.Sequential:
    """Depthwise 3x3 conv + BN (no activation)."""
    return nn.Sequential(
        nn.Conv2d(channels, channels, 3, stride, 1, groups=channels, bias=False),
        nn.BatchNorm2d(channels),
    )


class _GatherExpand(nn.Module):
    """BiSeNetV2's gather-and-expand layer (expansion 6), stride 1 or 2."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1, expand: int = 6):
        super().__init__()
        mid = in_channels * expand
        layers: list[nn.Module] = [conv_bn(in_channels, in_channels, 3, act=True)]
        layers += [
            nn.Conv2d(in_channels, mid, 3, stride, 1, groups=in_channels, bias=False),
            nn.BatchNorm2d(mid),
        ]
        if stride == 2:
            layers.append(_dw_bn(mid))
        layers.append(conv_bn(mid, out_channels, 1))
        self.body = nn.Sequential(*layers)
        self.shortcut: nn.Module = (
            nn.Sequential(_dw_bn(in_channels, 2), conv_bn(in_channels, out_channels, 1))
            if stride == 2
            else nn.Identity()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.body(x) + self.shortcut(x))


class _StemBlock(nn.Module):
    def __init__(self, out_channels: int = 16):
        super().__init__()
        self.conv = conv_bn(3, out_channels, 3, 2, act=True)
        self.left = nn.Sequential(
            conv_bn(out_channels, out_channels // 2, 1, act=True),
            conv_bn(out_channels // 2, out_channels, 3, 2, act=True),
        )
        self.right = nn.MaxPool2d(3, 2, 1)
        self.fuse = conv_bn(out_channels * 2, out_channels, 3, act=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(x)
        return self.fuse(torch.cat([self.left(x), self.right(x)], dim=1))


class _ContextEmbedding(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.gap = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.BatchNorm2d(channels))
        self.gap_conv = conv_bn(channels, channels, 1, act=True)
        self.conv = conv_bn(channels, channels, 3, act=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x + self.gap_conv(self.gap(x)))


class _GuidedAggregation(nn.Module):
    """Bilateral guided aggregation of the 1/8 detail and 1/32 semantic features."""

    def __init__(self, channels: int = 128):
        super().__init__()
        self.detail_keep = nn.Sequential(_dw_bn(channels), nn.Conv2d(channels, channels, 1))
        self.detail_down = nn.Sequential(
            conv_bn(channels, channels, 3, 2), nn.AvgPool2d(3, 2, 1, ceil_mode=False)
        )
        self.semantic_up = conv_bn(channels, channels, 3)
        self.semantic_keep = nn.Sequential(_dw_bn(channels), nn.Conv2d(channels, channels, 1))
        self.fuse = conv_bn(channels, channels, 3, act=True)

    def forward(self, detail: torch.Tensor, semantic: torch.Tensor) -> torch.Tensor:
        size = detail.shape[-2:]
        high = self.detail_keep(detail) * torch.sigmoid(_resize(self.semantic_up(semantic), size))
        low = self.detail_down(detail) * torch.sigmoid(self.semantic_keep(semantic))
        return self.fuse(high + _resize(low, size))


def _bisenet_head(in_channels: int, mid_channels: int, num_classes: int) -> nn.Sequential:
    return nn.Sequential(
        conv_bn(in_channels, mid_channels, 3, act=True),
        nn.Dropout(0.1),
        nn.Conv2d(mid_channels, num_classes, 1),
    )


class BiSeNetV2(nn.Module):
    """BiSeNetV2 (lambda = 1/4, d = 6), one booster head on the 1/16 semantic stage."""

    def __init__(self, num_classes: int):
        super().__init__()
        self.detail = nn.Sequential(
            conv_bn(3, 64, 3, 2, act=True),
            conv_bn(64, 64, 3, act=True),
            conv_bn(64, 64, 3, 2, act=True),
            conv_bn(64, 64, 3, act=True),
            conv_bn(64, 64, 3, act=True),
            conv_bn(64, 128, 3, 2, act=True),
            conv_bn(128, 128, 3, act=True),
            conv_bn(128, 128, 3, act=True),
        )
        self.stem = _StemBlock(16)
        self.stage3 = nn.Sequential(_GatherExpand(16, 32, 2), _GatherExpand(32, 32))
        self.stage4 = nn.Sequential(_GatherExpand(32, 64, 2), _GatherExpand(64, 64))
        self.stage5 = nn.Sequential(
            _GatherExpand(64, 128, 2), *(_GatherExpand(128, 128) for _ in range(3))
        )
        self.context = _ContextEmbedding(128)
        self.aggregate = _GuidedAggregation(128)
        self.head = _bisenet_head(128, 1024, num_classes)
        self.aux_head = _bisenet_head(64, 256, num_classes)
        init_weights(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        size = x.shape[-2:]
        detail = self.detail(x)
        s4 = self.stage4(self.stage3(self.stem(x)))
        semantic = self.context(self.stage5(s4))
        logits = _resize(self.head(self.aggregate(detail, semantic)), size)
        if not self.training:
            return logits
        return logits, _resize(self.aux_head(s4), size)


COMPARISON_MODELS: dict[str, type[nn.Module]] = {
    "bisenetv2": BiSeNetV2,
    "deeplabv3": DeepLabV3,
    "deeplabv3plus": DeepLabV3Plus,
    "lraspp": LRASPP,
}


def build_comparison(config: ModelConfig) -> nn.Module:
    """The comparison model ``config.arch`` for ``config.num_classes`` classes."""
    try:
        cls = COMPARISON_MODELS[config.arch]
    except KeyError:
        raise ValueError(
            f"{config.arch!r} is not a comparison model; expected one of "
            f"{', '.join(COMPARISON_MODELS)}"
        ) from None
    return cls(config.num_classes)
