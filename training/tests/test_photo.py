"""The ``photo`` domain (real-photograph backgrounds, orchard trees, camera) and its catalogue."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from branchseg.data import backgrounds
from branchseg.data.backgrounds import BACKGROUNDS, BackgroundError, load_backgrounds
from branchseg.data.synthetic import SceneConfig, generate

SMALL = SceneConfig(width=128, height=96)


def test_photo_scenes_are_deterministic_and_labelled(photo_folder: Path) -> None:
    img, mask = generate(3, 5, "photo", SMALL)
    again, mask_again = generate(3, 5, "photo", SMALL)
    assert img.shape == (96, 128, 3) and img.dtype == np.uint8
    assert np.array_equal(img, again) and np.array_equal(mask, mask_again)
    assert set(np.unique(mask)) <= {0, 1}
    assert not np.array_equal(img, generate(3, 6, "photo", SMALL)[0])
    # Trees rooted in the frame: over a few scenes, some branch and some background.
    shares = [generate(3, i, "photo", SMALL)[1].mean() for i in range(8)]
    assert 0.01 < float(np.mean(shares)) < 0.6


def test_photo_scenes_have_thin_shoots(photo_folder: Path) -> None:
    # Shoots 1-4 px wide: some branch pixels lie at most 2 px from the background.
    thin = 0
    for i in range(6):
        _, mask = generate(11, i, "photo", SceneConfig(width=256, height=192))
        dist = cv2.distanceTransform(mask, cv2.DIST_L2, 3)
        thin += int(((dist > 0) & (dist <= 2)).sum())
    assert thin > 200


def test_missing_photographs_name_the_install_script(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("BRANCHSEG_BACKGROUNDS", raising=False)
    monkeypatch.setattr(
        backgrounds,
        "BACKGROUNDS",
        (backgrounds.Background("/nonexistent/x.jpg", "pkg", "CC0-1.0", "sky"),),
    )
    load_backgrounds.cache_clear()
    with pytest.raises(BackgroundError, match=r"install-backgrounds\.sh"):
        load_backgrounds()
    load_backgrounds.cache_clear()


def test_an_empty_override_folder_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(BackgroundError, match=r"no \.jpg or \.png"):
        load_backgrounds.__wrapped__(str(tmp_path))


def test_catalogue_is_complete_and_sourced() -> None:
    roles = {b.role for b in BACKGROUNDS}
    assert roles == {"sky", "ground", "any"}
    assert len({b.path for b in BACKGROUNDS}) == len(BACKGROUNDS)
    script = Path(__file__).parents[1] / "install-backgrounds.sh"
    text = script.read_text()
    for b in BACKGROUNDS:
        assert b.package in text, b.package
        assert b.licence in {"CC-BY-4.0", "CC-BY-SA-4.0", "GPL-2+"}
