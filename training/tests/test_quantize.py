"""INT8 static quantization of an exported model (``branchseg quantize``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

import branchfilter
from branchseg.config import ModelConfig
from branchseg.data.folder import write_sample
from branchseg.data.synthetic import SceneConfig, generate
from branchseg.export import export_onnx
from branchseg.models import build_model, calibrate_batchnorm
from branchseg.quantize import METADATA_KEY, QuantizeError, float_nodes, quantize_model
from branchseg.quantize import main as quantize_main

pytestmark = pytest.mark.usefixtures("single_thread", "seeded")

SIZE = SceneConfig(width=192, height=128)


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small deploy-form model with measured BatchNorm statistics, as ONNX."""
    config = ModelConfig.from_name("gcblock+ssppm+bom")
    torch.manual_seed(0)
    model = calibrate_batchnorm(build_model(config)).eval()
    path = tmp_path_factory.mktemp("quantize") / "net.onnx"
    export_onnx(model, path, config=config)
    return path


def _data(root: Path, n: int) -> Path:
    for i in range(n):
        image, mask = generate(11, i, "varied", SIZE)
        write_sample(root, "train", f"s{i}", image, mask)
    return root


def _inputs_of(proto: onnx.ModelProto, name: str) -> list[str]:
    (node,) = [n for n in proto.graph.node if n.name == name]
    return list(node.input)


def test_the_command_writes_an_int8_model_that_the_pipeline_runs(
    exported: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    data = _data(tmp_path / "data", 3)
    monkeypatch.chdir(tmp_path)
    assert quantize_main([str(exported), "--data", str(data), "--check", "2"]) == 0
    int8 = exported.with_name("net.int8.onnx")
    assert f"wrote {int8}" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data"], "no stray files"

    proto = onnx.load(str(int8))
    ops = {n.op_type for n in proto.graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    meta = {p.key: p.value for p in proto.metadata_props}
    record = json.loads(meta[METADATA_KEY])
    assert record["frames"] == 3 and record["format"] == "QDQ"
    assert not any(key.startswith("onnx.") for key in meta)
    # The nodes kept in float read float weights; every other convolution dequantized ones.
    initializers = {i.name for i in proto.graph.initializer}
    kept = float_nodes(proto)
    convs = [n.name for n in proto.graph.node if n.op_type == "Conv"]
    assert kept[0] == convs[0] and kept[1:3] == convs[-2:]
    for name in convs:
        weight = _inputs_of(proto, name)[1]
        assert (weight in initializers) == (name in kept), name

    pipeline = branchfilter.Pipeline(exported, precision="int8", threads=1)
    assert pipeline.model.path == int8 and pipeline.model.quantization == record
    image = generate(12, 0, "varied", SIZE)[0]
    out = pipeline(image)
    assert out.mask.shape == image.shape[:2]
    fp32 = branchfilter.Pipeline(exported, threads=1).segment(image)
    assert np.mean(out.mask == fp32) > 0.5


def test_models_it_cannot_quantize_are_refused(
    exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    image = generate(12, 0, "varied", SIZE)[0]
    with pytest.raises(QuantizeError, match="no ONNX file"):
        quantize_model(tmp_path / "missing.onnx", [image], tmp_path / "x.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a protobuf \x00\xff")
    with pytest.raises(QuantizeError, match="cannot read"):
        quantize_model(tmp_path / "junk.onnx", [image], tmp_path / "x.onnx")
    with pytest.raises(QuantizeError, match="no calibration frames"):
        quantize_model(exported, [], tmp_path / "x.onnx")
    once = tmp_path / "once.onnx"
    quantize_model(exported, [image], once)
    with pytest.raises(QuantizeError, match="quantized already"):
        quantize_model(once, [image], tmp_path / "twice.onnx")
    data = str(_data(tmp_path / "data", 1))
    assert quantize_main([str(tmp_path / "junk.onnx"), "--data", data]) == 2
    assert "cannot read" in capsys.readouterr().err
    assert not (tmp_path / "junk.int8.onnx").exists()
