"""Augmentations keep image and mask aligned and are reproducible from their generator."""

from __future__ import annotations

import numpy as np
import pytest

from branchseg.data.augment import Augment, photometric, random_crop, random_rotate, random_scale
from branchseg.data.folder import IGNORE_INDEX


def _pair(h: int = 48, w: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """A mask of blocks and stripes, and an image that spells it out in every channel."""
    mask = np.zeros((h, w), np.uint8)
    mask[5:20, 8:30] = 1
    mask[30:44, 40:60] = 1
    mask[:, 33:35] = 1
    image = np.repeat((mask * 200 + 30)[..., None], 3, axis=2).astype(np.uint8)
    return image, mask


def _agree(image: np.ndarray, mask: np.ndarray) -> float:
    """Share of non-ignored pixels where the image's brightness says the mask's label."""
    valid = mask != IGNORE_INDEX
    said = image[..., 0] > 115
    return float((said[valid] == (mask[valid] == 1)).mean())


@pytest.mark.parametrize("seed", range(6))
def test_geometric_pipeline_keeps_alignment(seed: int) -> None:
    image, mask = _pair()
    aug = Augment(crop=(40, 40), scale=(0.5, 2.0), rotate=30, flip=0.5, colour=False)
    img, m = aug(image, mask, np.random.default_rng(seed))
    assert img.shape == (40, 40, 3) and m.shape == (40, 40)
    assert set(np.unique(m)) <= {0, 1, IGNORE_INDEX}  # nearest neighbour: no new labels
    # Bilinear image vs nearest mask may disagree on a 1-pixel rim only.
    assert _agree(img, m) > 0.93


def test_flip_and_crop_exact() -> None:
    image, mask = _pair()
    img, m = random_crop(image, mask, np.random.default_rng(1), (20, 24))
    assert np.array_equal(img[..., 0] > 115, m == 1)
    # Padding when the crop is larger than the input: zeros in the image, ignore in the mask.
    img, m = random_crop(image[:10, :10], mask[:10, :10], np.random.default_rng(0), (16, 16))
    assert (m[10:] == IGNORE_INDEX).all() and (img[10:] == 0).all()
    aug = Augment(crop=(48, 64), scale=(1.0, 1.0), rotate=0, flip=1.0, colour=False)
    img, m = aug(image, mask, np.random.default_rng(0))
    assert np.array_equal(m, mask[:, ::-1]) and np.array_equal(img, image[:, ::-1])


def test_rotation_fills_outside_with_ignore() -> None:
    image, mask = _pair()
    img, m = random_rotate(image, mask, np.random.default_rng(3), 45)
    assert (m == IGNORE_INDEX).any()
    assert _agree(img, m) > 0.95
    same = random_rotate(image, mask, np.random.default_rng(3), 0)
    assert same[1] is mask


def test_scale_sizes() -> None:
    image, mask = _pair()
    img, m = random_scale(image, mask, np.random.default_rng(0), 2.0, 2.0)
    assert img.shape == (96, 128, 3) and m.shape == (96, 128)
    assert np.array_equal(m[::2, ::2], mask)


def test_photometric_changes_image_only_and_is_seeded() -> None:
    image = np.random.default_rng(0).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    a = photometric(image, np.random.default_rng(5))
    b = photometric(image, np.random.default_rng(5))
    assert np.array_equal(a, b) and not np.array_equal(a, image)
    assert a.dtype == np.uint8 and a.shape == image.shape


def test_reproducible_and_validated() -> None:
    image, mask = _pair()
    aug = Augment(crop=(32, 32))
    one = aug(image, mask, np.random.default_rng(9))
    two = aug(image, mask, np.random.default_rng(9))
    assert all(np.array_equal(x, y) for x, y in zip(one, two, strict=True))
    with pytest.raises(ValueError, match="scale"):
        Augment(scale=(2.0, 1.0))
    with pytest.raises(ValueError, match="flip"):
        Augment(flip=1.5)
