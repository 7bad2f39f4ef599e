"""``branchfilter run``: images, folders and videos through the network and the filter.

The model is the red-minus-blue fixture of test_pipeline (branch where red beats blue), so every
mask the command writes can be checked exactly; videos are generated here with OpenCV (Motion
JPEG in AVI, which OpenCV's wheels both write and read). ``test_shipped_*`` runs the README's
command on the shipped model and sample frame.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import signal
import struct
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

import branchfilter
from branchfilter import FilterParams, Pipeline
from branchfilter.cli import RUN_FRAME_FILES, _Progress, main
from branchfilter.io import VideoReader, read_image
from branchfilter.pipeline import library_versions
from test_pipeline import build_model, two_colour_scene

#: The fixture model's masks are exact at its native resolution.
OPTIONS = ["--min-area", "5", "--threads", "1", "--input-scale", "1"]


@pytest.fixture
def model(tmp_path: Path) -> Path:
    return build_model(tmp_path / "model.onnx")


def scene(shape: tuple[int, int] = (60, 80), shift: int = 0) -> NDArray[np.uint8]:
    """RGB: a red bar (branch for the fixture model) on blue, moved right by ``shift``."""
    image = np.zeros((*shape, 3), np.uint8)
    image[..., 2] = 150
    image[:, 10 + shift : 22 + shift] = (220, 40, 30)
    image[30:36, :] = (200, 10, 10)
    return image


def write_rgb(path: Path, rgb: NDArray[np.uint8]) -> Path:
    assert cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]))  # OpenCV writes BGR
    return path


def write_video(path: Path, frames: int, fps: float = 12.0) -> list[NDArray[np.uint8]]:
    """A Motion-JPEG AVI of the moving bar; returns the frames as decoded back (RGB)."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), fps, (80, 60))
    assert writer.isOpened()
    for index in range(frames):
        writer.write(np.ascontiguousarray(scene(shift=3 * index)[..., ::-1]))
    writer.release()
    capture = cv2.VideoCapture(str(path))
    decoded = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        decoded.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    capture.release()
    assert len(decoded) == frames
    return decoded


def read_png(path: Path) -> NDArray[Any]:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert image is not None, path
    return image


def frame_files(outdir: Path, name: str) -> list[Path]:
    return [outdir / (name + suffix) for suffix in RUN_FRAME_FILES]


