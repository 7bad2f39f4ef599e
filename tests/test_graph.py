"""branchfilter.branch_graph against skan 0.13.1 and scipy's exact distance transform."""

from __future__ import annotations

import json
import sys
import warnings

import cv2
import numpy as np
import pytest
import skan
from hypothesis import given
from hypothesis import strategies as st
from scipy import ndimage as ndi

import branchfilter as bf
from branchfilter import synthetic
from branchfilter.errors import BranchfilterTypeError, BranchfilterValueError
from branchfilter.graph import COLUMNS, STABLE_COLUMNS, WIDTH_COLUMNS, graph_of_layers

from strategies import branch_masks, thick_and_thin_masks, width_params

#: The columns compared with skan's summary, which has them under the same names.
SKAN_COLUMNS = (
    "skeleton_id",
    "node_id_src",
    "node_id_dst",
    "branch_type",
    "image_coord_src_0",
    "image_coord_src_1",
    "image_coord_dst_0",
    "image_coord_dst_1",
)


def skan_summary(skeleton: np.ndarray) -> dict[str, np.ndarray] | None:
    """skan's table, or None where skan raises: it sizes its path buffers for at least one
    branch, and for at most one cycle per four edges, so a skeleton with no branch, or whose
    only branches are 3-pixel cycles, overflows them."""
    try:
        with warnings.catch_warnings():
            # skan 0.13.1 calls DataFrame.rename(inplace=True), which pandas 3.1 deprecates.
            warnings.filterwarnings("ignore", "The inplace keyword", category=DeprecationWarning)
            frame = skan.summarize(skan.Skeleton(skeleton.astype(bool)), separator="_")
    except ValueError as exc:
        assert "index pointer size" in str(exc)
        return None
    return {name: frame[name].to_numpy() for name in frame.columns}


def rows(table: dict[str, np.ndarray], order: np.ndarray) -> list[tuple[int, ...]]:
    return [tuple(int(table[c][i]) for c in SKAN_COLUMNS) for i in order]


def assert_matches_skan(skeleton: np.ndarray) -> bf.BranchGraph:
    graph = bf.branch_graph(skeleton)
    ours = graph.table
    theirs = skan_summary(skeleton)
    if theirs is None:
        assert all(len(path) == 4 for path in graph.paths)
        assert (graph.table["branch_type"] == 3).all()
        np.testing.assert_allclose(graph.table["branch_distance"], 2 + np.sqrt(2), atol=1e-15)
        return graph
    assert len(graph) == len(theirs["node_id_src"])
    # Row order may differ: compare the rows sorted by (src, dst, distance).
    key = ("branch_distance", "node_id_dst", "node_id_src")
    ours_order = np.lexsort([ours[k] for k in key])
    theirs_order = np.lexsort([theirs[k] for k in key])
    assert rows(ours, ours_order) == rows(theirs, theirs_order)
    np.testing.assert_allclose(
        ours["branch_distance"][ours_order],
        theirs["branch_distance"][theirs_order],
        rtol=0,
        atol=1e-9,
    )
    np.testing.assert_array_equal(
        ours["euclidean_distance"][ours_order], theirs["euclidean_distance"][theirs_order]
    )
    return graph


@st.composite
def junction_skeletons(draw: st.DrawFn) -> np.ndarray:
    """Small skeletons built from what makes junction clusters and other special cases:
    2x2 blocks, plus shapes, T's (their cluster edges tie between 1 and √2), diagonal and
    straight lines, rings, isolated pixels and sparse noise."""
    h, w = draw(st.integers(1, 40)), draw(st.integers(1, 40))
    canvas = np.zeros((h, w), np.uint8)
    r, c = st.integers(-2, h + 1), st.integers(-2, w + 1)
    for _ in range(draw(st.integers(1, 8))):
        y, x = draw(r), draw(c)
        kind = draw(st.sampled_from(["block", "plus", "T", "line", "ring", "pixel", "x"]))
        if kind == "block":
            cv2.rectangle(canvas, (x, y), (x + draw(st.integers(1, 2)), y + 1), 1, -1)
        elif kind == "plus":
            arm = draw(st.integers(1, 5))
            cv2.line(canvas, (x - arm, y), (x + arm, y), 1)
            cv2.line(canvas, (x, y - arm), (x, y + arm), 1)
        elif kind == "T":
            arm, stem = draw(st.integers(1, 5)), draw(st.integers(1, 5))
            dy, dx = draw(st.sampled_from([(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1)]))
            cv2.line(canvas, (x - arm * (1 - abs(dx)), y - arm * abs(dx)), (x + arm, y), 1)
            cv2.line(canvas, (x, y), (x + stem * dx, y + stem * dy), 1)
        elif kind == "line":
            cv2.line(canvas, (x, y), (draw(c), draw(r)), 1)
        elif kind == "ring":
            cv2.circle(canvas, (x, y), draw(st.integers(1, 8)), 1)
        elif kind == "x":
            arm = draw(st.integers(1, 5))
            cv2.line(canvas, (x - arm, y - arm), (x + arm, y + arm), 1)
            cv2.line(canvas, (x - arm, y + arm), (x + arm, y - arm), 1)
        elif 0 <= y < h and 0 <= x < w:
            canvas[y, x] = 1
    if draw(st.booleans()):
        seed = draw(st.integers(0, 2**32 - 1))
        density = draw(st.sampled_from([0.02, 0.1, 0.4]))
        canvas |= (np.random.default_rng(seed).random((h, w)) < density).astype(np.uint8)
    return canvas.astype(bool)


