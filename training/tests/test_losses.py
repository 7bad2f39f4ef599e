"""SegmentationLoss and BOM (the paper's section 2.2.3, as pinned in issue 4) on hand-made maps."""

from __future__ import annotations

import math

import pytest
import torch

from branchseg.config import ModelConfig
from branchseg.losses import (
    SegmentationLoss,
    boundary_focal_loss,
    boundary_target,
    edge_probability,
)
from branchseg.models import build_model

pytestmark = pytest.mark.usefixtures("single_thread", "seeded")


def _labels(rows: list[str]) -> torch.Tensor:
    """ASCII art to a (1, H, W) label map: digits are labels, '#' is the ignore index 255."""
    return torch.tensor([[255 if c == "#" else int(c) for c in r] for r in rows])[None]


def _ascii(mask: torch.Tensor) -> list[str]:
    return ["".join("x" if v else "." for v in row) for row in mask[0].int().tolist()]


def _example() -> torch.Tensor:
    """16x16: label 0 left of column 8, 1 from it; row 0 and pixel (7, 3) ignored."""
    t = torch.zeros(1, 16, 16, dtype=torch.long)
    t[:, :, 8:] = 1
    t[:, 0, :] = 255
    t[:, 7, 3] = 255
    return t


def test_boundary_target_example() -> None:
    # Boundary pixels are columns 7 and 8 of rows 1-15 (row 0 is ignored, and the ignored pixel
    # (7, 3) makes none of its label-0 neighbours a boundary); the 5x5 dilation widens them to
    # columns 5-10, the 6-pixel border margin keeps rows and columns 6-9.
    expected = ["." * 16] * 6 + ["......xxxx......"] * 4 + ["." * 16] * 6
    assert _ascii(boundary_target(_example())) == expected


def test_boundary_target_ignored_pixels_neither_count_nor_are_counted() -> None:
    art = [
        "0000000000000000",
        "0000000000000000",
        "0000000000000000",
        "0000000000000000",
        "0000000000000000",
        "0000000000000000",
        "000000####000000",  # a band of ignored pixels inside label 0: no boundary at all
        "000000####000000",
        "0000000000000000",
        "0000000000000000",
        "0000000000000000",
        "0000000000000000",
        "0000000000000000",
        "0000000000000000",
        "0000000000000000",
        "0000000000000000",
    ]
    assert not boundary_target(_labels(art)).any()
    # The same band of label 1 instead is a boundary, dilated by 2 and cut at the margin.
    edges = _ascii(boundary_target(_labels([r.replace("#", "1") for r in art])))
    assert edges == ["." * 16] * 6 + ["......xxxx......"] * 4 + ["." * 16] * 6


def test_boundary_target_border_margin() -> None:
    # A label change at column 3 is entirely inside the 6-pixel margin: no positive pixel.
    t = torch.zeros(1, 20, 20, dtype=torch.long)
    t[:, :, 3:] = 1
    assert not boundary_target(t).any()
    # One at column 10: columns 7-12 after dilation, rows 6-13 inside the margin.
    t = torch.zeros(1, 20, 20, dtype=torch.long)
    t[:, :, 10:] = 1
    y = boundary_target(t)[0]
    assert y.sum().item() == 8 * 6
    assert y[6:14, 7:13].all()
    # A diagonal neighbour alone makes a boundary (8-connectivity).
    t = torch.zeros(1, 20, 20, dtype=torch.long)
    t[:, 10, 10] = 1
    raw = boundary_target(t)[0]
    assert raw[7:14, 7:14].all() and raw.sum().item() == 49  # corners only via diagonals


def test_edge_probability_is_normalized_entropy() -> None:
    logits = torch.zeros(1, 3, 2, 2)
    logits[0, 0, 0, 0] = 50.0  # confident pixel
    p = edge_probability(logits)
    assert p[0, 0, 0].item() == pytest.approx(0.0, abs=1e-6)
    assert p[0, 1, 1].item() == pytest.approx(1.0, abs=1e-6)  # uniform over 3 classes