def test_run_on_an_image_writes_masks_overlay_and_record(
    tmp_path: Path, model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rgb = scene()
    source = write_rgb(tmp_path / "bar.png", rgb)
    outdir = tmp_path / "out"
    assert main(["run", str(source), "-o", str(outdir), "--model", str(model), *OPTIONS]) == 0

    mask_png, filtered_png, overlay_png, branches_json, record_json = frame_files(outdir, "bar")
    layers = [*branchfilter.LAYER_NAMES, "junction_points"]
    expected = Pipeline(model, threads=1, layers=layers, min_area=5)(rgb)
    branches = json.loads(branches_json.read_text(encoding="utf-8"))
    assert branches == json.loads(json.dumps(expected.branches().to_json()))
    np.testing.assert_array_equal(read_png(mask_png), expected.mask * np.uint8(255))
    np.testing.assert_array_equal(read_png(filtered_png), expected.mask_filtered * np.uint8(255))
    assert read_png(overlay_png).shape == (60, 80, 3)

    record = json.loads(record_json.read_text(encoding="utf-8"))
    assert record["input"] == str(source) and record["shape"] == [60, 80]
    assert record["stats"] == {
        "mask_pixels": int(expected.mask.sum()),
        "mask_ratio": float(expected.mask.mean()),
        **expected.filtered.stats,
    }
    assert record["params"] == FilterParams(min_area=5).as_dict()
    assert record["junctions"] == expected.filtered.junction_points.tolist()
    assert record["model"]["sha256"] == hashlib.sha256(model.read_bytes()).hexdigest()
    assert record["model"]["path"] == str(model)
    assert record["versions"] == library_versions()
    assert record["providers"] == ["CPUExecutionProvider"] and record["threads"] == 1
    assert record["input_scale"] == 1.0
    stages = {"read", "preprocess", "inference", "postprocess", "segment", "filter", "total"}
    assert stages | {"write", "filter_stages"} == set(record["timings_ms"])
    assert set(record["timings_ms"]["filter_stages"]) == set(expected.filtered.timings)

    summary = json.loads((outdir / "run.json").read_text(encoding="utf-8"))
    assert summary["frames"] == 1 and summary["failed"] == [] and not summary["interrupted"]
    assert summary["kind"] == "image" and summary["video"] is None

    captured = capsys.readouterr()
    assert captured.err == ""  # no progress line when stderr is not a terminal
    assert captured.out.strip().splitlines()[-1] == f"look at the overlay: {overlay_png}"


def test_run_numbers_the_branches_on_request(tmp_path: Path, model: Path) -> None:
    source = write_rgb(tmp_path / "bar.png", scene())
    overlays = []
    for extra in ([], ["--number-branches"]):
        outdir = tmp_path / f"out{len(extra)}"
        assert (
            main(["run", str(source), "-o", str(outdir), "--model", str(model), *OPTIONS, *extra])
            == 0
        )
        graph = json.loads((outdir / "bar_branches.json").read_text(encoding="utf-8"))
        assert graph["features"], "the bar is one branch"
        overlays.append(read_png(outdir / "bar_overlay.png"))
    assert (overlays[0] != overlays[1]).any()


def test_run_averages_several_input_scales(tmp_path: Path, model: Path) -> None:
    source = write_rgb(tmp_path / "bar.png", scene())
    outdir = tmp_path / "out"
    options = ["--min-area", "5", "--threads", "1", "--input-scale", "1,1.5"]
    assert main(["run", str(source), "-o", str(outdir), "--model", str(model), *options]) == 0
    record = json.loads((outdir / "bar.json").read_text(encoding="utf-8"))
    assert record["input_scale"] == [1.0, 1.5] and record["mirror"] is False
    expected = Pipeline(model, threads=1, input_scale=(1.0, 1.5)).segment(scene())
    np.testing.assert_array_equal(read_png(outdir / "bar_mask.png"), expected * np.uint8(255))


def test_run_mirrors_on_request(tmp_path: Path, model: Path) -> None:
    source = write_rgb(tmp_path / "bar.png", scene())
    outdir = tmp_path / "out"
    options = ["--min-area", "5", "--threads", "1", "--input-scale", "1", "--mirror"]
    assert main(["run", str(source), "-o", str(outdir), "--model", str(model), *options]) == 0
    record = json.loads((outdir / "bar.json").read_text(encoding="utf-8"))
    assert record["mirror"] is True
    expected = Pipeline(model, threads=1, input_scale=1.0, mirror=True).segment(scene())
    np.testing.assert_array_equal(read_png(outdir / "bar_mask.png"), expected * np.uint8(255))


def test_channel_order_survives_the_file(tmp_path: Path, model: Path) -> None:
    # Red on the left, blue on the right, written by OpenCV in BGR order: the mask must be the
    # left half, which it would not be if the BGR pixels reached the network as RGB.
    source = write_rgb(tmp_path / "halves.png", two_colour_scene())
    outdir = tmp_path / "out"
    assert main(["run", str(source), "-o", str(outdir), "--model", str(model)]) == 0
    mask = read_png(outdir / "halves_mask.png") != 0
    assert mask[:, :32].all() and not mask[:, 32:].any()


def _grey(path: Path, rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    grey = rgb[..., 0]
    assert cv2.imwrite(str(path), grey)
    return np.repeat(grey[..., None], 3, axis=2)


def _rgba(path: Path, rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    alpha = np.random.default_rng(1).integers(0, 256, rgb.shape[:2], dtype=np.uint8)
    assert cv2.imwrite(str(path), np.dstack([rgb[..., ::-1], alpha]))
    return rgb


def _sixteen_bit(path: Path, rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    # Off the exact multiples of 257 by up to 128 either way: the rounding must give back rgb.
    wide = (rgb.astype(np.int32) * 257 + np.where(rgb < 128, 128, -128)).astype(np.uint16)
    assert cv2.imwrite(str(path), np.ascontiguousarray(wide[..., ::-1]))
    return rgb


@pytest.mark.parametrize("writer", [_grey, _rgba, _sixteen_bit], ids=["grey", "rgba", "16-bit"])
def test_grey_rgba_and_16_bit_images_are_converted(
    tmp_path: Path, model: Path, writer: Any
) -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (40, 50, 3), dtype=np.uint8)
    path = tmp_path / "image.png"
    expected_rgb = writer(path, rgb)
    np.testing.assert_array_equal(read_image(path), expected_rgb)
    outdir = tmp_path / "out"
    assert (
        main(["run", str(path), "-o", str(outdir), "--model", str(model), "--input-scale", "1"])
        == 0
    )
    expected = expected_rgb[..., 0] > expected_rgb[..., 2]
    np.testing.assert_array_equal(read_png(outdir / "image_mask.png") != 0, expected)


def test_read_image_applies_the_exif_orientation(tmp_path: Path) -> None:
    # A JPEG whose EXIF says "rotate 90 degrees clockwise to view" (orientation 6), as phone
    # cameras write them: the network must see the frame upright.
    rgb = np.zeros((20, 40, 3), np.uint8)
    rgb[:, :10] = 255
    ok, encoded = cv2.imencode(".jpg", rgb)
    assert ok
    ifd = struct.pack("<HHHII", 1, 0x0112, 3, 1, 6) + struct.pack("<I", 0)
    exif = b"Exif\x00\x00II*\x00" + struct.pack("<I", 8) + ifd
    data = encoded.tobytes()
    path = tmp_path / "rotated.jpg"
    path.write_bytes(data[:2] + b"\xff\xe1" + struct.pack(">H", len(exif) + 2) + exif + data[2:])
    upright = read_image(path)
    assert upright.shape == (40, 20, 3)
    assert upright[:10].min() > 200 and upright[12:].max() < 50  # the white band is on top


def test_a_folder_with_a_corrupt_file_reports_it_and_goes_on(
    tmp_path: Path, model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    for index in (1, 2, 10):
        write_rgb(folder / f"frame_{index}.png", scene(shift=index))
    (folder / "frame_3.png").write_bytes(b"this is not a PNG")
    (folder / "notes.txt").write_text("not an image, and not taken for one\n", encoding="utf-8")
    write_rgb(folder / "frame_2.jpg", scene())  # same stem as frame_2.png
    outdir = tmp_path / "out"

    assert main(["run", str(folder), "-o", str(outdir), "--model", str(model), *OPTIONS]) == 2
    err_lines = capsys.readouterr().err.splitlines()
    assert err_lines == [
        f"branchfilter: error: cannot read {folder / 'frame_3.png'} as an image (skipped)"
    ]
    for name in ("frame_1", "frame_2_png", "frame_2_jpg", "frame_10"):
        assert all(path.is_file() for path in frame_files(outdir, name)), name
    assert not (outdir / "frame_3_mask.png").exists()
    summary = json.loads((outdir / "run.json").read_text(encoding="utf-8"))
    assert summary["frames"] == 4 and summary["kind"] == "folder"
    assert [f["input"] for f in summary["failed"]] == [str(folder / "frame_3.png")]


@pytest.mark.parametrize("odd", [False, True], ids=["even", "odd"])
def test_a_video_gives_frames_and_an_annotated_video_at_its_rate(
    tmp_path: Path,
    model: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    odd: bool,
) -> None:
    source = tmp_path / "clip.avi"
    decoded = write_video(source, frames=5, fps=12.0)
    video_shape = (60, 80)
    if odd:
        # OpenCV writes even sides only, but other encoders do not: crop the frames as read.
        # MPEG-4 needs even sides too, so the annotated video gets a black row and column.
        decoded = [frame[:-1, :-1] for frame in decoded]
        even_frames = VideoReader.__iter__
        monkeypatch.setattr(
            VideoReader, "__iter__", lambda self: (f[:-1, :-1] for f in even_frames(self))
        )
    outdir = tmp_path / "out"
    assert main(["run", str(source), "-o", str(outdir), "--model", str(model), *OPTIONS]) == 0

    for index, rgb in enumerate(decoded):
        name = f"frame_{index:06d}"
        mask = read_png(outdir / f"{name}_mask.png") != 0
        np.testing.assert_array_equal(mask, rgb[..., 0] > rgb[..., 2])
        assert json.loads((outdir / f"{name}.json").read_text(encoding="utf-8"))["frame"] == index
    video = cv2.VideoCapture(str(outdir / "clip_overlay.mp4"))
    assert video.isOpened()
    assert video.get(cv2.CAP_PROP_FPS) == pytest.approx(12.0)
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 5
    ok, first = video.read()
    video.release()
    assert ok and first.shape == (*video_shape, 3)
    summary = json.loads((outdir / "run.json").read_text(encoding="utf-8"))
    assert summary["video"] == str(outdir / "clip_overlay.mp4") and summary["video_fps"] == 12.0
    assert summary["frames"] == 5 and summary["kind"] == "video"
    assert capsys.readouterr().out.strip().endswith(f"look at the video: {summary['video']}")


def test_a_truncated_video_keeps_its_frames_and_fails(
    tmp_path: Path, model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    whole = tmp_path / "whole.avi"
    write_video(whole, frames=10)
    data = whole.read_bytes()
    source = tmp_path / "cut.avi"
    source.write_bytes(data[: len(data) // 2])
    outdir = tmp_path / "out"
    assert main(["run", str(source), "-o", str(outdir), "--model", str(model)]) == 2
    err_lines = capsys.readouterr().err.splitlines()
    assert len(err_lines) == 1
    assert "ended after" in err_lines[0] and "of its 10 frames" in err_lines[0]
    summary = json.loads((outdir / "run.json").read_text(encoding="utf-8"))
    assert 0 < summary["frames"] < 10
    assert (outdir / f"frame_{summary['frames'] - 1:06d}_overlay.png").is_file()


def _on_the_third_frame(monkeypatch: pytest.MonkeyPatch, action: Callable[[], None]) -> None:
    """Makes the pipeline call ``action`` as it starts on the third frame."""
    real_call = Pipeline.__call__
    calls = []

    def patched(self: Pipeline, image: NDArray[np.uint8]) -> Any:
        calls.append(1)
        if len(calls) == 3:
            action()
        return real_call(self, image)

    monkeypatch.setattr(Pipeline, "__call__", patched)


def test_ctrl_c_stops_cleanly_and_keeps_what_was_written(
    tmp_path: Path, model: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    source = tmp_path / "clip.avi"
    write_video(source, frames=6)

    def interrupt() -> None:
        raise KeyboardInterrupt

    _on_the_third_frame(monkeypatch, interrupt)
    outdir = tmp_path / "out"
    assert main(["run", str(source), "-o", str(outdir), "--model", str(model)]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert (outdir / "frame_000001_overlay.png").is_file()
    assert not (outdir / "frame_000002_mask.png").exists()
    summary = json.loads((outdir / "run.json").read_text(encoding="utf-8"))
    assert summary["interrupted"] and summary["frames"] == 2
    video = cv2.VideoCapture(str(outdir / "clip_overlay.mp4"))  # finished, hence readable
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 2
    video.release()


def test_a_real_ctrl_c_finishes_the_frame_at_hand(
    tmp_path: Path, model: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    source = tmp_path / "clip.avi"
    write_video(source, frames=6)
    _on_the_third_frame(monkeypatch, lambda: os.kill(os.getpid(), signal.SIGINT))
    outdir = tmp_path / "out"
    # Whatever the handler was (a shell starts background jobs with SIGINT ignored), the run
    # puts it back.
    before = signal.getsignal(signal.SIGINT)
    assert main(["run", str(source), "-o", str(outdir), "--model", str(model)]) == 130
    assert all(path.is_file() for path in frame_files(outdir, "frame_000002"))
    assert not (outdir / "frame_000003_mask.png").exists()
    assert json.loads((outdir / "run.json").read_text(encoding="utf-8"))["frames"] == 3
    assert signal.getsignal(signal.SIGINT) is before


def _error_cases(tmp_path: Path, model: Path) -> dict[str, tuple[list[str], str]]:
    """argv and a fragment of the one error line, by case."""
    image = str(write_rgb(tmp_path / "ok.png", scene()))
    (tmp_path / "empty").mkdir()
    (tmp_path / "text.png").write_text("not an image\n", encoding="utf-8")
    (tmp_path / "text.mp4").write_text("not a video\n", encoding="utf-8")
    (tmp_path / "text.onnx").write_text("not a model\n", encoding="utf-8")
    bare = build_model(tmp_path / "bare.onnx", metadata={"branchfilter.stride": None})
    out = str(tmp_path / "out")
    run = ["run", "-o", out, "--model", str(model)]
    return {
        "missing input": ([*run, str(tmp_path / "nope.png")], "no such file or folder"),
        "empty folder": ([*run, str(tmp_path / "empty")], "holds no image files"),
        "not an image": ([*run, str(tmp_path / "text.png")], "as an image"),
        "not a video": ([*run, str(tmp_path / "text.mp4")], "as a video"),
        "missing model": (
            ["run", image, "-o", out, "--model", str(tmp_path / "no.onnx")],
            "no such model file",
        ),
        "not a model": (
            ["run", image, "-o", out, "--model", str(tmp_path / "text.onnx")],
            "is not an ONNX model",
        ),
        "no metadata": (
            ["run", image, "-o", out, "--model", str(bare)],
            "no branchfilter.stride metadata",
        ),
        "bad parameter": ([*run, image, "--junction-threshold", "99"], "9..18"),
        "no int8 model": ([*run, image, "--precision", "int8"], "branchseg quantize"),
        "outdir": (
            ["run", image, "--model", str(model), "-o", str(tmp_path / "ok.png" / "sub")],
            "output folder",
        ),
    }


@pytest.mark.parametrize(
    "case",
    [
        "missing input",
        "empty folder",
        "not an image",
        "not a video",
        "missing model",
        "not a model",
        "no metadata",
        "bad parameter",
        "no int8 model",
        "outdir",
    ],
)
def test_user_errors_give_one_line_and_exit_code_2(
    case: str, tmp_path: Path, model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv, fragment = _error_cases(tmp_path, model)[case]
    capsys.readouterr()
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("branchfilter: error: ") and fragment in lines[0]
    assert not (tmp_path / "out").exists()


def test_a_gpu_provider_without_a_gpu_warns_once_and_runs(
    tmp_path: Path, model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import onnxruntime as ort

    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("CUDA is offered here: nothing falls back")
    source = write_rgb(tmp_path / "bar.png", scene())
    argv = ["run", str(source), "-o", str(tmp_path / "out"), "--model", str(model)]
    assert main([*argv, "--provider", "cuda"]) == 0
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("branchfilter: warning: ") and "CPUExecutionProvider" in lines[0]


def test_unknown_provider_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["run", "x.png", "--provider", "gpu"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'gpu'" in capsys.readouterr().err


@pytest.mark.parametrize("text", ["1,,2", "x", "1.5,"])
def test_an_unreadable_input_scale_is_a_usage_error(
    text: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["run", "x.png", "--input-scale", text])
    assert exit_info.value.code == 2
    assert "like 1.5 or 1.25,2" in capsys.readouterr().err


def test_run_help_lists_every_option(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    options = ("INPUT", "--outdir", "--model", "--provider", "--threads", "--trt-cache")
    for option in (*options, "--precision"):
        assert option in text
    for name in FilterParams().as_dict():
        assert f"--{name.replace('_', '-')}" in text, name


def test_default_outdir_is_named_after_the_input(
    tmp_path: Path, model: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    write_rgb(tmp_path / "ästé bar.png", scene())  # non-ASCII and a space on purpose
    assert main(["run", "ästé bar.png", "--model", str(model)]) == 0
    assert (tmp_path / "branchfilter-run" / "ästé bar" / "ästé bar_overlay.png").is_file()


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.parametrize(
    ("total", "fragment"), [(4, "4/4 frames"), (None, "4 frames")], ids=["known", "unknown"]
)
def test_progress_shows_frames_per_second_on_a_terminal(total: int | None, fragment: str) -> None:
    stream = _Terminal()
    progress = _Progress(total, stream, interval=0.0)
    for done in range(1, 5):
        progress.update(done)
    progress.message("branchfilter: error: something (skipped)")
    progress.close()
    text = stream.getvalue()
    assert fragment in text and " fps" in text
    assert "\nbranchfilter: error: something (skipped)\n" in text.replace("\r\x1b[K", "\n")
    assert text.endswith("\n")
    if total is not None:
        assert "[########################]" in text and "ETA" in text


def test_progress_logs_plain_lines_when_not_a_terminal() -> None:
    stream = io.StringIO()
    progress = _Progress(3, stream, log_interval=0.0)
    for done in range(1, 4):
        progress.update(done)
    progress.message("an error")
    progress.close()
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue() and "\x1b" not in stream.getvalue()
    assert [line.split(" frames")[0] for line in lines[:3]] == [
        "branchfilter: [########................] 1/3",
        "branchfilter: [################........] 2/3",
        "branchfilter: [########################] 3/3",
    ]
    assert all(" fps ETA " in line for line in lines[:3]) and lines[3:] == ["an error"]


def test_progress_lines_off_a_terminal_come_at_most_every_interval() -> None:
    stream = io.StringIO()
    progress = _Progress(100, stream, log_interval=3600.0)
    for done in range(1, 101):
        progress.update(done)
    progress.close()
    assert stream.getvalue() == ""


# --- the README's command: the shipped model on the shipped sample -----------------------------


def test_shipped_model_runs_on_the_shipped_sample(tmp_path: Path) -> None:
    package = Path(branchfilter.__file__).parent
    model, sample = package / "models" / "branchseg.onnx", package / "data" / "sample_rgb.png"
    missing = [str(p) for p in (model, sample) if not p.is_file()]
    if missing:
        pytest.fail(f"shipped files missing: {', '.join(missing)}", pytrace=False)
    outdir = tmp_path / "run"
    completed = subprocess.run(
        [sys.executable, "-m", "branchfilter", "run", str(sample), "-o", str(outdir)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert completed.returncode == 0, completed.stderr
    overlay = outdir / "sample_rgb_overlay.png"
    assert completed.stdout.strip().splitlines()[-1] == f"look at the overlay: {overlay}"
    rgb = read_image(sample)
    assert read_png(overlay).shape == rgb.shape
    mask = read_png(outdir / "sample_rgb_mask.png") != 0
    assert 0.01 < mask.mean() < 0.9
