"""The paper's network family: DDRNet's dual-resolution skeleton (section 2.2, Figure 2).

:class:`DualResolutionNet` is the skeleton shared by both layouts:

- a stem to 1/8 (two strided 3x3 conv+BN+ReLU, then stages 2 and 3 at 1/4 and 1/8);
- stages 4, 5 and 6 in two paths, a semantic path that halves the resolution at each stage
  (1/16, 1/32, 1/64) and a detail path that stays at 1/8;
- bilateral fusion after stages 4 and 5: the detail path adds the semantic features compressed by
  a 1x1 conv+BN and upsampled, the semantic path adds the detail features brought down by strided
  3x3 conv+BN (one for 1/16, two for 1/32), both taken before the exchange;
- a pyramid pooling module (DAPPM or SSPPM) on the 1/64 features, upsampled and added to the
  detail path, then the segmentation head; the auxiliary head reads the detail path after the
  first fusion (training only).

Two layouts fill it:

- :func:`ddrnet23_slim` (Hong et al. 2021): basic residual blocks [2, 2, 2, 2] of width 32,
  bottlenecks in stage 6;
- :func:`gcnet_s` (GCNet-S, Yang et al. 2025): GCBlocks of base width 32, [4, 4, [5, 4], [5, 4],
  [2, 2]] per stage (stages 2 to 6, semantic then detail where the paths split), stride 2 at the
  first semantic block of each stage and stride 1 in the detail path.

Sizes: any input size works. Nothing is padded; every strided conv rounds up (``ceil(H/2)``) and
every upsampling is a bilinear interpolation (``align_corners=False``) to the exact size of the map
it joins, the logits being interpolated to the input size. Inputs whose height and width are
multiples of :attr:`DualResolutionNet.stride` (64) make every map an exact power-of-two reduction,
the geometry the model is trained at; the ONNX consumer pads to it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from .gcblock import GCBlock
from .heads import SegmentHead
from .layers import BasicBlock, Bottleneck, conv_bn, init_weights
from .pyramid import DAPPM, SSPPM

#: name -> pyramid pooling module class
PYRAMIDS: dict[str, type[nn.Module]] = {"dappm": DAPPM, "ssppm": SSPPM}


def _resize(x: torch.Tensor, size: torch.Size | tuple[int, int]) -> torch.Tensor:
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


class DualResolutionNet(nn.Module):
    """Dual-resolution segmentation network (see the module docstring for the data flow).

    ``train()``: ``forward(x) -> (logits, aux_logits)``; ``eval()``: ``forward(x) -> logits``.
    Logits are ``(N, num_classes, H, W)`` at the input's resolution.
    """

    #: input sizes that are multiples of this divide exactly down to the 1/64 semantic features
    stride: int = 64

    def __init__(
        self,
        *,
        stem: nn.Module,
        semantic: Sequence[nn.Module],
        detail: Sequence[nn.Module],
        compression: Sequence[nn.Module],
        down: Sequence[nn.Module],
        spp: nn.Module,
        head: nn.Module,
        aux_head: nn.Module,
    ):
        super().__init__()
        if not (len(semantic) == len(detail) == 3 and len(compression) == len(down) == 2):
            raise ValueError("expected 3 semantic and detail stages and 2 fusions")
        self.stem = stem
        self.semantic = nn.ModuleList(semantic)
        self.detail = nn.ModuleList(detail)
        self.compression = nn.ModuleList(compression)
        self.down = nn.ModuleList(down)
        self.spp = spp
        self.head = head
        self.aux_head = aux_head

    def _fuse(self, i: int, s: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Bilateral fusion ``i``: each path adds the other's pre-fusion features."""
        s_out = s + self.down[i](F.relu(d))
        d_out = d + _resize(self.compression[i](F.relu(s)), d.shape[-2:])
        return s_out, d_out

    def forward(self, x: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        size = x.shape[-2:]
        x = self.stem(x)
        s, d = self._fuse(0, self.semantic[0](x), self.detail[0](x))
        aux_features = d
        s = self.semantic[1](F.relu(s))
        d = self.detail[1](F.relu(d))
        s, d = self._fuse(1, s, d)
        s = self.semantic[2](F.relu(s))
        d = self.detail[2](F.relu(d))
        s = _resize(self.spp(s), d.shape[-2:])
        logits = _resize(self.head(s + d), size)
        if not self.training:
            return logits
        return logits, _resize(self.aux_head(aux_features), size)


def _stage(
    make: Callable[[int, int, int, bool], nn.Module],
    in_channels: int,
    out_channels: int,
    blocks: int,
    stride: int,
    *,
    act_last: bool,
) -> nn.Sequential:
    """``blocks`` blocks, the first strided and widening; the last without ReLU unless asked."""
    layers = [
        make(
            in_channels if i == 0 else out_channels,
            out_channels,
            stride if i == 0 else 1,
            act_last or i < blocks - 1,
        )
        for i in range(blocks)
    ]
    return nn.Sequential(*layers)


def _fusions(width: int) -> tuple[list[nn.Module], list[nn.Module]]:
    """DDRNet's fusion convs for detail width ``2w`` and semantic widths ``4w``, ``8w``."""
    compression: list[nn.Module] = [
        conv_bn(width * 4, width * 2, 1),
        conv_bn(width * 8, width * 2, 1),
    ]
    down: list[nn.Module] = [
        conv_bn(width * 2, width * 4, 3, 2),
        nn.Sequential(
            conv_bn(width * 2, width * 4, 3, 2, act=True), conv_bn(width * 4, width * 8, 3, 2)
        ),
    ]
    return compression, down


def _stem_convs(width: int) -> list[nn.Module]:
    return [conv_bn(3, width, 3, 2, act=True), conv_bn(width, width, 3, 2, act=True)]


def ddrnet23_slim(
    num_classes: int,
    *,
    pyramid: str = "dappm",
    planes: int = 32,
    spp_planes: int = 128,
    head_planes: int = 64,
    blocks: Sequence[int] = (2, 2, 2, 2),
) -> DualResolutionNet:
    """DDRNet-23-slim (planes 32, spp planes 128, head planes 64, basic blocks [2, 2, 2, 2])."""
    w = planes

    def basic(i: int, o: int, s: int, act: bool) -> nn.Module:
        return BasicBlock(i, o, s, act=act)

    def bottleneck(i: int, o: int, s: int, act: bool) -> nn.Module:
        return Bottleneck(i, o // Bottleneck.expansion, s, act=act)

    # Stages 2 and 3 end with a ReLU: DDRNet leaves it out of the block and applies it right after,
    # before both paths read the 1/8 features, which is the same function.
    stem = nn.Sequential(
        *_stem_convs(w),
        _stage(basic, w, w, blocks[0], 1, act_last=True),
        _stage(basic, w, w * 2, blocks[1], 2, act_last=True),
    )
    semantic = [
        _stage(basic, w * 2, w * 4, blocks[2], 2, act_last=False),
        _stage(basic, w * 4, w * 8, blocks[3], 2, act_last=False),
        _stage(bottleneck, w * 8, w * 16, 1, 2, act_last=False),
    ]
    detail = [
        _stage(basic, w * 2, w * 2, blocks[2], 1, act_last=False),
        _stage(basic, w * 2, w * 2, blocks[3], 1, act_last=False),
        _stage(bottleneck, w * 2, w * 4, 1, 1, act_last=False),
    ]
    return _assemble(stem, semantic, detail, w, pyramid, spp_planes, head_planes, num_classes)


def gcnet_s(
    num_classes: int,
    *,
    pyramid: str = "dappm",
    width: int = 32,
    spp_planes: int = 128,
    head_planes: int = 64,
    blocks: Sequence[int | Sequence[int]] = (4, 4, (5, 4), (5, 4), (2, 2)),
    deploy: bool = False,
) -> DualResolutionNet:
    """GCNet-S's layout: GCBlocks, base width 32, blocks [4, 4, [5, 4], [5, 4], [2, 2]].

    ``blocks`` counts GCBlocks per stage from stage 2 on: stages 2 and 3 are shared, stages 4 to
    6 give (semantic, detail). The last block of each two-path stage has no ReLU, as in DDRNet.
    ``deploy=True`` builds every GCBlock in its re-parameterized form.
    """
    w = width

    def gc(i: int, o: int, s: int, act: bool) -> nn.Module:
        return GCBlock(i, o, s, act=act, deploy=deploy)

    shared = [b for b in blocks[:2] if isinstance(b, int)]
    paths = [tuple(b) for b in blocks[2:] if not isinstance(b, int)]
    if len(shared) != 2 or len(paths) != 3 or any(len(p) != 2 for p in paths):
        raise ValueError(f"blocks must look like [4, 4, [5, 4], [5, 4], [2, 2]], got {blocks!r}")
    stem = nn.Sequential(
        *_stem_convs(w),
        _stage(gc, w, w, shared[0], 1, act_last=True),
        _stage(gc, w, w * 2, shared[1], 2, act_last=True),
    )
    semantic = [
        _stage(gc, w * 2, w * 4, paths[0][0], 2, act_last=False),
        _stage(gc, w * 4, w * 8, paths[1][0], 2, act_last=False),
        _stage(gc, w * 8, w * 16, paths[2][0], 2, act_last=False),
    ]
    detail = [
        _stage(gc, w * 2, w * 2, paths[0][1], 1, act_last=False),
        _stage(gc, w * 2, w * 2, paths[1][1], 1, act_last=False),
        _stage(gc, w * 2, w * 4, paths[2][1], 1, act_last=False),
    ]
    return _assemble(stem, semantic, detail, w, pyramid, spp_planes, head_planes, num_classes)


def _assemble(
    stem: nn.Module,
    semantic: list[nn.Module],
    detail: list[nn.Module],
    w: int,
    pyramid: str,
    spp_planes: int,
    head_planes: int,
    num_classes: int,
) -> DualResolutionNet:
    """Joins the two paths with DDRNet's fusions, pyramid and heads, initialized."""
    compression, down = _fusions(w)
    model = DualResolutionNet(
        stem=stem,
        semantic=semantic,
        detail=detail,
        compression=compression,
        down=down,
        spp=PYRAMIDS[pyramid](w * 16, spp_planes, w * 4),
        head=SegmentHead(w * 4, head_planes, num_classes),
        aux_head=SegmentHead(w * 2, head_planes, num_classes),
    )
    init_weights(model)
    return model
