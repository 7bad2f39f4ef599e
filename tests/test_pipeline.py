"""branchfilter.Pipeline: the model contract, pre- and post-processing, providers, threads.

Most tests run tiny ONNX graphs built here with the ``onnx`` helper API (a 1x1 convolution whose
branch logit is red minus blue, optionally pooled to the stride), so every expected mask is
exact. The tests named ``test_shipped_*`` need the model shipped in the package
(``python/branchfilter/models/branchseg.onnx``) and fail, saying so, where it is missing.
GPU tests run only where ONNX Runtime offers CUDA or TensorRT.
"""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import onnx
import onnxruntime as ort
import pytest
from numpy.typing import NDArray
from onnx import TensorProto, helper, numpy_helper

import branchfilter
from branchfilter import FilterParams, Pipeline
from branchfilter import pipeline as pipeline_module
from branchfilter.io import read_image
from branchfilter.overlay import BACKGROUND, render_overlay
from branchfilter.pipeline import (
    PROVIDERS,
    ModelError,
    default_model_path,
    int8_model_path,
    library_versions,
    overlay_on_image,
    provider_config,
    read_model_info,
)

#: Normalization of the fixture models: red and blue keep their order, exactly.
METADATA = {
    "branchfilter.format": "1",
    "branchfilter.mean": "[0.5, 0.5, 0.5]",
    "branchfilter.std": "[0.25, 0.25, 0.25]",
    "branchfilter.stride": "8",
    "branchfilter.classes": '["background", "branch"]',
    "branchfilter.config": '{"name": "red-minus-blue"}',
}
RED_MINUS_BLUE = (1.0, 0.0, -1.0)
GPU_PROVIDERS = (PROVIDERS["tensorrt"], PROVIDERS["cuda"])