@given(junction_skeletons())
def test_junction_clusters_cycles_and_isolated_pixels_match_skan(skeleton: np.ndarray) -> None:
    assert_matches_skan(skeleton)


@given(branch_masks(max_side=96))
def test_skeletons_of_branch_masks_match_skan(mask: np.ndarray) -> None:
    assert_matches_skan(bf.skeletonize(mask))


def test_table5_skeletons_match_skan() -> None:
    for row in range(5):
        mask = synthetic.table5_scene(row)
        graph = assert_matches_skan(bf.skeletonize(mask))
        assert len(graph) > 0


def test_the_filter_skeleton_of_a_table5_scene_matches_skan() -> None:
    result = bf.filter_mask(synthetic.table5_scene(2))
    assert_matches_skan(result.layer("skeleton"))


def expected_widths(graph: bf.BranchGraph, mask: np.ndarray) -> dict[str, list[float]]:
    width = 2 * ndi.distance_transform_edt(mask) - 1
    out: dict[str, list[float]] = {"width_mean": [], "width_min": [], "width_max": []}
    for path, kind in zip(graph.paths, graph.table["branch_type"], strict=True):
        distinct = path[:-1] if (path[0] == path[-1]).all() else path
        values = width[distinct[:, 0], distinct[:, 1]]
        out["width_mean"].append(float(values.mean()))
        out["width_min"].append(float(values.min()))
        out["width_max"].append(float(values.max()))
        assert (kind == 3) == bool((path[0] == path[-1]).all())
    return out


@given(branch_masks(max_side=96))
def test_widths_match_scipys_distance_transform(mask: np.ndarray) -> None:
    skeleton = bf.skeletonize(mask)
    stable = bf.filter_mask(mask).skeleton_refined
    graph = bf.branch_graph(skeleton, mask=mask, stable=stable)
    for name, values in expected_widths(graph, mask).items():
        np.testing.assert_allclose(graph.table[name], values, rtol=1e-12, atol=1e-12)
    for path, fraction in zip(graph.paths, graph.table["stable_fraction"], strict=True):
        distinct = path[:-1] if (path[0] == path[-1]).all() else path
        assert fraction == stable[distinct[:, 0], distinct[:, 1]].mean()


@given(junction_skeletons(), st.sampled_from(["zeros", "ones", "random"]))
def test_widths_of_any_mask(skeleton: np.ndarray, kind: str) -> None:
    # Masks without background (scipy then measures to the pixel (-1, 0)) and masks that do
    # not cover the skeleton (width -1 there) follow scipy too.
    h, w = skeleton.shape
    mask = {
        "zeros": np.zeros((h, w), bool),
        "ones": np.ones((h, w), bool),
        "random": np.random.default_rng(h * 97 + w).random((h, w)) < 0.8,
    }[kind]
    graph = bf.branch_graph(skeleton, mask=mask)
    for name, values in expected_widths(graph, mask).items():
        np.testing.assert_allclose(graph.table[name], values, rtol=1e-12, atol=1e-12)


