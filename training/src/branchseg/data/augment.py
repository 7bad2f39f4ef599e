"""Training augmentation (paper section 3.1.2) that keeps image and mask aligned.

Geometric steps (random resize, rotation, crop, horizontal flip) apply the same transform to the
image (bilinear) and the mask (nearest neighbour, so labels stay labels); pixels that come from
outside the original frame are labelled ``IGNORE_INDEX`` and the loss never sees them.
Photometric steps (brightness, contrast, saturation, hue) touch the image only.

All randomness comes from a ``numpy.random.Generator`` passed in, so the training loop can give
each sample a generator seeded by ``(seed, epoch, index)``: the result does not depend on data
loader workers, and a resumed run sees exactly the augmentations an uninterrupted one would.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from branchseg.data.folder import IGNORE_INDEX

__all__ = ["Augment", "photometric", "random_crop", "random_rotate", "random_scale"]


def random_scale(
    image: np.ndarray, mask: np.ndarray, rng: np.random.Generator, low: float, high: float
) -> tuple[np.ndarray, np.ndarray]:
    """Resize both by one factor drawn uniformly from ``[low, high]``."""
    s = float(rng.uniform(low, high))
    h, w = mask.shape
    size = (max(1, round(w * s)), max(1, round(h * s)))
    return (
        cv2.resize(image, size, interpolation=cv2.INTER_LINEAR),
        cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST),
    )


def random_rotate(
    image: np.ndarray, mask: np.ndarray, rng: np.random.Generator, max_degrees: float
) -> tuple[np.ndarray, np.ndarray]:
    """Rotate both about the centre by an angle in ``[-max_degrees, max_degrees]``."""
    if max_degrees <= 0:
        return image, mask
    h, w = mask.shape
    m = cv2.getRotationMatrix2D(
        ((w - 1) / 2, (h - 1) / 2), float(rng.uniform(-max_degrees, max_degrees)), 1.0
    )
    img = cv2.warpAffine(
        image, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101
    )
    out = cv2.warpAffine(
        mask,
        m,
        (w, h),
        flags=cv2.INTER_NEAREST,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=IGNORE_INDEX,
    )
    return img, out


def random_crop(
    image: np.ndarray, mask: np.ndarray, rng: np.random.Generator, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Crop ``size = (height, width)`` at a random place, padding first where the input is smaller.

    Padding is zero in the image and ``IGNORE_INDEX`` in the mask.
    """
    ch, cw = size
    h, w = mask.shape
    ph, pw = max(ch - h, 0), max(cw - w, 0)
    if ph or pw:
        image = cv2.copyMakeBorder(image, 0, ph, 0, pw, cv2.BORDER_CONSTANT, value=(0, 0, 0))
        mask = cv2.copyMakeBorder(mask, 0, ph, 0, pw, cv2.BORDER_CONSTANT, value=IGNORE_INDEX)
        h, w = mask.shape
    y, x = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    return image[y : y + ch, x : x + cw], mask[y : y + ch, x : x + cw]


def photometric(
    image: np.ndarray,
    rng: np.random.Generator,
    brightness: float = 0.25,
    contrast: float = 0.25,
    saturation: float = 0.25,
    hue: float = 8.0,
) -> np.ndarray:
    """Random brightness, contrast and saturation factors in ``1 +- value`` and a hue shift.

    ``hue`` is in OpenCV's hue units (degrees / 2) for ``uint8`` images.
    """
    img = image.astype(np.float32)
    img *= float(rng.uniform(1 - brightness, 1 + brightness))
    mean = img.mean()
    img = (img - mean) * float(rng.uniform(1 - contrast, 1 + contrast)) + mean
    img = np.clip(img, 0, 255).astype(np.uint8)
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV).astype(np.int16)
    hsv[..., 0] = (hsv[..., 0] + round(float(rng.uniform(-hue, hue)))) % 180
    hsv[..., 1] = np.clip(hsv[..., 1] * float(rng.uniform(1 - saturation, 1 + saturation)), 0, 255)
    return cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)


@dataclass(frozen=True)
class Augment:
    """The training pipeline: resize, rotate, crop, flip, then photometric distortion.

    Parameters
    ----------
    crop
        Output ``(height, width)``.
    scale
        Range of the random resize factor (paper: 0.5 to 2.0).
    rotate
        Largest rotation in degrees.
    flip
        Probability of a horizontal flip.
    colour
        Whether to apply :func:`photometric`.
    """

    crop: tuple[int, int] = (320, 320)
    scale: tuple[float, float] = (0.5, 2.0)
    rotate: float = 15.0
    flip: float = 0.5
    colour: bool = True

    def __post_init__(self) -> None:
        if min(self.crop) < 1:
            raise ValueError(f"crop must be positive, got {self.crop}")
        if not 0 < self.scale[0] <= self.scale[1]:
            raise ValueError(f"scale must be a range 0 < low <= high, got {self.scale}")
        if not 0 <= self.flip <= 1:
            raise ValueError(f"flip must be a probability, got {self.flip}")

    def __call__(
        self, image: np.ndarray, mask: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        image, mask = random_scale(image, mask, rng, *self.scale)
        image, mask = random_rotate(image, mask, rng, self.rotate)
        image, mask = random_crop(image, mask, rng, self.crop)
        if rng.random() < self.flip:
            image, mask = image[:, ::-1], mask[:, ::-1]
        if self.colour:
            image = photometric(image, rng)
        return np.ascontiguousarray(image), np.ascontiguousarray(mask)