def build_model(
    path: Path,
    *,
    metadata: Mapping[str, str | None] | None = None,
    weights: list[tuple[float, float, float]] | None = None,
    pool: int = 0,
    opset: int = 17,
    input_name: str = "image",
    output_name: str = "logits",
    batch_classes: bool = False,
) -> Path:
    """Write a one-convolution ONNX model in the format of docs/model-format.md.

    Parameters
    ----------
    metadata
        Overrides of :data:`METADATA`; None removes a key.
    weights
        One row (R, G, B weights) per class; default background 0 and branch red minus blue.
    pool
        If > 0, the logits are averaged over ``pool`` x ``pool`` blocks and upsampled back
        (nearest), which only gives an output of the input's size for multiples of ``pool``.
    batch_classes
        Keep the first ``batch + len(weights) - 1`` logit channels: with a batch of 1, all
        of them, but ONNX Runtime cannot know the count before running the model.
    """
    rows = weights if weights is not None else [(0.0, 0.0, 0.0), RED_MINUS_BLUE]
    kernel = np.array(rows, np.float32).reshape(len(rows), 3, 1, 1)
    channels = "classes" if batch_classes else len(rows)
    image = helper.make_tensor_value_info(
        input_name, TensorProto.FLOAT, ["batch", 3, "height", "width"]
    )
    logits = helper.make_tensor_value_info(
        output_name, TensorProto.FLOAT, ["batch", channels, "height", "width"]
    )
    initializers = [numpy_helper.from_array(kernel, "kernel")]
    if pool:
        nodes = [
            helper.make_node("Conv", [input_name, "kernel"], ["conv"]),
            helper.make_node(
                "AveragePool", ["conv"], ["pooled"], kernel_shape=[pool] * 2, strides=[pool] * 2
            ),
            helper.make_node("Resize", ["pooled", "", "scales"], [output_name], mode="nearest"),
        ]
        scales = np.array([1, 1, pool, pool], np.float32)
        initializers.append(numpy_helper.from_array(scales, "scales"))
    elif batch_classes:
        nodes = [
            helper.make_node("Conv", [input_name, "kernel"], ["conv"]),
            helper.make_node("Shape", [input_name], ["batch"], end=1),
            helper.make_node("Add", ["batch", "extra"], ["end"]),
            helper.make_node("Slice", ["conv", "start", "end", "axis"], [output_name]),
        ]
        for name, value in (("extra", len(rows) - 1), ("start", 0), ("axis", 1)):
            initializers.append(numpy_helper.from_array(np.array([value], np.int64), name))
    else:
        nodes = [helper.make_node("Conv", [input_name, "kernel"], [output_name])]
    graph = helper.make_graph(nodes, "fixture", [image], [logits], initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    model.ir_version = 8
    props = dict(METADATA)
    for key, value in (metadata or {}).items():
        if value is None:
            props.pop(key, None)
        else:
            props[key] = value
    helper.set_model_props(model, props)
    onnx.save(model, path)
    return path


@pytest.fixture
def model_path(tmp_path: Path) -> Path:
    """The red-minus-blue model at stride 8."""
    return build_model(tmp_path / "red_minus_blue.onnx")


def random_rgb(shape: tuple[int, int], seed: int = 0) -> NDArray[np.uint8]:
    return np.random.default_rng(seed).integers(0, 256, (*shape, 3), dtype=np.uint8)


def two_colour_scene(shape: tuple[int, int] = (48, 64)) -> NDArray[np.uint8]:
    """Left half red, right half blue (RGB), with a green bar across."""
    image = np.zeros((*shape, 3), np.uint8)
    image[:, : shape[1] // 2, 0] = 200
    image[:, shape[1] // 2 :, 2] = 200
    image[shape[0] // 3 : shape[0] // 2, :, 1] = 255
    return image


# --- segmentation: normalization, padding, argmax, crop ----------------------------------------


@pytest.mark.parametrize("shape", [(1, 1), (8, 8), (37, 53), (64, 40), (121, 7)])
def test_segment_is_red_over_blue_at_the_input_size(
    model_path: Path, shape: tuple[int, int]
) -> None:
    pipeline = Pipeline(model_path, threads=1, input_scale=1.0)
    image = random_rgb(shape)
    before = image.copy()
    mask = pipeline.segment(image)
    assert mask.shape == shape and mask.dtype == np.bool_
    np.testing.assert_array_equal(mask, image[..., 0] > image[..., 2])
    np.testing.assert_array_equal(image, before)


def test_segment_reads_any_memory_layout(model_path: Path) -> None:
    pipeline = Pipeline(model_path, threads=1, input_scale=1.0)
    base = random_rgb((40, 90), seed=3)
    views = {
        "bgr reversed view": base[..., ::-1],
        "every other column": base[:, ::2],
        "fortran order": np.asfortranarray(base),
        "flipped": base[::-1, ::-1],
    }
    scaled = Pipeline(model_path, threads=1)  # the default input scale resizes the view
    for name, view in views.items():
        expected = np.ascontiguousarray(view)
        np.testing.assert_array_equal(
            pipeline.segment(view), expected[..., 0] > expected[..., 2], err_msg=name
        )
        np.testing.assert_array_equal(scaled.segment(view), scaled.segment(expected), name)


def test_frames_of_other_sizes_reuse_nothing_stale(model_path: Path) -> None:
    pipeline = Pipeline(model_path, threads=1, input_scale=1.0)
    for seed, shape in enumerate([(30, 30), (17, 45), (30, 30), (64, 64)]):
        image = random_rgb(shape, seed)
        np.testing.assert_array_equal(pipeline.segment(image), image[..., 0] > image[..., 2])


def test_padding_is_zero_after_normalization_and_cropped(tmp_path: Path) -> None:
    # With mean (0, 0.5, 1) and std 4/255 the network sees r/4 and b/4 - 63.75 exactly, so a
    # zero *pixel* of padding would add 63.75 to a block; zero padding after normalization adds 0.
    stride = 8
    path = build_model(
        tmp_path / "pool.onnx",
        pool=stride,
        metadata={
            "branchfilter.mean": "[0.0, 0.5, 1.0]",
            "branchfilter.std": json.dumps([4 / 255] * 3),
            "branchfilter.stride": str(stride),
        },
    )
    pipeline = Pipeline(path, threads=1, input_scale=1.0)
    rng = np.random.default_rng(5)
    height, width = 37, 53
    image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    image[..., [0, 2]] = rng.choice(np.array([0, 255], np.uint8), (height, width, 2))

    padded_h, padded_w = 40, 56
    diff = np.zeros((padded_h, padded_w))
    diff[:height, :width] = image[..., 0] / 4 - (image[..., 2] / 4 - 63.75)
    blocks = diff.reshape(padded_h // stride, stride, padded_w // stride, stride).sum(axis=(1, 3))
    expected = np.kron(blocks > 0, np.ones((stride, stride), bool))[:height, :width]
    np.testing.assert_array_equal(pipeline.segment(image), expected)


@pytest.mark.parametrize(
    ("classes", "branch_wins_ties"),
    [(["background", "branch", "leaf"], True), (["background", "leaf", "branch"], False)],
)
def test_mask_is_argmax_with_first_index_on_ties(
    tmp_path: Path, classes: list[str], branch_wins_ties: bool
) -> None:
    # Both foreground classes get the same logit: argmax picks the first of them.
    path = build_model(
        tmp_path / "three.onnx",
        weights=[(0.0, 0.0, 0.0), RED_MINUS_BLUE, RED_MINUS_BLUE],
        metadata={"branchfilter.classes": json.dumps(classes)},
    )
    pipeline = Pipeline(path, threads=1, input_scale=1.0)
    image = random_rgb((33, 20), seed=9)
    image[:5, :, 0] = image[:5, :, 2]  # exact ties with the background too
    mask = pipeline.segment(image)

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    normalized = ((image / 255 - 0.5) / 0.25).astype(np.float32).transpose(2, 0, 1)[None]
    (logits,) = session.run(None, {"image": np.ascontiguousarray(normalized)})
    np.testing.assert_array_equal(mask, logits[0].argmax(axis=0) == classes.index("branch"))
    assert mask.any() == branch_wins_ties


def test_logits_and_branch_mask_compose_into_segment(tmp_path: Path) -> None:
    # Three classes, so that the weak mask must beat each other class by less than the relief.
    path = build_model(
        tmp_path / "three.onnx",
        weights=[(0.0, 0.0, 0.0), RED_MINUS_BLUE, (0.0, 1.0, 0.0)],
        metadata={"branchfilter.classes": json.dumps(["background", "branch", "leaf"])},
    )
    pipeline = Pipeline(path, threads=1, input_scale=1.0)
    image = random_rgb((37, 53), seed=4)
    logits = pipeline.logits(image)
    assert logits.shape == (3, 37, 53) and logits.dtype == np.float32
    np.testing.assert_array_equal(pipeline.branch_mask(logits), pipeline.segment(image))
    margin = logits[1].astype(np.float64) - np.maximum(logits[0], logits[2])
    previous = pipeline.segment(image)
    for relief in (0.5, 2.0, 8.0):
        weak = pipeline.branch_mask(logits, relief=relief)
        np.testing.assert_array_equal(weak, margin > -relief)
        assert not (previous & ~weak).any()  # a larger relief only adds pixels
        previous = weak
    got = pipeline.branch_margin(logits)
    assert got.shape == (37, 53) and got.dtype == np.float32
    np.testing.assert_array_equal(got, logits[1] - np.maximum(logits[0], logits[2]))
    for bad, error, match in (
        (logits.astype(np.float64), branchfilter.BranchfilterTypeError, "float32"),
        (logits[:2], branchfilter.BranchfilterValueError, "3, H, W"),
        (logits[0], branchfilter.BranchfilterValueError, "3, H, W"),
    ):
        for method in (pipeline.branch_mask, pipeline.branch_margin):
            with pytest.raises(error, match=match):
                method(bad)  # type: ignore[arg-type]
    for relief, error in (
        (-1.0, branchfilter.BranchfilterValueError),
        (float("nan"), branchfilter.BranchfilterValueError),
        ("2", branchfilter.BranchfilterTypeError),
    ):
        with pytest.raises(error, match="relief"):
            pipeline.branch_mask(logits, relief=relief)  # type: ignore[arg-type]


@pytest.mark.parametrize("scale", [0.5, 1.5, 2.0])
def test_input_scale_runs_the_network_on_the_resized_frame(model_path: Path, scale: float) -> None:
    # Bilinear up and area average down for the network's input, the other way round for its
    # logits, which come back at the frame's size.
    image = random_rgb((37, 53), seed=4)
    native = Pipeline(model_path, threads=1, input_scale=1.0)
    up, down = (cv2.INTER_LINEAR, cv2.INTER_AREA)[:: 1 if scale > 1 else -1]
    seen = cv2.resize(image, (round(53 * scale), round(37 * scale)), interpolation=up)
    expected = np.stack([cv2.resize(p, (53, 37), interpolation=down) for p in native.logits(seen)])
    scaled = Pipeline(model_path, threads=1, input_scale=scale)
    logits = scaled.logits(image)
    np.testing.assert_array_equal(logits, expected)
    np.testing.assert_array_equal(scaled.segment(image), scaled.branch_mask(logits))
    assert f"input_scale={scale:g}" in repr(scaled)


def test_several_input_scales_average_their_logits(model_path: Path) -> None:
    image = random_rgb((37, 53), seed=5)
    one = [Pipeline(model_path, threads=1, input_scale=s).logits(image) for s in (1.0, 1.5, 2.0)]
    averaged = Pipeline(model_path, threads=1, input_scale=[1.0, 1.5, 2.0])
    assert averaged.input_scale == (1.0, 1.5, 2.0)
    assert "input_scale=(1.0, 1.5, 2.0)" in repr(averaged)
    logits = averaged.logits(image)
    np.testing.assert_allclose(logits, sum(one) / 3, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(averaged.segment(image), averaged.branch_mask(logits))
    out = averaged(image)
    np.testing.assert_array_equal(out.mask, averaged.segment(image))
    assert out.timings["segment"] == pytest.approx(
        sum(out.timings[k] for k in ("preprocess", "inference", "postprocess"))
    )
    # One factor in a list is that factor; an array works as a list.
    assert Pipeline(model_path, input_scale=(2,)).input_scale == 2.0
    assert Pipeline(model_path, input_scale=np.array([1.25, 2.0])).input_scale == (1.25, 2.0)


@pytest.mark.parametrize("scale", [1.0, (1.0, 1.5)])
def test_mirror_averages_the_logits_of_the_mirrored_frame(
    model_path: Path, scale: float | tuple[float, ...]
) -> None:
    image = random_rgb((40, 56))
    plain = Pipeline(model_path, input_scale=scale)
    assert not plain.mirror and "mirror=False" in repr(plain)
    mirrored = Pipeline(model_path, input_scale=scale, mirror=True)
    assert mirrored.mirror and "mirror=True" in repr(mirrored)
    back = plain.logits(np.ascontiguousarray(image[:, ::-1]))[:, :, ::-1]
    logits = mirrored.logits(image)
    np.testing.assert_allclose(logits, (plain.logits(image) + back) / 2, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(mirrored.segment(image), mirrored.branch_mask(logits))
    # A mirror-symmetric frame gives mirror-symmetric logits.
    symmetric = np.concatenate([image, image[:, ::-1]], axis=1)
    twice = mirrored.logits(symmetric)
    np.testing.assert_allclose(twice, twice[:, :, ::-1], rtol=0, atol=1e-5)
    with pytest.raises(TypeError, match="mirror must be a bool"):
        Pipeline(model_path, mirror="yes")  # type: ignore[arg-type]


def test_input_scale_defaults_to_the_measured_one(model_path: Path) -> None:
    assert Pipeline(model_path).input_scale == pipeline_module.DEFAULT_INPUT_SCALE == 1.5
    # A one-pixel frame still gives the network at least one pixel.
    assert Pipeline(model_path, input_scale=0.25).segment(random_rgb((1, 1))).shape == (1, 1)


@pytest.mark.parametrize(
    ("scale", "error"),
    [
        (0.2, ValueError),
        (4.5, ValueError),
        (math.nan, ValueError),
        ("2", TypeError),
        ([], ValueError),
        ([1.5, 1.5], ValueError),
        ([1.0, 8.0], ValueError),
        ([1.0, "2"], TypeError),
        ([[1.0]], TypeError),
    ],
)
def test_bad_input_scales_are_refused(model_path: Path, scale: Any, error: type) -> None:
    with pytest.raises(error, match="input_scale"):
        Pipeline(model_path, input_scale=scale)


def test_call_returns_mask_filter_result_and_timings(model_path: Path) -> None:
    pipeline = Pipeline(model_path, threads=2, min_area=5, junction_box=11)
    image = two_colour_scene((96, 128))
    out = pipeline(image)
    np.testing.assert_array_equal(out.mask, pipeline.segment(image))
    expected = branchfilter.filter_mask(out.mask, min_area=5, junction_box=11)
    assert out.filtered.stats == expected.stats
    np.testing.assert_array_equal(out.mask_filtered, expected.mask_filtered)
    np.testing.assert_array_equal(pipeline.filter(out.mask).mask_filtered, out.mask_filtered)
    assert set(out.timings) == {
        "preprocess",
        "inference",
        "postprocess",
        "segment",
        "filter",
        "total",
    }
    assert all(value >= 0 for value in out.timings.values())
    parts = out.timings["preprocess"] + out.timings["inference"] + out.timings["postprocess"]
    assert out.timings["segment"] == pytest.approx(parts, rel=1e-6, abs=1e-3)
    assert out.timings["total"] >= out.timings["segment"] + out.timings["filter"] - 1e-3
    assert out.filtered.params == FilterParams(min_area=5, junction_box=11)


def test_layers_limit_what_the_filter_returns(model_path: Path) -> None:
    pipeline = Pipeline(model_path, layers=["mask_filtered"])
    out = pipeline(two_colour_scene())
    assert out.filtered.skeleton is None
    assert out.mask_filtered.shape == (48, 64)


def test_channel_order_matters(model_path: Path) -> None:
    pipeline = Pipeline(model_path)
    rgb = two_colour_scene()
    as_rgb, as_bgr = pipeline.segment(rgb), pipeline.segment(rgb[..., ::-1])
    assert as_rgb[:, :32].all() and not as_rgb[:, 32:].any()
    np.testing.assert_array_equal(as_bgr, ~as_rgb)


@pytest.mark.parametrize(
    ("image", "error", "fragment"),
    [
        ([[1, 2, 3]], TypeError, "numpy array"),
        (np.zeros((4, 4, 3), np.float32), TypeError, "uint8"),
        (np.zeros((4, 4), np.uint8), ValueError, "(H, W, 3)"),
        (np.zeros((4, 4, 4), np.uint8), ValueError, "(H, W, 3)"),
        (np.zeros((0, 4, 3), np.uint8), ValueError, "(H, W, 3)"),
    ],
)
def test_bad_images_are_refused_clearly(
    model_path: Path, image: object, error: type[Exception], fragment: str
) -> None:
    pipeline = Pipeline(model_path)
    with pytest.raises(error, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        pipeline.segment(image)  # type: ignore[arg-type]


# --- the model file: format, metadata, graph ---------------------------------------------------


def test_model_info_reads_the_metadata(model_path: Path) -> None:
    info = read_model_info(model_path)
    assert info.path == model_path
    assert info.sha256 == hashlib.sha256(model_path.read_bytes()).hexdigest()
    assert info.opset == 17
    assert (info.mean, info.std, info.stride) == ((0.5,) * 3, (0.25,) * 3, 8)
    assert info.classes == ("background", "branch") and info.branch_index == 1
    assert info.config == {"name": "red-minus-blue"}
    assert json.loads(json.dumps(info.as_dict()))["sha256"] == info.sha256
    assert Pipeline(model_path).model == info


def test_precision_int8_runs_the_int8_file_beside_the_model(tmp_path: Path) -> None:
    fp32 = build_model(tmp_path / "net.onnx")
    with pytest.raises(branchfilter.ModelError, match=r"net\.int8\.onnx.*branchseg quantize"):
        Pipeline(fp32, precision="int8")
    record = {"format": "QDQ", "frames": 3}
    int8 = build_model(
        tmp_path / "net.int8.onnx",
        metadata={"branchfilter.quantization": json.dumps(record)},
    )
    assert int8_model_path(fp32) == int8
    pipeline = Pipeline(fp32, precision="int8", threads=1)
    assert pipeline.model.path == int8 and pipeline.model.quantization == record
    assert Pipeline(fp32).model.quantization is None
    with pytest.raises(branchfilter.BranchfilterValueError, match="precision must be one of"):
        Pipeline(fp32, precision="fp16")
    bad = build_model(tmp_path / "bad.onnx", metadata={"branchfilter.quantization": "[1]"})
    with pytest.raises(branchfilter.ModelError, match=r"branchfilter\.quantization must be"):
        Pipeline(bad)


def test_metadata_read_by_hand_equals_onnx(tmp_path: Path) -> None:
    # The minimal protobuf reader against the onnx package, with many metadata entries, a
    # second opset domain and a non-ASCII value.
    extra = {f"note.{i}": "é" * i for i in range(40)}
    path = build_model(tmp_path / "m.onnx", metadata=extra, opset=19)
    model = onnx.load(path)
    model.opset_import.append(helper.make_opsetid("com.microsoft", 1))
    onnx.save(model, path)
    opsets, metadata = pipeline_module._scan_model_proto(path.read_bytes())
    assert metadata == {p.key: p.value for p in onnx.load(path).metadata_props}
    assert opsets == {"": 19, "com.microsoft": 1}


MISSING = [f"branchfilter.{k}" for k in ("format", "mean", "std", "stride", "classes", "config")]
BAD_METADATA: dict[str, tuple[str, str]] = {
    "format 2": ("branchfilter.format", "2"),
    "format text": ("branchfilter.format", "one"),
    "mean of two": ("branchfilter.mean", "[0.5, 0.5]"),
    "mean 0..255": ("branchfilter.mean", "[124, 116, 104]"),
    "mean strings": ("branchfilter.mean", '["0.5", "0.5", "0.5"]'),
    "mean NaN": ("branchfilter.mean", "[NaN, 0.5, 0.5]"),
    "std zero": ("branchfilter.std", "[0.2, 0, 0.2]"),
    "std not json": ("branchfilter.std", "0.2, 0.2, 0.2"),
    "stride zero": ("branchfilter.stride", "0"),
    "stride float": ("branchfilter.stride", "8.0"),
    "classes no branch": ("branchfilter.classes", '["background", "tree"]'),
    "classes one": ("branchfilter.classes", '["background"]'),
    "classes order": ("branchfilter.classes", '["branch", "background"]'),
    "classes twice": ("branchfilter.classes", '["background", "branch", "branch"]'),
    "config list": ("branchfilter.config", "[1, 2]"),
}


@pytest.mark.parametrize("key", MISSING)
def test_missing_metadata_is_named(tmp_path: Path, key: str) -> None:
    path = build_model(tmp_path / "m.onnx", metadata={key: None})
    with pytest.raises(ModelError, match=f"no {key} metadata") as info:
        Pipeline(path)
    assert "docs/model-format.md" in str(info.value)


def test_a_model_without_any_metadata_is_refused(tmp_path: Path) -> None:
    path = build_model(tmp_path / "m.onnx", metadata=dict.fromkeys(METADATA))
    with pytest.raises(ModelError, match="not exported by branchseg"):
        read_model_info(path)


@pytest.mark.parametrize("case", sorted(BAD_METADATA))
def test_bad_metadata_is_named_with_its_value(tmp_path: Path, case: str) -> None:
    key, value = BAD_METADATA[case]
    path = build_model(tmp_path / "m.onnx", metadata={key: value})
    with pytest.raises(ModelError) as info:
        Pipeline(path)
    message = str(info.value)
    assert key in message and repr(value) in message and "\n" not in message


def test_old_opset_is_refused(tmp_path: Path) -> None:
    path = build_model(tmp_path / "m.onnx", opset=13)
    with pytest.raises(ModelError, match=r"opset 13.*17 or later"):
        Pipeline(path)


@pytest.mark.parametrize(
    "content",
    [b"", b"not an onnx model at all\n", cv2.imencode(".png", np.zeros((4, 4), np.uint8))[1]],
    ids=["empty", "text", "png"],
)
def test_a_file_that_is_not_onnx_is_refused(tmp_path: Path, content: Any) -> None:
    path = tmp_path / "model.onnx"
    path.write_bytes(bytes(content))
    with pytest.raises(ModelError, match="is not an ONNX model"):
        Pipeline(path)


def test_a_truncated_model_is_refused(model_path: Path) -> None:
    data = model_path.read_bytes()
    model_path.write_bytes(data[: len(data) - 7])
    with pytest.raises(ModelError, match=r"not an ONNX model|cannot load"):
        Pipeline(model_path)


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"input_name": "input"}, "one input 'image'"),
        ({"output_name": "out"}, "one output 'logits'"),
        (
            {"weights": [(0, 0, 0), RED_MINUS_BLUE, (0, 1, 0)]},
            "'logits' has 3 channels; expected 2",
        ),
    ],
)
def test_a_graph_outside_the_format_is_refused(
    tmp_path: Path, kwargs: dict[str, Any], fragment: str
) -> None:
    path = build_model(tmp_path / "m.onnx", **kwargs)
    with pytest.raises(ModelError, match=fragment):
        Pipeline(path)


def test_class_count_mismatch_behind_a_dynamic_axis_is_found_on_the_first_frame(
    tmp_path: Path,
) -> None:
    path = build_model(
        tmp_path / "m.onnx",
        weights=[(0, 0, 0), RED_MINUS_BLUE, (0, 1, 0)],
        batch_classes=True,
    )
    pipeline = Pipeline(path, input_scale=1.0)
    with pytest.raises(ModelError, match=r"'logits' has shape \(1, 3, 8, 8\).*\(1, 2, 8, 8\)"):
        pipeline.segment(random_rgb((8, 8)))


def test_missing_model_file_and_folder(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no such model file"):
        Pipeline(tmp_path / "nope.onnx")
    with pytest.raises(IsADirectoryError, match="is a folder"):
        Pipeline(tmp_path)


def test_missing_default_model_says_so(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(pipeline_module, "DEFAULT_MODEL", ("models", "absent.onnx"))
    with pytest.raises(FileNotFoundError, match="default model is missing"):
        Pipeline()


def test_bad_filter_parameters_fail_before_the_model_loads(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="junction_threshold"):
        Pipeline(tmp_path / "never-read.onnx", junction_threshold=99)
    with pytest.raises(TypeError, match="no_such"):
        Pipeline(tmp_path / "never-read.onnx", no_such=1)


# --- providers and threads ---------------------------------------------------------------------

ALL = list(PROVIDERS.values())
CPU = PROVIDERS["cpu"]


@pytest.mark.parametrize(
    ("provider", "available", "expected"),
    [
        ("auto", ALL, ALL),
        ("auto", [PROVIDERS["cuda"], CPU], [PROVIDERS["cuda"], CPU]),
        ("auto", ["AzureExecutionProvider", CPU], [CPU]),
        ("tensorrt", ALL, ALL),
        ("cuda", ALL, [PROVIDERS["cuda"], CPU]),
        ("cpu", ALL, [CPU]),
    ],
)
def test_provider_order(provider: str, available: list[str], expected: list[str]) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        chosen = provider_config(provider, available=available)
    assert [name for name, _ in chosen] == expected


def test_tensorrt_and_cuda_options(tmp_path: Path) -> None:
    chosen = dict(provider_config("auto", available=ALL, device_id=1, trt_cache_dir=tmp_path))
    assert chosen[PROVIDERS["tensorrt"]] == {
        "device_id": 1,
        "trt_fp16_enable": True,
        "trt_engine_cache_enable": True,
        "trt_engine_cache_path": str(tmp_path),
        "trt_timing_cache_enable": True,
        "trt_timing_cache_path": str(tmp_path),
    }
    assert chosen[PROVIDERS["cuda"]] == {"device_id": 1}
    assert chosen[CPU] == {}
    fp32 = dict(provider_config("tensorrt", available=ALL, trt_fp16=False))
    assert fp32[PROVIDERS["tensorrt"]]["trt_fp16_enable"] is False


def test_default_tensorrt_cache_follows_xdg(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    options = dict(provider_config("tensorrt", available=ALL))[PROVIDERS["tensorrt"]]
    assert options["trt_engine_cache_path"] == str(tmp_path / "branchfilter" / "tensorrt")


@pytest.mark.parametrize(
    ("provider", "available", "now"),
    [
        ("tensorrt", [PROVIDERS["cuda"], CPU], PROVIDERS["cuda"]),
        ("tensorrt", [CPU], CPU),
        ("cuda", [PROVIDERS["tensorrt"], CPU], CPU),
    ],
)
def test_a_provider_that_is_not_offered_falls_back_with_a_warning(
    provider: str, available: list[str], now: str
) -> None:
    with pytest.warns(RuntimeWarning, match=f"no {PROVIDERS[provider]}.*running on {now}"):
        chosen = provider_config(provider, available=available)
    assert chosen[0][0] == now and chosen[-1][0] == CPU


def test_unknown_provider_and_device() -> None:
    with pytest.raises(ValueError, match="provider must be one of auto, tensorrt, cuda, cpu"):
        provider_config("gpu", available=ALL)
    with pytest.raises(ValueError, match="device_id"):
        provider_config("cuda", available=ALL, device_id=-1)


@pytest.mark.skipif(
    any(p in ort.get_available_providers() for p in GPU_PROVIDERS),
    reason="this ONNX Runtime offers a GPU provider: the CPU fallback is not what runs",
)
@pytest.mark.parametrize("provider", ["tensorrt", "cuda"])
def test_gpu_provider_without_gpu_runs_on_the_cpu(
    model_path: Path, provider: str, tmp_path: Path
) -> None:
    with pytest.warns(RuntimeWarning, match="running on CPUExecutionProvider"):
        pipeline = Pipeline(
            model_path, provider=provider, trt_cache_dir=tmp_path / "trt", input_scale=1.0
        )
    assert pipeline.providers == [CPU]
    image = random_rgb((20, 30))
    np.testing.assert_array_equal(pipeline.segment(image), image[..., 0] > image[..., 2])


def test_gpu_provider_that_fails_to_start_falls_back_to_the_cpu(
    model_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # As onnxruntime-gpu does on a machine without a GPU or without the CUDA libraries: the
    # provider is offered, but the session cannot start with it.
    real_session = ort.InferenceSession
    attempts: list[list[str]] = []

    def session(*args: Any, providers: list[str], **kwargs: Any) -> Any:
        attempts.append(list(providers))
        if providers != [CPU]:
            raise RuntimeError("CUDA failure 100: no CUDA-capable device is detected\nmore")
        return real_session(*args, providers=providers, **kwargs)

    monkeypatch.setattr(ort, "get_available_providers", lambda: [PROVIDERS["cuda"], CPU])
    monkeypatch.setattr(ort, "InferenceSession", session)
    with pytest.warns(RuntimeWarning, match=r"could not start CUDAExecutionProvider \(CUDA fail"):
        pipeline = Pipeline(model_path)
    assert attempts == [[PROVIDERS["cuda"], CPU], [CPU]]
    assert pipeline.providers == [CPU]


def test_tensorrt_cache_folder_is_created(
    model_path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(ort, "get_available_providers", lambda: [PROVIDERS["tensorrt"], CPU])
    cache = tmp_path / "cache" / "trt"
    # ONNX Runtime here has no TensorRT: it leaves the provider out and runs on the CPU.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        Pipeline(model_path, provider="tensorrt", trt_cache_dir=cache)
    assert cache.is_dir()


def _gpu_test(provider: str) -> Callable[[Callable[..., None]], Callable[..., None]]:
    """Marks a test ``gpu`` (docs/development.md lists them) and skips it without ``provider``."""
    skip = pytest.mark.skipif(
        PROVIDERS[provider] not in ort.get_available_providers(),
        reason=f"no {PROVIDERS[provider]} in this ONNX Runtime (GPU test)",
    )

    def mark(test: Callable[..., None]) -> Callable[..., None]:
        return pytest.mark.gpu(skip(test))

    return mark


@_gpu_test("cuda")
def test_cuda_gives_the_cpu_mask(model_path: Path) -> None:
    image = random_rgb((70, 90))
    pipeline = Pipeline(model_path, provider="cuda")
    assert pipeline.providers[0] == PROVIDERS["cuda"]
    np.testing.assert_array_equal(pipeline.segment(image), image[..., 0] > image[..., 2])


@_gpu_test("tensorrt")
def test_tensorrt_gives_the_cpu_mask_and_caches_engines(model_path: Path, tmp_path: Path) -> None:
    image = random_rgb((70, 90))
    pipeline = Pipeline(model_path, provider="tensorrt", trt_cache_dir=tmp_path)
    assert pipeline.providers[0] == PROVIDERS["tensorrt"]
    # FP16 keeps the sign of r/4-ish differences of at least 1/64: red over blue exactly.
    np.testing.assert_array_equal(pipeline.segment(image), image[..., 0] > image[..., 2])
    assert any(tmp_path.iterdir())


@pytest.mark.parametrize("threads", [1, 2])
def test_threads_go_to_onnx_runtime_and_the_filter(model_path: Path, threads: int) -> None:
    pipeline = Pipeline(model_path, threads=threads)
    options = pipeline._session.get_session_options()
    assert options.intra_op_num_threads == threads
    assert options.inter_op_num_threads == 1
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert pipeline.threads == threads and pipeline._filter.threads == threads


def test_default_threads_are_the_available_cores(model_path: Path) -> None:
    assert Pipeline(model_path).threads == branchfilter.default_threads()


def test_bad_threads(model_path: Path) -> None:
    with pytest.raises(ValueError, match="threads"):
        Pipeline(model_path, threads=0)


# --- the record and the picture ----------------------------------------------------------------


def test_library_versions() -> None:
    versions = library_versions()
    assert versions["branchfilter"] == branchfilter.__version__
    assert versions["onnxruntime"] == ort.__version__
    assert versions["opencv"] == cv2.__version__
    assert versions["numpy"] == np.__version__


def test_overlay_on_image_paints_over_a_dimmed_photo(model_path: Path) -> None:
    image = two_colour_scene((96, 128))
    out = Pipeline(model_path, min_area=5)(image)
    picture = overlay_on_image(image, out.filtered)
    assert picture.shape == image.shape and picture.dtype == np.uint8
    drawing = render_overlay(out.filtered)
    untouched = (drawing == np.array(BACKGROUND, np.uint8)).all(axis=2)
    assert untouched.any() and (~untouched).any()
    dimmed = np.round(image[..., ::-1][untouched] * 0.6)
    np.testing.assert_array_equal(picture[untouched], dimmed.astype(np.uint8))
    with pytest.raises(ValueError, match="shape"):
        overlay_on_image(image[:10], out.filtered)


# --- the shipped model (python/branchfilter/models/branchseg.onnx) -----------------------------


@pytest.fixture(scope="module")
def shipped() -> Pipeline:
    """The default pipeline; a clear failure where the package has no model."""
    path = Path(branchfilter.__file__).parent / "models" / "branchseg.onnx"
    if not path.is_file():
        pytest.fail(f"the shipped model is missing: {path}", pytrace=False)
    return Pipeline()


def _sample_rgb() -> NDArray[np.uint8]:
    path = Path(branchfilter.__file__).parent / "data" / "sample_rgb.png"
    if not path.is_file():
        pytest.fail(f"the shipped sample RGB frame is missing: {path}", pytrace=False)
    return read_image(path)


def test_shipped_model_follows_the_format(shipped: Pipeline) -> None:
    info = shipped.model
    assert info.path == default_model_path()
    assert "branch" in info.classes and info.stride >= 1
    assert shipped.providers[-1] == CPU


@pytest.mark.parametrize("shape", [(720, 1280), (97, 131)])
def test_shipped_model_masks_have_the_input_size(shipped: Pipeline, shape: tuple[int, int]) -> None:
    image = cv2.resize(_sample_rgb(), shape[::-1], interpolation=cv2.INTER_AREA)
    out = shipped(image)
    assert out.mask.shape == shape and out.mask_filtered.shape == shape


def test_shipped_model_finds_branches_in_the_sample_and_cares_about_channel_order(
    shipped: Pipeline,
) -> None:
    rgb = _sample_rgb()
    as_rgb, as_bgr = shipped.segment(rgb), shipped.segment(np.ascontiguousarray(rgb[..., ::-1]))
    ratio = as_rgb.mean()
    assert 0.01 < ratio < 0.9, f"branch share of the sample {ratio:.3f}"
    changed = (as_rgb != as_bgr).mean()
    assert changed > 0.005, f"RGB and BGR masks differ in only {changed:.4%} of the pixels"
