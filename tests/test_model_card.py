"""The model card beside the shipped network describes that file."""

import hashlib
import re
from importlib.resources import files


def test_the_card_names_the_shipped_file_by_its_sha256() -> None:
    models = files("branchfilter") / "models"
    card = (models / "MODEL_CARD.md").read_text(encoding="utf-8")
    shipped = hashlib.sha256((models / "branchseg.onnx").read_bytes()).hexdigest()
    assert re.findall(r"sha256 `([0-9a-f]{64})`", card) == [shipped]
