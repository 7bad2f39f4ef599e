"""The filter's contract has one source, the Rust core's tables: the generated Python, the
docs and the core's own defaults follow it, and the reference's own statement agrees with it."""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

import branchfilter
from branchfilter import _contract, _core, reference
from branchfilter._validation import INT31_MAX

pytestmark = pytest.mark.timeout(60)

ROOT = Path(__file__).resolve().parent.parent


def test_the_generated_contract_is_what_the_core_exports(
    load_script: Callable[[Path], ModuleType],
) -> None:
    generator = load_script(ROOT / "scripts" / "gen_contract.py")
    path = Path(_contract.__file__)
    assert path.read_text(encoding="utf-8") == generator.render(), (
        f"{path} is out of date with branchfilter._core: run {generator.COMMAND}"
    )


def test_the_core_exports_every_parameter_once() -> None:
    names = [row[0] for row in _core.PARAMS]
    assert names == [f.name for f in fields(branchfilter.FilterParams)]
    assert set(_contract.PARAM_RANGES) | set(_contract.PARAM_CHOICES) == set(names)
    assert not set(_contract.PARAM_RANGES) & set(_contract.PARAM_CHOICES)
    for name, kind, default, bounds, doc, help_text in _core.PARAMS:
        assert kind in ("int", "choice"), name
        assert doc and help_text, name
        field = next(f for f in fields(branchfilter.FilterParams) if f.name == name)
        assert field.default == default, name
        if kind == "int":
            assert isinstance(default, int) and bounds[0] <= default <= bounds[1], name
        else:
            assert bounds[0] == default, f"{name}: the default is the first choice"
    assert set(_core.PRESETS) == {"default", "paper"}


def test_the_references_statement_agrees_with_the_contract() -> None:
    # The reference states the defaults and presets itself; a difference is a bug in one of them.
    assert reference.DEFAULTS == {row[0]: row[2] for row in _core.PARAMS}
    assert reference.PRESETS == _core.PRESETS == branchfilter.PRESETS
    paper = reference.filter_params("paper")
    assert paper == branchfilter.FilterParams.from_preset("paper")
    assert (paper.overlap_rule, paper.junction_source) == ("columns", "skeleton")


@pytest.mark.parametrize("rule", ["clearance", "columns"])
@pytest.mark.parametrize("source", ["auto", "pruned", "skeleton"])
def test_the_reference_resolves_junction_source_as_the_core_does(rule: str, source: str) -> None:
    # The reference resolves "auto" itself; the core refuses the pruned skeleton under columns.
    if (rule, source) == ("columns", "pruned"):
        for make in (reference.filter_params, branchfilter.FilterParams):
            with pytest.raises(branchfilter.BranchfilterValueError, match="junction_source"):
                make(overlap_rule=rule, junction_source=source)
        return
    mine = reference.filter_params(overlap_rule=rule, junction_source=source)
    core = _core.resolve_params(overlap_rule=rule, junction_source=source)
    assert mine.junction_source == core["junction_source"] != "auto"
    assert mine.as_dict() == core == branchfilter.FilterParams(**core).as_dict()


def test_the_core_reads_its_defaults_and_presets_from_the_contract() -> None:
    mask = np.zeros((40, 40), np.uint8)
    mask[5:35, 18:23] = 1
    mask[18:23, 5:35] = 1
    default_layers, default_stats, _ = _core.filter_mask(mask)
    given_layers, given_stats, _ = _core.filter_mask(mask, **branchfilter.FilterParams().as_dict())
    assert default_stats == given_stats
    for name in branchfilter.LAYER_NAMES:
        assert np.array_equal(default_layers[name], given_layers[name]), name
    assert list(default_stats) == list(branchfilter.STAT_NAMES)
    # docs/graph.md: the graph reads the skeleton, its widths' mask and the refined skeleton.
    assert set(_core.BRANCH_LAYERS) == {"skeleton", "mask_clean", "skeleton_refined"}
    # With the graph's layers under medial clearance the core also hands back the skeleton's
    # squared distances, which FilterResult.branches() reuses.
    extra = ["skeleton_squared", "column_runs"]
    assert list(default_layers) == [*branchfilter.LAYER_NAMES, *extra]


def test_the_core_refuses_unknown_or_mistyped_parameters() -> None:
    mask = np.zeros((8, 8), np.uint8)
    with pytest.raises(branchfilter.BranchfilterTypeError, match="unknown filter parameter nope"):
        _core.filter_mask(mask, nope=1)
    with pytest.raises(TypeError):
        _core.filter_mask(mask, overlap_rule=1)
    with pytest.raises(TypeError):
        _core.filter_mask(mask, min_area="150")
    with pytest.raises(ValueError, match=r"junction_threshold must be an integer in 9\.\.=18"):
        _core.filter_mask(mask, junction_threshold=19)
    # The binding takes "auto" as the Python API does, and resolves it the same way.
    _, columns, _ = _core.filter_mask(mask, overlap_rule="columns", junction_source="auto")
    assert columns["clearance_conflicts"] == 0


def _table(text: str, heading: str) -> list[list[str]]:
    """The rows (cells stripped) of the first Markdown table after ``heading``."""
    section = text.split(heading, 1)[1]
    rows = []
    for line in section.splitlines():
        if line.startswith("|"):
            rows.append([cell.strip() for cell in line.strip("|").split("|")])
        elif rows:
            break
    return rows[2:]  # past the header and the rule


def _cell(value: int | str) -> str:
    return f'`"{value}"`' if isinstance(value, str) else str(value)


def test_the_docs_parameter_table_is_the_contract() -> None:
    text = (ROOT / "docs" / "filter.md").read_text(encoding="utf-8")
    rows = _table(text, "## Parameters")
    assert [re.sub("`", "", row[0]) for row in rows] == [row[0] for row in _core.PARAMS]
    paper = {**reference.DEFAULTS, **_core.PRESETS["paper"]}
    for (name, kind, default, bounds, _, _), row in zip(_core.PARAMS, rows, strict=True):
        _, doc_default, doc_paper, allowed, used_by = row
        assert doc_default == _cell(default), name
        # Parameters of medial clearance only are unused by the paper's filter.
        unused = used_by.endswith("clearance")
        expected = f"({paper[name]}, unused)" if unused else _cell(paper[name])
        assert doc_paper == expected, name
        if kind == "int":
            low, high = bounds
            assert allowed == (f"int >= {low}" if high == INT31_MAX else f"int {low}..{high}"), name
        else:
            assert allowed == ", ".join(map(_cell, bounds)), name


def test_the_docs_statistics_are_the_contract() -> None:
    text = (ROOT / "docs" / "filter.md").read_text(encoding="utf-8")
    names = [row[0].strip("`") for row in _table(text, "## Output")]
    assert names == list(_core.STAT_NAMES)
