"""ONNX export of the deploy form (docs/model-format.md), checked in ONNX Runtime.

Compared with onnxruntime and onnx as pinned in constraints.txt (1.32.0 and 1.23.2).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from torch import nn

from branchseg.checkpoint import CheckpointError, save_checkpoint
from branchseg.config import ModelConfig
from branchseg.constants import CLASS_NAMES, MEAN, STD
from branchseg.export import (
    FP16_RELATIVE_TOLERANCE,
    ExportError,
    check_onnx,
    export_onnx,
    load_for_export,
    read_metadata,
)
from branchseg.export import main as export_main
from branchseg.models import (
    GCBlock,
    build_model,
    calibrate_batchnorm,
    count_parameters,
    reparameterize,
)

pytestmark = pytest.mark.usefixtures("single_thread", "seeded")

REL_TOL = 1e-4


@pytest.fixture(scope="module")
def full_model() -> nn.Module:
    torch.manual_seed(0)
    return calibrate_batchnorm(build_model(ModelConfig()))


@pytest.fixture(scope="module")
def exported(full_model: nn.Module, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The full model (GCBlock + SSPPM + BOM) exported once, in training mode, for every test."""
    full_model.train()
    path = tmp_path_factory.mktemp("onnx") / "full.onnx"
    assert (
        export_onnx(
            full_model,
            path,
            config=ModelConfig(),
            mean=MEAN,
            std=STD,
            class_names=CLASS_NAMES,
            extra_config={"note": "test"},
        )
        == path
    )
    return path


def test_export_converts_a_copy(full_model: nn.Module, exported: Path) -> None:
    # The model handed in keeps its training form and mode.
    assert full_model.training
    assert not any(m.deploy for m in full_model.modules() if isinstance(m, GCBlock))