def test_bom_loss_hand_worked_example() -> None:
    """Every pixel predicts softmax (0.8, 0.2); the target is :func:`_example`.

    p = H(0.8, 0.2) / ln 2 = (0.8 ln 1.25 + 0.2 ln 5) / ln 2 = 0.50040242 / 0.69314718
      = 0.72192809 (the entropy of (0.8, 0.2) in bits).
    Valid pixels: 256 - 16 (row 0) - 1 (pixel (7, 3)) = 239; 16 boundary, 223 not.
    Boundary pixel:     0.25 (1 - p)^2 (-ln p)     = 0.25 x 0.07732396 x 0.32581517 = 0.00629861
    Non-boundary pixel: 0.75 p^2 (-ln(1 - p))      = 0.75 x 0.52118017 x 1.27986553 = 0.50028432
    L_boundary = (16 x 0.00629861 + 223 x 0.50028432) / 239 = 111.66418 / 239 = 0.46721415
    CE(main): 119 label-0 pixels at -ln 0.8 = 0.22314355, 120 label-1 at -ln 0.2 = 1.60943791:
      (26.554082 + 193.132549) / 239 = 0.91919093
    CE(aux), logits 0: ln 2 = 0.69314718
    total = 0.91919093 + 0.4 x 0.69314718 + 5 x 0.46721415 = 3.53252054
    """
    target = _example()
    logits = torch.empty(1, 2, 16, 16)
    logits[:, 0], logits[:, 1] = math.log(0.8), math.log(0.2)
    aux = torch.zeros(1, 2, 16, 16)
    assert boundary_focal_loss(logits, target).item() == pytest.approx(0.46721415, abs=1e-6)
    total, parts = SegmentationLoss(bom=True)((logits, aux), target)
    assert parts["seg"] == pytest.approx(0.91919093, abs=1e-6)
    assert parts["aux"] == pytest.approx(0.69314718, abs=1e-6)
    assert parts["boundary"] == pytest.approx(0.46721415, abs=1e-6)
    assert parts["total"] == pytest.approx(3.53252054, abs=1e-5)
    assert total.item() == pytest.approx(3.53252054, abs=1e-5)


def test_parts_and_switches() -> None:
    target = _example()
    logits = torch.randn(1, 2, 16, 16, requires_grad=True)
    total, parts = SegmentationLoss(bom=False)((logits, None), target)
    assert set(parts) == {"seg", "aux", "boundary", "total"}
    assert parts["aux"] == 0.0 and parts["boundary"] == 0.0
    assert parts["total"] == pytest.approx(parts["seg"])
    # A bare logits tensor (an eval-mode output) is one without an auxiliary head.
    assert SegmentationLoss(bom=False)(logits, target)[1] == parts
    # The weights: total = seg + aux_weight x aux + boundary_weight x boundary.
    aux = torch.randn(1, 2, 16, 16)
    loss = SegmentationLoss(bom=True, aux_weight=0.3, boundary_weight=2.0)
    total, parts = loss((logits, aux), target)
    expected = parts["seg"] + 0.3 * parts["aux"] + 2.0 * parts["boundary"]
    assert parts["total"] == pytest.approx(expected, rel=1e-6)
    total.backward()
    assert logits.grad is not None and logits.grad.abs().sum() > 0


def test_boundary_loss_has_gradient_and_resizes() -> None:
    target = _example()
    logits = torch.randn(1, 2, 8, 8, requires_grad=True)  # half resolution: resized to 16x16
    boundary_focal_loss(logits, target).backward()
    assert logits.grad is not None and logits.grad.abs().sum() > 0


def test_all_ignored_is_zero_not_nan() -> None:
    target = torch.full((2, 16, 16), 255, dtype=torch.long)
    logits = torch.randn(2, 2, 16, 16, requires_grad=True)
    total, parts = SegmentationLoss(bom=True)((logits, logits), target)
    assert parts == {"seg": 0.0, "aux": 0.0, "boundary": 0.0, "total": 0.0}
    total.backward()


def test_bad_target() -> None:
    with pytest.raises(ValueError, match="LongTensor"):
        SegmentationLoss(bom=True)(torch.zeros(1, 2, 4, 4), torch.zeros(1, 4, 4))


def test_loss_decreases_on_a_tiny_batch() -> None:
    """The full model (GCBlock + SSPPM + BOM) fits one tiny batch: 10 Adam steps cut the loss.

    Batch statistics of 2 images make single steps noisy, hence the best of the last three.
    """
    model = build_model(ModelConfig())
    model.train()
    images = torch.randn(2, 3, 64, 96)
    target = torch.zeros(2, 64, 96, dtype=torch.long)
    target[:, :, 40:52] = 1  # a vertical "branch"
    target[0, 40:48, :] = 1
    criterion = SegmentationLoss(bom=True)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(10):
        optimizer.zero_grad()
        total, parts = criterion(model(images), target)
        total.backward()
        optimizer.step()
        losses.append(parts["total"])
    assert all(math.isfinite(v) for v in losses)
    assert min(losses[-3:]) < 0.8 * losses[0], losses
