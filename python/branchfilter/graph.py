"""Branch segments as data: the branch graph of a skeleton, compatible with skan 0.13.

:func:`branch_graph` finds the same branches as ``skan.summarize(skan.Skeleton(skeleton),
separator="_")`` (skan 0.13.1) and adds each branch's direction, and with a mask its width,
with a refined skeleton its stability. ``docs/graph.md`` is the contract.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _core
from ._validation import as_mask, check_threads
from .errors import BranchfilterValueError

__all__ = ["BRANCH_TYPES", "COLUMNS", "BranchGraph", "branch_graph"]

#: Columns every table has, in skan's order, then the direction of the src → dst chord.
COLUMNS = (
    "skeleton_id",
    "node_id_src",
    "node_id_dst",
    "branch_distance",
    "branch_type",
    "image_coord_src_0",
    "image_coord_src_1",
    "image_coord_dst_0",
    "image_coord_dst_1",
    "euclidean_distance",
    "angle",
)
#: Columns added by ``mask=`` and ``stable=``.
WIDTH_COLUMNS = ("width_mean", "width_min", "width_max")
STABLE_COLUMNS = ("stable_fraction",)
#: ``branch_type`` values, as skan numbers them.
BRANCH_TYPES = {
    0: "endpoint-endpoint",
    1: "junction-endpoint",
    2: "junction-junction",
    3: "cycle",
}


@dataclass(frozen=True, eq=False)
class BranchGraph:
    """The branches of a skeleton: a table with one row per branch, and their pixel paths.

    Attributes
    ----------
    table : dict of str to ndarray
        1-D arrays of equal length, one entry per branch: ``skeleton_id``, ``node_id_src``,
        ``node_id_dst`` (int64; a node id is the pixel's index in raster order among the
        skeleton's pixels), ``branch_distance`` (px, steps of 1 and √2), ``branch_type``
        (int64, :data:`BRANCH_TYPES`), ``image_coord_src_0``/``_1`` and
        ``image_coord_dst_0``/``_1`` (row and column, int64), ``euclidean_distance`` (px),
        ``angle`` (degrees in [0, 180) of the chord src → dst: 0 along a row, 90 along a
        column; NaN for a cycle); with ``mask``, ``width_mean``, ``width_min`` and
        ``width_max`` (px); with ``stable``, ``stable_fraction``.
    shape : tuple of int
        The skeleton's ``(rows, cols)``.
    """

    table: dict[str, NDArray[Any]]
    shape: tuple[int, int]
    _offsets: NDArray[np.int64] = field(repr=False)
    _pixels: NDArray[np.uint32] = field(repr=False)

    def __len__(self) -> int:
        return int(self.table["skeleton_id"].shape[0])

    @cached_property
    def paths(self) -> list[NDArray[np.int64]]:
        """Each branch's pixels from src to dst, as ``(k, 2)`` int64 ``(row, col)`` arrays.

        A cycle's path ends on the pixel it starts from. Computed on first access.
        """
        if len(self) == 0:
            return []
        rows, cols = np.divmod(self._pixels.astype(np.int64), self.shape[1])
        coords = np.stack([rows, cols], axis=1)
        return np.split(coords, self._offsets[1:-1])

    def to_pandas(self) -> Any:
        """The table as a ``pandas.DataFrame`` (needs pandas)."""
        pd = _optional("pandas", "to_pandas")
        return pd.DataFrame(self.table)

    def to_networkx(self) -> Any:
        """The graph as a ``networkx.MultiGraph`` (needs networkx).

        Nodes are the branch end pixels' node ids, with ``coord`` = ``(row, col)`` and
        ``skeleton_id``; every branch is an edge (a cycle a self-loop) keyed by its row number,
        carrying the row's columns and its ``path``.
        """
        nx = _optional("networkx", "to_networkx")
        graph = nx.MultiGraph(shape=self.shape)
        rows = self._rows()
        for i, (row, path) in enumerate(zip(rows, self.paths, strict=True)):
            for end in ("src", "dst"):
                coord = (row[f"image_coord_{end}_0"], row[f"image_coord_{end}_1"])
                graph.add_node(row[f"node_id_{end}"], coord=coord, skeleton_id=row["skeleton_id"])
            graph.add_edge(row["node_id_src"], row["node_id_dst"], key=i, path=path, **row)
        return graph

    def to_json(self) -> dict[str, Any]:
        """A GeoJSON-like ``FeatureCollection`` of LineStrings in pixel coordinates.

        Each feature's coordinates are ``[x, y]`` = ``[column, row]`` from src to dst; its
        ``properties`` are the row's columns (NaN becomes None), its ``id`` the row number.
        ``json.dumps`` writes the result as it is.
        """
        features = []
        for i, (row, path) in enumerate(zip(self._rows(), self.paths, strict=True)):
            features.append(
                {
                    "type": "Feature",
                    "id": i,
                    "geometry": {"type": "LineString", "coordinates": path[:, ::-1].tolist()},
                    "properties": {
                        k: None if isinstance(v, float) and math.isnan(v) else v
                        for k, v in row.items()
                    },
                }
            )
        return {
            "type": "FeatureCollection",
            "shape": list(self.shape),
            "features": features,
        }

    def _rows(self) -> list[dict[str, int | float]]:
        columns = {name: values.tolist() for name, values in self.table.items()}
        return [
            dict(zip(columns, values, strict=True))
            for values in zip(*columns.values(), strict=True)
        ]


def _optional(package: str, method: str) -> Any:
    try:
        return __import__(package)
    except ImportError as exc:
        raise ImportError(f"BranchGraph.{method}() needs {package}: pip install {package}") from exc


def branch_graph(
    skeleton: ArrayLike,
    *,
    mask: ArrayLike | None = None,
    stable: ArrayLike | None = None,
    threads: int | None = None,
) -> BranchGraph:
    """The branch graph of a 2-D skeleton, with the branches skan 0.13.1 finds.

    Parameters
    ----------
    skeleton : array_like, shape (H, W)
        Any non-zero value is a skeleton pixel; 8-connected. Input rules as
        :func:`branchfilter.filter_mask`.
    mask : array_like, shape (H, W), optional
        The foreground the skeleton came from: adds ``width_mean``, ``width_min`` and
        ``width_max``, in px, over each branch's pixels. A pixel's width is ``2·d − 1``, ``d``
        its exact Euclidean distance to the nearest background pixel of ``mask`` (as
        ``scipy.ndimage.distance_transform_edt``), so a 1-px line has width 1.
    stable : array_like, shape (H, W), optional
        A refined skeleton: adds ``stable_fraction``, the share of each branch's pixels set in it.
    threads : int, optional
        Accepted (and checked) as by :func:`branchfilter.filter_mask`; the graph is one pass
        and runs on the calling thread, without the GIL.

    Returns
    -------
    BranchGraph

    Raises
    ------
    TypeError
        A wrong type or dtype.
    ValueError
        An array that is not 2-D or has an empty axis, NaN or infinity, or a ``mask`` or
        ``stable`` of another shape than ``skeleton``.

    Examples
    --------
    >>> import numpy as np
    >>> from branchfilter import branch_graph
    >>> fork = np.zeros((5, 5), bool)
    >>> fork[2:, 2] = fork[0, 0] = fork[1, 1] = fork[0, 4] = fork[1, 3] = True
    >>> g = branch_graph(fork)
    >>> len(g), sorted(g.table["branch_type"].tolist())
    (3, [1, 1, 1])
    >>> g.to_json()["features"][0]["geometry"]["coordinates"]
    [[0, 0], [1, 1], [2, 2]]
    """
    return graph_of_layers(skeleton, mask, stable, threads, None)


def graph_of_layers(
    skeleton: ArrayLike,
    mask: ArrayLike | None,
    stable: ArrayLike | None,
    threads: int | None,
    squared: NDArray[np.uint32] | None,
) -> BranchGraph:
    """:func:`branch_graph`, with the widths from ``squared`` where given.

    ``squared`` is the squared distance from each skeleton pixel, in raster order, to the
    background of ``mask`` (a filter result's, ``docs/graph.md``): the widths are then ``mask``'s
    without a distance search. A length other than the skeleton's pixel count raises a
    ValueError.
    """
    skeleton_u8 = as_mask(skeleton, "skeleton")
    extras = {}
    for name, image in (("mask", mask), ("stable", stable)):
        if image is None:
            continue
        array = as_mask(image, name)
        if array.shape != skeleton_u8.shape:
            raise BranchfilterValueError(
                f"{name} must have the skeleton's shape {skeleton_u8.shape}, got {array.shape}"
            )
        extras[name] = array
    check_threads(threads)
    if squared is None:
        out = _core.branch_graph(skeleton_u8, extras.get("mask"), extras.get("stable"))
    else:
        out = _core.branch_graph(skeleton_u8, None, extras.get("stable"), squared)
    offsets, pixels = out.pop("path_offsets"), out.pop("path_pixels")
    names: tuple[str, ...] = COLUMNS
    if mask is not None or squared is not None:
        names += WIDTH_COLUMNS
    if stable is not None:
        names += STABLE_COLUMNS
    rows, cols = skeleton_u8.shape
    return BranchGraph({n: out[n] for n in names}, (rows, cols), offsets, pixels)
