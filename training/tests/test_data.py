"""Data set formats: the folder layout and the Pascal VOC layout (Tree Dataset of Urban Street)."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from branchseg.data import DatasetError, FolderDataset
from branchseg.data.check import open_checked
from branchseg.data.folder import write_sample
from branchseg.data.sources import open_split
from branchseg.data.voc import VOID_COLOUR, VOCDataset, voc_colormap


def _write_png(path: Path, arr: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(path.suffix, arr)
    assert ok
    buf.tofile(str(path))


def _image(h: int = 12, w: int = 16, value: int = 0) -> np.ndarray:
    rng = np.random.default_rng(value)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)


# ------------------------------------------------------------------ folder format


def test_folder_split_folders(tmp_path: Path) -> None:
    mask = np.zeros((12, 16), np.uint8)
    mask[2:5, 3:9] = 1
    mask[0, 0] = 255
    write_sample(tmp_path, "train", "b", _image(value=1), mask)
    write_sample(tmp_path, "train", "a", _image(value=2), np.zeros((12, 16), np.uint8))
    ds = FolderDataset(tmp_path, "train")
    assert [s.stem for s in ds.samples] == ["a", "b"]
    img, m = ds.load(1)
    assert np.array_equal(img, _image(value=1)) and np.array_equal(m, mask)
    assert img.dtype == np.uint8 and img.shape == (12, 16, 3)


def test_folder_names_broken_links(tmp_path: Path) -> None:
    """A dangling link (say, to a moved data set) is named as one, with its target."""
    images, masks = tmp_path / "train" / "images", tmp_path / "train" / "masks"
    images.mkdir(parents=True)
    masks.mkdir()
    (images / "x.png").symlink_to(tmp_path / "moved" / "x.png")
    with pytest.raises(DatasetError, match=r"image 'x' .* broken symbolic link \(to .*moved"):
        FolderDataset(tmp_path, "train")
    (images / "x.png").unlink()
    _write_png(images / "x.png", _image())
    (masks / "x.png").symlink_to(tmp_path / "gone.png")
    with pytest.raises(DatasetError, match=r"missing mask .* broken symbolic link"):
        FolderDataset(tmp_path, "train")


def test_folder_list_files_with_jpg_and_spaces(tmp_path: Path) -> None:
    _write_png(tmp_path / "images" / "tree (1) .jpg", cv2.cvtColor(_image(), cv2.COLOR_RGB2BGR))
    _write_png(tmp_path / "masks" / "tree (1) .png", np.ones((12, 16), np.uint8))
    _write_png(tmp_path / "images" / "other.png", _image())
    _write_png(tmp_path / "masks" / "other.png", np.zeros((12, 16), np.uint8))
    (tmp_path / "val.txt").write_text("tree (1) \n\nother\n")
    ds = open_split(tmp_path, "folder", "val")
    assert [s.stem for s in ds.samples] == ["tree (1) ", "other"]
    assert ds.load(0)[1].sum() == 12 * 16


def test_folder_errors(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no split 'train'"):
        FolderDataset(tmp_path, "train")
    _write_png(tmp_path / "train" / "images" / "x.png", _image())
    with pytest.raises(DatasetError, match=r"missing mask for image .*x\.png"):
        FolderDataset(tmp_path, "train")
    _write_png(tmp_path / "train" / "masks" / "x.png", np.zeros((10, 16), np.uint8))
    with pytest.raises(DatasetError, match=r"size mismatch .*image is 16x12, mask is 16x10"):
        FolderDataset(tmp_path, "train").load(0)
    _write_png(tmp_path / "train" / "masks" / "x.png", np.full((12, 16), 7, np.uint8))
    with pytest.raises(DatasetError, match=r"values \[7\]"):
        FolderDataset(tmp_path, "train").load(0)
    _write_png(tmp_path / "train" / "masks" / "x.png", np.zeros((12, 16, 3), np.uint8))
    with pytest.raises(DatasetError, match="single-channel"):
        FolderDataset(tmp_path, "train").load(0)
    (tmp_path / "test.txt").write_text("nothere\n")
    with pytest.raises(DatasetError, match="'nothere' listed"):
        FolderDataset(tmp_path, "test")
    with pytest.raises(DatasetError, match="unknown data set format"):
        open_split(tmp_path, "coco", "train")
    with pytest.raises(DatasetError, match="not a folder"):
        open_split(tmp_path / "absent", "folder", "train")


# ------------------------------------------------------------------ Pascal VOC layout


def _voc_fixture(root: Path) -> dict[str, np.ndarray]:
    """Three images of the published layout; stems with spaces, parentheses, a trailing space."""
    voc = root / "VOCdevkit" / "VOC2012"
    names = ["_background_", "Ginkgo", "Sophora", "Platanus"]
    (root / "class_names.txt").write_text("\n".join(names) + "\n")
    cmap = voc_colormap(len(names))
    stems = {"train": ["Ginkgo (1)", "Sophora japonica (12) "], "val": ["Platanus(3)"]}
    expected = {}
    for split, items in stems.items():
        for k, stem in enumerate(items, start=1):
            labels = np.zeros((10, 14), np.uint8)
            labels[2:6, 3 + k : 9] = k  # a species, each a different colour
            labels[8, :] = 3 if split == "val" else k
            rgb = cmap[labels]
            rgb[0, 0] = VOID_COLOUR
            _write_png(
                voc / "SegmentationClass" / f"{stem}.png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
            )
            _write_png(
                voc / "JPEGImages" / f"{stem}.jpg",
                cv2.cvtColor(_image(10, 14, k), cv2.COLOR_RGB2BGR),
            )
            want = (labels > 0).astype(np.uint8)
            want[0, 0] = 255
            expected[stem] = want
        lists = voc / "ImageSets" / "Segmentation"
        lists.mkdir(parents=True, exist_ok=True)
        (lists / f"{split}.txt").write_text("".join(f"{s}\n" for s in items))
    (voc / "ImageSets" / "Segmentation" / "test.txt").write_text("")
    return expected


def test_voc_layout_every_species_is_branch(tmp_path: Path) -> None:
    expected = _voc_fixture(tmp_path)
    ds = VOCDataset(tmp_path, "train")
    assert [s.stem for s in ds.samples] == ["Ginkgo (1)", "Sophora japonica (12) "]
    assert ds.class_names[0] == "_background_"
    for i, s in enumerate(ds.samples):
        img, mask = ds.load(i)
        assert img.shape == (10, 14, 3)
        assert np.array_equal(mask, expected[s.stem])
    # The VOC2012 folder itself is accepted as the root too.
    val = open_split(tmp_path / "VOCdevkit" / "VOC2012", "voc", "val")
    assert np.array_equal(val.load(0)[1], expected["Platanus(3)"])


def test_voc_errors(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no Pascal VOC layout"):
        VOCDataset(tmp_path, "train")
    _voc_fixture(tmp_path)
    with pytest.raises(DatasetError, match="is empty"):
        VOCDataset(tmp_path, "test")
    with pytest.raises(DatasetError, match="no split 'trainval'"):
        VOCDataset(tmp_path, "trainval")
    voc = tmp_path / "VOCdevkit" / "VOC2012"
    # A colour beyond the class list (index 5 of the VOC map) is an error, not a guess.
    rgb = voc_colormap(6)[np.full((10, 14), 5)]
    _write_png(voc / "SegmentationClass" / "Platanus(3).png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    with pytest.raises(DatasetError, match=r"colours \[\(128, 0, 128\)\]"):
        VOCDataset(tmp_path, "val").load(0)
    (voc / "SegmentationClass" / "Platanus(3).png").unlink()
    with pytest.raises(DatasetError, match="missing mask"):
        VOCDataset(tmp_path, "val")
    (tmp_path / "class_names.txt").unlink()
    with pytest.raises(DatasetError, match=r"no class_names\.txt"):
        VOCDataset(tmp_path, "train")


def test_voc_colormap_is_pascal() -> None:
    cmap = voc_colormap(21)
    assert cmap[15].tolist() == [192, 128, 128]  # "person" in Pascal VOC
    assert cmap[20].tolist() == [0, 64, 128]  # "tvmonitor"


# ------------------------------------------------------------------ checking a whole data set


def _pair(root: Path, split: str, stem: str, mask: np.ndarray) -> None:
    h, w = mask.shape[:2]
    _write_png(root / split / "images" / f"{stem}.png", _image(h, w))
    _write_png(root / split / "masks" / f"{stem}.png", mask)


def _branchy(value: int = 1) -> np.ndarray:
    mask = np.zeros((12, 16), np.uint8)
    mask[3:7, 2:12] = value
    return mask


def test_masks_saved_as_0_255_are_read_as_branch(tmp_path: Path) -> None:
    for split in ("train", "val"):
        _pair(tmp_path, split, "a", _branchy(255))
    checked = open_checked(tmp_path, "folder", ["train", "val"], progress=False)
    assert checked.mask_values == "0-255"
    assert "masks 0-255 (auto: no mask holds 1" in checked.summary
    assert np.array_equal(checked.splits["train"].load(0)[1], _branchy(1))
    # Read as 0-1 masks they hold nothing but background and ignore: refused, with the way out.
    with pytest.raises(DatasetError) as err:
        open_checked(tmp_path, "folder", ["train", "val"], "0-1", progress=False)
    text = str(err.value)
    assert "split 'train' has no labelled branch pixel" in text and "--mask-values 0-255" in text
    assert "split 'val' has no labelled branch pixel" in text


def test_auto_takes_0_1_when_a_mask_holds_1_and_refuses_all_255(tmp_path: Path) -> None:
    ignore = _branchy(1)
    ignore[0] = 255
    _pair(tmp_path, "train", "a", ignore)
    checked = open_checked(tmp_path, "folder", ["train"], progress=False)
    assert checked.mask_values == "0-1"
    assert np.array_equal(checked.splits["train"].load(0)[1], ignore)
    _pair(tmp_path, "all255", "a", np.full((12, 16), 255, np.uint8))
    with pytest.raises(DatasetError, match="every mask pixel is 255"):
        open_checked(tmp_path, "folder", ["all255"], progress=False)
    _pair(tmp_path, "empty", "a", np.zeros((12, 16), np.uint8))
    with pytest.raises(DatasetError, match="'empty' has no labelled branch pixel"):
        open_checked(tmp_path, "folder", ["empty"], progress=False)
    assert open_checked(tmp_path, "folder", ["empty"], need_branch=False, progress=False)


def test_every_problem_is_reported_at_once(tmp_path: Path) -> None:
    _pair(tmp_path, "train", "good", _branchy())
    _pair(tmp_path, "train", "small", _branchy())
    _write_png(tmp_path / "train" / "masks" / "small.png", np.zeros((10, 16), np.uint8))
    _pair(tmp_path, "train", "rgb", np.zeros((12, 16, 3), np.uint8))
    _pair(tmp_path, "train", "deep", np.zeros((12, 16), np.uint16))
    _pair(tmp_path, "train", "odd", np.full((12, 16), 7, np.uint8))
    _write_png(tmp_path / "train" / "masks" / "lonely.png", _branchy())
    _write_png(tmp_path / "train" / "images" / "jpegmask.png", _image())
    _write_png(tmp_path / "train" / "masks" / "jpegmask.jpg", _branchy())
    (tmp_path / "train" / "images" / "broken.png").write_bytes(b"not a png")
    _write_png(tmp_path / "train" / "masks" / "broken.png", _branchy())
    with pytest.raises(DatasetError) as err:
        open_checked(tmp_path, "folder", ["train", "val"], progress=False)
    problems = err.value.problems
    text = str(err.value)
    for part in (
        r"size mismatch for .*small\.png: image is 16x12, mask is 16x10",
        r"mask .*rgb\.png is RGB 8-bit; masks must be single-channel 8-bit",
        r"mask .*deep\.png is single-channel 16-bit",
        r"mask .*odd\.png has values \[7\]; 0-1 masks allow only 0, 1 and 255",
        r"orphan mask .*lonely\.png",
        r"missing mask for image .*jpegmask\.png.*found jpegmask\.jpg: masks must be PNG",
        r"cannot decode image .*broken\.png",
        r"no split 'val'",
    ):
        assert sum(re.search(part, p) is not None for p in problems) == 1, (part, problems)
    assert text.startswith(f"data set {tmp_path}: 8 problems\n")
    # A long list is cut: the first 3, then how many more.
    with pytest.raises(DatasetError, match=r"\n  \.\.\. and 5 more$"):
        open_checked(tmp_path, "folder", ["train", "val"], progress=False, limit=3)


def test_list_files_name_each_image_once(tmp_path: Path) -> None:
    _write_png(tmp_path / "images" / "a.png", _image())
    _write_png(tmp_path / "masks" / "a.png", _branchy())
    (tmp_path / "train.txt").write_text("a\na\nb\n")
    with pytest.raises(DatasetError) as err:
        FolderDataset(tmp_path, "train")
    assert len(err.value.problems) == 2
    assert "'a' appears 2 times" in str(err.value) and "image 'b' listed" in str(err.value)


def test_voc_masks_are_colours_whatever_mask_values_says(tmp_path: Path) -> None:
    _voc_fixture(tmp_path)
    checked = open_checked(tmp_path, "voc", ["train", "val"], progress=False)
    assert checked.mask_values == "0-1"
    with pytest.raises(DatasetError, match="--mask-values is for the folder format"):
        open_checked(tmp_path, "voc", ["train"], "0-255", progress=False)
