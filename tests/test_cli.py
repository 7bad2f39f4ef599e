"""The command line, mask reading, the overlay and the shipped sample mask.

Image files are written with OpenCV (the version installed beside branchfilter); palette and
grey + alpha PNGs, which OpenCV cannot write, are assembled by hand with zlib.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import zlib
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from types import ModuleType

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

import branchfilter
from branchfilter import FilterParams
from branchfilter._contract import PARAM_CHOICES
from branchfilter.cli import OUTPUT_FILES, main
from branchfilter.data import sample_mask_path
from branchfilter.io import read_mask
from branchfilter.overlay import BACKGROUND, JUNCTION, KEPT, SKELETON, render_overlay

GENERATOR = Path(__file__).resolve().parents[1] / "scripts" / "make_sample_mask.py"
CROSS = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))


@pytest.fixture(scope="module")
def sample() -> NDArray[np.uint8]:
    """The shipped sample mask as 0/1."""
    image = cv2.imread(str(sample_mask_path()), cv2.IMREAD_UNCHANGED)
    assert image is not None
    mask: NDArray[np.uint8] = (image != 0).astype(np.uint8)
    return mask


def _png(color_type: int, pixels: NDArray[np.uint8], palette: bytes = b"") -> bytes:
    """A minimal 8-bit PNG (one IDAT, filter 0 on every row) of the given colour type."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    height, width = pixels.shape[:2]
    rows = np.ascontiguousarray(pixels).reshape(height, -1)
    raw = np.hstack([np.zeros((height, 1), np.uint8), rows]).tobytes()
    header = struct.pack(">IIBBBBB", width, height, 8, color_type, 0, 0, 0)
    plte = chunk(b"PLTE", palette) if palette else b""
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + plte
        + chunk(b"IDAT", zlib.compress(raw))
        + chunk(b"IEND", b"")
    )


def _write_grey8(path: Path, mask: NDArray[np.uint8]) -> None:
    assert cv2.imwrite(str(path), mask * np.uint8(255))


def _write_grey16(path: Path, mask: NDArray[np.uint8]) -> None:
    assert cv2.imwrite(str(path), mask.astype(np.uint16) * np.uint16(40000))


def _write_rgb(path: Path, mask: NDArray[np.uint8]) -> None:
    # Foreground in a single, dim channel: any non-zero channel counts.
    image = np.zeros((*mask.shape, 3), np.uint8)
    image[..., 0] = mask * np.uint8(7)
    assert cv2.imwrite(str(path), image)


def _write_rgba(path: Path, mask: NDArray[np.uint8]) -> None:
    # White but fully transparent background: alpha 0 must win over the colour.
    image = np.full((*mask.shape, 4), 255, np.uint8)
    image[..., 3] = 0
    image[mask != 0] = (10, 200, 30, 128)
    assert cv2.imwrite(str(path), image)


def _write_palette(path: Path, mask: NDArray[np.uint8]) -> None:
    # Index 0 is black, index 1 a dark green.
    path.write_bytes(_png(3, mask, palette=bytes([0, 0, 0, 0, 90, 0])))


def _write_grey_alpha(path: Path, mask: NDArray[np.uint8]) -> None:
    # Grey everywhere, opaque only on the mask.
    pixels = np.stack([np.full_like(mask, 200), mask * np.uint8(255)], axis=-1)
    path.write_bytes(_png(4, pixels))


WRITERS: dict[str, Callable[[Path, NDArray[np.uint8]], None]] = {
    "grey8": _write_grey8,
    "grey16": _write_grey16,
    "rgb": _write_rgb,
    "rgba": _write_rgba,
    "palette": _write_palette,
    "grey_alpha": _write_grey_alpha,
}


def test_demo_writes_every_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    outdir = tmp_path / "demo"
    assert main(["demo", "-o", str(outdir)]) == 0
    for name in OUTPUT_FILES:
        assert (outdir / name).is_file(), name
    report = json.loads((outdir / "stats.json").read_text(encoding="utf-8"))
    assert report["params"] == FilterParams().as_dict()
    expected = branchfilter.filter_mask(read_mask(sample_mask_path()), layers=["junction_points"])
    assert report["stats"] == expected.stats
    assert report["junctions"] == expected.junction_points.tolist() and report["junctions"]
    assert report["shape"] == [360, 640]
    assert report["branchfilter_version"] == branchfilter.__version__
    assert Path(report["input"]) == sample_mask_path()
    last_line = capsys.readouterr().out.strip().splitlines()[-1]
    assert str(outdir / "overlay.png") in last_line


