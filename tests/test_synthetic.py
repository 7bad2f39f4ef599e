"""The synthetic masks of the benchmarks: deterministic, at the density asked for."""

from __future__ import annotations

import numpy as np
import pytest

from branchfilter import synthetic


def test_table5_scenes_hit_their_densities() -> None:
    for row, (density, _) in enumerate(synthetic.TABLE5):
        mask = synthetic.table5_scene(row)
        assert mask.shape == (720, 1280) and mask.dtype == np.bool_
        assert abs(mask.mean() - density) < 0.005
    assert abs(synthetic.table5_scene(3, reported=True).mean() - 0.221) < 0.005


def test_scenes_are_deterministic_by_seed() -> None:
    a = synthetic.branch_scene(90, 160, 4, 0.3, seed=5)
    assert np.array_equal(a, synthetic.branch_scene(90, 160, 4, 0.3, seed=5))
    assert not np.array_equal(a, synthetic.branch_scene(90, 160, 4, 0.3, seed=6))
    assert 0.05 < synthetic.vessel_scene(200, 200).mean() < 0.11
    assert 0.12 < synthetic.text_scene(200, 300).mean() < 0.18


@pytest.mark.parametrize(
    "call, error",
    [
        (lambda: synthetic.branch_scene(0, 10, 2, 0.3), ValueError),
        (lambda: synthetic.branch_scene(10, 10, 0, 0.3), ValueError),
        (lambda: synthetic.branch_scene(10, 10, 2, 1.0), ValueError),
        (lambda: synthetic.branch_scene(10, 10, 2.5, 0.3), TypeError),
        (lambda: synthetic.table5_scene(5), ValueError),
        (lambda: synthetic.vessel_scene(10, 10, seed=-1), ValueError),
    ],
)
def test_bad_arguments_raise(call, error) -> None:
    with pytest.raises(error):
        call()
