"""Type stubs of the compiled Rust core (checked against it by ``mypy.stubtest``)."""

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "BRANCH_LAYERS",
    "LAYER_NAMES",
    "PARAMS",
    "PRESETS",
    "STAT_NAMES",
    "TABLE5",
    "TABLE5_REPORTED",
    "THREADS_ENV",
    "TIMING_NAMES",
    "__version__",
    "branch_graph",
    "branch_scene",
    "default_threads",
    "filter_mask",
    "resolve_params",
    "skeletonize",
    "text_scene",
    "thin",
    "vessel_scene",
]

__version__: str
THREADS_ENV: str

# The filter's contract (``rust/src/contract.rs``); ``scripts/gen_contract.py`` turns it into
# ``branchfilter._contract``.

#: ``(name, kind, default, bounds, doc, help)`` of every filter parameter: ``kind`` is ``"int"``
#: (``bounds`` is ``(low, high)``) or ``"choice"`` (``bounds`` holds the names, the default first).
PARAMS: tuple[tuple[str, str, int | str, tuple[int, int] | tuple[str, ...], str, str], ...]
#: ``{preset: {parameter: value}}``, the values each preset sets over the defaults.
PRESETS: dict[str, dict[str, int | str]]
STAT_NAMES: tuple[str, ...]
LAYER_NAMES: tuple[str, ...]
BRANCH_LAYERS: tuple[str, ...]
TIMING_NAMES: tuple[str, ...]
#: ``(foreground share, branches)`` of the rows of the paper's Table 5.
TABLE5: tuple[tuple[float, int], ...]
TABLE5_REPORTED: tuple[float, ...]

def skeletonize(
    image: NDArray[np.uint8], method: str = "zhang", *, threads: int | None = None
) -> NDArray[np.bool_]: ...
def thin(
    image: NDArray[np.uint8],
    max_num_iter: int | None = None,
    method: str = "guo-hall",
    *,
    threads: int | None = None,
) -> NDArray[np.bool_]: ...
def filter_mask(
    mask: NDArray[np.uint8],
    *,
    layers: list[str] | None = None,
    threads: int | None = None,
    stable_hint: NDArray[np.uint8] | None = None,
    hint_relief: int = 0,
    **params: int | str,
) -> tuple[dict[str, NDArray[Any]], dict[str, int | float], dict[str, float]]: ...
def resolve_params(**params: int | str) -> dict[str, int | str]: ...
def default_threads() -> int: ...
def branch_scene(
    rows: int, cols: int, branches: int, foreground: float, seed: int = 0
) -> NDArray[np.uint8]: ...
def vessel_scene(rows: int, cols: int, seed: int = 0) -> NDArray[np.uint8]: ...
def text_scene(rows: int, cols: int, seed: int = 0) -> NDArray[np.uint8]: ...
def branch_graph(
    skeleton: NDArray[np.uint8],
    mask: NDArray[np.uint8] | None = None,
    stable: NDArray[np.uint8] | None = None,
    squared: NDArray[np.uint32] | None = None,
) -> dict[str, NDArray[Any]]: ...
