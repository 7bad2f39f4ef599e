"""Bad input gets a clear exception of the type the spec names, and the input is never modified."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import branchfilter
from branchfilter import FilterParams, reference

GOOD = np.zeros((8, 8), np.uint8)
FUNCTIONS = {
    "filter_mask": branchfilter.filter_mask,
    "skeletonize": branchfilter.skeletonize,
    "thin": branchfilter.thin,
    "reference.filter_mask": reference.filter_mask,
    "reference.skeletonize": reference.skeletonize,
    "reference.thin": reference.thin,
}

BAD_MASKS = [
    # (description, value, exception, words the message must contain)
    ("None", None, TypeError, ["None"]),
    ("object dtype", np.array([[object(), 1]], dtype=object), TypeError, ["dtype", "object"]),
    ("complex dtype", np.ones((3, 3), np.complex64), TypeError, ["dtype", "complex64"]),
    ("string dtype", np.array([["a", "b"]]), TypeError, ["dtype", "<U1"]),
    ("a string", "mask.png", TypeError, ["dtype"]),
    ("datetime dtype", np.zeros((2, 2), "datetime64[s]"), TypeError, ["dtype"]),
    ("extended float", np.zeros((2, 2), np.longdouble), TypeError, ["dtype"]),
    ("0-D", np.uint8(1), ValueError, ["2-D", "0-D"]),
    ("1-D", np.ones(5, bool), ValueError, ["2-D", "(5,)"]),
    ("3-D", np.ones((4, 4, 3), np.uint8), ValueError, ["2-D", "(4, 4, 3)"]),
    ("4-D", np.ones((1, 2, 2, 1), np.uint8), ValueError, ["2-D"]),
    ("no rows", np.zeros((0, 5), bool), ValueError, ["(0, 5)"]),
    ("no columns", np.zeros((5, 0), np.float32), ValueError, ["(5, 0)"]),
    ("NaN", np.array([[0.0, np.nan], [1.0, 0.0]]), ValueError, ["NaN"]),
    ("infinity", np.array([[0, np.inf]], np.float32), ValueError, ["infinity"]),
    ("negative infinity", np.array([[0, -np.inf]], np.float16), ValueError, ["infinity"]),
    ("ragged list", [[1, 0], [1]], ValueError, ["2-D"]),
]


@pytest.mark.parametrize("function", sorted(FUNCTIONS))
@pytest.mark.parametrize("case", BAD_MASKS, ids=[c[0] for c in BAD_MASKS])
def test_bad_masks_raise_clear_errors(function: str, case: tuple) -> None:
    _, value, error, words = case
    with pytest.raises(error) as info:
        FUNCTIONS[function](value)
    assert isinstance(info.value, branchfilter.BranchfilterError)
    for word in words:
        assert word in str(info.value), f"{word!r} not in {info.value!r}"


BAD_PARAMS = [
    ({"min_area": True}, TypeError, ["min_area", "integer", "bool"]),
    ({"min_area": 1.0}, TypeError, ["min_area", "float"]),
    ({"junction_box": "30"}, TypeError, ["junction_box", "str"]),
    ({"overlap_radius": None}, TypeError, ["overlap_radius"]),
    ({"junction_threshold": np.float32(13)}, TypeError, ["junction_threshold"]),
    ({"min_areas": 10}, TypeError, ["min_areas"]),
    ({"min_area": -1}, ValueError, ["min_area", "-1"]),
    ({"min_area": 2**31}, ValueError, ["min_area", "2147483648"]),
    ({"junction_threshold": 8}, ValueError, ["junction_threshold", "9..18", "8"]),
    ({"junction_threshold": 19}, ValueError, ["junction_threshold", "19"]),
    ({"overlap_min_runs": 0}, ValueError, ["overlap_min_runs", "0"]),
    ({"overlap_radius": -5}, ValueError, ["overlap_radius"]),
    ({"junction_box": 0}, ValueError, ["junction_box", "0"]),
    ({"min_spur_area": np.int64(-2)}, ValueError, ["min_spur_area", "-2"]),
    # Medial clearance (docs/clearance.md).
    ({"overlap_rule": "paper"}, ValueError, ["overlap_rule", "columns", "clearance", "paper"]),
    ({"overlap_rule": 1}, TypeError, ["overlap_rule", "str", "int"]),
    ({"overlap_rule": None}, TypeError, ["overlap_rule"]),
    ({"junction_source": "J_p"}, ValueError, ["junction_source", "skeleton", "pruned"]),
    (
        {"junction_source": "pruned", "overlap_rule": "columns"},
        ValueError,
        ["junction_source", "overlap_rule", "clearance"],
    ),
    ({"preset": "fast"}, ValueError, ["preset", "default", "paper", "fast"]),
    ({"preset": 1}, TypeError, ["preset", "str", "int"]),
    ({"clearance": -1}, ValueError, ["clearance", "0..65535", "-1"]),
    ({"clearance": 65536}, ValueError, ["clearance", "65536"]),
    ({"clearance": 3.0}, TypeError, ["clearance", "float"]),
    ({"clearance_spur_length": -2}, ValueError, ["clearance_spur_length", "-2"]),
    ({"clearance_spur_length": True}, TypeError, ["clearance_spur_length", "bool"]),
]


@pytest.mark.parametrize(
    "function", [branchfilter.filter_mask, reference.filter_mask, FilterParams]
)
@pytest.mark.parametrize("case", BAD_PARAMS, ids=[str(c[0]) for c in BAD_PARAMS])
def test_bad_parameters_raise_clear_errors(function, case: tuple) -> None:
    params, error, words = case
    with pytest.raises(error) as info:
        if function is FilterParams:
            FilterParams.from_preset(**params)
        else:
            function(GOOD, **params)
    assert isinstance(info.value, branchfilter.BranchfilterError)
    for word in words:
        assert word in str(info.value), f"{word!r} not in {info.value!r}"


def test_numpy_integers_and_extreme_valid_values_are_accepted() -> None:
    p = FilterParams(min_area=np.int16(3), junction_box=np.uint64(2**31 - 1), junction_threshold=18)
    assert p.min_area == 3 and type(p.min_area) is int
    mask = np.zeros((20, 20), np.uint8)
    mask[5:15, 5:15] = 1
    r = branchfilter.filter_mask(mask, **p.as_dict())
    assert r.params == p
    assert r.stats == reference.filter_mask(mask, **p.as_dict()).stats


def test_parameters_are_keyword_only() -> None:
    with pytest.raises(TypeError):
        FilterParams(150)  # type: ignore[misc]


@pytest.mark.parametrize(
    "call, error, words",
    [
        (lambda: branchfilter.skeletonize(GOOD, method="lee"), ValueError, ["lee", "zhang"]),
        (lambda: branchfilter.skeletonize(GOOD, method="ZHANG"), ValueError, ["ZHANG"]),
        (lambda: reference.skeletonize(GOOD, method="lee"), ValueError, ["lee"]),
        (lambda: branchfilter.thin(GOOD, method="zhang"), ValueError, ["zhang", "guo-hall"]),
        (lambda: branchfilter.thin(GOOD, 0), ValueError, ["max_num_iter", "0"]),
        (lambda: branchfilter.thin(GOOD, -3), ValueError, ["max_num_iter", "-3"]),
        (lambda: reference.thin(GOOD, 0), ValueError, ["max_num_iter"]),
        (lambda: branchfilter.thin(GOOD, 2.5), TypeError, ["max_num_iter"]),
        (lambda: branchfilter.thin(GOOD, True), TypeError, ["max_num_iter"]),
        (lambda: branchfilter.filter_mask(GOOD, threads=0), ValueError, ["threads"]),
        (lambda: branchfilter.skeletonize(GOOD, threads="2"), TypeError, ["threads"]),
    ],
)
def test_bad_options_raise_clear_errors(call, error, words) -> None:
    with pytest.raises(error) as info:
        call()
    assert isinstance(info.value, branchfilter.BranchfilterError)
    for word in words:
        assert word in str(info.value)


def test_errors_share_a_base_and_keep_the_builtin_classes() -> None:
    assert issubclass(branchfilter.BranchfilterValueError, ValueError)
    assert issubclass(branchfilter.BranchfilterTypeError, TypeError)
    assert issubclass(branchfilter.ModelError, branchfilter.BranchfilterValueError)
    # Errors raised inside the Rust core come as the same class.
    from branchfilter import _core

    with pytest.raises(branchfilter.BranchfilterValueError, match="overlap_rule"):
        _core.filter_mask(np.zeros((4, 4), np.uint8), overlap_rule="x")


def test_huge_iteration_limits_mean_until_done() -> None:
    mask = np.ones((9, 9), bool)
    assert np.array_equal(branchfilter.thin(mask, 10**12), branchfilter.thin(mask))


def test_inputs_are_never_modified() -> None:
    rng = np.random.default_rng(3)
    for dtype in (bool, np.uint8, np.int32, np.float64):
        mask = (rng.random((40, 50)) < 0.6).astype(dtype)
        before = mask.copy()
        branchfilter.filter_mask(mask, min_area=0)
        branchfilter.skeletonize(mask)
        branchfilter.thin(mask)
        reference.filter_mask(mask, min_area=0)
        assert np.array_equal(mask, before)


def test_read_only_inputs_are_fine() -> None:
    mask = np.ones((30, 30), bool)
    mask.setflags(write=False)
    assert branchfilter.skeletonize(mask).any()
    broadcast = np.broadcast_to(np.ones(30, bool), (20, 30))
    assert np.array_equal(branchfilter.skeletonize(broadcast), reference.skeletonize(broadcast))


def test_reference_without_scikit_image_explains_how_to_install_it() -> None:
    code = (
        "import sys; sys.modules['skimage'] = None\n"
        "try:\n    import branchfilter.reference\n"
        "except ImportError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "scikit-image" in out.stdout and "branchfilter[reference]" in out.stdout


def test_medial_clearance_never_modifies_its_input() -> None:
    rng = np.random.default_rng(5)
    mask = (rng.random((40, 50)) < 0.7).astype(np.float32)
    before = mask.copy()
    for function in (branchfilter.filter_mask, reference.filter_mask):
        function(mask, min_area=0, overlap_rule="clearance", junction_source="pruned")
    assert np.array_equal(mask, before)
