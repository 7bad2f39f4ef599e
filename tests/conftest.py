"""Hypothesis profiles ("ci": derandomized, hundreds of examples; "dev": quick) and timeouts."""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest
from hypothesis import HealthCheck, settings
from hypothesis.internal.conjecture import providers

# Hypothesis also draws constants that it finds in the project's imported modules, so the
# derandomized examples of a test would change with the modules the run has imported before
# it (a bench loaded by an earlier test, a file run alone) and with any new literal in the
# package. Without them, a test's examples depend on the test alone. The hook is private:
# constraints.txt pins Hypothesis, and this fails loudly if a new version moves it.
if not callable(getattr(providers, "_get_local_constants", None)):
    raise RuntimeError(
        "hypothesis.internal.conjecture.providers._get_local_constants is gone: update "
        "tests/conftest.py for this Hypothesis version"
    )
_NO_CONSTANTS = type(providers.GLOBAL_CONSTANTS)()
providers._get_local_constants = lambda: _NO_CONSTANTS

settings.register_profile(
    "ci",
    max_examples=300,
    derandomize=True,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.register_profile(
    "dev",
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

HERE = Path(__file__).parent
#: The docstring examples of the package.
PACKAGE = HERE.parent / "python" / "branchfilter"
#: Per-test limits in seconds, below pyproject.toml's default of 300, for the modules of this
#: folder whose tests are quick: about ten times the slowest test's time on a busy 2-core
#: machine (hypothesis's "ci" profile), so that a hang fails soon and a slow machine does not.
#: A test's own ``@pytest.mark.timeout`` wins.
TIMEOUTS = {
    "test_bad_input.py": 60,
    "test_batch.py": 120,
    "test_benches.py": 120,
    "test_clearance.py": 120,
    "test_cli.py": 60,
    "test_cli_run.py": 120,
    "test_frame_loop.py": 120,
    "test_graph.py": 120,
    "test_model_card.py": 60,
    "test_parity.py": 240,
    "test_pipeline.py": 120,
    "test_properties.py": 120,
    "test_synthetic.py": 60,
    "test_typing.py": 120,
}
#: The docstring examples (each well under a second).
DOCTEST_TIMEOUT = 60


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Give the tests of the modules in :data:`TIMEOUTS`, and the doctests, their limits."""
    for item in items:
        if item.get_closest_marker("timeout") is not None:
            continue
        path = Path(item.path)
        if path.parent == HERE and path.name in TIMEOUTS:
            item.add_marker(pytest.mark.timeout(TIMEOUTS[path.name]))
        elif PACKAGE in path.parents or path.parent == PACKAGE:
            item.add_marker(pytest.mark.timeout(DOCTEST_TIMEOUT))


@pytest.fixture
def load_script(monkeypatch: pytest.MonkeyPatch) -> Callable[[Path], ModuleType]:
    """Import a script of the source tree (a bench, a generator) by its path, as a module named
    by its stem. Its folder is on ``sys.path`` for its own imports, and the module is in
    ``sys.modules`` while it loads (its dataclasses look it up); the test undoes both."""

    def load(path: Path) -> ModuleType:
        spec = importlib.util.spec_from_file_location(path.stem, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        monkeypatch.syspath_prepend(str(path.parent))
        monkeypatch.setitem(sys.modules, path.stem, module)
        spec.loader.exec_module(module)
        return module

    return load