def test_graph_contract(exported: Path) -> None:
    proto = onnx.load(str(exported))
    onnx.checker.check_model(proto)
    assert max(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")) >= 17
    (inp,), (out,) = proto.graph.input, proto.graph.output
    assert (inp.name, out.name) == ("image", "logits")

    def dims(v: onnx.ValueInfoProto) -> list[str | int]:
        return [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim]

    assert dims(inp) == ["batch", 3, "height", "width"]
    assert dims(out) == ["batch", 2, "height", "width"]
    assert inp.type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    # Strip pooling is exported as reductions (no pooling window fixed by the example size).
    ops = {n.op_type for n in proto.graph.node}
    assert "ReduceMean" in ops and "AveragePool" not in ops
    # The deploy form: the training paths of the GCBlocks are gone.
    params = sum(int(np.prod(t.dims)) for t in proto.graph.initializer)
    assert params < 10_000_000


def test_metadata(full_model: nn.Module, exported: Path) -> None:
    meta = read_metadata(exported)
    assert meta["branchfilter.format"] == "1"
    assert json.loads(meta["branchfilter.mean"]) == list(MEAN)
    assert json.loads(meta["branchfilter.std"]) == list(STD)
    assert meta["branchfilter.stride"] == "64"
    assert json.loads(meta["branchfilter.classes"]) == ["background", "branch"]
    config = json.loads(meta["branchfilter.config"])
    fields = ("gcblock", "ssppm", "bom", "num_classes", "arch", "name", "stride")
    assert ModelConfig.from_dict({k: config[k] for k in fields}) == ModelConfig()
    assert config["params_train"] == count_parameters(full_model)
    assert config["params_deploy"] == count_parameters(build_model(ModelConfig(), deploy=True))
    assert config["note"] == "test"


def test_onnxruntime_matches_pytorch(full_model: nn.Module, exported: Path) -> None:
    """Dynamic height and width: two multiples of the stride, and an odd size as well."""
    results = check_onnx(exported, full_model, [(128, 192), (192, 128), (97, 131)])
    for r in results:
        print(f"onnxruntime vs PyTorch {r['size']}: abs {r['max_abs']:.2e}, rel {r['rel']:.2e}")
        assert r["rel"] <= REL_TOL, r
    # The argmax (the branch mask the pipeline takes) agrees nearly everywhere.
    session = ort.InferenceSession(str(exported), providers=["CPUExecutionProvider"])
    x = torch.randn(1, 3, 128, 192)
    got = session.run(["logits"], {"image": x.numpy()})[0]
    with torch.no_grad():
        ref = reparameterize(copy.deepcopy(full_model).eval())(x).numpy()
    assert (got.argmax(1) == ref.argmax(1)).mean() > 0.999


def test_fp16_weights_halve_the_file_and_keep_the_outputs(
    full_model: nn.Module, exported: Path, tmp_path: Path
) -> None:
    path = export_onnx(full_model, tmp_path / "half.onnx", config=ModelConfig(), fp16=True)
    assert path.stat().st_size < 0.55 * exported.stat().st_size
    proto = onnx.load(str(path))
    stored = {t.data_type for t in proto.graph.initializer}
    assert onnx.TensorProto.FLOAT16 in stored and onnx.TensorProto.FLOAT not in stored
    for value in (proto.graph.input[0], proto.graph.output[0]):
        assert value.type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    weights = {
        p: json.loads(read_metadata(p)["branchfilter.config"])["weights"] for p in (path, exported)
    }
    assert weights == {path: "float16", exported: "float32"}
    worst = max(r["rel"] for r in check_onnx(path, full_model, [(128, 192)]))
    assert 0 < worst <= FP16_RELATIVE_TOLERANCE
    # ONNX Runtime folds the casts on loading: the graph it runs holds float32 weights only.
    options = ort.SessionOptions()
    options.optimized_model_filepath = str(tmp_path / "optimized.onnx")
    ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    optimized = onnx.load(options.optimized_model_filepath)
    assert "Cast" not in {n.op_type for n in optimized.graph.node}
    assert onnx.TensorProto.FLOAT16 not in {t.data_type for t in optimized.graph.initializer}


def test_cli_exports_fp16_weights(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "baseline.onnx"
    assert export_main(["--model", "baseline", "--fp16", "-o", str(out)]) == 0
    assert "relative" in capsys.readouterr().out
    assert onnx.TensorProto.FLOAT16 in {t.data_type for t in onnx.load(str(out)).graph.initializer}


def test_bad_metadata_is_refused(full_model: nn.Module, tmp_path: Path) -> None:
    cases = [
        ({"class_names": ("background", "tree")}, "branch"),
        ({"class_names": ("branch",)}, "class names"),
        ({"std": (0.2, 0.0, 0.2)}, "std"),
        ({"mean": (0.5, 0.5)}, "mean"),
        ({"stride": 0}, "stride"),
    ]
    for kwargs, match in cases:
        with pytest.raises(ExportError, match=match):
            export_onnx(full_model, tmp_path / "x.onnx", config=ModelConfig(), **kwargs)
    with pytest.raises(ExportError, match="opset"):
        export_onnx(full_model, tmp_path / "x.onnx", config=ModelConfig(), opset=13)
    assert not (tmp_path / "x.onnx").exists()


def test_load_for_export_takes_training_and_deploy_state(tmp_path: Path) -> None:
    config = ModelConfig(ssppm=False)
    model = build_model(config)
    ckpt = {"model": model.state_dict(), "config": config.to_dict(), "mean": list(MEAN)}
    save_checkpoint(ckpt, tmp_path / "train.pt")
    loaded, cfg, raw = load_for_export(tmp_path / "train.pt")
    assert cfg == config and raw["mean"] == list(MEAN)
    assert not any(m.deploy for m in loaded.modules() if isinstance(m, GCBlock))
    deployed = reparameterize(model.eval())
    save_checkpoint({**ckpt, "model": deployed.state_dict()}, tmp_path / "deploy.pt")
    loaded, _, _ = load_for_export(tmp_path / "deploy.pt")
    assert all(m.deploy for m in loaded.modules() if isinstance(m, GCBlock))
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_for_export(tmp_path / "missing.pt")
    # A state that fits neither form is reported against the training form, key by key.
    state = dict(ckpt["model"])
    del state["head.classifier.2.bias"]
    save_checkpoint({**ckpt, "model": state}, tmp_path / "broken.pt")
    with pytest.raises(CheckpointError, match=r"missing keys \(1\): head.classifier.2.bias"):
        load_for_export(tmp_path / "broken.pt")


def test_cli_usage_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert export_main([str(tmp_path / "missing.pt"), "-o", str(tmp_path / "m.onnx")]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        export_main(["-o", str(tmp_path / "m.onnx")])  # neither CHECKPOINT nor --model