def test_filter_writes_the_branch_graph_and_can_number_it(tmp_path: Path) -> None:
    mask = read_mask(sample_mask_path())
    expected = branchfilter.filter_mask(mask).branches().to_json()
    plain, numbered = tmp_path / "plain", tmp_path / "numbered"
    assert main(["filter", str(sample_mask_path()), "-o", str(plain)]) == 0
    assert main(["filter", str(sample_mask_path()), "-o", str(numbered), "--number-branches"]) == 0
    graph = json.loads((plain / "branches.json").read_text(encoding="utf-8"))
    assert graph == json.loads(json.dumps(expected)) and graph["features"]
    assert "width_mean" in graph["features"][0]["properties"]
    overlays = [cv2.imread(str(d / "overlay.png")) for d in (plain, numbered)]
    assert (overlays[0] != overlays[1]).any()


@pytest.mark.parametrize("kind", sorted(WRITERS))
def test_filter_reads_each_image_format_like_the_array(
    kind: str, tmp_path: Path, sample: NDArray[np.uint8]
) -> None:
    path = tmp_path / f"mask_{kind}.png"
    WRITERS[kind](path, sample)
    np.testing.assert_array_equal(read_mask(path), sample)

    outdir = tmp_path / "out"
    assert main(["filter", str(path), "-o", str(outdir), "--threads", "2"]) == 0
    expected = branchfilter.filter_mask(sample)
    report = json.loads((outdir / "stats.json").read_text(encoding="utf-8"))
    assert report["stats"] == expected.stats
    written = cv2.imread(str(outdir / "mask_filtered.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(written, expected.mask_filtered.astype(np.uint8) * 255)


def test_filter_passes_every_option_on(tmp_path: Path, sample: NDArray[np.uint8]) -> None:
    path = tmp_path / "mask.png"
    _write_grey8(path, sample)
    chosen = {
        "min_area": 40,
        "junction_threshold": 12,
        "overlap_min_runs": 3,
        "overlap_radius": 5,
        "junction_box": 21,
        "min_spur_area": 8,
        "overlap_rule": "clearance",
        "clearance": 12,
        "clearance_spur_length": 5,
        "junction_source": "pruned",
        "max_hole_area": 30,
        "clearance_width_percent": 10,
        "junction_width_percent": 20,
        "spur_width_percent": 30,
        "junction_merge_percent": 40,
        "clearance_fold_percent": 150,
    }
    assert set(chosen) == {field.name for field in fields(FilterParams)}, "test every option"
    options = [f"--{name.replace('_', '-')}={value}" for name, value in chosen.items()]
    assert main(["filter", str(path), "-o", str(tmp_path / "out"), *options]) == 0
    report = json.loads((tmp_path / "out" / "stats.json").read_text(encoding="utf-8"))
    assert report["params"] == chosen
    assert report["stats"] == branchfilter.filter_mask(sample, **chosen).stats


def test_filter_default_outdir_is_named_after_the_mask(
    tmp_path: Path, sample: NDArray[np.uint8], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    _write_grey8(tmp_path / "ästé mask.png", sample)  # non-ASCII and a space on purpose
    assert main(["filter", "ästé mask.png"]) == 0
    assert (tmp_path / "branchfilter-out" / "ästé mask" / "overlay.png").is_file()


def _error_cases(tmp_path: Path, sample: NDArray[np.uint8]) -> dict[str, tuple[list[str], str]]:
    """argv and a fragment the error line must contain, by case."""
    (tmp_path / "x.png").write_text("not an image\n", encoding="utf-8")
    _write_grey8(tmp_path / "good.png", sample)
    truncated = (tmp_path / "good.png").read_bytes()
    (tmp_path / "truncated.png").write_bytes(truncated[: len(truncated) // 2])
    (tmp_path / "a_file").write_text("", encoding="utf-8")
    out = str(tmp_path / "out")
    good = str(tmp_path / "good.png")
    return {
        "missing": (["filter", str(tmp_path / "nope.png"), "-o", out], "no such file"),
        "text": (["filter", str(tmp_path / "x.png"), "-o", out], "as an image"),
        "truncated": (["filter", str(tmp_path / "truncated.png"), "-o", out], "as an image"),
        "folder": (["filter", str(tmp_path), "-o", out], "is a folder"),
        "threshold": (["filter", good, "-o", out, "--junction-threshold", "99"], "9..18"),
        "negative": (["filter", good, "-o", out, "--min-area", "-1"], "min_area"),
        "outdir": (["filter", good, "-o", str(tmp_path / "a_file" / "sub")], "output folder"),
    }


@pytest.mark.parametrize(
    "case", ["missing", "text", "truncated", "folder", "threshold", "negative", "outdir"]
)
def test_user_errors_give_one_line_and_exit_code_2(
    case: str, tmp_path: Path, sample: NDArray[np.uint8], capsys: pytest.CaptureFixture[str]
) -> None:
    argv, fragment = _error_cases(tmp_path, sample)[case]
    capsys.readouterr()
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("branchfilter: error: ")
    assert fragment in lines[0]
    assert not (tmp_path / "out").exists()


def test_error_names_the_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nope.png"
    assert main(["filter", str(missing)]) == 2
    assert str(missing) in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv",
    [["filter"], ["filter", "m.png", "--threads", "0"], ["filter", "m.png", "--min-area", "x"], []],
)
def test_usage_errors_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert "usage: branchfilter" in capsys.readouterr().err


def test_filter_help_mentions_every_option(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["filter", "--help"])
    assert exit_info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # undo argparse's line wrapping
    for field in fields(FilterParams):
        choices = PARAM_CHOICES.get(field.name)
        metavar = "{" + ",".join(choices) + "}" if choices else "N"
        assert f"--{field.name.replace('_', '-')} {metavar}" in text, field.name
        assert f"(default: {field.default})" in text, field.name
    for option in ("--outdir", "--threads", "MASK"):
        assert option in text


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"branchfilter {branchfilter.__version__}"


def test_python_m_branchfilter_runs_the_demo(tmp_path: Path) -> None:
    outdir = tmp_path / "demo"
    completed = subprocess.run(
        [sys.executable, "-m", "branchfilter", "demo", "-o", str(outdir)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert completed.returncode == 0, completed.stderr
    assert completed.stderr == ""
    assert sorted(path.name for path in outdir.iterdir()) == sorted(OUTPUT_FILES)
    assert completed.stdout.strip().splitlines()[-1].endswith("overlay.png")


def test_overlay_colours_each_layer(sample: NDArray[np.uint8]) -> None:
    result = branchfilter.filter_mask(sample)
    image = render_overlay(result)
    assert image.shape == (*sample.shape, 3)
    assert image.dtype == np.uint8

    near_skeleton = cv2.dilate(result.skeleton_refined.view(np.uint8), CROSS) != 0
    # Circles are drawn last: leave out everything within reach of one.
    near_junction = cv2.dilate(result.junctions.view(np.uint8), np.ones((41, 41), np.uint8)) != 0
    plain = ~near_skeleton & ~near_junction
    for where, colour in [
        (~result.mask_clean & plain, BACKGROUND),
        (result.mask_filtered & plain, KEPT),
        (result.skeleton_refined & ~near_junction, SKELETON),
    ]:
        assert where.any()
        assert (image[where] == colour).all(), colour
    removed = image[result.mask_clean & ~result.mask_filtered & plain]
    assert len(removed) > 0
    assert (removed == removed[0]).all()
    # Shaded red: red dominates, and the colour differs from the kept yellow.
    assert (removed[:, 2] > 2 * removed[:, 1]).all()

    count, _, _, centroids = cv2.connectedComponentsWithStats(result.junctions.view(np.uint8))
    radius = max(4, result.params.junction_box // 2)
    pink = np.all(image == JUNCTION, axis=-1)
    for cx, cy in centroids[1:count]:
        # The top of each circle is drawn in the junction colour.
        y, x = round(cy) - radius, round(cx)
        assert pink[max(0, y - 1) : y + 2, x - 1 : x + 2].any(), (cx, cy)


def test_overlay_circles_the_junction_points_when_the_result_has_them(
    sample: NDArray[np.uint8],
) -> None:
    result = branchfilter.filter_mask(
        sample, layers=["mask_clean", "skeleton_refined", "mask_filtered", "junction_points"]
    )
    assert result.junctions is None and len(result.junction_points) > 0
    pink = np.all(render_overlay(result) == JUNCTION, axis=-1)
    radius = max(4, result.params.junction_box // 2)
    for row, col in result.junction_points:
        y = row - radius
        assert pink[max(0, y - 1) : y + 2, col - 1 : col + 2].any(), (row, col)


def test_sample_mask_shows_every_stage_at_work(sample: NDArray[np.uint8]) -> None:
    result = branchfilter.filter_mask(sample)
    stats = result.stats
    assert sample.shape == (360, 640)

    # Stage 2: the opened mask has specks of at most min_area pixels, and they are gone.
    opened = cv2.morphologyEx(sample, cv2.MORPH_OPEN, CROSS)
    count, labels, areas, _ = cv2.connectedComponentsWithStats(opened, connectivity=8)
    small = [label for label in range(1, count) if areas[label, cv2.CC_STAT_AREA] <= 150]
    assert small
    assert not result.mask_clean[np.isin(labels, small)].any()

    # Stages 4 to 6: junctions and overlap columns are found and buffered.
    assert stats["junction_count"] >= 2
    assert stats["overlap_columns"] >= 1
    assert result.junction_buffer.any() and result.overlap_buffer.any()

    # Stage 8: spurs of the safe skeleton are removed.
    safe = result.skeleton & ~result.overlap_buffer & ~result.junction_buffer
    assert (safe & ~result.skeleton_refined).any()

    # And a good part of the tree survives.
    assert stats["safe_ratio"] >= 0.3
    assert result.mask_filtered.sum() >= 0.3 * result.mask_clean.sum()


@pytest.mark.skipif(not GENERATOR.is_file(), reason="needs the source tree's scripts/")
def test_sample_mask_matches_its_generator(
    sample: NDArray[np.uint8], load_script: Callable[[Path], ModuleType]
) -> None:
    module = load_script(GENERATOR)
    drawn = module.make_sample_mask()
    assert drawn.dtype == np.uint8 and set(np.unique(drawn)) <= {0, 255}
    np.testing.assert_array_equal(drawn != 0, sample != 0)


def test_filter_refuses_a_photograph_and_points_to_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(0)
    photo = tmp_path / "photo.jpg"
    sky = np.zeros((60, 80, 3), np.uint8)
    sky[...] = (200, 150, 90)  # BGR: a blue sky with noise, as a camera takes it
    assert cv2.imwrite(
        str(photo), np.clip(sky + rng.normal(0, 12, sky.shape), 0, 255).astype(np.uint8)
    )
    assert main(["filter", str(photo), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "looks like a photograph" in err and f"branchfilter run {photo}" in err
    assert err.count("\n") == 1


@pytest.mark.parametrize("quality", [None, 75])
def test_grey_and_class_coloured_masks_still_pass(
    quality: int | None, tmp_path: Path, sample: NDArray[np.uint8]
) -> None:
    # Three equal channels (JPEG noise included), and a lossless mask with a colour per class.
    grey = np.repeat((sample * np.uint8(255))[..., None], 3, axis=2)
    classes = np.zeros_like(grey)
    classes[sample != 0] = (0, 0, 128)
    classes[: sample.shape[0] // 2][sample[: sample.shape[0] // 2] != 0] = (0, 128, 0)
    cases = [("grey", grey)] if quality else [("grey", grey), ("classes", classes)]
    for name, image in cases:
        path = tmp_path / (f"{name}.jpg" if quality else f"{name}.png")
        params = [cv2.IMWRITE_JPEG_QUALITY, quality] if quality else []
        assert cv2.imwrite(str(path), image, params)
        mask = read_mask(path)
        assert mask.shape == sample.shape
        if not quality:
            np.testing.assert_array_equal(mask, sample)