def test_columns_angles_and_paths() -> None:
    skeleton = np.zeros((9, 9), bool)
    skeleton[4, 1:8] = True  # a row: angle 0
    skeleton[0, 0] = skeleton[1, 1] = skeleton[2, 2] = True  # down-right diagonal, cut off
    graph = bf.branch_graph(skeleton, mask=skeleton, stable=skeleton)
    assert tuple(graph.table) == COLUMNS + WIDTH_COLUMNS + STABLE_COLUMNS
    assert {len(v) for v in graph.table.values()} == {2}
    by_src = dict(zip(graph.table["node_id_src"].tolist(), graph.table["angle"], strict=True))
    assert by_src == {0: 135.0, 3: 0.0}
    assert graph.table["width_mean"].tolist() == [1.0, 1.0]
    assert [p.tolist() for p in graph.paths] == [
        [[0, 0], [1, 1], [2, 2]],
        [[4, c] for c in range(1, 8)],
    ]
    vertical = np.zeros((5, 3), bool)
    vertical[:, 1] = True
    assert bf.branch_graph(vertical).table["angle"].tolist() == [90.0]


def test_empty_skeleton_gives_an_empty_table_with_every_column() -> None:
    isolated = np.zeros((6, 7), bool)
    isolated[1, 1] = isolated[4, 5] = True  # isolated pixels give no branch
    for skeleton in (np.zeros((6, 7), bool), isolated):
        empty = np.zeros_like(skeleton)
        graph = bf.branch_graph(skeleton, mask=empty, stable=empty)
        assert tuple(graph.table) == COLUMNS + WIDTH_COLUMNS + STABLE_COLUMNS
        assert all(v.shape == (0,) for v in graph.table.values())
        assert graph.paths == []
        assert graph.to_json()["features"] == []


def test_dtypes_match_skan() -> None:
    skeleton = np.eye(5, dtype=bool)
    graph = bf.branch_graph(skeleton)
    for name in SKAN_COLUMNS:
        assert graph.table[name].dtype == np.int64, name
    for name in ("branch_distance", "euclidean_distance", "angle"):
        assert graph.table[name].dtype == np.float64, name


@pytest.mark.parametrize(
    ("skeleton", "kwargs", "error"),
    [
        (np.zeros((3, 3, 3), bool), {}, BranchfilterValueError),
        (np.zeros(5, bool), {}, BranchfilterValueError),
        (np.zeros((0, 4), bool), {}, BranchfilterValueError),
        (np.zeros((3, 3), complex), {}, BranchfilterTypeError),
        (np.array([["a"]]), {}, BranchfilterTypeError),
        (None, {}, BranchfilterTypeError),
        (np.zeros((3, 3), bool), {"mask": np.zeros((3, 4), bool)}, BranchfilterValueError),
        (np.zeros((3, 3), bool), {"stable": np.zeros((4, 3), bool)}, BranchfilterValueError),
        (np.zeros((3, 3), bool), {"mask": np.zeros((3, 3), object)}, BranchfilterTypeError),
        (np.zeros((3, 3), bool), {"threads": 0}, BranchfilterValueError),
        (np.zeros((3, 3), bool), {"threads": "2"}, BranchfilterTypeError),
    ],
)
def test_bad_input_is_a_clear_error(
    skeleton: object, kwargs: dict[str, object], error: type[Exception]
) -> None:
    with pytest.raises(error):
        bf.branch_graph(skeleton, **kwargs)  # type: ignore[arg-type]


def test_any_layout_and_dtype_give_the_same_graph() -> None:
    skeleton = bf.skeletonize(synthetic.branch_scene(64, 80, 3, 0.2, seed=4))
    reference = bf.branch_graph(skeleton).table
    for variant in (skeleton.astype(np.float32), np.asfortranarray(skeleton), skeleton * 7):
        table = bf.branch_graph(variant, threads=1).table
        assert all(np.array_equal(table[k], reference[k], equal_nan=True) for k in reference)


def test_exports() -> None:
    skeleton = bf.skeletonize(synthetic.branch_scene(64, 80, 3, 0.2, seed=4))
    ring = np.zeros((9, 9), bool)
    cv2.circle(ring.view(np.uint8), (4, 4), 3, 1)
    skeleton[:9, :9] |= ring  # a cycle, whose angle is NaN
    graph = bf.branch_graph(skeleton, mask=skeleton)
    doc = json.loads(json.dumps(graph.to_json(), allow_nan=False))
    assert doc["type"] == "FeatureCollection" and doc["shape"] == [64, 80]
    assert len(doc["features"]) == len(graph)
    for feature, path in zip(doc["features"], graph.paths, strict=True):
        assert feature["geometry"]["type"] == "LineString"
        assert feature["geometry"]["coordinates"] == path[:, ::-1].tolist()
        props = feature["properties"]
        assert props["image_coord_src_1"] == path[0][1]
        assert (props["angle"] is None) == (props["branch_type"] == 3)
    assert any(f["properties"]["branch_type"] == 3 for f in doc["features"])

    frame = graph.to_pandas()
    assert list(frame.columns) == list(graph.table) and len(frame) == len(graph)

    nx_graph = graph.to_networkx()
    assert nx_graph.number_of_edges() == len(graph)
    src = int(graph.table["node_id_src"][0])
    assert nx_graph.nodes[src]["coord"] == tuple(graph.paths[0][0].tolist())


