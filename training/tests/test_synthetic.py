"""The synthetic branch-scene generator and its CLI."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from branchseg.__main__ import main as cli
from branchseg.data import FolderDataset
from branchseg.data.synthetic import SceneConfig, _bark_tile, _Branch, _companion, generate

SMALL = SceneConfig(width=96, height=72)


def test_deterministic_by_seed_domain_and_index() -> None:
    a_img, a_mask = generate(3, 7, "train", SMALL)
    b_img, b_mask = generate(3, 7, "train", SMALL)
    assert np.array_equal(a_img, b_img) and np.array_equal(a_mask, b_mask)
    assert not np.array_equal(a_img, generate(3, 8, "train", SMALL)[0])
    assert not np.array_equal(a_img, generate(4, 7, "train", SMALL)[0])
    assert not np.array_equal(a_img, generate(3, 7, "heldout", SMALL)[0])
    r_img = generate(3, 7, "randomized", SMALL)[0]
    assert np.array_equal(r_img, generate(3, 7, "randomized", SMALL)[0])
    assert not np.array_equal(r_img, a_img)
    v_img = generate(3, 7, "varied", SMALL)[0]
    assert np.array_equal(v_img, generate(3, 7, "varied", SMALL)[0])
    assert not np.array_equal(v_img, r_img)
    c_img = generate(3, 7, "camouflage", SMALL)[0]
    assert np.array_equal(c_img, generate(3, 7, "camouflage", SMALL)[0])
    assert not np.array_equal(c_img, v_img)


def test_randomized_domain_spans_the_colour_space() -> None:
    # Per-scene colours drawn afresh: mean hues of the branches spread far wider than in "train".
    def branch_hues(domain: str) -> list[float]:
        hues = []
        for i in range(16):
            img, mask = generate(5, i, domain, SceneConfig(width=96, height=72, leaves=(0, 0)))
            assert set(np.unique(mask)) <= {0, 1}
            if mask.sum() > 50:
                rgb = img[mask == 1].astype(float).mean(axis=0)
                hues.append(
                    float(np.arctan2(np.sqrt(3) * (rgb[1] - rgb[2]), 2 * rgb[0] - rgb[1] - rgb[2]))
                )
        return hues

    assert np.std(branch_hues("randomized")) > 2 * np.std(branch_hues("train"))


def test_varied_bark_is_mostly_light_or_mostly_dark() -> None:
    # "randomized" bark tiles are a half-and-half mix of their two colours; "varied" ones may
    # lean far either way (the tone curve), which is what makes birch-like or dark bark possible.
    def tile_means(domain: str) -> np.ndarray:
        rng = np.random.default_rng(0)
        return np.array([_bark_tile(rng, domain, style % 4).mean() for style in range(40)])

    randomized, varied = tile_means("randomized"), tile_means("varied")
    assert 0.3 < randomized.min() and randomized.max() < 0.7
    assert varied.min() < 0.25 and varied.max() > 0.75


def test_images_and_masks_are_plausible() -> None:
    cover = []
    for i in range(12):
        img, mask = generate(0, i, "train" if i % 2 else "heldout", SMALL)
        assert img.shape == (72, 96, 3) and img.dtype == np.uint8
        assert mask.shape == (72, 96) and set(np.unique(mask)) <= {0, 1}
        assert img.std() > 5  # textured, not flat
        cover.append(mask.mean())
    # Branches present in most scenes, never the whole frame.
    assert np.median(cover) > 0.02 and max(cover) < 0.7


def test_mask_marks_what_was_drawn() -> None:
    # Branch pixels differ in colour statistics from the background around them.
    img, mask = generate(
        1, 2, "train", SceneConfig(width=128, height=96, trees=(3, 3), leaves=(0, 0))
    )
    assert mask.sum() > 200
    inside = img[mask == 1].astype(float).mean(axis=0)
    outside = img[mask == 0].astype(float).mean(axis=0)
    assert np.abs(inside - outside).sum() > 10


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="unknown domain"):
        generate(0, 0, "mars", SMALL)
    with pytest.raises(ValueError, match="non-negative"):
        generate(-1, 0, "train", SMALL)
    with pytest.raises(ValueError, match="at least 32x32"):
        SceneConfig(width=16, height=16)
    with pytest.raises(ValueError, match="trees"):
        SceneConfig(trees=(3, 1))
    with pytest.raises(ValueError, match="companions"):
        SceneConfig(companions=1.5)


def test_cli_writes_folder_format(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = [
        "synth",
        "-n",
        "3",
        "-o",
        str(tmp_path),
        "--seed",
        "5",
        "--size",
        "64x48",
        "--split",
        "val",
    ]
    assert cli(args) == 0
    ds = FolderDataset(tmp_path, "val")
    assert len(ds) == 3
    img, mask = ds.load(2)
    want_img, want_mask = generate(5, 2, "train", SceneConfig(width=64, height=48))
    assert np.array_equal(img, want_img) and np.array_equal(mask, want_mask)
    assert cli(["synth", "-n", "0", "-o", str(tmp_path)]) == 2
    assert cli(["synth", "-n", "1", "-o", str(tmp_path), "--companions", "2"]) == 2
    assert "error" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli(["synth", "-n", "1", "-o", str(tmp_path), "--size", "big"])


def test_camouflage_bark_takes_the_colours_behind_it() -> None:
    # Half of the "camouflage" trees are coloured from the background behind them, so far more
    # branches are close in colour to their surroundings than in "varied", which draws bark
    # colours independently (shading still sets them apart in brightness).
    def close_fraction(domain: str) -> float:
        gaps = []
        for i in range(40):
            cfg = SceneConfig(width=96, height=72, trees=(1, 1), leaves=(0, 0))
            img, mask = generate(9, i, domain, cfg)
            ring = cv2.dilate(mask, np.ones((9, 9), np.uint8)) - mask
            if mask.sum() > 50 and ring.sum() > 50:
                branch = img[mask == 1].astype(float).mean(axis=0)
                around = img[ring == 1].astype(float).mean(axis=0)
                gaps.append(float(np.linalg.norm(branch - around)))
        return float(np.mean(np.array(gaps) < 20))

    assert close_fraction("camouflage") > 2 * close_fraction("varied")


def test_companions_only_add_limbs_beside_limbs(photo_folder: Path) -> None:
    # The companions' draws come from a child generator: the rest of a procedural scene is
    # unchanged, so the mask with them holds the mask without them, and they add branch.
    added = 0
    for i in range(6):
        plain = generate(7, i, "varied", SceneConfig(width=128, height=96))
        paired = generate(7, i, "varied", SceneConfig(width=128, height=96, companions=1.0))
        assert not np.any(plain[1] > paired[1])
        added += int(paired[1].sum() > plain[1].sum())
    assert added >= 4
    # In "photo" they reach its front trees too (its negatives then move around them).
    size = {"width": 128, "height": 96}
    grown = [
        int(generate(7, i, "photo", SceneConfig(**size, companions=1.0))[1].sum())
        - int(generate(7, i, "photo", SceneConfig(**size))[1].sum())
        for i in range(4)
    ]
    assert sum(g > 0 for g in grown) >= 2


def test_a_companion_runs_beside_its_limb_on_one_side() -> None:
    xs = np.arange(0.0, 200.0, 4.0, dtype=np.float32)
    limb = _Branch(
        np.stack([xs, np.full_like(xs, 100.0)], axis=1), np.full(xs.size, 6.0, np.float32), 2
    )
    for seed in range(30):
        rng = np.random.default_rng(seed)
        comp = _companion(rng, limb)
        assert comp is not None
        offset = np.abs(comp.points[:, 1] - 100.0)
        edge_gap = offset - 6.0 - comp.radii
        # Past a fork's first quarter, the edges are 0.15 px to 3 x 2 x (6 + 7.2) px apart.
        tail = edge_gap[len(edge_gap) // 3 :]
        assert tail.min() > 0.1 and tail.max() < 3 * 2 * 13.2 + 1e-3
        assert np.all(
            np.sign(comp.points[1:, 1] - 100.0) * np.sign(comp.points[-1, 1] - 100.0) >= 0
        )
        assert 3.0 <= comp.radii.min() and comp.radii.max() <= 7.2 + 1e-4
    assert _companion(np.random.default_rng(0), _Branch(limb.points[:5], limb.radii[:5], 0)) is None
