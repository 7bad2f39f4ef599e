"""The model card beside the shipped network describes that file, in the usual shape."""

import hashlib
import re
from importlib.resources import files
from pathlib import Path

import pytest

MODELS = files("branchfilter") / "models"
CARD = (MODELS / "MODEL_CARD.md").read_text(encoding="utf-8")


def test_the_card_names_the_shipped_files_by_their_sha256() -> None:
    # The FP32 model and its INT8 form (Pipeline(precision="int8")), in this order, and no other.
    shipped = [
        hashlib.sha256((MODELS / name).read_bytes()).hexdigest()
        for name in ("branchseg.onnx", "branchseg.int8.onnx")
    ]
    assert re.findall(r"sha256 `([0-9a-f]{64})`", CARD) == shipped
    models = sorted(p.name for p in Path(str(MODELS)).iterdir() if p.suffix == ".onnx")
    assert models == ["branchseg.int8.onnx", "branchseg.onnx"]


def test_the_int8_file_is_the_quantized_form_of_the_fp32_one() -> None:
    from branchfilter.pipeline import int8_model_path, read_model_info

    int8 = read_model_info(int8_model_path())
    assert int8.quantization is not None and int8.quantization["from"] == "branchseg.onnx"
    assert int8.config == read_model_info(Path(str(MODELS / "branchseg.onnx"))).config


def test_the_card_has_the_usual_sections_and_stays_short() -> None:
    sections = re.findall(r"^## (.+)$", CARD, flags=re.MULTILINE)
    assert sections == [
        "Intended use",
        "Data and licences",
        "Metrics",
        "Limitations",
        "How to reproduce",
    ]
    # It ships inside the wheel: the training lineage lives in training/LINEAGE.md instead.
    assert len(CARD.encode("utf-8")) <= 12 * 1024
    limitations = CARD.split("## Limitations", 1)[1].split("## ", 1)[0]
    assert "![" in limitations, "the limitations are shown, not only told"


def test_the_cards_links_resolve_in_the_source_tree() -> None:
    here = Path(str(MODELS))
    repository = here.parents[2]
    if not (repository / "docs").is_dir():
        pytest.skip("an installed wheel: the repository's docs/ are not beside it")
    links = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", CARD)
    assert links
    missing = [link for link in links if not (here / link).resolve().exists()]
    assert missing == []
