"""The model card beside the shipped network describes that file, in the usual shape."""

import hashlib
import re
from importlib.resources import files
from pathlib import Path

import pytest

MODELS = files("branchfilter") / "models"
CARD = (MODELS / "MODEL_CARD.md").read_text(encoding="utf-8")


def test_the_card_names_the_shipped_file_by_its_sha256() -> None:
    shipped = hashlib.sha256((MODELS / "branchseg.onnx").read_bytes()).hexdigest()
    assert re.findall(r"sha256 `([0-9a-f]{64})`", CARD) == [shipped]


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
