"""How much of a split's branch pixels any logit map at 1/STRIDE resolution could recover.

DDRNet predicts at 1/8 of the input resolution and upsamples its logits bilinearly
(``align_corners=False``), so a twig narrower than the grid may be out of any weights' reach.
This fits, for each mask of the split, a free logit map at that resolution to the mask itself
(Adam on a logistic loss, from the area-averaged mask), upsamples it as the network does, and
scores the result like ``branchseg eval``: IoU from one confusion matrix over the split, and the
branch recall by width (:class:`branchseg.metrics.WidthRecall`). The fit is not run to
convergence, so the numbers are a rough bound, not an exact one.

Run with ``python scripts/logit_ceiling.py DATA_ROOT [--split test] [--stride 8] [--steps 150]``
(needs torch; about two minutes for the 120 held-out frames on two cores).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
import torch.nn.functional as F

from branchseg.data.sources import open_split
from branchseg.metrics import ConfusionMatrix, WidthRecall


def fit(mask: np.ndarray, stride: int, steps: int) -> np.ndarray:
    """The upsampled prediction of logits at 1/``stride`` resolution fitted to ``mask``."""
    h, w = mask.shape
    target = torch.from_numpy((mask == 1).astype(np.float32))[None, None]
    weight = torch.from_numpy((mask != 255).astype(np.float32))[None, None]
    sign = 2 * target - 1
    # Pad to a multiple of the stride, as the runtime pads frames.
    ph, pw = -h % stride, -w % stride
    grid = F.avg_pool2d(F.pad(target, (0, pw, 0, ph)), stride)
    logits = (4 * (2 * grid - 1)).requires_grad_(True)
    opt = torch.optim.Adam([logits], lr=0.5)

    def upsampled() -> torch.Tensor:
        full = F.interpolate(logits, size=(h + ph, w + pw), mode="bilinear", align_corners=False)
        return full[..., :h, :w]

    for _ in range(steps):
        loss = (F.softplus(-4 * sign * upsampled()) * weight).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return (upsampled() > 0)[0, 0].numpy().astype(np.uint8)


def main() -> None:
    """Command-line entry point."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("data", help="data set root (folder format)")
    p.add_argument("--split", default="test")
    p.add_argument("--stride", type=int, default=8, help="output stride of the network (8)")
    p.add_argument("--steps", type=int, default=150, help="Adam steps per mask (150)")
    args = p.parse_args()
    source = open_split(args.data, "folder", args.split)
    cm, widths = ConfusionMatrix(2), WidthRecall()
    for i in range(len(source)):
        mask = source.load(i)[1]
        pred = fit(mask, args.stride, args.steps)
        cm.update(pred, mask)
        widths.update(pred, mask)
    s = cm.scores(["background", "branch"])
    print(f"{len(source)} masks, stride {args.stride}, {args.steps} steps each")
    print(f"mIoU {100 * s['mIoU']:.2f}, IoU branch {100 * s['IoU']['branch']:.2f}")
    for name, v in widths.scores().items():
        print(f"width {name:>5} px: recall {100 * v['recall']:.1f} ({100 * v['share']:.1f} %)")


if __name__ == "__main__":
    main()
