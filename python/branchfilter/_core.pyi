"""Type stubs of the compiled Rust core (checked against it by ``mypy.stubtest``)."""

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "THREADS_ENV",
    "__version__",
    "branch_graph",
    "branch_scene",
    "default_threads",
    "filter_mask",
    "skeletonize",
    "text_scene",
    "thin",
    "vessel_scene",
]

__version__: str
THREADS_ENV: str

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
    min_area: int,
    junction_threshold: int,
    overlap_min_runs: int,
    overlap_radius: int,
    junction_box: int,
    min_spur_area: int,
    *,
    overlap_rule: str = "clearance",
    clearance: int = 30,
    clearance_spur_length: int = 20,
    junction_source: str = "pruned",
    max_hole_area: int = 0,
    clearance_width_percent: int = 0,
    junction_width_percent: int = 0,
    spur_width_percent: int = 0,
    layers: list[str] | None = None,
    threads: int | None = None,
    stable_hint: NDArray[np.uint8] | None = None,
    hint_relief: int = 0,
) -> tuple[dict[str, NDArray[Any]], dict[str, int | float], dict[str, float]]: ...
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
) -> dict[str, NDArray[Any]]: ...
