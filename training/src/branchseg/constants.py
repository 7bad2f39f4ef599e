"""Constants shared by training, export and evaluation.

``MEAN`` and ``STD`` are the ImageNet statistics on the 0..1 scale, RGB order, the normalization
every model here is trained with and the values written into the ONNX metadata
(docs/model-format.md). ``CLASS_NAMES`` index 0 is background.
"""

from __future__ import annotations

MEAN: tuple[float, float, float] = (0.485, 0.456, 0.406)
STD: tuple[float, float, float] = (0.229, 0.224, 0.225)
CLASS_NAMES: tuple[str, ...] = ("background", "branch")
#: the label that neither the segmentation loss nor the boundary loss sees
IGNORE_INDEX: int = 255