@pytest.mark.parametrize(
    ("package", "method"), [("pandas", "to_pandas"), ("networkx", "to_networkx")]
)
def test_optional_exports_name_their_package(
    monkeypatch: pytest.MonkeyPatch, package: str, method: str
) -> None:
    monkeypatch.setitem(sys.modules, package, None)
    graph = bf.branch_graph(np.eye(4, dtype=bool))
    with pytest.raises(ImportError, match=f"pip install {package}"):
        getattr(graph, method)()


def assert_same_tables(a: bf.BranchGraph, b: bf.BranchGraph) -> None:
    assert tuple(a.table) == tuple(b.table)
    assert all(np.array_equal(a.table[k], b.table[k], equal_nan=True) for k in a.table)


def test_filter_results_give_the_graph_of_their_layers() -> None:
    mask = synthetic.branch_scene(180, 240, 4, 0.2, seed=3)
    result = bf.filter_mask(mask)
    graph = result.branches()
    expected = bf.branch_graph(
        result.layer("skeleton"),
        mask=result.layer("mask_clean"),
        stable=result.layer("skeleton_refined"),
    )
    assert_same_tables(graph, expected)
    assert ((graph.table["stable_fraction"] >= 0) & (graph.table["stable_fraction"] <= 1)).all()
    lean = bf.Filter(layers=["mask_filtered", "branches"])(mask)
    assert lean.junctions is None and lean.overlap_buffer is None
    assert_same_tables(lean.branches(threads=1), graph)
    with pytest.raises(BranchfilterValueError, match="branches"):
        bf.Filter(layers=["mask_filtered"])(mask).branches()
    with pytest.raises(BranchfilterValueError, match="branches"):
        bf.Filter(layers=["branch"])


@given(st.one_of(branch_masks(max_side=96), thick_and_thin_masks(max_side=96)), width_params())
def test_filter_results_reuse_their_distances_for_exact_widths(
    mask: np.ndarray, params: dict[str, int | str]
) -> None:
    # Under medial clearance the result hands its skeleton pixels' squared distances to the
    # graph (spur pruning and hole filling included); the widths must stay scipy's.
    result = bf.filter_mask(mask, **params)
    # None only where k is +inf: a mask without background.
    assert (result._skeleton_squared is None) == bool(result.layer("mask_clean").all())
    graph = result.branches()
    assert_same_tables(
        graph,
        bf.branch_graph(
            result.layer("skeleton"),
            mask=result.layer("mask_clean"),
            stable=result.layer("skeleton_refined"),
        ),
    )
    for name, values in expected_widths(graph, result.layer("mask_clean")).items():
        np.testing.assert_allclose(graph.table[name], values, rtol=1e-12, atol=1e-12)


def test_filter_results_hand_back_distances_only_for_the_graph() -> None:
    mask = synthetic.branch_scene(120, 160, 3, 0.2, seed=1)
    assert bf.filter_mask(mask)._skeleton_squared is not None
    assert bf.Filter(layers=["branches"])(mask)._skeleton_squared is not None
    assert bf.Filter(layers=["skeleton", "mask_clean"])(mask)._skeleton_squared is None
    assert bf.filter_mask(mask, preset="paper")._skeleton_squared is None
    paper = bf.filter_mask(mask, preset="paper")
    assert_same_tables(
        paper.branches(),
        bf.branch_graph(paper.skeleton, mask=paper.mask_clean, stable=paper.skeleton_refined),
    )
    result = bf.filter_mask(mask)
    squared = result._skeleton_squared
    assert squared is not None
    with pytest.raises(BranchfilterValueError, match="one entry per skeleton pixel"):
        graph_of_layers(result.skeleton, result.mask_clean, None, None, squared[1:])


def test_solid_blocks_are_one_big_junction_cluster() -> None:
    # Every pixel a junction: the spanning tree covers the whole block.
    assert_matches_skan(np.ones((30, 41), bool))
    graph = bf.branch_graph(np.ones((300, 400), bool), mask=np.ones((300, 400), bool))
    assert len(graph) > 0 and graph.table["width_min"].min() >= 1
